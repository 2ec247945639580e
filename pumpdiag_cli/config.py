"""The YAML configuration: pydantic models, loading and validation; no other I/O.

Every model forbids unknown keys, so a misspelt key is an error rather than a silent
default, and is frozen, so the core can take it as a plain value. The defaults *are* the
paper's scenario (``configs/paper.yaml`` spells the same values out).
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError

# Strict numbers: an int is a number, but YAML 1.1's ``yes``/``no`` (True/False) and a quoted
# string are not, so ``relative_sigma: yes`` is an error rather than 1.0.
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False, strict=True)]
Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False, strict=True)]
Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False, strict=True)]
OpenProbability = Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False, strict=True)]

#: Largest config file read (a config is a few kB; /dev/zero or a log file is refused).
MAX_CONFIG_BYTES = 1 << 20
#: Most points an α_p grid may have (a step of 1e-4 over [0, 1]).
MAX_ALPHA_POINTS = 10_001
#: An efficiency, or an effective gain factor of a calibrated pump (SPEC §10).
Efficiency = Annotated[float, Field(gt=0, le=1.5, allow_inf_nan=False, strict=True)]
#: One number for every channel, or five: (N, M, p_i, p_o, q).
PerChannel = Positive | tuple[Positive, Positive, Positive, Positive, Positive]

#: Names that become file names or table keys: letters, digits, '_', '-', '+' and '.'
#: but no path separators and no leading dot (so never '.' or '..').
SAFE_NAME = re.compile(r"^[A-Za-z0-9_+\-][A-Za-z0-9_+\-.]{0,63}$")


def check_safe_name(value: str, what: str = "name") -> str:
    """Return ``value`` if it is safe as a file-name component, else raise ValueError."""
    if not SAFE_NAME.match(value) or ".." in value:
        raise ValueError(
            f"{what} {value!r} is not allowed: use letters, digits, '_', '-', '+', '.', "
            "no path separators, no leading dot, at most 64 characters")
    return value


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PumpConfig(Strict):
    """The operating point (Table 1) and a geometry consistent with it (SPEC §1)."""

    speed_rpm: Positive = 5000.0
    outlet_pressure_mpa: Positive = 16.0
    inlet_pressure_mpa: Positive = 0.28
    plungers: Annotated[int, Field(ge=3, le=99, strict=True)] = 9
    plunger_diameter_mm: Positive = 6.0
    distribution_radius_mm: Positive = 10.3
    swash_angle_deg: Annotated[float, Field(gt=0, lt=45, allow_inf_nan=False, strict=True)] = 15.0
    #: q = η_v × geometric flow; 1 is the paper's lossless pump. Above 1 is allowed: a
    #: calibrated config absorbs a pump that displaces more than the nominal geometry here.
    volumetric_efficiency: Efficiency = 1.0
    #: M = geometric torque / η_hm, so p_o from M is η_hm × the geometric gain; 1 is the paper.
    hydromechanical_efficiency: Efficiency = 1.0

    @model_validator(mode="after")
    def _outlet_above_inlet(self) -> PumpConfig:
        if self.outlet_pressure_mpa <= self.inlet_pressure_mpa:
            raise ValueError("outlet_pressure_mpa must exceed inlet_pressure_mpa")
        return self


class FaultChange(Strict):
    """A parameter change θ of Eq. 21; every field is added to the pump's nominal value."""

    d_swash_angle_deg: Finite = 0.0
    d_outlet_pressure_mpa: Finite = 0.0
    d_plungers: Finite = 0.0
    d_stroke: Finite = 0.0


class FaultSpec(Strict):
    name: str
    change: FaultChange


def _paper_faults() -> dict[str, FaultSpec]:
    return {
        "S1": FaultSpec(name="shaft displacement", change=FaultChange(d_swash_angle_deg=-2.0)),
        "S2": FaultSpec(name="pipeline leakage", change=FaultChange(d_outlet_pressure_mpa=-2.0)),
        "S3": FaultSpec(name="piston sticking", change=FaultChange(d_plungers=-1.0)),
        "S4": FaultSpec(name="spring breakage", change=FaultChange(d_stroke=-0.02)),
    }


class LinearProfile(Strict):
    """s(u) = u over the ramp, u = k/T: the paper's ramp."""

    kind: Literal["linear"] = "linear"


class ExponentialProfile(Strict):
    """Accelerating wear: s(u) = (e^{rate·u} − 1)/(e^{rate} − 1), reaching 1 at the ramp's end."""

    kind: Literal["exponential"]
    rate: Annotated[float, Field(gt=0, le=50, allow_inf_nan=False)] = 3.0


