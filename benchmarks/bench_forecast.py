"""Issue 25's acceptance table: the severity and RUL forecast on wear that is not a straight
line, from detection on, on a calibrated plant that differs from the model, and on jittered
time stamps.

Run ``python benchmarks/bench_forecast.py`` (``--seeds N``, default 100; ``--only
profiles,detection,detection-plant,plant,jitter`` to run some parts). Prints, per part:

1. **Profiles** (known fault: the severity filter told the true fault at onset): RUL
   relative error at 50 % of the ramp (median over seeds) and the pooled 90 % coverage of
   ŝ, per fault, for linear (the paper), exponential (``rate: 3``) and random-walk wear,
   with today's linear estimator (``prognosis.models: [linear]``) and with the weighted
   models (``[linear, exponential, random_walk]``), and the weights at 50 %. The simulator's
   random walk draws a path per seed, so its row measures 100 realisations of the wear
   (``--profile "random walk"`` runs that profile only).
2. **From detection on** (``prognosis.from_detection``), MM and SVM-MM(0.98) on the paper's
   linear ramp: the share of steps between the first alarm after onset and the true end of
   life with a forecast, and the RUL error at 50 % of the ramp of that forecast (the
   candidates' mixture before isolation, and after an isolation the candidates' own
   filters do not confirm: ``prognosis.confirm_weight``); 2b the same on part 3's
   calibrated mismatched plant.
3. **A calibrated plant that differs from the model** (swash angle 15.2°, 1.5 % noise on
   p_o and q; ``calibrate`` on 600 healthy steps of it): RUL error at 50 % and pooled
   coverage of the known fault with each ``calibration.carry_uncertainty`` (none, gains,
   noise).
4. **Jittered time stamps**: S1 recorded at 0.1 s ± 30 % with half the sampling rate while
   the wear starts; the median RUL in seconds at half the ramp against the regular
   recording's, with the time column and without it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pumpdiag_cli.config import Config, load_config  # noqa: E402
from pumpdiag_cli.experiments.simulate import simulate, single_fault  # noqa: E402
from pumpdiag_cli.prognosis import degradation as dg  # noqa: E402
from pumpdiag_cli.prognosis.rul import forecast, pooled_coverage, prognosis_metrics  # noqa: E402
from pumpdiag_cli.prognosis.severity import rows_for_faults, severity_interval  # noqa: E402

MODELS = "prognosis.models=[linear,exponential,random_walk]"
PROFILES = {"linear": [], "exponential (rate 3)": ["schedule.profile={kind: exponential, rate: 3}"],
            "random walk": ["schedule.profile={kind: random_walk}"]}


def known_fault(config: Config, fault: str, seeds: int) -> dict[str, float]:
    """The known-fault row of prognosis.csv for one fault: the filter from onset on."""
    scenario = single_fault(config, fault)
    y, base, delta = rows_for_faults(config, simulate(config, scenario, range(seeds)), (fault,))
    run = dg.estimator(config)(config, y, base, delta)
    level = config.prognosis.interval
    if run.models is None:
        fc = forecast(run.s, run.rate, run.cov, 1.0, level)
    else:
        fc = dg.mixture_forecast(run.models, 1.0, level, config.schedule.ramp_steps)
    onset = config.schedule.normal_steps
    steps = y.shape[1]
    valid = np.broadcast_to(np.arange(steps) >= onset, (len(y), steps))
    m = prognosis_metrics(config, severity_interval(run, level), fc, run.cov, valid, scenario.ramps(range(seeds)), onset,
                          config.schedule.ramp_steps, 1.0)
    out = {"rul50": float(np.nanmedian(m["rul_error_50"])),
           "coverage": pooled_coverage(m["valid_steps"], m["covered_steps"])}
    if run.models is not None:
        k = onset + config.schedule.ramp_steps // 2 - 1
        out["weights"] = np.nanmedian(run.models.weights[:, k], axis=0)
    return out


def _print_profile_row(name: str, label: str, rows: dict[str, dict], started: float) -> None:
    """One profile row: each fault's RUL error at 50 % / coverage, and the models' weights."""
    cells = " | ".join(f"{f} {r['rul50']:.3f} / {r['coverage']:.3f}" for f, r in rows.items())
    weights = ""
    if "weights" in next(iter(rows.values())):
        weights = "; weights at 50 % (lin, exp, rw): " + ", ".join(
            f"{f} " + "/".join(f"{w:.2f}" for w in r["weights"]) for f, r in rows.items())
    print(f"{name:22s} {label:16s} {cells}{weights} ({time.perf_counter() - started:.0f} s)")


def profiles(seeds: int, only: str | None = None) -> None:
    print(f"\n## 1. Known fault, {seeds} seeds: RUL error at 50 % / pooled 90 % coverage")
    for name, sets in PROFILES.items():
        if only and name != only:
            continue
        for label, extra in (("today (linear)", []), ("weighted models", [MODELS])):
            config = load_config(None, [*sets, *extra])
            t = time.perf_counter()
            _print_profile_row(name, label, {f: known_fault(config, f, seeds) for f in config.faults}, t)


MISMATCH = ["plant.pump.swash_angle_deg=15.2", "plant.relative_sigma=[0.01,0.01,0.01,0.015,0.015]"]


def calibrated(sets: list[str]) -> Config:
    """The config ``calibrate`` makes on 600 healthy steps of the mismatched plant."""
    from pumpdiag_cli.experiments.calibration import calibrate
    from pumpdiag_cli.experiments.simulate import healthy

    base = load_config(None, [*MISMATCH, *sets])
    return calibrate(base, simulate(base, healthy(600), [0])[0], keep_plant=True).config


def detection(seeds: int, plant: bool = False) -> None:
    from pumpdiag_cli.api import train
    from pumpdiag_cli.commands.severity import single_stage, stage_metrics
    from pumpdiag_cli.experiments.pipeline import diagnose, methods, single_model_set
    from pumpdiag_cli.report import tables

    where = "the calibrated mismatched plant (part 3's)" if plant else "linear ramp"
    print(f"\n## 2{'b' if plant else ''}. From detection on, {seeds} seeds, {where}: share of steps with a "
          "forecast / RUL error at 50 % (median over seeds); confirm_weight 0.1 (the default) and 0 (the "
          "candidates end at isolation)")
    base = calibrated(["prognosis.from_detection=true"]) if plant else load_config(None, ["prognosis.from_detection=true"])
    models = train(base)
    model_set = single_model_set(base)
    for fault in base.faults:
        scenario = single_fault(base, fault)
        y = simulate(base, scenario, range(seeds))
        d = diagnose(base, y, model_set, models[model_set.key], base.diagnosis.alpha_p)
        probs = {tables.method_label(m, a): p[..., d.states.index(fault)] for m, a, p in methods(d)}
        for how, confirm in (("severity", 0.1), ("severity", 0.0), ("diagnosis", 0.1), ("both", 0.1)):
            config = base.model_copy(update={"prognosis": base.prognosis.model_copy(
                update={"candidate_weights": how, "confirm_weight": confirm})})
            stage = single_stage(config, y, d, known=fault)
            m = stage_metrics(config, stage, probs, fault, scenario.ramps(range(seeds)), scenario.onsets[0], scenario.name,
                              range(seeds))
            cells = []
            for label in ("MM", "SVM-MM(0.98)"):
                part = m[[tables.method_label(a, b) == label for a, b in zip(m["method"], m["alpha_p"])]]
                share = float(part["forecast_share"].median())
                err = part["rul_error_50_detection"].to_numpy(dtype=float)
                iso = part["rul_error_50"].to_numpy(dtype=float)
                cells.append(f"{label} {share:.3f} (min {part['forecast_share'].min():.3f}) / {np.nanmedian(err):.3f} "
                             f"(n/a {int(np.isnan(err).sum())}; from isolation: "
                             f"{np.nanmedian(iso) if np.isfinite(iso).any() else float('nan'):.3f}, "
                             f"n/a {int(np.isnan(iso).sum())})")
            print(f"{fault} weights {how:9s} confirm {confirm:.1f}: " + " | ".join(cells))


def plant(seeds: int) -> None:
    print(f"\n## 3. Calibrated plant ≠ model (γ 15.2°, 1.5 % noise on p_o, q), {seeds} seeds: "
          "RUL error at 50 % / pooled coverage, known fault")
    for how in ("none", "gains", "noise"):
        config = calibrated([f"calibration.carry_uncertainty={how}"])
        rows = {f: known_fault(config, f, seeds) for f in config.faults}
        u = config.prognosis.model_uncertainty
        print(f"carry {how:6s} (u = {u}): " + " | ".join(f"{f} {r['rul50']:.3f} / {r['coverage']:.3f}"
                                                        for f, r in rows.items()))


def jitter(seeds: int) -> None:
    from pumpdiag_cli.filters.timestep import relative_dt
    from pumpdiag_cli.prognosis.severity import estimate_severity
    from pumpdiag_cli.pump.faults import combined_theta
    from pumpdiag_cli.pump.model import measure, operating_state

    print(f"\n## 4. Jittered time stamps, {seeds} seeds: median RUL in seconds at t = 20 s (truth 10 s)")
    config = Config()
    steps = 400
    rng = np.random.default_rng(np.random.SeedSequence(2025))
    noise = rng.standard_normal((seeds, steps, 5))
    regular = np.broadcast_to(0.1 * np.arange(steps), (seeds, steps))
    slow = (np.arange(steps) >= 100) & (np.arange(steps) < 200)
    dts = 0.1 * rng.uniform(0.7, 1.3, (seeds, steps)) * np.where(slow, 2.0, 1.0)
    jittered = np.cumsum(dts, axis=1) - dts[:, :1]
    base, delta = np.zeros((seeds, 4)), np.tile(combined_theta(config, ("S1",)), (seeds, 1))
    rows = np.arange(seeds)

    def rul(times: np.ndarray, use_time: bool) -> float:
        s = np.clip((times - 10.0) / 20.0, 0.0, 1.0)
        y = measure(operating_state(config.pump), s[..., None] * combined_theta(config, ("S1",)), config.pump)
        dt, nominal = relative_dt(times)
        run = estimate_severity(config, y * (1 + 0.01 * noise), base, delta, dt=dt if use_time else None)
        k = np.argmin(np.abs(times - 20.0), axis=1)
        return float(np.median(forecast(run.s, run.rate, run.cov, 1.0, 0.9).median[rows, k] * nominal))

    ref = rul(regular, True)
    with_time, without = rul(jittered, True), rul(jittered, False)
    print(f"regular {ref:.3f} s; jittered with the time column {with_time:.3f} s ({with_time / ref - 1:+.1%}), "
          f"counted in steps {without:.3f} s ({without / ref - 1:+.1%})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--only", default="profiles,detection,detection-plant,plant,jitter")
    parser.add_argument("--profile", default=None, choices=list(PROFILES), help="part 1: this profile only")
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, {args.seeds} seeds")
    parts = {"profiles": lambda n: profiles(n, args.profile), "detection": detection, "detection-plant": lambda n: detection(n, plant=True),
             "plant": plant, "jitter": jitter}
    for name in args.only.split(","):
        t = time.perf_counter()
        parts[name](args.seeds)
        print(f"({name}: {time.perf_counter() - t:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
