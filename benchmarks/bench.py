"""Benchmarks of pumpdiag's hot paths, measured side by side in one run.

Run ``python benchmarks/bench.py`` (full sizes, a few minutes at most) or add ``--quick``
(reduced sizes, a smoke test of well under a minute); ``--skip-sweep`` leaves out the
end-to-end ``sweep-alpha`` run. Everything is printed as plain text, one figure per line,
with a summary block at the end. The exit code is 1 if the filterpy agreement check fails.

What is measured, and why:

1. **Shared bank, per filter step, at B = 100, 5,000 and 100,000 filters** (20, 1,000 and
   20,000 seeds × 5 models × 400 steps): the whole :func:`run_fast_bank` call (what the
   pipeline pays: the steady-state covariances cached by an earlier call, the compiled loop
   loaded, its outputs allocated and first touched in the call; timed by
   ``bench_bank_floor.whole_and_loop``, so it is that script's "whole call", and printed with
   its "reused outputs" (the call as a sweep's chunks make it, into the buffers of the chunk
   before) and "loop only") on the compiled path (numba) and on the
   numpy path, side by side with a plain numpy batched UKF (the reference
   :func:`ukf.ukf_step` over the whole (seeds, models) batch, fewer steps at large B) and,
   with ``--before TREE``, the same call of an older checkout's bank (its whole package, so with its own
   compiled loops, run in a subprocess with only a copy of it on PYTHONPATH: the flat layout
   and the layout by concept alike). ``--bank-only`` runs this section alone.
   The covariance recursion is computed once per process (cached): the first call's
   extra cost is shown on its own line.
2. **filterpy, per filter step.** The same filter run one filter at a time through
   filterpy's ``UnscentedKalmanFilter`` (random-walk ``fx``, ``hx`` = pumpdiag's
   ``measure``, the same Q, R, P₀, x₀ and Merwe weights), i.e. what a straightforward
   per-filter implementation costs. It is so slow that a subset of the filters is enough.
   A second variant with the measurement constants precomputed in ``hx`` is also timed,
   so that the ratio is not flattered by the cost of ``measure`` on one point.
3. **Agreement.** Both implementations are the same filter only if their residuals,
   innovation covariances and log-likelihoods agree; they are compared on the filterpy
   subset (the fast bank with ``keep_all=True``) to a relative 1e-8.
4. **Speed-up**: filterpy time / fast-bank time per filter step, at each B.
5. **The α_p recursion** (Eq. 5 + floor + Eq. 12), 1,000 seeds × the sweep's 21 α_p
   × 400 steps: storing the probabilities (:func:`probability.mm_recursion`) and with
   the metrics folded in (:func:`experiment.sweep_metrics`), compiled against numpy and,
   with ``--before TREE``, against that checkout's compiled loop.
6. **SVM posterior, per sample.** ``posterior`` on 100,000 real residuals of the normal
   model, the other per-step cost of a diagnosis: compiled, numpy and ``--before``.
   Then (6b) the stages of one sweep-alpha chunk of 250 seeds (simulate, bank,
   posterior, recursion + metrics), the last two also with ``--before``.
7. **Peak memory** of a 1,000-seed fast-bank run, in a fresh process (tracemalloc peak and
   the process's max RSS), against what a full covariance history would need.
8. **One run of 1,000,000 steps**, diagnosed in time blocks
   (:func:`experiment.diagnose_blocks`, MM + 2 SVM-MM weights) in a fresh process: wall
   time and the process's max RSS. With ``--before TREE``, the older checkout's one-pass
   bank + recursion on 100,000 steps, for comparison (its memory grows with the steps).
9. **End-to-end** wall time of ``pumpdiag sweep-alpha`` (4 faults × 1,000 seeds × 21 α_p
   values, 2 jobs) as a subprocess, twice with a fresh trained-SVM cache: training the SVM,
   then taking it from the cache.
10. **The machine**, since every figure above depends on it.

In-process timings use this process's CPU time (``time.process_time``; ``--wall`` for
the wall clock) and take the best of a few repeats: the machine is shared, and the minimum
CPU time is the least noisy estimate of the cost itself. BLAS is limited to one thread.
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

import bench_bank_floor  # beside this file: the bank's own benchmark, whose timing section 1 shares
import numpy as np

from pumpdiag_cli import compiled as compiled_loops
from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis.svm import posterior
from pumpdiag_cli.experiments.pipeline import ModelSet, single_model_set, train_svm
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.filters.bank import Tuning, filter_tuning
from pumpdiag_cli.filters.fastbank import FastBankRun, run_fast_bank
from pumpdiag_cli.pump.model import measure, measurement_model

SCENARIO = "S1"                  # the simulated batch: 100 normal, 200 ramp, 100 full fault
TOLERANCE = 1e-8                 # agreement of filterpy and the fast bank (relative)
TARGET_SPEEDUP = 20_000.0        # filterpy / shared bank, per filter step, at B >= 5,000
TARGET_NS = {100: 50.0, 5_000: 5.0, 100_000: 5.0}     # shared bank, ns per filter step (issue 27)
TARGET_SVM_US = 0.4              # posterior cost per sample (compiled path)
TARGET_RECURSION_NS = 15.0       # α_p recursion with the metrics, per seed × α_p × step
TARGET_SWEEP_S = 3.0             # sweep-alpha wall time at the full size, 2 quiet cores
TARGET_LONG_S, TARGET_LONG_MB = 20.0, 500.0   # one run of 1,000,000 steps
LONG_STEPS, LONG_BLOCK, BEFORE_LONG_STEPS = 1_000_000, 20_000, 100_000
SWEEP_ALPHAS = "0.90:1.00:0.005"  # 21 values
SWEEP_JOBS = 2
SWEEP_TIMEOUT_S = 1800.0
COV_ENTRIES = 3 * 3 + 5 * 5      # P and S per filter step
BANK_REPEATS = 7                 # section 1's compiled figure: best of 7, as bench_bank_floor.py


@dataclass(frozen=True)
class Sizes:
    bank_filters: tuple  # B values of the shared-bank timing (filters = seeds × 5 models)
    bank_seeds: int      # fast-bank timing batch (× 5 models) of the general bank
    filterpy_seeds: int  # filterpy subset (× 5 models), also the agreement subset
    svm_samples: int     # residuals fed to the SVM posterior
    memory_seeds: int    # fast-bank run whose memory is measured
    sweep_seeds: int     # seeds per fault of sweep-alpha
    repeats: int         # best of this many
    long_steps: int      # steps of the single long run


FULL = Sizes(bank_filters=(100, 5_000, 100_000), bank_seeds=1000, filterpy_seeds=2, svm_samples=100_000,
             memory_seeds=1000, sweep_seeds=1000, repeats=3, long_steps=LONG_STEPS)
QUICK = Sizes(bank_filters=(100, 1_000), bank_seeds=200, filterpy_seeds=1, svm_samples=20_000, memory_seeds=200,
              sweep_seeds=20, repeats=2, long_steps=50_000)


# ------------------------------------------------------------------ output helpers

def line(label: str, value: str) -> None:
    print(f"{label:<58} {value}", flush=True)


def heading(title: str) -> None:
    print(f"\n== {title}", flush=True)


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


#: The clock of the in-process timings: this process's CPU time by default (the machine is
#: shared, and CPU time leaves out the time the process waited for a core), or wall time
#: with --wall. Every compared figure of one run uses the same clock; the subprocess
#: figures (the long run, sweep-alpha) are always wall time.
CLOCK: dict[str, Callable[[], float]] = {"now": time.process_time, "name": "CPU time"}


def best_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """The smallest time (:data:`CLOCK`) of ``repeats`` calls of ``fn``, and the last result."""
    best, result = float("inf"), None
    now = CLOCK["now"]
    for _ in range(repeats):
        start = now()
        result = fn()
        best = min(best, now() - start)
    return best, result


# ------------------------------------------------------------------ 10. the machine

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
    heading(f"1b. fast bank, {BANK_MODES[mode]} ({n_seeds} seeds x {setup.model_set.size} models x {steps} steps, "
            f"best of {repeats})")
    line("filters in one batch", f"{filters:,}")
    line("whole run_fast_bank call", f"{seconds:.3f} s")
    per_step = seconds / (filters * steps)
    line("per filter step", f"{per_step * 1e6:.4f} us  ({per_step * 1e9:.0f} ns)")
    line("filter steps per second", f"{1 / per_step:,.0f}")
    return per_step, run


#: Run in a subprocess with PYTHONPATH = a copy of an older checkout: its own ``run_fast_bank``
#: (old flat layout or the subpackages) on the inputs of ``inputs.npz``, best of ``repeats``
#: by the parent's clock; writes the seconds (and the outputs, if asked) to ``outputs.npz``.
_BEFORE_CHILD = """
import importlib, sys, time
import numpy as np