class StepProfile(Strict):
    """A sudden change: s = 0 until fraction ``at`` of the ramp, then ``height`` (held)."""

    kind: Literal["step"]
    at: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.5
    height: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 1.0


class RandomWalkProfile(Strict):
    """Random degradation: s rises by gamma-distributed increments (a gamma process), one
    draw per scenario, scaled to reach 1 at the ramp's end. ``shape`` is each step's gamma
    shape: 1 gives exponential increments, large values a nearly linear ramp (the
    coefficient of variation of an increment is 1/√shape)."""

    kind: Literal["random_walk"]
    shape: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)] = 1.0


Profile = Annotated[LinearProfile | ExponentialProfile | StepProfile | RandomWalkProfile, Field(discriminator="kind")]


class ScheduleConfig(Strict):
    """Steps of the normal, ramp and full-fault phases (100/200/100 in the paper), and the
    shape of the fault's growth over the ramp (``profile``; linear in the paper)."""

    normal_steps: Annotated[int, Field(ge=1, le=100_000, strict=True)] = 100
    ramp_steps: Annotated[int, Field(ge=1, le=100_000, strict=True)] = 200
    fault_steps: Annotated[int, Field(ge=1, le=100_000, strict=True)] = 100
    profile: Profile = LinearProfile()


class NoiseConfig(Strict):
    """Measurement noise of the simulated data: y·(1 + σ ε), ε standard normal.

    One σ for every channel or five, (N, M, p_i, p_o, q). It is the noise the model
    assumes (the SVM trains on it) and, unless ``plant.relative_sigma`` says otherwise,
    the noise of the simulated data.
    """

    relative_sigma: PerChannel = 0.01


class PlantPumpConfig(Strict):
    """The pump that makes the data, as differences from ``pump``: a field left empty
    (null) is the model's value."""

    speed_rpm: Positive | None = None
    outlet_pressure_mpa: Positive | None = None
    inlet_pressure_mpa: Positive | None = None
    plungers: Annotated[int, Field(ge=3, le=99, strict=True)] | None = None
    plunger_diameter_mm: Positive | None = None
    distribution_radius_mm: Positive | None = None
    swash_angle_deg: Annotated[float, Field(gt=0, lt=45, allow_inf_nan=False)] | None = None
    volumetric_efficiency: Efficiency | None = None
    hydromechanical_efficiency: Efficiency | None = None


StepChange = tuple[Annotated[int, Field(ge=0)], Annotated[float, Field(gt=-1, allow_inf_nan=False)]]


class ProfileConfig(Strict):
    """How the plant's operating point moves: steps and a slow wander.

    ``speed_steps`` / ``load_steps``: [step, relative change] pairs; from that step on the
    speed (or the load, the outlet pressure p_o that sets the torque) is (1 + change) × its
    operating value; later steps replace earlier ones. ``speed_wander`` / ``load_wander``:
    σ of a stationary AR(1) wander relative to the operating value, correlation time
    ``wander_steps`` (its own keyed noise stream, so it never shifts the measurement noise).
    """

    speed_steps: list[StepChange] = []
    load_steps: list[StepChange] = []
    speed_wander: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = 0.0
    load_wander: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = 0.0
    wander_steps: Annotated[float, Field(ge=1, le=1e6, allow_inf_nan=False)] = 200.0

    @field_validator("speed_steps", "load_steps")
    @classmethod
    def _increasing_steps(cls, steps: list[tuple[int, float]]) -> list[tuple[int, float]]:
        at = [k for k, _ in steps]
        if at != sorted(set(at)):
            raise ValueError("steps must be listed in increasing order, each step once")
        return steps


class PlantConfig(Strict):
    """The pump that makes the simulated data (SPEC §10). Default: exactly the model
    (``pump`` and ``noise``), so the filters meet their own twin, as in the paper."""

    pump: PlantPumpConfig = PlantPumpConfig()
    #: The data's noise, one σ or five (N, M, p_i, p_o, q); null = ``noise.relative_sigma``.
    relative_sigma: PerChannel | None = None
    #: Additive sensor bias of each channel relative to its operating value (N, M, p_i, p_o, q).
    bias_relative: tuple[Finite, Finite, Finite, Finite, Finite] = (0.0, 0.0, 0.0, 0.0, 0.0)
    profile: ProfileConfig = ProfileConfig()


