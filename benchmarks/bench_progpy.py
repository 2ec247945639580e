"""Prognosis benchmark against NASA ProgPy: severity filter and RUL forecast, side by side (issue 25).

Run from the repository root (``pip install 'pumpdiag[bench]'`` brings progpy)::

    PYTHONPATH=. python benchmarks/bench_progpy.py              # 10 seeds × S1–S4, a few minutes on 2 cores
    PYTHONPATH=. python benchmarks/bench_progpy.py --seeds 30   # or 100: tighter medians (ProgPy ≈ 2 s per run here)

The same simulated runs for both tools: the paper config (``configs/paper.yaml``), each single
fault S1–S4 on seeds 0 … N−1 of pumpdiag's own :func:`simulate` (100 normal, 200 ramp, 100
full-fault steps). Each tool is given the true fault at onset (prognosis.csv's "known fault"
row), so the figures are the estimator's and the forecast's, not the diagnosis's:

1. **pumpdiag IMM** (the CLI's default estimator): :func:`estimate_severity` batched over
   the seeds of a fault (compiled with numba when present, as the CLI runs it), then
   :func:`forecast`, the closed-form RUL of the linear extrapolation of (ŝ, ṡ).
2. **pumpdiag single filter**: the same with one constant-velocity UKF
   (``prognosis.rate_change = --rate-change``, default 1): exactly the filter ProgPy runs.
3. **ProgPy UKF + MC**: the pump wrapped as a ProgPy ``PrognosticsModel`` (:class:`PumpSeverity`),
   ProgPy's ``UnscentedKalmanFilter`` at every step and its ``MonteCarlo`` predictor at 25, 50
   and 75 % of the ramp only (≈ 0.5 s per forecast), with future process noise (ProgPy's usual
   prediction) and, as a second row, without it (``--mc-noise`` picks; pumpdiag's forecast has
   none: "the interval of the current trend").

The ProgPy model: states (N, M, p_i, s, ṡ), s ← s + ṡ·dt, the rest constant (dt = 1 step);
outputs (N, M, p_i, p_o, q) = pumpdiag's :func:`measure` at θ = s·Δθ_F; event ``EOL`` when
s ≥ the severity limit (``prognosis.limit``, s* = 1), ``event_state`` = 1 − s/s*. The UKF gets
pumpdiag's own tuning: its prior (x₀, P₀), the full 5×5 Q of the single filter, the unscented
α, β, κ of ``filter:``, and R = diag((σ ŷ)²) with σ the data's 1 % of the predicted
measurement ŷ = g(F x̂), set on the filterpy filter before each ``estimate`` (ProgPy's R is
fixed, pumpdiag's relative; the update is counted in ProgPy's step time). The MonteCarlo draws
``--mc-samples`` states from the UKF's Gaussian and simulates each with ProgPy's process noise,
independent normals of σ = √diag Q per step (ProgPy's noise is per state, so the s–ṡ
correlation of Q is left out there), to the event or ``--horizon`` steps (then RUL = ∞).
RUL = time of event − forecast step, median over the samples.

Metrics are pumpdiag's own (:func:`prognosis_metrics`, :func:`summarise`: what prognosis.csv
holds for the known-fault row): severity RMSE over steps ≥ onset (median over seeds), the
90 % interval's coverage pooled over seeds × steps, and |RUL̂ − RUL|/RUL at the steps where the
linear ramp is at 25/50/75 % (median over seeds), RUL counted to the first step with s ≥ s*.
Times: pumpdiag per row-step of the batch and for one row alone, its forecast per element of
the batch and for one call on one step; ProgPy per ``estimate`` call and per ``predict`` call.
Speed-ups are ratios of figures measured in this one run; the process's load is printed.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# pumpdiag: every import of the package in this one block (update the module paths here)
import pumpdiag_cli
from pumpdiag_cli import compiled as compiled_loops
from pumpdiag_cli.config import Config, load_config
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.prognosis.rul import (
    RUL_FRACTIONS,
    Forecast,
    forecast,
    limit_severity,
    prognosis_metrics,
)
from pumpdiag_cli.prognosis.severity import (
    SeverityRun,
    estimate_severity,
    rows_for_faults,
    severity_interval,
    severity_tuning,
)
from pumpdiag_cli.pump.model import measure
from pumpdiag_cli.report.prognosis_table import METRICS, summarise

try:
    import progpy
    from progpy import PrognosticsModel
    from progpy.predictors import MonteCarlo
    from progpy.state_estimators import UnscentedKalmanFilter
    from progpy.uncertain_data import MultivariateNormalDist
except ImportError:  # pragma: no cover
    sys.exit("bench_progpy.py needs progpy: pip install 'pumpdiag[bench]' (or pip install progpy==1.9.0)")

STATES = ["N", "M", "p_i", "s", "s_rate"]
OUTPUTS = ["N", "M", "p_i", "p_o", "q"]
S, RATE = 3, 4


class PumpSeverity(PrognosticsModel):
    """pumpdiag's severity filter model as a ProgPy model: x = (N, M, p_i, s, ṡ), s ← s + ṡ dt,
    y = pumpdiag's g(x, θ_base + s Δθ), event EOL at s ≥ ``limit``."""

    inputs = []
    states = STATES
    outputs = OUTPUTS
    events = ["EOL"]
    default_parameters = {"x0": dict.fromkeys(STATES, 0.0), "limit": 1.0, "process_noise": 0.0,
                          "measurement_noise": 0.0}

    def __init__(self, config: Config, base_theta: np.ndarray, delta_theta: np.ndarray, **kwargs):
        self.pump = config.pump
        self.base_theta = np.asarray(base_theta, dtype=float)
        self.delta_theta = np.asarray(delta_theta, dtype=float)
        super().__init__(**kwargs)

    def next_state(self, x, u, dt):
        return self.StateContainer({"N": x["N"], "M": x["M"], "p_i": x["p_i"], "s": x["s"] + x["s_rate"] * dt,
                                    "s_rate": x["s_rate"]})

    def output(self, x):
        y = measure(np.array([x["N"], x["M"], x["p_i"]]), self.base_theta + x["s"] * self.delta_theta, self.pump)
        return self.OutputContainer(y.reshape(-1, 1))

    def event_state(self, x):
        return {"EOL": 1.0 - x["s"] / self.parameters["limit"]}

    def threshold_met(self, x):
        return {"EOL": x["s"] >= self.parameters["limit"]}


