"""The shared bank against its floor: a minimal, independent timing of the same filters.

``bench.py`` times what the pipeline pays for a call of :func:`run_fast_bank`. This script
takes that call apart, on the same inputs (the default config's single-fault model set, 5
models, scenario S1, 400 steps, B = 100 / 5,000 / 100,000 filters = 20 / 1,000 / 20,000
seeds × 5 models), and times, per filter step (seed × step × model):

* ``whole call``: ``run_fast_bank(y, models, tuning)`` as a single diagnosis calls it, with
  the steady-state covariances already cached in the process (as in every call after a
  process's first) and the compiled code loaded; its outputs allocated in fresh memory and
  first touched by the call (page faults and the kernel's zeroing of every page: one
  block of 2 MB huge pages from 4 MB of outputs on, see ``bank_kernels.output_block``).
  ``bench.py --bank-only`` reports this figure, measured by the same function
  (:func:`whole_and_loop`);
* ``whole call, reused outputs``: the same call with ``out=`` buffers reused from the call
  before (``bank_kernels.OutputBuffers``), as a sweep's worker calls it chunk after chunk:
  covariances cached, code loaded, no fresh pages;
* ``first call``: the same in a fresh process, so with the covariance recursion computed,
  numba imported and the compiled loop loaded from its disk cache (a one-off per process,
  printed in ms, not per step);
* ``loop only``: the compiled loop (:func:`bank_kernels._shared_means`) on preallocated,
  already touched outputs (one block, as the call's: :func:`outputs`): no covariance
  recursion, no allocation, no Python around it;
* ``C floor``: the same maths as a plain C loop (one seed at a time, steps, models; no
  blocking), compiled with ``cc -O3 -march=native -ffp-contract=off`` (no fused
  multiply-add, so that the arithmetic is numba's, operation by operation) and called
  through ctypes on the same preallocated outputs;
* ``C floor, lanes``: the C loop with the seeds in blocks of 8 on the innermost axis
  (what the compiled loop does), so that each operation covers 8 filters.

Every variant's log-likelihoods and residuals are checked against the numpy reference
(:func:`bank_kernels.shared_means_numpy`) to 1e-12; the script exits 1 if one differs.
Timings are CPU time (``time.process_time``), best of ``--repeats``; run it on a quiet
machine for absolute figures, and read the ratios on a loaded one.

    PYTHONPATH=. python benchmarks/bench_bank_floor.py [--sizes 100,5000,100000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

C_SOURCE = r"""
#include <math.h>
#include <stdint.h>

/* one seed at a time: y (S, T, 5), x (S, M, 3), H (M, 5, 3), b (M, 5), gains (R, M, 3, 5),
   whiten (R, M, 5, 5), logdet (R, M), row (T); loglik (S, T, M), res0 (S, T, 5) */
double plain(const double *y, int64_t S, int64_t T, int64_t M, const double *H, const double *b,
             const double *gains, const double *whiten, const double *logdet, const int64_t *row,
             double *x, double *loglik, double *res0, double c)
{
    double total = 0.0;
    for (int64_t s = 0; s < S; s++) {
        for (int64_t k = 0; k < T; k++) {
            const double *yk = y + (s * T + k) * 5;
            const int64_t r = row[k];
            for (int64_t m = 0; m < M; m++) {
                const double *h = H + m * 15, *bb = b + m * 5;
                const double *K = gains + (r * M + m) * 15, *V = whiten + (r * M + m) * 25;
                double *xm = x + (s * M + m) * 3;
                double x0 = xm[0], x1 = xm[1], x2 = xm[2];
                double e0 = yk[0] - (h[0] * x0 + h[1] * x1 + h[2] * x2 + bb[0]);
                double e1 = yk[1] - (h[3] * x0 + h[4] * x1 + h[5] * x2 + bb[1]);
                double e2 = yk[2] - (h[6] * x0 + h[7] * x1 + h[8] * x2 + bb[2]);
                double e3 = yk[3] - (h[9] * x0 + h[10] * x1 + h[11] * x2 + bb[3]);
                double e4 = yk[4] - (h[12] * x0 + h[13] * x1 + h[14] * x2 + bb[4]);
                xm[0] = x0 + (K[0] * e0 + K[1] * e1 + K[2] * e2 + K[3] * e3 + K[4] * e4);
                xm[1] = x1 + (K[5] * e0 + K[6] * e1 + K[7] * e2 + K[8] * e3 + K[9] * e4);
                xm[2] = x2 + (K[10] * e0 + K[11] * e1 + K[12] * e2 + K[13] * e3 + K[14] * e4);
                double w0 = V[0] * e0;
                double w1 = V[5] * e0 + V[6] * e1;
                double w2 = V[10] * e0 + V[11] * e1 + V[12] * e2;
                double w3 = V[15] * e0 + V[16] * e1 + V[17] * e2 + V[18] * e3;
                double w4 = V[20] * e0 + V[21] * e1 + V[22] * e2 + V[23] * e3 + V[24] * e4;
                double f = -0.5 * (w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3 + w4 * w4 + (logdet[r * M + m] + c));
                loglik[(s * T + k) * M + m] = f;
                total += f;
                if (m == 0) {
                    double *e = res0 + (s * T + k) * 5;
                    e[0] = e0; e[1] = e1; e[2] = e2; e[3] = e3; e[4] = e4;
                }
            }
        }
    }
    return total;
}

