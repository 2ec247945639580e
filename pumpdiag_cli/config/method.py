"""Config sections of the method: filters, SVM, probabilities and alarm logic, Monte Carlo,
sweeps, the method comparison, scenarios, prognosis.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from pumpdiag_cli.config.base import (
    LOOSE,
    NonNegative,
    OpenProbability,
    Positive,
    Probability,
    Strict,
    grid_problem,
    no_duplicates,
    unique_sorted,
)
from pumpdiag_cli.config.plant import FaultChange


class FilterConfig(Strict):
    """Tuning of every state model's unscented Kalman filter (SPEC §3).

    Q, R and P₀ are diagonal, given as standard deviations relative to the nominal state
    (Q, P₀) or the nominal measurement (R). R deliberately exceeds the data's 1 %: see the
    README, "Why the filters assume 5 % noise".
    """

    ukf_alpha: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False, strict=True)] = Field(
        1.0, description="Unscented transform's spread α of the sigma points [dimensionless]")
    ukf_beta: NonNegative = Field(2.0, description="Unscented transform's β (2 is optimal for a Gaussian) [dimensionless]")
    ukf_kappa: NonNegative = Field(0.0, description="Unscented transform's secondary scaling κ [dimensionless]")
    process_noise_relative: Annotated[tuple[Positive, Positive, Positive], LOOSE] = Field(
        (1e-3, 1e-3, 1e-3), description="Standard deviations of Q for the state (N, M, p_i), relative to the "
                                        "nominal state [fraction]")
    measurement_noise_relative: Annotated[tuple[Positive, Positive, Positive, Positive, Positive], LOOSE] = Field(
        (0.05, 0.05, 0.05, 0.05, 0.05), description="Standard deviations of R for (N, M, p_i, p_o, q), relative to "
                                                    "the nominal measurement [fraction]")
    initial_covariance_relative: Annotated[tuple[Positive, Positive, Positive], LOOSE] = Field(
        (0.01, 0.01, 0.01), description="Standard deviations of P₀ for (N, M, p_i), relative to the nominal state "
                                        "[fraction]")


class SvmConfig(Strict):
    """The SVM posterior model (SPEC §5)."""

    C: Positive = Field(10.0, description="The RBF SVM's regularisation C [dimensionless]")
    gamma: Positive | Literal["scale"] = Field("scale", description=(
        "The RBF kernel's γ, or 'scale' (scikit-learn's 1/(features × variance)) [1/(feature unit)²]"))
    train_steps_per_state: Annotated[int, Field(ge=20, le=100_000, strict=True)] = Field(
        400, description="Simulated residual steps per state the SVM trains on [steps]")
    settle_steps: Annotated[int, Field(ge=0, le=10_000, strict=True)] = Field(
        20, description="First steps of each training run left out while the filter settles [steps]")
    calibration_folds: Annotated[int, Field(ge=2, le=20, strict=True)] = Field(
        5, description="Folds of the sigmoid probability calibration (CalibratedClassifierCV) [count]")
    #: The SVM classifies the mean of the normal model's last L residuals (1 = the paper's
    #: single step). ``calibrate`` raises it on noisy sensors (SPEC §10).
    residual_window: Annotated[int, Field(ge=1, le=100, strict=True)] = Field(
        1, description="The SVM classifies the mean of the normal model's last L residuals (1 = the paper) [steps]")


class AlarmConfig(Strict):
    """Alarm logic on the assessed state sequence, beyond the paper (see :mod:`verdict`).

    A change of the held state to a fault or to "unknown" needs that state on at least
    ``confirm_steps`` of the last ``window_steps`` steps (k of n; ``window_steps`` None =
    ``confirm_steps``, i.e. k steps in a row); back to normal needs ``clear_steps`` normal
    steps in a row (hysteresis). All 1 (the default) is the paper: the held state is Eq. 13's.
    """

    confirm_steps: Annotated[int, Field(ge=1, le=10_000, strict=True)] = Field(
        1, description="k: a change to a fault or 'unknown' needs that state on k of the last n steps [steps]")
    window_steps: Annotated[int, Field(ge=1, le=10_000, strict=True)] | None = Field(
        None, description="n of the k-of-n rule; null = confirm_steps (k steps in a row) [steps]")
    clear_steps: Annotated[int, Field(ge=1, le=10_000, strict=True)] = Field(
        1, description="Normal steps in a row needed to return to normal (hysteresis) [steps]")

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


COMPARE_METHODS = ("MM", "SVM", "SVM-MM", "IMM", "log-linear", "chi2", "CUSUM", "GLR-mean", "GLR-ramp")
PROBABILITY_METHODS = COMPARE_METHODS[:5]
#: The detectors (they alarm from a statistic of the normal filter's innovations and take
#: the MM's isolation).
DETECTOR_METHODS = COMPARE_METHODS[5:]
#: The methods ``diagnose`` shows without ``--method`` (the paper's).
DEFAULT_METHODS = ("MM", "SVM", "SVM-MM")
#: Families with one method per ``diagnosis.alpha_p``.
ALPHA_METHODS = ("SVM-MM", "log-linear")
#: Other spellings ``--method`` accepts (case aside): GLR is both of its kinds.
METHOD_ALIASES = {"χ²": ("chi2",), "chi²": ("chi2",), "glr": ("GLR-mean", "GLR-ramp")}


def method_names(given: list[str] | tuple[str, ...]) -> list[str]:
    """``--method`` values as names of :data:`COMPARE_METHODS` (any case; ``GLR`` = both GLRs),
    each once, in the order given. ValueError naming the bad value and the valid ones."""
    canonical = {m.lower(): (m,) for m in COMPARE_METHODS} | METHOD_ALIASES
    out: list[str] = []
    for name in given:
        found = canonical.get(str(name).strip().lower())
        if found is None:
            raise ValueError(f"--method {name!r}: choose among {', '.join(COMPARE_METHODS)} (GLR: both GLR kinds)")
        out += [m for m in found if m not in out]
    return out


class DetectorThreshold(Strict):
    """One detector's alarm threshold; ``threshold`` None = the nominal value for
    ``diagnosis.target_arl0`` under the filters' own noise model (``calibrate`` sets it from
    the healthy recording instead)."""

    threshold: Positive | None = Field(None, description=(
        "The detector's alarm threshold, in its statistic's units; null = the nominal value for "
        "diagnosis.target_arl0 (calibrate sets it from the healthy recording)"))


class Chi2Detector(DetectorThreshold):
    """χ² test: alarm while the windowed NIS Σ_{j<w} ‖z_{k−j}‖² of the scaled whitened
    innovations exceeds ``threshold`` (nominal: the χ²_{5w} quantile of 1/ARL₀)."""

    window: Annotated[int, Field(ge=1, le=10_000, strict=True)] = Field(
        5, description="Window w of the χ² test's summed NIS [steps]")


class CusumDetector(DetectorThreshold):
    """CUSUM: g ← max(0, g + x − drift) on ± each channel's scaled normalised residual; an
    alarm when a chart passes ``threshold`` h, then every chart restarts (nominal h:
    Siegmund's ARL of the 10 charts = ARL₀)."""

    drift: Positive = Field(0.5, description="CUSUM's drift ν, on normalised residuals [standard deviations]")


class GlrDetector(DetectorThreshold):
    """Windowed GLR for a change in the innovations' mean (a step or a ramp) up to
    ``window`` steps ago: alarm while it exceeds ``threshold`` (nominal: the χ²₅ quantile of
    1/ARL₀ shared by the grid's change ages, a Bonferroni bound)."""

    window: Annotated[int, Field(ge=1, le=10_000, strict=True)] = Field(
        100, description="Longest change onset the GLR looks back [steps]")


class DetectorsConfig(Strict):
    """The detectors ``diagnose --method`` runs on recordings (the same statistics as
    ``compare``'s, one threshold each)."""

    chi2: Chi2Detector = Field(Chi2Detector(), description="The χ² / NIS test")
    cusum: CusumDetector = Field(CusumDetector(), description="The CUSUM charts")
    glr_mean: GlrDetector = Field(GlrDetector(), description="The GLR test for a step in the innovations' mean")
    glr_ramp: GlrDetector = Field(GlrDetector(), description="The GLR test for a ramp in the innovations' mean")

    def of(self, method: str) -> DetectorThreshold:
        """The section of a detector named as in :data:`COMPARE_METHODS` ("GLR-mean" → glr_mean)."""
        return getattr(self, method.lower().replace("-", "_"))


class DiagnosisConfig(Strict):
    """Fusion weights, threshold and floor (SPEC §4, §6), and the optional alarm logic."""

    alpha_p: Annotated[list[Probability], Field(min_length=1)] = Field(
        [0.98, 0.95], description="Fusion weights α_p of SVM-MM, p = α_p p_MM + (1 − α_p) p_SVM (Eq. 12) [0–1]")
    threshold: OpenProbability = Field(0.95, description="Probability a state needs to be assessed (Eq. 13) [0–1]")
    floor: Annotated[float, Field(ge=0, lt=0.2, allow_inf_nan=False, strict=True)] = Field(
        0.01, description="Floor of every MM probability, so a state can recover (SPEC §4) [probability]")
    feedback: Annotated[bool, Field(strict=True)] = Field(
        True, description="The fused SVM-MM vector is the next step's prior (the paper's choice) [true/false]")
    stuck_steps: Annotated[int, Field(ge=0, le=1_000_000, strict=True)] = Field(
        10, description="A channel holding this many identical samples in a row (or pinned at its run's maximum or "
                        "minimum this often) is a stuck (clipped) sensor, its samples marked missing; 0 turns the "
                        "check off, 10 never fires on noisy data (1 % noise or more) [steps]")
    alarm: AlarmConfig = Field(AlarmConfig(), description="Alarm logic on the assessed state sequence")
    #: The methods ``diagnose`` shows (``--method``): SVM-MM and log-linear at each α_p; the
    #: detectors (chi2, CUSUM, GLR-mean, GLR-ramp) take the MM's isolation.
    methods: Annotated[list[Literal[COMPARE_METHODS]], Field(min_length=1)] = Field(
        list(DEFAULT_METHODS), description="The methods diagnose shows (--method); SVM-MM and log-linear at each "
                                           "α_p, the detectors with the MM's isolation")
    #: The method the verdict line reports, as the line labels it ("SVM-MM(0.98)", "CUSUM");
    #: None = SVM-MM at the first α_p if shown, else the first method shown.
    verdict_method: str | None = Field(None, description=(
        "The method the verdict line reports, as labelled (e.g. SVM-MM(0.98), CUSUM); null = SVM-MM at the first "
        "α_p if shown, else the first method shown"))
    #: Steps between false alarms the detectors' thresholds aim at (``calibrate`` sets them
    #: from the healthy recording for it; unset thresholds take their nominal value for it).
    target_arl0: Annotated[float, Field(ge=10, le=1e9, allow_inf_nan=False)] = Field(
        1000.0, description="Mean steps between false alarms the detectors' thresholds aim at (ARL₀) [steps]")
    detectors: DetectorsConfig = Field(DetectorsConfig(), description="The detectors diagnose --method runs")

    @field_validator("stuck_steps")
    @classmethod
    def _stuck_is_a_stretch(cls, k: int) -> int:
        if 0 < k < 3:
            raise ValueError("must be 0 (off) or at least 3: two equal samples in a row are no stuck sensor")
        return k

    @field_validator("alpha_p")
    @classmethod
    def _no_duplicate_alpha(cls, alphas: list[float]) -> list[float]:
        return no_duplicates(alphas, "value")

    @field_validator("methods")
    @classmethod
    def _distinct(cls, methods: list[str]) -> list[str]:
        return no_duplicates(methods, "method")

    def labels(self) -> list[tuple[str, float]]:
        """(method, α_p) of every method shown, in ``methods`` order (α-families per α_p;
        the SVM alone is α 0, every other α 1)."""
        out: list[tuple[str, float]] = []
        for m in self.methods:
            if m in ALPHA_METHODS:
                out += [(m, float(a)) for a in self.alpha_p]
            else:
                out.append((m, 0.0 if m == "SVM" else 1.0))
        return out

    def reported(self) -> tuple[str, float]:
        """The (method, α_p) of the verdict line (see ``verdict_method``)."""
        labels = self.labels()
        if self.verdict_method is None:
            first = ("SVM-MM", float(self.alpha_p[0]))
            return first if first in labels else labels[0]
        for m, a in labels:
            if method_label(m, a) == self.verdict_method:
                return m, a
        raise ValueError(f"diagnosis.verdict_method {self.verdict_method!r} is not among the methods shown: "
                         + ", ".join(method_label(m, a) for m, a in labels))

    @model_validator(mode="after")
    def _verdict_method_is_shown(self) -> DiagnosisConfig:
        self.reported()
        return self


def method_label(method: str, alpha_p: float) -> str:
    """How tables and the verdict line name a method: "SVM-MM(0.98)", "log-linear(0.95)", "CUSUM"."""
    return f"{method}({alpha_p:g})" if method in ALPHA_METHODS else method


class MonteCarloConfig(Strict):
    seeds: Annotated[int, Field(ge=1, le=1_000_000, strict=True)] = Field(
        20, description="Monte Carlo noise seeds per scenario of simulate, diagnose and reproduce [count]")
    base_seed: Annotated[int, Field(ge=0, le=2**63 - 1, strict=True)] = Field(
        20221968, description="Root of every keyed random stream (numpy SeedSequence) [integer]")


class SweepConfig(Strict):
    """The α_p grid of ``sweep-alpha``: start, stop (inclusive) and step."""

    start: Probability = Field(0.90, description="First α_p of the sweep-alpha grid [0–1]")
    stop: Probability = Field(1.00, description="Last α_p of the sweep-alpha grid (inclusive) [0–1]")
    step: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False, strict=True)] = Field(
        0.005, description="Step of the sweep-alpha grid [α_p]")
    seeds: Annotated[int, Field(ge=1, le=1_000_000, strict=True)] = Field(
        200, description="Monte Carlo seeds per fault (and per point) of sweep-alpha and sweep [count]")
    chunk_seeds: Annotated[int, Field(ge=1, le=100_000, strict=True)] = Field(
        250, description="Seeds per chunk of a sweep (the unit of --jobs and --resume) [count]")

    @model_validator(mode="after")
    def _grid_is_bounded(self) -> SweepConfig:
        problem = grid_problem(self.start, self.stop, self.step)
        if problem:
            raise ValueError(f"start:stop:step: {problem}")
        return self