def run_progpy(config: Config, single: Config, y: np.ndarray, base: np.ndarray, delta: np.ndarray, limit: float,
               forecast_steps: list[int], noises: list[str], samples: int, horizon: float) -> dict:
    """ProgPy's UKF on every step of one run (steps, 5), its MonteCarlo at ``forecast_steps``."""
    tuning = severity_tuning(single)
    Q = tuning.Q[0]
    sigma = tuning.sigma
    f = config.filter
    sd = dict(zip(STATES, np.sqrt(np.diag(Q))))
    models = {"process": PumpSeverity(single, base, delta, limit=limit, process_noise=sd),
              "none": PumpSeverity(single, base, delta, limit=limit, process_noise=0.0)}
    model = models["process"]
    x0 = MultivariateNormalDist(STATES, tuning.x0, tuning.P0)
    pump = single.pump

    def r_of(x):      # pumpdiag's R: (σ ŷ)² of the predicted measurement ŷ = g(F x̂)
        y_pred = measure(x[:3], base + (x[S] + x[RATE]) * delta, pump)
        return np.diag((sigma * y_pred) ** 2)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")       # ProgPy's deprecation notes on its own internals
        filt = UnscentedKalmanFilter(model, x0, Q=Q, R=r_of(tuning.x0), alpha=f.ukf_alpha, beta=f.ukf_beta,
                                     kappa=f.ukf_kappa, t0=-1.0)
        predictors = {n: MonteCarlo(models[n]) for n in noises}
        u = model.InputContainer({})
        steps = len(y)
        mean = np.empty((steps, 5))
        cov = np.empty((steps, 5, 5))
        t_est = 0.0
        rul = {n: {} for n in noises}
        t_fc = dict.fromkeys(noises, 0.0)
        for k in range(steps):
            z = dict(zip(OUTPUTS, y[k]))
            t = time.perf_counter()
            filt.filter.R = r_of(filt.filter.x)
            filt.estimate(float(k), u, z)
            t_est += time.perf_counter() - t
            mean[k], cov[k] = filt.filter.x, filt.filter.P
            if k in forecast_steps:
                for n in noises:
                    t = time.perf_counter()
                    pred = predictors[n].predict(filt.x, t0=float(k), dt=1.0, horizon=horizon, n_samples=samples,
                                                 save_freq=horizon, events=["EOL"])
                    t_fc[n] += time.perf_counter() - t
                    toe = np.array([np.inf if e["EOL"] is None else e["EOL"] for e in pred.time_of_event], dtype=float)
                    rul[n][k] = toe - k
    return {"mean": mean, "cov": cov, "t_est": t_est / steps, "rul": rul,
            "t_fc": {n: t_fc[n] / len(forecast_steps) for n in noises}}