class CalibrationConfig(Strict):
    """``pumpdiag calibrate`` and ``sweep --calibrate`` (SPEC §10)."""

    #: The filters' R is this × the data's noise σ (per channel); 5 keeps the paper
    #: config's ratio (R 5 % over data 1 %, README "Why the filters assume 5 % noise").
    noise_inflation: Annotated[float, Field(ge=1, le=100, allow_inf_nan=False)] = 5.0
    #: Fewest complete steps a healthy recording needs.
    min_steps: Annotated[int, Field(ge=50, le=1_000_000)] = 200
    #: A gain (q/N or (p_o − p_i)/M) that drifts or steps by more than this (relative) and
    #: clearly more than its noise allows is "not healthy".
    max_gain_change: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] = 0.01
    #: The per-step noise the SVM should see: ``calibrate`` sets ``svm.residual_window`` to
    #: (largest σ̂ of the channels / this)², rounded, at least 1, so noisy sensors are averaged.
    svm_sigma: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] = 0.01
    #: Steps of the healthy simulated run ``sweep --calibrate`` calibrates each plant on.
    healthy_steps: Annotated[int, Field(ge=50, le=1_000_000)] = 600


class FilterConfig(Strict):
    """Tuning of every state model's unscented Kalman filter (SPEC §3).

    Q, R and P₀ are diagonal, given as standard deviations relative to the nominal state
    (Q, P₀) or the nominal measurement (R). R deliberately exceeds the data's 1 %: see the
    README, "Why the filters assume 5 % noise".
    """

    ukf_alpha: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False, strict=True)] = 1.0
    ukf_beta: NonNegative = 2.0
    ukf_kappa: NonNegative = 0.0
    process_noise_relative: tuple[Positive, Positive, Positive] = (1e-3, 1e-3, 1e-3)
    measurement_noise_relative: tuple[Positive, Positive, Positive, Positive, Positive] = (
        0.05, 0.05, 0.05, 0.05, 0.05)
    initial_covariance_relative: tuple[Positive, Positive, Positive] = (0.01, 0.01, 0.01)


class SvmConfig(Strict):
    """The SVM posterior model (SPEC §5)."""

    C: Positive = 10.0
    gamma: Positive | Literal["scale"] = "scale"
    train_steps_per_state: Annotated[int, Field(ge=20, le=100_000, strict=True)] = 400
    settle_steps: Annotated[int, Field(ge=0, le=10_000, strict=True)] = 20
    calibration_folds: Annotated[int, Field(ge=2, le=20, strict=True)] = 5
    #: The SVM classifies the mean of the normal model's last L residuals (1 = the paper's
    #: single step). ``calibrate`` raises it on noisy sensors (SPEC §10).
    residual_window: Annotated[int, Field(ge=1, le=100, strict=True)] = 1


class AlarmConfig(Strict):
    """Alarm logic on the assessed state sequence, beyond the paper (see :mod:`verdict`).

    A change of the held state to a fault or to "unknown" needs that state on at least
    ``confirm_steps`` of the last ``window_steps`` steps (k of n; ``window_steps`` None =
    ``confirm_steps``, i.e. k steps in a row); back to normal needs ``clear_steps`` normal
    steps in a row (hysteresis). All 1 (the default) is the paper: the held state is Eq. 13's.
    """

    confirm_steps: Annotated[int, Field(ge=1, le=10_000, strict=True)] = 1
    window_steps: Annotated[int, Field(ge=1, le=10_000, strict=True)] | None = None
    clear_steps: Annotated[int, Field(ge=1, le=10_000, strict=True)] = 1

    @model_validator(mode="after")
    def _window_holds_confirm(self) -> AlarmConfig:
        if self.window_steps is not None and self.window_steps < self.confirm_steps:
            raise ValueError(f"window_steps ({self.window_steps}) must be at least confirm_steps "
                             f"({self.confirm_steps}): k of n needs n ≥ k")
        return self

    @property
    def window(self) -> int:
        return self.confirm_steps if self.window_steps is None else self.window_steps

    @property
    def enabled(self) -> bool:
        """False for the paper's behaviour (every setting 1)."""
        return (self.confirm_steps, self.window, self.clear_steps) != (1, 1, 1)


class DiagnosisConfig(Strict):
    """Fusion weights, threshold and floor (SPEC §4, §6), and the optional alarm logic."""

    alpha_p: Annotated[list[Probability], Field(min_length=1)] = [0.98, 0.95]
    threshold: OpenProbability = 0.95
    floor: Annotated[float, Field(ge=0, lt=0.2, allow_inf_nan=False, strict=True)] = 0.01
    feedback: Annotated[bool, Field(strict=True)] = True
    alarm: AlarmConfig = AlarmConfig()

    @field_validator("alpha_p")
    @classmethod
    def _no_duplicate_alpha(cls, alphas: list[float]) -> list[float]:
        return no_duplicates(alphas, "value")


