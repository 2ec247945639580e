"""Experiments built from the core: model sets, SVM training data, single-fault diagnosis
over a batch of seeds, and the α_p recursion of a sweep. Pure: arrays and config in,
arrays out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from sklearn.pipeline import Pipeline

from .bank import filter_tuning
from .config import Config
from .faults import NORMAL, combined_theta
from .fastbank import FastBankRun, run_fast_bank
from .probability import mm_recursion
from .pump import measure, measurement_model, operating_state
from .simulate import generator
from .svm import FIT_STREAM, HOLDOUT_STREAM, Evaluation, TrainingSet, evaluate, fit_svm, posterior


@dataclass(frozen=True)
class ModelSet:
    """The state models of one bank; ``states[0]`` is the set's normal state."""

    key: str                    # "S0" for the single-fault set, else the first fault F
    states: tuple[str, ...]     # ("S0", "S1", …) or ("F", "F+S2", …)
    thetas: np.ndarray          # (m, 4)

    @property
    def size(self) -> int:
        return len(self.states)


def single_model_set(config: Config) -> ModelSet:
    """S0 and every catalogued fault (SPEC §2)."""
    states = config.states
    return ModelSet(NORMAL, states, np.stack([combined_theta(config, (s,)) for s in states]))


def updated_model_set(config: Config, first: str) -> ModelSet:
    """After fault F is isolated: {F, F+j for every other fault j}, F the new normal (SPEC §8)."""
    others = [f for f in config.faults if f != first]
    states = (first, *(f"{first}+{j}" for j in others))
    thetas = np.stack([combined_theta(config, (first,))] + [combined_theta(config, (first, j)) for j in others])
    return ModelSet(first, states, thetas)


def model_sets_needed(config: Config) -> list[ModelSet]:
    """Every model set a configured scenario can need: the single set, and one per first fault."""
    sets = [single_model_set(config)]
    firsts = sorted({first for first, _ in config.scenarios.pairs}, key=list(config.faults).index)
    return sets + [updated_model_set(config, f) for f in firsts]


def run_bank(config: Config, y: np.ndarray, model_set: ModelSet, keep_all: bool = False) -> FastBankRun:
    """The fast filter bank of ``model_set`` over measurements ``y`` (seeds, steps, 5)."""
    return run_fast_bank(y, measurement_model(model_set.thetas, config.pump), filter_tuning(config), keep_all)


def training_set(config: Config, model_set: ModelSet, stream: int) -> TrainingSet:
    """Residuals of the set's normal model on steady data of every state of the set.

    Each state gets ``settle_steps + train_steps_per_state`` steps of noisy data at its full
    change (noise stream ``svm-train:<set>:<state>``, index ``stream``); the first
    ``settle_steps`` residuals, while the filter settles, are dropped. All states run as one
    batch through the normal model's filter.
    """
    svm = config.svm
    steps = svm.settle_steps + svm.train_steps_per_state
    clean = measure(operating_state(config.pump), model_set.thetas, config.pump)  # (m, 5)
    eps = np.stack([
        generator(config.monte_carlo.base_seed, f"svm-train:{model_set.key}:{state}", stream).standard_normal((steps, 5))
        for state in model_set.states
    ])
    y = clean[:, None, :] * (1.0 + config.noise.relative_sigma * eps)
    normal_only = ModelSet(model_set.key, model_set.states[:1], model_set.thetas[:1])
    residual = run_bank(config, y, normal_only).residual_normal[:, svm.settle_steps:, :]
    labels = np.repeat(np.arange(model_set.size), residual.shape[1])
    return TrainingSet(residual.reshape(-1, residual.shape[-1]), labels)


def train_svm(config: Config, model_set: ModelSet) -> tuple[Pipeline, Evaluation]:
    """Fit the SVM posterior of ``model_set`` and evaluate it on a held-out noise stream."""
    seed = int(generator(config.monte_carlo.base_seed, f"svm-fit:{model_set.key}", 0).integers(2**31 - 1))
    model = fit_svm(config, training_set(config, model_set, FIT_STREAM), random_state=seed)
    return model, evaluate(model, training_set(config, model_set, HOLDOUT_STREAM), model_set.size)