def sample_quantiles(v: np.ndarray, q: tuple[float, ...]) -> np.ndarray:
    """Quantiles of RUL samples, ∞ (event not reached within the horizon) kept as ∞ instead of
    the NaN that interpolating against it gives (as prognosis_table's quantiles do)."""
    big = np.finfo(float).max / 4
    out = np.quantile(np.minimum(v, big), q)
    return np.where(out > 1e300, np.inf, out)      # any weight on a clipped ∞ is > 1e300


def best_of(fn, repeats: int) -> tuple[float, float, object]:
    """(wall, CPU) seconds of the fastest of ``repeats`` calls, and the last result."""
    best = (np.inf, np.inf)
    out = None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        out = fn()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        best = min(best, (wall, cpu))
    return best[0], best[1], out


def run_pumpdiag(cfg: Config, y, base, delta, limit: float, level: float, k_one: int, compiled: bool,
                 repeats: int) -> tuple[SeverityRun, Forecast, dict[str, float]]:
    """pumpdiag's filter on every row at once and its forecast of every row-step, as the CLI
    runs them; their times per row-step, and those of one row alone and of one forecast call
    (on row 0, step ``k_one``)."""
    rows, steps = y.shape[:2]
    estimate_severity(cfg, y[:1], base[:1], delta[:1], compiled=compiled)    # compile (or load the cache)
    wall, cpu, run = best_of(lambda: estimate_severity(cfg, y, base, delta, compiled=compiled), repeats)
    wall1, _, _ = best_of(lambda: estimate_severity(cfg, y[:1], base[:1], delta[:1], compiled=compiled), repeats)
    fwall, _, fc = best_of(lambda: forecast(run.s, run.rate, run.cov, limit, level), repeats)
    one = (run.s[:1, k_one:k_one + 1], run.rate[:1, k_one:k_one + 1], run.cov[:1, k_one:k_one + 1])
    calls = 200
    fone, _, _ = best_of(lambda: [forecast(*one, limit, level) for _ in range(calls)], repeats)
    return run, fc, {"step": wall / (rows * steps), "step_cpu": cpu / (rows * steps), "step_one_row": wall1 / steps,
                     "forecast": fone / calls, "forecast_batch": fwall / (rows * steps)}


def metric_rows(config: Config, fault: str, method: str, est: dict, fc: Forecast, cov: np.ndarray, scenario,
                limit: float) -> pd.DataFrame:
    """Per-seed prognosis metrics of one method, as prognosis.csv's known-fault row scores them."""
    rows, steps = est["s"].shape
    onset = scenario.onsets[0]
    valid = np.broadcast_to(np.arange(steps) >= onset, (rows, steps))
    m = prognosis_metrics(config, est, fc, cov, valid, scenario.ramps(range(rows)), onset, scenario.ramp_steps, limit)
    part = pd.DataFrame({"scenario": fault, "fault": fault, "order": 1, "seed": np.arange(rows), "method": method,
                         "alpha_p": np.nan})
    for key in ("valid_steps", "covered_steps", *METRICS):
        part[key] = m[key]
    return part