class MonteCarloConfig(Strict):
    seeds: Annotated[int, Field(ge=1, le=1_000_000, strict=True)] = 20
    base_seed: Annotated[int, Field(ge=0, le=2**63 - 1, strict=True)] = 20221968


class SweepConfig(Strict):
    """The α_p grid of ``sweep-alpha``: start, stop (inclusive) and step."""

    start: Probability = 0.90
    stop: Probability = 1.00
    step: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False, strict=True)] = 0.005
    seeds: Annotated[int, Field(ge=1, le=1_000_000, strict=True)] = 200
    chunk_seeds: Annotated[int, Field(ge=1, le=100_000, strict=True)] = 250

    @model_validator(mode="after")
    def _grid_is_bounded(self) -> SweepConfig:
        problem = grid_problem(self.start, self.stop, self.step)
        if problem:
            raise ValueError(f"start:stop:step: {problem}")
        return self


COMPARE_METHODS = ("MM", "SVM", "SVM-MM", "IMM", "log-linear", "chi2", "CUSUM", "GLR-mean", "GLR-ramp")
PROBABILITY_METHODS = COMPARE_METHODS[:5]


def _unique_sorted(values: list[float], field: str) -> list[float]:
    if len(set(values)) != len(values):
        raise ValueError("values must be distinct")
    return sorted(values)


class CompareConfig(Strict):
    """``pumpdiag compare``: the methods, their threshold grids and the healthy runs.

    Probability methods (MM, SVM, SVM-MM and log-linear at each ``diagnosis.alpha_p``, IMM)
    alarm when p_S0 falls below a threshold of ``probability_thresholds``; the χ² test at
    each nominal per-step level of ``chi2_levels``; CUSUM and GLR when their statistic
    exceeds a value of their grid. ARL₀ is measured on ``healthy_steps`` healthy steps per
    seed, streamed in blocks of ``block_steps``. ``reproduce`` runs a small comparison
    (``report_seeds`` seeds, ``report_healthy_steps`` healthy steps) for its REPORT section.
    """

    methods: Annotated[list[Literal[COMPARE_METHODS]], Field(min_length=1)] = list(COMPARE_METHODS)
    seeds: Annotated[int, Field(ge=1, le=1_000_000)] = 200
    chunk_seeds: Annotated[int, Field(ge=1, le=100_000)] = 250
    healthy_chunk_seeds: Annotated[int, Field(ge=1, le=100_000)] = 500
    healthy_steps: Annotated[int, Field(ge=10, le=100_000_000)] = 20_000
    block_steps: Annotated[int, Field(ge=10, le=1_000_000)] = 500
    #: Per probability method: its grid of p_S0 thresholds (each method's healthy p_S0 lives
    #: in its own range: the MM's at the floor's cap 0.96, the IMM's near 1 − s, …).
    probability_thresholds: dict[Literal[PROBABILITY_METHODS], Annotated[list[OpenProbability], Field(min_length=1)]] = {
        "MM": [0.5, 0.9, 0.95, 0.955, 0.957, 0.958, 0.9585, 0.959, 0.9593, 0.9596, 0.9598, 0.9599],
        "SVM": [1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.3, 0.5, 0.8, 0.95],
        "SVM-MM": [0.5, 0.8, 0.85, 0.88, 0.9, 0.905, 0.91, 0.915, 0.92, 0.93, 0.935, 0.94, 0.945, 0.95, 0.955],
        "IMM": [0.99, 0.995, 0.998, 0.9985, 0.9988, 0.999, 0.9991, 0.9992, 0.9993, 0.9994, 0.9995],
        "log-linear": [0.9, 0.94, 0.95, 0.953, 0.955, 0.956, 0.957, 0.958, 0.959, 0.96, 0.962, 0.965],
    }
    switch_probability: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = 1e-3
    imm_floor: Annotated[float, Field(ge=0, lt=0.2, allow_inf_nan=False)] = 0.0
    chi2_window: Annotated[int, Field(ge=1, le=10_000)] = 5
    chi2_levels: Annotated[list[OpenProbability], Field(min_length=1)] = [
        1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2]
    cusum_drift: Positive = 0.5
    cusum_thresholds: Annotated[list[Positive], Field(min_length=1)] = [2.0, 4.0, 6.0, 8.0, 10.0, 13.0, 16.0, 20.0]
    glr_window: Annotated[int, Field(ge=1, le=10_000)] = 100
    glr_thresholds: Annotated[list[Positive], Field(min_length=1)] = [10.0, 14.0, 18.0, 22.0, 26.0, 30.0, 36.0, 44.0]
    innovation_scale: Positive | Literal["auto"] = "auto"
    isolation_alpha: Probability = 1.0
    arl0_targets: Annotated[list[Positive], Field(min_length=1)] = [1_000.0, 10_000.0]
    report_seeds: Annotated[int, Field(ge=1, le=100_000)] = 50
    report_healthy_steps: Annotated[int, Field(ge=10, le=100_000_000)] = 2_000

    @field_validator("methods")
    @classmethod
    def _distinct_methods(cls, methods: list[str]) -> list[str]:
        if len(set(methods)) != len(methods):
            raise ValueError("each method at most once")
        return methods

    @field_validator("chi2_levels", "cusum_thresholds", "glr_thresholds", "arl0_targets")
    @classmethod
    def _grid(cls, values: list[float], info) -> list[float]:
        return _unique_sorted(values, info.field_name)

    @field_validator("probability_thresholds")
    @classmethod
    def _grids(cls, grids: dict[str, list[float]]) -> dict[str, list[float]]:
        return {family: _unique_sorted(values, family) for family, values in grids.items()}

    @model_validator(mode="after")
    def _every_probability_method_has_a_grid(self) -> CompareConfig:
        missing = [m for m in self.methods if m in PROBABILITY_METHODS and m not in self.probability_thresholds]
        if missing:
            raise ValueError(f"probability_thresholds has no grid for {', '.join(missing)}")
        return self


