"""Config sections of the pump and its faults: geometry, the fault catalogue and ramps, noise,
the plant (the pump that makes the data, when it differs from the model), calibration.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from pumpdiag_cli.config.base import LOOSE, Efficiency, Finite, PerChannel, Positive, Strict


class PumpConfig(Strict):
    """The operating point (Table 1) and a geometry consistent with it (SPEC §1)."""

    speed_rpm: Positive = Field(5000.0, description="Shaft speed N at the operating point [r/min]")
    outlet_pressure_mpa: Positive = Field(16.0, description="Outlet pressure p_o at the operating point [MPa]")
    inlet_pressure_mpa: Positive = Field(0.28, description="Inlet pressure p_i at the operating point [MPa]")
    plungers: Annotated[int, Field(ge=3, le=99, strict=True)] = Field(9, description="Number of plungers z [count]")
    plunger_diameter_mm: Positive = Field(6.0, description="Plunger diameter d [mm]")
    distribution_radius_mm: Positive = Field(10.3, description="Radius R of the plungers' distribution circle [mm]")
    swash_angle_deg: Annotated[float, Field(gt=0, lt=45, allow_inf_nan=False, strict=True)] = Field(
        15.0, description="Swash-plate angle γ [degrees]")
    #: q = η_v × geometric flow; 1 is the paper's lossless pump. Above 1 is allowed: a
    #: calibrated config absorbs a pump that displaces more than the nominal geometry here.
    volumetric_efficiency: Efficiency = Field(1.0, description=(
        "Volumetric efficiency η_v: q = η_v × the geometric flow (1 = the paper's lossless pump; above 1 "
        "a calibrated pump that displaces more than the nominal geometry) [dimensionless]"))
    #: M = geometric torque / η_hm, so p_o from M is η_hm × the geometric gain; 1 is the paper.
    hydromechanical_efficiency: Efficiency = Field(1.0, description=(
        "Hydromechanical efficiency η_hm: M = the geometric torque / η_hm (1 = the paper) [dimensionless]"))

    @model_validator(mode="after")
    def _outlet_above_inlet(self) -> PumpConfig:
        if self.outlet_pressure_mpa <= self.inlet_pressure_mpa:
            raise ValueError("outlet_pressure_mpa must exceed inlet_pressure_mpa")
        return self


class FaultChange(Strict):
    """A parameter change θ of Eq. 21; every field is added to the pump's nominal value."""

    d_swash_angle_deg: Finite = Field(0.0, description="Change Δγ of the swash-plate angle [degrees]")
    d_outlet_pressure_mpa: Finite = Field(0.0, description="Change Δp_o of the outlet pressure [MPa]")
    d_plungers: Finite = Field(0.0, description="Change Δz of the number of working plungers [count, may be fractional]")
    d_stroke: Finite = Field(0.0, description=(
        "Change ΔS of the stroke factor tan γ (the stroke is tan(γ + Δγ) + ΔS) [dimensionless]"))


class FaultSpec(Strict):
    name: str = Field(description="Readable name of the fault, e.g. 'pipeline leakage' (text)")
    change: FaultChange = Field(description="The fault's full parameter change θ (reached at the ramp's end)")


def paper_faults() -> dict[str, FaultSpec]:
    return {
        "S1": FaultSpec(name="shaft displacement", change=FaultChange(d_swash_angle_deg=-2.0)),
        "S2": FaultSpec(name="pipeline leakage", change=FaultChange(d_outlet_pressure_mpa=-2.0)),
        "S3": FaultSpec(name="piston sticking", change=FaultChange(d_plungers=-1.0)),
        "S4": FaultSpec(name="spring breakage", change=FaultChange(d_stroke=-0.02)),
    }


class LinearProfile(Strict):
    """s(u) = u over the ramp, u = k/T: the paper's ramp."""

    kind: Literal["linear"] = Field("linear", description="Profile kind: linear, s(u) = u (the paper's ramp)")


class ExponentialProfile(Strict):
    """Accelerating wear: s(u) = (e^{rate·u} − 1)/(e^{rate} − 1), reaching 1 at the ramp's end."""

    kind: Literal["exponential"] = Field(description="Profile kind: exponential (accelerating wear)")
    rate: Annotated[float, Field(gt=0, le=50, allow_inf_nan=False)] = Field(
        3.0, description="Growth rate of s(u) = (e^{rate·u} − 1)/(e^{rate} − 1) over the ramp [1 per ramp length]")