class CompareConfig(Strict):
    """``pumpdiag compare``: the methods, their threshold grids and the healthy runs.

    Probability methods (MM, SVM, SVM-MM and log-linear at each ``diagnosis.alpha_p``, IMM)
    alarm when p_S0 falls below a threshold of ``probability_thresholds``; the χ² test at
    each nominal per-step level of ``chi2_levels``; CUSUM and GLR when their statistic
    exceeds a value of their grid. ARL₀ is measured on ``healthy_steps`` healthy steps per
    seed, streamed in blocks of ``block_steps``. ``reproduce`` runs a small comparison
    (``report_seeds`` seeds, ``report_healthy_steps`` healthy steps) for its REPORT section.
    """

    methods: Annotated[list[Literal[COMPARE_METHODS]], Field(min_length=1)] = Field(
        list(COMPARE_METHODS), description="The methods compared (each at most once)")
    seeds: Annotated[int, Field(ge=1, le=1_000_000)] = Field(
        200, description="Seeds per fault, and healthy runs, of compare [count]")
    chunk_seeds: Annotated[int, Field(ge=1, le=100_000)] = Field(
        250, description="Seeds per chunk of a fault's runs [count]")
    healthy_chunk_seeds: Annotated[int, Field(ge=1, le=100_000)] = Field(
        500, description="Seeds per chunk of the healthy runs [count]")
    healthy_steps: Annotated[int, Field(ge=10, le=100_000_000)] = Field(
        20_000, description="Healthy steps per seed on which ARL₀ is measured [steps]")
    block_steps: Annotated[int, Field(ge=10, le=1_000_000)] = Field(
        500, description="The healthy runs are streamed in blocks of this many steps [steps]")
    #: Per probability method: its grid of p_S0 thresholds (each method's healthy p_S0 lives
    #: in its own range: the MM's at the floor's cap 0.96, the IMM's near 1 − s, …).
    probability_thresholds: dict[Literal[PROBABILITY_METHODS], Annotated[list[OpenProbability], Field(min_length=1)]] = Field({
        "MM": [0.5, 0.9, 0.95, 0.955, 0.957, 0.958, 0.9585, 0.959, 0.9593, 0.9596, 0.9598, 0.9599],
        "SVM": [1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.3, 0.5, 0.8, 0.95],
        "SVM-MM": [0.5, 0.8, 0.85, 0.88, 0.9, 0.905, 0.91, 0.915, 0.92, 0.93, 0.935, 0.94, 0.945, 0.95, 0.955],
        "IMM": [0.99, 0.995, 0.998, 0.9985, 0.9988, 0.999, 0.9991, 0.9992, 0.9993, 0.9994, 0.9995],
        "log-linear": [0.9, 0.94, 0.95, 0.953, 0.955, 0.956, 0.957, 0.958, 0.959, 0.96, 0.962, 0.965],
    }, description="Per probability method, its grid of p_S0 thresholds: an alarm when p_S0 falls below one "
                   "[probability]")
    switch_probability: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = Field(
        1e-3, description="The IMM's Markov switching probability s [per step]")
    imm_floor: Annotated[float, Field(ge=0, lt=0.2, allow_inf_nan=False)] = Field(
        0.0, description="Floor of the IMM's probabilities (0 = none) [probability]")
    chi2_window: Annotated[int, Field(ge=1, le=10_000)] = Field(
        5, description="Window w of the χ² test's summed NIS [steps]")
    chi2_levels: Annotated[list[OpenProbability], Field(min_length=1)] = Field(
        [1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2],
        description="Nominal per-step false-alarm levels of the χ² test [probability]")
    cusum_drift: Positive = Field(0.5, description="CUSUM's drift ν, on normalised residuals [standard deviations]")
    cusum_thresholds: Annotated[list[Positive], Field(min_length=1)] = Field(
        [2.0, 4.0, 6.0, 8.0, 10.0, 13.0, 16.0, 20.0],
        description="CUSUM's alarm thresholds h, on normalised residuals [standard deviations]")
    glr_window: Annotated[int, Field(ge=1, le=10_000)] = Field(
        100, description="Longest change onset n the GLR tests look back [steps]")
    glr_thresholds: Annotated[list[Positive], Field(min_length=1)] = Field(
        [10.0, 14.0, 18.0, 22.0, 26.0, 30.0, 36.0, 44.0],
        description="The GLR statistics' alarm thresholds (χ²₅ units under H0) [dimensionless]")
    innovation_scale: Positive | Literal["auto"] = Field("auto", description=(
        "Factor on the whitened innovations of the detectors, 'auto' = σ_R / σ_data [factor]"))
    isolation_alpha: Probability = Field(1.0, description=(
        "α_p of the isolation paired with the detectors: 1 = the MM, else SVM-MM at this α_p [0–1]"))
    arl0_targets: Annotated[list[Positive], Field(min_length=1)] = Field(
        [1_000.0, 10_000.0], description="ARL₀ (mean steps to a false alarm) at which methods are compared [steps]")
    report_seeds: Annotated[int, Field(ge=1, le=100_000)] = Field(
        50, description="Seeds of reproduce's small comparison [count]")
    report_healthy_steps: Annotated[int, Field(ge=10, le=100_000_000)] = Field(
        2_000, description="Healthy steps per seed of reproduce's small comparison [steps]")

    @field_validator("methods")
    @classmethod
    def _distinct_methods(cls, methods: list[str]) -> list[str]:
        if len(set(methods)) != len(methods):
            raise ValueError("each method at most once")
        return methods

    @field_validator("chi2_levels", "cusum_thresholds", "glr_thresholds", "arl0_targets")
    @classmethod
    def _grid(cls, values: list[float], info) -> list[float]:
        return unique_sorted(values, info.field_name)

    @field_validator("probability_thresholds")
    @classmethod
    def _grids(cls, grids: dict[str, list[float]]) -> dict[str, list[float]]:
        return {family: unique_sorted(values, family) for family, values in grids.items()}

    @model_validator(mode="after")
    def _every_probability_method_has_a_grid(self) -> CompareConfig:
        missing = [m for m in self.methods if m in PROBABILITY_METHODS and m not in self.probability_thresholds]
        if missing:
            raise ValueError(f"probability_thresholds has no grid for {', '.join(missing)}")
        return self


