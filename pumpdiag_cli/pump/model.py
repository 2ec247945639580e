"""The plunger-pump mechanism model (SPEC §1; paper Eq. 14–21), over leading axes.

State x = (N, M, p_i) in (r/min, N·m, MPa); measurement y = (N, M, p_i, p_o, q) in
(r/min, N·m, MPa, MPa, L/min). A parameter change θ = (Δγ [rad], Δp_o [MPa], Δz, ΔS) is
the vector :data:`THETA_FIELDS`; the normal state has θ = 0.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from pumpdiag_cli.units import M3S_TO_LMIN, MM_TO_M, MPA_TO_PA, RPM_TO_REV_PER_S

if TYPE_CHECKING:
    from pumpdiag_cli.config import PumpConfig

#: The components of θ, in order.
THETA_FIELDS: tuple[str, ...] = ("d_gamma_rad", "d_outlet_pressure_mpa", "d_plungers", "d_stroke")
N_STATE = 3
N_MEAS = 5


def stroke(pump: PumpConfig) -> float:
    """Plunger stroke S = 2 R tan γ in metres (Eq. 14)."""
    return 2.0 * pump.distribution_radius_mm * MM_TO_M * math.tan(math.radians(pump.swash_angle_deg))


def mean_torque(pump: PumpConfig) -> float:
    """Mean shaft torque M = π d² (p_o − p_i) R tan γ / (2α η_hm), α = 2π/z, in N·m (Eq. 19
    divided by the hydro-mechanical efficiency; η_hm = 1 is the paper)."""
    d = pump.plunger_diameter_mm * MM_TO_M
    r = pump.distribution_radius_mm * MM_TO_M
    dp = (pump.outlet_pressure_mpa - pump.inlet_pressure_mpa) * MPA_TO_PA
    alpha = 2.0 * math.pi / pump.plungers
    torque = math.pi * d**2 * dp * r * math.tan(math.radians(pump.swash_angle_deg)) / (2.0 * alpha)
    return torque / pump.hydromechanical_efficiency


def operating_state(pump: PumpConfig) -> np.ndarray:
    """The true state at the operating point: (N, M from Eq. 19, p_i), shape (3,)."""
    return np.array([pump.speed_rpm, mean_torque(pump), pump.inlet_pressure_mpa])


class MeasurementModel(NamedTuple):
    """The constants of g for a batch of parameter changes; arrays of θ's leading shape.

    Eq. 21 is q = flow_gain · N and p_o = pressure_gain · M + p_i + Δp_o, so these three
    numbers per state model are all that g needs (evaluated once, not once per step).
    """

    flow_gain: np.ndarray      # L/min per r/min
    pressure_gain: np.ndarray  # MPa per N·m
    pressure_offset: np.ndarray  # Δp_o, MPa


def measurement_model(theta: np.ndarray, pump: PumpConfig) -> MeasurementModel:
    """The constants of Eq. 21 for parameter changes ``theta`` of shape (..., 4).

    The flow gain is η_v × the geometric one and the pressure gain η_hm × the geometric one
    (M = geometric torque / η_hm, so p_o from M uses η_hm the same way); both efficiencies
    are 1 in the paper. A fault's θ changes the geometry, so it acts on the losses' pump.
    """
    theta = np.asarray(theta, dtype=float)
    d = pump.plunger_diameter_mm * MM_TO_M
    r = pump.distribution_radius_mm * MM_TO_M
    tan_g = np.tan(math.radians(pump.swash_angle_deg) + theta[..., 0])
    z = pump.plungers + theta[..., 2]
    flow = math.pi * d**2 * z * RPM_TO_REV_PER_S * 2.0 * r * (tan_g + theta[..., 3]) / 4.0 * M3S_TO_LMIN
    alpha_z = 2.0 * math.pi / z
    pressure = 2.0 * alpha_z / (math.pi * d**2 * r * tan_g) / MPA_TO_PA
    if pump.volumetric_efficiency != 1.0:   # × 1.0 is exact, but keep the paper's path untouched
        flow = flow * pump.volumetric_efficiency
    if pump.hydromechanical_efficiency != 1.0:
        pressure = pressure * pump.hydromechanical_efficiency
    return MeasurementModel(flow, pressure, theta[..., 1])


def measure_components(n, m, p_i, model: MeasurementModel):
    """g for state components of any (broadcasting) shape: returns (N, M, p_i, p_o, q)."""
    p_o = model.pressure_gain * m + p_i + model.pressure_offset
    q = model.flow_gain * n
    return n, m, p_i, p_o, q


def affine_form(model: MeasurementModel) -> tuple[np.ndarray, np.ndarray]:
    """H (..., 5, 3) and b (..., 5) with g(x) = H x + b.

    For a fixed θ, Eq. 21 is affine in the state (q ∝ N, p_o affine in M and p_i), so an
    unscented filter's covariances do not depend on the data: :mod:`fastbank` uses this to
    share them across seeds. A test checks g against H x + b.
    """
    shape = np.shape(model.flow_gain)
    H = np.zeros((*shape, 5, 3))
    H[..., 0, 0] = H[..., 1, 1] = H[..., 2, 2] = 1.0
    H[..., 3, 1] = model.pressure_gain
    H[..., 3, 2] = 1.0
    H[..., 4, 0] = model.flow_gain
    b = np.zeros((*shape, 5))
    b[..., 3] = model.pressure_offset
    return H, b


def measure(x: np.ndarray, theta: np.ndarray, pump: PumpConfig) -> np.ndarray:
    """The measurement model y = g(x, θ) of Eq. 21 (with the M the print dropped restored).

    q   = η_v π d² (z + Δz) N · 2R (tan(γ + Δγ) + ΔS) / 4
    p_o = η_hm 2 α' M / (π d² R tan(γ + Δγ)) + p_i + Δp_o,   α' = 2π / (z + Δz)

    ``x`` has shape (..., 3) and ``theta`` (..., 4); they broadcast. Returns (..., 5).
    """
    x = np.asarray(x, dtype=float)
    parts = measure_components(x[..., 0], x[..., 1], x[..., 2], measurement_model(theta, pump))
    shape = np.broadcast_shapes(*(np.shape(p) for p in parts))
    return np.stack([np.broadcast_to(p, shape) for p in parts], axis=-1)


def effective_gains(pump: PumpConfig) -> tuple[float, float]:
    """(q/N in L/min per r/min, (p_o − p_i)/M in MPa per N·m) of the healthy pump: the two
    numbers healthy data at one operating point identify (SPEC §10)."""
    model = measurement_model(np.zeros(len(THETA_FIELDS)), pump)
    return float(model.flow_gain), float(model.pressure_gain)


def nominal_measurement(pump: PumpConfig) -> np.ndarray:
    """y at the operating point with no fault, shape (5,); the scale of relative noise."""
    return measure(operating_state(pump), np.zeros(len(THETA_FIELDS)), pump)
