"""Experiments built from the core: model sets, SVM training data, single-fault diagnosis
over a batch of seeds, and the α_p recursion of a sweep. Pure: arrays and config in,
arrays out.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from pumpdiag_cli import compiled
from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis import recursion_kernels
from pumpdiag_cli.diagnosis.metrics import OnlineMetrics, epsilon, isolation_step
from pumpdiag_cli.diagnosis.probability import fused_recursion, initial_prior, iterate_recursion, mm_recursion
from pumpdiag_cli.experiments.simulate import generator, sigma_array
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.bank_kernels import OutputBuffers
from pumpdiag_cli.filters.fastbank import FastBankRun, Restart, run_fast_bank
from pumpdiag_cli.filters.switching import posterior_at, run_restarted
from pumpdiag_cli.pump.faults import NORMAL, combined_theta
from pumpdiag_cli.pump.model import measure, measurement_model, operating_state

if TYPE_CHECKING:  # scikit-learn is imported only where a model is trained or used
    from sklearn.pipeline import Pipeline

    from pumpdiag_cli.diagnosis.svm import Evaluation, TrainingSet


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


def filter_model_set(config: Config, y: np.ndarray, model_set: ModelSet, keep_all: bool = False,
                     out: OutputBuffers | None = None) -> FastBankRun:
    """The fast filter bank of ``model_set`` over measurements ``y`` (seeds, steps, 5);
    ``out``: the caller's reused output memory (:class:`bank_kernels.OutputBuffers`)."""
    return run_fast_bank(y, measurement_model(model_set.thetas, config.pump), filter_tuning(config), keep_all,
                         out=out)


_CHUNK_SCRATCH = threading.local()


def chunk_buffers() -> OutputBuffers:
    """This thread's bank output memory for :func:`sweep_chunk_columns`: a sweep's worker
    filters chunk after chunk of the same size and reduces each chunk's bank outputs to its
    metrics before the next, so the outputs' fresh pages are touched once per worker, not
    once per chunk. Scratch memory only: no result depends on it, and none aliases it."""
    buffers = getattr(_CHUNK_SCRATCH, "bank", None)
    if buffers is None:
        buffers = _CHUNK_SCRATCH.bank = OutputBuffers()
    return buffers


def svm_features(config: Config, residual: np.ndarray) -> np.ndarray:
    """What the SVM classifies: the normal model's residual (…, steps, 5), or with
    ``svm.residual_window`` L > 1 the causal mean of its last L steps (fewer at the start)."""
    window = config.svm.residual_window
    if window == 1:
        return residual
    c = np.cumsum(residual, axis=-2)
    lagged = np.concatenate([np.zeros_like(c[..., :window, :]), c[..., :-window, :]], axis=-2)
    count = np.minimum(np.arange(1, residual.shape[-2] + 1), window)[:, None]
    return (c - lagged) / count


def training_set(config: Config, model_set: ModelSet, stream: int) -> TrainingSet:
    """Residuals of the set's normal model on steady data of every state of the set.

    Each state gets ``settle_steps + train_steps_per_state`` steps of noisy data at its full
    change (noise stream ``svm-train:<set>:<state>``, index ``stream``); the first
    ``settle_steps`` residuals, while the filter settles, are dropped. All states run as one
    batch through the normal model's filter.
    """
    from pumpdiag_cli.diagnosis.svm import TrainingSet

    svm = config.svm
    steps = svm.settle_steps + svm.train_steps_per_state
    clean = measure(operating_state(config.pump), model_set.thetas, config.pump)  # (m, 5)
    eps = np.stack([
        generator(config.monte_carlo.base_seed, f"svm-train:{model_set.key}:{state}", stream).standard_normal((steps, 5))
        for state in model_set.states
    ])
    y = clean[:, None, :] * (1.0 + sigma_array(config.noise.relative_sigma) * eps)
    normal_only = ModelSet(model_set.key, model_set.states[:1], model_set.thetas[:1])
    residual = svm_features(config, filter_model_set(config, y, normal_only).residual_normal)[:, svm.settle_steps:, :]
    labels = np.repeat(np.arange(model_set.size), residual.shape[1])
    return TrainingSet(residual.reshape(-1, residual.shape[-1]), labels)


