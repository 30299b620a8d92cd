"""The figures an engineer checks after a calibration (matplotlib ``Figure`` objects, no files).

- :func:`resistance_figure`: the paper's Fig. 2, rolling and aerodynamic resistance against speed,
  with the friction loss per gear (eq. 6 minus road load) added;
- :func:`coastdown_figure`: the coast-down data (m_eff * deceleration per interval) and the fit;
- :func:`inertia_figure`: the eq. 7 regression of T_I / r_eff on a_x per gear, with residuals;
- :func:`lag_figure`: the cross-correlation that gave the torque lag.

The CLI saves them; tests can inspect them.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from calib.friction import FrictionResult
from calib.inertia import InertiaResult, LagEstimate
from calib.results import FrictionCalibration

KMH = 3.6  # [km/h per m/s], for axes only


def resistance_figure(calibration: FrictionCalibration, mass_kg: float | None = None,
                      max_speed_mps: float = 140.0 / KMH) -> Figure:
    """Fig. 2 of the paper: R_rolling (A + B v) m/m_ref and R_aero C v^2 [N] against speed, plus
    the friction loss per gear [N] with its standard error."""
    road = calibration.road_load
    mass = road.reference_mass_kg if mass_kg is None else mass_kg
    speed = np.linspace(0.0, max_speed_mps, 200)
    figure = Figure(figsize=(7.5, 4.8))
    axes = figure.add_subplot()
    axes.plot(speed * KMH, road.rolling_force(speed, mass), label="rolling resistance (A + B v)", color="tab:blue")
    axes.plot(speed * KMH, road.aero_force(speed), label="aerodynamic drag (C v²)", color="tab:orange")
    axes.plot(speed * KMH, road.force(speed, mass), label="road load total", color="0.3", linestyle="--")
    colours = iter(["tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"])
    for gear in calibration.gears:
        colour = next(colours, "k")
        v = np.asarray(gear.speed_mps)
        axes.errorbar(v * KMH, gear.force_N, yerr=gear.std_N, marker="o", color=colour, capsize=3,
                      label=f"friction loss gear {gear.gear}")
    axes.set_xlabel("vehicle speed [km/h]")
    axes.set_ylabel("force [N]")
    axes.set_title(f"Resistive forces at {mass:.0f} kg (cf. Fig. 2 of the paper)")
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=8, ncol=2)
    axes.set_xlim(0.0, max_speed_mps * KMH)
    axes.set_ylim(bottom=0.0)
    return figure


def coastdown_figure(result: FrictionResult) -> Figure:
    """Coast-down data per interval (at the reference mass, run offsets removed) and the fitted curve."""
    fit = result.coastdown.fit
    figure = Figure(figsize=(7.5, 4.8))
    axes = figure.add_subplot()
    axes.scatter(fit.speed_mps * KMH, fit.force_N, s=6, alpha=0.5, color="tab:blue", label="m_eff · (−dv/dt), intervals")
    speed = np.linspace(max(np.min(fit.speed_mps), 0.1), np.max(fit.speed_mps), 200)
    force, std = fit.force(speed), fit.force_std(speed)
    a, b, c = fit.coefficients
    axes.plot(speed * KMH, force, color="k", label=f"fit A={a:.1f} N, B={b:.3f} N/(m/s), C={c:.4f} N/(m/s)²")
    axes.fill_between(speed * KMH, force - 2 * std, force + 2 * std, color="k", alpha=0.15, label="±2 std")
    for entry in result.coastdown.per_direction:
        axes.plot(speed * KMH, entry.force(speed), linestyle=":", label=f"direction {entry.direction:+d}")
    axes.set_xlabel("vehicle speed [km/h]")
    axes.set_ylabel("road load [N]")
    axes.set_title(f"Coast-down fit (SAE J2263), {fit.n_segments} segments, {fit.duration_s:.0f} s")
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=8)
    return figure


def inertia_figure(result: InertiaResult) -> Figure:
    """Eq. 7 regression per gear: T_I / r_eff against a_x (windows), fit line, residuals below."""
    regressions = result.regressions
    figure = Figure(figsize=(4.0 * max(len(regressions), 1), 6.0))
    grid = figure.add_gridspec(2, max(len(regressions), 1), height_ratios=(3, 1))
    for column, regression in enumerate(regressions):
        top = figure.add_subplot(grid[0, column])
        bottom = figure.add_subplot(grid[1, column], sharex=top)
        x, y = regression.acceleration_mps2, regression.inertia_force_N
        line = np.linspace(0.0, max(float(np.max(x)) * 1.1, 0.1), 50)
        fitted = regression.equivalent_mass_kg * line + regression.intercept_N
        top.scatter(x, y, color="tab:blue", zorder=3, label="windows")
        top.plot(line, fitted, color="k",
                 label=f"m_eq = {regression.equivalent_mass_kg:.0f} ± {regression.std_kg:.0f} kg")
        top.set_title(f"gear {regression.gear}: R² = {regression.r_squared:.4f}, n = {regression.n_windows}")
        top.set_ylabel("T_I / r_eff [N]")
        top.grid(True, alpha=0.3)
        top.legend(fontsize=8)
        bottom.axhline(0.0, color="0.5", linewidth=0.8)
        bottom.scatter(x, y - (regression.equivalent_mass_kg * x + regression.intercept_N), color="tab:red", s=12)
        bottom.set_xlabel("a_x [m/s²]")
        bottom.set_ylabel("residual [N]")
        bottom.grid(True, alpha=0.3)
    figure.suptitle(f"Equivalent inertia (eq. 7), torque lag {result.lag.lag_s * 1000:+.0f} ms compensated")
    figure.tight_layout()
    return figure


def lag_figure(lag: LagEstimate) -> Figure:
    """Normalised cross-correlation of d(drive force)/dt and d(a_x)/dt against the candidate lag."""
    figure = Figure(figsize=(6.0, 3.5))
    axes = figure.add_subplot()
    axes.plot(lag.lags_s * 1000, lag.correlations, marker=".")
    axes.axvline(lag.lag_s * 1000, color="k", linestyle="--", label=f"lag {lag.lag_s * 1000:+.0f} ms")
    axes.set_xlabel("torque lag [ms] (positive: torque arrives later)")
    axes.set_ylabel("correlation [1]")
    axes.grid(True, alpha=0.3)
    axes.legend()
    figure.tight_layout()
    return figure
