"""Recursive least squares with forgetting for mass and road grade.

After Vahidi, Stefanopoulou and Peng (2005), "Recursive least squares with forgetting for online
estimation of vehicle mass and road grade", Vehicle System Dynamics 43(1) 31-55: eq. 5 written as

    y = m (x_w + g sin(theta)),   y = F_w - C v^2 - F_fric,   x_w = a_x + (A + B v) / m_ref

with the mass (constant, slow forgetting) and the grade (time-varying, faster forgetting) each
forgotten at its own rate (Vahidi's "multiple forgetting").  In the ``"estimate"`` form the parameters are ``theta = [m, m g sin(theta)]`` with regressor
``[x_w, 1]``, and vector forgetting ``P <- L^-1/2 (P - K phi' P) L^-1/2``, ``L = diag(lambda_m,
lambda_grade)``: linear, so no feedback between the two scalar loops.  ``grade="observer"`` replaces the grade RLS by the observation
``g sin(theta) = a_meas - a_x`` (accelerometer minus wheel-speed derivative, both low-passed), which
leaves one scalar RLS for the mass.  Updates run only on gated samples.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pandas as pd

from calib.vehicle import STANDARD_GRAVITY
from pipelines.estimation.base import EstimationError, MassEstimator, gated_arrays


def scalar_rls_step(
    estimate: float, covariance: float, regressor: float, measurement: float, forgetting: float
) -> tuple[float, float]:
    """One RLS update with exponential forgetting for ``measurement = estimate * regressor``.

    ``K = P phi / (lambda + phi^2 P)``, ``theta += K (y - phi theta)``, ``P = (1 - K phi) P / lambda``
    (Vahidi et al. 2005, eq. 9-11 in scalar form).
    """
    gain = covariance * regressor / (forgetting + regressor * regressor * covariance)
    estimate = estimate + gain * (measurement - regressor * estimate)
    covariance = (1.0 - gain * regressor) * covariance / forgetting
    return estimate, covariance


class RLSEstimator(MassEstimator):
    """Mass (and grade) by recursive least squares with forgetting.

    Args:
        grade: ``"estimate"``: grade by its own RLS (Vahidi's multiple forgetting);
            ``"observer"``: grade observed from accelerometer minus wheel-speed acceleration.
        mass_forgetting: forgetting factor of the mass RLS per gated sample [1].
        grade_forgetting: forgetting factor of the grade RLS per gated sample [1].
        initial_mass_kg: starting estimate [kg] (None: the first window's least squares).
        initial_information_s: prior weight of the starting estimate, as seconds of data [s].
        independent_samples_per_s: independent samples per second after filtering [1/s], for the std.
        grade_memory_m: in the ``"estimate"`` form, the road [m] over which the grade is taken as
            the same: a gated window that starts more than this far from the previous gated sample
            starts with the grade forgotten (its covariance back to the prior, its correlation with
            the mass dropped; the mass information is kept).  The updates run only on gated samples,
            so the grade forgetting counts gated samples, not the road between windows: without the
            reset the grade of one drive (or of a window minutes earlier) is carried onto another
            road, and with the two regressors nearly collinear in a constant-acceleration window the
            mismatch goes into the mass (-57 % on the samples' chained 300 kg drives).  Windows of
            one launch, a shift apart (10-20 m), keep their common grade, which is what separates it
            from the mass.  ``inf`` never forgets.  Needs ``speed_mps`` in the regression; without
            it, an ungated gap longer than ``grade_memory_m`` / 10 m/s counts as another road.
    """

    def __init__(
        self,
        grade: Literal["estimate", "observer"] = "observer",
        mass_forgetting: float = 0.9995,
        grade_forgetting: float = 0.999,
        initial_mass_kg: float | None = None,
        initial_information_s: float = 0.01,
        independent_samples_per_s: float = 4.0,
        grade_memory_m: float = 50.0,
    ) -> None:
        if grade not in ("estimate", "observer"):
            raise ValueError(f"grade must be 'estimate' or 'observer', got {grade!r}")
        self.grade = grade
        self.mass_forgetting = mass_forgetting
        self.grade_forgetting = grade_forgetting
        self.initial_mass_kg = initial_mass_kg
        self.initial_information_s = initial_information_s
        self.independent_samples_per_s = independent_samples_per_s
        self.grade_memory_m = grade_memory_m

    @property
    def name(self) -> str:  # type: ignore[override]
        return "rls_observer" if self.grade == "observer" else "rls"

    def fit(self, regression: pd.DataFrame) -> RLSEstimator:
        column = "regressor_mps2" if self.grade == "observer" else "wheel_regressor_mps2"
        mask, y, x = gated_arrays(regression, column)
        rows = np.flatnonzero(mask)
        time_s = regression.index.to_numpy(dtype=float)
        dt = float(np.median(np.diff(time_s))) if time_s.size > 1 else 0.01
        first = rows[: max(3, round(1.0 / dt))]
        mass = self.initial_mass_kg
        if mass is None:
            mass = float(np.dot(x[first], y[first]) / np.dot(x[first], x[first]))
        # P is the normalised covariance (1 / information); prior information = that of
        # `initial_information_s` seconds of typical regressor
        typical = float(np.mean(x[first] ** 2))
        if typical <= 0:
            raise EstimationError("degenerate regressor: no acceleration in the gated samples")
        covariance = 1.0 / (typical * self.initial_information_s / dt)
        residual_power, residual_weight = 0.0, 0.0
        trace = np.full(len(regression), np.nan)
        grade_trace = np.full(len(regression), np.nan)
        std_trace = np.full(len(regression), np.nan)
        inflation = 1.0 / (dt * self.independent_samples_per_s)
        # theta = [m, m g sin(grade)] [kg, N], phi = [x_w, 1]; P normalised (1 / information)
        theta = np.array([mass, 0.0])
        grade_prior = covariance * typical * 1e4
        p_matrix = np.diag([covariance, grade_prior])
        scale = 1.0 / np.sqrt([self.mass_forgetting, self.grade_forgetting])
        if "speed_mps" in regression.columns:  # distance along the road [m], every sample (gated or not)
            speed = np.nan_to_num(np.abs(regression["speed_mps"].to_numpy(dtype=float)))
            distance = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(time_s))])
        else:
            distance = 10.0 * time_s
        previous = None
        for i in rows:
            if self.grade != "observer" and previous is not None \
                    and distance[i] - distance[previous] > self.grade_memory_m:
                # another stretch of road: the grade is unknown again, the mass information is kept
                p_matrix[0, 1] = p_matrix[1, 0] = 0.0
                p_matrix[1, 1] = grade_prior
            previous = i
            if self.grade == "observer":
                error = y[i] - x[i] * mass
                mass, covariance = scalar_rls_step(mass, covariance, x[i], y[i], self.mass_forgetting)
                variance = covariance
            else:
                phi = np.array([x[i], 1.0])
                error = y[i] - phi @ theta
                gain = p_matrix @ phi / (1.0 + phi @ p_matrix @ phi)
                theta = theta + gain * error
                # vector forgetting: P = L^-1/2 (P - K phi' P) L^-1/2, L = diag(lambda_m, lambda_grade)
                p_matrix = (p_matrix - np.outer(gain, phi @ p_matrix)) * np.outer(scale, scale)
                mass = float(theta[0])
                variance = float(p_matrix[0, 0])
                grade_trace[i] = float(np.clip(theta[1] / (mass * STANDARD_GRAVITY), -0.3, 0.3)) if mass > 0 else 0.0
            residual_power = self.mass_forgetting * residual_power + error * error
            residual_weight = self.mass_forgetting * residual_weight + 1.0
            trace[i] = mass
            std_trace[i] = np.sqrt(variance * residual_power / residual_weight * inflation)
        if self.grade == "observer":
            observed = regression["regressor_mps2"] - regression["wheel_regressor_mps2"]
            grade_trace = np.where(mask, np.arcsin(np.clip(observed / STANDARD_GRAVITY, -1, 1)), np.nan)
        else:
            grade_trace = np.arcsin(grade_trace)
        self.trace_ = pd.Series(trace, index=regression.index, name=self.name).ffill()
        self.std_trace_ = pd.Series(std_trace, index=regression.index).ffill()
        self.grade_rad_ = pd.Series(grade_trace, index=regression.index, name="grade_rad")
        self.mass_kg_ = float(mass)
        self.mass_std_kg_ = float(std_trace[rows[-1]])
        self.n_samples_ = int(rows.size)
        return self