#define L 8
/* the seeds in blocks of L lanes on the innermost axis (the compiled loop's layout) */
double lanes(const double *y, int64_t S, int64_t T, int64_t M, const double *H, const double *b,
             const double *gains, const double *whiten, const double *logdet, const int64_t *row,
             double *x, double *loglik, double *res0, double c)
{
    double total = 0.0;
    double X[16][3][L], Y[5][L], LL[16][L], E[5][L];
    if (M > 16) return NAN;
    for (int64_t s0 = 0; s0 < S; s0 += L) {
        int64_t nl = S - s0 < L ? S - s0 : L;
        for (int64_t m = 0; m < M; m++)
            for (int a = 0; a < 3; a++)
                for (int l = 0; l < L; l++) X[m][a][l] = l < nl ? x[((s0 + l) * M + m) * 3 + a] : 0.0;
        for (int64_t k = 0; k < T; k++) {
            const int64_t r = row[k];
            for (int ch = 0; ch < 5; ch++)
                for (int l = 0; l < L; l++) Y[ch][l] = l < nl ? y[((s0 + l) * T + k) * 5 + ch] : 0.0;
            for (int64_t m = 0; m < M; m++) {
                const double *h = H + m * 15, *bb = b + m * 5;
                const double *K = gains + (r * M + m) * 15, *V = whiten + (r * M + m) * 25;
                const double ld = logdet[r * M + m] + c;
                for (int l = 0; l < L; l++) {
                    double x0 = X[m][0][l], x1 = X[m][1][l], x2 = X[m][2][l];
                    double e0 = Y[0][l] - (h[0] * x0 + h[1] * x1 + h[2] * x2 + bb[0]);
                    double e1 = Y[1][l] - (h[3] * x0 + h[4] * x1 + h[5] * x2 + bb[1]);
                    double e2 = Y[2][l] - (h[6] * x0 + h[7] * x1 + h[8] * x2 + bb[2]);
                    double e3 = Y[3][l] - (h[9] * x0 + h[10] * x1 + h[11] * x2 + bb[3]);
                    double e4 = Y[4][l] - (h[12] * x0 + h[13] * x1 + h[14] * x2 + bb[4]);
                    X[m][0][l] = x0 + (K[0] * e0 + K[1] * e1 + K[2] * e2 + K[3] * e3 + K[4] * e4);
                    X[m][1][l] = x1 + (K[5] * e0 + K[6] * e1 + K[7] * e2 + K[8] * e3 + K[9] * e4);
                    X[m][2][l] = x2 + (K[10] * e0 + K[11] * e1 + K[12] * e2 + K[13] * e3 + K[14] * e4);
                    double w0 = V[0] * e0;
                    double w1 = V[5] * e0 + V[6] * e1;
                    double w2 = V[10] * e0 + V[11] * e1 + V[12] * e2;
                    double w3 = V[15] * e0 + V[16] * e1 + V[17] * e2 + V[18] * e3;
                    double w4 = V[20] * e0 + V[21] * e1 + V[22] * e2 + V[23] * e3 + V[24] * e4;
                    LL[m][l] = -0.5 * (w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3 + w4 * w4 + ld);
                    if (m == 0) { E[0][l] = e0; E[1][l] = e1; E[2][l] = e2; E[3][l] = e3; E[4][l] = e4; }
                }
            }
            for (int l = 0; l < nl; l++) {
                double *out = loglik + ((s0 + l) * T + k) * M;
                for (int64_t m = 0; m < M; m++) { out[m] = LL[m][l]; total += LL[m][l]; }
                double *e = res0 + ((s0 + l) * T + k) * 5;
                for (int ch = 0; ch < 5; ch++) e[ch] = E[ch][l];
            }
        }
        for (int l = 0; l < nl; l++)
            for (int64_t m = 0; m < M; m++)
                for (int a = 0; a < 3; a++) x[((s0 + l) * M + m) * 3 + a] = X[m][a][l];
    }
    return total;
}
"""

TOLERANCE = 1e-12


def build_c(directory: Path) -> ctypes.CDLL:
    source, library = directory / "floor.c", directory / "floor.so"
    source.write_text(C_SOURCE)
    subprocess.run(["cc", "-O3", "-march=native", "-ffp-contract=off", "-shared", "-fPIC", "-o", str(library),
                    str(source), "-lm"], check=True)
    lib = ctypes.CDLL(str(library))
    pointer = ctypes.c_void_p
    for name in ("plain", "lanes"):
        fn = getattr(lib, name)
        fn.restype = ctypes.c_double
        fn.argtypes = [pointer, ctypes.c_int64, ctypes.c_int64, ctypes.c_int64] + [pointer] * 9 + [ctypes.c_double]
    return lib


def inputs(n_seeds: int):
    """What the shared path passes to its loop, for ``n_seeds`` seeds of scenario S1."""
    from pumpdiag_cli.config import Config
    from pumpdiag_cli.experiments.pipeline import single_model_set
    from pumpdiag_cli.experiments.simulate import simulate, single_fault
    from pumpdiag_cli.filters import fastbank
    from pumpdiag_cli.filters.bank import filter_tuning
    from pumpdiag_cli.pump.model import affine_form, measurement_model

    cfg = Config()
    ms, tuning = single_model_set(cfg), filter_tuning(cfg)
    models = measurement_model(ms.thetas, cfg.pump)
    y = np.ascontiguousarray(simulate(cfg, single_fault(cfg, "S1"), range(n_seeds)), dtype=float)
    H, b = (np.ascontiguousarray(a) for a in affine_form(models))
    cov = fastbank.covariances(models, tuning)
    row, rec = cov.rows(0, y.shape[1])
    x0 = np.ascontiguousarray(np.broadcast_to(tuning.x0, (n_seeds, ms.size, 3)), dtype=float)
    loop = (y, H, b, *(np.ascontiguousarray(rec[key]) for key in ("K", "whiten", "logdet")),
            np.ascontiguousarray(row, dtype=np.int64))
    return models, tuning, loop, x0


def outputs(n_seeds: int, steps: int, n_models: int) -> tuple[np.ndarray, np.ndarray]:
    """Preallocated (loglik, res0) for the loop-only and C rows: two views of one block of
    ``bank_kernels.output_block``, as the whole call's outputs are (from 4 MB, whole huge
    pages: with 4 kB pages the 64 lanes' output rows, a seed's row apart, touch 128 pages a
    tile, and the loop pays TLB misses the whole call does not)."""
    from pumpdiag_cli.filters import bank_kernels

    n_ll, n_res = n_seeds * steps * n_models, n_seeds * steps * 5
    flat = bank_kernels.output_block(n_ll + n_res)
    flat[:] = 0.0                                  # touched: no first touch in the timings
    return flat[:n_ll].reshape((n_seeds, steps, n_models)), flat[n_ll:].reshape((n_seeds, steps, 5))


def best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return min(times)


class Timing(NamedTuple):
    """Seconds per filter step (seed × step × model), best of the repeats."""

    whole: float    # run_fast_bank, outputs in fresh memory
    reused: float   # run_fast_bank(out=) into buffers reused from the call before
    loop: float     # the compiled loop alone, on preallocated outputs


def release_freed_memory() -> None:
    """glibc's ``malloc_trim(0)``: the heap's free memory back to the kernel, so that the
    next call's outputs are fresh pages, as in a fresh process (below 32 MiB glibc serves
    them from its heap and may hand back the pages the call before freed, already faulted
    in: a figure that then depends on what the process allocated before). Elsewhere a no-op."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):
        pass