class ScenariosConfig(Strict):
    """Which experiments ``diagnose`` and ``reproduce`` run."""

    single: Annotated[list[str], Field(min_length=1)] = ["S1", "S2", "S3", "S4"]
    pairs: list[tuple[str, str]] = [("S1", "S2"), ("S3", "S4")]
    unknown: dict[str, FaultChange] = {
        "U1": FaultChange(d_swash_angle_deg=2.0),
    }

    @field_validator("single")
    @classmethod
    def _no_duplicate_scenario(cls, single: list[str]) -> list[str]:
        return no_duplicates(single, "scenario")

    @field_validator("pairs")
    @classmethod
    def _no_duplicate_pair(cls, pairs: list[tuple[str, str]]) -> list[tuple[str, str]]:
        no_duplicates(["+".join(p) for p in pairs], "pair")
        return pairs


def no_duplicates(values: list, what: str) -> list:
    """``values`` if no entry repeats; a duplicate would run twice and count its seeds twice."""
    seen = set()
    for v in values:
        if v in seen:
            raise ValueError(f"{what} {v!r} is listed twice; each entry runs once per seed, so a duplicate "
                             "would count its seeds twice")
        seen.add(v)
    return values


def grid_problem(start: float, stop: float, step: float) -> str | None:
    """Why ``start:stop:step`` is not a usable α_p grid, or None."""
    if not all(math.isfinite(v) for v in (start, stop, step)):
        return f"start, stop and step must be finite numbers (got {start:g}:{stop:g}:{step:g})"
    if step <= 0:
        return f"the step must be positive (got {step:g})"
    if stop < start:
        return f"stop {stop:g} is below start {start:g}"
    points = (stop - start) / step + 1
    if points > MAX_ALPHA_POINTS:
        return (f"{points:.3g} grid points; at most {MAX_ALPHA_POINTS:,} (use a step of at least "
                f"{(stop - start) / (MAX_ALPHA_POINTS - 1):.3g})")
    return None


def _check_change(pump: PumpConfig, changes: list[FaultChange], where: str) -> None:
    """The pump after ``changes`` (summed, as Eq. 21 adds them) must still be a pump."""
    gamma = pump.swash_angle_deg + sum(c.d_swash_angle_deg for c in changes)
    z = pump.plungers + sum(c.d_plungers for c in changes)
    p_o = pump.outlet_pressure_mpa + sum(c.d_outlet_pressure_mpa for c in changes)
    d_stroke = sum(c.d_stroke for c in changes)
    if not 0.0 < gamma < 90.0:
        raise ValueError(f"{where}: the swash angle after the change, γ + Δγ = {gamma:g}°, must lie in (0°, 90°)")
    if z < 1.0:
        raise ValueError(f"{where}: after the change the pump has z + Δz = {z:g} plungers; at least 1 is needed")
    if p_o <= pump.inlet_pressure_mpa:
        raise ValueError(f"{where}: the outlet pressure after the change, p_o + Δp_o = {p_o:g} MPa, must exceed "
                         f"the inlet pressure {pump.inlet_pressure_mpa:g} MPa")
    stroke = math.tan(math.radians(gamma)) + d_stroke
    if stroke <= 0.0:
        raise ValueError(f"{where}: the stroke after the change, tan(γ + Δγ) + ΔS = {stroke:.4g}, must be positive")


