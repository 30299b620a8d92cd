"""The paper's powertrain physics, eq. 1-7 (Lee, Park et al., J. Mech. Sci. Technol. 2009), once.

Calibration (``calib.friction``, ``calib.inertia``, ``calib.engine``) and mass estimation
(``pipelines.estimation.model``) both call these functions, so the friction and inertia found in
calibration are subtracted from the very same drive force in the replay.  Pure functions on arrays,
SI units (rad/s, N*m, N, m, kg).
"""

from __future__ import annotations

import numpy as np

from calib.conditioning import LOCKED, OPEN
from calib.vehicle import VehicleDataSheet


def converter_speed_ratio(turbine_speed_rad_s: np.ndarray, engine_speed_rad_s: np.ndarray) -> np.ndarray:
    """SR = omega_turbine / omega_engine [1] (Table 1's "rotational gain"); NaN where the engine is stopped.

    Args:
        turbine_speed_rad_s: omega_T [rad/s]. engine_speed_rad_s: omega_E [rad/s].
    """
    turbine = np.asarray(turbine_speed_rad_s, dtype=float)
    engine = np.asarray(engine_speed_rad_s, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(engine > 1.0, turbine / engine, np.nan)


def converter_torque_ratio(speed_ratio: np.ndarray, lock_state: np.ndarray, sheet: VehicleDataSheet) -> np.ndarray:
    """R_TC per sample [1] (eq. 2, T_TMin = R_TC T_Eout): 1 with the lock-up clutch closed, R_TC(SR)
    from the data sheet's curve with it open, NaN where the state or SR is unknown.

    Args:
        speed_ratio: SR [1]. lock_state: ``calib.conditioning.lockup_state`` codes. sheet: the curve.
    """
    ratio = np.asarray(speed_ratio, dtype=float)
    state = np.asarray(lock_state)
    open_ratio = sheet.torque_ratio(np.clip(np.nan_to_num(ratio, nan=0.0), 0.0, None))
    return np.where(state == LOCKED, 1.0, np.where((state == OPEN) & np.isfinite(ratio), open_ratio, np.nan))


def pump_torque(engine_speed_rad_s: np.ndarray, speed_ratio: np.ndarray, sheet: VehicleDataSheet) -> np.ndarray:
    """Torque the open converter's pump absorbs, T_pump = (omega_E / K(SR))^2 [N*m] (capacity-factor definition).

    Args:
        engine_speed_rad_s: omega_E [rad/s]. speed_ratio: SR [1] (clipped to 0..1). sheet: K(SR).
    """
    clipped = np.clip(np.nan_to_num(np.asarray(speed_ratio, dtype=float), nan=0.0), 0.0, 1.0)
    return (np.asarray(engine_speed_rad_s, dtype=float) / sheet.capacity_factor(clipped)) ** 2


def converter_turbine_torque(engine_speed_rad_s: np.ndarray, speed_ratio: np.ndarray,
                             sheet: VehicleDataSheet) -> np.ndarray:
    """Turbine torque from the converter's published curves, ``R_TC(SR) (omega_E / K(SR))^2`` [N*m].

    Valid with the lock-up clutch open and SR below coupling; NaN where SR is unknown.
    """
    ratio = np.asarray(speed_ratio, dtype=float)
    clipped = np.clip(np.nan_to_num(ratio, nan=0.0), 0.0, 1.0)
    return np.where(np.isfinite(ratio), sheet.torque_ratio(clipped) * pump_torque(engine_speed_rad_s, ratio, sheet),
                    np.nan)


def engine_out_torque(engine_torque_Nm: np.ndarray, engine_acceleration_rad_s2: np.ndarray | float,
                      engine_inertia_kg_m2: float) -> np.ndarray:
    """Eq. 1 of the paper: T_Eout = T_Ein - J_E domega_E/dt [N*m].

    Args:
        engine_torque_Nm: T_Ein [N*m]. engine_acceleration_rad_s2: domega_E/dt [rad/s^2].
        engine_inertia_kg_m2: J_E [kg*m^2].
    """
    return np.asarray(engine_torque_Nm, dtype=float) - engine_inertia_kg_m2 * np.asarray(engine_acceleration_rad_s2)


def overall_ratio(gear: np.ndarray | int, sheet: VehicleDataSheet) -> np.ndarray:
    """i_TM i_FD per sample (eq. 2-3) [1]; NaN outside the forward gears 1..N (neutral, reverse, unknown)."""
    gears = np.asarray(gear, dtype=float)
    ratios = np.array([np.nan, *sheet.gear_ratios]) * sheet.final_drive_ratio
    valid = np.isfinite(gears) & (gears >= 1) & (gears <= sheet.n_gears)
    index = np.where(valid, np.round(np.nan_to_num(gears)), 0).astype(int)
    return np.where(valid, ratios[index], np.nan)


def wheel_drive_force(engine_out_torque_Nm: np.ndarray, torque_ratio: np.ndarray | float,
                      overall_ratio_: np.ndarray | float, tire_effective_radius_m: float) -> np.ndarray:
    """Drive force at the tire before the rotating parts are accelerated [N]:
    ``T_Eout R_TC i_TM i_FD / r_eff``, eq. 2-4 with their inertia terms taken out, the right-hand
    side of eq. 6.

    Args:
        engine_out_torque_Nm: T_Eout [N*m] (T_Ein where the engine's inertia is lumped, eq. 7).
        torque_ratio: R_TC [1]. overall_ratio_: i_TM i_FD [1]. tire_effective_radius_m: r_eff [m].
    """
    return np.asarray(engine_out_torque_Nm, dtype=float) * torque_ratio * overall_ratio_ / tire_effective_radius_m


def rotating_inertia_force(equivalent_mass_kg: np.ndarray | float, wheel_acceleration_mps2: np.ndarray) -> np.ndarray:
    """Force spent accelerating the powertrain's rotating parts, ``m_eq a_x`` (eq. 7 as a mass) [N].

    Args:
        equivalent_mass_kg: J_eq / r_eff^2 of the engaged gear [kg]. wheel_acceleration_mps2: a_x [m/s^2].
    """
    return np.asarray(equivalent_mass_kg, dtype=float) * wheel_acceleration_mps2


def inertia_torque(drive_force_N: np.ndarray, total_resistance_N: np.ndarray, mass_kg: float,
                   mass_acceleration_mps2: np.ndarray, tire_effective_radius_m: float) -> np.ndarray:
    """Eq. 7 of the paper: T_I = (T_Eout R_TC i_TM i_FD - r_eff R_total) - m a_x r_eff [N*m].

    Args:
        drive_force_N: T_Eout R_TC i_TM i_FD / r_eff [N]. total_resistance_N: R_total = road load +
            friction loss [N]. mass_kg: vehicle mass [kg]. mass_acceleration_mps2: a_x [m/s^2].
        tire_effective_radius_m: r_eff [m].
    """
    r = tire_effective_radius_m
    return (np.asarray(drive_force_N) * r - r * np.asarray(total_resistance_N)) - mass_kg * mass_acceleration_mps2 * r


STANDARD_GRAVITY_MPS2 = 9.80665


def traction_slip(traction_force_N: np.ndarray | float, mass_kg: float,
                  slip_stiffness_per_load: float) -> np.ndarray:
    """Longitudinal slip of driven wheels, ``s = F_x / (C F_z)`` [1], in the linear range of the tyre's
    longitudinal characteristic (F_x = C_x s, the slip stiffness C_x proportional to the load:
    C_x = C F_z; Pacejka, *Tire and Vehicle Dynamics*, ch. 1).  With every wheel driven the wheels'
    circumferential speed is ``v (1 + s)``: no axle rolls free to give the speed over ground.

    Args:
        traction_force_N: F_x, the drive force at the wheels [N]. mass_kg: vehicle mass [kg]
            (F_z = m g over all wheels). slip_stiffness_per_load: C [1] (0 or NaN: no slip).
    """
    force = np.asarray(traction_force_N, dtype=float)
    if not (np.isfinite(slip_stiffness_per_load) and slip_stiffness_per_load > 0):
        return np.zeros_like(force)
    return np.clip(np.nan_to_num(force) / (slip_stiffness_per_load * mass_kg * STANDARD_GRAVITY_MPS2), -0.2, 0.2)
