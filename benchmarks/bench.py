"""Benchmarks of pumpdiag's hot paths, measured side by side in one run.

Run ``python benchmarks/bench.py`` (full sizes, a few minutes at most) or add ``--quick``
(reduced sizes, a smoke test of well under a minute); ``--skip-sweep`` leaves out the
end-to-end ``sweep-alpha`` run. Everything is printed as plain text, one figure per line,
with a summary block at the end. The exit code is 1 if the filterpy agreement check fails.

What is measured, and why:

1. **Fast bank, per filter step.** :func:`pumpdiag_cli.fastbank.run_fast_bank` filters
   every (seed, model) pair of a batch at once. The whole call on 1,000 seeds × 5 models ×
   400 steps is timed (best of 3) and divided by filters × steps, for both of its paths:
   the shared-covariance path the sweeps run (the covariances of an affine measurement
   model do not depend on the data, so they are computed once per model) and the general
   structure-of-arrays UKF used with missing data and model-set restarts.
2. **filterpy, per filter step.** The same filter run one filter at a time through
   filterpy's ``UnscentedKalmanFilter`` (random-walk ``fx``, ``hx`` = pumpdiag's
   ``measure``, the same Q, R, P₀, x₀ and Merwe weights), i.e. what a straightforward
   per-filter implementation costs. It is so slow that a subset of the filters is enough.
   A second variant with the measurement constants precomputed in ``hx`` is also timed,
   so that the ratio is not flattered by the cost of ``measure`` on one point.
3. **Agreement.** Both implementations are the same filter only if their residuals,
   innovation covariances and log-likelihoods agree; they are compared on the filterpy
   subset (the fast bank with ``keep_all=True``) to a relative 1e-8.
4. **Speed-up**: filterpy time / fast-bank time per filter step.
5. **SVM posterior, per sample.** ``posterior`` on 100,000 real residuals of the normal
   model, the other per-step cost of a diagnosis.
6. **Peak memory** of a 1,000-seed fast-bank run, in a fresh process (tracemalloc peak and
   the process's max RSS), against what a full covariance history would need: the bank
   keeps no covariance history, and this shows what that saves.
7. **End-to-end** wall time of ``pumpdiag sweep-alpha`` (4 faults × 1,000 seeds × 21 α_p
   values, 2 jobs) as a subprocess.
8. **The machine**, since every figure above depends on it.

Timings use ``time.perf_counter`` and take the best of a few repeats: the machine is
shared, and the minimum is the least noisy estimate of the cost itself.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import NamedTuple

import numpy as np

from pumpdiag_cli.bank import Tuning, filter_tuning
from pumpdiag_cli.config import Config
from pumpdiag_cli.experiment import ModelSet, single_model_set, train_svm
from pumpdiag_cli.fastbank import FastBankRun, run_fast_bank
from pumpdiag_cli.pump import measure, measurement_model
from pumpdiag_cli.simulate import simulate, single_fault
from pumpdiag_cli.svm import posterior

SCENARIO = "S1"                  # the simulated batch: 100 normal, 200 ramp, 100 full fault
TOLERANCE = 1e-8                 # agreement of filterpy and the fast bank (relative)
TARGET_SPEEDUP = 300.0           # filterpy / fast bank, per filter step
TARGET_SVM_US = 10.0             # posterior cost per sample
TARGET_SWEEP_S = 30.0            # sweep-alpha wall time at the full size, 2 cores
SWEEP_ALPHAS = "0.90:1.00:0.005"  # 21 values
SWEEP_JOBS = 2
SWEEP_TIMEOUT_S = 1800.0
COV_ENTRIES = 3 * 3 + 5 * 5      # P and S per filter step


@dataclass(frozen=True)
class Sizes:
    bank_seeds: int      # fast-bank timing batch (× 5 models)
    filterpy_seeds: int  # filterpy subset (× 5 models), also the agreement subset
    svm_samples: int     # residuals fed to the SVM posterior
    memory_seeds: int    # fast-bank run whose memory is measured
    sweep_seeds: int     # seeds per fault of sweep-alpha
    repeats: int         # best of this many


FULL = Sizes(bank_seeds=1000, filterpy_seeds=2, svm_samples=100_000, memory_seeds=1000, sweep_seeds=1000, repeats=3)
QUICK = Sizes(bank_seeds=200, filterpy_seeds=1, svm_samples=20_000, memory_seeds=200, sweep_seeds=20, repeats=2)


# ------------------------------------------------------------------ output helpers

def line(label: str, value: str) -> None:
    print(f"{label:<58} {value}", flush=True)


def heading(title: str) -> None:
    print(f"\n== {title}", flush=True)


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def best_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """The smallest wall time of ``repeats`` calls of ``fn``, and the last call's result."""
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


