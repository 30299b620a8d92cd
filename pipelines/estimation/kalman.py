"""Kalman filter and Rauch-Tung-Striebel smoother on the mass (filterpy).

State ``x = [m]`` [kg], a random walk (``F = 1``, ``Q = q^2 dt``); measurement eq. 5 per gated
sample, ``z = y = H x + v`` with ``H = [x_i]`` (the eq. 5 regressor, accelerometer + rolling per
kg) and ``R = s^2 f_s / n_eff`` (``s^2`` the force residual variance, inflated because the filtered
samples are correlated).  Forward pass = the online estimate; ``KalmanFilter.rts_smoother`` gives
the offline (replay) estimate.  Ungated stretches are predictions only, merged into one step
(a random walk's ``n`` steps of ``Q`` equal one of ``n Q``), so the loop runs over gated samples.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from filterpy.kalman import KalmanFilter

from pipelines.estimation.base import MassEstimator, gated_arrays


class KalmanEstimator(MassEstimator):
    """Mass by Kalman filtering over the run, RTS-smoothed.

    Args:
        prior_mass_kg: initial state [kg] (None: the first gated second's least squares).
        prior_std_kg: initial standard deviation [kg].
        mass_drift_kg_per_sqrt_s: random-walk intensity q [kg/sqrt(s)] (0 = constant mass).
        measurement_std_N: force noise s [N] (None: from the residual of a batch fit).
        independent_samples_per_s: independent samples per second after filtering [1/s].
        smooth: report the RTS-smoothed estimate (True) or the forward filter's last value.
    """

    name = "kalman"

    def __init__(
        self,
        prior_mass_kg: float | None = None,
        prior_std_kg: float = 1000.0,
        mass_drift_kg_per_sqrt_s: float = 0.5,
        measurement_std_N: float | None = None,
        independent_samples_per_s: float = 4.0,
        smooth: bool = True,
    ) -> None:
        self.prior_mass_kg = prior_mass_kg
        self.prior_std_kg = prior_std_kg
        self.mass_drift_kg_per_sqrt_s = mass_drift_kg_per_sqrt_s
        self.measurement_std_N = measurement_std_N
        self.independent_samples_per_s = independent_samples_per_s
        self.smooth = smooth

    def fit(self, regression: pd.DataFrame) -> KalmanEstimator:
        mask, y, x = gated_arrays(regression)
        rows = np.flatnonzero(mask)
        time_s = regression.index.to_numpy(dtype=float)
        dt = float(np.median(np.diff(time_s))) if time_s.size > 1 else 0.01
        batch = float(np.dot(x[rows], y[rows]) / np.dot(x[rows], x[rows]))
        if self.measurement_std_N is None:
            residual = y[rows] - batch * x[rows]
            noise_var = float(np.dot(residual, residual)) / max(rows.size - 1, 1)
        else:
            noise_var = self.measurement_std_N**2
        noise_var = max(noise_var, 1e-6)
        first = rows[: max(3, round(1.0 / dt))]
        prior = self.prior_mass_kg
        if prior is None:
            prior = float(np.dot(x[first], y[first]) / np.dot(x[first], x[first]))

        kf = KalmanFilter(dim_x=1, dim_z=1)
        kf.x = np.array([[prior]])  # x0 [kg]
        kf.P = np.array([[self.prior_std_kg**2]])  # P0 [kg^2]
        kf.F = np.array([[1.0]])  # random walk
        kf.R = np.array([[noise_var / (dt * self.independent_samples_per_s)]])  # R [N^2], inflated
        q_per_step = self.mass_drift_kg_per_sqrt_s**2 * dt  # Q [kg^2] per sample
        gaps = np.diff(np.concatenate(([rows[0] - 1], rows)))  # samples since the previous update
        means = np.empty((rows.size, 1, 1))
        covariances = np.empty((rows.size, 1, 1))
        process = np.empty((rows.size, 1, 1))
        for k, i in enumerate(rows):
            kf.Q = np.array([[q_per_step * gaps[k]]])  # n random-walk steps in one
            kf.predict()  # x = F x ; P = F P F' + Q
            kf.update(np.array([[y[i]]]), H=np.array([[x[i]]]))  # K = P H'(H P H' + R)^-1 ...
            means[k] = kf.x
            covariances[k] = kf.P
            process[k] = kf.Q
        # the smoother's Q for step k is the one between k and k+1
        smoother_q = np.concatenate((process[1:], process[-1:]), axis=0)
        fs = np.ones((rows.size, 1, 1))
        smoothed, smoothed_cov, _, _ = kf.rts_smoother(means, covariances, fs, smoother_q)

        filtered = np.full(len(regression), np.nan)
        filtered_std = np.full(len(regression), np.nan)
        smooth_trace = np.full(len(regression), np.nan)
        smooth_std = np.full(len(regression), np.nan)
        filtered[rows] = means[:, 0, 0]
        filtered_std[rows] = np.sqrt(covariances[:, 0, 0])
        smooth_trace[rows] = smoothed[:, 0, 0]
        smooth_std[rows] = np.sqrt(smoothed_cov[:, 0, 0])
        index = regression.index
        self.trace_ = pd.Series(filtered, index=index, name=self.name).ffill()
        self.std_trace_ = pd.Series(filtered_std, index=index).ffill()
        self.smoothed_trace_ = pd.Series(smooth_trace, index=index, name=f"{self.name}_smoothed").ffill()
        self.smoothed_std_trace_ = pd.Series(smooth_std, index=index).ffill()
        self.measurement_std_N_ = float(np.sqrt(noise_var))
        if self.smooth:
            # the offline estimate: information-weighted mean of the smoothed states over the run
            weights = 1.0 / smoothed_cov[:, 0, 0]
            self.mass_kg_ = float(np.sum(weights * smoothed[:, 0, 0]) / np.sum(weights))
            self.mass_std_kg_ = float(np.sqrt(smoothed_cov[-1, 0, 0]))
        else:
            self.mass_kg_ = float(means[-1, 0, 0])
            self.mass_std_kg_ = float(np.sqrt(covariances[-1, 0, 0]))
        self.n_samples_ = int(rows.size)
        return self
