"""What a sweep plan's ``settings`` must hold, per kind of run: ``--resume`` reads them as
strictly as the command line would (an α_p in [0, 1], a positive seed count within the
cap, every key present), so a damaged or edited plan is refused naming its field.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from pumpdiag_cli.config.base import LOOSE, Probability

#: As :data:`pumpdiag_cli.experiments.limits.MAX_SEEDS` (that layer is above this one's reach).
MAX_SEEDS = 10_000_000

Seeds = Annotated[int, Field(ge=1, le=MAX_SEEDS)]
Chunk = Annotated[int, Field(ge=1, le=100_000)]
Scenarios = Annotated[list[str], Field(min_length=1)]


class _Settings(BaseModel):
    model_config = ConfigDict(strict=True, extra="ignore", frozen=True)


class AlphaSweepSettings(_Settings):
    scenarios: Scenarios
    seeds: Seeds
    alphas: Annotated[list[Probability], Field(min_length=1)]
    chunk_seeds: Chunk


class GeneralSweepSettings(_Settings):
    params: Annotated[list[Annotated[tuple[Annotated[str, Field(min_length=1)], Annotated[list[Any], Field(min_length=1)]], LOOSE]],
                      Field(min_length=1)]
    scenarios: Scenarios
    seeds: Seeds
    variants: Annotated[list[Literal["uncalibrated", "calibrated", "matched"]], Field(min_length=1)]
    chunk_seeds: Chunk


class CompareSettings(_Settings):
    scenarios: Scenarios
    seeds: Seeds
    chunk_seeds: Chunk
    healthy_chunk_seeds: Chunk
    healthy_steps: Annotated[int, Field(ge=10, le=100_000_000)]