# ------------------------------------------------------------------ 8. the machine

def cpu_model() -> str:
    try:
        for row in Path("/proc/cpuinfo").read_text().splitlines():
            if row.lower().startswith("model name"):
                return row.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def report_machine() -> None:
    import filterpy
    import sklearn

    heading("machine")
    line("platform", platform.platform())
    line("python", platform.python_version())
    line("CPU model", cpu_model())
    line("cores (os.cpu_count)", str(os.cpu_count()))
    if hasattr(os, "sched_getaffinity"):
        line("cores usable by this process", str(len(os.sched_getaffinity(0))))
    line("numpy", np.__version__)
    line("scikit-learn", sklearn.__version__)
    line("filterpy", filterpy.__version__)


# ------------------------------------------------------------------ data and the fast bank

class Setup(NamedTuple):
    cfg: Config
    model_set: ModelSet
    tuning: Tuning


def make_setup() -> Setup:
    cfg = Config()
    return Setup(cfg, single_model_set(cfg), filter_tuning(cfg))


def simulate_batch(cfg: Config, n_seeds: int) -> np.ndarray:
    """Noisy measurements (seeds, steps, 5) of the benchmark scenario."""
    return simulate(cfg, single_fault(cfg, SCENARIO), range(n_seeds))


def fast_bank(setup: Setup, y: np.ndarray, keep_all: bool = False) -> FastBankRun:
    return run_fast_bank(y, measurement_model(setup.model_set.thetas, setup.cfg.pump), setup.tuning, keep_all)


BANK_MODES = {
    "shared": "shared covariances (what the pipeline runs without missing data)",
    "general": "general structure-of-arrays UKF (missing data, model-set restarts)",
}


def bench_fast_bank(setup: Setup, y: np.ndarray, repeats: int, mode: str) -> tuple[float, FastBankRun]:
    """Seconds per filter step of the fast bank on the batch ``y``, and its output."""
    models = measurement_model(setup.model_set.thetas, setup.cfg.pump)
    seconds, run = best_time(lambda: run_fast_bank(y, models, setup.tuning, shared=mode == "shared"), repeats)
    n_seeds, steps, _ = y.shape
    filters = n_seeds * setup.model_set.size
    heading(f"1. fast bank, {BANK_MODES[mode]} ({n_seeds} seeds x {setup.model_set.size} models x {steps} steps, "
            f"best of {repeats})")
    line("filters in one batch", f"{filters:,}")
    line("whole run_fast_bank call", f"{seconds:.3f} s")
    per_step = seconds / (filters * steps)
    line("per filter step", f"{per_step * 1e6:.4f} us  ({per_step * 1e9:.0f} ns)")
    line("filter steps per second", f"{1 / per_step:,.0f}")
    return per_step, run


# ------------------------------------------------------------------ 2. filterpy

class FilterOutputs(NamedTuple):
    residual: np.ndarray  # (seeds, steps, models, 5)
    S: np.ndarray         # (seeds, steps, models, 5, 5)
    loglik: np.ndarray    # (seeds, steps, models)


