"""Delay of the engine-torque signal behind the accelerations: estimate it by best fit of eq. 5.

An ECU's torque estimate and the ESP's acceleration reach the logger with different delays.  A
torque that arrives ``L`` late makes eq. 5's two sides disagree wherever the torque changes; moving
the torque earlier by the right ``L`` minimises the residual of the least-squares fit ``y = m x``
over the gated samples.  The candidates are scanned on a grid and refined by a parabola through
the best three.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from calib.results import FrictionCalibration, InertiaCalibration
from calib.vehicle import VehicleDataSheet
from pipelines.estimation.model import ModelOptions, build_regression


def fit_residual(regression: pd.DataFrame, gated: np.ndarray) -> float:
    """Relative residual power ``sum(r^2) / sum(y^2)`` [1] of ``y = m x`` through the origin."""
    y = regression["force_N"].to_numpy(dtype=float)
    x = regression["regressor_mps2"].to_numpy(dtype=float)
    mask = gated & np.isfinite(y) & np.isfinite(x)
    if mask.sum() < 3:
        return float("nan")
    y, x = y[mask], x[mask]
    mass = np.dot(x, y) / np.dot(x, x)
    residual = y - mass * x
    return float(np.dot(residual, residual) / np.dot(y, y))


def estimate_torque_lag(
    df: pd.DataFrame,
    sheet: VehicleDataSheet,
    friction: FrictionCalibration,
    inertia: InertiaCalibration,
    gated: np.ndarray,
    options: ModelOptions | None = None,
    max_lag_s: float = 0.3,
    step_s: float = 0.02,
) -> tuple[float, np.ndarray, np.ndarray]:
    """The torque delay [s] that best fits eq. 5 over ``gated`` samples, with the scan.

    Returns:
        (lag_s, candidates_s, relative residuals): lag in [-max_lag_s, max_lag_s] [s], positive =
        torque arrives late.
    """
    options = options or ModelOptions()
    candidates = np.round(np.arange(-max_lag_s, max_lag_s + step_s / 2, step_s), 6)
    residuals = np.array(
        [
            fit_residual(
                build_regression(df, sheet, friction, inertia, _with_lag(options, float(lag))), gated
            )
            for lag in candidates
        ]
    )
    if not np.isfinite(residuals).any():
        return 0.0, candidates, residuals
    best = int(np.nanargmin(residuals))
    lag = float(candidates[best])
    if 0 < best < candidates.size - 1 and np.all(np.isfinite(residuals[best - 1 : best + 2])):
        left, centre, right = residuals[best - 1 : best + 2]
        curvature = left - 2 * centre + right
        if curvature > 0:
            lag += 0.5 * step_s * (left - right) / curvature
    return lag, candidates, residuals


def _with_lag(options: ModelOptions, lag_s: float) -> ModelOptions:
    from dataclasses import replace

    return replace(options, torque_lag_s=lag_s)