def train_svm(config: Config, model_set: ModelSet,
              fit: Callable[[TrainingSet, int], Any] | None = None) -> tuple[Pipeline, Evaluation]:
    """Fit the SVM posterior of ``model_set`` and evaluate it on a held-out noise stream.

    ``fit(training, seed)`` fits elsewhere (a sweep's trainer process, which imports
    scikit-learn): it returns the fitted model or its :class:`svm.PosteriorModel`, which
    evaluates to the same numbers."""
    from pumpdiag_cli.diagnosis.svm import FIT_STREAM, HOLDOUT_STREAM, evaluate, fit_svm

    training = training_set(config, model_set, FIT_STREAM)
    holdout = training_set(config, model_set, HOLDOUT_STREAM)
    seed = int(generator(config.monte_carlo.base_seed, f"svm-fit:{model_set.key}", 0).integers(2**31 - 1))
    model = fit_svm(config, training, random_state=seed) if fit is None else fit(training, seed)
    return model, evaluate(model, holdout, model_set.size)


class Diagnosis(NamedTuple):
    """Probabilities of every method for a batch of seeds; models on the last axis."""

    states: tuple[str, ...]
    alphas: np.ndarray     # (A,) the SVM-MM weights
    p_mm: np.ndarray       # (seeds, steps, m) the plain MM (α_p = 1)
    p_svm: np.ndarray      # (seeds, steps, m) the SVM posterior alone
    p_fused: np.ndarray    # (seeds, A, steps, m) SVM-MM at each α_p
    jitter: int
    missing_steps: int
    loglik: np.ndarray     # (seeds, steps, m) the bank's log-likelihoods, for other recursions
    residual: np.ndarray | None = None  # (seeds, steps, 5) the normal filter's residuals
    white: np.ndarray | None = None     # (seeds, steps, 5) its whitened innovations (with ``innovations``)
    sd: np.ndarray | None = None        # (seeds, steps, 5) its innovation σ per channel (with ``innovations``)
    #: ((method, α_p, probabilities (seeds, steps, m)), …) of the other methods of
    #: ``diagnosis.methods`` (IMM, log-linear, the detectors' gated MM): see :mod:`.methods`
    others: tuple[tuple[str, float, np.ndarray], ...] = ()
    #: the (method, α_p) shown, in order; None = :func:`methods`' (MM, SVM, each SVM-MM)
    shown: tuple[tuple[str, float], ...] | None = None


def diagnose(config: Config, y: np.ndarray, model_set: ModelSet, svm_model: Pipeline,
             alphas: Sequence[float], innovations: bool = False, dt: np.ndarray | None = None) -> Diagnosis:
    """MM, SVM and SVM-MM at every α_p on measurements ``y`` (seeds, steps, 5).

    The bank and the SVM run once; the α_p axis only enters the cheap recursion.
    ``innovations`` also keeps the normal filter's whitened innovations and σ. ``dt``
    (seeds, steps): a recording's Δt in nominal steps (:func:`filters.timestep.relative_dt`),
    the bank's process noise Δt · Q per step; None (or regular sampling) = steps.
    """
    from pumpdiag_cli.diagnosis.svm import posterior

    bank = run_fast_bank(y, measurement_model(model_set.thetas, config.pump), filter_tuning(config),
                         innovations=innovations, dt=dt)
    p_svm = posterior(svm_model, svm_features(config, bank.residual_normal), model_set.size)
    alphas = np.asarray(alphas, dtype=float)
    d = config.diagnosis
    rec = mm_recursion(bank.loglik, d.floor, without_missing(p_svm, y), np.concatenate([[1.0], alphas]), d.feedback)
    return Diagnosis(model_set.states, alphas, rec.p_fused[:, 0], p_svm, rec.p_fused[:, 1:],
                     bank.jitter, bank.missing_steps, bank.loglik, bank.residual_normal, bank.white_normal,
                     bank.sd_normal)


def without_missing(p_svm: np.ndarray, y: np.ndarray) -> np.ndarray:
    """p^SVM as the fusion takes it: NaN (no evidence) on every step that misses a channel.
    The SVM classifies the whole residual vector, and the filters' residual of a missing
    channel is 0, which it reads as "this channel is normal" (a stuck flow sensor, marked
    missing, would be isolated as the fault that leaves q alone). The MM handles a missing
    channel itself (a prediction-only update), and on a NaN step Eq. 12 keeps the MM's
    update (:func:`probability.iterate_recursion`). Data without missing samples are unchanged."""
    gap = np.isnan(y).any(axis=-1)
    if not gap.any():
        return p_svm
    return np.where(gap[..., None], np.nan, p_svm)


