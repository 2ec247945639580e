"""The sweeps end to end: ``pumpdiag sweep-alpha`` (trained and cached) and ``pumpdiag sweep --param``.

First ``pumpdiag sweep-alpha --seeds N`` (the default 21 α_p values × 4 faults) at ``--jobs 2``
and ``--jobs 1``, with the SVM trained in the run (each run gets an empty private cache
folder, ``PUMPDIAG_CACHE_DIR``) and from a warm cache, 3 rounds alternating the four,
with the load average before each run (issue 27 item 7: ≤ 3 s trained and ≤ 2 s cached
at ``--jobs 2``, 1,000 seeds). Then it runs ``pumpdiag sweep --param plant.pump.swash_angle_deg=14.7:15.3:0.1 --seeds N`` as a
subprocess at ``--jobs 2``, ``--jobs 1`` and on a local Dask cluster (2 workers), prints each
wall time and whether the three ``sweep.csv`` files are the same bytes (SHA-256), and does
the same once with ``--calibrate`` at ``--jobs 2``.

    python benchmarks/bench_sweep.py                  # 1,000 seeds (the issue's size)
    python benchmarks/bench_sweep.py --seeds 100      # a smoke test
    python benchmarks/bench_sweep.py --skip-param     # sweep-alpha only
    python benchmarks/bench_sweep.py --skip-alpha     # the general sweep only
    python benchmarks/bench_sweep.py --floor          # what sweep-alpha cannot do without, part by part

``--floor`` measures each part a ``sweep-alpha --seeds N --jobs 2`` run must do, alone, in
fresh processes: the parent's start (interpreter, CLI, config, numba and its loops loaded,
the covariance recursion), the imports of the outputs process (matplotlib, pandas) and of
the trainer (scikit-learn, skops), the fit, every chunk's numbers and file, and the summary
and figures. A forked process inherits what its parent imported, so each import is counted
once. Their CPU seconds summed, divided by the 2 cores, is the wall time no overlap can
beat (the sum is a lower bound: it leaves out the run's own orchestration).

Target (issue 8): 4 faults × 1,000 seeds × 7 values ≤ 60 s with --jobs 2 on a quiet 2-core
machine, byte-identical at --jobs 1, --jobs 2 and on Dask. The machine is shared: read the
figures as upper bounds.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PARAM = "plant.pump.swash_angle_deg=14.7:15.3:0.1"


def run(folder: Path, seeds: int, *extra: str) -> tuple[float, float]:
    """Wall seconds and CPU seconds (user + system of the command and its reaped workers)."""
    import resource

    cmd = [sys.executable, "-m", "pumpdiag_cli.cli.app", "sweep", "--param", PARAM, "--seeds", str(seeds),
           "--out", str(folder), *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}")
    return elapsed, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def run_alpha(folder: Path, seeds: int, cache: Path, jobs: int) -> tuple[float, float]:
    """``sweep-alpha --seeds N --jobs J`` with the cache in ``cache``: wall and CPU seconds."""
    import resource

    cmd = [sys.executable, "-m", "pumpdiag_cli.cli.app", "sweep-alpha", "--seeds", str(seeds), "--jobs", str(jobs),
           "--out", str(folder), "--force"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PUMPDIAG_CACHE_DIR": str(cache)})
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}")
    return elapsed, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def alpha_sweeps(root: Path, seeds: int, rounds: int = 3) -> bool:
    """sweep-alpha trained and cached at --jobs 2 and 1, ``rounds`` alternating rounds;
    whether every run wrote the same sweep.csv."""
    warm = root / "warm-cache"
    run_alpha(root / "alpha-warm-up", seeds, warm, 2)   # trains once: the cache the cached runs read
    print(f"sweep-alpha --seeds {seeds} (21 α_p × 4 faults): wall / CPU (user + sys, every process) seconds")
    times: dict[str, list[tuple[float, float, float]]] = {}
    digests = set()
    for r in range(rounds):
        for label, jobs, cached in (("--jobs 2 trained", 2, False), ("--jobs 2 cached", 2, True),
                                    ("--jobs 1 trained", 1, False), ("--jobs 1 cached", 1, True)):
            load = os.getloadavg()[0]
            folder = root / f"alpha-{label.replace(' ', '_')}"
            cache = warm if cached else root / f"empty-cache-{r}-{jobs}"   # empty: the run trains
            seconds, cpu = run_alpha(folder, seeds, cache, jobs)
            digests.add(digest(folder))
            times.setdefault(label, []).append((seconds, cpu, load))
            print(f"  round {r + 1}  {label:<17} {seconds:6.2f} s wall  {cpu:6.2f} s CPU   (load {load:.1f})")
    for label, rows in times.items():
        walls = ", ".join(f"{w:.2f}" for w, _, _ in rows)
        cpus = ", ".join(f"{c:.2f}" for _, c, _ in rows)
        floor = min(c for _, c, _ in rows) / min(2, os.cpu_count() or 1)
        print(f"  {label:<17} wall {walls} s; CPU {cpus} s; load {min(x for *_, x in rows):.1f}–{max(x for *_, x in rows):.1f}; "
              f"least CPU / 2 cores = {floor:.2f} s (no overlap can go below it)")
    for label, target in (("--jobs 2 trained", 3.0), ("--jobs 2 cached", 2.0)):
        best = min(w for w, _, _ in times[label])
        print(f"  target ≤ {target:g} s {label}: {'met' if best <= target else 'NOT met'} (best {best:.2f} s)")
    print(f"  sweep.csv the same bytes in every run: {'yes' if len(digests) == 1 else 'NO'}")
    return len(digests) == 1


#: The parts of a sweep-alpha run (issue 27 item 7), each run alone by :func:`floor`: code
#: that prints the CPU seconds of its part (its own process's, from the start of the
#: interpreter for the parent; after a common base import for the rest).
_BASE = ("import resource, time, sys\n"
         "def cpu():\n    r = resource.getrusage(resource.RUSAGE_SELF)\n    return r.ru_utime + r.ru_stime\n"
         "from pumpdiag_cli.cli import app\nfrom pumpdiag_cli.commands import sweep_alpha, svm_training\n"
         "from pumpdiag_cli.config import validate\nconfig = validate({}, 'the built-in defaults')\n")
_PARTS = {
    "parent: interpreter, CLI, config, numba's loops, covariances": (
        "from pumpdiag_cli.experiments import pipeline\nimport numba\npipeline.warm_up(config)\nprint(cpu())\n"),
    "outputs process: matplotlib and pandas imports": (
        "start = cpu()\nsweep_alpha._import_plots()\nsweep_alpha._import_tables()\nprint(cpu() - start)\n"),
    "trainer: scikit-learn and skops imports": (
        "start = cpu()\nsvm_training._import_training()\nimport skops.io\nprint(cpu() - start)\n"),
    "training: its data through the filters, the fit, the held-out evaluation": (
        "from pumpdiag_cli.experiments import pipeline\nsvm_training._import_training()\npipeline.warm_up(config)\n"
        "start = cpu()\npipeline.train_svm(config, pipeline.single_model_set(config))\nprint(cpu() - start)\n"),
    "chunks: every chunk's numbers and its file": (
        "import tempfile\nfrom pumpdiag_cli.experiments import pipeline\nfrom pumpdiag_cli.io import model_cache\n"
        "from pumpdiag_cli.sweeps import backends, engine\npipeline.warm_up(config)\nms = pipeline.single_model_set(config)\n"
        "svm = model_cache.find(config, {ms.key: list(ms.states)}).models[ms.key]\n"
        "alphas = tuple(sweep_alpha.parse_alphas(None, config))\nfaults = list(config.faults)\n"
        "tasks = engine.seed_tasks(faults, SEEDS, config.sweep.chunk_seeds)\nfolder = tempfile.mkdtemp()\n"
        "start = cpu()\nfor i, t in enumerate(tasks):\n"
        "    backends.run_task(sweep_alpha.alpha_worker, (config, svm, alphas), t, i, folder)\n"
        "print(cpu() - start)\n"),
    "outputs: the summary of sweep.csv, its files and the two figures": (
        "import pathlib, shutil, tempfile\nsweep_alpha._import_plots()\nsweep_alpha._import_tables()\n"
        "out = pathlib.Path(tempfile.mkdtemp())\nshutil.copy(SWEEP_CSV, out / 'sweep.csv')\n"
        "start = cpu()\nsweep_alpha.write_outputs(out, list(config.faults), SEEDS, True)\nprint(cpu() - start)\n"),
}
#: The parts a run with the SVM in the cache leaves out.
_TRAINING = ("trainer: scikit-learn and skops imports",
             "training: its data through the filters, the fit, the held-out evaluation")


def floor(root: Path, seeds: int, repeats: int = 3) -> None:
    """Each part of :data:`_PARTS` alone, least CPU of ``repeats`` fresh processes; their
    sums for a cached and a trained run, over 2 cores, against the targets."""
    cache = root / "floor-cache"
    run_alpha(root / "floor-run", seeds, cache, 2)   # a cache entry for the chunks, and a sweep.csv to summarise
    env = {**os.environ, "PUMPDIAG_CACHE_DIR": str(cache)}
    print(f"sweep-alpha --seeds {seeds} --jobs 2, part by part (least CPU seconds of {repeats} fresh processes each):")
    least: dict[str, float] = {}
    for label, code in _PARTS.items():
        source = _BASE + f"SEEDS = {seeds}\nSWEEP_CSV = {str(root / 'floor-run' / 'sweep.csv')!r}\n" + code
        values = []
        for _ in range(repeats):
            done = subprocess.run([sys.executable, "-c", source], capture_output=True, text=True, env=env)
            if done.returncode != 0:
                sys.exit(f"part {label!r} failed:\n{done.stderr}")
            values.append(float(done.stdout.strip().splitlines()[-1]))
        least[label] = min(values)
        print(f"  {least[label]:5.2f} s  {label}   (load {os.getloadavg()[0]:.1f})")
    cores = min(2, os.cpu_count() or 1)
    for kind, parts, target in (("cached", [k for k in least if k not in _TRAINING], 2.0), ("trained", list(least), 3.0)):
        total = sum(least[k] for k in parts)
        print(f"  {kind}: {total:.2f} s of CPU at least; / {cores} cores = {total / cores:.2f} s, "
              f"against the target of {target:g} s: {'within reach' if total / cores <= target else 'out of reach'}")


def digest(folder: Path) -> str:
    return hashlib.sha256((folder / "sweep.csv").read_bytes()).hexdigest()[:16]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1000)
    parser.add_argument("--skip-dask", action="store_true")
    parser.add_argument("--skip-calibrate", action="store_true")
    parser.add_argument("--skip-alpha", action="store_true", help="skip the sweep-alpha timings")
    parser.add_argument("--skip-param", action="store_true", help="skip the general sweep (sweep --param)")
    parser.add_argument("--floor", action="store_true", help="only the parts of sweep-alpha, each alone (its floor)")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    print(f"machine: {platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.1f} (a busy machine stretches the wall times; CPU seconds less so)")
    try:
        if args.floor:
            floor(root, args.seeds)
            return
        if not args.skip_alpha and not alpha_sweeps(root, args.seeds):
            sys.exit(1)
        if args.skip_param:
            return
        print(f"sweep --param {PARAM} (7 values) × 4 faults × {args.seeds} seeds × 4 methods")
        results = {}
        for label, extra in (("--jobs 2", ("--jobs", "2")), ("--jobs 1", ("--jobs", "1")),
                             *((() if args.skip_dask else (("dask, 2 workers", ("--backend", "dask", "--jobs", "2")),)))):
            folder = root / label.replace(" ", "_").replace(",", "")
            seconds, cpu = run(folder, args.seeds, *extra)
            results[label] = (seconds, digest(folder))
            print(f"  {label:<16} {seconds:7.1f} s wall, {cpu:7.1f} s CPU   sweep.csv sha256 {results[label][1]}")
        same = len({d for _, d in results.values()}) == 1
        print(f"byte-identical across {', '.join(results)}: {'yes' if same else 'NO'}")
        print(f"target ≤ 60 s at --jobs 2: {'met' if results['--jobs 2'][0] <= 60 else 'NOT met'}"
              f" ({results['--jobs 2'][0]:.1f} s; --jobs 1 / --jobs 2 = {results['--jobs 1'][0] / results['--jobs 2'][0]:.2f}×)")
        if not args.skip_calibrate:
            seconds, cpu = run(root / "calibrate", args.seeds, "--jobs", "2", "--calibrate")
            print(f"  --calibrate --jobs 2 (uncalibrated + calibrated, 7 calibrations and SVMs): {seconds:.1f} s wall, "
                  f"{cpu:.1f} s CPU")
        if not same:
            sys.exit(1)
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