def first(*names):
    for name in names:
        try:
            return importlib.import_module(name)
        except ImportError:
            pass
    raise ImportError(names)

folder, repeats, clock, keep = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4] == "1"
fastbank = first("pumpdiag_cli.filters.fastbank", "pumpdiag_cli.fastbank")
bank = first("pumpdiag_cli.filters.bank", "pumpdiag_cli.bank")
ukf = first("pumpdiag_cli.filters.ukf", "pumpdiag_cli.ukf")
pump = first("pumpdiag_cli.pump.model", "pumpdiag_cli.pump")
assert fastbank.__file__.startswith(sys.path[0]), (fastbank.__file__, sys.path[0])   # the older tree's own code
d = np.load(folder + "/inputs.npz")
models = pump.MeasurementModel(d["flow_gain"], d["pressure_gain"], d["pressure_offset"])
tuning = bank.Tuning(d["x0"], d["P0"], d["Q"], d["R"], ukf.UnscentedWeights(d["wm"], d["wc"], float(d["scale"])))
y = d["y"]
now = time.process_time if clock == "cpu" else time.perf_counter
run = fastbank.run_fast_bank(y[:, : min(20, y.shape[1])], models, tuning)   # compiled code and covariances loaded
best = float("inf")
for _ in range(repeats):
    start, wall, cpu = now(), time.perf_counter(), time.process_time()
    run = fastbank.run_fast_bank(y, models, tuning)
    best = min(best, now() - start)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