class DiagnosisBlock(NamedTuple):
    """One time block of a long run: steps ``start … start + steps − 1`` of the run."""

    start: int
    diagnosis: Diagnosis   # the block's probabilities, (seeds, block steps, m) and so on


def diagnose_blocks(config: Config, y: np.ndarray | Iterable[np.ndarray], model_set: ModelSet,
                    svm_model: Pipeline, alphas: Sequence[float], block_steps: int = 20_000) -> Iterator[DiagnosisBlock]:
    """:func:`diagnose` of a long run in time blocks, with memory flat in the run's length.

    ``y`` is either the whole run (seeds, steps, 5), cut into blocks of ``block_steps``, or
    an iterable of consecutive blocks (seeds, block steps, 5) (e.g. read from a file piece
    by piece). The filters' state (:class:`fastbank.BankState`) and every method's prior
    (:attr:`probability.Recursion.prior`) are carried from one block to the next, so the
    concatenated blocks equal one :func:`diagnose` of the whole run (to rounding). Yields
    one :class:`DiagnosisBlock` per block, for the caller to write and drop.
    """
    from pumpdiag_cli.diagnosis.svm import posterior

    if block_steps < 1:
        raise ValueError("block_steps must be at least 1")
    if isinstance(y, np.ndarray):
        blocks = (y[:, k:k + block_steps] for k in range(0, y.shape[1], block_steps))
    else:
        blocks = iter(y)
    models = measurement_model(model_set.thetas, config.pump)
    tuning = filter_tuning(config)
    alphas = np.asarray(alphas, dtype=float)
    d = config.diagnosis
    state, prior, start = None, None, 0
    tail = None   # the last L − 1 residuals, so svm.residual_window's mean runs across blocks
    for block in blocks:
        block = np.asarray(block, dtype=float)
        bank = run_fast_bank(block, models, tuning, state=state)
        residual = bank.residual_normal if tail is None else np.concatenate([tail, bank.residual_normal], axis=1)
        features = svm_features(config, residual)[:, residual.shape[1] - bank.residual_normal.shape[1]:]
        if config.svm.residual_window > 1:
            tail = residual[:, -(config.svm.residual_window - 1):]
        p_svm = posterior(svm_model, features, model_set.size)
        rec = mm_recursion(bank.loglik, d.floor, without_missing(p_svm, block), np.concatenate([[1.0], alphas]),
                           d.feedback, prior=prior)
        state, prior = bank.state, rec.prior
        yield DiagnosisBlock(start, Diagnosis(model_set.states, alphas, rec.p_fused[:, 0], p_svm, rec.p_fused[:, 1:],
                                              bank.jitter, bank.missing_steps, bank.loglik))
        start += block.shape[1]


def methods(diagnosis: Diagnosis) -> list[tuple[str, float, np.ndarray]]:
    """(method, α_p, probabilities (seeds, steps, m)) for MM, SVM and each SVM-MM."""
    out = [("MM", 1.0, diagnosis.p_mm), ("SVM", 0.0, diagnosis.p_svm)]
    out += [("SVM-MM", float(a), diagnosis.p_fused[:, i]) for i, a in enumerate(diagnosis.alphas)]
    return out


def shown_methods(diagnosis: Diagnosis) -> list[tuple[str, float, np.ndarray]]:
    """(method, α_p, probabilities) of the methods shown (``diagnosis.methods``), in order:
    :func:`methods`' unless another set was chosen."""
    if diagnosis.shown is None:
        return methods(diagnosis)
    every = {(m, a): p for m, a, p in [*methods(diagnosis), *diagnosis.others]}
    return [(m, a, every[(m, a)]) for m, a in diagnosis.shown]


SWEEP_COLUMNS = ("scenario", "alpha_p", "seed", "eps_d", "eps_i", "false_alarm_steps", "wrong_isolation_steps")


