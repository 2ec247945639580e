"""Detection and isolation metrics (SPEC §7; paper Eq. 22–23), over leading axes.

"Never reached" is NaN in arrays and an empty cell in CSV files ("/" in Markdown), never a
number.
"""

from __future__ import annotations

import numpy as np


def first_step(condition: np.ndarray, start: int | np.ndarray = 0) -> np.ndarray:
    """Index of the first step k ≥ ``start`` where ``condition`` (..., steps) holds, else −1."""
    steps = condition.shape[-1]
    k = np.arange(steps)
    start = np.asarray(start)[..., None]
    hit = condition & (k >= start)
    return np.where(hit.any(axis=-1), np.argmax(hit, axis=-1), -1)


def epsilon(step: np.ndarray, onset: int | np.ndarray, ramp_steps: int) -> np.ndarray:
    """ε = (k − k₀) / T (Eq. 22–23); NaN where the step was never reached (−1)."""
    step = np.asarray(step)
    return np.where(step >= 0, (step - onset) / ramp_steps, np.nan)


def detection_step(p_normal: np.ndarray, onset: int | np.ndarray, threshold: float) -> np.ndarray:
    """First k ≥ k₀ with p_normal < threshold, else −1. ``p_normal`` (..., steps)."""
    return first_step(p_normal < threshold, onset)


def isolation_step(p_fault: np.ndarray, onset: int | np.ndarray, threshold: float) -> np.ndarray:
    """First k ≥ k₀ with p_true_fault > threshold, else −1."""
    return first_step(p_fault > threshold, onset)


def false_alarm_steps(p_normal: np.ndarray, onset: int, threshold: float) -> np.ndarray:
    """Steps before k₀ on which the normal state is not asserted (p_normal < threshold)."""
    return (p_normal[..., :onset] < threshold).sum(axis=-1)


def wrong_isolation_steps(p: np.ndarray, true_index: int | None, onset: int, threshold: float,
                          stop: int | None = None) -> np.ndarray:
    """Steps in [k₀, stop) on which a fault other than the true one is above the threshold.

    ``p`` (..., steps, models) with model 0 the normal state; ``true_index`` None means the
    true fault is not in the model set, so every fault held above the threshold is wrong.
    """
    above = p[..., onset:stop, 1:] > threshold
    if true_index is not None:
        above = np.delete(above, true_index - 1, axis=-1)
    return above.any(axis=-1).sum(axis=-1)


def unknown_steps(p: np.ndarray, onset: int, threshold: float, stop: int | None = None) -> np.ndarray:
    """Steps in [k₀, stop) on which no state is above the threshold (Eq. 13 gives "unknown")."""
    return (~(p[..., onset:stop, :] > threshold).any(axis=-1)).sum(axis=-1)


def single_fault_metrics(p: np.ndarray, true_index: int | None, onset: int, ramp_steps: int,
                         threshold: float) -> dict[str, np.ndarray]:
    """ε_d, ε_i, false-alarm and wrong-isolation steps of probabilities ``p`` (..., steps, m).

    Also the unknown steps after onset, which matter for faults outside the catalogue
    (``true_index`` None, where ε_i is NaN by definition).
    """
    det = detection_step(p[..., 0], onset, threshold)
    if true_index is None:
        eps_i = np.full(det.shape, np.nan)
    else:
        eps_i = epsilon(isolation_step(p[..., true_index], onset, threshold), onset, ramp_steps)
    return {
        "eps_d": epsilon(det, onset, ramp_steps),
        "eps_i": eps_i,
        "false_alarm_steps": false_alarm_steps(p[..., 0], onset, threshold),
        "wrong_isolation_steps": wrong_isolation_steps(p, true_index, onset, threshold),
        "unknown_steps": unknown_steps(p, onset, threshold),
    }


def summarise(values: np.ndarray, axis: int = 0, level: float = 0.90) -> dict[str, np.ndarray]:
    """Median and central ``level`` interval over seeds of the seeds that reached it, and
    how many never did. All NaN → NaN statistics."""
    values = np.asarray(values, dtype=float)
    lo, hi = (1 - level) / 2, 1 - (1 - level) / 2
    with np.errstate(all="ignore"), _quiet_nan():
        return {
            "median": np.nanmedian(values, axis=axis),
            "lo": np.nanquantile(values, lo, axis=axis),
            "hi": np.nanquantile(values, hi, axis=axis),
            "never": np.isnan(values).sum(axis=axis),
            "n": np.full(np.delete(values.shape, axis), values.shape[axis]),
        }


