"""What the figures cost a user: ``diagnose --measurements`` of a 20-run × 400-step file with the
default figures against ``--no-figures``, and (with ``--reproduce``) ``reproduce`` with its
figures against ``--figures none``; each pair run side by side, alternating, in fresh processes.

The file is 5 seeds of each of S1–S4 on a plant that differs from the model (geometry, losses,
per-channel noise, a wandering load: tests/test_plant.py's MISMATCH), diagnosed with a config
calibrated on a healthy recording of that plant and a model trained once beforehand (training
is in neither timing). Prints each time, the ratios (median of the pairs) and ``uptime``'s load.

    python benchmarks/bench_figures.py [--pairs 3] [--reproduce] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MISMATCH = ["plant.pump.plunger_diameter_mm=6.12", "plant.pump.swash_angle_deg=15.3",
            "plant.pump.volumetric_efficiency=0.88", "plant.pump.hydromechanical_efficiency=0.9",
            "plant.relative_sigma=[0.005,0.03,0.01,0.02,0.015]", "plant.profile.load_wander=0.02",
            "plant.profile.speed_wander=0.005"]


def pumpdiag(*args: str) -> float:
    """Run ``pumpdiag *args`` in a fresh interpreter; its wall time in seconds."""
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pumpdiag_cli", *args, "-q"], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def load() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip().split("load average:")[-1].strip()


def build(folder: Path) -> tuple[Path, Path, Path]:
    """(the 20-run file, the calibrated config, the trained model) in ``folder``."""
    import pandas as pd

    from pumpdiag_cli.config import load_config
    from pumpdiag_cli.experiments.simulate import healthy, simulate
    from pumpdiag_cli.units import CHANNELS

    plant = load_config(None, MISMATCH)
    pd.DataFrame(simulate(plant, healthy(600, "file"), [0])[0], columns=CHANNELS).to_csv(folder / "healthy.csv",
                                                                                          index=False)
    pumpdiag("calibrate", "--measurements", str(folder / "healthy.csv"), "--out", str(folder / "cal"), "--no-figures")
    sets = [f"--set={s}" for s in MISMATCH]
    pumpdiag("simulate", *sets, "--fault", "all", "--seeds", "5", "--out", str(folder / "sim"), "--no-figures")
    frame = pd.read_csv(folder / "sim" / "measurements.csv")
    frame.insert(0, "run", frame["scenario"] + "-" + frame["seed"].astype(str))
    frame = frame.drop(columns=["scenario", "seed", "step"])
    frame.to_csv(folder / "runs.csv", index=False)
    config = folder / "cal" / "config.yaml"
    pumpdiag("train-svm", "--config", str(config), "--out", str(folder / "svm"))
    return folder / "runs.csv", config, folder / "svm" / "svm.skops"


def pairs(name: str, n: int, with_figures: list[str], without: list[str], folder: Path) -> float:
    """``n`` alternating pairs; prints each and returns the median ratio with / without."""
    ratios = []
    for k in range(n):
        before = load()
        a = pumpdiag(*with_figures, "--out", str(folder / f"{name}-fig-{k}"), "--force")
        b = pumpdiag(*without, "--out", str(folder / f"{name}-none-{k}"), "--force")
        ratios.append(a / b)
        print(f"{name} pair {k + 1}: figures {a:6.2f} s, none {b:6.2f} s, ratio {a / b:.2f}   "
              f"(load before: {before})", flush=True)
    ratio = statistics.median(ratios)
    print(f"{name}: median ratio {ratio:.2f} over {n} pairs (load now: {load()})", flush=True)
    return ratio


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--reproduce", action="store_true", help="also time reproduce (minutes)")
    parser.add_argument("--keep", type=Path, help="work in this folder and keep it")
    args = parser.parse_args()
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench-figures-"))
    folder.mkdir(parents=True, exist_ok=True)
    print(f"{os.cpu_count()} cores; load {load()}; work folder {folder}", flush=True)
    runs, config, model = build(folder)
    base = ["diagnose", "--config", str(config), "--model", str(model), "--measurements", str(runs)]
    pumpdiag(*base, "--no-figures", "--out", str(folder / "warm"), "--force")   # JIT and file caches warm
    results = {"diagnose": pairs("diagnose", args.pairs, base, [*base, "--no-figures"], folder)}
    if args.reproduce:
        results["reproduce"] = pairs("reproduce", args.pairs, ["reproduce"], ["reproduce", "--figures", "none"],
                                     folder)
    targets = {"diagnose": 1.5, "reproduce": 1.3}
    for name, ratio in results.items():
        print(f"{name}: {ratio:.2f}× without figures (target ≤ {targets[name]}×)")


if __name__ == "__main__":
    main()
