"""The detectors' false-alarm rate on recordings, with thresholds from `pumpdiag calibrate`.

For each of a few plants the filters' model did not make (geometry a few per cent off,
η_v and η_hm 0.85–1, 0.5–3 % noise per channel, load and speed wander): a healthy
recording of ``--cal-steps`` steps is calibrated on (`pumpdiag calibrate`, which sets
``diagnosis.detectors.<name>.threshold`` for ``diagnosis.target_arl0``), then ANOTHER
healthy recording of the same plant, ``--test-steps`` long, is diagnosed with
`pumpdiag diagnose --method CUSUM --method chi2 --method GLR --measurements FILE`. A false
alarm is an alarmed step (as `compare` counts them), from alarms.csv; the rate is printed
beside the target 1/ARL₀ and their ratio.

    python benchmarks/bench_detectors_field.py                 # 4 plants, 2,000 + 20,000 steps
    python benchmarks/bench_detectors_field.py --cal-steps 10000
    python benchmarks/bench_detectors_field.py --pairs 0:1,4:5   # two (calibration, test) recordings per plant

``--pairs`` names the simulated runs (seeds) calibrated on and diagnosed, as cal:test pairs;
each pair is another calibration recording and another test recording of the same plant.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import pumpdiag_cli as pdg  # noqa: E402

#: Plants that differ from the model (the issue's description of "pumps the model did not make").
PLANTS = {
    "A": ["plant.pump.plunger_diameter_mm=6.12", "plant.pump.swash_angle_deg=15.3",
          "plant.pump.volumetric_efficiency=0.88", "plant.pump.hydromechanical_efficiency=0.9",
          "plant.relative_sigma=[0.005,0.03,0.01,0.02,0.015]", "plant.profile.load_wander=0.02",
          "plant.profile.speed_wander=0.005"],
    "B": ["plant.pump.plunger_diameter_mm=5.9", "plant.pump.swash_angle_deg=14.8",
          "plant.pump.volumetric_efficiency=0.95", "plant.pump.hydromechanical_efficiency=0.86",
          "plant.relative_sigma=[0.03,0.005,0.015,0.01,0.02]", "plant.profile.load_wander=0.01"],
    "C": ["plant.pump.plunger_diameter_mm=6.05", "plant.pump.volumetric_efficiency=0.92",
          "plant.pump.hydromechanical_efficiency=0.97", "plant.relative_sigma=[0.01,0.01,0.01,0.01,0.01]",
          "plant.profile.load_wander=0.005"],
    "D": ["plant.pump.swash_angle_deg=15.2", "plant.pump.volumetric_efficiency=0.87",
          "plant.pump.hydromechanical_efficiency=0.93", "plant.relative_sigma=[0.005,0.02,0.02,0.005,0.03]",
          "plant.profile.speed_wander=0.005", "plant.profile.load_wander=0.02"],
}


def cli(*args: str, env: dict) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "pumpdiag_cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"pumpdiag {' '.join(args)} failed ({done.returncode}):\n{done.stderr}")
    return done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plants", default=",".join(PLANTS), help="which plants (A,B,C,D)")
    ap.add_argument("--cal-steps", type=int, default=2000)
    ap.add_argument("--test-steps", type=int, default=20000)
    ap.add_argument("--arl0", type=float, default=1000.0)
    ap.add_argument("--pairs", default="0:1", help="cal:test seeds, comma-separated (e.g. 0:1,2:3)")
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.setdefault("PUMPDIAG_CACHE_DIR", tempfile.mkdtemp(prefix="pumpdiag-bench-cache-"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="pumpdiag-bench-det-") as tmp:
        tmp = Path(tmp)
        pairs = [tuple(int(v) for v in p.split(":")) for p in args.pairs.split(",")]
        for name in args.plants.split(","):
            t0 = time.perf_counter()
            config = pdg.load_config(None, PLANTS[name])
            record = pdg.simulate(config, "S0", seeds=1 + max(max(p) for p in pairs),
                                  steps=max(args.cal_steps, args.test_steps))
            for cal_seed, test_seed in pairs:
                tag = f"{name}_{cal_seed}_{test_seed}"
                cal_file, test_file = tmp / f"{tag}_cal.csv", tmp / f"{tag}_test.csv"
                record[record["seed"] == cal_seed].head(args.cal_steps).to_csv(cal_file, index=False)
                record[record["seed"] == test_seed].head(args.test_steps).to_csv(test_file, index=False)
                sets = ([a for s in PLANTS[name] for a in ("--set", s)]
                        + ["--set", f"diagnosis.target_arl0={args.arl0:g}"])
                t1 = time.perf_counter()
                cli("calibrate", "--measurements", str(cal_file), "--out", str(tmp / f"{tag}_cal"), "-q", *sets,
                    env=env)
                cal_time = time.perf_counter() - t1
                calibrated = tmp / f"{tag}_cal" / "config.yaml"
                out = tmp / f"{tag}_diag"
                cli("diagnose", "--config", str(calibrated), "--measurements", str(test_file), "--out", str(out),
                    "--method", "CUSUM", "--method", "chi2", "--method", "GLR", "--probabilities", "none",
                    "--no-figures", "--set", "prognosis.write=false", "-q", env=env)
                alarms = pd.read_csv(out / "alarms.csv")
                summary = json.loads((out / "summary.json").read_text())
                thresholds = pdg.load_config(calibrated).diagnosis.detectors
                for method in ("CUSUM", "chi2", "GLR-mean", "GLR-ramp"):
                    mine = alarms[alarms["method"] == method]
                    steps = int(mine["steps"].sum())
                    episodes = next(m["alarms"] for m in summary["runs"][0]["methods"] if m["label"] == method)
                    rate = steps / args.test_steps
                    rows.append({"plant": name, "cal": cal_seed, "test": test_seed, "method": method,
                                 "threshold": thresholds.of(method).threshold, "alarmed_steps": steps,
                                 "alarms": episodes, "rate": rate, "target": 1 / args.arl0,
                                 "ratio": rate * args.arl0, "calibrate_s": cal_time})
            print(f"plant {name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    table = pd.DataFrame(rows)
    print(f"calibrated on {args.cal_steps} healthy steps, diagnosed on another {args.test_steps} healthy steps "
          f"of the same plant; target ARL0 {args.arl0:g} (rate {1 / args.arl0:g}); ratio = rate / target")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))


if __name__ == "__main__":
    main()
