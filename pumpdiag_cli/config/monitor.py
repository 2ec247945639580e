"""The ``monitor`` config section: ``pumpdiag monitor``'s events, history and checkpoints
(none of it changes a number, so a checkpoint resumes under another one)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from pumpdiag_cli.config.base import Strict


class MonitorConfig(Strict):
    """``pumpdiag monitor``: the streaming diagnosis (its events, history and checkpoints).

    None of these change a probability: a checkpoint made under one ``monitor`` section
    resumes under another (but for ``severity_from``, which changes the severity filters).
    """

    report_every: Annotated[int, Field(ge=0, le=10_000_000, strict=True)] = Field(
        1000, description="Steps of a pump between two of its status events (0: none) [steps]")
    stale_after: Annotated[float, Field(ge=0, le=1e7, allow_inf_nan=False)] = Field(
        60.0, description="A pump that sends nothing this long is reported stale (0: never) [s]")
    checkpoint_every: Annotated[int, Field(ge=1, le=100_000_000, strict=True)] = Field(
        10_000, description="Records (all pumps together) between two checkpoints of --state [records]")
    batch_records: Annotated[int, Field(ge=1, le=1_000_000, strict=True)] = Field(
        1024, description="Most records (lines or messages) taken in as one batch: what has arrived, up to this "
                          "[records]")
    history_probabilities: Annotated[bool, Field(strict=True)] = Field(
        False, description="Keep every sample's probabilities in the history database, not only the events [flag]")
    nis_window: Annotated[int, Field(ge=5, le=100_000, strict=True)] = Field(
        200, description="Samples of the running (exponential) mean of the normal model's NIS behind model_misfit "
                         "[samples]")
    nis_ratio: Annotated[float, Field(gt=1, le=1e6, allow_inf_nan=False)] = Field(
        3.0, description="model_misfit when that mean exceeds this many times the NIS the filters expect of the "
                         "configured sensor noise [dimensionless]")
    severity_from: Literal["start", "reported"] = Field(
        "start", description="Where each pump's severity filter of a fault starts: start (every fault's from the "
                             "pump's first step, as diagnose runs them: diagnose's numbers) or reported (from the "
                             "step an event method first reports the fault: about half the per-sample time, "
                             "other numbers) [choice]")
