"""A damaged sensor is not a pump fault: samples a working sensor cannot give, found per channel
and per stretch, so that they can be marked missing (NaN) before the filters see them.

Pure: arrays in, boolean masks out. Rows of ``y`` (steps, 5) belong to runs given by ``codes``
(rows of one run need not be adjacent, but are taken in row order within their run).

- *impossible*: a sample more than :data:`IMPOSSIBLE_FACTOR` from its reference (the
  operating point, or the run's median), or zero where the channel cannot be (N, M, p_o, q;
  p_i may read zero at atmospheric inlet);
- *stuck*: ``k`` or more identical consecutive samples (a frozen transmitter or logger);
- *clipped*: ``k`` or more samples at the run's maximum (or minimum) of the channel while
  the next value in from it is hit far less often (an input range that saturates); the
  guard keeps a coarsely quantised but working channel, whose extreme levels are hit about
  as often as their neighbours, from being taken for clipped.

At the noise of any real sensor (or 1 % simulated), 10 identical consecutive samples or 10
samples at exactly the maximum do not happen: the checks never fire on simulated data.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pandas as pd

#: A sample this many times off its reference (either way) is physically impossible.
IMPOSSIBLE_FACTOR = 100.0
#: Channels that cannot read zero on a running pump (N, M, p_i, p_o, q): p_i may.
MUST_BE_POSITIVE = np.array([True, True, False, True, True])
#: Robust z (from a running median, MAD-scaled) beyond which calibration drops a sample as a spike.
SPIKE_Z = 6.0
#: Samples of the running median a spike is judged against.
SPIKE_WINDOW = 21
MAD_SCALE = 1.4826


class SensorMasks(NamedTuple):
    impossible: np.ndarray   # (rows, 5) bool
    stuck: np.ndarray        # (rows, 5) bool
    clipped: np.ndarray      # (rows, 5) bool

    @property
    def any(self) -> np.ndarray:
        return self.impossible | self.stuck | self.clipped


def impossible_samples(y: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(rows, 5) True where a sample is more than :data:`IMPOSSIBLE_FACTOR` off ``reference``
    (rows, 5) or (5,), or is zero (or below) on a channel that cannot be."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = y / reference
    far = (ratio > IMPOSSIBLE_FACTOR) | ((ratio < 1.0 / IMPOSSIBLE_FACTOR) & MUST_BE_POSITIVE)
    return far & ~np.isnan(y)


def run_medians(y: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """(rows, 5): each row's run median of every channel (NaN ignored)."""
    return pd.DataFrame(y).groupby(codes).transform("median").to_numpy(dtype=float)


def _segments(values: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(segment id of each row, each segment's length) of runs of equal consecutive values
    within one run (rows in order); NaN never joins a segment."""
    same = np.zeros(len(values), dtype=bool)
    same[1:] = (values[1:] == values[:-1]) & (codes[1:] == codes[:-1])
    seg = np.cumsum(~same) - 1
    return seg, np.bincount(seg)


def stuck_samples(y: np.ndarray, codes: np.ndarray, k: int) -> np.ndarray:
    """(rows, 5) True on every sample of a run of ``k`` or more identical consecutive samples
    of a channel within a run (rows in run order). ``k`` = 0: nothing is stuck."""
    out = np.zeros(y.shape, dtype=bool)
    if k <= 0 or len(y) == 0:
        return out
    for c in range(y.shape[1]):   # five channels, each one vectorised pass
        seg, length = _segments(y[:, c], codes)
        out[:, c] = length[seg] >= k
    return out & ~np.isnan(y)


def clipped_samples(y: np.ndarray, codes: np.ndarray, k: int) -> np.ndarray:
    """(rows, 5) True on the samples at a run's maximum or minimum of a channel when that
    value is hit ``k`` or more times and more than twice as often as the next value in."""
    out = np.zeros(y.shape, dtype=bool)
    if k <= 0 or len(y) == 0:
        return out
    for c in range(y.shape[1]):
        v = pd.Series(y[:, c])
        for side in ("max", "min"):
            edge = v.groupby(codes).transform(side).to_numpy()
            at = v.to_numpy() == edge
            count = pd.Series(at).groupby(codes).transform("sum").to_numpy()
            inner = v.where(~at).groupby(codes).transform(side).to_numpy()
            at_inner = v.to_numpy() == inner
            count_inner = pd.Series(at_inner).groupby(codes).transform("sum").to_numpy()
            out[:, c] |= at & (count >= k) & (count > 2 * count_inner)
    return out


def sensor_masks(y: np.ndarray, codes: np.ndarray, reference: np.ndarray | None, k: int) -> SensorMasks:
    """The three masks; ``reference`` the operating point (5,), or None for each run's median.
    Stuck and clipped stretches are judged after impossible samples are set aside."""
    ref = run_medians(y, codes) if reference is None else np.asarray(reference, dtype=float)
    impossible = impossible_samples(y, ref)
    rest = np.where(impossible, np.nan, y)
    clipped = clipped_samples(rest, codes, k)
    return SensorMasks(impossible, stuck_samples(rest, codes, k) & ~clipped, clipped)   # a run at the bound is clipping


def spikes(y: np.ndarray) -> np.ndarray:
    """(steps, 5) True on single-sample outliers of one run: more than :data:`SPIKE_Z`
    robust σ (1.4826 × MAD of the deviations) from a centred running median of
    :data:`SPIKE_WINDOW` samples, which follows a load step within the window."""
    frame = pd.DataFrame(y)
    centre = frame.rolling(SPIKE_WINDOW, center=True, min_periods=1).median().to_numpy()
    dev = y - centre
    mad = MAD_SCALE * np.nanmedian(np.abs(dev - np.nanmedian(dev, axis=0)), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.abs(dev) / mad
    return (z > SPIKE_Z) & ~np.isnan(y) & (mad > 0)


def stretches(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) step of each run of True in a 1-d mask."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist()))


def steps_text(mask: np.ndarray, most: int = 3) -> str:
    """"150–399" or "12, 40–52, 300–310 and 2 more stretches": the steps of a mask."""
    parts = [f"{a}" if a == b else f"{a}–{b}" for a, b in stretches(mask)]
    shown = ", ".join(parts[:most])
    return shown + (f" and {len(parts) - most} more stretch(es)" if len(parts) > most else "")
