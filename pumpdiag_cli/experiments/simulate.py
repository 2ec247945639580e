"""Measurements of a scenario for a batch of seeds (SPEC §2, "Data").

Randomness enters only here and in SVM training, always through a
``numpy.random.Generator`` built from a ``SeedSequence`` keyed by what is being run
(base seed, a stable hash of the scenario name, the seed index) — never by worker or by
order, so any chunking of seeds over any number of workers gives the same numbers.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pumpdiag_cli.config import Config, ScheduleConfig
from pumpdiag_cli.pump.faults import (
    NORMAL,
    combined_theta,
    held_ramp,
    profile_values,
    single_fault_ramp,
    theta_of,
    two_fault_ramps,
    two_fault_schedule,
)
from pumpdiag_cli.pump.model import measure, nominal_measurement, operating_state


def stable_key(name: str) -> int:
    """A 32-bit key of a name that is the same on every machine and Python run."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:4], "little")


def generator(base_seed: int, domain: str, index: int) -> np.random.Generator:
    """The generator of run ``index`` of ``domain`` (a scenario name, or "svm-train:…")."""
    return np.random.default_rng(np.random.SeedSequence(base_seed, spawn_key=(stable_key(domain), index)))


@dataclass(frozen=True)
class Walks:
    """How a random-walk scenario draws its severity paths: one per (scenario, seed index)
    and fault, keyed by the base seed, the scenario's name, the fault's order and the seed
    index (never by worker or order of the seeds), so a chunk of seeds draws the same paths
    as the whole run."""

    base_seed: int
    schedule: ScheduleConfig
    changes: tuple[np.ndarray, ...]   # (4,) the full θ of each fault, in order of onset

    def severities(self, name: str, seed_indices: Sequence[int]) -> tuple[np.ndarray, ...]:
        """Each fault's severity r(k) per seed, (seeds, steps) each."""
        t = self.schedule.ramp_steps
        values = [np.stack([profile_values(self.schedule.profile, t, profile_generator_of(self.base_seed, name, order, i))
                            for i in seed_indices]).reshape(len(seed_indices), t)
                  for order in range(1, len(self.changes) + 1)]
        if len(values) == 1:
            return (held_ramp(self.schedule, values[0]),)
        return two_fault_schedule(self.schedule, values[0], values[1])


@dataclass(frozen=True)
class Scenario:
    """What happens to the pump over the steps of one experiment.

    ``theta`` and ``ramp`` are the same for every seed, except on a random-walk profile
    (``walks``), where every seed has a path of its own and they are None: read them through
    :meth:`thetas` / :meth:`ramps` / :meth:`severities`, which work for every profile."""

    name: str                    # "S1", "S1+S2", "U1"
    faults: tuple[str, ...]      # the faults in order of onset
    theta: np.ndarray | None     # (steps, 4) the true parameter change per step (None: per seed)
    ramp: np.ndarray | None      # (steps,) severity of the fault developing at that step (None: per seed)
    true_state: np.ndarray       # (steps,) str: S0 before onset, then the fault (combined: "S1+S2")
    onsets: tuple[int, ...]      # first ramp step of each fault
    ramp_steps: int              # transition length T of Eq. 22–23
    walks: Walks | None = None   # a random-walk profile: the paths, drawn per seed
    fault_ramps: tuple[np.ndarray, ...] | None = None   # (steps,) each fault's severity (shared paths)

    @property
    def steps(self) -> int:
        return len(self.true_state)

    @property
    def per_seed(self) -> bool:
        """Whether each seed has a severity path of its own (a random-walk profile)."""
        return self.walks is not None

    def severities(self, seed_indices: Sequence[int]) -> tuple[np.ndarray, ...]:
        """Each fault's true severity: (steps,) shared by the seeds, or (seeds, steps) per seed."""
        if self.walks is not None:
            return self.walks.severities(self.name, seed_indices)
        return self.fault_ramps if self.fault_ramps is not None else (self.ramp,)

    def ramps(self, seed_indices: Sequence[int]) -> np.ndarray:
        """The severity of the fault developing at each step: ``ramp`` (steps,), or
        (seeds, steps) per seed."""
        if self.walks is None:
            return self.ramp
        r = self.severities(seed_indices)
        return r[0] if len(r) == 1 else np.where(np.arange(self.steps) >= self.onsets[1], r[1], r[0])

    def thetas(self, seed_indices: Sequence[int]) -> np.ndarray:
        """The true parameter change: ``theta`` (steps, 4), or (seeds, steps, 4) per seed."""
        if self.walks is None:
            return self.theta
        return sum(r[..., None] * change for r, change in zip(self.severities(seed_indices), self.walks.changes))


