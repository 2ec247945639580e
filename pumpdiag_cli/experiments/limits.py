"""Upper bounds on what a run may ask for, checked before anything is allocated: seed
counts, and the memory a run's arrays and tables will need against what the machine has.
Pure functions; the machine's free memory is read by :func:`pumpdiag_cli.experiments.limits.available_memory`.
"""

from __future__ import annotations

import os
from pathlib import Path

from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import InputError

#: The most seeds any command accepts (a sweep of this many already takes days).
MAX_SEEDS = 10_000_000
#: Share of the available memory a run may plan to use.
MEMORY_SHARE = 0.8
#: Bytes per seed × step × method × (states + 6) of a diagnosis held whole: the bank's
#: output, the probabilities of every method and their table (measured with tracemalloc,
#: about 1.4 kB per seed-step for the paper's 5 states and 4 methods).
DIAGNOSE_BYTES = 32
#: Bytes per seed × step of one sweep chunk in flight (the bank carries no history).
SWEEP_CHUNK_BYTES = 300
#: Bytes per row of one fault's part of sweep.csv while it is summarised.
SWEEP_ROW_BYTES = 120


def _steps(config: Config) -> int:
    s = config.schedule
    single = s.normal_steps + s.ramp_steps + s.fault_steps
    return single + (s.ramp_steps + s.fault_steps if config.scenarios.pairs else 0)


def diagnose_bytes(config: Config, seeds: int, steps: int | None = None) -> int:
    """Memory of diagnosing (or simulating) ``seeds`` runs of ``steps`` steps all at once."""
    methods = 2 + len(config.diagnosis.alpha_p)
    states = 1 + len(config.faults)
    return int(seeds) * (steps or _steps(config)) * methods * (states + 6) * DIAGNOSE_BYTES


def sweep_bytes(config: Config, seeds: int, alphas: int, jobs: int = 1) -> int:
    """Memory of a chunked sweep: the chunks in flight, or summarising one fault's rows."""
    s = config.schedule
    steps = s.normal_steps + s.ramp_steps + s.fault_steps
    chunk = min(config.sweep.chunk_seeds, int(seeds))
    return max(max(int(jobs), 1) * chunk * steps * SWEEP_CHUNK_BYTES, int(seeds) * int(alphas) * SWEEP_ROW_BYTES)


#: Most points (the product of the ``--param`` value counts) one general sweep may have.
MAX_SWEEP_POINTS = 10_000
#: Seconds per seed × step of `compare` on one worker, every method (measured: 20 seeds ×
#: 20,000 healthy steps and one fault in 10 s with start-up and SVM training).
COMPARE_STEP_SECONDS = 1.5e-5
#: The longest run `compare` accepts, by that estimate (a longer one is refused, with it).
MAX_RUN_SECONDS = 30 * 86_400
#: Rows of compare_runs.csv per seed and task are about the thresholds of every method.
COMPARE_ROW_BYTES = 120


def compare_rows(config: Config) -> int:
    """Rows of compare_runs.csv per seed and task: one per method × threshold (× α_p)."""
    c = config.compare
    grids = {"chi2": c.chi2_levels, "CUSUM": c.cusum_thresholds, "GLR-mean": c.glr_thresholds,
             "GLR-ramp": c.glr_thresholds}
    alphas = len(config.diagnosis.alpha_p)
    rows = 0
    for method in c.methods:
        n = len(grids[method]) if method in grids else len(c.probability_thresholds.get(method, ()))
        rows += n * (alphas if method in ("SVM-MM", "log-linear") else 1)
    return rows


def compare_bytes(config: Config, seeds: int, faults: int, jobs: int = 1) -> int:
    """Memory of a comparison: the chunks in flight, or its result table while summarised."""
    c = config.compare
    s = config.schedule
    chunk = max(min(c.chunk_seeds, seeds) * (s.normal_steps + s.ramp_steps + s.fault_steps),
                min(c.healthy_chunk_seeds, seeds) * c.block_steps)
    return max(max(int(jobs), 1) * chunk * SWEEP_CHUNK_BYTES,
               int(seeds) * (faults + 1) * compare_rows(config) * COMPARE_ROW_BYTES)


