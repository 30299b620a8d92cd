"""Road load from coast-downs (SAE J2263 / J1263) and powertrain friction loss per gear (eq. 6).

Coast-down (neutral, only wheels and axles turn):
    m_eff dv/dt = -(A + B v + C v^2) - m g sin(grade)            (SAE J2263 eq. for F_RL)
integrated over short intervals [t0, t1] so that no noisy derivative enters the fit:
    -m_eff (v(t1) - v(t0)) / T = A + B mean(v) + C mean(v^2) + m g mean(sin(grade)),
linear least squares in (A, B, C).  ``m_eff = m + m_rot``; the data sheet has no inertias, so the
rotating mass of the free wheels and axles in neutral is the parameter ``rotating_mass_factor``
(m_rot = factor * m, 1.5 % by default: four wheels of about 1.1 kg m^2 at r_eff = 0.36 m in an
1800 kg vehicle).  Fitting each direction of the road separately and averaging the coefficients
cancels the grade (it changes sign) and, to first order, the wind (SAE J2263 sec. 9).

A and B are the mass-proportional rolling part, C the aerodynamic part (C = 0.5 rho c_d A of the
data sheet within a factor); when the coast-downs ran at different masses, the fit regresses
on (m/m_ref, v m/m_ref, v^2), so that mass does not leak into C.

Cruise, eq. 6 of the paper:  R_total = T_Eout R_TC i_TM i_FD / r_eff, with T_Eout = T_Ein at
steady engine speed (eq. 1 with dw_E/dt = 0), R_TC = 1 when the lock-up clutch is closed and
R_TC(SR) from the data sheet when it is open; the friction loss per gear is
    F_fric(gear, v) = R_total - F_RL(v, m) - m dv/dt - m g sin(grade)
where the last two terms are the small residual acceleration and the grade (from opposite
directions, or from the accelerometer minus the wheel-speed derivative when one direction only).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from calib import physics
from calib.conditioning import time_shift
from calib.engine import TRANSIENT_GAIN_MIN_LOGS, TRANSIENT_GAIN_MIN_TOTAL_S, fit_transient_torque_gain
from calib.errors import CalibrationError
from calib.loss_model import CoverageCell, LossPoint, complete_gears, coverage, fit_loss_model, suggestions
from calib.results import FrictionCalibration, GearFriction, RoadLoad, SourceFile
from calib.segments import (
    MANOEUVRE_HELP,
    Segment,
    SegmentCriteria,
    lockup_state,
    sample_interval,
    smooth_derivative,
    wheel_speed,
)
from calib.vehicle import AIR_DENSITY, STANDARD_GRAVITY, VehicleDataSheet

DEFAULT_ROTATING_MASS_FACTOR = 0.015  # [1] m_rot / m in neutral, see the module docstring
ROTATING_MASS_FACTOR_STD = 0.005  # [1] its uncertainty (passenger cars: about 1-2.5 %)
ONE_WAY_HEAD_WIND_STD_MPS = 16.0 / 3.6 / np.sqrt(3.0)
"""Head-wind component of a run driven one way only [m/s], as a standard deviation: unknown within SAE
J1263's limit on the average wind (16 km/h), taken as uniform there.  Its drag change 2 C v w adds to
the uncertainty of a friction point without a run the other way (both ways, the wind cancels)."""


# --------------------------------------------------------------------------- coast-down data
@dataclass(frozen=True)
class CoastdownIntervals:
    """Integral-form coast-down data of one segment, one row per interval.

    Attributes:
        duration_s: interval lengths T [s].
        speed_change_mps: v(t1) - v(t0) [m/s].
        mean_speed_mps: mean(v) over the interval [m/s].
        mean_speed_sq_m2ps2: mean(v^2) over the interval [m^2/s^2].
        grade_acceleration_mps2: mean(a_accelerometer - dv/dt) = g sin(grade) + accelerometer bias
            [m/s^2] (NaN without an accelerometer).
        mass_kg: the vehicle's test mass [kg]. direction: +1 / -1 / 0. source: the log.
    """

    duration_s: np.ndarray
    speed_change_mps: np.ndarray
    mean_speed_mps: np.ndarray
    mean_speed_sq_m2ps2: np.ndarray
    grade_acceleration_mps2: np.ndarray
    mass_kg: float
    direction: int
    source: str
    start_s: float
    end_s: float


def coastdown_intervals(frame: pd.DataFrame, segment: Segment, sheet: VehicleDataSheet, mass_kg: float,
                        interval_s: float = 2.0, criteria: SegmentCriteria | None = None) -> CoastdownIntervals:
    """Cut a coast-down segment into intervals of ``interval_s`` [s] and integrate v and v^2 over each.

    Speed is the mean of the four wheel speeds (all roll freely in neutral) smoothed by a
    Savitzky-Golay filter; the grade estimate is the accelerometer's mean minus dv/dt.
    """
    criteria = criteria or SegmentCriteria()
    time = np.asarray(frame.index, dtype=float)
    dt = sample_interval(frame)
    speed, derivative = smooth_derivative(wheel_speed(frame, "all", sheet), dt, criteria.derivative_window_s)
    inside = np.flatnonzero((time >= segment.start_s) & (time <= segment.end_s))
    step = max(2, round(interval_s / dt))
    accelerometer = frame["longitudinal_acceleration"].to_numpy(dtype=float) \
        if "longitudinal_acceleration" in frame.columns else np.full(time.size, np.nan)
    rows = []
    for first in range(inside[0], inside[-1] - step + 1, step):
        part = slice(first, first + step + 1)
        v = speed[part]
        t = time[part]
        if not np.all(np.isfinite(v)):
            continue  # a gap inside the interval: drop it rather than integrate across it
        duration = t[-1] - t[0]
        grade = np.nanmean(accelerometer[part] - derivative[part]) if np.any(np.isfinite(accelerometer[part])) \
            else np.nan
        rows.append((duration, v[-1] - v[0], np.trapezoid(v, t) / duration, np.trapezoid(v * v, t) / duration, grade))
    if not rows:
        raise CalibrationError(f"{segment.source}: coast-down {segment.start_s:.1f}-{segment.end_s:.1f} s "
                               "has no gap-free interval")
    data = np.asarray(rows, dtype=float)
    return CoastdownIntervals(data[:, 0], data[:, 1], data[:, 2], data[:, 3], data[:, 4], float(mass_kg),
                              segment.direction, segment.source, segment.start_s, segment.end_s)


# --------------------------------------------------------------------------- road-load fit
@dataclass(frozen=True)
class RoadLoadFit:
    """A least-squares road-load fit with its covariance and data.

    Attributes:
        coefficients: (A [N], B [N/(m/s)], C [N/(m/s)^2]) at ``reference_mass_kg``.
        covariance: their 3x3 covariance [N^2 ...].
        reference_mass_kg: [kg]. n_segments: segments. duration_s: total time [s].
        direction: +1 / -1 for a one-direction fit, 0 for the average.
        speed_mps, force_N: the interval data (mean speed, m_eff * deceleration scaled to the
            reference mass) for plotting [m/s], [N]. residual_std_N: residual scatter [N].
        grade_force_N: m g sin(grade) estimated from the accelerometer, mean over the data [N].
    """

    coefficients: tuple[float, float, float]
    covariance: np.ndarray
    reference_mass_kg: float
    n_segments: int
    duration_s: float
    direction: int
    speed_mps: np.ndarray
    force_N: np.ndarray
    residual_std_N: float
    grade_force_N: float = float("nan")

    def force(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """F_RL(v) [N] at the reference mass."""
        a, b, c = self.coefficients
        v = np.asarray(speed_mps, dtype=float)
        return a + b * v + c * v * v

    def force_std(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """Standard error of F_RL(v) from the covariance [N]."""
        v = np.atleast_1d(np.asarray(speed_mps, dtype=float))
        basis = np.stack([np.ones_like(v), v, v * v], axis=1)
        out = np.sqrt(np.einsum("ij,jk,ik->i", basis, self.covariance, basis))
        return out if np.ndim(speed_mps) else out[0]

    def road_load(self) -> RoadLoad:
        a, b, c = self.coefficients
        std = np.sqrt(np.diag(self.covariance))
        return RoadLoad(a_N=a, b_N_per_mps=b, c_N_per_mps2=c, reference_mass_kg=self.reference_mass_kg,
                        a_std_N=float(std[0]), b_std_N_per_mps=float(std[1]), c_std_N_per_mps2=float(std[2]),
                        n_segments=self.n_segments, duration_s=self.duration_s)

    def to_dict(self) -> dict[str, float | int]:
        """Summary for the TOML file and --json."""
        a, b, c = self.coefficients
        std = np.sqrt(np.diag(self.covariance))
        return {"direction": self.direction, "a_N": a, "b_N_per_mps": b, "c_N_per_mps2": c,
                "a_std_N": float(std[0]), "b_std_N_per_mps": float(std[1]), "c_std_N_per_mps2": float(std[2]),
                "n_segments": self.n_segments, "duration_s": self.duration_s,
                "residual_std_N": self.residual_std_N, "grade_force_N": self.grade_force_N}


def _interval_forces(block: CoastdownIntervals, rotating_mass_factor: float, grade_shape: bool) -> np.ndarray:
    """-m_eff dv/T per interval [N], less the accelerometer grade's variation about its segment mean.

    Only the variation is used: the segment's mean accelerometer-minus-dv/dt holds the
    accelerometer's bias as much as the grade, and opposite directions cancel the mean grade.
    """
    force = -(1.0 + rotating_mass_factor) * block.mass_kg * block.speed_change_mps / block.duration_s
    grade = block.grade_acceleration_mps2
    if grade_shape and np.all(np.isfinite(grade)):
        weights = block.duration_s / block.duration_s.sum()
        force = force - block.mass_kg * (grade - float(weights @ grade))
    return force


def fit_road_load_segments(intervals: Sequence[CoastdownIntervals], reference_mass_kg: float,
                           rotating_mass_factor: float = DEFAULT_ROTATING_MASS_FACTOR,
                           grade_shape: bool = True) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """Joint least squares (SAE J2263 form) with A and B per segment and a common C.

    Interval i of segment s:  -m_eff dv / T = (m_s/m_ref)(A_s + B_s mean v) + C mean v^2 (+ grade shape),
    m_eff = (1 + rotating_mass_factor) m_s [kg].  A constant grade shifts A_s by m g sin(grade); a
    constant head wind w turns C v^2 into C v^2 + 2 C w v + C w^2, i.e. shifts A_s and B_s; both
    change sign with the direction, so the run-pair means of A_s and B_s cancel them, and C, common
    to all runs, is free of them.  Intervals are weighted by their speed drop, which gives each
    speed the same weight (SAE J1263's speed bins) instead of favouring the slow end, where a
    coast-down spends most of its time.

    Returns:
        (A_s [N], B_s [N/(m/s)], C [N/(m/s)^2], covariance of [A_1..A_n, B_1..B_n, C], residuals [N]).
    """
    n = len(intervals)
    rows, targets, weights = [], [], []
    for index, block in enumerate(intervals):
        scale = block.mass_kg / reference_mass_kg
        design = np.zeros((block.duration_s.size, 2 * n + 1))
        design[:, index] = scale
        design[:, n + index] = scale * block.mean_speed_mps
        design[:, 2 * n] = block.mean_speed_sq_m2ps2
        rows.append(design)
        targets.append(_interval_forces(block, rotating_mass_factor, grade_shape))
        weights.append(np.abs(block.speed_change_mps))
    design = np.concatenate(rows)
    target = np.concatenate(targets)
    weight = np.concatenate(weights)
    sqrt_w = np.sqrt(weight / weight.mean())
    weighted = design * sqrt_w[:, None]
    coefficients, *_ = np.linalg.lstsq(weighted, target * sqrt_w, rcond=None)
    residual = target - design @ coefficients
    dof = max(design.shape[0] - design.shape[1], 1)
    sigma2 = float(np.sum((residual * sqrt_w) ** 2)) / dof
    covariance = sigma2 * np.linalg.pinv(weighted.T @ weighted)
    return coefficients[:n], coefficients[n:2 * n], float(coefficients[2 * n]), covariance, residual


@dataclass(frozen=True)
class CoastdownResult:
    """The averaged road load, per-direction (or per-segment) A and what the user should know.

    Attributes:
        fit: the road load averaged over directions, with covariance.
        per_direction: one fit per direction of travel (with unknown directions, the first and
            the second runs of the pairs).
        segment_a_N: A_s of each coast-down segment [N] (grade and wind make them differ).
        segment_b_N_per_mps: B_s of each segment [N/(m/s)] (wind makes them differ).
        notes: lines for the user.
    """

    fit: RoadLoadFit
    per_direction: tuple[RoadLoadFit, ...]
    segment_a_N: tuple[float, ...] = ()
    segment_b_N_per_mps: tuple[float, ...] = ()
    notes: tuple[str, ...] = ()


def fit_road_load(intervals: Sequence[CoastdownIntervals], sheet: VehicleDataSheet, reference_mass_kg: float,
                  rotating_mass_factor: float = DEFAULT_ROTATING_MASS_FACTOR,
                  aero_tolerance_factor: float = 2.0, grade_shape: bool = True) -> CoastdownResult:
    """Road load averaged over the directions of the road (SAE J2263), with its uncertainty, validated.

    B and C are common to all segments; each segment has its own A_s (grade, wind, accelerometer
    bias all shift it).  A is the mean of the per-direction means of A_s when directions are known
    (a U-turn inside a log), otherwise the mean over segments, which assumes the runs alternate
    directions as SAE J2263 prescribes.  A's variance is the larger of the least-squares one and
    the scatter of the A_s between segments divided by their number: a grade therefore shows as a
    larger uncertainty, not as a silent bias.

    Raises CalibrationError for physically impossible fits: C <= 0, A < 0, C outside
    [1/f, f] x 0.5 rho c_d A of the data sheet (f = ``aero_tolerance_factor``), or a negative
    road load inside the fitted speed range.
    """
    if not intervals:
        raise CalibrationError(f"no coast-down segment found; need {MANOEUVRE_HELP['coastdown']}")
    notes: list[str] = []
    n = len(intervals)
    segment_a, segment_b, c, covariance, residual = fit_road_load_segments(intervals, reference_mass_kg,
                                                                           rotating_mass_factor, grade_shape)
    directions = np.array([block.direction for block in intervals])
    averaging = np.zeros(n)
    if np.any(directions == 1) and np.any(directions == -1) and np.all(directions != 0):
        # Directions known (U-turns inside the logs): mean of the two direction means.
        groups = [np.flatnonzero(directions == d) for d in (1, -1)]
        for group in groups:
            averaging[group] = 0.5 / group.size
        pairs = [np.flatnonzero(averaging)]
        how = f"{groups[0].size} + {groups[1].size} segments in opposite directions averaged"
    elif n >= 2:
        # Directions unknown (one run per log): consecutive segments are a run pair, as SAE J2263
        # drives them; A and B are the means of the pair means, their spread the pairs' scatter.
        pairs = [np.arange(k, k + 2) for k in range(0, n - 1, 2)]
        for pair in pairs:
            averaging[pair] = 0.5 / len(pairs)
        how = f"{n} segments of unknown direction taken as {len(pairs)} consecutive run pair(s)"
        if n % 2:
            how += f" (the last, {intervals[-1].source}, unpaired and left out of A and B)"
    else:
        averaging[:] = 1.0
        pairs = []
        how = "one segment, no opposite run: grade and wind are not cancelled"
    a = float(averaging @ segment_a)
    b = float(averaging @ segment_b)
    # Linear map from [A_1..A_n, B_1..B_n, C] to [A, B, C].
    transform = np.zeros((3, 2 * n + 1))
    transform[0, :n] = averaging
    transform[1, n:2 * n] = averaging
    transform[2, 2 * n] = 1.0
    fit_covariance = transform @ covariance @ transform.T
    pair_means = np.array([[segment_a[pair].mean(), segment_b[pair].mean()] for pair in pairs]).reshape(-1, 2)
    if pair_means.shape[0] >= 2:
        # Pair-to-pair scatter (SAE J2263's precision): grade and wind that do not cancel show here.
        between = np.cov(pair_means.T, ddof=1) / pair_means.shape[0]
        for k in (0, 1):
            fit_covariance[k, k] = max(fit_covariance[k, k], between[k, k])
    elif np.all(directions == 0):
        notes.append("coast-down: fewer than two run pairs; A's uncertainty does not include pair-to-pair "
                     "variation of grade and wind")
    spread = float(np.ptp(segment_a)) if n > 1 else 0.0
    notes.append(f"coast-down: {how}; per-segment A spans {spread:.1f} N (grade, wind, mass)")
    speeds, forces, masses = [], [], []
    for index, block in enumerate(intervals):
        scale = block.mass_kg / reference_mass_kg
        force = _interval_forces(block, rotating_mass_factor, grade_shape)
        # Shown at the reference mass with the segment's own A_s, B_s replaced by the averages.
        aero = c * block.mean_speed_sq_m2ps2
        speeds.append(block.mean_speed_mps)
        forces.append((force - aero) / scale - (segment_a[index] - a) - (segment_b[index] - b) * block.mean_speed_mps
                      + aero)
        masses.append(block.mass_kg * block.grade_acceleration_mps2)
    grade_all = np.concatenate(masses)
    dof = max(residual.size - (2 * n + 1), 1)
    fit = RoadLoadFit(
        coefficients=(a, b, c), covariance=fit_covariance, reference_mass_kg=float(reference_mass_kg),
        n_segments=n, duration_s=float(sum(block.end_s - block.start_s for block in intervals)), direction=0,
        speed_mps=np.concatenate(speeds), force_N=np.concatenate(forces),
        residual_std_N=float(np.sqrt(residual @ residual / dof)),
        grade_force_N=float(np.nanmean(grade_all)) if np.any(np.isfinite(grade_all)) else float("nan"))
    per_direction = []
    paired = [index for pair in pairs for index in pair] if np.all(directions == 0) and len(pairs) else []
    for d in (1, -1):
        if paired:
            # Unknown directions: the first run of each pair is "direction +1", the second "-1".
            members = [intervals[pair[0 if d == 1 else 1]] for pair in pairs]
        else:
            members = [block for block in intervals if block.direction == d]
        if members and len(members) < n:
            a_s, b_s, c_d, cov_d, res_d = fit_road_load_segments(members, reference_mass_kg,
                                                                 rotating_mass_factor, grade_shape)
            k = len(members)
            t = np.zeros((3, 2 * k + 1))
            t[0, :k] = t[1, k:2 * k] = 1.0 / k
            t[2, 2 * k] = 1.0
            per_direction.append(RoadLoadFit(
                (float(np.mean(a_s)), float(np.mean(b_s)), float(c_d)), t @ cov_d @ t.T, float(reference_mass_kg), k,
                float(sum(m.end_s - m.start_s for m in members)), d, np.array([]), np.array([]),
                float(np.sqrt(res_d @ res_d / max(res_d.size - 2 * k - 1, 1)))))
    validate_road_load(fit, sheet, aero_tolerance_factor)
    return CoastdownResult(fit, tuple(per_direction), tuple(float(x) for x in segment_a),
                           tuple(float(x) for x in segment_b), tuple(notes))


def validate_road_load(fit: RoadLoadFit, sheet: VehicleDataSheet, aero_tolerance_factor: float = 2.0) -> None:
    """Reject physically impossible road-load coefficients with what was found and what was expected."""
    a, b, c = fit.coefficients
    expected_c = 0.5 * AIR_DENSITY * sheet.aero_drag_area_m2  # [N/(m/s)^2], aerodynamic drag of the data sheet
    if c <= 0:
        raise CalibrationError(f"coast-down fit gives C = {c:.3f} N/(m/s)^2 (negative drag); expected about "
                               f"{expected_c:.3f} = 0.5 rho c_d A of the data sheet; check the speed signal "
                               "and that the segments are true coast-downs")
    if not (expected_c / aero_tolerance_factor <= c <= expected_c * aero_tolerance_factor):
        raise CalibrationError(f"coast-down fit gives C = {c:.3f} N/(m/s)^2, expected {expected_c:.3f} "
                               f"(0.5 rho c_d A of the data sheet) within a factor {aero_tolerance_factor:g}")
    if a < 0:
        raise CalibrationError(f"coast-down fit gives A = {a:.1f} N (negative rolling resistance); expected "
                               f"about {0.01 * fit.reference_mass_kg * STANDARD_GRAVITY:.0f} N (c_r = 0.01)")
    speed = np.linspace(np.min(fit.speed_mps), np.max(fit.speed_mps), 50)
    if np.any(fit.force(speed) <= 0):
        raise CalibrationError(f"coast-down fit gives a negative road load inside "
                               f"{speed[0]:.1f}-{speed[-1]:.1f} m/s (A={a:.1f}, B={b:.2f}, C={c:.3f})")


# --------------------------------------------------------------------------- cruise, eq. 6
def converter_torque_ratio(frame: pd.DataFrame, sheet: VehicleDataSheet) -> np.ndarray:
    """R_TC per sample of a log [1] (``calib.physics.converter_torque_ratio`` on its signals)."""
    if "turbine_speed" in frame.columns and "engine_speed" in frame.columns:
        speed_ratio = physics.converter_speed_ratio(frame["turbine_speed"].to_numpy(dtype=float),
                                                    frame["engine_speed"].to_numpy(dtype=float))
    else:
        speed_ratio = np.full(len(frame), np.nan)
    return physics.converter_torque_ratio(speed_ratio, lockup_state(frame), sheet)


def wheel_drive_force(frame: pd.DataFrame, sheet: VehicleDataSheet, gear: np.ndarray | int,
                      torque_lag_s: float = 0.0, torque_gain: float = 1.0, engine_inertia_kg_m2: float = 0.0,
                      derivative_window_s: float = 1.0) -> np.ndarray:
    """T_Eout R_TC i_TM i_FD / r_eff [N] per sample of a log (right-hand side of eq. 6 of the paper,
    ``calib.physics.wheel_drive_force``).

    With ``engine_inertia_kg_m2`` = 0 the logged ``engine_torque`` (T_Ein) stands for T_Eout: at
    steady engine speed they are equal (eq. 1); in eq. 7 the engine's own inertia then belongs to
    the fitted equivalent inertia.  With J_E > 0 [kg m^2], eq. 1 is explicit, domega_E/dt from
    ``calib.conditioning.smooth_derivative`` over ``derivative_window_s`` [s].
    ``torque_lag_s`` [s]: delay of the torque signal, undone (``calib.conditioning.time_shift``).
    ``torque_gain`` [1]: logged / true torque, divided out (see :func:`estimate_torque_gain`).
    """
    interval = sample_interval(frame)
    torque = time_shift(frame["engine_torque"].to_numpy(dtype=float) / torque_gain, 1.0 / interval, torque_lag_s)
    if engine_inertia_kg_m2:
        _, engine_acceleration = smooth_derivative(frame["engine_speed"].to_numpy(dtype=float), interval,
                                                   derivative_window_s)
        torque = physics.engine_out_torque(torque, engine_acceleration, engine_inertia_kg_m2)
    gears = np.broadcast_to(np.asarray(gear), torque.shape)
    return physics.wheel_drive_force(torque, converter_torque_ratio(frame, sheet), physics.overall_ratio(gears, sheet),
                                     sheet.tire_effective_radius_m)


@dataclass(frozen=True)
class TorqueGainEstimate:
    """Logged engine torque over the converter's pump torque: the torque signal's gain error.

    Attributes:
        gain: g in T_logged = g (T_pump + c0 + c1 omega_E) [1] (1.0 when not estimated).
        std: its standard error [1]. n_points: steady open-converter points used.
        offset_Nm: g c0 [N*m] (oil pump and accessories at the crankshaft).
        applied: whether the calibration divided the logged torque by ``gain``.
        reason: why it was or was not applied.
    """

    gain: float
    std: float
    n_points: int
    offset_Nm: float
    applied: bool
    reason: str


def estimate_torque_gain(points: Sequence[tuple[float, float, float, float]], sheet: VehicleDataSheet,
                         max_speed_ratio: float = 0.97, max_std: float = 0.01, min_points: int = 5) -> TorqueGainEstimate:
    """Gain of the logged engine torque from steady open-converter points (converter K-factor reference).

    Each point is (mean logged torque [N*m], mean engine speed [rad/s], mean turbine speed [rad/s],
    duration [s]) of a steady cruise with the lock-up clutch open.  Least squares of
    T_logged = g T_pump + c0 + c1 omega_E with T_pump = (omega_E / K(SR))^2 from the data sheet;
    points above ``max_speed_ratio`` are left out because K rises steeply towards SR = 1, so a
    small speed error there is a large torque error.  The gain is applied only when its standard
    error is below ``max_std`` and at least ``min_points`` points support it.
    """
    data = np.array([p for p in points if np.all(np.isfinite(p))], dtype=float).reshape(-1, 4)
    if data.size:
        data = data[(data[:, 2] / data[:, 1] <= max_speed_ratio) & (data[:, 1] > 0)]
    n = data.shape[0]
    if n < min_points:
        return TorqueGainEstimate(1.0, float("nan"), n, float("nan"), False,
                                  f"{n} steady open-converter point(s) with SR <= {max_speed_ratio} "
                                  f"(need {min_points}): torque gain not estimated, logged torque taken as true")
    pump = physics.pump_torque(data[:, 1], data[:, 2] / data[:, 1], sheet)
    design = np.stack([pump, np.ones(n), data[:, 1]], axis=1)
    if n < 6 or np.ptp(data[:, 1]) < 20.0:
        design = design[:, :2]  # too little spread in engine speed for the oil pump's speed term
    weight = np.sqrt(data[:, 3] / data[:, 3].mean())
    coefficients, *_ = np.linalg.lstsq(design * weight[:, None], data[:, 0] * weight, rcond=None)
    residual = (data[:, 0] - design @ coefficients) * weight
    dof = max(n - design.shape[1], 1)
    covariance = float(residual @ residual) / dof * np.linalg.pinv((design * weight[:, None]).T @ (design * weight[:, None]))
    gain, std = float(coefficients[0]), float(np.sqrt(covariance[0, 0]))
    if not (std <= max_std and 0.8 <= gain <= 1.2):
        return TorqueGainEstimate(gain, std, n, float(coefficients[1]), False,
                                  f"torque gain {gain:.3f} +- {std:.3f} from {n} points not trusted "
                                  f"(std above {max_std} or outside 0.8-1.2): not applied")
    return TorqueGainEstimate(gain, std, n, float(coefficients[1]), True,
                              f"torque gain {gain:.4f} +- {std:.4f} from {n} open-converter points "
                              "(data-sheet K-factor reference): divided out")


def reconcile_torque_gains(steady: TorqueGainEstimate, transient_gain: float, transient_std: float,
                           transient_logs: int) -> TorqueGainEstimate:
    """The torque gain where the steady open-converter cruises and the launch/ramp transients both give
    one (both against the data sheet's K-factor, at different speed ratios and through different sensor
    delays).  The steady one stands when they agree within twice their combined std (the transients'
    std, a jackknife over logs, does not see a bias common to all of them: the signals' relative delays
    and the steep end of K).  When they differ by more, a bias in one of them is beyond its stated std
    and nothing tells which: their midpoint, with the std widened to half their difference (each
    within one std of it), and the note says so."""
    difference = steady.gain - transient_gain
    combined = float(np.hypot(steady.std, transient_std))
    sources = (f"{steady.n_points} steady open-converter points ({steady.gain:.4f} +- {steady.std:.4f}) and the "
               f"transients of {transient_logs} launch/ramp log(s) ({transient_gain:.4f} +- {transient_std:.4f})")
    if abs(difference) <= 2.0 * combined:
        return replace(steady, reason=f"torque gain {steady.gain:.4f} +- {steady.std:.4f} from {sources}, which "
                                      "agree: the steady one divided out")
    gain, std = 0.5 * (steady.gain + transient_gain), max(steady.std, 0.5 * abs(difference))
    return replace(steady, gain=gain, std=std,
                   reason=f"warning: torque gain {gain:.4f} +- {std:.4f}: {sources} differ by {difference:+.4f} "
                          f"({abs(difference) / combined:.1f} combined std), so one of them is biased beyond its "
                          "std; their midpoint is divided out, its std widened to half the difference")


def open_converter_point(frame: pd.DataFrame, segment: Segment) -> tuple[float, float, float, float]:
    """(mean logged torque [N*m], mean engine speed, mean turbine speed [rad/s], duration [s]) of a segment."""
    time = np.asarray(frame.index, dtype=float)
    inside = (time >= segment.start_s) & (time <= segment.end_s)
    if segment.lockup_engaged or "turbine_speed" not in frame.columns:
        return (np.nan, np.nan, np.nan, np.nan)
    return (float(np.nanmean(frame["engine_torque"].to_numpy(dtype=float)[inside])),
            float(np.nanmean(frame["engine_speed"].to_numpy(dtype=float)[inside])),
            float(np.nanmean(frame["turbine_speed"].to_numpy(dtype=float)[inside])), segment.duration_s)


@dataclass(frozen=True)
class CruiseMeasurement:
    """One cruise segment through eq. 6.

    Attributes:
        segment: the cruise. mass_kg: test mass [kg].
        speed_mps: mean speed [m/s]. total_resistance_N: mean R_total of eq. 6 [N].
        road_load_N: F_RL at that speed and mass [N]. acceleration_force_N: m mean(dv/dt) [N].
        grade_force_N: m (mean accelerometer - mean dv/dt) [N] (NaN without accelerometer).
        friction_N: R_total - road load - acceleration force [N], grade not yet corrected.
        std_N: standard error of the segment's mean force (1 s correlation time) [N].
    """

    segment: Segment
    mass_kg: float
    speed_mps: float
    total_resistance_N: float
    road_load_N: float
    acceleration_force_N: float
    grade_force_N: float
    friction_N: float
    std_N: float
    torque_ratio: float = float("nan")


def measure_cruise(frame: pd.DataFrame, segment: Segment, sheet: VehicleDataSheet, road_load: RoadLoad,
                   mass_kg: float, criteria: SegmentCriteria | None = None,
                   torque_gain: float = 1.0) -> CruiseMeasurement:
    """Eq. 6 of the paper over one steady cruise: R_total and friction loss = R_total - F_RL(v, m) - m dv/dt."""
    criteria = criteria or SegmentCriteria()
    time = np.asarray(frame.index, dtype=float)
    dt = sample_interval(frame)
    inside = (time >= segment.start_s) & (time <= segment.end_s)
    speed, derivative = smooth_derivative(wheel_speed(frame, "free", sheet), dt, criteria.derivative_window_s)
    drive = wheel_drive_force(frame, sheet, segment.gear, torque_gain=torque_gain)[inside]
    v = speed[inside]
    ok = np.isfinite(drive) & np.isfinite(v)
    if ok.sum() < 10:
        raise CalibrationError(f"{segment.source}: cruise {segment.start_s:.1f} s has no valid torque/speed samples")
    total = float(np.mean(drive[ok]))
    road = float(np.mean(road_load.force(v[ok], mass_kg)))
    acceleration_force = mass_kg * float(np.nanmean(derivative[inside]))
    grade = float("nan")
    if "longitudinal_acceleration" in frame.columns:
        accelerometer = frame["longitudinal_acceleration"].to_numpy(dtype=float)[inside]
        if np.any(np.isfinite(accelerometer)):
            grade = mass_kg * float(np.nanmean(accelerometer) - np.nanmean(derivative[inside]))
    independent = max(1.0, segment.duration_s / 1.0)  # torque and speed wander with ~1 s correlation
    ratio = converter_torque_ratio(frame, sheet)[inside][ok]
    return CruiseMeasurement(segment, mass_kg, float(np.mean(v[ok])), total, road, acceleration_force, grade,
                             total - road - acceleration_force, float(np.std(drive[ok]) / np.sqrt(independent)),
                             float(np.nanmean(ratio)) if np.any(np.isfinite(ratio)) else float("nan"))


def _speed_groups(speeds: np.ndarray, tolerance_mps: float) -> list[np.ndarray]:
    order = np.argsort(speeds)
    groups: list[list[int]] = []
    for index in order:
        if groups and speeds[index] - speeds[groups[-1][-1]] <= tolerance_mps:
            groups[-1].append(int(index))
        else:
            groups.append([int(index)])
    return [np.asarray(group) for group in groups]


@dataclass(frozen=True)
class GearFrictionDetail:
    """Per-speed detail of a gear's friction: directions used and grade handling."""

    gear: int
    speed_mps: float
    force_N: float
    std_N: float
    n_segments: int
    grade_handling: str


def common_friction_std(road_fit: RoadLoadFit | None, speed_mps: float, total_resistance_N: float,
                        torque_gain_std: float, mass_kg: float | None = None) -> float:
    """The part of a friction point's std [N] that every point shares: the road load's standard error
    at ``speed_mps`` and ``mass_kg`` (default: its reference mass), with the assumed rotating mass in
    neutral, which scales the whole road load (module docstring), and the torque gain's
    (``torque_gain_std`` [1]) share of R_total, which scales the whole eq. 6 force."""
    road_var = 0.0
    if road_fit is not None:
        mass_scale = 1.0 if mass_kg is None else max(1.0, mass_kg / road_fit.reference_mass_kg)
        road_var = (float(road_fit.force_std(speed_mps)) * mass_scale) ** 2 \
            + (ROTATING_MASS_FACTOR_STD * float(road_fit.force(speed_mps))) ** 2
    return float(np.sqrt(road_var + (torque_gain_std * total_resistance_N) ** 2))


def with_common_std(completed: GearFriction, measured: GearFriction | None, road_fit: RoadLoadFit,
                    torque_gain_std: float) -> GearFriction:
    """A gear's table from ``complete_gears`` (stds of the points' own errors) with the full std: the
    measured points' own (``measured``, with the common errors), the modelled points' with
    :func:`common_friction_std` added."""
    stds = []
    for index, (speed, force, std) in enumerate(zip(completed.speed_mps, completed.force_N, completed.std_N,
                                                    strict=True)):
        if not completed.is_modelled(index) and measured is not None:
            stds.append(float(np.interp(speed, measured.speed_mps, measured.std_N)))
        else:
            total = float(road_fit.force(speed)) + force
            stds.append(float(np.hypot(std, common_friction_std(road_fit, speed, total, torque_gain_std))))
    return replace(completed, std_N=tuple(stds))


def friction_per_gear(measurements: Sequence[CruiseMeasurement], road_fit: RoadLoadFit | None = None,
                      speed_tolerance_mps: float = 1.0, torque_gain_std: float = 0.0,
                      accelerometer_offset: AccelerometerOffset | None = None, common_errors: bool = True,
                      ) -> tuple[list[GearFriction], list[GearFrictionDetail]]:
    """Friction loss per gear and speed from cruise measurements (eq. 6 minus road load).

    Cruises within ``speed_tolerance_mps`` [m/s] of each other form one speed point.  In a point
    with both directions, the per-direction means are averaged (the grade and the wind cancel); otherwise
    the accelerometer's grade force is subtracted and its size added to the uncertainty, with the drag of
    an unknown head wind (``ONE_WAY_HEAD_WIND_STD_MPS``).  The standard
    error combines the scatter between segments (or, for one segment, its own noise) with the road
    load's standard error at that speed and mass (including ``ROTATING_MASS_FACTOR_STD`` times the
    road load, the assumed rotating mass) and the torque gain's (``torque_gain_std`` [1]) share of
    R_total.  ``common_errors=False`` leaves out those two, which every point shares (the loss model
    weighs the points by what differs between them: :func:`common_friction_std`).
    """
    gears: list[GearFriction] = []
    details: list[GearFrictionDetail] = []
    for gear in sorted({m.segment.gear for m in measurements}):
        in_gear = [m for m in measurements if m.segment.gear == gear]
        speeds = np.array([m.speed_mps for m in in_gear])
        points = []
        for group in _speed_groups(speeds, speed_tolerance_mps):
            members = [in_gear[i] for i in sorted(group)]  # in the order the logs were given
            by_direction = {d: [m for m in members if m.segment.direction == d] for d in (1, -1)}
            values = np.array([m.friction_N for m in members])
            # A run is one log: its segments share a direction unless it has a U-turn.
            sources = list(dict.fromkeys(m.segment.source for m in members))
            run_values = np.array([np.mean([m.friction_N for m in members if m.segment.source == source])
                                   for source in sources])
            noise = float(np.sqrt(np.mean([m.std_N ** 2 for m in members]) / len(members)))
            grade_var = 0.0
            if by_direction[1] and by_direction[-1]:
                means = [np.mean([m.friction_N for m in by_direction[d]]) for d in (1, -1)]
                force = float(np.mean(means))
                handling = "directions averaged"
                scatter = noise
            elif len(sources) >= 2:
                # Unknown directions: consecutive runs (logs) are taken as a run pair in opposite
                # directions, as for coast-downs; their mean cancels grade and wind.
                pair_means = np.array([run_values[k:k + 2].mean() for k in range(0, len(sources) - 1, 2)])
                force = float(pair_means.mean())
                handling = f"{pair_means.size} run pair(s) averaged"
                scatter = float(np.std(pair_means, ddof=1) / np.sqrt(pair_means.size)) if pair_means.size >= 2 \
                    else noise
                scatter = max(scatter, noise)
            else:
                # One run: subtract the accelerometer's grade.  With the offset calibrated elsewhere
                # (cruise or coast-down pairs) it is taken out and only its uncertainty remains;
                # without, bias and grade cannot be told apart, so all of it counts as uncertainty.
                grades = [m.grade_force_N for m in members if np.isfinite(m.grade_force_N)]
                correction = float(np.mean(grades)) if grades else 0.0
                mass = float(np.mean([m.mass_kg for m in members]))
                if grades and accelerometer_offset is not None and accelerometer_offset.n_pairs:
                    correction -= mass * accelerometer_offset.offset_mps2
                    offset_std = np.hypot(np.nan_to_num(accelerometer_offset.std_mps2),
                                          np.nan_to_num(accelerometer_offset.log_std_mps2))
                    grade_var = float(mass * offset_std) ** 2
                    handling = "one run: accelerometer grade, calibrated offset taken out"
                else:
                    grade_var = correction ** 2
                    handling = "one run: accelerometer grade correction" if correction else "one run: no grade correction"
                force = float(np.mean(values) - correction)
                scatter = noise
                if road_fit is not None:
                    aero = road_fit.coefficients[2]  # C [N/(m/s)^2]: the drag grows by 2 C v w [N]
                    grade_var += (2.0 * aero * float(np.mean([m.speed_mps for m in members]))
                                  * ONE_WAY_HEAD_WIND_STD_MPS) ** 2
                    handling += f", head wind +- {ONE_WAY_HEAD_WIND_STD_MPS:.1f} m/s in its std"
            speed = float(np.mean([m.speed_mps for m in members]))
            mass = float(np.mean([m.mass_kg for m in members]))
            common = common_friction_std(road_fit, speed, float(np.mean([m.total_resistance_N for m in members])),
                                         torque_gain_std, mass) if common_errors else 0.0
            std = float(np.sqrt(scatter ** 2 + grade_var + common ** 2))
            ratios = [m.torque_ratio for m in members if np.isfinite(m.torque_ratio)]
            points.append((speed, force, std, len(members), sum(m.segment.duration_s for m in members),
                           float(np.mean(ratios)) if ratios else float("nan")))
            details.append(GearFrictionDetail(gear, speed, force, std, len(members), handling))
        gears.append(GearFriction(
            gear=gear, speed_mps=tuple(p[0] for p in points), force_N=tuple(p[1] for p in points),
            std_N=tuple(p[2] for p in points), n_segments=int(sum(p[3] for p in points)),
            duration_s=float(sum(p[4] for p in points)), torque_ratio=tuple(p[5] for p in points)))
    return gears, details


@dataclass(frozen=True)
class AccelerometerOffset:
    """The accelerometer's offset from run pairs driven both ways (grade cancels).

    Per cruise segment, mean(accelerometer - dv/dt) = g sin(grade) + offset [m/s^2] (dv/dt from
    the free wheels); a straight road driven both ways flips the grade's sign, so the mean over a
    run pair is the offset.  Pairs: the two directions of one gear and speed point when the
    directions are known, else consecutive runs (logs) in the order given, as for the friction.

    Attributes:
        offset_mps2: mean over the pairs [m/s^2]. std_mps2: its standard error [m/s^2].
        log_std_mps2: the offset's spread from one log to the next [m/s^2] (sqrt 2 x the pair
            means' standard deviation: a pair averages two logs' drifts).
        n_pairs: pairs used. reason: what was done.
    """

    offset_mps2: float
    std_mps2: float
    log_std_mps2: float
    n_pairs: int
    reason: str


def estimate_accelerometer_offset(measurements: Sequence[CruiseMeasurement],
                                  speed_tolerance_mps: float = 1.0) -> AccelerometerOffset:
    """Accelerometer offset [m/s^2] from the cruise run pairs (see :class:`AccelerometerOffset`)."""
    pair_means: list[float] = []
    for gear in sorted({m.segment.gear for m in measurements}):
        in_gear = [m for m in measurements if m.segment.gear == gear and np.isfinite(m.grade_force_N)]
        if not in_gear:
            continue
        for group in _speed_groups(np.array([m.speed_mps for m in in_gear]), speed_tolerance_mps):
            members = [in_gear[i] for i in sorted(group)]
            offsets = {id(m): m.grade_force_N / m.mass_kg for m in members}
            by_direction = {d: [offsets[id(m)] for m in members if m.segment.direction == d] for d in (1, -1)}
            if by_direction[1] and by_direction[-1]:
                pair_means.append(0.5 * (np.mean(by_direction[1]) + np.mean(by_direction[-1])))
                continue
            sources = list(dict.fromkeys(m.segment.source for m in members))
            runs_ = [np.mean([offsets[id(m)] for m in members if m.segment.source == src]) for src in sources]
            pair_means += [0.5 * (runs_[k] + runs_[k + 1]) for k in range(0, len(runs_) - 1, 2)]
    return _offset_from_pairs(pair_means, "cruise run pair(s) (mean of accelerometer - wheel-speed dv/dt; the grade "
                              "cancels)", "no cruise run pair driven both ways")


def _offset_from_pairs(pair_means: Sequence[float], method: str, missing: str) -> AccelerometerOffset:
    """The offset as the mean of run-pair means, its standard error and its log-to-log spread.

    One pair cannot show how the offset moves from log to log: its spread is then the stated prior
    ``UNMEASURED_OFFSET_LOG_STD_MPS2`` per log (the pair's mean averages two logs), and the note says so."""
    if not pair_means:
        return AccelerometerOffset(0.0, float("nan"), float("nan"), 0, f"accelerometer offset not calibrated: {missing}")
    values = np.array(pair_means, dtype=float)
    if values.size >= 2:
        spread = float(np.std(values, ddof=1))
        std, log_std = spread / np.sqrt(values.size), spread * np.sqrt(2.0)
        return AccelerometerOffset(float(values.mean()), std, log_std, int(values.size),
                                   f"accelerometer offset {values.mean():+.4f} +- {std:.4f} m/s^2 from {values.size} "
                                   f"{method}")
    log_std = UNMEASURED_OFFSET_LOG_STD_MPS2
    std = log_std / np.sqrt(2.0)
    return AccelerometerOffset(float(values.mean()), std, log_std, 1,
                               f"accelerometer offset {values.mean():+.4f} +- {std:.4f} m/s^2 from 1 {method}; one pair "
                               f"cannot show the offset's drift from log to log: taken as {log_std} m/s^2 per log "
                               "(drive a second pair to measure it)")


def coastdown_accelerometer_offset(intervals: Sequence[CoastdownIntervals]) -> AccelerometerOffset:
    """Accelerometer offset [m/s^2] from coast-down run pairs (the way SAE J2263 pairs them: both
    directions of one track, grade cancels): per run, the duration-weighted mean of accelerometer -
    dv/dt; pairs by known direction, else consecutive runs in the order given."""
    runs_: list[tuple[int, float]] = []
    for block in intervals:
        grade = np.asarray(block.grade_acceleration_mps2, dtype=float)
        ok = np.isfinite(grade)
        if ok.any():
            runs_.append((block.direction, float(np.average(grade[ok], weights=block.duration_s[ok]))))
    forward = [v for d, v in runs_ if d == 1]
    backward = [v for d, v in runs_ if d == -1]
    if forward and backward:
        pair_means = [0.5 * (a + b) for a, b in zip(forward, backward, strict=False)]
    else:
        values = [v for _, v in runs_]
        pair_means = [0.5 * (values[k] + values[k + 1]) for k in range(0, len(values) - 1, 2)]
    return _offset_from_pairs(pair_means, "coast-down run pair(s) (no cruise was driven both ways; mean of "
                              "accelerometer - dv/dt)", "no coast-down run pair")


DEFAULT_ACCELEROMETER_OFFSET_STD_MPS2 = 0.05
"""An uncalibrated accelerometer's offset std [m/s^2]: what is left after a production ESP sensor
cluster's end-of-line auto-zero (docs/simulator.md, sensors); the replay widens its std by it."""
TRANSIENT_TORQUE_GAIN_STD_FLOOR = 0.015
"""The least std [1] a torque gain from launch/ramp transients states: its jackknife over logs does not
see a bias the logs share (the sensors' relative delays, the steep end of K): four launches of the
default car gave +0.6 to +1.4 % against its stated 0.5 %, and perturbed cars of the family up to +4.5 %
(``benchmarks/fuzz_vehicles.py``)."""
UNMEASURED_OFFSET_LOG_STD_MPS2 = 0.03
"""The accelerometer offset's drift from one log to the next [m/s^2] where no two run pairs measured it
(about 3 mg: a MEMS sensor cluster's offset over a test day's temperatures); ``pipelines.replay``
takes it as one drive's bias left after the offset too."""
DEFAULT_TORQUE_GAIN_STD = 0.03
"""An uncalibrated engine-torque signal's relative gain std [1]: the +-3 % an engine ECU's torque
model is typically held to in steady state; the replay widens its std by it."""


# --------------------------------------------------------------------------- orchestration
@dataclass(frozen=True)
class LogInput:
    """One canonical log with what the calibration needs to know about it.

    Attributes:
        frame: canonical DataFrame. source: its name. mass_kg: test mass during the log [kg].
    """

    frame: pd.DataFrame
    source: str
    mass_kg: float


@dataclass(frozen=True)
class FrictionResult:
    """Everything ``calib friction`` found: the calibration plus the evidence."""

    calibration: FrictionCalibration
    coastdown: CoastdownResult
    coastdown_intervals: tuple[CoastdownIntervals, ...]
    cruises: tuple[CruiseMeasurement, ...]
    details: tuple[GearFrictionDetail, ...]
    used: tuple[Segment, ...]
    rejected: tuple = ()
    notes: tuple[str, ...] = ()
    torque_gain: TorqueGainEstimate | None = None
    accelerometer_offset: AccelerometerOffset | None = None
    coverage: tuple[CoverageCell, ...] = ()
    suggestions: tuple[str, ...] = ()


def calibrate_friction(logs: Sequence[LogInput], sheet: VehicleDataSheet, reference_mass_kg: float | None = None,
                       criteria: SegmentCriteria | None = None,
                       rotating_mass_factor: float = DEFAULT_ROTATING_MASS_FACTOR,
                       sources: Sequence[SourceFile] = (), gears: Sequence[int] | None = None,
                       min_cruises_per_gear: int = 1, torque_gain: float | None = None,
                       transient_logs: Sequence[LogInput] | Callable[[], Sequence[LogInput]] = ()) -> FrictionResult:
    """Road load (SAE J2263) from the coast-downs, then friction loss per gear (eq. 6) from the cruises.

    Args:
        logs: canonical logs with their test masses.
        sheet: the data sheet. reference_mass_kg: mass the road load is expressed at [kg]
            (default: the coast-downs' mean test mass).
        gears: gears that must be calibrated (error naming the missing ones); default: whatever
            the cruises cover.
        torque_gain: logged / true engine torque [1]; None estimates it from the open-converter
            cruises (:func:`estimate_torque_gain`) and divides it out when it is well determined.
        transient_logs: constant-acceleration runs (or a function loading them): their steady
            stretches before and after each ramp are cruises in the ramp's gear and speed (often
            the only ones at a ramp's end speed), and when the cruises cannot give the torque gain it
            is fitted through their open-converter transients (``calib.engine.fit_transient_torque_gain``).
    """
    from calib.segments import find_coastdowns, find_cruises

    criteria = criteria or SegmentCriteria()
    used: list[Segment] = []
    rejected: list = []
    intervals: list[CoastdownIntervals] = []
    cruise_segments: list[tuple[LogInput, Segment]] = []
    for log in logs:
        coasts, coast_rejects = find_coastdowns(log.frame, sheet, log.source, criteria)
        rejected += coast_rejects
        for segment in coasts:
            intervals.append(coastdown_intervals(log.frame, segment, sheet, log.mass_kg, criteria=criteria))
            used.append(segment)
        cruises, cruise_rejects = find_cruises(log.frame, sheet, log.source, criteria)
        rejected += cruise_rejects
        cruise_segments += [(log, segment) for segment in cruises]
    transients = list(transient_logs() if callable(transient_logs) else transient_logs)
    seen = {log.source for log in logs}
    for log in transients:  # the steady stretches before and after a ramp are cruises in its gear
        if log.source not in seen:
            cruises, _ = find_cruises(log.frame, sheet, log.source, criteria)
            cruise_segments += [(log, segment) for segment in cruises]
    if not intervals:
        raise CalibrationError(f"no usable coast-down in {len(logs)} log(s) ({len(rejected)} candidates rejected); "
                               f"need {MANOEUVRE_HELP['coastdown']}")
    if reference_mass_kg is None:
        reference_mass_kg = float(np.mean([block.mass_kg for block in intervals]))
    coast = fit_road_load(intervals, sheet, reference_mass_kg, rotating_mass_factor)
    notes = list(coast.notes)
    road = coast.fit.road_load()
    road = RoadLoad(**{**road.__dict__, "ab_cov": float(coast.fit.covariance[0, 1]),
                       "ac_cov": float(coast.fit.covariance[0, 2]), "bc_cov": float(coast.fit.covariance[1, 2])})
    if torque_gain is None:
        gain = estimate_torque_gain([open_converter_point(log.frame, segment) for log, segment in cruise_segments],
                                    sheet)
    else:
        gain = TorqueGainEstimate(float(torque_gain), 0.0, 0, float("nan"), True, f"torque gain {torque_gain} given")
    transient = fit_transient_torque_gain([(log.source, log.frame) for log in transients], sheet) \
        if torque_gain is None and transients else None  # SR 0.2-0.90 for a tight converter
    transient_trusted = transient is not None and transient.std <= 0.01 and 0.8 <= transient.gain <= 1.2
    if transient is not None and transient_trusted and gain.applied:
        gain = reconcile_torque_gains(gain, transient.gain, transient.std, transient.n_logs)
    elif transient is not None and transient_trusted:
        transient_std = max(transient.std, TRANSIENT_TORQUE_GAIN_STD_FLOOR)
        gain = TorqueGainEstimate(transient.gain, transient_std, transient.n_logs, float("nan"), True,
                                  f"torque gain {transient.gain:.4f} +- {transient_std:.4f} from the open-converter "
                                  f"transients of {transient.n_logs} launch/ramp log(s) (data-sheet K-factor "
                                  f"reference; {gain.reason.split(':')[0]}): divided out")
    elif transient is not None and not gain.applied:
        gain = replace(gain, reason=gain.reason + f"; the transients give {transient.gain:.3f} +- "
                                                  f"{transient.std:.3f}, not trusted")
    elif torque_gain is None and transients and not gain.applied:
        gain = replace(gain, reason=gain.reason + "; the launch/ramp transients cannot give it either (fewer than "
                                                  f"{TRANSIENT_GAIN_MIN_LOGS} logs, or {TRANSIENT_GAIN_MIN_TOTAL_S:g} s "
                                                  "together, with the converter open at SR 0.2-0.90)")
    notes.append(gain.reason)
    applied_gain = gain.gain if gain.applied else 1.0
    measurements = []
    for log, segment in cruise_segments:
        measurements.append(measure_cruise(log.frame, segment, sheet, road, log.mass_kg, criteria, applied_gain))
        used.append(segment)
    if not measurements:
        raise CalibrationError(f"no steady cruise in a fixed gear found in {len(logs)} log(s); need "
                               f"{MANOEUVRE_HELP['cruise']}")
    offset = estimate_accelerometer_offset(measurements)
    method = "cruise run pairs"
    if offset.n_pairs == 0:
        offset = coastdown_accelerometer_offset(intervals)
        method = "coast-down run pairs"
    offset_calibrated = offset.n_pairs > 0
    if not offset_calibrated:
        method = "not calibrated"
        offset = AccelerometerOffset(0.0, DEFAULT_ACCELEROMETER_OFFSET_STD_MPS2, 0.0, 0,
                                     "accelerometer offset NOT calibrated (no cruise or coast-down driven both ways): "
                                     f"taken as 0 +- {DEFAULT_ACCELEROMETER_OFFSET_STD_MPS2} m/s^2, the replay widens "
                                     "its stated uncertainty by that")
    notes.append(offset.reason)
    gain_std = gain.std if gain.applied else DEFAULT_TORQUE_GAIN_STD
    if not gain.applied:
        notes.append(f"engine torque gain NOT calibrated: taken as 1 +- {DEFAULT_TORQUE_GAIN_STD}, the replay widens "
                     "its stated uncertainty by that")
    measured_gears, details = friction_per_gear(measurements, coast.fit, torque_gain_std=gain.std if gain.applied else 0.0,
                                                accelerometer_offset=offset if offset_calibrated else None)
    single_runs = [d for d in details if d.grade_handling.startswith("one run")]
    one_way = sorted({d.gear for d in single_runs})
    if one_way:
        stds = [d.std_N for d in single_runs]
        notes.append(f"warning: gears {one_way}: friction from one run per speed (cruises driven one way): the head wind "
                     f"and the grade stay in each point, stated in its std ({min(stds):.0f}-{max(stds):.0f} N); the "
                     "same cruises driven both ways cancel them")
    calibrated = {g.gear for g in measured_gears if g.n_segments >= min_cruises_per_gear}
    # the loss model and the gears' offsets weigh the points by their own errors; the road load's and
    # the torque gain's, common to all, go back into the modelled points' std afterwards
    own_gears, _ = friction_per_gear(measurements, coast.fit, accelerometer_offset=offset if offset_calibrated else None,
                                     common_errors=False)
    model = fit_loss_model([LossPoint(g.gear, v, f, sd, float(road.force(v)) + f) for g in own_gears
                            for v, f, sd in zip(g.speed_mps, g.force_N, g.std_N, strict=True)], sheet)
    completed = complete_gears(own_gears, model, sheet, road, range(1, sheet.n_gears + 1))
    gear_frictions = [with_common_std(g, next((m for m in measured_gears if m.gear == g.gear), None), coast.fit,
                                      gain.std if gain.applied else 0.0) for g in completed]
    if model is not None:
        c0, c1, c2 = model.coefficients
        notes.append(f"gearbox loss model T_loss = {c0:.2f} N m + {c1:.4f} N m/(rad/s) omega_in + {c2:.4f} |T_in| "
                     f"from {model.n_points} measured points in gears {list(model.gears)}, each gear's own offset "
                     f"from it scattering by {model.residual_std_N:.1f} N: friction beyond the measured speeds and "
                     "in gears without a cruise comes from it (marked modelled)")
        calibrated |= {g.gear for g in gear_frictions}
    if gears is not None and (missing := sorted(set(gears) - calibrated)):
        raise CalibrationError(f"no steady cruise found in gear(s) {missing} (found {sorted(calibrated)}); need "
                               f"{MANOEUVRE_HELP['cruise']}")
    calibration = FrictionCalibration(road_load=road, gears=tuple(gear_frictions), sources=tuple(sources),
                                      engine_torque_gain=applied_gain,
                                      engine_torque_gain_std=gain_std,
                                      accelerometer_offset_mps2=offset.offset_mps2,
                                      accelerometer_offset_std_mps2=offset.std_mps2,
                                      accelerometer_offset_log_std_mps2=offset.log_std_mps2,
                                      accelerometer_offset_calibrated=offset_calibrated,
                                      accelerometer_offset_method=method,
                                      engine_torque_gain_calibrated=bool(gain.applied),
                                      loss_model=model.coefficients if model is not None else (np.nan,) * 3)
    cells = coverage(calibration.gears, sheet)
    advice = suggestions(calibration.gears, sheet, offset_calibrated, bool(gain.applied))
    if one_way:
        advice.append(f"the cruises in gears {one_way} also the other way on the same road (one run per speed: the "
                      "wind and grade stay in their friction)")
    return FrictionResult(calibration, coast, tuple(intervals), tuple(measurements), tuple(details),
                          tuple(used), tuple(rejected), tuple(notes), gain, offset, tuple(cells), tuple(advice))


def friction_json(calibration: FrictionCalibration) -> dict:
    """The --json summary: road-load coefficients and a list of {gear, speed_mps, force_N, std_N}."""
    road = calibration.road_load
    return {
        "road_load": {"a_N": road.a_N, "b_N_per_mps": road.b_N_per_mps, "c_N_per_mps2": road.c_N_per_mps2,
                      "reference_mass_kg": road.reference_mass_kg, "a_std_N": road.a_std_N,
                      "b_std_N_per_mps": road.b_std_N_per_mps, "c_std_N_per_mps2": road.c_std_N_per_mps2},
        "accelerometer_offset_mps2": calibration.accelerometer_offset_mps2,
        "accelerometer_offset_std_mps2": calibration.accelerometer_offset_std_mps2,
        "accelerometer_offset_calibrated": calibration.accelerometer_offset_calibrated,
        "engine_torque_gain_calibrated": calibration.engine_torque_gain_calibrated,
        "friction": [{"gear": g.gear, "speed_mps": v, "force_N": f, "std_N": s, "modelled": g.is_modelled(i)}
                     for g in calibration.gears
                     for i, (v, f, s) in enumerate(zip(g.speed_mps, g.force_N, g.std_N, strict=True))],
    }
