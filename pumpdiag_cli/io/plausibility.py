"""Are a measurement table's values what a working sensor on this pump gives? Pure on arrays.

- the damaged sensor (:mod:`pumpdiag_cli.experiments.sensors`): impossible samples, stuck and
  clipped stretches are marked missing, each run noting what (its ``sensor`` notes, in the
  verdict and summary.json) and each a warning naming the run, the channel and the steps;
- the operating point: each run's channel medians, and the medians of every
  :data:`WINDOW`-step window of a run, against the config's y₀: a factor 2 off is refused
  with the unit the channel is probably in (a logger switching to bar mid-run is named at the
  step it switches), more than 10 % a warning, more than :data:`SCALE_WARN` a warning that a
  scale factor (a gear ratio, a unit) looks missing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from pumpdiag_cli.errors import InputError
from pumpdiag_cli.experiments.sensors import sensor_masks, steps_text
from pumpdiag_cli.units import CHANNELS, INTERNAL_UNITS, UNIT_FACTORS

#: A channel's median this many times off the configured operating point is refused.
REFUSE_FACTOR = 2.0
#: A channel's median more than this far off (relative) gives a warning.
WARN_RELATIVE = 0.10
#: A median this many times off (either way) is named as a likely missing scale factor.
SCALE_WARN = 1.5
#: Steps of the windows whose medians are checked too (not only the whole run's).
WINDOW = 100

Warn = Callable[[str], None] | None


def mark_sensor_faults(y: np.ndarray, codes: np.ndarray, bounds: np.ndarray, order: np.ndarray,
                       nominal: np.ndarray | None, stuck_steps: int, labels: list[str],
                       warn: Warn) -> tuple[np.ndarray, list[tuple[str, ...]]]:
    """``y`` with impossible, stuck and clipped samples set to NaN, and each run's notes
    ("q stuck 150–399 (marked missing)"); rows of run r are ``order[bounds[r]:bounds[r + 1]]``."""
    ys, cs = y[order], codes[order]
    masks = sensor_masks(ys, cs, nominal, stuck_steps)
    bad = masks.any
    notes: list[list[str]] = [[] for _ in range(len(bounds) - 1)]
    if not bad.any():
        return y, [()] * len(notes)
    runs_hit = np.unique(np.searchsorted(bounds, np.flatnonzero(bad.any(axis=1)), side="right") - 1)
    for r in runs_hit:   # only the runs (and channels) with a damaged stretch
        lo, hi = int(bounds[r]), int(bounds[r + 1])
        for c, name in enumerate(CHANNELS):
            unit = INTERNAL_UNITS[name]
            imp, stuck, clip = masks.impossible[lo:hi, c], masks.stuck[lo:hi, c], masks.clipped[lo:hi, c]
            if imp.any():
                notes[r].append(f"{name}: {int(imp.sum())} impossible sample(s) at {steps_text(imp)} (marked missing)")
                _warn(warn, f"warning: {labels[r]}: {name}: {int(imp.sum())} sample(s) more than 100× off the "
                      f"operating point (or zero) at step(s) {steps_text(imp)}: physically impossible, marked missing")
            if stuck.any():
                value = ys[lo + int(np.argmax(stuck)), c]
                notes[r].append(f"{name} stuck {steps_text(stuck)} (marked missing)")
                _warn(warn, f"warning: {labels[r]}: {name} stuck at {value:.6g} {unit} over step(s) "
                      f"{steps_text(stuck)} ({int(stuck.sum())} steps of {stuck_steps} or more identical samples "
                      "in a row, diagnosis.stuck_steps): a frozen sensor, marked missing")
            if clip.any():
                value = ys[lo + int(np.argmax(clip)), c]
                notes[r].append(f"{name} clipped at {value:.6g} {unit} on {int(clip.sum())} steps (marked missing)")
                _warn(warn, f"warning: {labels[r]}: {name} pinned at {value:.6g} {unit} (the run's "
                      f"{'maximum' if value >= np.nanmedian(ys[lo:hi, c]) else 'minimum'}) on {int(clip.sum())} "
                      f"steps within {steps_text(clip)}: a clipped sensor range, marked missing")
    out = y.copy()
    out[order[bad.any(axis=1)]] = np.where(bad[bad.any(axis=1)], np.nan, ys[bad.any(axis=1)])
    return out, [tuple(n) for n in notes]


def _warn(warn: Warn, message: str) -> None:
    if warn is not None:
        warn(message)


def check_plausible(y: np.ndarray, healthy: np.ndarray, codes: np.ndarray, order: np.ndarray,
                    bounds: np.ndarray, labels: list[str] | None, nominal: np.ndarray,
                    units: Mapping[str, str], scales: Mapping[str, float], source: str, warn: Warn) -> None:
    """Each run's channel medians (over ``healthy`` rows) and every window's against y₀:
    a channel that changes within a run is named at the step it changes."""
    rows = healthy
    import pandas as pd  # here: a stream's unit check (monitor) needs none of it

    medians = pd.DataFrame(y[rows]).groupby(codes[rows], sort=True).median().to_numpy()
    run_of = np.unique(codes[rows])
    nominal = np.asarray(nominal, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = medians / nominal
    far = (ratio > REFUSE_FACTOR) | (ratio < 1.0 / REFUSE_FACTOR)
    _check_swapped(medians, ratio, run_of, labels, nominal, source)

    def where(r: int) -> str:
        return f"{labels[r].split(': ', 1)[1]}, " if labels else ""

    _check_windows(y, codes, order, bounds, labels, nominal, units, scales, source)
    if far.any():
        r, c = (int(v) for v in np.argwhere(far)[0])
        name = CHANNELS[c]
        unit = units.get(name, INTERNAL_UNITS[name])
        in_file = medians[r, c] / scales[name]
        raise InputError(f"{source}: {where(run_of[r])}{name}: median {in_file:.4g} is "
                         f"{ratio[r, c]:.3g}× the configured {nominal[c]:.4g} {INTERNAL_UNITS[name]}"
                         + unit_hint(name, in_file, unit, nominal[c]))
    if warn is None:
        return
    off = np.abs(ratio - 1.0)
    for c, name in enumerate(CHANNELS):
        worst = int(np.nanargmax(off[:, c])) if np.isfinite(off[:, c]).any() else None
        if worst is None or off[worst, c] <= WARN_RELATIVE:
            continue
        factor = ratio[worst, c]
        if factor > SCALE_WARN or factor < 1.0 / SCALE_WARN:
            warn(f"warning: {source}: {where(run_of[worst])}{name}: median {medians[worst, c]:.4g} "
                 f"{INTERNAL_UNITS[name]} is {factor:.3g}× the configured {nominal[c]:.4g}: a scale factor looks "
                 f"missing (a gear ratio, a transmitter's range or a unit: --units {name}=…); the filters will see "
                 "this as a fault from the first step")
        else:
            warn(f"warning: {source}: {where(run_of[worst])}{name}: median {medians[worst, c]:.4g} "
                 f"{INTERNAL_UNITS[name]} is {100 * (factor - 1):+.0f} % off the configured {nominal[c]:.4g}: the "
                 "pump may not match the model; consider `pumpdiag calibrate` on a healthy recording")


def _check_swapped(medians: np.ndarray, ratio: np.ndarray, run_of: np.ndarray, labels: list[str] | None,
                   nominal: np.ndarray, source: str) -> None:
    """Two channels each over 25 % off their own y₀ and each within 15 % of the other's are
    swapped columns (a header naming M and q the wrong way
    round gives 2× and 0.5×, which the factor-2 check alone lets through)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        fits = np.abs(medians[:, :, None] / nominal[None, None, :] - 1.0) < 0.15   # [run, a, b]: a fits b's y₀
    off = np.abs(np.log(np.abs(ratio))) > np.log(1.25)
    swapped = fits & np.swapaxes(fits, 1, 2) & off[:, :, None] & off[:, None, :]
    if not swapped.any():
        return
    r, a, b = (int(v) for v in np.argwhere(swapped)[0])
    where = f"{labels[run_of[r]].split(': ', 1)[1]}, " if labels else ""
    raise InputError(f"{source}: {where}{CHANNELS[a]} and {CHANNELS[b]} look swapped: {CHANNELS[a]}'s median "
                     f"{medians[r, a]:.4g} fits {CHANNELS[b]}'s configured {nominal[b]:.4g} "
                     f"{INTERNAL_UNITS[CHANNELS[b]]} and {CHANNELS[b]}'s median {medians[r, b]:.4g} fits "
                     f"{CHANNELS[a]}'s {nominal[a]:.4g} {INTERNAL_UNITS[CHANNELS[a]]}: does the header name them the "
                     "wrong way round?")


