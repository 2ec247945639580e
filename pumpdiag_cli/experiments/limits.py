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