def profile_generator_of(base_seed: int, scenario: str, order: int, seed_index: int) -> np.random.Generator:
    """The generator of a random-walk severity path: fault ``order`` (1, 2) of ``scenario``
    on seed ``seed_index``."""
    return generator(base_seed, f"profile:{scenario}:{order}", int(seed_index))


def _walks(config: Config, changes: Sequence[np.ndarray]) -> Walks | None:
    if config.schedule.profile.kind != "random_walk":
        return None
    return Walks(config.monte_carlo.base_seed, config.schedule, tuple(changes))


def _single(config: Config, name: str, change: np.ndarray) -> Scenario:
    onset = config.schedule.normal_steps
    steps = onset + config.schedule.ramp_steps + config.schedule.fault_steps
    true_state = np.where(np.arange(steps) >= onset, name, NORMAL)
    walks = _walks(config, [change])
    if walks is not None:
        return Scenario(name, (name,), None, None, true_state, (onset,), config.schedule.ramp_steps, walks)
    ramp = single_fault_ramp(config.schedule)
    return Scenario(name, (name,), ramp[:, None] * change, ramp, true_state, (onset,), config.schedule.ramp_steps)


def single_fault(config: Config, fault: str) -> Scenario:
    """The paper's single-fault run: 100 normal, 200 ramp, 100 full (SPEC §2)."""
    return _single(config, fault, theta_of(config.faults[fault].change))


def unknown_fault(config: Config, name: str) -> Scenario:
    """A single-fault run whose change is outside the catalogue (``scenarios.unknown``)."""
    return _single(config, name, theta_of(config.scenarios.unknown[name]))


def two_faults(config: Config, first: str, second: str) -> Scenario:
    """Two faults in sequence: 100/200/100/200/100 with the first held (SPEC §2, §8)."""
    name = f"{first}+{second}"
    s = config.schedule
    onsets = (s.normal_steps, s.normal_steps + s.ramp_steps + s.fault_steps)
    k = np.arange(onsets[1] + s.ramp_steps + s.fault_steps)
    true_state = np.where(k >= onsets[1], name, np.where(k >= onsets[0], first, NORMAL))
    changes = (combined_theta(config, (first,)), combined_theta(config, (second,)))
    walks = _walks(config, changes)
    if walks is not None:
        return Scenario(name, (first, second), None, None, true_state, onsets, s.ramp_steps, walks)
    r1, r2 = two_fault_ramps(s)
    theta = r1[:, None] * changes[0] + r2[:, None] * changes[1]
    ramp = np.where(k >= onsets[1], r2, r1)
    return Scenario(name, (first, second), theta, ramp, true_state, onsets, s.ramp_steps, fault_ramps=(r1, r2))


def healthy(steps: int, name: str = "healthy") -> Scenario:
    """``steps`` steps of the healthy pump (what ``calibrate`` learns from)."""
    return Scenario(name, (), np.zeros((steps, 4)), np.zeros(steps), np.full(steps, NORMAL), (steps,), 1)


def scenario_by_name(config: Config, name: str) -> Scenario:
    """"S1" (catalogue), "S1+S2" (a pair) or a key of ``scenarios.unknown``."""
    if "+" in name:
        first, _, second = name.partition("+")
        return two_faults(config, first, second)
    if name in config.scenarios.unknown:
        return unknown_fault(config, name)
    return single_fault(config, name)


def clean_measurements(config: Config, scenario: Scenario, seed_indices: Sequence[int] = (0,)) -> np.ndarray:
    """Noise-free y = g(x₀, θ(k)) of the model with the true state held at the operating
    point, (steps, 5) (on a random walk (seeds, steps, 5), one path per seed)."""
    return measure(operating_state(config.pump), scenario.thetas(seed_indices), config.pump)


def sigma_array(sigma: float | Sequence[float]) -> float | np.ndarray:
    """A relative σ as it multiplies ε (…, 5): a plain number, or the five channels' σ."""
    return sigma if isinstance(sigma, float | int) else np.asarray(sigma, dtype=float)


def _level(steps: Sequence[tuple[int, float]], n_steps: int) -> np.ndarray | None:
    """(1 + change) per step of a step profile, shape (n_steps,); None when flat."""
    if not steps:
        return None
    level = np.ones(n_steps)
    for at, change in steps:
        level[at:] = 1.0 + change
    return level