def _check_windows(y: np.ndarray, codes: np.ndarray, order: np.ndarray, bounds: np.ndarray,
                   labels: list[str] | None, nominal: np.ndarray, units: Mapping[str, str],
                   scales: Mapping[str, float], source: str) -> None:
    """The median of every :data:`WINDOW`-step window of each run: a factor 2 off y₀ is
    refused, naming the run, the channel and the first step of the window that is off."""
    step = np.empty(len(y), dtype=np.int64)
    counts = np.diff(bounds)
    step[order] = np.arange(len(y)) - np.repeat(bounds[:-1], counts)
    key = codes.astype(np.int64) * (int(counts.max()) // WINDOW + 1) + step // WINDOW
    import pandas as pd

    med = pd.DataFrame(y).groupby(key).transform("median").to_numpy(dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = med / nominal
    far = (ratio > REFUSE_FACTOR) | (ratio < 1.0 / REFUSE_FACTOR)
    if not far.any():
        return
    # a change within the run: windows off beside windows near y₀ (a channel off as a whole,
    # or hovering about a factor 2, is the run median's to name)
    near = (ratio < SCALE_WARN) & (ratio > 1.0 / SCALE_WARN)
    far &= pd.DataFrame(near).groupby(codes).transform("any").to_numpy(dtype=bool)
    if not far.any():
        return
    ys, fs, ss = y[order], far[order], step[order]
    i, c = (int(v) for v in np.argwhere(fs)[0])     # the first row (in run order) of a window off
    r = int(np.searchsorted(bounds, i, side="right") - 1)
    lo, hi = int(bounds[r]), int(bounds[r + 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        each = ys[lo:hi, c] / nominal[c]
    window = slice(i - lo, min(i - lo + WINDOW, hi - lo))
    odd = np.flatnonzero((each[window] > REFUSE_FACTOR) | (each[window] < 1.0 / REFUSE_FACTOR))
    k = int(ss[i]) + (int(odd[0]) if len(odd) else 0)
    name = CHANNELS[c]
    unit = units.get(name, INTERNAL_UNITS[name])
    in_file = float(np.nanmedian(ys[lo:hi, c][window])) / scales[name]
    before = float(np.nanmedian(ys[lo:lo + k, c])) / scales[name] if k > 0 else math.nan
    where = f"{labels[r].split(': ', 1)[1]}, " if labels else ""
    what = (f"changes at step {k} (row {int(order[lo + k]) + 1}) from {before:.4g} to {in_file:.4g} {unit}"
            if k > 0 else f"steps {k}–{window.stop - 1} read {in_file:.4g} {unit}")
    raise InputError(f"{source}: {where}{name}: {what}, {ratio[order[i], c]:.3g}× the configured "
                     f"{nominal[c]:.4g} {INTERNAL_UNITS[name]}: the logger's unit or scale changed within the run"
                     + unit_hint(name, in_file, unit, nominal[c]))


def unit_hint(channel: str, in_file: float, unit: str, nominal: float) -> str:
    """': is it in bar? pass --units p_o=bar' when another unit of the channel fits."""
    best, best_off = None, math.log(1.5)
    for name, f in UNIT_FACTORS[channel].items():
        if f == UNIT_FACTORS[channel].get(unit) or not in_file > 0:
            continue
        off = abs(math.log(in_file * f / nominal))
        if off < best_off:
            best, best_off = name, off
    if best is None:
        return ": check the channel, its unit (--units) and the config's pump section"
    return f": is it in {best}? pass --units {channel}={best}"
