"""The large α_p sweep, end to end: wall time and peak memory of every process.

Runs ``pumpdiag sweep-alpha`` as a subprocess (4 faults, ``--seeds`` N, the 21-value grid
0.90:1.00:0.005, ``--jobs`` J) and samples, every 0.2 s, the resident memory of the
command and of each of its worker processes from /proc. Prints the wall time, the seeds ×
α_p × faults rate, the peak RSS of the main process and the largest peak of any worker.

    python benchmarks/bench_big_sweep.py                    # 100,000 seeds, --jobs 2
    python benchmarks/bench_big_sweep.py --seeds 1000       # the everyday size
    python benchmarks/bench_big_sweep.py --seeds 1000 --jobs 1,2   # --jobs scaling, side by side

Targets (issue 13): 1,000 seeds ≤ 3 s and 100,000 seeds ≤ 3 min with --jobs 2 on a quiet
2-core machine, peak memory ≤ 500 MB in every process. The machine is shared: run it when
it is quiet and read the figures as upper bounds.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import NamedTuple


def _children(root: int) -> set[int]:
    """``root`` and every live descendant, from /proc."""
    parent = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat", encoding="utf-8") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
                parent[int(entry)] = int(fields[1])
            except (OSError, IndexError, ValueError):
                continue
    found, frontier = {root}, [root]
    while frontier:
        pid = frontier.pop()
        for child, ppid in parent.items():
            if ppid == pid and child not in found:
                found.add(child)
                frontier.append(child)
    return found


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


class Sampled(NamedTuple):
    """What :func:`run_sampled` measured of one command."""

    wall: float          # seconds
    cpu: float           # user + system seconds of the command and the workers it reaped
    main_peak: float     # peak RSS of the command, MB
    worker_peaks: dict   # pid → peak RSS of each descendant seen, MB
    returncode: int
    stderr: str


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a live process so far, from /proc."""
    try:
        with open(f"/proc/{pid}/stat", encoding="utf-8") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def run_sampled(cmd: list[str], env: dict | None = None) -> Sampled:
    """Run ``cmd``, sampling the resident memory of it and of every descendant every 0.2 s.

    CPU time is the command's and its reaped workers' (rusage), or, where workers outlive
    the command unreaped, at least the sum of the last CPU time sampled of each process."""
    peaks: dict[int, float] = {}
    cpus: dict[int, float] = {}
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu0 = usage.ru_utime + usage.ru_stime
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            for pid in _children(proc.pid):
                peaks[pid] = max(peaks.get(pid, 0.0), _rss_mb(pid))
                cpus[pid] = max(cpus.get(pid, 0.0), _cpu_seconds(pid))
            stop.wait(0.2)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    _, err = proc.communicate()
    wall = time.perf_counter() - start
    stop.set()
    sampler.join()
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    main_peak = peaks.pop(proc.pid, 0.0)
    cpu = max(usage.ru_utime + usage.ru_stime - cpu0, sum(cpus.values()))
    return Sampled(wall, cpu, main_peak, peaks, proc.returncode, err)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=100_000)
    parser.add_argument("--jobs", default="2", help="worker count, or a comma list run one after the other")
    parser.add_argument("--alphas", default="0.90:1.00:0.005")
    parser.add_argument("--svm", default="trained",
                        help="trained (PUMPDIAG_CACHE=0: every run trains its SVM), cached (a trained-SVM cache "
                             "primed by an untimed small run), or both: trained,cached")
    args = parser.parse_args()
    cache = Path(tempfile.mkdtemp(prefix="pumpdiag-bigsweep-cache-"))
    envs = {"trained": {**os.environ, "PUMPDIAG_CACHE": "0"},
            "cached": {**os.environ, "PUMPDIAG_CACHE": "1", "PUMPDIAG_CACHE_DIR": str(cache)}}
    modes = args.svm.split(",")
    if "cached" in modes and run(10, 1, args.alphas, envs["cached"], quiet=True) is None:   # primes the cache
        return 1
    walls, phases = {}, {}
    for mode in modes:
        for jobs in [int(j) for j in args.jobs.split(",")]:
            print(f"--- SVM {mode}")
            measured = run(args.seeds, jobs, args.alphas, envs[mode])
            if measured is None:
                return 1
            walls[mode, jobs], phases[mode, jobs] = measured
    shutil.rmtree(cache, ignore_errors=True)
    print("--- side by side")
    for mode, jobs in walls:
        print(f"SVM {mode}, --jobs {jobs}: {walls[mode, jobs]:.2f} s wall")
    for mode in modes:
        jobs_list = sorted(j for m, j in walls if m == mode)
        base = jobs_list[0]
        for jobs in jobs_list[1:]:
            ratio = walls[mode, jobs] / walls[mode, base]
            print(f"SVM {mode}: wall time --jobs {jobs} / --jobs {base}: {ratio:.2f}"
                  + (f"; chunk phase alone: {phases[mode, jobs] / phases[mode, base]:.2f}"
                     if phases[mode, jobs] and phases[mode, base] else ""))
    if len(modes) > 1:
        for jobs in sorted({j for _, j in walls}):
            print(f"--jobs {jobs}: cached / trained SVM wall time: {walls['cached', jobs] / walls['trained', jobs]:.2f}")
    return 0