class StepProfile(Strict):
    """A sudden change: s = 0 until fraction ``at`` of the ramp, then ``height`` (held)."""

    kind: Literal["step"] = Field(description="Profile kind: step (a sudden change)")
    at: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = Field(
        0.5, description="Where the step happens, as a fraction of the ramp [fraction of ramp_steps]")
    height: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = Field(
        1.0, description="Severity s after the step, held to the end (1 = the full change) [fraction]")


class RandomWalkProfile(Strict):
    """Random degradation: s rises by gamma-distributed increments (a gamma process), one
    path per scenario and seed (keyed by the seed index), scaled to reach 1 at the ramp's end. ``shape`` is each step's gamma
    shape: 1 gives exponential increments, large values a nearly linear ramp (the
    coefficient of variation of an increment is 1/√shape)."""

    kind: Literal["random_walk"] = Field(description="Profile kind: random_walk (a gamma process)")
    shape: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)] = Field(
        1.0, description="Gamma shape of each step's increment (1 = exponential increments; coefficient of "
                         "variation 1/√shape) [dimensionless]")


Profile = Annotated[LinearProfile | ExponentialProfile | StepProfile | RandomWalkProfile, Field(discriminator="kind")]


class ScheduleConfig(Strict):
    """Steps of the normal, ramp and full-fault phases (100/200/100 in the paper), and the
    shape of the fault's growth over the ramp (``profile``; linear in the paper)."""

    normal_steps: Annotated[int, Field(ge=1, le=100_000, strict=True)] = Field(
        100, description="Healthy steps before the fault starts [steps]")
    ramp_steps: Annotated[int, Field(ge=1, le=100_000, strict=True)] = Field(
        200, description="Steps T over which the fault grows to its full change [steps]")
    fault_steps: Annotated[int, Field(ge=1, le=100_000, strict=True)] = Field(
        100, description="Steps at the full fault after the ramp [steps]")
    profile: Profile = Field(LinearProfile(), description="Shape s(u) of the fault's growth over the ramp")


class NoiseConfig(Strict):
    """Measurement noise of the simulated data: y·(1 + σ ε), ε standard normal.

    One σ for every channel or five, (N, M, p_i, p_o, q). It is the noise the model
    assumes (the SVM trains on it) and, unless ``plant.relative_sigma`` says otherwise,
    the noise of the simulated data.
    """

    relative_sigma: PerChannel = Field(0.01, description=(
        "Relative measurement noise σ of the model (and of the data unless plant.relative_sigma is set): "
        "one value or five (N, M, p_i, p_o, q) [fraction of the value, 0.01 = 1 %]"))


class PlantPumpConfig(Strict):
    """The pump that makes the data, as differences from ``pump``: a field left empty
    (null) is the model's value."""

    speed_rpm: Positive | None = Field(None, description="The plant's shaft speed N; null = pump.speed_rpm [r/min]")
    outlet_pressure_mpa: Positive | None = Field(
        None, description="The plant's outlet pressure p_o; null = pump.outlet_pressure_mpa [MPa]")
    inlet_pressure_mpa: Positive | None = Field(
        None, description="The plant's inlet pressure p_i; null = pump.inlet_pressure_mpa [MPa]")
    plungers: Annotated[int, Field(ge=3, le=99, strict=True)] | None = Field(
        None, description="The plant's number of plungers z; null = pump.plungers [count]")
    plunger_diameter_mm: Positive | None = Field(
        None, description="The plant's plunger diameter d; null = pump.plunger_diameter_mm [mm]")
    distribution_radius_mm: Positive | None = Field(
        None, description="The plant's distribution-circle radius R; null = pump.distribution_radius_mm [mm]")
    swash_angle_deg: Annotated[float, Field(gt=0, lt=45, allow_inf_nan=False)] | None = Field(
        None, description="The plant's swash-plate angle γ; null = pump.swash_angle_deg [degrees]")
    volumetric_efficiency: Efficiency | None = Field(
        None, description="The plant's volumetric efficiency η_v; null = pump.volumetric_efficiency [dimensionless]")
    hydromechanical_efficiency: Efficiency | None = Field(
        None, description="The plant's hydromechanical efficiency η_hm; null = pump.hydromechanical_efficiency "
                          "[dimensionless]")


StepChange = Annotated[tuple[Annotated[int, Field(ge=0)], Annotated[float, Field(gt=-1, allow_inf_nan=False)]], LOOSE]