def sweep_metrics(config: Config, loglik: np.ndarray, p_svm: np.ndarray, alphas: np.ndarray,
                  true_index: int | None, onset: int, ramp_steps: int) -> dict[str, np.ndarray]:
    """:func:`metrics.single_fault_metrics` of SVM-MM at every α_p, each (seeds, A).

    α_p is an axis of the recursion and the metrics are gathered on the fly, so no
    (seeds × α_p × steps × models) history is ever held: in the compiled loop of
    :func:`recursion_kernels.recursion_metrics` when numba is there, else step by step with
    :class:`metrics.OnlineMetrics` (the reference).
    """
    d = config.diagnosis
    if compiled.enabled():
        prior = initial_prior(loglik.shape[-1], d.floor)
        raw = recursion_kernels.recursion_metrics(loglik, p_svm, alphas, d.floor, d.feedback, prior, true_index, onset,
                                                  d.threshold)
        eps_i = (epsilon(raw["iso"], onset, ramp_steps) if true_index is not None
                 else np.full(raw["iso"].shape, np.nan))
        return {"eps_d": epsilon(raw["det"], onset, ramp_steps), "eps_i": eps_i,
                "false_alarm_steps": raw["false_alarm"], "wrong_isolation_steps": raw["wrong"],
                "unknown_steps": raw["unknown"]}
    online = OnlineMetrics((len(loglik), len(alphas)), true_index, onset, ramp_steps, d.threshold)
    for k, _, fused in iterate_recursion(loglik[:, None], d.floor, p_svm[:, None], alphas, d.feedback):
        online.update(k, fused)
    return online.result()


def warm_up(config: Config) -> None:
    """Load the compiled loops and compute the filters' covariance recursion (both kept per
    process) on one seed of the first fault, so that a fresh worker's first chunk runs at
    full speed. What a sweep's workers do while the parent trains the SVM."""
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate

    model_set = single_model_set(config)
    scenario = scenario_by_name(config, next(iter(config.faults)))
    bank = filter_model_set(config, simulate(config, scenario, [0]), model_set)
    uniform = np.full(bank.loglik.shape, 1.0 / model_set.size)
    sweep_metrics(config, bank.loglik, uniform, np.ones(1), 0, scenario.onsets[0], scenario.ramp_steps)
    from pumpdiag_cli.diagnosis.svm import (  # its compiled loops, on a stand-in model of the same shapes
        PosteriorModel,
        posterior,
    )

    m, pairs = model_set.size, model_set.size * (model_set.size - 1) // 2
    stand_in = PosteriorModel(classes=np.arange(m), mean=np.zeros(5), scale=np.ones(5),
                              support=np.eye(2 * m, 5), gamma=0.1, ovo=np.ones((2 * m, pairs)),
                              intercept=np.zeros(pairs), slope=-np.ones(m), offset=np.zeros(m))
    posterior(stand_in, bank.residual_normal[:, :8], m)


def sweep_chunk(config: Config, svm_model: Pipeline, scenario_name: str, seed_indices: Sequence[int],
                alphas: Sequence[float]):
    """ε_d, ε_i, false-alarm and wrong-isolation steps of one chunk of seeds at every α_p.

    Filtering and the SVM run once for the chunk; all α_p values share one pass of the
    recursion (α_p = 1 is the plain MM). Returns a DataFrame with :data:`SWEEP_COLUMNS`,
    ordered by α_p, then seed. Depends only on its arguments, so chunks can run anywhere.
    """
    import pandas as pd

    return pd.DataFrame(sweep_chunk_columns(config, svm_model, scenario_name, seed_indices, alphas))


def sweep_chunk_columns(config: Config, svm_model: Pipeline, scenario_name: str, seed_indices: Sequence[int],
                        alphas: Sequence[float]) -> dict[str, np.ndarray | str]:
    """:func:`sweep_chunk` as plain columns (a sweep's workers need no pandas): the
    scenario's name, then one array per column of :data:`SWEEP_COLUMNS`."""
    from pumpdiag_cli.diagnosis.svm import posterior
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate

    scenario = scenario_by_name(config, scenario_name)
    model_set = single_model_set(config)
    y = simulate(config, scenario, seed_indices)
    # the bank's outputs live in this thread's reused buffers: reduced to p_svm and the
    # metrics below, then dropped (nothing returned is a view of them)
    bank = filter_model_set(config, y, model_set, out=chunk_buffers())
    p_svm = posterior(svm_model, svm_features(config, bank.residual_normal), model_set.size)
    alphas = np.asarray(alphas, dtype=float)
    fault = scenario.faults[0]
    true_index = model_set.states.index(fault) if fault in model_set.states else None
    n_seeds = len(seed_indices)
    m = sweep_metrics(config, bank.loglik, p_svm, alphas, true_index, scenario.onsets[0], scenario.ramp_steps)
    columns: dict[str, np.ndarray | str] = {
        "scenario": scenario_name,
        "alpha_p": np.repeat(alphas, n_seeds),
        "seed": np.tile(np.asarray(seed_indices), len(alphas)),
    }
    for key in SWEEP_COLUMNS[3:]:
        columns[key] = np.swapaxes(m[key], 0, 1).reshape(-1)  # (seeds, A) → α-major rows
    return columns