class SeverityLimit(Strict):
    """The end of life as a severity: s reaches ``severity`` (1 = the catalogued change)."""

    severity: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 1.0


class ChannelLimit(Strict):
    """The end of life as a measured change at the operating point: ``channel`` moves by
    ``relative_change`` (−0.10: 10 % below nominal) or by ``absolute_change`` (in the
    channel's internal unit: r/min, N·m, MPa, L/min) because of the fault."""

    channel: Literal["N", "M", "p_i", "p_o", "q"]
    relative_change: Annotated[float, Field(allow_inf_nan=False)] | None = None
    absolute_change: Annotated[float, Field(allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _one_change(self) -> ChannelLimit:
        given = [v for v in (self.relative_change, self.absolute_change) if v is not None]
        if len(given) != 1:
            raise ValueError("prognosis.limit: give exactly one of relative_change or absolute_change")
        if given[0] == 0:
            raise ValueError("prognosis.limit: the change must not be 0")
        return self


#: The severity filter's rate change c (README, "Severity and remaining useful life").
RateChange = Annotated[float, Field(gt=0, le=100, allow_inf_nan=False, strict=True)]


class PrognosisConfig(Strict):
    """Severity estimation after isolation and the remaining useful life (beyond the paper).

    ``rate_change`` sets the severity filter's process noise: the standard deviation of the
    change of the rate ṡ over one ramp length, in units of 1/T (the rate of the linear ramp),
    one value per model of the interacting multiple model (the first is the quiet model,
    left with ``switch_probability`` per step; the others are manoeuvre models held
    ``manoeuvre_steps`` on average); ``state_noise`` scales the diagnosis filters' Q on
    (N, M, p_i). ``manoeuvre`` is how a manoeuvre model's noise enters: ``acceleration``
    (the default), the quiet model's white-noise acceleration with its own c, or
    ``rate_jump``, the rate ṡ alone jumps, by c/T per step (standard deviation) while the
    model holds, and s moves only through the rate. See the README, "Severity and remaining useful life".
    """

    write: bool = True
    limit: Annotated[SeverityLimit | ChannelLimit, Field(union_mode="left_to_right")] = SeverityLimit()
    rate_change: RateChange | Annotated[tuple[RateChange, ...], Field(min_length=1, max_length=4)] = (0.1, 4.0)
    manoeuvre: Literal["acceleration", "rate_jump"] = "acceleration"
    switch_probability: Annotated[float, Field(gt=0, le=0.5, allow_inf_nan=False, strict=True)] = 0.005
    manoeuvre_steps: Annotated[float, Field(ge=1, le=1e6, allow_inf_nan=False, strict=True)] = 7.0
    state_noise: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False, strict=True)] = 0.1
    interval: OpenProbability = 0.90
    alpha: OpenProbability = 0.2
    lam: OpenProbability = 0.5


