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
5. **Why one weighted set cannot meet all three profiles** (``--only weights``): the
   evidence (log Bayes factor, lin − exp and lin − rw, median over seeds) the three models'
   filters gather on the healthy steps and from onset to half the ramp; the most any
   detector could gather there (the expected log-likelihood ratio of the noise-free
   rate-3 exponential against its best straight line, and back, from the measurement
   model's sensitivity to s and the 1 % noise); S4's mixture RUL error at 50 % with the
   healthy steps' evidence left out and a prior log-odds b for the exponential model at
   onset; and with today's weights after 30 and 400 healthy steps instead of 100.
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


def _logliks(config: Config, y: np.ndarray, base: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Each model's one-step log-likelihoods (models, rows, steps), as estimate_models weighs them."""
    from pumpdiag_cli.prognosis.severity import estimate_severity

    out = []
    for name in config.prognosis.models:
        if name == "exponential":
            out.append(dg.exponential_run(config, y, base, delta)[2])
        else:
            tuning = dg.walk_tuning(config)[0] if name == "random_walk" else None
            out.append(estimate_severity(config, y, base, delta, compiled=False, tuning=tuning).loglik)
    return np.stack(out)


def information_bound(config: Config, fault: str) -> tuple[float, float]:
    """The expected log-likelihood ratio (nats) over the first half of the ramp of the
    noise-free rate-3 exponential severity against its least-squares straight line (free
    offset and slope), and of the straight line against its best rate-3 exponential (free
    offset and scale), with s measured at the per-step information Σ_c (∂ln g_c/∂s)²/σ_c²
    at the operating point: what any estimator could learn there, ½ Σ r²/σ_s²."""
    from pumpdiag_cli.pump.faults import combined_theta
    from pumpdiag_cli.pump.model import measure, operating_state

    x = operating_state(config.pump)
    d = combined_theta(config, (fault,))[None]
    h = 1e-4
    y0, y1 = measure(x, 0 * d, config.pump)[0], measure(x, h * d, config.pump)[0]
    sigma = np.broadcast_to(np.asarray(config.noise.relative_sigma, dtype=float), (5,))
    info = float(np.sum(((y1 - y0) / h / y0 / sigma) ** 2))
    u = np.arange(config.schedule.ramp_steps // 2) / config.schedule.ramp_steps
    curve, line = (np.exp(3 * u) - 1) / (np.exp(3) - 1), u
    out = []
    for truth, other in ((curve, u), (line, np.exp(3 * u) - 1)):
        a = np.stack([np.ones_like(u), other], axis=1)
        r = truth - a @ np.linalg.lstsq(a, truth, rcond=None)[0]
        out.append(0.5 * info * float(np.sum(r * r)))
    return out[0], out[1]


def weights(seeds: int) -> None:
    from pumpdiag_cli.prognosis.severity import severity_interval

    print(f"\n## 5. Why one weighted set cannot meet all three profiles, {seeds} seeds, {MODELS}")
    print("bound (nats, first half of the ramp): " + "; ".join(
        "{} exp→line {:.2f}, line→exp {:.2f}".format(f, *information_bound(Config(), f)) for f in Config().faults))
    priors = (0.0, 1.0, 2.0, 3.0, 4.0)
    for name, sets in PROFILES.items():
        for normal in (100, 30, 400):
            config = load_config(None, [*sets, MODELS, f"schedule.normal_steps={normal}"])
            onset, ramp = config.schedule.normal_steps, config.schedule.ramp_steps
            k = onset + ramp // 2 - 1
            for fault in config.faults if normal == 100 else ("S4",):
                t = time.perf_counter()
                scenario = single_fault(config, fault)
                y, base, delta = rows_for_faults(config, simulate(config, scenario, range(seeds)), (fault,))
                run = dg.estimate_models(config, y, base, delta)
                truth = scenario.ramps(range(seeds))
                steps = y.shape[1]
                valid = np.broadcast_to(np.arange(steps) >= onset, (len(y), steps))

                def rul50(runs) -> float:
                    fc = dg.mixture_forecast(runs, 1.0, config.prognosis.interval, ramp)
                    m = prognosis_metrics(config, severity_interval(run, config.prognosis.interval), fc, run.cov,
                                          valid, truth, onset, ramp, 1.0)
                    return float(np.nanmedian(m["rul_error_50"]))

                today = rul50(run.models)
                if normal != 100:
                    print(f"{name:22s} {fault} {normal} healthy steps: today's weights {today:.3f} "
                          f"(w at 50 % {'/'.join(f'{w:.2f}' for w in np.nanmedian(run.models.weights[:, k], axis=0))})")
                    continue
                ll = _logliks(config, y, base, delta)
                pre, post = ll[:, :, :onset].sum(-1), ll[:, :, onset:k + 1].sum(-1)
                cells = [f"{name:22s} {fault} evidence lin−exp healthy {np.median(pre[0] - pre[1]):+.2f}, "
                         f"onset→50 % {np.median(post[0] - post[1]):+.2f} (sd {np.std(post[0] - post[1]):.2f}); "
                         f"lin−rw {np.median(pre[0] - pre[2]):+.2f}, {np.median(post[0] - post[2]):+.2f}; "
                         f"RUL error at 50 %: today {today:.3f}"]
                masked = ll.copy()
                masked[:, :, :onset] = 0.0
                for b in priors:
                    log_w = np.array([b if m == "exponential" else 0.0 for m in config.prognosis.models])
                    log_w = np.tile(log_w - np.log(np.exp(log_w).sum()), (len(y), 1))
                    w = dg.weights_from(masked, config.prognosis.model_switch, log_w)[0]
                    cells.append(f"b {b:+.0f} {rul50(run.models._replace(weights=w)):.3f}")
                print("; from onset with prior b: ".join(cells[:2]) + ", " + ", ".join(cells[2:])
                      + f" ({time.perf_counter() - t:.0f} s)", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--only", default="profiles,detection,detection-plant,plant,jitter,weights")
    parser.add_argument("--profile", default=None, choices=list(PROFILES), help="part 1: this profile only")
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, {args.seeds} seeds")
    parts = {"profiles": lambda n: profiles(n, args.profile), "detection": detection, "detection-plant": lambda n: detection(n, plant=True),
             "plant": plant, "jitter": jitter, "weights": weights}
    for name in args.only.split(","):
        t = time.perf_counter()
        parts[name](args.seeds)
        print(f"({name}: {time.perf_counter() - t:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
