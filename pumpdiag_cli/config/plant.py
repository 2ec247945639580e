"""Config sections of the pump and its faults: geometry, the fault catalogue and ramps, noise,
the plant (the pump that makes the data, when it differs from the model), calibration.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from pumpdiag_cli.config.base import Efficiency, Finite, PerChannel, Positive, Strict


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


def paper_faults() -> dict[str, FaultSpec]:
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


