"""The whole config (:class:`Config`): every section, and the checks across sections.
"""

from __future__ import annotations

import math

from pydantic import Field, ValidationError, field_validator, model_serializer, model_validator

from pumpdiag_cli.config.base import Strict, check_safe_name
from pumpdiag_cli.config.method import (
    CompareConfig,
    DiagnosisConfig,
    FilterConfig,
    MonteCarloConfig,
    PrognosisConfig,
    ScenariosConfig,
    SvmConfig,
    SweepConfig,
)
from pumpdiag_cli.config.monitor import MonitorConfig
from pumpdiag_cli.config.plant import (
    CalibrationConfig,
    FaultChange,
    FaultSpec,
    NoiseConfig,
    PlantConfig,
    PumpConfig,
    ScheduleConfig,
    paper_faults,
)


def _check_change(pump: PumpConfig, changes: list[FaultChange], where: str, which: str = "") -> None:
    """The pump after ``changes`` (summed, as Eq. 21 adds them) must still be a pump.
    ``which`` names the pump in the message (e.g. " of plant.pump") when it is not the model's."""
    gamma = pump.swash_angle_deg + sum(c.d_swash_angle_deg for c in changes)
    z = pump.plungers + sum(c.d_plungers for c in changes)
    p_o = pump.outlet_pressure_mpa + sum(c.d_outlet_pressure_mpa for c in changes)
    d_stroke = sum(c.d_stroke for c in changes)
    if not 0.0 < gamma < 90.0:
        raise ValueError(f"{where}: d_swash_angle_deg: the swash angle{which} after the change, γ + Δγ = "
                         f"{gamma:g}°, must lie in (0°, 90°)")
    if z < 1.0:
        raise ValueError(f"{where}: d_plungers: after the change the pump{which} has z + Δz = {z:g} plungers; "
                         "at least 1 is needed")
    if p_o <= pump.inlet_pressure_mpa:
        raise ValueError(f"{where}: d_outlet_pressure_mpa: the outlet pressure{which} after the change, p_o + Δp_o = "
                         f"{p_o:g} MPa, must exceed the inlet pressure {pump.inlet_pressure_mpa:g} MPa")
    stroke = math.tan(math.radians(gamma)) + d_stroke
    if stroke <= 0.0:
        raise ValueError(f"{where}: d_stroke: the stroke{which} after the change, tan(γ + Δγ) + ΔS = {stroke:.4g}, "
                         "must be positive")


class Config(Strict):
    """The whole run configuration."""

    pump: PumpConfig = Field(PumpConfig(), description="The model's pump: operating point and geometry")
    faults: dict[str, FaultSpec] = Field(default_factory=paper_faults, description="The fault catalogue, by key")
    schedule: ScheduleConfig = Field(ScheduleConfig(), description="Phases of a simulated scenario")
    noise: NoiseConfig = Field(NoiseConfig(), description="Measurement noise the model assumes")
    filter: FilterConfig = Field(FilterConfig(), description="Tuning of the unscented Kalman filters")
    svm: SvmConfig = Field(SvmConfig(), description="The SVM posterior model")
    diagnosis: DiagnosisConfig = Field(DiagnosisConfig(), description="Fusion, threshold, floor and alarm logic")
    monte_carlo: MonteCarloConfig = Field(MonteCarloConfig(), description="Seeds of simulate, diagnose, reproduce")
    sweep: SweepConfig = Field(SweepConfig(), description="The α_p grid and seeds of the sweeps")
    compare: CompareConfig = Field(CompareConfig(), description="The method comparison")
    scenarios: ScenariosConfig = Field(ScenariosConfig(), description="Which experiments diagnose and reproduce run")
    prognosis: PrognosisConfig = Field(PrognosisConfig(), description="Severity estimation and remaining useful life")
    plant: PlantConfig = Field(PlantConfig(), description="The pump that makes the simulated data")
    calibration: CalibrationConfig = Field(CalibrationConfig(), description="calibrate and sweep --calibrate")
    #: ``pumpdiag monitor``'s events, history and checkpoints (left out of a dump while default,
    #: so the configs written before it existed stay the same bytes).
    monitor: MonitorConfig = Field(MonitorConfig(), description="pumpdiag monitor: events, history, checkpoints")
    #: Units of the channels in measurement files, e.g. {p_o: bar, q: m3/s}; --units wins.
    input_units: dict[str, str] = Field({}, description=(
        "Units of the channels in measurement files, e.g. {p_o: bar, q: m3/s}; --units wins"))

    @model_serializer(mode="wrap")
    def _default_monitor_unwritten(self, handler):
        data = handler(self)
        if isinstance(data, dict) and self.monitor == MonitorConfig():
            data.pop("monitor", None)
        return data

    @field_validator("input_units")
    @classmethod
    def _known_units(cls, units: dict[str, str]) -> dict[str, str]:
        if not units:
            return units   # (and units.py, which imports numpy, stays unimported)
        from pumpdiag_cli.units import UnitError, factor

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
        self._imm_floor_leaves_room()
        try:
            self.plant_pump
        except ValidationError:
            raise ValueError("plant.pump: outlet_pressure_mpa must exceed inlet_pressure_mpa") from None
        if self.plant_pump is not self.pump:
            self._changes_are_possible(self.plant_pump, " of plant.pump")
        return self

    def _imm_floor_leaves_room(self) -> None:
        """With ``compare.imm_floor`` f the IMM's p_S0 is at most 1 − f·(m − 1) (every other
        state keeps the floor), so a p_S0 threshold at or above that cap alarms on every
        healthy step: such an operating point measures nothing (L9)."""
        c = self.compare
        if c.imm_floor <= 0 or "IMM" not in c.methods or "IMM" not in c.probability_thresholds:
            return
        m = 1 + len(self.faults)
        cap = 1.0 - c.imm_floor * (m - 1)
        above = [t for t in c.probability_thresholds["IMM"] if t >= cap]
        if above:
            raise ValueError(
                f"compare.imm_floor {c.imm_floor:g} with {m} states caps the IMM's p_S0 at 1 − {c.imm_floor:g}·{m - 1} "
                f"= {cap:.4g}, so the IMM threshold(s) {', '.join(f'{t:g}' for t in above)} of "
                "compare.probability_thresholds.IMM would alarm on every healthy step; use an imm_floor below "
                f"{(1 - max(c.probability_thresholds['IMM'])) / (m - 1):.3g} or lower thresholds")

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

    def _changes_are_possible(self, pump: PumpConfig | None = None, which: str = "") -> None:
        """Every state a run can meet must be a pump that exists (D8): each fault, each
        unknown fault, and each combined state F+j of the two-fault model sets, on the
        model's pump and (M7) on the plant's, which makes the simulated data."""
        pump = pump or self.pump
        for key, spec in self.faults.items():
            _check_change(pump, [spec.change], f"faults.{key}.change", which)
        for key, change in self.scenarios.unknown.items():
            _check_change(pump, [change], f"scenarios.unknown.{key}", which)
        for first in dict.fromkeys(f for f, _ in self.scenarios.pairs):
            for other in self.faults:
                if other != first:
                    _check_change(pump, [self.faults[first].change, self.faults[other].change],
                                  f"scenarios.pairs: the combined state {first}+{other}", which)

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