def chunk_phase(run_log: Path) -> float | None:
    """Seconds the chunks took, from the run's own log line (None if it is not there)."""
    match = re.search(r"chunk\(s\) done in ([0-9.]+) s", run_log.read_text(encoding="utf-8")) if run_log.is_file() else None
    return float(match.group(1)) if match else None


def run(seeds: int, jobs: int, alphas: str, env: dict | None = None,
        quiet: bool = False) -> tuple[float, float | None] | None:
    out = Path(tempfile.mkdtemp(prefix="pumpdiag-bigsweep-")) / "run"
    exe = shutil.which("pumpdiag") or sys.executable
    cmd = ([exe] if exe.endswith("pumpdiag") else [exe, "-m", "pumpdiag_cli"]) + [
        "sweep-alpha", "--seeds", str(seeds), "--alphas", alphas, "--jobs", str(jobs), "--out", str(out)]
    if not quiet:
        print("command:", " ".join(cmd))
    run_ = run_sampled(cmd, env)
    wall, peaks = run_.wall, run_.worker_peaks
    if run_.returncode != 0:
        print(run_.stderr)
        print(f"sweep-alpha failed with exit code {run_.returncode}")
        return None
    n_alpha = len(open(out / "sweep_summary.csv").read().splitlines()) - 1
    main_peak = run_.main_peak
    worker_peak = max(peaks.values(), default=0.0)
    phase = chunk_phase(out / "run.log")
    if quiet:
        shutil.rmtree(out.parent, ignore_errors=True)
        return wall, phase
    print(f"--jobs {jobs}")
    print(f"seeds per fault:          {seeds:,}")
    print(f"fault x alpha rows:       {n_alpha}")
    print(f"wall time:                {wall:.2f} s" + (f" (chunks {phase:.2f} s)" if phase else ""))
    print(f"CPU time (all processes): {run_.cpu:.2f} s")
    print(f"seed-alpha-fault rows/s:  {seeds * n_alpha / wall:,.0f}")
    print(f"peak RSS, main process:   {main_peak:.0f} MB")
    print(f"peak RSS, largest worker: {worker_peak:.0f} MB ({len(peaks)} worker process(es) seen)")
    print(f"sweep.csv:                {(out / 'sweep.csv').stat().st_size / 1e6:.1f} MB; chunks/ left: "
          f"{(out / 'chunks').exists()}")
    shutil.rmtree(out.parent, ignore_errors=True)
    return wall, phase


if __name__ == "__main__":
    sys.exit(main())