class ScenariosConfig(Strict):
    """Which experiments ``diagnose`` and ``reproduce`` run."""

    single: Annotated[list[str], Field(min_length=1)] = Field(
        ["S1", "S2", "S3", "S4"], description="Faults (catalogue keys) of the single-fault scenarios (Table 3)")
    pairs: list[Annotated[tuple[str, str], LOOSE]] = Field(
        [("S1", "S2"), ("S3", "S4")], description="Pairs of faults of the two-fault scenarios (Table 4)")
    unknown: dict[str, FaultChange] = Field({
        "U1": FaultChange(d_swash_angle_deg=2.0),
    }, description="Faults outside the catalogue (the unknown-fault scenarios), by name")

    @field_validator("single")
    @classmethod
    def _no_duplicate_scenario(cls, single: list[str]) -> list[str]:
        return no_duplicates(single, "scenario")

    @field_validator("pairs")
    @classmethod
    def _no_duplicate_pair(cls, pairs: list[tuple[str, str]]) -> list[tuple[str, str]]:
        no_duplicates(["+".join(p) for p in pairs], "pair")
        return pairs


class SeverityLimit(Strict):
    """The end of life as a severity: s reaches ``severity`` (1 = the catalogued change)."""

    severity: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = Field(
        1.0, description="End of life as a severity s (1 = the catalogued change) [severity]")