def hx_measure(setup: Setup, theta: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """g(x) exactly as pumpdiag's API offers it: ``measure(x, θ, pump)`` on one point."""
    pump = setup.cfg.pump
    return lambda x: measure(x, theta, pump)


def hx_lean(setup: Setup, theta: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """The same g with its three constants computed once (the arithmetic of the fast bank)."""
    g = measurement_model(theta, setup.cfg.pump)
    flow, gain, offset = float(g.flow_gain), float(g.pressure_gain), float(g.pressure_offset)
    return lambda x: np.array([x[0], x[1], x[2], gain * x[1] + x[2] + offset, flow * x[0]])


def make_ukf(setup: Setup, hx: Callable[[np.ndarray], np.ndarray]):
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    f = setup.cfg.filter
    points = MerweScaledSigmaPoints(3, alpha=f.ukf_alpha, beta=f.ukf_beta, kappa=f.ukf_kappa)
    ukf = UnscentedKalmanFilter(dim_x=3, dim_z=5, dt=1.0, hx=hx, fx=lambda x, dt: x, points=points)
    ukf.x = setup.tuning.x0.copy()
    ukf.P = setup.tuning.P0.copy()
    ukf.Q = setup.tuning.Q.copy()
    ukf.R = setup.tuning.R.copy()
    return ukf


def predict_redraws_sigmas(setup: Setup) -> bool:
    """Whether filterpy's predict() leaves ``sigmas_f`` drawn from the predicted (x̂, P̂).

    pumpdiag's update uses sigma points of P̂ = P + Q. filterpy 2.0.0 redraws them at the
    end of predict(); older releases keep the propagated points of the previous posterior,
    and then the benchmark must redraw them itself to run the same filter.
    """
    ukf = make_ukf(setup, hx_lean(setup, setup.model_set.thetas[0]))
    ukf.predict()
    return bool(np.array_equal(ukf.sigmas_f, ukf.points_fn.sigma_points(ukf.x, ukf.P)))


def run_filterpy(setup: Setup, y: np.ndarray, make_hx, redraw: bool) -> FilterOutputs:
    """Every (seed, model) filter of ``y`` (seeds, steps, 5), one filterpy UKF at a time."""
    n_seeds, steps, n_y = y.shape
    n_models = setup.model_set.size
    out = FilterOutputs(np.empty((n_seeds, steps, n_models, n_y)),
                        np.empty((n_seeds, steps, n_models, n_y, n_y)),
                        np.empty((n_seeds, steps, n_models)))
    for s in range(n_seeds):
        for m, theta in enumerate(setup.model_set.thetas):
            ukf = make_ukf(setup, make_hx(setup, theta))
            for k in range(steps):
                ukf.predict()
                if redraw:
                    ukf.sigmas_f = ukf.points_fn.sigma_points(ukf.x, ukf.P)
                ukf.update(y[s, k])
                out.residual[s, k, m] = ukf.y
                out.S[s, k, m] = ukf.S
                out.loglik[s, k, m] = ukf.log_likelihood
    return out


def bench_filterpy(setup: Setup, y: np.ndarray, repeats: int) -> dict[str, tuple[float, FilterOutputs]]:
    """Seconds per filter step and outputs of the filterpy loop, per ``hx`` variant."""
    n_seeds, steps, _ = y.shape
    filters = n_seeds * setup.model_set.size
    redraw = not predict_redraws_sigmas(setup)
    heading(f"2. filterpy UnscentedKalmanFilter, one filter at a time ({filters} filters x {steps} steps, best of {repeats})")
    line("predict() already redraws sigma points from P + Q",
         "no: redrawn by the benchmark before update()" if redraw else "yes (no redraw needed)")
    results = {}
    line("hx variants", "measure = measure(x, theta, pump); lean = constants precomputed")
    for name, make_hx in (("measure", hx_measure), ("lean", hx_lean)):
        seconds, out = best_time(lambda: run_filterpy(setup, y, make_hx, redraw), repeats)
        per_step = seconds / (filters * steps)
        line(f"per filter step [hx {name}]", f"{per_step * 1e6:.1f} us")
        results[name] = (per_step, out)
    return results


# ------------------------------------------------------------------ 3. agreement

def max_relative_differences(a: FilterOutputs, b: FilterOutputs) -> dict[str, float]:
    """Largest differences, each scaled to its quantity.

    Residuals are scaled by their predicted standard deviation √S_aa, covariance entries by
    √(S_aa S_bb) (off-diagonals can be ~0), log-likelihoods by max(|ℓ|, 1) (ℓ can cross 0).
    """
    var = np.diagonal(b.S, axis1=-2, axis2=-1)
    sd = np.sqrt(var)
    return {
        "residual": float(np.max(np.abs(a.residual - b.residual) / sd)),
        "innovation cov. S": float(np.max(np.abs(a.S - b.S) / (sd[..., :, None] * sd[..., None, :]))),
        "log-likelihood": float(np.max(np.abs(a.loglik - b.loglik) / np.maximum(np.abs(b.loglik), 1.0))),
    }


def check_agreement(setup: Setup, y: np.ndarray, filterpy_runs: dict[str, tuple[float, FilterOutputs]]) -> bool:
    run = fast_bank(setup, y, keep_all=True)
    bank = FilterOutputs(run.residual, run.S, run.loglik)
    heading(f"3. agreement, filterpy vs fast bank (keep_all=True), tolerance {TOLERANCE:g} relative")
    ok = True
    for name, (_, out) in filterpy_runs.items():
        for quantity, diff in max_relative_differences(out, bank).items():
            passed = diff <= TOLERANCE
            ok &= passed
            line(f"max rel. diff {quantity} [hx {name}]", f"{diff:.2e}  {'PASS' if passed else 'FAIL'}")
    # the shared-covariance path returns model 0's residual and every log-likelihood
    shared = run_fast_bank(y, measurement_model(setup.model_set.thetas, setup.cfg.pump), setup.tuning, shared=True)
    _, out = filterpy_runs["measure"]
    scale = np.sqrt(np.diagonal(out.S[:, :, 0], axis1=-2, axis2=-1))
    checks = {
        "residual of model 0 [shared]": np.max(np.abs(shared.residual_normal - out.residual[:, :, 0]) / scale),
        "log-likelihood [shared]": np.max(np.abs(shared.loglik - out.loglik) / np.maximum(np.abs(out.loglik), 1.0)),
    }
    for quantity, diff in checks.items():
        passed = diff <= TOLERANCE
        ok &= passed
        line(f"max rel. diff {quantity}", f"{diff:.2e}  {'PASS' if passed else 'FAIL'}")
    line("agreement", "PASS" if ok else "FAIL")
    return ok


# ------------------------------------------------------------------ 5. SVM posterior

def bench_svm(setup: Setup, residuals: np.ndarray, n_samples: int, repeats: int) -> float:
    """Seconds per sample of the SVM posterior on ``n_samples`` residuals (..., 5)."""
    flat = residuals.reshape(-1, residuals.shape[-1])
    if len(flat) < n_samples:
        raise SystemExit(f"only {len(flat)} residuals for {n_samples} SVM samples: simulate more seeds")
    flat = np.ascontiguousarray(flat[:n_samples])
    start = time.perf_counter()
    model, evaluation = train_svm(setup.cfg, setup.model_set)
    train_s = time.perf_counter() - start
    seconds, _ = best_time(lambda: posterior(model, flat, setup.model_set.size), repeats)
    per_sample = seconds / n_samples
    heading(f"5. SVM posterior ({n_samples:,} residuals of the normal model, best of {repeats})")
    line("training (train_svm, once; not part of the figure)", f"{train_s:.1f} s, held-out accuracy {evaluation.accuracy:.3f}")
    svc = model.named_steps["svm"].calibrated_classifiers_[0].estimator
    line("support vectors", f"{int(svc.n_support_.sum()):,}")
    line("posterior() call", f"{seconds:.3f} s")
    line("per sample", f"{per_sample * 1e6:.2f} us")
    return per_sample


# ------------------------------------------------------------------ 6. memory

def current_rss_bytes() -> int | None:
    try:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def max_rss_bytes() -> int:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss if sys.platform == "darwin" else rss * 1024  # bytes on macOS, KiB on Linux


def memory_probe(n_seeds: int) -> dict[str, int | None]:
    """Run in a fresh process: RSS and tracemalloc peak of one fast-bank run.

    The measurements are made before tracing starts, so the traced peak is what the bank
    itself allocates (its outputs and temporaries).
    """
    setup = make_setup()
    y = simulate_batch(setup.cfg, n_seeds)
    models = measurement_model(setup.model_set.thetas, setup.cfg.pump)
    before = current_rss_bytes()
    run_fast_bank(y, models, setup.tuning)  # untraced: RSS as the pipeline sees it
    max_rss = max_rss_bytes()
    tracemalloc.start()
    run = run_fast_bank(y, models, setup.tuning)
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"rss_before": before, "max_rss": max_rss, "traced_peak": traced_peak, "input": y.nbytes,
            "output": run.loglik.nbytes + run.residual_normal.nbytes}


def bench_memory(n_seeds: int, n_models: int, steps: int) -> tuple[int, int]:
    """Traced peak of a fast-bank run in a fresh process, and the bytes of a full history."""
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        probe = pool.submit(memory_probe, n_seeds).result()
    mb = lambda b: f"{b / 1e6:,.1f} MB" if b is not None else "n/a"  # noqa: E731
    history = n_seeds * n_models * steps * COV_ENTRIES * 8
    heading(f"6. memory of one fast-bank run ({n_seeds} seeds x {n_models} models x {steps} steps, fresh process)")
    line("tracemalloc peak during run_fast_bank", mb(probe["traced_peak"]))
    line("  of which the outputs (loglik, residual_normal)", mb(probe["output"]))
    line("measurements y (input; allocated before, not traced)", mb(probe["input"]))
    line("process RSS before the run (imports + data)", mb(probe["rss_before"]))
    line("process max RSS (resource.getrusage)", mb(probe["max_rss"]))
    line(f"full P and S history ({COV_ENTRIES} x 8 B per filter step)", mb(history))
    return probe["traced_peak"], history


# ------------------------------------------------------------------ 7. sweep-alpha

def pumpdiag_command() -> list[str]:
    script = Path(sys.executable).with_name("pumpdiag")
    if script.exists():
        return [str(script)]
    found = shutil.which("pumpdiag")
    return [found] if found else [sys.executable, "-m", "pumpdiag_cli.cli"]


def bench_sweep(n_seeds: int) -> float | None:
    """Wall time of ``pumpdiag sweep-alpha`` as a subprocess; None if it failed."""
    heading(f"7. end-to-end sweep-alpha ({n_seeds} seeds per fault, alphas {SWEEP_ALPHAS}, {SWEEP_JOBS} jobs)")
    with tempfile.TemporaryDirectory(prefix="pumpdiag-bench-") as tmp:
        cmd = [*pumpdiag_command(), "sweep-alpha", "--seeds", str(n_seeds), "--alphas", SWEEP_ALPHAS,
               "--jobs", str(SWEEP_JOBS), "--out", str(Path(tmp) / "sweep")]
        line("command", shlex.join(cmd))
        start = time.perf_counter()
        try:
            proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            print(f"sweep-alpha: not available (timed out after {SWEEP_TIMEOUT_S:.0f} s)", flush=True)
            return None
        except OSError as exc:  # no such executable: what a shell would report as 127
            print("sweep-alpha: not available (exit code 127)", flush=True)
            line("  reason", str(exc))
            return None
        seconds = time.perf_counter() - start
    if proc.returncode != 0:
        print(f"sweep-alpha: not available (exit code {proc.returncode})", flush=True)
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no stderr)"]
        line("  last stderr line", tail[0][:200])
        return None
    line("wall time", f"{seconds:.1f} s")
    return seconds