class _quiet_nan:
    """Silence numpy's "All-NaN slice" warning: an all-never column is a valid result."""

    def __enter__(self):
        import warnings
        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)


def two_fault_metrics(p: np.ndarray, states: tuple[str, ...], first: str, second: str, switch: np.ndarray,
                      onsets: tuple[int, int], ramp_steps: int, threshold: float) -> dict[str, np.ndarray]:
    """ε of each fault of a two-fault run, the second measured from the second onset (SPEC §7).

    ``p`` (..., steps, states) with NaN for states outside the set in use; ``switch`` (...)
    the step after which the updated set {F, F+j} took over (−1: never). The second fault
    can only be detected or isolated once the updated set is in use.
    """
    k0, k1 = onsets
    steps = p.shape[-2]
    k = np.arange(steps)
    normal, f, fg = states.index("S0"), states.index(first), states.index(f"{first}+{second}")
    p_normal, p_f, p_fg = p[..., normal], p[..., f], p[..., fg]
    switched = switch >= 0
    in_set2 = switched[..., None] & (k > switch[..., None])
    start2 = np.where(switched, np.maximum(k1, switch + 1), steps)
    det2 = first_step((p_f < threshold) & in_set2, start2)
    iso2 = first_step((p_fg > threshold) & in_set2, start2)
    others1 = [i for i, s in enumerate(states) if s != first and s != "S0" and "+" not in s]
    others2 = [i for i, s in enumerate(states) if "+" in s and s != f"{first}+{second}"]
    stop1 = np.where(switched, switch, steps)[..., None]
    wrong1 = ((p[..., others1] > threshold).any(axis=-1) & (k >= k0) & (k < stop1)).sum(axis=-1)
    wrong2 = ((p[..., others2] > threshold).any(axis=-1) & in_set2 & (k >= k1)).sum(axis=-1)
    return {
        "eps_d_1": epsilon(detection_step(p_normal, k0, threshold), k0, ramp_steps),
        "eps_i_1": epsilon(switch, k0, ramp_steps),
        "eps_d_2": epsilon(det2, k1, ramp_steps),
        "eps_i_2": epsilon(iso2, k1, ramp_steps),
        "false_alarm_steps_1": false_alarm_steps(p_normal, k0, threshold),
        "false_alarm_steps_2": ((p_f < threshold) & in_set2 & (k < k1)).sum(axis=-1),
        "wrong_isolation_steps_1": wrong1,
        "wrong_isolation_steps_2": wrong2,
        "switch_step": switch,
    }


class OnlineMetrics:
    """:func:`single_fault_metrics` accumulated step by step, for probabilities that are
    never stored whole (a sweep's seeds × α_p × steps × models). Feed ``update(k, p)`` with
    p of shape (models, ...) for k = 0, 1, …; ``result()`` gives the same dict."""

    def __init__(self, shape: tuple[int, ...], true_index: int | None, onset: int, ramp_steps: int,
                 threshold: float):
        self.true_index, self.onset, self.ramp_steps, self.threshold = true_index, onset, ramp_steps, threshold
        self.det = np.full(shape, -1)
        self.iso = np.full(shape, -1)
        self.false_alarm = np.zeros(shape, dtype=int)
        self.wrong = np.zeros(shape, dtype=int)
        self.unknown = np.zeros(shape, dtype=int)

    def update(self, k: int, p: np.ndarray) -> None:
        above = p > self.threshold
        normal_low = p[0] < self.threshold
        if k < self.onset:
            self.false_alarm += normal_low
            return
        self.det = np.where((self.det < 0) & normal_low, k, self.det)
        faults = list(range(1, len(p)))
        if self.true_index is not None:
            self.iso = np.where((self.iso < 0) & above[self.true_index], k, self.iso)
            faults.remove(self.true_index)
        if faults:
            self.wrong += above[faults].any(axis=0)
        self.unknown += ~above.any(axis=0)

    def result(self) -> dict[str, np.ndarray]:
        eps_i = (epsilon(self.iso, self.onset, self.ramp_steps) if self.true_index is not None
                 else np.full(self.det.shape, np.nan))
        return {
            "eps_d": epsilon(self.det, self.onset, self.ramp_steps),
            "eps_i": eps_i,
            "false_alarm_steps": self.false_alarm,
            "wrong_isolation_steps": self.wrong,
            "unknown_steps": self.unknown,
        }