def _wander(rng_stream: np.ndarray, sigma: float, tau: float) -> np.ndarray:
    """A stationary AR(1) of standard deviation ``sigma`` and correlation time ``tau``
    steps from standard-normal innovations (seeds, steps): w_k = φ w_{k−1} + √(1−φ²) σ ξ_k."""
    from scipy.signal import lfilter

    phi = float(np.exp(-1.0 / tau))
    xi = rng_stream * sigma
    zi = (phi * xi[:, :1])                      # w_0 = σ ξ_0: start in the stationary law
    w = lfilter([np.sqrt(1.0 - phi**2)], [1.0, -phi], xi[:, 1:], axis=-1, zi=zi)[0]
    return np.concatenate([xi[:, :1], w], axis=1)


def plant_state(config: Config, scenario: Scenario, seed_indices: Sequence[int]) -> np.ndarray:
    """The plant's true state x_k = (N, M, p_i): (3,) when it stays at the operating point,
    else (seeds, steps, 3) following ``plant.profile``.

    The load is the outlet pressure: a load step or wander moves p_o, and with it the torque
    M = (p_o − p_i)/k_p the pump needs (k_p its pressure gain); p_i stays. The wander has its
    own keyed stream (``<scenario>:wander``), so adding it never changes the measurement noise.
    """
    pump = config.plant_pump
    x0 = operating_state(pump)
    profile = config.plant.profile
    steps = scenario.steps
    speed = _level(profile.speed_steps, steps)
    load = _level(profile.load_steps, steps)
    if speed is None and load is None and profile.speed_wander == 0 and profile.load_wander == 0:
        return x0
    n = len(seed_indices)
    speed = np.ones((n, steps)) * (1.0 if speed is None else speed)
    load = np.ones((n, steps)) * (1.0 if load is None else load)
    if profile.speed_wander > 0 or profile.load_wander > 0:
        xi = np.stack([generator(config.monte_carlo.base_seed, f"{scenario.name}:wander", int(i))
                       .standard_normal((2, steps)) for i in seed_indices])  # (seeds, 2, steps)
        speed = speed * (1.0 + _wander(xi[:, 0], profile.speed_wander, profile.wander_steps))
        load = load * (1.0 + _wander(xi[:, 1], profile.load_wander, profile.wander_steps))
    p_o = pump.outlet_pressure_mpa * load
    torque = x0[1] * (p_o - pump.inlet_pressure_mpa) / (pump.outlet_pressure_mpa - pump.inlet_pressure_mpa)
    return np.stack([x0[0] * speed, torque, np.full_like(torque, x0[2])], axis=-1)


def plant_measurements(config: Config, scenario: Scenario, seed_indices: Sequence[int]) -> np.ndarray:
    """Noise-free measurements of the plant (SPEC §10): its geometry and losses, its load and
    speed profile and its sensors' bias; (steps, 5), or (seeds, steps, 5) with a profile.
    With the default plant this is :func:`clean_measurements`."""
    pump = config.plant_pump
    x = plant_state(config, scenario, seed_indices)
    clean = measure(x, scenario.thetas(seed_indices), pump)
    bias = np.asarray(config.plant.bias_relative)
    if bias.any():
        clean = clean + bias * nominal_measurement(pump)
    return clean


def relative_noise(base_seed: int, domain: str, seed_indices: Sequence[int], shape: tuple[int, ...]) -> np.ndarray:
    """Standard-normal ε of shape (len(seed_indices), *shape), one keyed stream per seed."""
    return np.stack([generator(base_seed, domain, int(i)).standard_normal(shape) for i in seed_indices])


def simulate(config: Config, scenario: Scenario, seed_indices: Sequence[int]) -> np.ndarray:
    """Noisy measurements of the plant, y_k = g(x_k, θ(k)) (1 + σ ε_k), shape (seeds, steps, 5).

    With the default plant (= the model) x_k is the operating point and σ the model's noise,
    as in the paper; ``plant:`` changes the pump, the noise per channel, the sensors' bias and
    the load/speed profile (:func:`plant_measurements`).
    """
    clean = plant_measurements(config, scenario, seed_indices)
    eps = relative_noise(config.monte_carlo.base_seed, scenario.name, seed_indices, clean.shape[-2:])
    return clean * (1.0 + sigma_array(config.plant_sigma) * eps)