class Diagnosis(NamedTuple):
    """Probabilities of every method for a batch of seeds; models on the last axis."""

    states: tuple[str, ...]
    alphas: np.ndarray     # (A,) the SVM-MM weights
    p_mm: np.ndarray       # (seeds, steps, m) the plain MM (α_p = 1)
    p_svm: np.ndarray      # (seeds, steps, m) the SVM posterior alone
    p_fused: np.ndarray    # (seeds, A, steps, m) SVM-MM at each α_p
    jitter: int
    missing_steps: int


def diagnose(config: Config, y: np.ndarray, model_set: ModelSet, svm_model: Pipeline,
             alphas: Sequence[float]) -> Diagnosis:
    """MM, SVM and SVM-MM at every α_p on measurements ``y`` (seeds, steps, 5).

    The bank and the SVM run once; the α_p axis only enters the cheap recursion.
    """
    bank = run_bank(config, y, model_set)
    p_svm = posterior(svm_model, bank.residual_normal, model_set.size)
    alphas = np.asarray(alphas, dtype=float)
    d = config.diagnosis
    rec = mm_recursion(bank.loglik, d.floor, p_svm, np.concatenate([[1.0], alphas]), d.feedback)
    return Diagnosis(model_set.states, alphas, rec.p_fused[:, 0], p_svm, rec.p_fused[:, 1:],
                     bank.jitter, bank.missing_steps)


def methods(diagnosis: Diagnosis) -> list[tuple[str, float, np.ndarray]]:
    """(method, α_p, probabilities (seeds, steps, m)) for MM, SVM and each SVM-MM."""
    out = [("MM", 1.0, diagnosis.p_mm), ("SVM", 0.0, diagnosis.p_svm)]
    out += [("SVM-MM", float(a), diagnosis.p_fused[:, i]) for i, a in enumerate(diagnosis.alphas)]
    return out


SWEEP_COLUMNS = ("scenario", "alpha_p", "seed", "eps_d", "eps_i", "false_alarm_steps", "wrong_isolation_steps")


def sweep_chunk(config: Config, svm_model: Pipeline, scenario_name: str, seed_indices: Sequence[int],
                alphas: Sequence[float]):
    """ε_d, ε_i, false-alarm and wrong-isolation steps of one chunk of seeds at every α_p.

    Filtering and the SVM run once for the chunk; all α_p values share one pass of the
    recursion (α_p = 1 is the plain MM). Returns a DataFrame with :data:`SWEEP_COLUMNS`,
    ordered by α_p, then seed. Depends only on its arguments, so chunks can run anywhere.
    """
    import pandas as pd

    from .metrics import single_fault_metrics
    from .simulate import scenario_by_name, simulate

    scenario = scenario_by_name(config, scenario_name)
    model_set = single_model_set(config)
    y = simulate(config, scenario, seed_indices)
    bank = run_bank(config, y, model_set)
    p_svm = posterior(svm_model, bank.residual_normal, model_set.size)
    alphas = np.asarray(alphas, dtype=float)
    d = config.diagnosis
    rec = mm_recursion(bank.loglik, d.floor, p_svm, alphas, d.feedback)
    fault = scenario.faults[0]
    true_index = model_set.states.index(fault) if fault in model_set.states else None
    m = single_fault_metrics(rec.p_fused, true_index, scenario.onsets[0], scenario.ramp_steps, d.threshold)
    n_seeds = len(seed_indices)
    frame = pd.DataFrame({
        "scenario": scenario_name,
        "alpha_p": np.repeat(alphas, n_seeds),
        "seed": np.tile(np.asarray(seed_indices), len(alphas)),
    })
    for key in SWEEP_COLUMNS[3:]:
        frame[key] = np.swapaxes(m[key], 0, 1).reshape(-1)  # (seeds, A) → α-major rows
    return frame