class TwoFaultDiagnosis(NamedTuple):
    """Two faults in sequence, for every method; the model set switches per seed × method.

    ``p`` holds, for each state in ``states`` (both sets together), its probability at each
    step; NaN where that state is not in the set in use. ``switch`` is the step after which
    the updated set took over (the first fault's isolation step), −1 if it never did.
    """

    states: tuple[str, ...]          # the single set, then the updated set's combined states
    first_set: ModelSet
    second_set: ModelSet
    labels: tuple[tuple[str, float], ...]  # (method, α_p) along the method axis
    p: np.ndarray                    # (seeds, methods, steps, len(states))
    switch: np.ndarray               # (seeds, methods) int


def diagnose_two_faults(config: Config, y: np.ndarray, first: str, svms: dict[str, Pipeline],
                        alphas: Sequence[float]) -> TwoFaultDiagnosis:
    """MM and SVM-MM on a two-fault run with the model-set update of SPEC §8.

    1. The single set's bank, SVM and recursion run over all steps (MM is α_p = 1).
    2. Each method switches at its own isolation step s of ``first``: the updated set
       {F, F+j} starts after s from the F filter's posterior at s, with the updated set's
       SVM and a fresh prior (F = normal). Seeds × methods are one batch of the new bank.
    """
    set1 = single_model_set(config)
    set2 = updated_model_set(config, first)
    d = config.diagnosis
    labels = (("MM", 1.0), *(("SVM-MM", float(a)) for a in alphas))
    alpha = np.array([a for _, a in labels])
    n_seeds, steps, _ = y.shape
    from pumpdiag_cli.diagnosis.svm import posterior

    f1 = set1.states.index(first)
    models1, tuning = measurement_model(set1.thetas, config.pump), filter_tuning(config)
    bank1 = run_fast_bank(y, models1, tuning)
    p_svm1 = posterior(svms[set1.key], svm_features(config, bank1.residual_normal), set1.size)
    stage1 = mm_recursion(bank1.loglik, d.floor, p_svm1, alpha, d.feedback).p_fused  # (seeds, M, steps, m1)
    onset = config.schedule.normal_steps
    switch = isolation_step(stage1[..., f1], onset, d.threshold)                     # (seeds, M)
    seed_of_row = np.repeat(np.arange(n_seeds), len(labels))
    after = switch.reshape(-1)
    safe = np.maximum(after, 0)
    # F's posterior at each row's switch step, then the updated set's bank grouped by that
    # step: both on the shared path (the covariances are again the same within a group)
    ends, at = np.unique(safe, return_inverse=True)
    x_f1, P_f1 = posterior_at(y, models1, tuning, ends, f1)
    restart = Restart(after, x_f1[seed_of_row, at], P_f1[at] if P_f1.ndim == 3 else P_f1[seed_of_row, at])
    bank2 = run_restarted(y[seed_of_row], measurement_model(set2.thetas, config.pump), tuning, restart)
    p_svm2 = posterior(svms[set2.key], svm_features(config, bank2.residual_normal), set2.size)
    stage2 = fused_recursion(bank2.loglik, d.floor, p_svm2, np.tile(alpha, n_seeds), d.feedback,
                             start=np.where(after >= 0, after, steps))
    stage2 = stage2.p_fused.reshape(n_seeds, len(labels), steps, set2.size)

    states = (*set1.states, *set2.states[1:])
    p = np.full((n_seeds, len(labels), steps, len(states)), np.nan)
    k = np.arange(steps)
    before = (k[None, None, :] <= switch[..., None]) | (switch[..., None] < 0)        # set 1 in use
    p[..., : set1.size] = np.where(before[..., None], stage1, np.nan)
    second_cols = [states.index(s) for s in set2.states]
    p2 = np.where(before[..., None], np.nan, stage2)
    for j, col in enumerate(second_cols):
        p[..., col] = np.where(before, p[..., col], p2[..., j])
    return TwoFaultDiagnosis(states, set1, set2, labels, p, switch)