class Config(Strict):
    """The whole run configuration."""

    pump: PumpConfig = PumpConfig()
    faults: dict[str, FaultSpec] = Field(default_factory=_paper_faults)
    schedule: ScheduleConfig = ScheduleConfig()
    noise: NoiseConfig = NoiseConfig()
    filter: FilterConfig = FilterConfig()
    svm: SvmConfig = SvmConfig()
    diagnosis: DiagnosisConfig = DiagnosisConfig()
    monte_carlo: MonteCarloConfig = MonteCarloConfig()
    sweep: SweepConfig = SweepConfig()
    compare: CompareConfig = CompareConfig()
    scenarios: ScenariosConfig = ScenariosConfig()
    prognosis: PrognosisConfig = PrognosisConfig()
    plant: PlantConfig = PlantConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    #: Units of the channels in measurement files, e.g. {p_o: bar, q: m3/s}; --units wins.
    input_units: dict[str, str] = {}

    @field_validator("input_units")
    @classmethod
    def _known_units(cls, units: dict[str, str]) -> dict[str, str]:
        if not units:
            return units   # (and units.py, which imports numpy, stays unimported)
        from .units import UnitError, factor

        for channel, unit in units.items():
            try:
                factor(channel, unit)
            except UnitError as exc:
                raise ValueError(str(exc)) from None
        return units

    @field_validator("faults")
    @classmethod
    def _fault_keys(cls, faults: dict[str, FaultSpec]) -> dict[str, FaultSpec]:
        if not faults:
            raise ValueError("at least one fault is needed")
        for key in faults:
            check_safe_name(key, "fault key")
            if key == "S0" or "+" in key:
                raise ValueError(f"fault key {key!r} is reserved ('S0' is normal, '+' joins faults)")
        return faults

    @model_validator(mode="after")
    def _scenarios_refer_to_faults(self) -> Config:
        known = set(self.faults)
        for name in self.scenarios.single:
            if name not in known:
                raise ValueError(f"scenarios.single: {name!r} is not a fault in faults ({', '.join(sorted(known))})")
        for first, second in self.scenarios.pairs:
            for name in (first, second):
                if name not in known:
                    raise ValueError(f"scenarios.pairs: {name!r} is not a fault in faults")
            if first == second:
                raise ValueError(f"scenarios.pairs: a pair needs two different faults, got {first!r} twice")
        for name in self.scenarios.unknown:
            check_safe_name(name, "scenarios.unknown key")
            if name in known or name == "S0":
                raise ValueError(f"scenarios.unknown: {name!r} clashes with a catalogued state")
        self._floor_leaves_room_to_detect()
        self._changes_are_possible()
        n_states = 1 + len(self.faults)
        if self.compare.imm_floor * n_states >= 1:
            raise ValueError(f"compare.imm_floor × number of states must be < 1 (floor {self.compare.imm_floor}, {n_states} states)")
        try:
            self.plant_pump
        except ValidationError:
            raise ValueError("plant.pump: outlet_pressure_mpa must exceed inlet_pressure_mpa") from None
        return self

    def _floor_leaves_room_to_detect(self) -> None:
        """With the floor, a state's MM probability is at most 1 − floor·(m − 1) (every
        other state keeps the floor); it must exceed the threshold in every model set, or
        the MM can never detect nor isolate anything."""
        d = self.diagnosis
        sizes = {"the single-fault set": 1 + len(self.faults)}
        if self.scenarios.pairs:
            sizes["the two-fault sets"] = len(self.faults)
        for where, m in sizes.items():
            cap = 1.0 - d.floor * (m - 1)
            if cap <= d.threshold:
                raise ValueError(
                    f"diagnosis.floor {d.floor:g} with {m} states ({where}) caps every MM probability at "
                    f"1 − {d.floor:g}·{m - 1} = {cap:.4g}, not above diagnosis.threshold {d.threshold:g}: nothing "
                    f"could ever be detected or isolated; use a floor below {(1 - d.threshold) / (m - 1):.4g}")

    def _changes_are_possible(self) -> None:
        """Every state a run can meet must be a pump that exists (D8): each fault, each
        unknown fault, and each combined state F+j of the two-fault model sets."""
        for key, spec in self.faults.items():
            _check_change(self.pump, [spec.change], f"faults.{key}.change")
        for key, change in self.scenarios.unknown.items():
            _check_change(self.pump, [change], f"scenarios.unknown.{key}")
        for first in dict.fromkeys(f for f, _ in self.scenarios.pairs):
            for other in self.faults:
                if other != first:
                    _check_change(self.pump, [self.faults[first].change, self.faults[other].change],
                                  f"scenarios.pairs: the combined state {first}+{other}")

    @property
    def plant_pump(self) -> PumpConfig:
        """The pump that makes the data: ``pump`` with ``plant.pump``'s fields that are set."""
        given = self.plant.pump.model_dump(exclude_none=True)
        return PumpConfig.model_validate({**self.pump.model_dump(), **given}) if given else self.pump

    @property
    def plant_sigma(self) -> float | tuple[float, ...]:
        """The data's relative noise: ``plant.relative_sigma``, else ``noise.relative_sigma``."""
        return self.noise.relative_sigma if self.plant.relative_sigma is None else self.plant.relative_sigma

    @property
    def states(self) -> tuple[str, ...]:
        """The single-fault model set: normal first, then the catalogue in its order."""
        return ("S0", *self.faults)


DEFAULT_CONFIG = Config()


def _format_loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(part) for part in loc) or "(top level)"