def whole_and_loop(n_seeds: int, repeats: int) -> Timing:
    """Seconds per filter step of the whole call (fresh outputs, and reused outputs) and of
    the loop alone, best of ``repeats`` (the three alternating, CPU time), on the inputs of
    :func:`inputs`: what ``bench.py --bank-only`` reports too, so the two benchmarks time
    the same thing by construction.

    Whole call: ``run_fast_bank(y, models, tuning)`` with the steady-state covariances
    cached and the compiled loop loaded (both by a call before the timing); its outputs
    allocated and first touched in the call (the previous call's freed, and the freed heap
    memory returned to the kernel by :func:`release_freed_memory`, before the timed one
    starts: fresh pages, whatever the process did before). Reused: the same call with ``out=`` buffers the call before wrote (what a
    sweep's chunks do). Loop only: the compiled loop on preallocated, already touched
    outputs, the means reset before each call.
    """
    from pumpdiag_cli import compiled as compiled_loops
    from pumpdiag_cli.filters import bank_kernels
    from pumpdiag_cli.filters.fastbank import run_fast_bank

    models, tuning, loop, x0 = inputs(n_seeds)
    y = loop[0]
    filter_steps = n_seeds * y.shape[1] * loop[1].shape[0]
    kernel = compiled_loops.jit(bank_kernels.means_loop(n_seeds))
    (ll, e), x = outputs(n_seeds, y.shape[1], loop[1].shape[0]), x0.copy()
    white = np.empty((0, 0, 0))

    def numba_loop():
        x[...] = x0
        kernel(*loop, x, ll, e, white, False)
    buffers = bank_kernels.OutputBuffers()
    run_fast_bank(y, models, tuning)
    run_fast_bank(y, models, tuning, out=buffers)
    numba_loop()
    whole = reused = loop_only = float("inf")
    for _ in range(repeats):
        release_freed_memory()
        start = time.process_time()
        run = run_fast_bank(y, models, tuning)
        whole = min(whole, time.process_time() - start)
        del run                      # freed outside the timing, as a caller that drops it
        start = time.process_time()
        run_fast_bank(y, models, tuning, out=buffers)
        reused = min(reused, time.process_time() - start)
        start = time.process_time()
        numba_loop()
        loop_only = min(loop_only, time.process_time() - start)
    return Timing(whole / filter_steps, reused / filter_steps, loop_only / filter_steps)