import resource
out = {"seconds": best, "wall": wall, "cpu": cpu, "max_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}
if keep:
    out.update(loglik=run.loglik, residual_normal=run.residual_normal)
np.savez(folder + "/outputs.npz", **out)
"""


class BeforeTree:
    """An older checkout's bank, measured in a subprocess of its own.

    Its ``pumpdiag_cli`` package is copied to a temporary folder (so that numba's on-disk
    cache of the copy cannot touch the older checkout's) and run with only that folder on
    ``PYTHONPATH``: its modules import each other (relatively, in the old flat layout, or
    absolutely, ``from pumpdiag_cli.filters ...``, in the layout by concept) and both resolve
    to the copy, never to this checkout. The inputs are this checkout's, passed as arrays.
    """

    def __init__(self, tree: Path):
        import atexit

        self.tree = Path(tree)
        self.folder = Path(tempfile.mkdtemp(prefix="pumpdiag-before-"))
        atexit.register(shutil.rmtree, self.folder, True)
        shutil.copytree(self.tree / "pumpdiag_cli", self.folder / "pumpdiag_cli",
                        ignore=shutil.ignore_patterns("__pycache__"))
        (self.folder / "child.py").write_text(_BEFORE_CHILD)

    def run_fast_bank(self, y: np.ndarray, models, tuning: Tuning, repeats: int = 1,
                      outputs: bool = False) -> tuple[float, dict[str, np.ndarray]]:
        """Best time of ``repeats`` calls (this benchmark's clock) and the last call's ``wall``
        and ``cpu`` seconds, the subprocess's ``max_rss`` bytes and, with ``outputs``, its
        ``loglik`` and ``residual_normal``."""
        w = tuning.weights
        np.savez(self.folder / "inputs.npz", y=np.ascontiguousarray(y), x0=tuning.x0, P0=tuning.P0, Q=tuning.Q,
                 R=tuning.R, wm=w.wm, wc=w.wc, scale=w.scale, **models._asdict())
        clock = "cpu" if CLOCK["now"] is time.process_time else "wall"
        env = {**os.environ, "PYTHONPATH": str(self.folder)}
        subprocess.run([sys.executable, str(self.folder / "child.py"), str(self.folder), str(repeats), clock,
                        "1" if outputs else "0"], check=True, env=env, cwd=self.folder)
        with np.load(self.folder / "outputs.npz") as out:
            return float(out["seconds"]), {key: out[key] for key in out.files if key != "seconds"}


def load_before(tree: Path | None) -> BeforeTree | None:
    """The older checkout of ``--before TREE`` (None without it)."""
    return None if tree is None else BeforeTree(tree)


def numpy_batched_ukf(setup: Setup, y: np.ndarray) -> np.ndarray:
    """The reference UKF step (:func:`ukf.ukf_step`) over the whole (seeds, models) batch."""
    from pumpdiag_cli.filters.ukf import ukf_step
    from pumpdiag_cli.pump.model import measure

    n_seeds, steps, _ = y.shape
    thetas = setup.model_set.thetas
    n_models = len(thetas)
    x = np.broadcast_to(setup.tuning.x0, (n_seeds, n_models, 3)).copy()
    P = np.broadcast_to(setup.tuning.P0, (n_seeds, n_models, 3, 3)).copy()
    theta = thetas[:, None, :]
    loglik = np.empty((n_seeds, steps, n_models))
    for k in range(steps):
        res = ukf_step(x, P, y[:, k, None, :], setup.tuning.Q, setup.tuning.R, setup.tuning.weights,
                       lambda chi: measure(chi, theta, setup.cfg.pump))
        x, P = res.x, res.P
        loglik[:, k] = res.loglik
    return loglik


class BankFigures(NamedTuple):
    filters: int
    compiled: float          # s per filter step, whole call, numba path
    numpy_path: float        # the same call on the numpy path (PUMPDIAG_NUMBA=0)
    numpy_ukf: float         # ukf.ukf_step over the batch
    before: float | None     # --before TREE's run_fast_bank
    first_call: float        # s of the first call (covariance recursion computed + compile/load)


def bench_shared_sizes(setup: Setup, filters: tuple, repeats: int, before_tree: Path | None) -> list[BankFigures]:
    """The shared bank at each B, side by side with its numpy path, a numpy batched UKF
    and (optionally) an older checkout."""
    from pumpdiag_cli.filters import fastbank

    models = measurement_model(setup.model_set.thetas, setup.cfg.pump)
    before = load_before(before_tree)
    n_models = setup.model_set.size
    heading(f"1. shared bank (what the sweeps run), per filter step, whole call, best of {repeats} "
            f"(the compiled figures: best of {max(repeats, BANK_REPEATS)}, as bench_bank_floor.py)")
    line("compiled loops available (numba)", "yes" if compiled_loops.enabled() else "NO: numpy path only")
    fastbank._COVARIANCE_CACHE.clear()
    small = simulate_batch(setup.cfg, 20)
    start = time.perf_counter()
    run_fast_bank(small, models, setup.tuning)
    first_call = time.perf_counter() - start
    line("first call (covariance recursion + loading compiled code)", f"{first_call * 1e3:.0f} ms (once per process)")
    out = []
    for B in filters:
        n_seeds = B // n_models
        y = simulate_batch(setup.cfg, n_seeds)
        steps = y.shape[1]
        per = lambda seconds, s=steps: seconds / (n_seeds * n_models * s)  # noqa: E731
        if compiled_loops.enabled() and CLOCK["now"] is time.process_time:
            # the same measurement as bench_bank_floor.py's (same inputs, clock, repeats):
            # whole call (covariances cached, code loaded, outputs allocated), into reused
            # outputs, and loop only
            compiled, reused, loop_only = bench_bank_floor.whole_and_loop(n_seeds, max(repeats, BANK_REPEATS))
        else:
            compiled = per(best_time(lambda: run_fast_bank(y, models, setup.tuning), repeats)[0])
            reused = loop_only = None
        os.environ["PUMPDIAG_NUMBA"] = "0"
        try:
            numpy_path = per(best_time(lambda: run_fast_bank(y, models, setup.tuning), repeats)[0])
        finally:
            os.environ.pop("PUMPDIAG_NUMBA")
        ukf_steps = max(4, min(steps, 400_000 // B))          # its per-step cost is flat in the steps
        numpy_ukf = best_time(lambda: numpy_batched_ukf(setup, y[:, :ukf_steps]), 1 if B > 10_000 else repeats)[0]
        numpy_ukf /= n_seeds * n_models * ukf_steps
        old = None
        if before is not None:
            old = per(before.run_fast_bank(y, models, setup.tuning, repeats)[0])   # same repeats as this one
        fig = BankFigures(B, compiled, numpy_path, numpy_ukf, old, first_call)
        out.append(fig)
        line(f"B = {B:,} ({n_seeds:,} seeds x {n_models} models x {steps} steps)", "")
        target = TARGET_NS.get(B)
        line("  shared bank, compiled (numba)", f"{compiled * 1e9:8.1f} ns" + (
            f"  (target <= {target:g} ns: {verdict(compiled * 1e9 <= target)})" if target else ""))
        if loop_only is not None:
            line("  the same call into reused outputs (as a sweep's chunks)", f"{reused * 1e9:8.1f} ns")
            line("  of which the compiled loop alone (preallocated outputs)", f"{loop_only * 1e9:8.1f} ns")
        line("  shared bank, numpy path", f"{numpy_path * 1e9:8.1f} ns  ({numpy_path / compiled:.1f}x the compiled)")
        line(f"  numpy batched UKF (ukf_step over the batch, {ukf_steps} steps)",
             f"{numpy_ukf * 1e9:8.1f} ns  ({numpy_ukf / compiled:,.0f}x the compiled)")
        if old is not None:
            line(f"  before ({before_tree})", f"{old * 1e9:8.1f} ns  ({old / compiled:.1f}x the compiled)")
    return out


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


# ------------------------------------------------------------------ 5. the α_p recursion

def load_before_module(tree: Path | None, name: str):
    """An older checkout's ``pumpdiag_cli/<name>.py``, loaded beside this checkout's (its
    relative imports resolve to this checkout's modules); None without ``--before``.

    It is loaded from a temporary copy: numba caches compiled code beside the source file
    under the module's name, and a cache written under this benchmark's name would break
    the older checkout's own runs."""
    if tree is None or not (Path(tree) / "pumpdiag_cli" / f"{name}.py").is_file():
        return None   # an older checkout without this module (kernels.py came with the compiled loops)
    import atexit
    import importlib.util

    copy = Path(tempfile.mkdtemp(prefix="pumpdiag-before-")) / f"{name}.py"
    atexit.register(shutil.rmtree, copy.parent, True)
    shutil.copyfile(Path(tree) / "pumpdiag_cli" / f"{name}.py", copy)
    spec = importlib.util.spec_from_file_location(f"pumpdiag_cli._before_{name}", copy)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module       # numba's on-disk cache finds the module by name
    spec.loader.exec_module(module)
    return module


def sweep_alphas() -> np.ndarray:
    """The α_p of ``sweep-alpha --alphas 0.90:1.00:0.005`` (21 values, 1 among them)."""
    from pumpdiag_cli.config import alpha_grid

    return np.array(alpha_grid(0.90, 1.00, 0.005))


class RecursionFigures(NamedTuple):
    compiled: float          # s per seed × α_p × step
    numpy_path: float
    before: float | None     # --before TREE's compiled loop


def bench_recursion(setup: Setup, loglik: np.ndarray, p_svm: np.ndarray, repeats: int,
                    before_tree: Path | None) -> dict[str, RecursionFigures]:
    """ns per (seed × α_p × step) of the recursion: compiled, numpy and (with --before)
    the older checkout's compiled loop, storing the probabilities and with the metrics
    folded in, at the sweep's 21 α_p."""
    from pumpdiag_cli.diagnosis.probability import initial_prior, mm_recursion
    from pumpdiag_cli.experiments.pipeline import sweep_metrics

    alphas = sweep_alphas()
    n_seeds, steps, m = loglik.shape
    rows = n_seeds * len(alphas) * steps
    d = setup.cfg.diagnosis
    before = load_before_module(before_tree, "kernels")
    lead = (n_seeds, len(alphas))
    prior = np.broadcast_to(initial_prior(m, d.floor), (*lead, m))
    jobs = {
        "mm_recursion (probabilities stored)": (
            lambda: mm_recursion(loglik, d.floor, p_svm, alphas, d.feedback),
            before and (lambda: before.recursion(loglik, p_svm, np.broadcast_to(alphas, lead), d.floor, d.feedback,
                                                 prior))),
        "sweep_metrics (metrics folded in)": (
            lambda: sweep_metrics(setup.cfg, loglik, p_svm, alphas, 1, 100, 200),
            before and (lambda: before.recursion_metrics(loglik, p_svm, alphas, d.floor, d.feedback, 1, 100,
                                                         d.threshold))),
    }
    heading(f"5. the alpha_p recursion ({n_seeds} seeds x {len(alphas)} alpha_p x {steps} steps, best of {repeats})")
    line("compiled loops available (numba)", "yes" if compiled_loops.enabled() else "NO: numpy path only")
    out = {}
    for name, (job, old_job) in jobs.items():
        job()   # compile or load first
        compiled = best_time(job, repeats)[0] / rows
        os.environ["PUMPDIAG_NUMBA"] = "0"
        try:
            numpy_path = best_time(job, repeats)[0] / rows
        finally:
            os.environ.pop("PUMPDIAG_NUMBA")
        old = None
        if old_job is not None:
            old_job()
            old = best_time(old_job, repeats)[0] / rows
        met = f"  (target <= {TARGET_RECURSION_NS:g} ns: {verdict(compiled * 1e9 <= TARGET_RECURSION_NS)})" \
            if name.startswith("sweep") else ""
        line(f"{name}, compiled", f"{compiled * 1e9:.1f} ns per seed x alpha x step{met}")
        line(f"{name}, numpy", f"{numpy_path * 1e9:.1f} ns  ({numpy_path / compiled:.1f}x the compiled)")
        if old is not None:
            line(f"{name}, before ({before_tree})", f"{old * 1e9:.1f} ns  ({old / compiled:.1f}x the compiled)")
        out[name] = RecursionFigures(compiled, numpy_path, old)
    return out


# ------------------------------------------------------------------ 6. SVM posterior

class SvmFigures(NamedTuple):
    compiled: float          # s per sample (the numpy path where numba is missing)
    numpy_path: float
    before: float | None     # --before TREE's posterior


def bench_svm(setup: Setup, model, residuals: np.ndarray, n_samples: int, repeats: int,
              before_tree: Path | None) -> SvmFigures:
    """Seconds per sample of the SVM posterior on ``n_samples`` residuals (..., 5):
    compiled, numpy and (with --before) the older checkout's ``posterior``."""
    from pumpdiag_cli.diagnosis.svm import posterior_model

    flat = residuals.reshape(-1, residuals.shape[-1])
    if len(flat) < n_samples:
        raise SystemExit(f"only {len(flat)} residuals for {n_samples} SVM samples: simulate more seeds")
    flat = np.ascontiguousarray(flat[:n_samples])
    arrays = posterior_model(model)
    n_states = setup.model_set.size
    posterior(arrays, flat[:10], n_states)   # compile or load first
    seconds = best_time(lambda: posterior(arrays, flat, n_states), repeats)[0]
    os.environ["PUMPDIAG_NUMBA"] = "0"
    try:
        numpy_s = best_time(lambda: posterior(arrays, flat, n_states), repeats)[0]
    finally:
        os.environ.pop("PUMPDIAG_NUMBA")
    before = load_before_module(before_tree, "svm")
    old = None
    if before is not None:
        old_model = before.posterior_model(model) if hasattr(before, "posterior_model") else model
        old = best_time(lambda: before.posterior(old_model, flat, n_states), repeats)[0]
    heading(f"6. SVM posterior ({n_samples:,} residuals of the normal model, best of {repeats})")
    line("compiled loops available (numba)", "yes" if compiled_loops.enabled() else "NO: numpy path only")
    line("support vectors", f"{len(arrays.support):,}")
    per = seconds / n_samples
    line("posterior() call, compiled", f"{seconds:.3f} s")
    line("per sample, compiled", f"{per * 1e6:.3f} us  (target <= {TARGET_SVM_US:g} us: "
                                 f"{verdict(per * 1e6 <= TARGET_SVM_US)})")
    line("per sample, numpy path", f"{numpy_s / n_samples * 1e6:.3f} us  ({numpy_s / seconds:.1f}x the compiled)")
    if old is not None:
        line(f"per sample, before ({before_tree})", f"{old / n_samples * 1e6:.3f} us  ({old / seconds:.1f}x the compiled)")
    return SvmFigures(per, numpy_s / n_samples, None if old is None else old / n_samples)


# ------------------------------------------------------------------ 6b. one sweep chunk

CHUNK_SEEDS = 250   # what sweep-alpha gives one task


def bench_chunk(setup: Setup, model, repeats: int, before_tree: Path | None) -> dict[str, tuple[float, float | None]]:
    """The stages of one sweep-alpha chunk (250 seeds × 400 steps, the sweep's 21 α_p) in
    this process: simulation, filter bank, SVM posterior, recursion with the metrics; the
    last two also with --before TREE's modules. Returns {stage: (seconds, before)}."""
    from pumpdiag_cli.diagnosis.svm import posterior_model
    from pumpdiag_cli.experiments.pipeline import filter_model_set, svm_features, sweep_metrics

    cfg = setup.cfg
    alphas = sweep_alphas()
    seeds = range(CHUNK_SEEDS)
    scenario = single_fault(cfg, SCENARIO)
    y = simulate(cfg, scenario, seeds)
    bank = filter_model_set(cfg, y, setup.model_set)
    features = svm_features(cfg, bank.residual_normal)
    arrays = posterior_model(model)
    n_states = setup.model_set.size
    p_svm = posterior(arrays, features, n_states)
    d = cfg.diagnosis
    old_svm, old_kernels = load_before_module(before_tree, "svm"), load_before_module(before_tree, "kernels")
    old_arrays = None if old_svm is None else (
        old_svm.posterior_model(model) if hasattr(old_svm, "posterior_model") else model)
    stages = {
        "simulate": (lambda: simulate(cfg, scenario, seeds), None),
        "filter bank": (lambda: filter_model_set(cfg, y, setup.model_set), None),
        "SVM posterior": (lambda: posterior(arrays, features, n_states),
                          old_svm and (lambda: old_svm.posterior(old_arrays, features, n_states))),
        "alpha_p recursion + metrics": (
            lambda: sweep_metrics(cfg, bank.loglik, p_svm, alphas, 1, 100, 200),
            old_kernels and (lambda: old_kernels.recursion_metrics(bank.loglik, p_svm, alphas, d.floor, d.feedback,
                                                                   1, 100, d.threshold))),
    }
    heading(f"6b. one sweep-alpha chunk ({CHUNK_SEEDS} seeds x {y.shape[1]} steps x {len(alphas)} alpha_p, "
            f"best of {repeats})")
    out = {}
    for name, (job, old_job) in stages.items():
        job()
        seconds = best_time(job, repeats)[0]
        old = None
        if old_job is not None:
            old_job()
            old = best_time(old_job, repeats)[0]
        out[name] = (seconds, old)
        line(name, f"{seconds:.3f} s" + ("" if old is None else f"  (before {old:.3f} s, {old / seconds:.1f}x)"))
    total, old_total = sum(v for v, _ in out.values()), None
    if before_tree is not None:
        old_total = sum(o if o is not None else v for v, o in out.values())
    line("sum of the stages", f"{total:.3f} s" + ("" if old_total is None else f"  (before {old_total:.3f} s)"))
    return out


# ------------------------------------------------------------------ 7. memory

def current_rss_bytes() -> int | None:
    try:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def max_rss_bytes() -> int:
    """Peak resident memory of this process.

    On Linux, VmHWM of /proc/self/status: ``ru_maxrss`` survives the exec of a spawned
    child and would report the parent's peak. Elsewhere ``ru_maxrss``.
    """
    try:
        for row in Path("/proc/self/status").read_text().splitlines():
            if row.startswith("VmHWM:"):
                return int(row.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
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
    heading(f"7. memory of one fast-bank run ({n_seeds} seeds x {n_models} models x {steps} steps, fresh process)")
    line("tracemalloc peak during run_fast_bank", mb(probe["traced_peak"]))
    line("  of which the outputs (loglik, residual_normal)", mb(probe["output"]))
    line("measurements y (input; allocated before, not traced)", mb(probe["input"]))
    line("process RSS before the run (imports + data)", mb(probe["rss_before"]))
    line("process max RSS (VmHWM)", mb(probe["max_rss"]))
    line(f"full P and S history ({COV_ENTRIES} x 8 B per filter step)", mb(history))
    return probe["traced_peak"], history


# ------------------------------------------------------------------ 8. one long run

def long_run_probe(steps: int, block: int, before_tree: str | None) -> dict[str, float]:
    """Run in a fresh process: diagnose one run of ``steps`` steps; wall time and max RSS.

    The measurements are a normal stretch, then fault S1 at full size from the middle on
    (clean g(x₀, θ) × (1 + σ ε), noise from a keyed generator). With ``before_tree`` the
    older checkout's bank and the numpy recursion run in one pass instead of in blocks.
    """
    from pumpdiag_cli.experiments.pipeline import diagnose_blocks
    from pumpdiag_cli.experiments.simulate import generator
    from pumpdiag_cli.pump.model import measure, operating_state

    setup = make_setup()
    cfg, ms = setup.cfg, setup.model_set
    model, _ = train_svm(cfg, ms)
    clean = measure(operating_state(cfg.pump), ms.thetas[[0, 1]], cfg.pump)           # S0, S1
    noise = generator(cfg.monte_carlo.base_seed, "bench-long-run", 0)

    def measurements(first: int, n: int) -> np.ndarray:
        """Steps first … first + n − 1 (one keyed stream drawn in order: any block size gives
        the same numbers)."""
        k = np.arange(first, first + n)[None, :, None]
        return np.where(k < steps // 2, clean[0], clean[1]) * (1 + cfg.noise.relative_sigma * noise.standard_normal((1, n, 5)))

    alphas = [0.98, 0.95]
    rss_before = max_rss_bytes()
    start, cpu_start = time.perf_counter(), time.process_time()
    if before_tree is None:   # the measurements are made block by block too: memory flat in the steps
        decided = 0
        blocks = (measurements(k, min(block, steps - k)) for k in range(0, steps, block))
        for part in diagnose_blocks(cfg, blocks, ms, model, alphas, block_steps=block):
            decided += int((part.diagnosis.p_mm.max(axis=-1) > cfg.diagnosis.threshold).sum())  # then dropped
        y_bytes = block * 5 * 8
    else:
        y = measurements(0, steps)
        y_bytes = y.nbytes
        from pumpdiag_cli.diagnosis.probability import fused_recursion
        from pumpdiag_cli.diagnosis.svm import posterior

        # the older bank in its own process, on its numpy path: its call's wall and CPU time
        # replace this process's for that part (the subprocess's start-up is not counted)
        spawn = time.perf_counter()
        os.environ["PUMPDIAG_NUMBA"] = "0"
        _, bank = load_before(Path(before_tree)).run_fast_bank(
            y, measurement_model(ms.thetas, cfg.pump), setup.tuning, outputs=True)
        start += time.perf_counter() - spawn - float(bank["wall"])
        cpu_start -= float(bank["cpu"])
        p_svm = posterior(model, bank["residual_normal"], ms.size)
        rec = fused_recursion(bank["loglik"][:, None], cfg.diagnosis.floor, p_svm[:, None], np.array([1.0, *alphas]))
        decided = int((rec.p_fused[:, 0].max(axis=-1) > cfg.diagnosis.threshold).sum())
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    max_rss = max(max_rss_bytes(), int(bank["max_rss"])) if before_tree is not None else max_rss_bytes()
    return {"seconds": seconds, "cpu": cpu, "max_rss": max_rss, "rss_before": rss_before, "decided": decided,
            "input": y_bytes}


def bench_long_run(steps_list: list[int], before_tree: Path | None) -> dict[str, dict[str, float]]:
    shown = " and ".join(f"{n:,}" for n in steps_list)
    heading(f"8. one run of {shown} steps (1 seed x 5 models, MM + 2 SVM-MM weights), fresh process each")
    out = {}
    runs = [(f"after {n}", n, None) for n in steps_list]
    runs += [("before", BEFORE_LONG_STEPS, str(before_tree))] if before_tree else []
    for label, n_steps, tree in runs:
        with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
            probe = pool.submit(long_run_probe, n_steps, LONG_BLOCK, tree).result()
        out[label] = probe
        how = f"in blocks of {LONG_BLOCK:,} steps" if tree is None else f"one pass, {tree}"
        line(f"{label.split()[0]}: {n_steps:,} steps, {how}",
             f"{probe['seconds']:.1f} s wall ({probe['cpu']:.1f} s CPU, {probe['seconds'] / n_steps * 1e6:.2f} us a step), "
             f"max RSS {probe['max_rss'] / 1e6:,.0f} MB")
        line("  of which before the run (imports, data, SVM)", f"{probe['rss_before'] / 1e6:,.0f} MB")
        if tree is not None:
            line(f"  scaled to {steps_list[0]:,} steps (linear)",
                 f"{probe['seconds'] * steps_list[0] / n_steps:.0f} s wall "
                 f"({probe['cpu'] * steps_list[0] / n_steps:.0f} s CPU)")
    afters = [out[f"after {n}"] for n in steps_list]
    if len(afters) > 1:
        line(f"max RSS at {steps_list[-1]:,} / at {steps_list[0]:,} steps",
             f"{afters[-1]['max_rss'] / afters[0]['max_rss']:.2f} (1.00: memory flat in the steps)")
    return out


# ------------------------------------------------------------------ 9. sweep-alpha

def pumpdiag_command() -> list[str]:
    script = Path(sys.executable).with_name("pumpdiag")
    if script.exists():
        return [str(script)]
    found = shutil.which("pumpdiag")
    return [found] if found else [sys.executable, "-m", "pumpdiag_cli.cli.app"]


def bench_sweep(n_seeds: int) -> dict[str, float] | None:
    """Wall times of ``pumpdiag sweep-alpha`` as a subprocess, run twice with a fresh
    trained-SVM cache: {"trained": the first run, which trains the SVM; "cached": the
    second, which takes it from the cache}; None if a run failed."""
    heading(f"9. end-to-end sweep-alpha ({n_seeds} seeds per fault, alphas {SWEEP_ALPHAS}, {SWEEP_JOBS} jobs)")
    times = {}
    with tempfile.TemporaryDirectory(prefix="pumpdiag-bench-") as tmp:
        env = {**os.environ, "PUMPDIAG_CACHE_DIR": str(Path(tmp) / "cache")}
        for kind in ("trained", "cached"):
            cmd = [*pumpdiag_command(), "sweep-alpha", "--seeds", str(n_seeds), "--alphas", SWEEP_ALPHAS,
                   "--jobs", str(SWEEP_JOBS), "--out", str(Path(tmp) / kind)]
            if kind == "trained":
                line("command", shlex.join(cmd))
            start = time.perf_counter()
            try:
                proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S, env=env)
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
            times[kind] = seconds
            line(f"wall time, SVM {kind}", f"{seconds:.2f} s")
    return times


# ------------------------------------------------------------------ main

def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="reduced sizes: a smoke test of well under a minute")
    parser.add_argument("--skip-sweep", action="store_true", help="do not run pumpdiag sweep-alpha")
    parser.add_argument("--skip-long", action="store_true", help="do not run the 1,000,000-step run")
    parser.add_argument("--long-steps", type=lambda text: [int(float(v)) for v in text.split(",")], default=None,
                        metavar="N[,N...]", help="steps of the long run(s), e.g. 1e6,1e7 (memory flat: same max RSS)")
    parser.add_argument("--long-only", action="store_true", help="run only the long run(s)")
    parser.add_argument("--wall", action="store_true", help="time with the wall clock instead of the CPU time")
    parser.add_argument("--before", type=Path, default=None, metavar="TREE",
                        help="an older checkout (e.g. from `git archive`; the flat layout or the one by concept) whose "
                             "bank is timed beside this one, in a subprocess of its own; of a flat-layout tree also its "
                             "kernels.py (the alpha_p recursion) and svm.py (the posterior)")
    parser.add_argument("--bank-only", action="store_true",
                        help="run only section 1, the shared bank at each B (with --before: side by side)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    sizes = QUICK if args.quick else FULL
    if args.wall:
        CLOCK.update(now=time.perf_counter, name="wall time")
    print(f"pumpdiag benchmarks ({'quick: reduced sizes, targets are for the full run' if args.quick else 'full sizes'})")
    report_machine()
    line("clock of the in-process timings", f"{CLOCK['name']} (best of a few repeats); BLAS limited to 1 thread")
    try:   # one BLAS thread, as in the sweep workers: CPU time then counts no idle spinning
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:
        pass

    if args.long_only:
        bench_long_run(args.long_steps or [sizes.long_steps], args.before)
        return 0
    setup = make_setup()
    shared = bench_shared_sizes(setup, sizes.bank_filters, sizes.repeats, args.before)
    if args.bank_only:
        return 0
    y = simulate_batch(setup.cfg, max(sizes.bank_seeds, sizes.filterpy_seeds))
    general_step, _ = bench_fast_bank(setup, y[:sizes.bank_seeds], sizes.repeats, "general")
    bank_run = fast_bank(setup, y[:sizes.bank_seeds])
    steps = y.shape[1]
    subset = y[:sizes.filterpy_seeds]
    filterpy_runs = bench_filterpy(setup, subset, sizes.repeats)
    agree = check_agreement(setup, subset, filterpy_runs)

    heading("4. speed-up, filterpy / fast bank per filter step")
    speedups = {}
    for fig in shared:
        for name, (per_step, _) in filterpy_runs.items():
            speedups[fig.filters, name] = per_step / fig.compiled
            target = f"target >= {TARGET_SPEEDUP:,.0f}x: {verdict(per_step / fig.compiled >= TARGET_SPEEDUP)}" \
                if fig.filters >= 5_000 else "no target at this B"
            line(f"speed-up, shared bank, B = {fig.filters:,} [hx {name}]", f"{per_step / fig.compiled:,.0f}x  ({target})")
    for name, (per_step, _) in filterpy_runs.items():
        line(f"speed-up, general bank [hx {name}]", f"{per_step / general_step:,.0f}x")

    start = time.perf_counter()
    model, evaluation = train_svm(setup.cfg, setup.model_set)
    line("SVM training (train_svm, once; not part of any figure)",
         f"{time.perf_counter() - start:.1f} s, held-out accuracy {evaluation.accuracy:.3f}")
    p_svm = posterior(model, bank_run.residual_normal, setup.model_set.size)
    recursion = bench_recursion(setup, bank_run.loglik, p_svm, sizes.repeats, args.before)
    svm = bench_svm(setup, model, bank_run.residual_normal, sizes.svm_samples, sizes.repeats, args.before)
    chunk = bench_chunk(setup, model, sizes.repeats, args.before)
    traced_peak, history_bytes = bench_memory(sizes.memory_seeds, setup.model_set.size, steps)
    long_steps = args.long_steps or [sizes.long_steps]
    long_run = None if args.skip_long else bench_long_run(long_steps, args.before)
    sweep_s = None if args.skip_sweep else bench_sweep(sizes.sweep_seeds)

    heading("summary")
    for fig in shared:
        target = TARGET_NS.get(fig.filters)
        met = f" (target <= {target:g} ns: {verdict(fig.compiled * 1e9 <= target)})" if target else ""
        before = f"; before {fig.before * 1e9:,.0f} ns ({fig.before / fig.compiled:.1f}x)" if fig.before else ""
        line(f"shared bank per filter step, B = {fig.filters:,}",
             f"{fig.compiled * 1e9:.1f} ns{met}; numpy path {fig.numpy_path * 1e9:.0f} ns; "
             f"numpy batched UKF {fig.numpy_ukf * 1e9:,.0f} ns{before}")
    line("general bank per filter step", f"{general_step * 1e9:.0f} ns ({sizes.bank_seeds * setup.model_set.size:,} filters)")
    for name, (per_step, _) in filterpy_runs.items():
        line(f"filterpy per filter step [hx {name}]", f"{per_step * 1e6:.1f} us")
    for (B, name), ratio in speedups.items():
        line(f"speed-up over filterpy, B = {B:,} [hx {name}]", f"{ratio:,.0f}x")
    line(f"agreement with filterpy (relative {TOLERANCE:g})", "PASS" if agree else "FAIL")
    for name, fig in recursion.items():
        before = "" if fig.before is None else f"; before {fig.before * 1e9:.1f} ns ({fig.before / fig.compiled:.1f}x)"
        met = f" {verdict(fig.compiled * 1e9 <= TARGET_RECURSION_NS)}" if name.startswith("sweep") else ""
        line(f"{name}" + (f" (target <= {TARGET_RECURSION_NS:g} ns)" if met else ""),
             f"{fig.compiled * 1e9:.1f} ns compiled{met}, {fig.numpy_path * 1e9:.1f} ns numpy "
             f"({fig.numpy_path / fig.compiled:.1f}x){before}")
    before = "" if svm.before is None else f"; before {svm.before * 1e6:.2f} us ({svm.before / svm.compiled:.1f}x)"
    line(f"SVM posterior per sample (target <= {TARGET_SVM_US:g} us)",
         f"{svm.compiled * 1e6:.3f} us {verdict(svm.compiled * 1e6 <= TARGET_SVM_US)}, numpy path "
         f"{svm.numpy_path * 1e6:.2f} us{before}")
    line(f"sweep chunk ({CHUNK_SEEDS} seeds), posterior + recursion",
         f"{chunk['SVM posterior'][0] + chunk['alpha_p recursion + metrics'][0]:.3f} s" + (
             "" if chunk["SVM posterior"][1] is None or chunk["alpha_p recursion + metrics"][1] is None else
             f"; before {chunk['SVM posterior'][1] + chunk['alpha_p recursion + metrics'][1]:.3f} s"))
    line(f"fast-bank tracemalloc peak ({sizes.memory_seeds} seeds)",
         f"{traced_peak / 1e6:,.1f} MB (full P, S history: {history_bytes / 1e6:,.0f} MB)")
    if long_run is not None:
        for n in long_steps:
            after = long_run[f"after {n}"]
            ok = after["seconds"] <= TARGET_LONG_S and after["max_rss"] / 1e6 <= TARGET_LONG_MB
            judged = verdict(ok) if n == LONG_STEPS else "(memory target only)" if n > LONG_STEPS else "(reduced size)"
            line(f"one run of {n:,} steps (target at {LONG_STEPS:,}: <= {TARGET_LONG_S:g} s, <= {TARGET_LONG_MB:g} MB)",
                 f"{after['seconds']:.1f} s wall ({after['cpu']:.1f} s CPU), {after['max_rss'] / 1e6:,.0f} MB max RSS "
                 f"{judged}")
        if "before" in long_run:
            b = long_run["before"]
            line(f"  before, {BEFORE_LONG_STEPS:,} steps in one pass",
                 f"{b['seconds']:.1f} s wall ({b['cpu']:.1f} s CPU), {b['max_rss'] / 1e6:,.0f} MB max RSS")
    if args.skip_sweep:
        line("sweep-alpha", "skipped")
    elif sweep_s is None:
        line("sweep-alpha", "not available")
    else:
        for kind, seconds in sweep_s.items():
            met = verdict(seconds <= TARGET_SWEEP_S) if sizes.sweep_seeds == FULL.sweep_seeds else "(reduced size)"
            line(f"sweep-alpha, {sizes.sweep_seeds} seeds, SVM {kind} (target <= {TARGET_SWEEP_S:g} s)",
                 f"{seconds:.2f} s {met}")
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