# ------------------------------------------------------------------ main

def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="reduced sizes: a smoke test of well under a minute")
    parser.add_argument("--skip-sweep", action="store_true", help="do not run pumpdiag sweep-alpha")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    sizes = QUICK if args.quick else FULL
    print(f"pumpdiag benchmarks ({'quick: reduced sizes, targets are for the full run' if args.quick else 'full sizes'})")
    report_machine()

    setup = make_setup()
    y = simulate_batch(setup.cfg, max(sizes.bank_seeds, sizes.filterpy_seeds))
    steps = y.shape[1]
    banks = {mode: bench_fast_bank(setup, y[:sizes.bank_seeds], sizes.repeats, mode) for mode in BANK_MODES}
    bank_run = banks["shared"][1]
    subset = y[:sizes.filterpy_seeds]
    filterpy_runs = bench_filterpy(setup, subset, sizes.repeats)
    agree = check_agreement(setup, subset, filterpy_runs)

    heading("4. speed-up, filterpy / fast bank per filter step")
    speedups = {(mode, name): per_step / banks[mode][0]
                for mode in BANK_MODES for name, (per_step, _) in filterpy_runs.items()}
    for (mode, name), ratio in speedups.items():
        line(f"speed-up, {mode} bank [hx {name}]",
             f"{ratio:,.0f}x  (target >= {TARGET_SPEEDUP:.0f}x: {verdict(ratio >= TARGET_SPEEDUP)})")

    svm_sample = bench_svm(setup, bank_run.residual_normal, sizes.svm_samples, sizes.repeats)
    traced_peak, history_bytes = bench_memory(sizes.memory_seeds, setup.model_set.size, steps)
    sweep_s = None if args.skip_sweep else bench_sweep(sizes.sweep_seeds)

    heading("summary")
    for mode in BANK_MODES:
        line(f"fast bank per filter step, {mode}",
             f"{banks[mode][0] * 1e9:.0f} ns ({sizes.bank_seeds * setup.model_set.size:,} filters)")
    for name, (per_step, _) in filterpy_runs.items():
        line(f"filterpy per filter step [hx {name}]", f"{per_step * 1e6:.1f} us")
    for (mode, name), ratio in speedups.items():
        line(f"speed-up, {mode} bank [hx {name}] (target >= {TARGET_SPEEDUP:.0f}x)",
             f"{ratio:,.0f}x {verdict(ratio >= TARGET_SPEEDUP)}")
    line(f"agreement with filterpy (relative {TOLERANCE:g})", "PASS" if agree else "FAIL")
    line(f"SVM posterior per sample (target <= {TARGET_SVM_US:g} us)",
         f"{svm_sample * 1e6:.2f} us {verdict(svm_sample * 1e6 <= TARGET_SVM_US)}")
    line(f"fast-bank tracemalloc peak ({sizes.memory_seeds} seeds)",
         f"{traced_peak / 1e6:,.1f} MB (full P, S history: {history_bytes / 1e6:,.0f} MB)")
    if args.skip_sweep:
        line("sweep-alpha", "skipped")
    elif sweep_s is None:
        line("sweep-alpha", "not available")
    else:
        met = verdict(sweep_s < TARGET_SWEEP_S) if sizes.sweep_seeds == FULL.sweep_seeds else "(reduced size)"
        line(f"sweep-alpha, {sizes.sweep_seeds} seeds (target < {TARGET_SWEEP_S:g} s)",
             f"{sweep_s:.1f} s {met}")
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