def first_call_ms() -> float:
    """A fresh process's first ``run_fast_bank`` call (20 seeds), in ms."""
    code = ("import time, numpy as np\n"
            "from pumpdiag_cli.config import Config\n"
            "from pumpdiag_cli.experiments.pipeline import single_model_set\n"
            "from pumpdiag_cli.experiments.simulate import simulate, single_fault\n"
            "from pumpdiag_cli.filters.bank import filter_tuning\n"
            "from pumpdiag_cli.pump.model import measurement_model\n"
            "cfg = Config(); ms = single_model_set(cfg); t = filter_tuning(cfg)\n"
            "m = measurement_model(ms.thetas, cfg.pump); y = simulate(cfg, single_fault(cfg, 'S1'), range(20))\n"
            "s = time.perf_counter()\n"
            "from pumpdiag_cli.filters.fastbank import run_fast_bank\n"
            "run_fast_bank(y, m, t)\n"
            "print((time.perf_counter() - s) * 1e3)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": os.environ.get("PYTHONPATH", str(Path.cwd()))})
    return float(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="100,5000,100000", help="filters B (seeds x 5 models), comma-separated")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:
        pass
    from pumpdiag_cli import compiled as compiled_loops
    from pumpdiag_cli.filters import bank_kernels
    from pumpdiag_cli.filters.fastbank import run_fast_bank

    if not compiled_loops.enabled():
        print("numba is not available (or PUMPDIAG_NUMBA=0): the compiled loop cannot be timed")
        return 1
    const = 5 * bank_kernels.LOG_2PI
    ok = True
    print(f"load average {os.getloadavg()[0]:.2f} / {os.getloadavg()[1]:.2f} / {os.getloadavg()[2]:.2f}, "
          f"{os.cpu_count()} cores; CPU time per filter step, best of {args.repeats}")
    print(f"first call of run_fast_bank in a fresh process: {first_call_ms():.0f} ms "
          "(imports, covariance recursion, compiled loop from its cache)")
    with tempfile.TemporaryDirectory(prefix="pumpdiag-floor-") as tmp:
        lib = build_c(Path(tmp))
        for B in (int(v) for v in args.sizes.split(",")):
            n_seeds = B // 5
            models, tuning, loop, x0 = inputs(n_seeds)
            y = loop[0]
            steps, n_models = y.shape[1], loop[1].shape[0]
            filter_steps = n_seeds * steps * n_models
            ref_x = x0.copy()
            ref_ll, ref_e = np.empty((n_seeds, steps, n_models)), np.empty((n_seeds, steps, 5))
            bank_kernels.shared_means_numpy(*loop, ref_x, ref_ll, ref_e, np.empty((0, 0, 0)), False)
            run_fast_bank(y, models, tuning)   # the covariances cached, the loop loaded
            buffers = bank_kernels.OutputBuffers()
            rows = {"whole call (covariances cached, fresh outputs)": (lambda: run_fast_bank(y, models, tuning), None),
                    "whole call, reused outputs (as a sweep's chunks)":
                    (lambda b=buffers: run_fast_bank(y, models, tuning, out=b), buffers)}
            (ll, e), x = outputs(n_seeds, steps, n_models), x0.copy()
            white = np.empty((0, 0, 0))

            def numba_loop(ll=ll, e=e, x=x, kernel=compiled_loops.jit(bank_kernels.means_loop(n_seeds))):
                x[...] = x0
                kernel(*loop, x, ll, e, white, False)
            rows["loop only (compiled, preallocated outputs)"] = (numba_loop, (ll, e, x))
            for name in ("plain", "lanes"):
                (cl, ce), cx = outputs(n_seeds, steps, n_models), x0.copy()
                fn = getattr(lib, name)
                ptrs = [a.ctypes.data for a in loop]

                def c_loop(fn=fn, ptrs=ptrs, cl=cl, ce=ce, cx=cx):
                    cx[...] = x0
                    fn(ptrs[0], n_seeds, steps, n_models, *ptrs[1:], cx.ctypes.data, cl.ctypes.data,
                       ce.ctypes.data, const)
                rows[f"C floor, {name} (cc -O3 -march=native)"] = (c_loop, (cl, ce, cx))
            print(f"\nB = {B:,} ({n_seeds:,} seeds x {n_models} models x {steps} steps)")
            repeats = args.repeats if B < 50_000 else max(3, args.repeats // 2)
            # the whole call and the loop alone: bench.py's own measurement (alternating)
            shared_timing = dict(zip(list(rows)[:3], whole_and_loop(n_seeds, repeats), strict=True))
            for label, (fn, outs) in rows.items():
                fn()
                seconds = shared_timing[label] * filter_steps if label in shared_timing else best(fn, repeats)
                if outs is None or isinstance(outs, bank_kernels.OutputBuffers):
                    run = run_fast_bank(y, models, tuning, out=outs)
                    outs = (run.loglik, run.residual_normal, run.state.x)
                # the tests' measure (tests/test_kernels.py): largest difference / largest value
                worst = max(float(np.max(np.abs(a - r)) / max(float(np.max(np.abs(r))), 1.0))
                            for a, r in zip(outs, (ref_ll, ref_e, ref_x), strict=True))
                ok &= worst <= TOLERANCE
                print(f"  {label:<56} {seconds / filter_steps * 1e9:7.2f} ns   (vs numpy reference {worst:.1e})")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