def fmt_time(seconds: float) -> str:
    if seconds >= 0.1:
        return f"{seconds:.2f} s"
    if seconds >= 1e-4:
        return f"{seconds * 1e3:.2f} ms"
    return f"{seconds * 1e6:.2f} µs"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per fault (default 10; 30 or 100 for more)")
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    parser.add_argument("--faults", default="S1,S2,S3,S4")
    parser.add_argument("--rate-change", type=float, default=1.0,
                        help="c of the single filter ProgPy runs (and pumpdiag's single-filter row); default 1")
    parser.add_argument("--mc-samples", type=int, default=100, help="MonteCarlo samples per forecast (ProgPy's default)")
    parser.add_argument("--mc-noise", choices=("both", "process", "none"), default="both",
                        help="ProgPy's forecast with future process noise, without, or both rows (default)")
    parser.add_argument("--horizon", type=float, default=1000.0, help="MonteCarlo horizon in steps (beyond: RUL ∞)")
    parser.add_argument("--mc-seed", type=int, default=0, help="seed of numpy's global generator (ProgPy samples with it)")
    parser.add_argument("--repeats", type=int, default=3, help="pumpdiag timings: best of this many")
    args = parser.parse_args()
    np.random.seed(args.mc_seed)
    noises = ["process", "none"] if args.mc_noise == "both" else [args.mc_noise]
    config = load_config(args.config)
    single = load_config(args.config, [f"prognosis.rate_change={args.rate_change:g}"])
    faults = [f.strip() for f in args.faults.split(",") if f.strip()]
    level = config.prognosis.interval
    load_before = os.getloadavg()
    started = datetime.datetime.now().astimezone()
    compiled = compiled_loops.enabled()

    labels = {"imm": "pumpdiag IMM", "one": f"pumpdiag single filter (c = {args.rate_change:g})",
              "process": "ProgPy UKF + MC", "none": "ProgPy UKF + MC, no future noise"}
    frames, times, agreement = [], {}, []
    for fault in faults:
        scenario = single_fault(config, fault)
        y, base, delta = rows_for_faults(config, simulate(config, scenario, range(args.seeds)), (fault,))
        rows, steps = y.shape[:2]
        onset, ramp = scenario.onsets[0], scenario.ramp_steps
        limit = limit_severity(config, base[0], delta[0])
        kf = [onset + int(round(f * ramp)) - 1 for f in RUL_FRACTIONS]
        for key, cfg in (("imm", config), ("one", single)):
            run, fc, times[fault, key] = run_pumpdiag(cfg, y, base, delta, limit, level, kf[1], compiled, args.repeats)
            frames.append(metric_rows(config, fault, key, severity_interval(run, level), fc, run.cov, scenario, limit))
            if key == "one":
                single_run = run
        # ProgPy, run by run (its API is one filter, one state at a time)
        runs = [run_progpy(config, single, y[i], base[i], delta[i], limit, kf, noises, args.mc_samples, args.horizon)
                for i in range(rows)]
        mean = np.stack([r["mean"] for r in runs])
        cov = np.stack([r["cov"] for r in runs])
        pp = SeverityRun(mean[..., S], mean[..., RATE], cov[..., S:, S:], np.ones((rows, steps, 1)), mean[:, -1], 0)
        sd = np.sqrt(single_run.cov[..., 0, 0])
        agreement.append((fault, float(np.max(np.abs(pp.s - single_run.s) / sd)),
                          float(np.max(np.abs(pp.cov - single_run.cov) / (sd[..., None, None] ** 2))),
                          float(np.max(np.abs(pp.s - single_run.s)))))
        for n in noises:
            med = np.full((rows, steps), np.nan)
            lo, hi = med.copy(), med.copy()
            for i, r in enumerate(runs):
                for k, v in r["rul"][n].items():
                    med[i, k], lo[i, k], hi[i, k] = sample_quantiles(v, (0.5, 0.5 - level / 2, 0.5 + level / 2))
            frames.append(metric_rows(config, fault, n, severity_interval(pp, level), Forecast(med, lo, hi), pp.cov,
                                      scenario, limit))
            times[fault, n] = {"step": float(np.mean([r["t_est"] for r in runs])),
                               "forecast": float(np.mean([r["t_fc"][n] for r in runs]))}
        print(f"{fault} done ({datetime.datetime.now().astimezone():%H:%M:%S}, load {os.getloadavg()[0]:.2f})",
              file=sys.stderr, flush=True)

    summary = summarise(pd.concat(frames, ignore_index=True)).set_index(["fault", "method"])
    load_after = os.getloadavg()
    methods = ["imm", "one", *noises]
    import filterpy

    print(f"# pumpdiag against ProgPy {progpy.__version__} (filterpy {filterpy.__version__}): severity and RUL "
          f"({started:%Y-%m-%d %H:%M %Z})\n")
    print(f"machine: {platform.system()} {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}, numpy {np.__version__}; load average (1 min) {load_before[0]:.2f} at the "
          f"start, {load_after[0]:.2f} at the end; pumpdiag {pumpdiag_cli.__version__} "
          f"({Path(pumpdiag_cli.__file__).parent}, {'compiled (numba)' if compiled else 'numpy'} path)")
    print(f"runs: {args.config.name}, {args.seeds} seeds × {len(faults)} faults, {steps} steps, the true fault's "
          f"filter from step 0, scored from onset (step {onset}); limit s* = {limit:g}; RUL at steps "
          f"{', '.join(map(str, kf))}; MonteCarlo {args.mc_samples} samples, horizon {args.horizon:g} steps\n")
    header = ["fault", "tool", "severity RMSE", f"{level:.0%} coverage (pooled)",
              *(f"RUL error at {int(f * 100)} %" for f in RUL_FRACTIONS), "per estimation step", "per forecast"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for fault in faults:
        for m in methods:
            r = summary.loc[(fault, m)]
            t = times[fault, m]
            print("| " + " | ".join([fault, labels[m], f"{r['severity_rmse_median']:.4f}", f"{r['coverage_pooled']:.3f}",
                                     *(f"{r[f'rul_error_{int(f * 100)}_median']:.3f}" for f in RUL_FRACTIONS),
                                     fmt_time(t["step"]), fmt_time(t["forecast"])]) + " |")
    print("\nMedians over seeds (RMSE, RUL errors); coverage pooled over seeds × steps from onset. pumpdiag's step: "
          "its batch over the seeds of a fault, per row-step (wall, best of "
          f"{args.repeats}); its forecast: one call on one row-step. ProgPy: per `estimate` / `predict` call.\n")
    header = ["fault", "step: IMM", "step: single", "(one row alone)", "step: ProgPy UKF", "speed-up vs IMM",
              "vs single", "forecast: pumpdiag", "(per element of the batch)", "forecast: ProgPy MC", "speed-up"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for fault in faults:
        imm, one, pp = times[fault, "imm"], times[fault, "one"], times[fault, noises[0]]
        print("| " + " | ".join([fault, fmt_time(imm["step"]), fmt_time(one["step"]), fmt_time(one["step_one_row"]),
                                 fmt_time(pp["step"]), f"{pp['step'] / imm['step']:,.0f}×",
                                 f"{pp['step'] / one['step']:,.0f}×", fmt_time(one["forecast"]),
                                 fmt_time(one["forecast_batch"]), fmt_time(pp["forecast"]),
                                 f"{pp['forecast'] / one['forecast']:,.0f}×"]) + " |")
    print(f"\nForecast speed-up: ProgPy MC ({labels[noises[0]]}) per predict call / pumpdiag's one forecast call. "
          "The single filter's figures; the IMM's forecast is the same function of its outputs.\n")
    print("Same filter (pumpdiag single filter against ProgPy's UKF, every seed and step): largest |Δŝ|/σ_s, "
          "largest |ΔP(s, ṡ)|/σ_s², largest |Δŝ|:")
    for fault, ds, dp, da in agreement:
        print(f"  {fault}: {ds:.1e}, {dp:.1e}, {da:.1e}")
    worst = max(max(ds, dp) for _, ds, dp, _ in agreement)
    if worst >= 1e-8:
        print("NOT the same filter beyond 1e-8. ProgPy's UKF is filterpy's; filterpy before 2.0 does not redraw the "
              "sigma points from P + Q at the end of predict() (pumpdiag does), so it is a slightly different filter.")
    return 0 if worst < 1e-8 else 1


if __name__ == "__main__":
    raise SystemExit(main())
