"""Equivalent powertrain inertia per gear from constant-acceleration runs (eq. 7 of the paper).

    T_I = (T_Eout R_TC i_TM i_FD - r_eff R_total) - m a_x r_eff                        (eq. 7)

T_I [N*m] is the torque at the wheels that accelerates the rotating parts; with everything
rigidly coupled it is J_eq a_x / r_eff, so the regression of T_I / r_eff [N] on a_x [m/s^2] over
many windows has the slope m_eq = J_eq / r_eff^2 [kg], the equivalent mass of the gear.

Choices, each stated where it is made:
- the logged ``engine_torque`` is T_Ein (before the engine's own inertia); it stands for T_Eout,
  so the engine's inertia is part of the fitted J_eq (as the paper's T_I also absorbs it);
- a_x is the wheel-speed derivative (free axle), as eq. 7 means it; a grade adds m g sin(grade)
  to T_I / r_eff.  Each log's grade force is measured in its steady stretch before the ramp
  (eq. 6 balance with the calibrated friction at the known mass, :func:`grade_reference`) and
  subtracted, with its change during the ramp from the accelerometer minus dv/dt (differences
  only, so the accelerometer's per-log bias cancels); a constant error left over (friction,
  wind) is the regression's intercept;
- the torque and acceleration signals have different delays: :func:`estimate_torque_lag` finds
  their relative lag from the cross-correlation of their time derivatives, and the torque is read
  that much later before eq. 7 is evaluated.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from calib.conditioning import HZ_PER_INVERSE_WINDOW, derivative, lowpass
from calib.engine import (
    SPEED_RATIO_RANGE,
    TURBINE_LAG_MAX_STD_S,
    TURBINE_LAG_MIN_LOGS,
    EngineInertiaEstimate,
    TurbineLag,
    estimate_turbine_lag,
    fit_engine_inertia,
)
from calib.errors import CalibrationError
from calib.friction import DEFAULT_TORQUE_GAIN_STD, LogInput, wheel_drive_force
from calib.physics import STANDARD_GRAVITY_MPS2, inertia_torque, traction_slip
from calib.results import FrictionCalibration, GearInertia, InertiaCalibration, SourceFile
from calib.segments import (
    MANOEUVRE_HELP,
    RejectedSegment,
    Segment,
    SegmentCriteria,
    _fixed_gear_runs,
    find_constant_accelerations,
    sample_interval,
    smooth_derivative,
    wheel_speed,
)
from calib.vehicle import VehicleDataSheet


# --------------------------------------------------------------------------- lag
@dataclass(frozen=True)
class LagEstimate:
    """Relative delay of the engine-torque signal behind the acceleration [s] and how clear it is.

    Attributes:
        lag_s: positive when the torque arrives later [s].
        correlation: normalised cross-correlation at the peak [1] (near 1: a clear peak).
        n_samples: samples that entered the correlation.
        lags_s, correlations: the whole curve, for plots.
    """

    lag_s: float
    correlation: float
    n_samples: int
    lags_s: np.ndarray
    correlations: np.ndarray


def _fixed_gear_mask(frame: pd.DataFrame, criteria: SegmentCriteria, margin: int) -> tuple[np.ndarray, np.ndarray]:
    gear = np.zeros(len(frame), dtype=int)
    mask = np.zeros(len(frame), dtype=bool)
    for start, stop, run_gear, _lockup in _fixed_gear_runs(frame, criteria):
        if stop - start > 2 * margin:
            mask[start + margin: stop - margin] = True
            gear[start:stop] = run_gear
    return mask, gear


def estimate_torque_lag(logs: Sequence[LogInput], sheet: VehicleDataSheet, max_lag_s: float = 0.3,
                        criteria: SegmentCriteria | None = None) -> LagEstimate:
    """Lag of the torque signal behind the acceleration, from the cross-correlation of derivatives.

    Over fixed-gear stretches (no shift, no brake), the drive force F = T_E R_TC i_TM i_FD / r_eff
    (eq. 6's right-hand side) and the wheel-speed acceleration are low-passed by the same zero-phase
    filter (``calib.conditioning``, so the filter adds no relative delay) and differentiated; the lag maximising
    sum dF(t + lag) * da(t) / (|dF| |da|) is refined by a parabola through the peak.
    """
    criteria = criteria or SegmentCriteria()
    if not logs:
        raise CalibrationError(f"cannot estimate the torque lag without logs; need {MANOEUVRE_HELP['constant_accel']}")
    window_s = criteria.derivative_window_s
    interval = sample_interval(logs[0].frame)
    steps = round(max_lag_s / interval)
    lags = np.arange(-steps, steps + 1)
    numerators = np.zeros(lags.size)
    denominators_f = np.zeros(lags.size)
    denominators_a = np.zeros(lags.size)
    total = 0
    for log in logs:
        frame = log.frame
        dt = sample_interval(frame)
        if abs(dt - interval) > 1e-9:
            raise CalibrationError(f"{log.source}: sample interval {dt} s differs from {interval} s of the first log")
        window = max(5, round(window_s / dt) | 1)
        margin = window // 2  # the filter's edge samples see outside the stretch
        mask, gear = _fixed_gear_mask(frame, criteria, margin)
        if mask.sum() < 4 * window:
            continue
        force = wheel_drive_force(frame, sheet, gear)
        speed = wheel_speed(frame, "free", sheet)
        good = np.isfinite(force) & np.isfinite(speed)
        force = np.where(good, force, 0.0)
        speed = np.interp(np.arange(speed.size), np.flatnonzero(np.isfinite(speed)), speed[np.isfinite(speed)])
        time = np.asarray(frame.index, dtype=float)
        cutoff_hz = HZ_PER_INVERSE_WINDOW / window_s
        dforce = derivative(lowpass(force, 1.0 / dt, cutoff_hz), time)
        jerk = derivative(derivative(lowpass(speed, 1.0 / dt, cutoff_hz), time), time)
        usable = mask & good
        for index, lag in enumerate(lags):
            shifted = np.roll(usable, -lag) & usable
            if lag > 0:
                shifted[-lag:] = False
            elif lag < 0:
                shifted[:-lag] = False
            idx = np.flatnonzero(shifted)
            f = dforce[idx + lag]
            a = jerk[idx]
            numerators[index] += float(f @ a)
            denominators_f[index] += float(f @ f)
            denominators_a[index] += float(a @ a)
        total += int(usable.sum())
    if total == 0 or not np.any(denominators_f):
        raise CalibrationError("cannot estimate the torque lag: no fixed-gear stretch with torque and wheel "
                               f"speeds; need {MANOEUVRE_HELP['constant_accel']}")
    correlations = numerators / np.sqrt(np.maximum(denominators_f * denominators_a, 1e-300))
    peak = int(np.argmax(correlations))
    refined = float(lags[peak])
    if 0 < peak < lags.size - 1:
        left, centre, right = correlations[peak - 1: peak + 2]
        curvature = left - 2 * centre + right
        if curvature < 0:
            refined += 0.5 * (left - right) / curvature
    return LagEstimate(refined * interval, float(correlations[peak]), total, lags * interval, correlations)


# --------------------------------------------------------------------------- eq. 7 per window
@dataclass(frozen=True)
class InertiaWindow:
    """One constant-acceleration window through eq. 7.

    Attributes:
        segment: the window. mass_kg: test mass [kg].
        acceleration_mps2: mean a_x from the wheel speeds [m/s^2].
        inertia_force_N: mean T_I / r_eff of eq. 7 [N], grade and wind subtracted when known.
        speed_mps: mean speed [m/s].
        sample_acceleration_mps2, sample_force_N, sample_speed_step_mps: 10 Hz samples of a_x,
            of T_I / r_eff less the force at the steady stretch before the ramp, and of the speed
            above that stretch's (for the anchored regression); empty without a grade reference.
        n_references: steady stretches around the ramp used as grade references (0, 1 or 2).
        reference_speed_mps: speed of the one before the ramp [m/s]; NaN without.
        friction_measured_to_mps: highest speed a cruise measured this gear's friction at [m/s]
            (-inf: none; beyond it the friction is modelled).
        accelerometer_change_mps2: mean (accelerometer - dv/dt) over the window less its value at the
            reference [m/s^2] (a grade change, or -s a_x of the traction slip s with all wheels driven).
        traction_per_weight: mean tyre force (m a_x + road load) over m g [1].
    """

    segment: Segment
    mass_kg: float
    acceleration_mps2: float
    inertia_force_N: float
    speed_mps: float
    sample_acceleration_mps2: np.ndarray = field(default_factory=lambda: np.array([]))
    sample_force_N: np.ndarray = field(default_factory=lambda: np.array([]))
    sample_speed_step_mps: np.ndarray = field(default_factory=lambda: np.array([]))
    n_references: int = 0
    reference_speed_mps: float = float("nan")
    friction_measured_to_mps: float = float("nan")
    accelerometer_change_mps2: float = float("nan")
    traction_per_weight: float = float("nan")


MIN_MASS_SPREAD_KG = 200.0
"""Ramps must span this much test mass [kg] for d m_eq / d m to be fitted (``regress_inertia_referenced``)."""
TORQUE_LOSS_MASS_FACTOR_PRIOR = 0.03
"""d m_eq / d m [1] when the ramps were driven at one mass: kappa = mu / (1 - mu) of a driveline whose
gear meshes (gearbox and final drive, about three in series at roughly 99 % each) lose a fraction
mu of about 3 % of the torque they pass; that loss grows with the force accelerating the vehicle,
so a heavier car needs kappa more equivalent mass per kg (eq. 7 with a torque-proportional loss)."""
TORQUE_LOSS_MASS_FACTOR_PRIOR_STD = 0.015
"""Its uncertainty [1]: mesh efficiencies of 97.5-99.5 % per mesh."""


@dataclass(frozen=True)
class GradeReference:
    """Grade (and wind) force of one log, measured in steady stretches in gear (eq. 6, known mass).

    Attributes:
        speed_mps: mean speeds of the steady stretches [m/s], increasing (one or two).
        grade_force_N: R_total of eq. 6 - road load - friction - m dv/dt there [N]: m g sin(grade)
            plus the wind's share of aero drag, C (2 v w + w^2), which is linear in v.
        accelerometer_offset_mps2: mean(accelerometer - dv/dt) there [m/s^2] (grade plus bias;
            later differences from it track grade changes, free of the bias).
        n_samples: samples of the stretches.
    """

    speed_mps: tuple[float, ...]
    grade_force_N: tuple[float, ...]
    accelerometer_offset_mps2: tuple[float, ...]
    n_samples: int = 1

    def force(self, speed_mps: np.ndarray) -> np.ndarray:
        """Grade + wind force at the given speeds [N], linear between the stretches, extrapolated."""
        return self._linear(speed_mps, self.grade_force_N)

    def offset(self, speed_mps: np.ndarray) -> np.ndarray:
        return self._linear(speed_mps, self.accelerometer_offset_mps2)

    def _linear(self, speed_mps: np.ndarray, values: tuple[float, ...]) -> np.ndarray:
        speed = np.asarray(speed_mps, dtype=float)
        if len(self.speed_mps) == 1:
            return np.full_like(speed, values[0])
        (v0, v1), (f0, f1) = self.speed_mps, values
        return f0 + (f1 - f0) * (speed - v0) / (v1 - v0)


def grade_reference(frame: pd.DataFrame, sheet: VehicleDataSheet, friction: FrictionCalibration, mass_kg: float,
                    gear: int, criteria: SegmentCriteria | None = None, min_duration_s: float = 1.0,
                    min_speed_step_mps: float = 2.0, window: Segment | None = None,
                    cruises: Sequence[Segment] | None = None) -> GradeReference | None:
    """Grade and wind force from the steady stretches in ``gear`` of the same log (before and after a ramp).

    In steady motion eq. 6 with the calibrated friction gives R_total - F_RL(v, m) - F_fric(v)
    - m dv/dt = m g sin(grade) + C (2 v w + w^2) [N]: the grade without the accelerometer's bias,
    plus the head wind w's drag.  With a steady stretch at the start and one at the end of the
    ramp (speeds at least ``min_speed_step_mps`` apart) the force is interpolated linearly in
    speed, which is exact for the wind term; with one, it is held.  None without a steady
    stretch of ``min_duration_s`` [s] in that gear.  With a ``window``, the stretches are the
    last one ending before it and the first one starting after it (a log of several runs).
    """
    criteria = criteria or SegmentCriteria()
    if cruises is None:
        cruises = steady_stretches(frame, sheet, criteria, min_duration_s)
    cruises = [c for c in cruises if c.gear == gear]
    if window is not None:
        before = [c for c in cruises if c.end_s <= window.start_s + 0.5]
        after = [c for c in cruises if c.start_s >= window.end_s - 0.5]
        cruises = ([max(before, key=lambda c: c.end_s)] if before else []) + \
                  ([min(after, key=lambda c: c.start_s)] if after else [])
    cruises = sorted(cruises, key=lambda c: c.mean_speed_mps)
    if not cruises:
        return None
    chosen = [cruises[0]]
    if cruises[-1].mean_speed_mps - cruises[0].mean_speed_mps >= min_speed_step_mps:
        chosen.append(cruises[-1])
    time = np.asarray(frame.index, dtype=float)
    dt = sample_interval(frame)
    speed, acceleration = smooth_derivative(wheel_speed(frame, "free", sheet), dt, criteria.derivative_window_s)
    drive = wheel_drive_force(frame, sheet, gear, 0.0, friction.engine_torque_gain)
    resistance = friction.total_resistance(gear, np.nan_to_num(speed), mass_kg)
    balance = drive - resistance - mass_kg * acceleration
    accelerometer = frame["longitudinal_acceleration"].to_numpy(dtype=float) \
        if "longitudinal_acceleration" in frame.columns else np.full(time.size, np.nan)
    speeds, forces, offsets, count = [], [], [], 0
    for cruise in chosen:
        inside = (time >= cruise.start_s) & (time <= cruise.end_s)
        speeds.append(float(np.nanmean(speed[inside])))
        forces.append(float(np.nanmean(balance[inside])))
        offsets.append(float(np.nanmean(accelerometer[inside] - acceleration[inside]))
                       if np.any(np.isfinite(accelerometer[inside])) else float("nan"))
        count += int(inside.sum())
    return GradeReference(tuple(speeds), tuple(forces), tuple(offsets), count)


def steady_stretches(frame: pd.DataFrame, sheet: VehicleDataSheet, criteria: SegmentCriteria | None = None,
                     min_duration_s: float = 1.0) -> list[Segment]:
    """Steady stretches in gear of at least ``min_duration_s`` [s] (the cruise finder, shorter window)."""
    from dataclasses import replace

    from calib.segments import find_cruises

    steady = replace(criteria or SegmentCriteria(), cruise_min_duration_s=min_duration_s)
    try:
        return find_cruises(frame, sheet, "log", steady)[0]
    except CalibrationError:
        return []


def measure_window(frame: pd.DataFrame, segment: Segment, sheet: VehicleDataSheet, friction: FrictionCalibration,
                   mass_kg: float, torque_lag_s: float = 0.0, grade: GradeReference | None = None,
                   criteria: SegmentCriteria | None = None, engine_inertia_kg_m2: float = 0.0,
                   engine_drag_Nm: float = 0.0, slip_stiffness_per_load: float = float("nan")) -> InertiaWindow:
    """Mean a_x and mean T_I / r_eff (eq. 7) over one constant-acceleration window.

    a_x is the free-axle wheel-speed derivative.  With a ``grade`` reference from the same log,
    its grade and wind force at each sample's speed is subtracted, updated by the change of
    (accelerometer - dv/dt) from the reference (so the accelerometer's bias cancels) when that
    change exceeds the accelerometer's noise.  ``engine_inertia_kg_m2`` > 0 [kg m^2] makes eq. 1
    explicit (T_Eout = T_Ein - J_E domega_E/dt): T_I is then the torque of the parts behind the engine.
    ``engine_drag_Nm`` [N m]: the engine-side drag before the converter (oil pump, T_0 of the J_E
    fit), multiplied by R_TC(SR) like the torque; the friction holds it at the cruises' R_TC, so
    T_0 (R_TC - R_TC,cruise(v)) i / r is taken off the drive force (with the friction's R_TC known).
    ``slip_stiffness_per_load`` [1]: with every wheel driven, the wheel speeds are divided by 1 + s
    (``calib.physics.traction_slip``) before dv/dt; NaN: taken as they are.
    """
    criteria = criteria or SegmentCriteria()
    time = np.asarray(frame.index, dtype=float)
    dt = sample_interval(frame)
    inside = (time >= segment.start_s) & (time <= segment.end_s)
    drive = wheel_drive_force(frame, sheet, segment.gear, torque_lag_s, friction.engine_torque_gain,
                              engine_inertia_kg_m2, criteria.derivative_window_s)
    ground = wheel_speed(frame, "free", sheet)
    speed, acceleration = smooth_derivative(ground, dt, criteria.derivative_window_s)
    # what the tyres transmit: the force accelerating the body plus its road load (the powertrain's
    # own inertia and friction are taken before the wheels' contact)
    tyre_force = mass_kg * acceleration + friction.road_load.force(np.nan_to_num(speed), mass_kg)
    if sheet.driven_axle not in ("front", "rear") and np.isfinite(slip_stiffness_per_load):
        # every wheel driven: take the traction slip out of the wheel speeds
        ground = ground / (1.0 + traction_slip(tyre_force, mass_kg, slip_stiffness_per_load))
        speed, acceleration = smooth_derivative(ground, dt, criteria.derivative_window_s)
    if engine_drag_Nm:
        entry = friction.gear_friction(segment.gear)
        if len(entry.torque_ratio) == len(entry.speed_mps) and np.all(np.isfinite(entry.torque_ratio)):
            from calib.friction import converter_torque_ratio

            cruise_ratio = np.interp(np.nan_to_num(speed), entry.speed_mps, entry.torque_ratio)
            drive = drive - engine_drag_Nm * (converter_torque_ratio(frame, sheet) - cruise_ratio) \
                * sheet.overall_ratio(segment.gear) / sheet.tire_effective_radius_m
    resistance = friction.total_resistance(segment.gear, np.nan_to_num(speed), mass_kg)
    torque = inertia_torque(drive, resistance, mass_kg, acceleration, sheet.tire_effective_radius_m)
    ok = inside & np.isfinite(torque) & np.isfinite(acceleration)
    if ok.sum() < 10:
        raise CalibrationError(f"{segment.source}: window {segment.start_s:.1f} s has no valid samples")
    force = float(np.mean(torque[ok])) / sheet.tire_effective_radius_m
    samples: tuple[np.ndarray, ...] = ()
    change = float("nan")
    if grade is not None:
        step = max(1, round(SAMPLE_INTERVAL_S / dt))
        picked = np.flatnonzero(ok)[::step]
        samples = (acceleration[picked], torque[picked] / sheet.tire_effective_radius_m - grade.grade_force_N[0],
                   speed[picked] - grade.speed_mps[0])
        force -= float(np.mean(grade.force(speed[ok])))
        offsets = grade.offset(speed[ok])
        if np.all(np.isfinite(offsets)):
            difference = frame["longitudinal_acceleration"].to_numpy(dtype=float)[ok] - acceleration[ok]
            change = float(np.nanmean(difference - offsets))
            # Only a change beyond the accelerometer's noise is a grade change (3 standard errors
            # of the two means); below it the term would add noise, not information.
            noise = float(np.nanstd(np.diff(difference))) / np.sqrt(2.0)
            if abs(change) > 3.0 * noise * np.sqrt(1.0 / ok.sum() + 1.0 / grade.n_samples):
                force -= mass_kg * change
    window = InertiaWindow(segment, mass_kg, float(np.mean(acceleration[ok])), force, float(np.mean(speed[ok])),
                           n_references=0 if grade is None else len(grade.speed_mps),
                           reference_speed_mps=float("nan") if grade is None else grade.speed_mps[0],
                           friction_measured_to_mps=measured_top_speed(friction, segment.gear),
                           accelerometer_change_mps2=change,
                           traction_per_weight=float(np.nanmean(tyre_force[ok])) / (mass_kg * STANDARD_GRAVITY_MPS2))
    if samples:
        from dataclasses import replace

        window = replace(window, sample_acceleration_mps2=samples[0], sample_force_N=samples[1],
                         sample_speed_step_mps=samples[2])
    return window


def measured_top_speed(friction: FrictionCalibration, gear: int) -> float:
    """Highest speed at which a cruise measured the friction in ``gear`` [m/s]; -inf when none did."""
    try:
        measured = friction.gear_friction(gear).measured_speed_range_mps
    except KeyError:
        return float("-inf")
    return float("-inf") if measured is None else float(measured[1])


SLIP_STIFFNESS_RANGE = (3.0, 60.0)
"""Slip stiffness per load C [1] a fit may return: passenger-car tyres have about 10-30."""


def estimate_slip_stiffness(windows: Sequence[InertiaWindow], min_windows: int = 4) -> tuple[float, str]:
    """Tyre slip stiffness per load C [1] of an all-wheel-drive car, from its ramps, and a note.

    With every wheel driven, dv/dt of the wheel speeds is a (1 + s), s = F_x / (C m g)
    (``calib.physics.traction_slip``), while the accelerometer measures a (plus the grade): over a
    ramp, mean(accelerometer - dv/dt) changes from its steady reference by -a s.  So the windows'
    changes against a (F_x / m g) give 1/C by least squares through the origin (a grade change
    along a ramp is noise to it).  NaN (slip not taken out) with fewer than ``min_windows`` windows
    with an accelerometer, or a C outside ``SLIP_STIFFNESS_RANGE``.
    """
    usable = [w for w in windows if np.isfinite(w.accelerometer_change_mps2) and np.isfinite(w.traction_per_weight)]
    if len(usable) < min_windows:
        return float("nan"), ("all wheels driven: traction slip NOT taken out of the wheel speeds (fewer than "
                              f"{min_windows} ramps with an accelerometer and a steady start); m_eq may be low by "
                              "about 1 % of m")
    x = np.array([w.acceleration_mps2 * w.traction_per_weight for w in usable])
    y = -np.array([w.accelerometer_change_mps2 for w in usable])
    inverse = float(x @ y / (x @ x))
    low, high = SLIP_STIFFNESS_RANGE
    if not (1.0 / high <= inverse <= 1.0 / low):
        return float("nan"), (f"all wheels driven: the ramps' slip fit gives C = {1.0 / inverse if inverse else float('inf'):.1f}, "
                              f"outside {low:g}-{high:g}: traction slip NOT taken out of the wheel speeds")
    residual = y - inverse * x
    std = float(np.sqrt(residual @ residual / max(len(x) - 1, 1) / (x @ x)))
    stiffness = 1.0 / inverse
    return stiffness, (f"all wheels driven: traction slip taken out of the wheel speeds, tyre slip stiffness "
                       f"{stiffness:.1f} +- {stiffness**2 * std:.1f} per unit load from {len(usable)} ramps "
                       "(accelerometer against the wheels' dv/dt)")


# --------------------------------------------------------------------------- regression
@dataclass(frozen=True, kw_only=True)
class InertiaRegression:
    """T_I / r_eff = m_eq a_x + c per gear: slope, intercept, their errors and the linearity check.

    Attributes:
        gear. equivalent_mass_kg: slope m_eq [kg]. std_kg: its standard error [kg].
        intercept_N: c [N] (accelerometer bias times m, constant friction error). r_squared [1].
        curvature_t: t-statistic of a quadratic term added to the fit [1] (|t| > 3: not linear).
        acceleration_mps2, inertia_force_N: the window data [m/s^2], [N].
        through_origin: True when the windows did not spread enough in a_x for an intercept.
        curvature_effect: size of the quadratic term at the largest a_x relative to the linear
            prediction there [1] (a significant but tiny curvature is no reason to worry).
        method: ``anchored`` (per-sample, grade and wind per run, :func:`regress_inertia_anchored`)
            or ``window means`` (window means with a common intercept).
    """

    gear: int
    equivalent_mass_kg: float
    std_kg: float
    intercept_N: float
    r_squared: float
    curvature_t: float
    acceleration_mps2: np.ndarray
    inertia_force_N: np.ndarray
    n_windows: int
    duration_s: float
    through_origin: bool
    curvature_effect: float = 0.0
    method: str = "window means"
    mass_slope: float = 0.0
    mass_slope_std: float = float("nan")
    friction_error_slope_N_per_mps: float = 0.0
    friction_error_from_mps: float = float("nan")
    friction_error_to_mps: float = float("nan")


def regress_inertia_anchored(windows: Sequence[InertiaWindow], gear: int) -> InertiaRegression:
    """Eq. 7 regression anchored at each run's steady start, with a head-wind term per run.

    For the 10 Hz samples of run w:  T_I / r_eff - F_ref,w = m_eq a_x + k_w (v - v_ref,w), where
    F_ref,w is the run's grade and wind force measured in its steady stretch at v_ref,w before the
    ramp (:func:`grade_reference`) and k_w = 2 C w_w [N/(m/s)] takes the run's head wind w_w
    (aero drag C (v + w)^2 grows by 2 C w per m/s); a_x is nearly constant within a run while v
    sweeps the ramp, so k_w comes from the within-run drift and m_eq from the differences between
    runs.  The standard error is the jackknife over runs (samples of one run are correlated).
    """
    count = len(windows)
    rows = []
    for index, window in enumerate(windows):
        block = np.zeros((window.sample_acceleration_mps2.size, count + 1))
        block[:, 0] = window.sample_acceleration_mps2
        block[:, 1 + index] = window.sample_speed_step_mps
        rows.append(block)
    design = np.concatenate(rows)
    target = np.concatenate([w.sample_force_N for w in windows])
    good = np.all(np.isfinite(design), axis=1) & np.isfinite(target)

    def solve(mask: np.ndarray) -> np.ndarray:
        used = design[mask]
        columns = np.flatnonzero(np.any(used != 0.0, axis=0))
        out = np.full(design.shape[1], np.nan)
        out[columns] = np.linalg.lstsq(used[:, columns], target[mask], rcond=None)[0]
        return out

    coefficients = solve(good)
    owner = np.concatenate([np.full(w.sample_force_N.size, i) for i, w in enumerate(windows)])
    if count >= 3:
        jack = np.array([solve(good & (owner != i))[0] for i in range(count)])
        std = float(np.sqrt((count - 1) / count * np.sum((jack - jack.mean()) ** 2)))
    else:
        residual = target[good] - design[good] @ np.nan_to_num(coefficients)
        per_second = 10.0  # 10 Hz samples, correlated over about a second
        dof = max(int(good.sum()) - design.shape[1], 1)
        covariance = residual @ residual / dof * np.linalg.pinv(design[good].T @ design[good])
        std = float(np.sqrt(covariance[0, 0] * per_second))
    prediction = design[good] @ np.nan_to_num(coefficients)
    total = float(np.sum((target[good] - target[good].mean()) ** 2))
    r_squared = 1.0 - float(np.sum((target[good] - prediction) ** 2)) / total if total > 0 else float("nan")
    # Window points for plots and the linearity check: mean a_x and mean force less the wind term.
    x = np.array([w.acceleration_mps2 for w in windows])
    y = np.array([float(np.mean(w.sample_force_N - np.nan_to_num(coefficients[1 + i]) * w.sample_speed_step_mps))
                  for i, w in enumerate(windows)])
    # Residual trend: a quadratic through the origin over the window points (y = m x + q x^2); its
    # share at the largest a_x says how far T_I is from proportional to a_x.
    curvature_effect, curvature_t = 0.0, float("nan")
    if count >= 3:
        quadratic = np.stack([x, x * x], axis=1)
        (slope, q), *_ = np.linalg.lstsq(quadratic, y, rcond=None)
        a_max = float(np.max(np.abs(x)))
        curvature_effect = float(abs(q) * a_max**2 / max(abs(slope * a_max), 1e-9))
        residual = y - quadratic @ np.array([slope, q])
        dof = count - 2
        q_var = float(residual @ residual) / dof * float(np.linalg.pinv(quadratic.T @ quadratic)[1, 1])
        curvature_t = float(q / np.sqrt(q_var)) if q_var > 0 else float("inf")
    return InertiaRegression(gear=gear, equivalent_mass_kg=float(coefficients[0]), std_kg=std, intercept_N=0.0,
                             r_squared=r_squared, curvature_t=curvature_t, acceleration_mps2=x, inertia_force_N=y,
                             n_windows=count, duration_s=float(sum(w.segment.duration_s for w in windows)),
                             through_origin=False, curvature_effect=curvature_effect, method="anchored")


def regress_inertia_referenced(windows: Sequence[InertiaWindow], gear: int,
                               reference_mass_kg: float | None = None,
                               min_mass_spread_kg: float = MIN_MASS_SPREAD_KG) -> InertiaRegression:
    """Eq. 7 through the origin over window means, each window's grade and wind force interpolated
    between steady stretches before and after its ramp (:func:`grade_reference`, linear in speed:
    exact for the head wind's drag ``C (2 v w + w^2)``).

    Through the origin because the references are measured at a_x = 0 with the same friction
    calibration (T_I = 0 there by eq. 6); a per-run wind slope fitted freely instead
    (:func:`regress_inertia_anchored`) also absorbs any drift of T_I along the ramp (the
    converter's SR creeps up in gear 1), which a through-the-origin fit does not.

    With runs at masses spanning ``min_mass_spread_kg`` [kg] or more, the equivalent mass is
    let grow with the mass: T_I / r_eff = (m_eq + kappa (m - m_ref)) a_x.  A gearbox loss that is a
    fraction mu of the transmitted torque takes kappa = mu / (1 - mu) of the force accelerating the
    vehicle (a torque-signal gain error g does the same with kappa = g - 1); at one mass it cannot be
    told from the rotating parts, and a heavier car then needs more than the calibrated m_eq.

    When at least ``SPEED_TERM_MIN_SINGLE_SHARE`` of the runs have a steady stretch only before the ramp,
    :func:`regress_inertia_speed_term` fits the friction's error along the ramps instead.
    """
    masses = np.array([w.mass_kg for w in windows])
    m_ref = float(np.min(masses)) if reference_mass_kg is None else reference_mass_kg
    single_share = float(np.mean([w.n_references == 1 for w in windows]))
    if single_share >= SPEED_TERM_MIN_SINGLE_SHARE and _speed_term_resolvable(windows):
        return regress_inertia_speed_term(windows, gear, m_ref, min_mass_spread_kg)
    if np.ptp(masses) < min_mass_spread_kg:
        fit = regress_inertia(windows, gear, min_windows=len(windows) + 1)
        from dataclasses import replace

        return replace(fit, through_origin=False, method="referenced (window means, through the origin)")
    a = np.array([w.acceleration_mps2 for w in windows])
    y = np.array([w.inertia_force_N for w in windows])
    weight = np.array([w.segment.duration_s for w in windows])
    weight = weight / weight.mean()
    design = np.stack([a, (masses - m_ref) * a], axis=1)
    sw = np.sqrt(weight)
    coefficients, *_ = np.linalg.lstsq(design * sw[:, None], y * sw, rcond=None)
    residual = y - design @ coefficients
    dof = max(len(windows) - 2, 1)
    covariance = float(np.sum(weight * residual**2)) / dof * np.linalg.pinv((design * sw[:, None]).T
                                                                            @ (design * sw[:, None]))
    y_ref = y - coefficients[1] * (masses - m_ref) * a  # window points moved to the reference mass
    total = float(np.sum(weight * (y - np.average(y, weights=weight)) ** 2))
    r_squared = 1.0 - float(np.sum(weight * residual**2)) / total if total > 0 else float("nan")
    return InertiaRegression(gear=gear, equivalent_mass_kg=float(coefficients[0]),
                             std_kg=float(np.sqrt(covariance[0, 0])), intercept_N=0.0, r_squared=r_squared,
                             curvature_t=float("nan"), acceleration_mps2=a, inertia_force_N=y_ref,
                             n_windows=len(windows), duration_s=float(sum(w.segment.duration_s for w in windows)),
                             through_origin=False, curvature_effect=0.0,
                             method="referenced (window means, through the origin, mass-dependent)",
                             mass_slope=float(coefficients[1]), mass_slope_std=float(np.sqrt(covariance[1, 1])))


SPEED_TERM_MIN_WINDOWS = 3
"""Runs needed for the friction-error slope [1]."""
SPEED_TERM_MIN_SINGLE_SHARE = 0.5
"""Share of a gear's runs with a steady stretch only before the ramp from which the friction-error
slope is fitted [1]: a run that also holds its end speed is then fitted like the others (from its start)."""
SPEED_TERM_MIN_ACCELERATION_SPREAD_MPS2 = 0.3
"""Spread of their mean a_x [m/s^2] that tells the slope (same speeds, different a_x) from m_eq."""
SAMPLE_INTERVAL_S = 0.1
"""Interval of a window's samples (``InertiaWindow.sample_*``) [s]."""


def _hinge_speed(window: InertiaWindow) -> float:
    """Where the friction's error starts to grow along the ramp [m/s]: its steady start, or the top
    measured speed when the ramp starts inside the measured range (there the cruises hold it)."""
    measured = window.friction_measured_to_mps
    return max(window.reference_speed_mps, measured) if np.isfinite(measured) else window.reference_speed_mps


def _beyond_measured(window: InertiaWindow, speed_step_mps: np.ndarray) -> np.ndarray:
    """Speed above the hinge [m/s] (:func:`_hinge_speed`) at the samples, less the reference's (0 when at it)."""
    hinge = _hinge_speed(window)
    speed = window.reference_speed_mps + np.asarray(speed_step_mps, dtype=float)
    return np.maximum(speed, hinge) - max(window.reference_speed_mps, hinge)


def _edge_samples() -> int:
    """Samples within the derivative filter's half window of a ramp's ends [1]."""
    return round(0.5 * SegmentCriteria().derivative_window_s / SAMPLE_INTERVAL_S)


def _speed_term_resolvable(windows: Sequence[InertiaWindow]) -> bool:
    """Enough runs, each with samples left inside the filter's edges, at accelerations far enough apart."""
    inner = 2 * _edge_samples() + 5
    return len(windows) >= SPEED_TERM_MIN_WINDOWS and all(w.sample_force_N.size >= inner for w in windows) and \
        float(np.ptp([w.acceleration_mps2 for w in windows])) >= SPEED_TERM_MIN_ACCELERATION_SPREAD_MPS2


def regress_inertia_speed_term(windows: Sequence[InertiaWindow], gear: int, reference_mass_kg: float,
                               min_mass_spread_kg: float = MIN_MASS_SPREAD_KG) -> InertiaRegression:
    """Eq. 7 through each run's steady start with one friction-error slope per gear.

    For the 10 Hz samples of run w:  T_I / r_eff - F_ref,w = (m_eq + kappa (m_w - m_ref)) a_x + d s,
    where F_ref,w is the run's eq. 6 balance in its steady stretch before the ramp (grade, wind and the
    friction's error there, :func:`grade_reference`) and s = max(v, v_m) - max(v_ref,w, v_m) the speed
    beyond v_m, the highest speed a cruise measured this gear's friction at (:func:`_hinge_speed`).
    Without a steady stretch after the ramp the friction's error along it is not measured, and beyond
    v_m the friction comes from the loss model (``calib.loss_model``), whose slope in speed may be off
    (it is fitted across gears).  One slope d [N/(m/s)] for all runs of the gear takes that error:
    a_x differs between runs at the same speeds, so d and m_eq are told apart (a head wind's 2 C w per
    m/s, opposite on the runs of a pair, averages out).  The replay adds d s to the friction
    (``GearInertia.friction_correction_N``): the ramps carry the friction beyond the cruises at the
    level of the last measured one.  kappa only with runs at masses ``min_mass_spread_kg`` [kg] apart.
    Samples within the derivative filter's half window of a ramp's ends are left out.  The standard
    error is the jackknife over runs.
    """
    masses = np.array([w.mass_kg for w in windows])
    with_mass = float(np.ptp(masses)) >= min_mass_spread_kg
    blocks, targets, owners = [], [], []
    # the derivative filter's half window at each end of a ramp sees the throttle step or the lift-off:
    # those samples' dv/dt is off by up to (m + m_eq) * 0.01 m/s^2, which a slope in v would take up
    edge = _edge_samples()
    for index, w in enumerate(windows):
        inner = slice(edge, max(edge, w.sample_force_N.size - edge))
        a = w.sample_acceleration_mps2[inner]
        v = _beyond_measured(w, w.sample_speed_step_mps[inner])
        columns = [a, v] + ([(w.mass_kg - reference_mass_kg) * a] if with_mass else [])
        blocks.append(np.stack(columns, axis=1))
        targets.append(w.sample_force_N[inner])
        owners.append(np.full(a.size, index))
    design, target, owner = np.concatenate(blocks), np.concatenate(targets), np.concatenate(owners)
    good = np.all(np.isfinite(design), axis=1) & np.isfinite(target)

    def solve(mask: np.ndarray) -> np.ndarray:
        return np.linalg.lstsq(design[mask], target[mask], rcond=None)[0]

    coefficients = solve(good)
    count = len(windows)
    jack = np.array([solve(good & (owner != i)) for i in range(count)])  # count >= SPEED_TERM_MIN_WINDOWS
    spread = np.sqrt((count - 1) / count * np.sum((jack - jack.mean(axis=0)) ** 2, axis=0))
    prediction = design[good] @ coefficients
    total = float(np.sum((target[good] - target[good].mean()) ** 2))
    r_squared = 1.0 - float(np.sum((target[good] - prediction) ** 2)) / total if total > 0 else float("nan")
    x = np.array([w.acceleration_mps2 for w in windows])
    # window points moved to the reference mass, the friction-error term taken out (plots, window means)
    y = np.array([float(np.mean(target[owner == i] - design[owner == i, 1:] @ coefficients[1:])) for i in range(count)])
    return InertiaRegression(gear=gear, equivalent_mass_kg=float(coefficients[0]), std_kg=float(spread[0]),
                             intercept_N=0.0, r_squared=r_squared, curvature_t=float("nan"), acceleration_mps2=x,
                             inertia_force_N=y, n_windows=count,
                             duration_s=float(sum(w.segment.duration_s for w in windows)), through_origin=False,
                             method="referenced (samples, one friction-error slope per gear"
                                    + (", mass-dependent)" if with_mass else ")"),
                             mass_slope=float(coefficients[2]) if with_mass else 0.0,
                             mass_slope_std=float(spread[2]) if with_mass else float("nan"),
                             friction_error_slope_N_per_mps=float(coefficients[1]),
                             friction_error_from_mps=float(np.mean([_hinge_speed(w) for w in windows])),
                             friction_error_to_mps=float(max(np.nanmax(w.sample_speed_step_mps) + w.reference_speed_mps
                                                             for w in windows)))


def regress_inertia(windows: Sequence[InertiaWindow], gear: int, min_windows: int = 3,
                    min_acceleration_spread_mps2: float = 0.2) -> InertiaRegression:
    """Least squares of T_I / r_eff on a_x over the windows of one gear (eq. 7), weighted by duration.

    With fewer than ``min_windows`` windows, or accelerations spanning less than
    ``min_acceleration_spread_mps2`` [m/s^2], the slope through the origin is used and marked.
    """
    if not windows:
        raise CalibrationError(f"gear {gear}: no constant-acceleration window; need {MANOEUVRE_HELP['constant_accel']}")
    x = np.array([w.acceleration_mps2 for w in windows])
    y = np.array([w.inertia_force_N for w in windows])
    weight = np.array([w.segment.duration_s for w in windows])
    weight = weight / weight.mean()
    with_intercept = len(windows) >= min_windows and np.ptp(x) >= min_acceleration_spread_mps2
    design = np.stack([x, np.ones_like(x)], axis=1) if with_intercept else x[:, None]
    sw = np.sqrt(weight)
    coefficients, *_ = np.linalg.lstsq(design * sw[:, None], y * sw, rcond=None)
    residual = y - design @ coefficients
    dof = len(windows) - design.shape[1]
    if dof > 0:
        sigma2 = float(np.sum(weight * residual**2)) / dof
        covariance = sigma2 * np.linalg.pinv((design * sw[:, None]).T @ (design * sw[:, None]))
        std = float(np.sqrt(covariance[0, 0]))
    else:
        std = float("nan")
    mean_y = np.average(y, weights=weight)
    total = float(np.sum(weight * (y - mean_y) ** 2))
    r_squared = 1.0 - float(np.sum(weight * residual**2)) / total if total > 0 else float("nan")
    curvature_t = float("nan")
    curvature_effect = 0.0
    if with_intercept and len(windows) >= 5:
        quadratic = np.stack([x, np.ones_like(x), x * x], axis=1) * sw[:, None]
        q_coef, *_ = np.linalg.lstsq(quadratic, y * sw, rcond=None)
        q_res = y * sw - quadratic @ q_coef
        q_sigma2 = float(q_res @ q_res) / (len(windows) - 3)
        q_cov = q_sigma2 * np.linalg.pinv(quadratic.T @ quadratic)
        curvature_t = float(q_coef[2] / np.sqrt(q_cov[2, 2])) if q_cov[2, 2] > 0 else float("nan")
        a_max = float(np.max(np.abs(x)))
        linear = abs(coefficients[0] * a_max + coefficients[1])
        curvature_effect = float(abs(q_coef[2]) * a_max**2 / linear) if linear > 0 else float("inf")
    return InertiaRegression(gear=gear, equivalent_mass_kg=float(coefficients[0]), std_kg=std,
                             intercept_N=float(coefficients[1]) if with_intercept else 0.0, r_squared=r_squared,
                             curvature_t=curvature_t, acceleration_mps2=x, inertia_force_N=y, n_windows=len(windows),
                             duration_s=float(sum(w.segment.duration_s for w in windows)),
                             through_origin=not with_intercept, curvature_effect=curvature_effect)


# --------------------------------------------------------------------------- orchestration
@dataclass(frozen=True)
class InertiaResult:
    """Everything ``calib inertia`` found: the calibration plus the evidence."""

    calibration: InertiaCalibration
    lag: LagEstimate
    regressions: tuple[InertiaRegression, ...]
    windows: tuple[InertiaWindow, ...]
    rejected: tuple = ()
    notes: tuple[str, ...] = ()
    engine_inertia: EngineInertiaEstimate | None = None
    engine_out_regressions: tuple[InertiaRegression, ...] = ()


def calibrate_inertia(logs: Sequence[LogInput], sheet: VehicleDataSheet, friction: FrictionCalibration,
                      mass_kg: float | None = None, criteria: SegmentCriteria | None = None,
                      gears: Sequence[int] | None = None, torque_lag_s: float | None = None,
                      correct_grade: bool = True, anchored: bool = True, sources: Sequence[SourceFile] = (),
                      min_windows: int = 3, engine_inertia: bool = True,
                      lag_logs: Sequence[LogInput] = ()) -> InertiaResult:
    """Lag estimate, constant-acceleration windows and the eq. 7 regression per gear.

    Args:
        logs: canonical logs with test masses; ``mass_kg`` [kg] overrides them all.
        friction: the ``calib friction`` result (R_total of eq. 6 per gear and speed).
        gears: gears that must be calibrated (default: those with friction and windows).
        torque_lag_s: a known lag [s]; None estimates it.
        correct_grade: subtract each log's grade force, measured in its steady stretch before the
            ramp (:func:`grade_reference`); otherwise a grade that differs between runs biases m_eq.
        anchored: with grade references, use :func:`regress_inertia_anchored` (wind per run).
        engine_inertia: also fit J_E of eq. 1 (``calib.engine.fit_engine_inertia``, with the torque
            signal's lag behind the engine speed) and regress eq. 7 again with T_Eout = T_Ein - J_E
            domega_E/dt on the same windows: the engine-out equivalent mass per gear.
        lag_logs: further logs (launches, urban drives) whose locked-converter stretches measure the
            turbine speed's delay behind the engine speed for the J_E fit
            (``calib.engine.estimate_turbine_lag``); nothing else is taken from them.
    """
    criteria = criteria or SegmentCriteria()
    if mass_kg is not None:
        logs = [LogInput(log.frame, log.source, mass_kg) for log in logs]
    lag = estimate_torque_lag(logs, sheet, criteria=criteria) if torque_lag_s is None else \
        LagEstimate(torque_lag_s, float("nan"), 0, np.array([]), np.array([]))
    notes = [f"torque lag {lag.lag_s * 1000:+.0f} ms (peak correlation {lag.correlation:.2f})"]
    calibrated_friction = {g.gear for g in friction.gears}
    rejected: list = []
    stretches: dict = {}
    # (log, segment, grade reference) of every window, measured once per model below
    found_windows: list[tuple[LogInput, Segment, GradeReference | None]] = []
    for log in logs:
        found, rejects = find_constant_accelerations(log.frame, sheet, log.source, criteria, gears)
        rejected += rejects
        for segment in found:
            if segment.gear not in calibrated_friction:
                rejected.append(RejectedSegment("constant_accel", log.source, segment.start_s, segment.end_s,
                                                f"gear {segment.gear} has no friction calibration"))
                continue
            reference = None
            if correct_grade:
                if id(log) not in stretches:
                    stretches[id(log)] = steady_stretches(log.frame, sheet, criteria)
                reference = grade_reference(log.frame, sheet, friction, log.mass_kg, segment.gear, criteria,
                                            window=segment, cruises=stretches[id(log)])
                if reference is None:
                    notes.append(f"{log.source}: no steady stretch in gear {segment.gear} around the window at "
                                 f"{segment.start_s:.1f} s; grade not corrected")
            found_windows.append((log, segment, reference))
    windows = [measure_window(log.frame, segment, sheet, friction, log.mass_kg, lag.lag_s, reference, criteria)
               for log, segment, reference in found_windows]
    slip_stiffness = float("nan")
    if sheet.driven_axle not in ("front", "rear") and windows:
        slip_stiffness, slip_note = estimate_slip_stiffness(windows)
        notes.append(slip_note)
        if np.isfinite(slip_stiffness):
            windows = [measure_window(log.frame, segment, sheet, friction, log.mass_kg, lag.lag_s, reference,
                                      criteria, slip_stiffness_per_load=slip_stiffness)
                       for log, segment, reference in found_windows]
    notes += friction_range_warnings(windows, friction)
    wanted = sorted(set(gears) if gears is not None else {w.segment.gear for w in windows})
    if not windows:
        raise CalibrationError(f"no constant-acceleration window in {len(logs)} log(s) "
                               f"({len(rejected)} candidates rejected); need {MANOEUVRE_HELP['constant_accel']}")
    reference_mass = float(np.min([w.mass_kg for w in windows]))
    regressions = _regressions(windows, wanted, anchored, min_windows, notes, "", reference_mass)
    engine_fit = None
    engine_regressions: dict[int, InertiaRegression] = {}
    engine_inertia_std = float("nan")
    engine_out_std: dict[int, float] = {}  # the regression's std and J_E's share [kg]
    turbine_lag = None
    if engine_inertia:
        pairs = [(log.source, log.frame) for log in logs]
        turbine_lag = estimate_turbine_lag([*pairs, *((log.source, log.frame) for log in lag_logs)])
        fallback = False
        try:
            try:
                engine_fit = fit_engine_inertia(pairs, sheet, friction.engine_torque_gain,
                                                turbine_lag_s=turbine_lag.lag_s)
            except CalibrationError:
                if turbine_lag.lag_s == 0.0:
                    raise
                # a tight converter: with the delay undone its ramps' speed ratios move past the range
                # the fit uses; fitted as logged, the whole delay is then J_E's uncertainty
                engine_fit = fit_engine_inertia(pairs, sheet, friction.engine_torque_gain)
                fallback = True
                turbine_lag = replace(turbine_lag, lag_s=0.0, std_s=abs(turbine_lag.lag_s), measured=False)
        except CalibrationError as exc:
            notes.append(f"engine inertia not calibrated: {exc}")
        else:
            # J_E's share of the turbine lag's uncertainty (the torque lag follows the turbine's about
            # one to one) and of the torque gain's: the pump torque is most of the logged torque, so a
            # gain error g moves J_E by about g T / (domega/dt) (3 % of 150 N m over 100 rad/s^2: 0.045)
            lag_share = _refit_share(pairs, sheet, engine_fit, friction.engine_torque_gain,
                                     turbine_lag.lag_s + turbine_lag.std_s, turbine_lag.std_s)
            gain_std = friction.engine_torque_gain_std if friction.engine_torque_gain_calibrated \
                else DEFAULT_TORQUE_GAIN_STD
            gain_share = _refit_share(pairs, sheet, engine_fit, friction.engine_torque_gain * (1.0 + gain_std),
                                      turbine_lag.lag_s, 0.0) if np.isfinite(gain_std) and gain_std > 0 else 0.0
            engine_inertia_std = float(np.hypot(engine_fit.std_kg_m2, np.hypot(lag_share, gain_share)))
            notes.append(_turbine_lag_note(turbine_lag, lag_share) if not fallback else
                         f"warning: J_E fitted with the turbine speed as logged: undoing its measured "
                         f"{turbine_lag.std_s * 1000:.0f} ms delay left too few open-converter samples in the speed-ratio "
                         f"range of the fit; J_E +- {lag_share:.4f} kg m^2 from it, and the engine-out masses their share")
            if not friction.engine_torque_gain_calibrated:
                notes.append(f"warning: J_E {engine_fit.engine_inertia_kg_m2:.3f} +- {engine_inertia_std:.3f} kg m^2 "
                             f"is fitted with the torque gain NOT calibrated ({gain_share:.3f} of that from the gain's "
                             "uncertainty): the engine-out masses share it; steady cruises with the converter open "
                             "calibrate the gain")
            if engine_fit.speed_ratio_range != SPEED_RATIO_RANGE:  # a tight converter: its ramps run above 0.85
                low, high = engine_fit.speed_ratio_range
                notes.append(f"engine inertia from the converter relation at speed ratio {low:g}-{high:g} (no ramp "
                             f"with the converter open below {SPEED_RATIO_RANGE[1]:g}, where its capacity is less steep)")
    if engine_fit is not None:
        notes.append(f"engine inertia J_E {engine_fit.engine_inertia_kg_m2:.4f} +- {engine_inertia_std:.4f} kg m^2 "
                     f"(eq. 1, converter relation, {len(engine_fit.sources)} logs), torque lag behind the engine "
                     f"speed {engine_fit.engine_torque_lag_s * 1000:+.0f} ms")

        def engine_out(inertia_kg_m2: float, quiet: bool) -> dict[int, InertiaRegression]:
            assert engine_fit is not None
            measured = [measure_window(log.frame, segment, sheet, friction, log.mass_kg,
                                       engine_fit.engine_torque_lag_s, reference, criteria, inertia_kg_m2,
                                       float(np.mean(engine_fit.offsets_Nm)), slip_stiffness)
                        for log, segment, reference in found_windows]
            return {r.gear: r for r in _regressions(measured, wanted, anchored, min_windows, [] if quiet else notes,
                                                    " (engine-out)", reference_mass)}

        engine_regressions = engine_out(engine_fit.engine_inertia_kg_m2, quiet=False)
        # the engine-out masses trade off against J_E: their std carries J_E's (the replay uses the pair)
        try:
            moved_regressions = engine_out(engine_fit.engine_inertia_kg_m2 + engine_inertia_std, quiet=True)
            moved_masses = {gear: r.equivalent_mass_kg for gear, r in moved_regressions.items()}
        except CalibrationError:  # J_E one std higher leaves no positive engine-out mass: all of it uncertain
            moved_masses = {gear: 0.0 for gear in engine_regressions}
        engine_out_std = {gear: float(np.hypot(r.std_kg, r.equivalent_mass_kg - moved_masses[gear]))
                          for gear, r in engine_regressions.items() if gear in moved_masses}
    nan = float("nan")
    one_mass = float(np.ptp([w.mass_kg for w in windows])) < MIN_MASS_SPREAD_KG
    if one_mass:
        notes.append(f"d m_eq / d m not measured (all ramps at {reference_mass:.0f} kg): taken as "
                     f"{TORQUE_LOSS_MASS_FACTOR_PRIOR:g} +- {TORQUE_LOSS_MASS_FACTOR_PRIOR_STD:g} (a gearbox and final "
                     f"drive passing about 97 % of the torque); ramps also with {MIN_MASS_SPREAD_KG:.0f} kg or more of ballast "
                     "measure it")
    for r in regressions:
        if r.friction_error_slope_N_per_mps:
            notes.append(f"gear {r.gear}: no steady stretch after its ramps, so the friction's error along them was "
                         f"fitted with m_eq: {r.friction_error_slope_N_per_mps:+.1f} N per m/s from "
                         f"{r.friction_error_from_mps * 3.6:.0f} to {r.friction_error_to_mps * 3.6:.0f} km/h, which "
                         "the replay adds to the friction (a steady stretch after each ramp measures it instead)")
    entries = []
    for r in regressions:
        out = engine_regressions.get(r.gear)
        slope = TORQUE_LOSS_MASS_FACTOR_PRIOR if one_mass else r.mass_slope
        slope_out = TORQUE_LOSS_MASS_FACTOR_PRIOR if one_mass else (out.mass_slope if out else 0.0)
        sloped = bool(r.friction_error_slope_N_per_mps)  # else the range is NaN: not measured
        entries.append(GearInertia(gear=r.gear, equivalent_mass_kg=r.equivalent_mass_kg, std_kg=r.std_kg,
                                   r_squared=r.r_squared, n_windows=r.n_windows, duration_s=r.duration_s,
                                   equivalent_mass_engine_out_kg=out.equivalent_mass_kg if out else nan,
                                   std_engine_out_kg=engine_out_std.get(r.gear, out.std_kg) if out else nan,
                                   r_squared_engine_out=out.r_squared if out else nan,
                                   equivalent_mass_per_kg=slope, equivalent_mass_engine_out_per_kg=slope_out,
                                   friction_slope_N_per_mps=r.friction_error_slope_N_per_mps,
                                   friction_slope_from_mps=r.friction_error_from_mps if sloped else 0.0,
                                   friction_slope_to_mps=r.friction_error_to_mps if sloped else 0.0))
    if engine_fit is not None:
        warning = engine_inertia_warning(entries, sheet, engine_fit.engine_inertia_kg_m2)
        if warning:
            notes.append(warning)
    entries = model_missing_gears(entries, sheet, MODELLED_GEARS, notes)
    calibration = InertiaCalibration(
        gears=tuple(entries), reference_mass_kg=reference_mass, torque_lag_s=lag.lag_s, sources=tuple(sources),
        engine_inertia_kg_m2=engine_fit.engine_inertia_kg_m2 if engine_fit else nan,
        engine_inertia_std_kg_m2=engine_inertia_std if engine_fit else nan,
        engine_torque_lag_s=engine_fit.engine_torque_lag_s if engine_fit else 0.0,
        engine_drag_Nm=float(np.mean(engine_fit.offsets_Nm)) if engine_fit else 0.0,
        turbine_lag_s=turbine_lag.lag_s if turbine_lag else 0.0,
        turbine_lag_std_s=turbine_lag.std_s if turbine_lag else nan,
        tire_slip_stiffness_per_load=slip_stiffness if np.isfinite(slip_stiffness) else 0.0)
    return InertiaResult(calibration, lag, tuple(regressions), tuple(windows), tuple(rejected), tuple(notes),
                         engine_fit, tuple(engine_regressions.values()))


def _refit_share(pairs: Sequence[tuple[str, pd.DataFrame]], sheet: VehicleDataSheet, fit: EngineInertiaEstimate,
                 torque_gain: float, turbine_lag_s: float, torque_lag_shift_s: float) -> float:
    """How far J_E moves [kg m^2] when the J_E fit is run again one std away (another torque gain or
    turbine lag), the torque lag scanned narrowly around ``fit``'s moved by ``torque_lag_shift_s``
    [s]; half of J_E when that fit finds too few samples."""
    try:
        moved = fit_engine_inertia(pairs, sheet, torque_gain, speed_ratio_range=fit.speed_ratio_range,
                                   turbine_lag_s=turbine_lag_s, max_lag_s=0.02,
                                   lag_centre_s=fit.engine_torque_lag_s + torque_lag_shift_s)
    except CalibrationError:
        return 0.5 * abs(fit.engine_inertia_kg_m2)
    return abs(moved.engine_inertia_kg_m2 - fit.engine_inertia_kg_m2)


def _turbine_lag_note(lag: TurbineLag, inertia_share_kg_m2: float) -> str:
    """What the J_E fit took for the turbine speed's delay (a ``calib.engine.TurbineLag``)."""
    if lag.measured:
        return (f"turbine speed {lag.lag_s * 1000:+.1f} +- {lag.std_s * 1000:.1f} ms behind the engine speed (locked "
                f"converter, {lag.n_logs} logs), undone in the J_E fit; J_E +- {inertia_share_kg_m2:.4f} kg m^2 from it")
    why = (f"{lag.n_logs} logs with the lock-up closed while the engine speed changes; {TURBINE_LAG_MIN_LOGS} needed"
           if lag.n_logs < TURBINE_LAG_MIN_LOGS else
           f"{lag.n_logs} logs with the lock-up closed disagree by more than {TURBINE_LAG_MAX_STD_S * 1000:.0f} ms")
    return (f"turbine speed's delay behind the engine speed not measured ({why}): taken as 0 +- "
            f"{lag.std_s * 1000:.0f} ms, which gives J_E "
            f"+- {inertia_share_kg_m2:.4f} kg m^2 and the engine-out masses their share; launches or urban drives "
            "(lag_logs; `calib inertia` reads a manifest's) measure it")


def friction_range_warnings(windows: Sequence[InertiaWindow], friction: FrictionCalibration) -> list[str]:
    """One warning per gear whose ramps run outside the speeds its friction was measured at (the
    friction there is the loss model's, and its error goes into the equivalent mass)."""
    out = []
    for gear in sorted({w.segment.gear for w in windows}):
        measured = friction.gear_friction(gear).measured_speed_range_mps
        in_gear = [w for w in windows if w.segment.gear == gear]
        # a window's extent: its mean speed -+ half the speed it gains at its mean acceleration
        low = min(w.speed_mps - 0.5 * w.acceleration_mps2 * w.segment.duration_s for w in in_gear)
        high = max(w.speed_mps + 0.5 * w.acceleration_mps2 * w.segment.duration_s for w in in_gear)
        if measured is None:
            out.append(f"warning: gear {gear}'s ramps ({3.6 * low:.0f}-{3.6 * high:.0f} km/h) rely on MODELLED friction "
                       "(no cruise in this gear)")
        elif low < measured[0] - 1.0 or high > measured[1] + 1.0:
            out.append(f"warning: gear {gear}'s ramps ({3.6 * low:.0f}-{3.6 * high:.0f} km/h) leave the speeds its "
                       f"friction was measured at ({3.6 * measured[0]:.0f}-{3.6 * measured[1]:.0f} km/h): modelled there")
    return out


MODELLED_GEARS = (1, 2, 3)
"""Gears the mass estimation's gate can use (Table 1): one without runs gets a modelled equivalent mass."""
WHEEL_INERTIA_PRIOR_KG_M2 = 4.4
"""Four wheels with tyres and brake discs of a passenger car, about 1.1 kg m^2 each [kg m^2]: the part of
the equivalent mass that does not scale with the gear ratio, assumed when only one gear was measured."""


def engine_inertia_warning(entries: Sequence[GearInertia], sheet: VehicleDataSheet, engine_inertia_kg_m2: float,
                           ) -> str | None:
    """A warning when J_E is more than the measured gears' equivalent masses allow, else None.

    The engine-out masses are what turns at wheel and turbine speed: ``m_out(g) = J_w / r^2 +
    J_T(g) (i_TM(g) i_FD / r)^2`` with J_T(g) >= 0 (turbine, gear sets), so across the gears they
    cannot fall as the squared overall ratio grows.  A slope more than two of its std below zero
    (weighted least squares over the measured gears, each with its ``std_engine_out_kg``) means J_E
    took more than the engine's share of the lumped masses: the torque gain or the converter curve
    the J_E fit used is likely off.  Needs two measured gears.
    """
    measured = [e for e in entries if not e.modelled and np.isfinite(e.equivalent_mass_engine_out_kg)
                and np.isfinite(e.std_engine_out_kg) and e.std_engine_out_kg > 0]
    if len(measured) < 2 or not np.isfinite(engine_inertia_kg_m2):
        return None
    r = sheet.tire_effective_radius_m
    rho2 = np.array([(sheet.overall_ratio(e.gear) / r) ** 2 for e in measured])
    if np.ptp(rho2) <= 0:
        return None
    weight = 1.0 / np.array([e.std_engine_out_kg for e in measured]) ** 2
    design = np.stack([np.ones_like(rho2), rho2], axis=1)
    normal = design.T @ (design * weight[:, None])
    coefficients = np.linalg.solve(normal, design.T @ (weight * np.array([e.equivalent_mass_engine_out_kg
                                                                           for e in measured])))
    slope, slope_std = float(coefficients[1]), float(np.sqrt(np.linalg.inv(normal)[1, 1]))
    if slope + 2.0 * slope_std >= 0.0:
        return None
    return (f"warning: J_E {engine_inertia_kg_m2:.3f} kg m^2 is more than the equivalent masses allow: the "
            f"engine-out masses of gears {[e.gear for e in measured]} fall with the squared overall ratio "
            f"({slope:+.3f} +- {slope_std:.3f} kg m^2, where the turbine-side inertia must be >= 0); the torque "
            "gain or the converter curve of the J_E fit is likely off, and the engine-out masses with it")


def model_missing_gears(entries: Sequence[GearInertia], sheet: VehicleDataSheet, wanted: Sequence[int],
                        notes: list[str]) -> list[GearInertia]:
    """Equivalent masses for the ``wanted`` gears that had no constant-acceleration runs.

    The rotating parts reflect to the wheel as ``m_eq(g) = J_w / r^2 + J_pt (i_TM(g) i_FD / r)^2``
    (eq. 2-4: a part at wheel speed and one at turbine speed), so ``m_eq`` is linear in the squared
    overall ratio: fitted across the calibrated gears (two or more), or with one gear through it and
    ``WHEEL_INERTIA_PRIOR_KG_M2`` for the wheel part.  The same for the engine-out masses; d m_eq / d m
    is the calibrated gears' mean.  Their std: the fit's residual, at least 25 % of the value.
    """
    calibrated = [e for e in entries if not e.modelled]
    missing = [g for g in wanted if 1 <= g <= sheet.n_gears and g not in {e.gear for e in entries}]
    if not calibrated or not missing:
        return list(entries)
    r = sheet.tire_effective_radius_m
    rho2 = np.array([(sheet.overall_ratio(e.gear) / r) ** 2 for e in calibrated])

    def fit(values: np.ndarray) -> tuple[float, float, float]:
        finite = np.isfinite(values)
        if finite.sum() >= 2 and np.ptp(rho2[finite]) > 0:
            slope, intercept = np.polyfit(rho2[finite], values[finite], 1)
            residual = float(np.std(values[finite] - (intercept + slope * rho2[finite])))
            return float(intercept), float(slope), residual
        if finite.sum() == 1:
            intercept = WHEEL_INERTIA_PRIOR_KG_M2 / r**2
            return intercept, float((values[finite][0] - intercept) / rho2[finite][0]), 0.0
        return float("nan"), float("nan"), float("nan")

    lumped = fit(np.array([e.equivalent_mass_kg for e in calibrated]))
    engine_out = fit(np.array([e.equivalent_mass_engine_out_kg for e in calibrated]))
    kappa = float(np.mean([e.equivalent_mass_per_kg for e in calibrated]))
    kappa_out = float(np.mean([e.equivalent_mass_engine_out_per_kg for e in calibrated]))
    out = list(entries)
    for gear in missing:
        x = (sheet.overall_ratio(gear) / r) ** 2
        mass = lumped[0] + lumped[1] * x
        mass_out = engine_out[0] + engine_out[1] * x
        out.append(GearInertia(gear=gear, equivalent_mass_kg=mass, std_kg=max(lumped[2], 0.25 * abs(mass)),
                               equivalent_mass_engine_out_kg=mass_out,
                               std_engine_out_kg=max(engine_out[2], 0.25 * abs(mass_out)),
                               equivalent_mass_per_kg=kappa, equivalent_mass_engine_out_per_kg=kappa_out,
                               modelled=True))
        notes.append(f"gear {gear}: no constant-acceleration run; equivalent mass {mass:.0f} kg (engine-out "
                     f"{mass_out:.0f} kg) MODELLED from gears {[e.gear for e in calibrated]} (m_eq linear in the "
                     "squared overall ratio); add ramps in this gear to measure it")
    return sorted(out, key=lambda e: e.gear)


def _regressions(windows: Sequence[InertiaWindow], wanted: Sequence[int], anchored: bool, min_windows: int,
                 notes: list[str], label: str, reference_mass_kg: float | None = None) -> list[InertiaRegression]:
    regressions = []
    missing = []
    for gear in wanted:
        in_gear = [w for w in windows if w.segment.gear == gear]
        if not in_gear:
            missing.append(gear)
            continue
        if all(w.n_references >= 1 for w in in_gear):
            regression = regress_inertia_referenced(in_gear, gear, reference_mass_kg)
            single = sum(w.n_references == 1 for w in in_gear)
            if single:
                notes.append(f"gear {gear}{label}: {single} window(s) with a steady stretch only before the ramp: "
                             "a head wind's drag change along the ramp is not taken out (2 C w dv)")
                if "friction-error slope" not in regression.method:
                    notes.append(f"warning: gear {gear}{label}: the friction's error along the {single} ramp(s) "
                                 "without a steady stretch after them goes into m_eq (no friction-error slope: "
                                 f"needs {SPEED_TERM_MIN_WINDOWS} ramps or more spanning "
                                 f"{SPEED_TERM_MIN_ACCELERATION_SPREAD_MPS2} m/s^2, at least half of them without "
                                 "that stretch); hold each ramp's end speed for 6-10 s, or add ramps at other "
                                 "accelerations")
        elif anchored and all(w.sample_force_N.size >= 10 for w in in_gear) and len(in_gear) >= 2:
            regression = regress_inertia_anchored(in_gear, gear)
        else:
            regression = regress_inertia(in_gear, gear, min_windows)
        if regression.through_origin:
            notes.append(f"gear {gear}{label}: {regression.n_windows} window(s) with a_x spread "
                         f"{np.ptp(regression.acceleration_mps2):.2f} m/s^2: slope through the origin "
                         f"(constant biases not separated); add runs at other throttle levels")
        if np.isfinite(regression.curvature_t) and abs(regression.curvature_t) > 3 \
                and regression.curvature_effect > 0.02:
            notes.append(f"gear {gear}{label}: T_I is not linear in a_x (quadratic term t = {regression.curvature_t:.1f})")
        if regression.equivalent_mass_kg <= 0:
            raise CalibrationError(f"gear {gear}{label}: equivalent mass {regression.equivalent_mass_kg:.0f} kg <= 0 "
                                   "(expected a positive inertia); check the friction calibration and the mass")
        regressions.append(regression)
    if missing:
        raise CalibrationError(f"no constant-acceleration window in gear(s) {missing}; need "
                               f"{MANOEUVRE_HELP['constant_accel']}")
    return regressions


def inertia_json(calibration: InertiaCalibration) -> dict:
    """The --json summary: a list of {gear, equivalent_mass_kg, std_kg} plus the lag."""
    return {"torque_lag_s": calibration.torque_lag_s, "reference_mass_kg": calibration.reference_mass_kg,
            "engine_inertia_kg_m2": calibration.engine_inertia_kg_m2,
            "engine_inertia_std_kg_m2": calibration.engine_inertia_std_kg_m2,
            "engine_torque_lag_s": calibration.engine_torque_lag_s,
            "inertia": [{"gear": g.gear, "equivalent_mass_kg": g.equivalent_mass_kg, "std_kg": g.std_kg,
                         "equivalent_mass_engine_out_kg": g.equivalent_mass_engine_out_kg,
                         "std_engine_out_kg": g.std_engine_out_kg} for g in calibration.gears]}
