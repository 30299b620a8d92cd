"""The longitudinal model the mass estimators fit: eq. 1-5 of the paper as pure functions.

Eq. 5 of the paper, ``m a_x = F_w - R_rolling - R_aero``, becomes, with the calibrated road load
(``F_RL = (A + B v) m / m_ref + C v^2``, SAE J2263 form, A and B mass-proportional), the calibrated
powertrain friction ``F_fric(gear, v)`` (eq. 6) and road grade ``theta``::

    m (a_x + g sin(theta) + (A + B v) / m_ref) = F_w - C v^2 - F_fric(gear, v)

The mass-proportional rolling part sits on the mass side because the mass is the unknown.  The
accelerometer reads ``a_x + g sin(theta)`` (glossary), so with it in the regressor the grade is
included without being known.  The wheel-speed derivative reads ``a_x`` alone; it drives the
rotating parts (eq. 4 and eq. 7: ``m_eq a_x``), and its difference from the accelerometer observes
the grade.

Everything here computes on arrays in SI units; nothing opens a file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from calib.conditioning import LOCKED, derivative, lockup_state, lowpass, time_shift
from calib.physics import (
    converter_speed_ratio,
    converter_torque_ratio,
    converter_turbine_torque,
    engine_out_torque,
    overall_ratio,
    rotating_inertia_force,
    traction_slip,
    wheel_drive_force,
)
from calib.results import FrictionCalibration, InertiaCalibration
from calib.vehicle import VehicleDataSheet
from logtools.glossary import WHEEL_SPEED_SIGNALS

REQUIRED_SIGNALS = (
    "engine_speed",
    "engine_torque",
    "turbine_speed",
    "gear",
    "longitudinal_acceleration",
)
"""Signals eq. 1-5 and the Table 1 gate cannot do without (a speed is needed as well: vehicle_speed
or the wheel speeds)."""


def vehicle_speed_signal(df: pd.DataFrame, driven_axle: str | None = None) -> np.ndarray:
    """Speed over ground [m/s]: mean of the non-driven axle's wheel speeds (they roll without traction
    slip), else of all wheel speeds present, else ``vehicle_speed``.

    Args:
        df: canonical signals. driven_axle: ``front`` or ``rear`` (the data sheet's), None: all wheels.
    """
    free = {"front": "_rear_", "rear": "_front_"}.get(driven_axle or "", "")
    wheels = [name for name in WHEEL_SPEED_SIGNALS if name in df.columns and free in name]
    if not wheels:
        wheels = [name for name in WHEEL_SPEED_SIGNALS if name in df.columns]
    if wheels:
        speed = df[wheels].to_numpy(dtype=float).mean(axis=1)
        if "vehicle_speed" in df.columns:
            fallback = df["vehicle_speed"].to_numpy(dtype=float)
            speed = np.where(np.isfinite(speed), speed, fallback)
        return speed
    if "vehicle_speed" in df.columns:
        return df["vehicle_speed"].to_numpy(dtype=float)
    from logtools.errors import MissingSignalError

    raise MissingSignalError(
        f"no speed signal: need 'vehicle_speed' or one of {', '.join(WHEEL_SPEED_SIGNALS)}; "
        f"log has {', '.join(map(str, df.columns))}"
    )


@dataclass(frozen=True)
class ModelOptions:
    """How the eq. 5 regression is built from the signals.

    Attributes:
        filter_cutoff_hz: low-pass cutoff applied to both sides of eq. 5 and to the wheel speed
            before differentiation [Hz]; 0 disables.
        torque_lag_s: delay of the engine-torque signal behind the accelerations [s], undone by
            moving the torque earlier.
        torque_gain: factor applied to the engine torque on top of dividing by the friction
            calibration's ``engine_torque_gain`` (1 = as calibrated) [1]; the sensitivity analysis
            varies it.
        headwind_mps: assumed wind against the car [m/s]: aero force ``C (v + v_wind)^2``.
        traction_source: ``"engine_torque"`` (the paper: T_Ein R_TC i_TM i_FD / r_eff with the
            calibrated equivalent mass of eq. 7) or ``"converter"`` (the turbine torque from the
            converter's published curves, ``R_TC(SR) (omega_E / K(SR))^2``: independent of the
            ECU's torque estimate, its gain, delay and the engine's own inertia).
        rotating_mass_kg: equivalent mass per gear [kg] replacing the inertia calibration's (the
            engine-out equivalent mass with ``engine_inertia_kg_m2``, or the turbine-side parts for
            the ``"converter"`` route); None: the inertia calibration's value.
        inertia_intercept_N: per gear, the constant part of eq. 7's regression [N] (with
            ``rotating_mass_kg``); None: 0.
        engine_inertia_kg_m2: J_E of eq. 1 [kg m^2]: when given, ``T_Eout = T_Ein - J_E dw_E/dt``
            explicitly (and ``rotating_mass_kg`` must then be the engine-out equivalent mass);
            None: the engine's inertia stays lumped in the calibration's equivalent mass.
        engine_drag_Nm: the engine-side drag before the converter, T_0 [N m] (oil pump, inertia
            calibration): the converter multiplies it by R_TC(SR), and the friction calibration
            holds it at the cruises' R_TC, so ``T_0 (R_TC - R_TC,cruise(v)) i / r`` is taken off the
            traction force; None: not.
        rotating_mass_per_kg: per gear, d m_eq / d m [1] going with ``rotating_mass_kg`` (the
            equivalent mass at the inertia calibration's reference mass); None: the inertia
            calibration's ``equivalent_mass_per_kg``.  m_eq(m) = m_eq + kappa (m - m_ref): the
            kappa m a_x part moves to the mass side of eq. 5.
    """

    filter_cutoff_hz: float = 2.0
    torque_lag_s: float = 0.0
    torque_gain: float = 1.0
    headwind_mps: float = 0.0
    traction_source: str = "engine_torque"
    rotating_mass_kg: tuple[tuple[int, float], ...] | None = None
    inertia_intercept_N: tuple[tuple[int, float], ...] | None = None
    engine_inertia_kg_m2: float | None = None
    rotating_mass_per_kg: tuple[tuple[int, float], ...] | None = None
    engine_drag_Nm: float | None = None


def build_regression(
    df: pd.DataFrame,
    sheet: VehicleDataSheet,
    friction: FrictionCalibration,
    inertia: InertiaCalibration,
    options: ModelOptions = ModelOptions(),
) -> pd.DataFrame:
    """Per-sample terms of eq. 5 in the form ``force_N = m * regressor_mps2``.

    Args:
        df: canonical signals on a uniform time index [s] (glossary units).
        sheet: the data sheet (ratios, r_eff, R_TC curve). friction: eq. 6 calibration.
        inertia: eq. 7 calibration. options: filtering, torque lag, gain, wind.

    Returns:
        DataFrame on ``df``'s index with columns ``speed_mps``, ``gear``, ``speed_ratio``,
        ``wheel_acceleration_mps2`` (a_x), ``accelerometer_mps2`` (a_x + g sin theta, the friction
        calibration's ``accelerometer_offset_mps2`` subtracted),
        ``traction_force_N`` (T R_TC i_TM i_FD / r_eff), ``inertia_force_N`` (m_eq a_x),
        ``friction_force_N``, ``aero_force_N``, ``rolling_per_kg_mps2`` ((A + B v)/m_ref),
        ``force_N`` (y of eq. 5: F_w - C v^2 - F_fric), ``regressor_mps2`` (accelerometer + rolling/kg),
        ``wheel_regressor_mps2`` (a_x + rolling/kg: grade left out, for estimators that estimate it).
        Rows where a term is undefined (gear without calibration, engine stopped) hold NaN.
    """
    time_s = df.index.to_numpy(dtype=float)
    if time_s.size > 1:
        sample_rate_hz = 1.0 / float(np.median(np.diff(time_s)))
    else:
        sample_rate_hz = 100.0
    cutoff = options.filter_cutoff_hz

    speed = vehicle_speed_signal(df, sheet.driven_axle)
    gear = np.nan_to_num(df["gear"].to_numpy(dtype=float), nan=0.0).round().astype(int)
    engine_speed = df["engine_speed"].to_numpy(dtype=float)
    turbine_speed = df["turbine_speed"].to_numpy(dtype=float)
    # the calibration's torque gain (logged / true, found from the converter's K-factor) is divided
    # out, as calib did when it measured friction and inertia with the same signal
    torque_gain = options.torque_gain / friction.engine_torque_gain
    torque = df["engine_torque"].to_numpy(dtype=float) * torque_gain
    torque = time_shift(torque, sample_rate_hz, options.torque_lag_s)
    speed_ratio = converter_speed_ratio(turbine_speed, engine_speed)
    lock_state = lockup_state(df)
    lockup = lock_state == LOCKED
    torque_ratio = converter_torque_ratio(speed_ratio, lock_state, sheet)

    n_gears = len(sheet.gear_ratios)
    overall = np.full(len(df), np.nan)
    equivalent_mass = np.full(len(df), np.nan)
    friction_force = np.full(len(df), np.nan)
    intercept = np.zeros(len(df))
    mass_slope = np.zeros(len(df))
    cruise_torque_ratio = np.full(len(df), np.nan)
    calibrated_friction = {entry.gear for entry in friction.gears}
    calibrated_inertia = {entry.gear for entry in inertia.gears}
    for g in np.unique(gear):
        if not 1 <= g <= n_gears or g not in calibrated_friction or g not in calibrated_inertia:
            continue
        rows = gear == g
        overall[rows] = overall_ratio(int(g), sheet)
        equivalent_mass[rows] = inertia.equivalent_mass(int(g))
        mass_slope[rows] = inertia.gear_inertia(int(g)).equivalent_mass_per_kg
        if options.rotating_mass_kg is not None:
            equivalent_mass[rows] = dict(options.rotating_mass_kg).get(int(g), np.nan)
            mass_slope[rows] = dict(options.rotating_mass_per_kg or ()).get(int(g), 0.0)
        # m_eq(m) = m_eq + kappa (m - m_ref): the constant part here, kappa m a_x on the mass side
        equivalent_mass[rows] -= mass_slope[rows] * inertia.reference_mass_kg
        if options.inertia_intercept_N is not None:
            intercept[rows] = dict(options.inertia_intercept_N).get(int(g), 0.0)
        # eq. 6's friction, with the error slope calib inertia measured along the ramps
        friction_force[rows] = friction.friction_force(int(g), speed[rows]) \
            + inertia.gear_inertia(int(g)).friction_correction_N(speed[rows])
        entry = friction.gear_friction(int(g))
        cruise_ratio = entry.torque_ratio
        if options.engine_drag_Nm and len(cruise_ratio) == len(entry.speed_mps) and np.all(np.isfinite(cruise_ratio)):
            cruise_torque_ratio[rows] = np.interp(speed[rows], entry.speed_mps, cruise_ratio)

    speed_filtered = lowpass(speed, sample_rate_hz, cutoff)
    wheel_acceleration = derivative(speed_filtered, time_s)
    if sheet.driven_axle not in ("front", "rear") and inertia.tire_slip_stiffness_per_load > 0:
        # every wheel driven: their speed is v (1 + s); the slip s = (m a + F_RL) / (C m g) hardly
        # depends on m (a / (C g) plus the road load's share), so the nominal mass stands for it
        tyre_force = sheet.nominal_mass_kg * wheel_acceleration \
            + friction.road_load.force(np.nan_to_num(speed_filtered), sheet.nominal_mass_kg)
        slip = traction_slip(tyre_force, sheet.nominal_mass_kg, inertia.tire_slip_stiffness_per_load)
        speed_filtered = lowpass(speed / (1.0 + slip), sample_rate_hz, cutoff)
        wheel_acceleration = derivative(speed_filtered, time_s)
    # the calibrated sensor offset (calib friction: cruise run pairs) is taken out of the accelerometer
    offset = friction.accelerometer_offset_mps2
    accelerometer = lowpass(df["longitudinal_acceleration"].to_numpy(dtype=float) - offset, sample_rate_hz, cutoff)

    if options.traction_source == "converter":
        turbine_torque = converter_turbine_torque(engine_speed, speed_ratio, sheet)
        turbine_torque = np.where(lockup, np.nan, turbine_torque)
        traction_raw = wheel_drive_force(turbine_torque, 1.0, overall, sheet.tire_effective_radius_m)
    elif options.traction_source == "engine_torque":
        engine_out = torque
        if options.engine_inertia_kg_m2 is not None:
            # eq. 1: T_Eout = T_Ein - J_E dw_E/dt
            engine_acceleration = derivative(lowpass(engine_speed, sample_rate_hz, cutoff), time_s)
            engine_out = engine_out_torque(torque, engine_acceleration, options.engine_inertia_kg_m2)
        traction_raw = wheel_drive_force(engine_out, torque_ratio, overall, sheet.tire_effective_radius_m)
    else:
        raise ValueError(f"traction_source must be 'engine_torque' or 'converter', got {options.traction_source!r}")
    if options.engine_drag_Nm:
        # the oil pump's drag goes through the converter like the engine torque: R_TC T_0 at the
        # wheels, held in the friction at the cruises' R_TC only
        drag = options.engine_drag_Nm * (torque_ratio - cruise_torque_ratio) * overall / sheet.tire_effective_radius_m
        traction_raw = traction_raw - np.nan_to_num(drag)
    traction = lowpass(traction_raw, sample_rate_hz, cutoff)
    inertia_force = rotating_inertia_force(equivalent_mass, wheel_acceleration) + intercept
    road = friction.road_load
    air_speed = speed_filtered + options.headwind_mps
    aero = road.c_N_per_mps2 * air_speed * np.abs(air_speed)
    rolling_per_kg = (road.a_N + road.b_N_per_mps * speed_filtered) / road.reference_mass_kg
    friction_filtered = lowpass(friction_force, sample_rate_hz, cutoff)
    force = traction - inertia_force - aero - friction_filtered
    return pd.DataFrame(
        {
            "speed_mps": speed_filtered,
            "gear": gear,
            "speed_ratio": speed_ratio,
            "wheel_acceleration_mps2": wheel_acceleration,
            "accelerometer_mps2": accelerometer,
            "traction_force_N": traction,
            "inertia_force_N": inertia_force,
            "friction_force_N": friction_filtered,
            "aero_force_N": aero,
            "rolling_per_kg_mps2": rolling_per_kg,
            "force_N": force,
            "regressor_mps2": accelerometer + rolling_per_kg + mass_slope * wheel_acceleration,
            "wheel_regressor_mps2": wheel_acceleration * (1.0 + mass_slope) + rolling_per_kg,
        },
        index=df.index,
    )
