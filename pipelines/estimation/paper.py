"""The paper's estimator: eq. 5 solved for m over each gated window, windows combined.

For window ``w`` with samples ``i``: least squares through the origin on ``y_i = m x_i`` (eq. 5 in
the form of ``model.build_regression``), ``m_w = sum(x y) / sum(x^2)``, with variance
``s_w^2 / sum(x^2) * n_w / n_eff,w`` where ``s_w^2`` is the residual variance and ``n_eff`` the
number of independent samples the low-pass filter leaves (``2 f_c`` per second).  The log's
estimate combines the windows weighted by their information ``1 / var(m_w)``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipelines.estimation.base import EstimationError, MassEstimator, gated_arrays


def window_least_squares(y: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """(m, sum(x^2)) of the fit ``y = m x`` through the origin; m [kg] for y [N], x [m/s^2]."""
    information = float(np.dot(x, x))
    if information <= 0:
        raise EstimationError("degenerate window: the regressor is zero")
    return float(np.dot(x, y)) / information, information


def combine_estimates(values: np.ndarray, variances: np.ndarray) -> tuple[float, float]:
    """Inverse-variance weighted mean and its standard deviation (same unit as ``values``)."""
    weights = 1.0 / np.asarray(variances, dtype=float)
    mean = float(np.sum(weights * values) / np.sum(weights))
    return mean, float(np.sqrt(1.0 / np.sum(weights)))


class PaperEstimator(MassEstimator):
    """Per-window least squares on eq. 5, windows combined by information (paper section 3).

    Args:
        independent_samples_per_s: independent samples per second of filtered data [1/s]
            (2 x the low-pass cutoff); sets the variance inflation for correlated samples.
        min_variance_fraction: floor on a window's relative variance [1], so one very clean
            short window cannot outweigh all others.
    """

    name = "paper"

    def __init__(self, independent_samples_per_s: float = 4.0, min_variance_fraction: float = 1e-6) -> None:
        self.independent_samples_per_s = independent_samples_per_s
        self.min_variance_fraction = min_variance_fraction

    def fit(self, regression: pd.DataFrame) -> PaperEstimator:
        mask, y, x = gated_arrays(regression)
        window = regression["window"].to_numpy(dtype=int) if "window" in regression else np.where(mask, 0, -1)
        time_s = regression.index.to_numpy(dtype=float)
        dt = float(np.median(np.diff(time_s))) if time_s.size > 1 else 0.01
        masses, variances, spans = [], [], []
        trace = np.full(len(regression), np.nan)
        done_weight = 0.0
        done_sum = 0.0
        for w in np.unique(window[mask]):
            rows = np.flatnonzero(mask & (window == w))
            if rows.size < 3:
                continue
            yw, xw = y[rows], x[rows]
            m_w, information = window_least_squares(yw, xw)
            residual = yw - m_w * xw
            n = rows.size
            n_eff = max(2.0, n * dt * self.independent_samples_per_s)
            s2 = float(np.dot(residual, residual)) / max(n - 1, 1)
            variance = max(s2 / information * n / n_eff, (self.min_variance_fraction * m_w) ** 2)
            # running estimate inside the window: its partial LS combined with the finished windows
            cum_xy = np.cumsum(xw * yw)
            cum_xx = np.cumsum(xw * xw)
            with np.errstate(divide="ignore", invalid="ignore"):
                partial = cum_xy / cum_xx
                partial_var = np.maximum(variance * information / cum_xx, 1e-300)
                trace[rows] = (done_sum + partial / partial_var) / (done_weight + 1.0 / partial_var)
            done_sum += m_w / variance
            done_weight += 1.0 / variance
            masses.append(m_w)
            variances.append(variance)
            spans.append((float(time_s[rows[0]]), float(time_s[rows[-1]])))
        if not masses:
            raise EstimationError("no gated window with enough samples")
        self.window_mass_kg_ = np.asarray(masses)
        self.window_std_kg_ = np.sqrt(np.asarray(variances))
        self.window_span_s_ = tuple(spans)
        self.mass_kg_, self.mass_std_kg_ = combine_estimates(self.window_mass_kg_, np.asarray(variances))
        self.trace_ = pd.Series(trace, index=regression.index, name=self.name).ffill()
        self.n_samples_ = int(mask.sum())
        return self
