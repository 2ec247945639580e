"""`pumpdiag diagnose --measurements` end to end, as a user runs it: wall time, peak memory
and the bytes written, for each output choice side by side.

For each ``--runs`` size (default 1,000 and 10,000 runs × 400 steps, the four single faults
in equal parts, from ``pumpdiag simulate``, with the truth columns so metrics and the
severity step run) the command runs as a subprocess with ``--no-figures`` and an SVM model
file (trained once, as a user does with ``train-svm``), for ``--format csv`` and
``parquet``, with the severity outputs (the default) and without them
(``--set prognosis.write=false``); at the smallest size also ``--probabilities decisions``
and ``none``. Printed per run: wall time, CPU time, peak RSS (the process's max resident
set, from ``wait4``), the bytes written and the largest file.

    python benchmarks/bench_diagnose.py                       # 1,000 and 10,000 runs
    python benchmarks/bench_diagnose.py --runs 1000           # one size
    python benchmarks/bench_diagnose.py --data /tmp/bench-diag  # keep (and reuse) the input files
    python benchmarks/bench_diagnose.py --tree /tmp/before    # an older checkout, for before/after
    python benchmarks/bench_diagnose.py --runs 10000 --severity off --formats parquet

Targets (issue 13): 1,000 runs ≤ 10 s and 10,000 runs ≤ 60 s end to end with
``--no-figures``. The machine is shared: run it when it is quiet.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def pumpdiag(tree: Path, *args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv.pop(1)); "
            "from pumpdiag_cli.cli.app import main; sys.argv[0] = 'pumpdiag'; main()", str(tree), *args]


def run(cmd: list[str]) -> tuple[float, float, float, int]:
    """(wall s, CPU s, peak RSS MB, return code) of one command."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        print(err, file=sys.stderr)
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0, proc.returncode


def measurements(data: Path, runs: int) -> Path:
    """A file of ``runs`` runs (runs/4 seeds of each of S1…S4), made once under ``data``."""
    path = data / f"runs{runs}" / "measurements.csv"
    if not path.exists():
        if runs % 4:
            raise SystemExit(f"--runs {runs}: must be a multiple of 4 (the four faults in equal parts)")
        print(f"simulating {runs:,} runs …", flush=True)
        subprocess.run(pumpdiag(ROOT, "simulate", "--fault", "all", "--seeds", str(runs // 4), "-q", "--force",
                                "--out", str(path.parent)), check=True, stdout=subprocess.DEVNULL)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="1000,10000", help="comma-separated run counts")
    parser.add_argument("--data", type=Path, default=None, help="folder for the input files (kept)")
    parser.add_argument("--tree", type=Path, default=ROOT, help="the checkout whose pumpdiag runs")
    parser.add_argument("--formats", default="csv,parquet")
    parser.add_argument("--severity", default="on,off", help="on, off or on,off (the severity outputs; default both)")
    args = parser.parse_args()
    sizes = [int(r) for r in args.runs.split(",")]
    formats = args.formats.split(",")
    tmp = tempfile.TemporaryDirectory(prefix="bench-diagnose-")
    data = args.data or Path(tmp.name)
    load = os.getloadavg()[0]
    print(f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores, load {load:.2f}, "
          f"Python {platform.python_version()}; pumpdiag from {args.tree}")
    model = data / "svm" / "svm.skops"
    if not model.exists():
        subprocess.run(pumpdiag(ROOT, "train-svm", "-q", "--force", "--out", str(model.parent)), check=True,
                       stdout=subprocess.DEVNULL)
    header = f"{'runs':>6} {'format':7} {'probabilities':13} {'severity':8} {'wall s':>7} {'CPU s':>7} " \
             f"{'peak MB':>8} {'written MB':>10}  largest file"
    print(header)
    failed = False
    for runs in sizes:
        path = measurements(data, runs)
        severity = [s == "on" for s in args.severity.split(",")]
        cases = [(fmt, "all", sev) for fmt in formats for sev in severity]
        if runs == min(sizes) and True in severity and "csv" in formats:
            cases += [("csv", "decisions", True), ("csv", "none", True)]
        for fmt, probs, sev in cases:
            out = Path(tmp.name) / f"out-{runs}-{fmt}-{probs}-{sev}"
            cmd = pumpdiag(args.tree, "diagnose", "--measurements", str(path), "--model", str(model),
                           "--no-figures", "--format", fmt, "--probabilities", probs, "-q", "--out", str(out),
                           "--set", f"prognosis.write={'true' if sev else 'false'}")
            wall, cpu, peak, code = run(cmd)
            files = [f for f in out.iterdir() if f.is_file()] if out.exists() else []
            written = sum(f.stat().st_size for f in files)
            largest = max(files, key=lambda f: f.stat().st_size, default=None)
            big = f"{largest.name} {largest.stat().st_size / 1e6:.0f} MB" if largest else "-"
            print(f"{runs:>6,} {fmt:7} {probs:13} {'on' if sev else 'off':8} {wall:7.2f} {cpu:7.2f} {peak:8.0f} "
                  f"{written / 1e6:10.1f}  {big}" + ("  FAILED" if code else ""), flush=True)
            failed |= bool(code)
            for f in files:   # free the disk for the next case
                f.unlink()
    print("targets (issue 13, --no-figures): 1,000 runs ≤ 10 s, 10,000 runs ≤ 60 s")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