def compare_seconds(config: Config, seeds: int, faults: int, jobs: int = 1) -> float:
    """Estimated wall time of a comparison: seed-steps of the healthy and the fault runs."""
    s = config.schedule
    steps = config.compare.healthy_steps + faults * (s.normal_steps + s.ramp_steps + s.fault_steps)
    return int(seeds) * steps * COMPARE_STEP_SECONDS / max(int(jobs), 1)


def duration(seconds: float) -> str:
    for unit, size in (("days", 86_400), ("hours", 3_600), ("min", 60)):
        if seconds >= size:
            return f"{seconds / size:,.1f} {unit}"
    return f"{seconds:.0f} s"


def check_run(config: Config, kind: str, seeds: int, what: str, *, alphas: int = 0, points: int = 1,
              faults: int = 1, variants: int = 1, jobs: int = 1, available: int | None = None) -> str | None:
    """The one check of a run's size, for every command (M1): the seed cap, a general
    sweep's number of points, the memory estimate and (compare) the time estimate. ``kind``
    is ``diagnose`` (simulate, diagnose, reproduce: every seed held at once),
    ``sweep-alpha``, ``sweep`` (``points`` × ``variants`` × ``faults`` × ``alphas`` methods
    per seed) or ``compare``.
    InputError naming ``what`` (the option or key the seeds came from); else a note of
    the estimated time for a long comparison, or None."""
    check_seeds(seeds, what)
    if kind == "diagnose":
        check_memory(diagnose_bytes(config, seeds), available, f"{what} {seeds:,}",
                     "use fewer seeds, or sweep-alpha, which runs seeds in chunks")
    elif kind == "sweep-alpha":
        check_memory(sweep_bytes(config, seeds, alphas, jobs), available, f"{what} {seeds:,} × {alphas} α_p values",
                     "use fewer seeds or α_p values")
    elif kind == "sweep":
        if points > MAX_SWEEP_POINTS:
            raise InputError(f"--param: {points:,} points (the product of the values of every --param); at most "
                             f"{MAX_SWEEP_POINTS:,}")
        check_memory(sweep_bytes(config, seeds * points * variants * faults, alphas, jobs), available,
                     f"{what} {seeds:,} × {points:,} point(s) × {variants} variant(s) × {faults} fault(s) × "
                     f"{alphas} methods", "use fewer seeds or points")
    elif kind == "compare":
        check_memory(compare_bytes(config, seeds, faults, jobs), available, f"{what} {seeds:,} × {faults + 1} tasks",
                     "use fewer seeds")
        seconds = compare_seconds(config, seeds, faults, jobs)
        steps = config.compare.healthy_steps
        if seconds > MAX_RUN_SECONDS:
            raise InputError(f"compare.healthy_steps {steps:,} with {what} {seeds:,}: an estimated "
                             f"{duration(seconds)} on {max(jobs, 1)} worker(s), more than the {duration(MAX_RUN_SECONDS)} "
                             "accepted; use fewer healthy steps or seeds")
        if seconds > 3_600:
            return (f"compare: {seeds:,} seeds × {steps:,} healthy steps, an estimated {duration(seconds)} on "
                    f"{max(jobs, 1)} worker(s)")
    else:
        raise ValueError(f"unknown kind of run {kind!r}")
    return None


def check_seeds(seeds: int, what: str) -> None:
    if seeds > MAX_SEEDS:
        raise InputError(f"{what} {seeds:,}: at most {MAX_SEEDS:,} seeds are accepted")


def check_memory(need: int, available: int | None, what: str, advice: str) -> None:
    """InputError if ``need`` bytes exceed :data:`MEMORY_SHARE` of ``available`` (None: unknown)."""
    if available is None or need <= MEMORY_SHARE * available:
        return
    raise InputError(f"{what} needs about {_size(need)} of memory, more than this machine's {_size(available)} "
                     f"available; {advice}")


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1024 or unit == "PB":
            return f"{n:,.0f} {unit}" if unit == "B" else f"{n:,.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PB"


def available_memory() -> int | None:
    """Bytes this process may still allocate: MemAvailable, capped by a cgroup limit; None
    if the system does not say."""
    found = []
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
            found.append(max(int(limit) - used, 0))
    except (OSError, ValueError):
        pass
    if not found:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError, AttributeError):
            return None
    return min(found)


