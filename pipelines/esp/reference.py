"""Reference yaw rate of the ESP: the 2-DOF bicycle model with a characteristic speed (paper sec. 4)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from calib.vehicle import STANDARD_GRAVITY


@njit(cache=True)
def reference_yaw_rate_scalar(speed: float, road_wheel_angle: float, wheelbase: float,
                              characteristic_speed: float, road_friction: float, bound_factor: float) -> float:
    """Scalar form of :func:`reference_yaw_rate` for the numba loops [rad/s]."""
    linear = speed * road_wheel_angle / (wheelbase * (1.0 + (speed / characteristic_speed) ** 2))
    limit = bound_factor * road_friction * 9.80665 / max(speed, 1.0)
    return min(max(linear, -limit), limit)


def reference_yaw_rate(speed_mps: np.ndarray | float, road_wheel_angle_rad: np.ndarray | float,
                       wheelbase_m: float, characteristic_speed_mps: float, road_friction: float = 0.9,
                       bound_factor: float = 0.85) -> np.ndarray:
    """Bicycle-model reference ``r_ref = v delta / (L (1 + (v / v_ch)^2))`` [rad/s] (paper sec. 4).

    Bounded by the friction limit ``|r| <= bound_factor mu g / v`` (steady cornering cannot exceed
    a_y = mu g; 0.85 leaves margin for the sideslip build-up).  speed [m/s], road-wheel angle
    [rad], wheelbase [m], characteristic speed [m/s] (inf: neutral steer), mu [1].
    """
    speed = np.asarray(speed_mps, dtype=float)
    delta = np.asarray(road_wheel_angle_rad, dtype=float)
    ratio = 0.0 if math.isinf(characteristic_speed_mps) else (speed / characteristic_speed_mps) ** 2
    linear = speed * delta / (wheelbase_m * (1.0 + ratio))
    limit = bound_factor * road_friction * STANDARD_GRAVITY / np.maximum(speed, 1.0)
    return np.clip(linear, -limit, limit)


def steady_state_yaw_rate_gain(speed_mps: np.ndarray | float, wheelbase_m: float,
                               understeer_gradient_rad_per_mps2: float) -> np.ndarray:
    """Linear bicycle model steady-state gain r / delta = v / (L + K v^2) [1/s] (Gillespie 1992, ch. 6)."""
    speed = np.asarray(speed_mps, dtype=float)
    return speed / (wheelbase_m + understeer_gradient_rad_per_mps2 * speed**2)