class ChannelLimit(Strict):
    """The end of life as a measured change at the operating point: ``channel`` moves by
    ``relative_change`` (−0.10: 10 % below nominal) or by ``absolute_change`` (in the
    channel's internal unit: r/min, N·m, MPa, L/min) because of the fault."""

    channel: Literal["N", "M", "p_i", "p_o", "q"] = Field(description="The measured channel whose change ends life")
    relative_change: Annotated[float, Field(allow_inf_nan=False)] | None = Field(
        None, description="End of life when the channel moves by this, relative to nominal (−0.10 = 10 % below) "
                          "[fraction]")
    absolute_change: Annotated[float, Field(allow_inf_nan=False)] | None = Field(
        None, description="End of life when the channel moves by this, in its internal unit [r/min, N·m, MPa or L/min]")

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


DegradationModel = Literal["linear", "exponential", "random_walk"]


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

    write: bool = Field(True, description="Estimate severity and RUL, and write their tables [true/false]")
    limit: Annotated[SeverityLimit | ChannelLimit, Field(union_mode="left_to_right")] = Field(
        SeverityLimit(), description="The end of life: a severity, or a measured change of a channel")
    rate_change: RateChange | Annotated[tuple[RateChange, ...], Field(min_length=1, max_length=4, strict=False)] = Field(
        (0.1, 4.0), description="Standard deviation c of the rate's change over one ramp length, per model of the "
                                "IMM (the first the quiet model) [1/T, the linear ramp's rate]")
    manoeuvre: Literal["acceleration", "rate_jump"] = Field(
        "acceleration", description="How a manoeuvre model's noise enters: acceleration or rate_jump")
    switch_probability: Annotated[float, Field(gt=0, le=0.5, allow_inf_nan=False, strict=True)] = Field(
        0.005, description="Probability per step that the severity IMM leaves its quiet model [per step]")
    manoeuvre_steps: Annotated[float, Field(ge=1, le=1e6, allow_inf_nan=False, strict=True)] = Field(
        7.0, description="Mean time a manoeuvre model holds [steps]")
    state_noise: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False, strict=True)] = Field(
        0.1, description="Scale on the diagnosis filters' Q for (N, M, p_i) in the severity filter [factor]")
    interval: OpenProbability = Field(0.90, description="Coverage of the RUL and severity intervals [probability]")
    alpha: OpenProbability = Field(0.2, description="α of the α–λ metric: the cone (1 ± α)·RUL [fraction]")
    lam: OpenProbability = Field(0.5, description="λ of the α–λ metric: the share of life at which it is checked "
                                                  "[fraction]")
    models: Annotated[tuple[DegradationModel, ...], Field(min_length=1, max_length=3, strict=False)] = Field(
        ("linear",), description="Degradation models weighed online on the same innovations (Bayesian model "
                                 "averaging with Markov switching): linear (today's IMM), exponential (ṡ = λ(s + c₀)), "
                                 "random_walk (linear drift plus a diffusion of s); [linear] is today's estimator")
    model_switch: Annotated[float, Field(gt=0, le=0.5, allow_inf_nan=False, strict=True)] = Field(
        1e-4, description="Probability per step that the degradation model (or the candidate fault's evidence) "
                          "changes: the weights' Markov switching [per step]")
    walk_cv: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False, strict=True)] = Field(
        1.0, description="random_walk: coefficient of variation of a step's severity increment (a gamma process "
                         "of shape a has 1/√a); its diffusion is (cv/T)² per step [ratio]")
    growth_offset: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False, strict=True)] = Field(
        0.05, description="exponential: s + c₀ grows as e^{λt}; c₀ > 0 lets a fault start from s = 0 "
                          "[severity]")
    model_uncertainty: (NonNegative | Annotated[tuple[NonNegative, NonNegative, NonNegative, NonNegative, NonNegative],
                                                Field(strict=False)] | None) = Field(
        None, description="Relative sd of the model's own error in each channel's prediction (N, M, p_i, p_o, q; "
                          "one or five), added to the data's noise in the severity filter's R; calibrate writes "
                          "it (calibration.carry_uncertainty); null = none [fraction]")
    from_detection: bool = Field(
        False, description="A forecast from the first alarm on, before isolation: every candidate fault's RUL and "
                           "their weighted mixture (severity.csv's candidate rows, summary.json's rul while "
                           "unisolated, prognosis.csv's from-detection columns) [true/false]")
    candidate_weights: Literal["diagnosis", "severity", "both"] = Field(
        "severity", description="The candidates' weights before isolation: severity (each candidate filter's own "
                                "likelihood, its severity free), diagnosis (the method's probabilities) or both")
    confirm_weight: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False, strict=True)] = Field(
        0.1, description="from_detection: an isolated fault whose own severity filter has less than this weight "
                         "among the candidates (their likelihoods, severity free) is not confirmed, and the "
                         "candidates' forecast goes on after isolation until it is; 0 = it ends at isolation "
                         "[probability]")

    @field_validator("models")
    @classmethod
    def _distinct_models(cls, models: tuple[str, ...]) -> tuple[str, ...]:
        if len(set(models)) != len(models):
            raise ValueError("each degradation model once")
        return models


