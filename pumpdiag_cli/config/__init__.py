"""The YAML configuration: pydantic models (:mod:`.plant`, :mod:`.method`, :mod:`.schema`) and their
loading (:mod:`.loading`); no other I/O.

Every model forbids unknown keys, so a misspelt key is an error rather than a silent
default, and is frozen, so the core can take it as a plain value. The defaults *are* the
paper's scenario (``configs/paper.yaml`` spells the same values out).
"""

from pumpdiag_cli.config.base import (  # noqa: F401
    MAX_ALPHA_POINTS,
    MAX_CONFIG_BYTES,
    SAFE_NAME,
    Efficiency,
    Finite,
    NonNegative,
    OpenProbability,
    PerChannel,
    Positive,
    Probability,
    Strict,
    check_safe_name,
    grid_problem,
    no_duplicates,
)
from pumpdiag_cli.config.loading import (  # noqa: F401
    alpha_grid,
    apply_overrides,
    dump_config,
    format_validation_error,
    load_config,
    parse_yaml,
    validate,
)
from pumpdiag_cli.config.method import (  # noqa: F401
    ALPHA_METHODS,
    COMPARE_METHODS,
    DEFAULT_METHODS,
    DETECTOR_METHODS,
    PROBABILITY_METHODS,
    AlarmConfig,
    ChannelLimit,
    Chi2Detector,
    CompareConfig,
    CusumDetector,
    DetectorsConfig,
    DetectorThreshold,
    DiagnosisConfig,
    FilterConfig,
    GlrDetector,
    MonteCarloConfig,
    PrognosisConfig,
    RateChange,
    ScenariosConfig,
    SeverityLimit,
    SvmConfig,
    SweepConfig,
    method_label,
    method_names,
)
from pumpdiag_cli.config.monitor import MonitorConfig  # noqa: F401
from pumpdiag_cli.config.plant import (  # noqa: F401
    CalibrationConfig,
    ExponentialProfile,
    FaultChange,
    FaultSpec,
    LinearProfile,
    NoiseConfig,
    PlantConfig,
    PlantPumpConfig,
    Profile,
    ProfileConfig,
    PumpConfig,
    RandomWalkProfile,
    ScheduleConfig,
    StepChange,
    StepProfile,
)
from pumpdiag_cli.config.schema import (  # noqa: F401
    DEFAULT_CONFIG,
    Config,
)