def format_validation_error(err: ValidationError, source: str) -> str:
    lines = [f"invalid configuration in {source}:"]
    for item in err.errors():
        msg = item["msg"]
        if item["type"] == "extra_forbidden":
            msg = "unknown key (misspelt?)"
        elif item["type"] == "missing":
            msg = "required key is missing"
        elif item["type"] == "value_error":
            msg = str(item.get("ctx", {}).get("error", msg))  # our own text, without "Value error, "
        if not item["loc"] and msg != item["msg"]:
            lines.append(f"  {msg}")  # a cross-field check: its message names the fields itself
        else:
            lines.append(f"  {_format_loc(item['loc'])}: {msg}")
    return "\n".join(lines)


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` (no python tags, ever) that refuses a repeated key instead of
    keeping the later value, and reads ``1e-3`` as a number as YAML 1.2 does (1.1 would
    make it a string)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    continue   # an unhashable key: the base constructor says so
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r} (also at line {first + 1}); YAML would silently "
                        "keep the later value", key_node.start_mark)
                seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def _load_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected dotted.key=value")
    key, _, raw = text.partition("=")
    parts = [p for p in key.strip().split(".")]
    if not key.strip() or any(not p for p in parts):
        raise ConfigError(f"--set {text!r}: the key must be dotted names, like filter.ukf_alpha")
    try:
        value = _load_yaml(raw) if raw.strip() else ""
    except yaml.constructor.ConstructorError as exc:
        raise ConfigError(f"--set {text!r}: refused: {_yaml_problem(exc)} (only plain YAML is read; "
                          "python tags are never executed)") from None
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        # safe_load raises a bare ValueError for an impossible date (2001-13-45) or a bad !!int/!!float
        raise ConfigError(f"--set {text!r}: the value is not valid YAML ({_yaml_problem(exc)})") from None
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``dotted.key=value`` overrides (values parsed as YAML) to a raw config dict."""
    for text in overrides:
        parts, value = _parse_override(text)
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = {}
                node[part] = child
            if not isinstance(child, dict):
                raise ConfigError(f"--set {text!r}: {'.'.join(parts[:i + 1])} is not a section")
            node = child
        node[parts[-1]] = value
    return data


def _yaml_problem(exc: BaseException) -> str:
    problem = getattr(exc, "problem", None) or str(exc) or exc.__class__.__name__
    return str(problem).strip()


def _yaml_where(exc: BaseException) -> str:
    mark = getattr(exc, "problem_mark", None)
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""


def parse_yaml(text: str, source: str) -> dict[str, Any]:
    """Parse YAML with ``safe_load`` only; a python tag or malformed YAML is a ConfigError."""
    try:
        data = _load_yaml(text)
    except yaml.constructor.ConstructorError as exc:
        problem = _yaml_problem(exc)
        if "tag" in problem:
            raise ConfigError(f"{source}: refused{_yaml_where(exc)}: {problem} (only plain YAML is read; "
                              "python tags are never executed)") from None
        raise ConfigError(f"{source}: not valid YAML{_yaml_where(exc)}: {problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML{_yaml_where(exc)}: {_yaml_problem(exc)}") from None
    except (ValueError, RecursionError) as exc:
        # safe_load raises a bare ValueError for an impossible date (2001-13-45) or a bad
        # !!int/!!float, and RecursionError for absurdly deep nesting
        raise ConfigError(f"{source}: not valid YAML: {exc.__class__.__name__}: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of sections, got {type(data).__name__}")
    return data


def validate(data: dict[str, Any], source: str) -> Config:
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def load_config(path: Path | None = None, overrides: list[str] | None = None) -> Config:
    """The configuration from ``path`` (or the built-in paper defaults) with overrides applied."""
    if path is None:
        data: dict[str, Any] = {}
        source = "the built-in defaults"
    else:
        path = Path(path)
        source = str(path)
        data = parse_yaml(_read_config_text(path), source)
    if not overrides:
        return validate(data, source)
    # Structural problems of an override (a key below a value) are found on the raw data.
    raw = apply_overrides(copy.deepcopy(data), overrides)
    try:
        base = validate(data, source)
    except ConfigError:   # the file alone is invalid: an override may be what fixes it
        return validate(raw, f"{source} with --set overrides")
    # An override changes one key of the resolved config (the defaults included), so
    # --set faults.S3.change.d_plungers=-0.5 keeps the rest of the catalogue.
    merged = apply_overrides(base.model_dump(mode="json"), overrides)
    return validate(merged, f"{source} with --set overrides")


def _read_config_text(path: Path) -> str:
    """The text of a config file, read with a size cap (so /dev/zero is refused, not read)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.__class__.__name__}") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"config file {path} is larger than {MAX_CONFIG_BYTES // 1024} kB; a pumpdiag config is a "
                          "few kB of YAML (is it the right file?)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.__class__.__name__}") from None


def dump_config(config: Config) -> str:
    """The resolved configuration as YAML (what each run folder stores as config.yaml)."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False, allow_unicode=True)


def alpha_grid(start: float, stop: float, step: float) -> list[float]:
    """An inclusive α_p grid, rounded so that 0.90:1.00:0.005 gives exactly 21 clean values.

    ValueError (with :func:`grid_problem`'s reason) for a grid that is not finite or has
    more than :data:`MAX_ALPHA_POINTS` points, before anything is allocated.
    """
    problem = grid_problem(start, stop, step)
    if problem:
        raise ValueError(problem)
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    return [round(start + i * step, 10) for i in range(count)]