class ProfileConfig(Strict):
    """How the plant's operating point moves: steps and a slow wander.

    ``speed_steps`` / ``load_steps``: [step, relative change] pairs; from that step on the
    speed (or the load, the outlet pressure p_o that sets the torque) is (1 + change) × its
    operating value; later steps replace earlier ones. ``speed_wander`` / ``load_wander``:
    σ of a stationary AR(1) wander relative to the operating value, correlation time
    ``wander_steps`` (its own keyed noise stream, so it never shifts the measurement noise).
    """

    speed_steps: list[StepChange] = Field([], description=(
        "[step, relative change] pairs: from that step on the speed is (1 + change) × its operating value "
        "[step index, fraction]"))
    load_steps: list[StepChange] = Field([], description=(
        "[step, relative change] pairs: from that step on the load (outlet pressure p_o) is (1 + change) × its "
        "operating value [step index, fraction]"))
    speed_wander: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = Field(
        0.0, description="σ of the speed's slow AR(1) wander, relative to the operating value [fraction]")
    load_wander: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = Field(
        0.0, description="σ of the load's (p_o's) slow AR(1) wander, relative to the operating value [fraction]")
    wander_steps: Annotated[float, Field(ge=1, le=1e6, allow_inf_nan=False)] = Field(
        200.0, description="Correlation time of the AR(1) wanders [steps]")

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

    pump: PlantPumpConfig = Field(PlantPumpConfig(), description="The plant's pump, as differences from pump")
    #: The data's noise, one σ or five (N, M, p_i, p_o, q); null = ``noise.relative_sigma``.
    relative_sigma: PerChannel | None = Field(None, description=(
        "The data's relative noise σ, one value or five (N, M, p_i, p_o, q); null = noise.relative_sigma "
        "[fraction of the value]"))
    #: Additive sensor bias of each channel relative to its operating value (N, M, p_i, p_o, q).
    bias_relative: Annotated[tuple[Finite, Finite, Finite, Finite, Finite], LOOSE] = Field(
        (0.0, 0.0, 0.0, 0.0, 0.0), description=(
            "Additive sensor bias of each channel (N, M, p_i, p_o, q), relative to its operating value [fraction]"))
    profile: ProfileConfig = Field(ProfileConfig(), description="How the plant's operating point moves")


class CalibrationConfig(Strict):
    """``pumpdiag calibrate`` and ``sweep --calibrate`` (SPEC §10)."""

    #: The filters' R is this × the data's noise σ (per channel); 5 keeps the paper
    #: config's ratio (R 5 % over data 1 %, README "Why the filters assume 5 % noise").
    noise_inflation: Annotated[float, Field(ge=1, le=100, allow_inf_nan=False)] = Field(
        5.0, description="The filters' R is this × the data's estimated noise σ̂, per channel [factor]")
    #: Fewest complete steps a healthy recording needs.
    min_steps: Annotated[int, Field(ge=50, le=1_000_000)] = Field(
        200, description="Fewest complete steps a healthy recording needs [steps]")
    #: A gain (q/N or (p_o − p_i)/M) that drifts or steps by more than this (relative) and
    #: clearly more than its noise allows is "not healthy".
    max_gain_change: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] = Field(
        0.01, description="A gain (q/N or (p_o − p_i)/M) that drifts or steps by more than this, beyond its "
                          "noise, makes the recording 'not healthy' [fraction]")
    #: The per-step noise the SVM should see: ``calibrate`` sets ``svm.residual_window`` to
    #: (largest σ̂ of the channels / this)², rounded, at least 1, so noisy sensors are averaged.
    svm_sigma: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] = Field(
        0.01, description="Per-step noise the SVM should see: svm.residual_window = (largest σ̂ / this)², "
                          "rounded, at least 1 [fraction]")
    #: Steps of the healthy simulated run ``sweep --calibrate`` calibrates each plant on.
    healthy_steps: Annotated[int, Field(ge=50, le=1_000_000)] = Field(
        600, description="Steps of the healthy simulated run that sweep --calibrate calibrates each plant on [steps]")
    carry_uncertainty: Literal["none", "gains", "noise"] = Field(
        "noise", description="What of calibrate's own uncertainty goes into the severity filter's R "
                             "(prognosis.model_uncertainty): noise, σ̂'s upper 90 % bound in place of σ̂ (measured: "
                             "+0.01–0.02 of coverage on a mismatched plant); gains, the sd of k_q and k_p on q and "
                             "p_o (no measurable effect after 600 steps); none")


