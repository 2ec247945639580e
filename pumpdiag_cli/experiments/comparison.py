"""`pumpdiag compare` core: every method on the same bank runs and seeds, for a grid of each
method's own threshold; per-seed outcomes, their summary with 90 % intervals, and the
matched-ARL₀ verdict ("Which method wins"). Pure: arrays, config and DataFrames.

Two kinds of chunk run through :mod:`pumpdiag_cli.sweeps.engine` with :func:`compare_worker`:

* a fault scenario (S1 …): the configured 100/200/100 run; per method × threshold × seed the
  first alarm at or after onset, the isolation after it and whether the first fault
  isolated was the wrong one;
* the healthy runs (task name ``S0``): ``compare.healthy_steps`` steps of the normal state
  per seed, streamed in blocks of ``compare.block_steps`` (the filters, the recursions and
  every detector carry their state from block to block, so memory does not grow with the
  run's length); per method × threshold × seed the number of false alarms (alarmed steps)
  and of alarm episodes.

A false alarm is a healthy step on which a method alarms (as the paper's false-alarm
steps count them; the CUSUM restarts after each alarm, so each of its alarms is one step);
ARL₀ is the mean number of healthy steps between false alarms, healthy steps ÷ false
alarms. Alarm episodes (runs of consecutive alarmed steps) are counted beside them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis import detectors as det
from pumpdiag_cli.diagnosis.svm import posterior
from pumpdiag_cli.experiments.pipeline import chunk_buffers, single_model_set
from pumpdiag_cli.experiments.simulate import generator, scenario_by_name, simulate
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.fastbank import run_fast_bank
from pumpdiag_cli.pump.model import measure, measurement_model, operating_state

#: Task name of the healthy runs (the normal state's key, never a fault's).
HEALTHY = "S0"
#: Noise domain of the healthy runs (disjoint from every scenario's).
HEALTHY_DOMAIN = "compare-healthy"
DETECTORS = ("chi2", "CUSUM", "GLR-mean", "GLR-ramp")
COLUMNS = ("scenario", "method", "threshold", "seed", "detection_delay", "isolation_delay", "wrong_isolation",
           "steps", "alarms", "episodes")
LEVEL = 0.90
Z_90 = 1.6448536269514722   # two-sided 90 %


class MethodSpec(NamedTuple):
    """One method of the comparison."""

    label: str                 # "SVM-MM(0.98)"
    family: str                # a name of config.COMPARE_METHODS
    thresholds: np.ndarray     # the config grid (for χ²: nominal per-step levels)
    row: int | None            # its row of the probability recursions (probability methods)
    isolates: bool             # isolates by itself; else by the isolating row


class Plan(NamedTuple):
    methods: tuple[MethodSpec, ...]
    rows: det.RecursionRows
    isolating_row: int          # the recursion row that isolates for the detectors
    isolating_label: str
    scale: float                # innovation scale σ_R/σ_data (see detectors)
    lags: np.ndarray            # the GLR's change ages


def method_label(family: str, alpha: float | None = None) -> str:
    return f"{family}({alpha:g})" if alpha is not None else family


def comparison_plan(config: Config) -> Plan:
    """The methods of ``compare.methods`` with their threshold grids and recursion rows."""
    c, d = config.compare, config.diagnosis
    rows: list[tuple[float, float, float, bool]] = []   # (α, switch, floor, log-linear)
    specs: list[MethodSpec] = []

    def row(alpha: float, switch: float, floor: float, log_linear: bool) -> int:
        key = (alpha, switch, floor, log_linear)
        if key not in rows:
            rows.append(key)
        return rows.index(key)

    for family in c.methods:
        p_grid = np.asarray(c.probability_thresholds.get(family, ()), dtype=float)
        if family == "MM":
            specs.append(MethodSpec("MM", family, p_grid, row(1.0, 0.0, d.floor, False), True))
        elif family == "SVM":
            specs.append(MethodSpec("SVM", family, p_grid, None, True))
        elif family in ("SVM-MM", "log-linear"):
            for a in d.alpha_p:
                specs.append(MethodSpec(method_label(family, a), family, p_grid,
                                        row(float(a), 0.0, d.floor, family == "log-linear"), True))
        elif family == "IMM":
            specs.append(MethodSpec(method_label("IMM", c.switch_probability), family, p_grid,
                                    row(1.0, c.switch_probability, c.imm_floor, False), True))
        else:
            grid = {"chi2": c.chi2_levels, "CUSUM": c.cusum_thresholds,
                    "GLR-mean": c.glr_thresholds, "GLR-ramp": c.glr_thresholds}[family]
            specs.append(MethodSpec(family, family, np.asarray(grid, dtype=float), None, False))
    a = c.isolation_alpha
    iso = row(float(a), 0.0, d.floor, False)
    # Rows ordered by (log-linear, floor) so that each kind is a contiguous block (views, no copies).
    order = sorted(range(len(rows)), key=lambda i: (rows[i][3], rows[i][2], i))
    new_index = {old: new for new, old in enumerate(order)}
    specs = [s._replace(row=new_index[s.row]) if s.row is not None else s for s in specs]
    iso = new_index[iso]
    r = np.array([rows[i] for i in order], dtype=float).reshape(-1, 4)
    rec = det.RecursionRows(r[:, 0], r[:, 1], r[:, 2], r[:, 3].astype(bool), d.feedback)
    scale = (det.innovation_scale(config.filter.measurement_noise_relative, config.noise.relative_sigma)
             if c.innovation_scale == "auto" else float(c.innovation_scale))
    return Plan(tuple(specs), rec, iso, "MM" if a == 1.0 else method_label("SVM-MM", a), scale,
                det.glr_lags(c.glr_window))


def method_alarms(config: Config, plan: Plan, loglik: np.ndarray, white: np.ndarray, normalised: np.ndarray,
                  p_svm: np.ndarray, carry: dict[str, Any], normal_only: bool = False):
    """Yield (method, alarms (seeds, T, steps)) for every method on one block, one at a time.

    ``white`` are the normal filter's whitened innovations and ``normalised`` its residuals
    over √diag P_yy (seeds, steps, 5), both already multiplied by the innovation scale.
    ``carry`` (a dict, empty at a run's start) is updated in place with what the next block
    needs. The recursions' probabilities (R, seeds, steps, m; with ``normal_only`` just
    p_S0, (R, seeds, steps)) are left in ``carry["p"]``.
    """
    c = config.compare
    families = {spec.family for spec in plan.methods}
    block: dict[str, Any] = {}
    if not normal_only or any(spec.row is not None for spec in plan.methods):
        p_rows, carry["current"] = det.run_recursions(loglik, p_svm, plan.rows, carry.get("current"), normal_only)
        carry["p"] = p_rows
    for spec in plan.methods:
        grid = spec.thresholds[None, :, None]
        if spec.row is not None or spec.family == "SVM":
            if spec.row is None:
                p0 = p_svm[..., 0]
            else:
                p0 = p_rows[spec.row] if normal_only else p_rows[spec.row, ..., 0]
            yield spec, p0[:, None, :] < grid
        elif spec.family == "chi2":
            window, carry["chi2"] = det.window_sum(det.nis(white), c.chi2_window, carry.get("chi2"))
            limit = det.chi2_threshold(spec.thresholds, white.shape[-1] * c.chi2_window)[None, :, None]
            yield spec, window[:, None, :] > limit
        elif spec.family == "CUSUM":
            alarms, carry["cusum"] = det.cusum(det.two_sided_charts(normalised), c.cusum_drift, spec.thresholds,
                                               carry.get("cusum"))
            yield spec, alarms
        else:
            if "glr" not in block:   # both GLRs share one pass over the change ages
                kinds = [k for k, f in (("mean", "GLR-mean"), ("ramp", "GLR-ramp")) if f in families]
                block["glr"], carry["glr"] = det.glr(white, plan.lags, kinds, carry.get("glr"))
            stat = block["glr"]["mean" if spec.family == "GLR-mean" else "ramp"]
            yield spec, stat[:, None, :] > grid


def _bank_inputs(plan: Plan, bank) -> tuple[np.ndarray, np.ndarray]:
    white = plan.scale * bank.white_normal
    normalised = plan.scale * bank.residual_normal / bank.sd_normal
    return white, normalised


def _frame(scenario: str, plan: Plan, seeds: Sequence[int], values: dict[str, dict[str, np.ndarray]]) -> pd.DataFrame:
    """Rows method × threshold × seed in plan order; ``values[label][column]`` (seeds, T)."""
    parts = []
    seeds = np.asarray(seeds)
    for spec in plan.methods:
        T = len(spec.thresholds)
        part = {"scenario": scenario, "method": spec.label,
                "threshold": np.repeat(spec.thresholds, len(seeds)), "seed": np.tile(seeds, T)}
        for col in COLUMNS[4:]:
            v = values[spec.label].get(col)
            part[col] = np.full(T * len(seeds), np.nan) if v is None else np.swapaxes(v, 0, 1).reshape(-1)
        parts.append(pd.DataFrame(part))
    return pd.concat(parts, ignore_index=True)[list(COLUMNS)]


def scenario_chunk(config: Config, svm_model: Any, name: str, seeds: Sequence[int]) -> pd.DataFrame:
    """Detection delay, isolation delay and wrong isolation of every method × threshold × seed."""
    plan = comparison_plan(config)
    scenario = scenario_by_name(config, name)
    ms = single_model_set(config)
    y = simulate(config, scenario, seeds)
    # the bank's outputs in this thread's reused buffers: reduced to the methods' alarms and
    # delays below, then dropped (no returned value, nor ``carry``, is a view of them)
    bank = run_fast_bank(y, measurement_model(ms.thetas, config.pump), filter_tuning(config), innovations=True,
                         out=chunk_buffers())
    p_svm = posterior(svm_model, bank.residual_normal, ms.size)
    white, normalised = _bank_inputs(plan, bank)
    onset = scenario.onsets[0]
    true_index = ms.states.index(scenario.faults[0])
    threshold = config.diagnosis.threshold
    values = {}
    carry: dict[str, Any] = {}
    for spec, alarms in method_alarms(config, plan, bank.loglik, white, normalised, p_svm, carry):
        p_rows = carry["p"]
        detect = det.first_from(alarms, onset)                                   # (seeds, T)
        if spec.isolates:
            p_iso = p_rows[spec.row] if spec.row is not None else p_svm
        else:
            p_iso = p_rows[plan.isolating_row]
        iso, wrong = det.isolation(p_iso, detect, true_index, threshold)
        values[spec.label] = {
            "detection_delay": np.where(detect >= 0, detect - onset, np.nan),
            "isolation_delay": np.where(iso >= 0, iso - onset, np.nan),
            "wrong_isolation": wrong,
        }
    return _frame(name, plan, seeds, values)


def healthy_chunk(config: Config, svm_model: Any, seeds: Sequence[int]) -> pd.DataFrame:
    """False alarms (alarmed steps) and alarm episodes of every method × threshold × seed on
    healthy runs.

    The run of each seed is ``compare.healthy_steps`` long and is simulated, filtered and
    tested block by block (``compare.block_steps``); each seed's noise is one keyed stream
    drawn in order, so the blocks are the pieces of one run.
    """
    c = config.compare
    plan = comparison_plan(config)
    ms = single_model_set(config)
    models = measurement_model(ms.thetas, config.pump)
    tuning = filter_tuning(config)
    clean = measure(operating_state(config.pump), np.zeros(4), config.pump)            # (5,)
    sigma = np.asarray(config.noise.relative_sigma, dtype=float)
    streams = [generator(config.monte_carlo.base_seed, HEALTHY_DOMAIN, int(s)) for s in seeds]
    block = c.block_steps
    carry: dict[str, Any] = {}
    state = None
    needs_svm = any(spec.family in ("SVM", "SVM-MM", "log-linear") for spec in plan.methods)
    episodes = {s.label: 0 for s in plan.methods}
    alarmed = {s.label: 0 for s in plan.methods}
    last: dict[str, np.ndarray | None] = {s.label: None for s in plan.methods}
    for start in range(0, c.healthy_steps, block):
        n = min(block, c.healthy_steps - start)
        eps = np.stack([g.standard_normal((n, 5)) for g in streams])
        y = clean * (1.0 + sigma * eps)
        # each block's outputs over the last block's, in this thread's reused buffers: what is
        # carried to the next block (state, carry, counts) is computed from them, never a view
        bank = run_fast_bank(y, models, tuning, innovations=True, state=state, out=chunk_buffers())
        state = bank.state
        p_svm = posterior(svm_model, bank.residual_normal, ms.size) if needs_svm else \
            np.full(bank.loglik.shape, 1.0 / ms.size)
        white, normalised = _bank_inputs(plan, bank)
        for spec, alarms in method_alarms(config, plan, bank.loglik, white, normalised, p_svm, carry,
                                          normal_only=True):
            e, a, last[spec.label] = det.alarm_events(alarms, last[spec.label])
            episodes[spec.label] = episodes[spec.label] + e
            alarmed[spec.label] = alarmed[spec.label] + a
    values = {s.label: {"steps": np.full((len(seeds), len(s.thresholds)), float(c.healthy_steps)),
                        "alarms": np.asarray(alarmed[s.label], dtype=float),
                        "episodes": np.asarray(episodes[s.label], dtype=float),
                        } for s in plan.methods}
    return _frame(HEALTHY, plan, seeds, values)


def compare_worker(shared: tuple[Config, Any], task) -> pd.DataFrame:
    """One chunk of `compare` (the sweep engine's worker): ``shared`` is (config, SVM)."""
    config, svm_model = shared
    if task.name == HEALTHY:
        return healthy_chunk(config, svm_model, list(task.seeds))
    return scenario_chunk(config, svm_model, task.name, list(task.seeds))


# ---------------------------------------------------------------- summary

