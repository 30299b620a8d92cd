"""Analytic drive logs for the calib tests (independent of the simulator).

Coast-down: the closed-form solution of m_eff dv/dt = -(A + B v + C v^2 + m g sin(grade)); cruise:
the torque that balances road load plus a known friction (eq. 6 inverted); constant acceleration:
the speed ramp produced by a constant torque through a known equivalent mass (eq. 7 inverted).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from calib.vehicle import STANDARD_GRAVITY, VehicleDataSheet

SHEET_DICT = {
    "vehicle": {"name": "synthetic SUV", "nominal_mass_kg": 1810.0, "driven_axle": "front"},
    "geometry": {"wheelbase_m": 2.7, "front_axle_to_cg_m": 1.1, "cg_height_m": 0.65,
                 "track_width_front_m": 1.6, "track_width_rear_m": 1.6, "vehicle_width_m": 1.85},
    "aero": {"frontal_area_m2": 2.6, "drag_coefficient": 0.36},
    "steering": {"ratio": 16.0},
    "tire": {"effective_radius_m": 0.35},
    "transmission": {"gear_ratios": [4.4, 2.7, 1.8, 1.3, 1.0, 0.8], "final_drive_ratio": 3.5,
                     "lockup_gears": [3, 4, 5, 6]},
    "torque_converter": {"speed_ratio": [0.0, 0.5, 0.9, 1.0], "torque_ratio": [2.0, 1.5, 1.0, 1.0],
                         "capacity_factor_rad_s_per_sqrt_Nm": [14.0, 15.0, 20.0, 60.0]},
    "engine": {"idle_speed_rad_s": 78.5, "max_speed_rad_s": 680.0},
}
SHEET = VehicleDataSheet.from_dict(SHEET_DICT)
RATE_HZ = 100.0

# Road load "truth" of the synthetic car at 1810 kg: A [N], B [N/(m/s)], C [N/(m/s)^2].
A_N, B_N_PER_MPS, C_N_PER_MPS2 = 180.0, 3.0, 0.58
MASS_KG = 1810.0
ROTATING_FACTOR = 0.015


def _frame(time: np.ndarray, speed: np.ndarray, gear: int, accel: np.ndarray, torque: np.ndarray | None = None,
           lockup: int = 1, yaw_rate: float = 0.0, rng: np.random.Generator | None = None,
           speed_noise: float = 0.0, engine_speed: np.ndarray | None = None) -> pd.DataFrame:
    n = time.size
    noise = (lambda: rng.normal(0.0, speed_noise, n)) if rng is not None and speed_noise else (lambda: 0.0)
    data = {name: speed + noise() for name in ("wheel_speed_front_left", "wheel_speed_front_right",
                                              "wheel_speed_rear_left", "wheel_speed_rear_right")}
    data["vehicle_speed"] = speed
    data["gear"] = np.full(n, float(gear))
    data["gear_shift_active"] = np.zeros(n)
    data["brake_switch"] = np.zeros(n)
    data["brake_pressure"] = np.zeros(n)
    data["accelerator_pedal"] = np.zeros(n) if torque is None else np.full(n, 0.3)
    data["longitudinal_acceleration"] = accel
    data["yaw_rate"] = np.full(n, yaw_rate)
    data["engine_torque"] = np.zeros(n) if torque is None else torque
    data["lockup_engaged"] = np.full(n, float(lockup))
    if engine_speed is None:
        overall = SHEET.overall_ratio(gear) if gear >= 1 else 0.0
        engine_speed = np.maximum(speed * overall / SHEET.tire_effective_radius_m, SHEET.engine_idle_speed_rad_s)
    data["engine_speed"] = engine_speed
    data["turbine_speed"] = engine_speed if lockup else 0.95 * engine_speed
    frame = pd.DataFrame(data, index=pd.Index(time, name="time"))
    return frame


def coastdown_speed(time: np.ndarray, v0: float, mass_kg: float, a: float, b: float, c: float,
                    grade_rad: float = 0.0, rotating_factor: float = ROTATING_FACTOR) -> np.ndarray:
    """Closed form of m_eff dv/dt = -(a' + b v + c v^2), a' = a + m g sin(grade), for b^2 < 4 a' c.

    u = v + b / (2c), k = sqrt(4 a' c - b^2) / (2c): du/dt = -(c/m_eff)(u^2 + k^2)
    => u(t) = k tan(arctan(u0 / k) - c k t / m_eff).
    """
    m_eff = (1.0 + rotating_factor) * mass_kg
    a_total = a + mass_kg * STANDARD_GRAVITY * np.sin(grade_rad)
    k = np.sqrt(4.0 * a_total * c - b * b) / (2.0 * c)
    u0 = v0 + b / (2.0 * c)
    return k * np.tan(np.arctan(u0 / k) - c * k * time / m_eff) - b / (2.0 * c)


def coastdown_log(v0: float = 125 / 3.6, v_end: float = 12 / 3.6, mass_kg: float = MASS_KG,
                  grade_rad: float = 0.0, direction: int = 0, seed: int | None = None,
                  speed_noise: float = 0.0, accel_bias: float = 0.0,
                  coefficients: tuple[float, float, float] = (A_N, B_N_PER_MPS, C_N_PER_MPS2)) -> pd.DataFrame:
    """A neutral coast-down from v0 to v_end [m/s], 2 s of cruise in gear 6 before it.

    ``direction`` -1 puts a U-turn into the lead-in (the finder then knows the travel sense);
    0 leaves the direction unknown, as for separate logs.
    """
    a, b, c = (coefficients[0] * mass_kg / MASS_KG, coefficients[1] * mass_kg / MASS_KG, coefficients[2])
    time = np.arange(0.0, 400.0, 1.0 / RATE_HZ)
    speed = coastdown_speed(time, v0, mass_kg, a, b, c, grade_rad)
    stop = int(np.argmax(speed < v_end))
    time, speed = time[:stop], speed[:stop]
    accel = np.gradient(speed, time) + STANDARD_GRAVITY * np.sin(grade_rad) + accel_bias
    rng = np.random.default_rng(seed) if seed is not None else None
    lead = np.arange(-2.0, 0.0, 1.0 / RATE_HZ)
    lead_frame = _frame(lead, np.full(lead.size, v0), 6, np.full(lead.size, accel[0]), torque=np.full(lead.size, 80.0),
                        yaw_rate=0.0)
    if direction == -1:  # a U-turn in the lead-in: the heading turns by pi within 0.5 s
        lead_frame.loc[lead_frame.index < -1.5, "yaw_rate"] = np.pi / 0.5
    frame = pd.concat([lead_frame, _frame(time, speed, 0, accel, rng=rng, speed_noise=speed_noise)])
    frame.index = pd.Index(np.round(frame.index.to_numpy() + 2.0, 6), name="time")
    return frame


def cruise_log(speeds_mps: list[float], gear: int, friction_N: float, mass_kg: float = MASS_KG,
               duration_s: float = 20.0, grade_rad: float = 0.0, torque_gain: float = 1.0,
               lockup: int = 1, seed: int | None = None, torque_noise: float = 0.0) -> pd.DataFrame:
    """Steady cruises at each speed [m/s] in ``gear`` with a known friction loss [N] (eq. 6 inverted)."""
    frames = []
    t0 = 0.0
    rng = np.random.default_rng(seed)
    r = SHEET.tire_effective_radius_m
    for speed in speeds_mps:
        time = t0 + np.arange(0.0, duration_s, 1.0 / RATE_HZ)
        road = (A_N + B_N_PER_MPS * speed) * mass_kg / MASS_KG + C_N_PER_MPS2 * speed**2
        force = road + friction_N + mass_kg * STANDARD_GRAVITY * np.sin(grade_rad)
        engine_speed = np.full(time.size, speed * SHEET.overall_ratio(gear) / r / (1.0 if lockup else 0.95))
        ratio_tc = 1.0 if lockup else float(SHEET.torque_ratio(0.95))
        torque = force * r / (ratio_tc * SHEET.overall_ratio(gear)) * torque_gain
        torque = torque + rng.normal(0.0, torque_noise, time.size)
        frames.append(_frame(time, np.full(time.size, speed), gear,
                             np.full(time.size, STANDARD_GRAVITY * np.sin(grade_rad)), torque, lockup,
                             engine_speed=engine_speed))
        # 3 s of braking between cruises so each is a separate segment.
        gap = t0 + duration_s + np.arange(0.0, 3.0, 1.0 / RATE_HZ)
        brake = _frame(gap, np.full(gap.size, speed), gear, np.zeros(gap.size), np.zeros(gap.size), lockup)
        brake["brake_switch"] = 1.0
        frames.append(brake)
        t0 += duration_s + 3.0
    return pd.concat(frames)


def constant_accel_log(gear: int, torques_nm: list[float], equivalent_mass_kg: float, friction_N: float,
                       mass_kg: float = MASS_KG, v0: float = 5.0, duration_s: float = 4.0,
                       torque_lag_s: float = 0.0, lockup: int = 1, lead_s: float = 3.0) -> pd.DataFrame:
    """Throttle steps in ``gear``: ``lead_s`` of steady cruise at v0, then constant engine torque.

    Speed follows (m + m_eq) dv/dt = F_drive - F_RL(v) - F_fric (eq. 7 with T_I = m_eq a_x r_eff),
    integrated at 100 Hz with explicit Euler; each run is followed by 2 s of braking.  The logged
    torque is the true one delayed by ``torque_lag_s`` [s].
    """
    r = SHEET.tire_effective_radius_m
    dt = 1.0 / RATE_HZ
    frames = []
    t0 = 0.0
    ratio = SHEET.overall_ratio(gear) / r

    def resist(v: float) -> float:
        return A_N * mass_kg / MASS_KG + B_N_PER_MPS * mass_kg / MASS_KG * v + C_N_PER_MPS2 * v * v + friction_N

    for torque in torques_nm:
        time = t0 + np.arange(0.0, lead_s + duration_s, dt)
        true_torque = np.where(time - t0 < lead_s, resist(v0) / ratio, torque)
        speed = np.empty(time.size)
        speed[0] = v0
        for i in range(1, time.size):
            v = speed[i - 1]
            speed[i] = v + dt * (true_torque[i - 1] * ratio - resist(v)) / (mass_kg + equivalent_mass_kg)
        accel = np.gradient(speed, time)
        logged = np.interp(time - torque_lag_s, time, true_torque)
        frames.append(_frame(time, speed, gear, accel, logged, lockup))
        gap = t0 + lead_s + duration_s + np.arange(0.0, 2.0, dt)
        brake = _frame(gap, np.linspace(speed[-1], v0, gap.size), gear, np.zeros(gap.size),
                       np.full(gap.size, 20.0), lockup)
        brake["brake_switch"] = 1.0
        frames.append(brake)
        t0 += lead_s + duration_s + 2.0
    return pd.concat(frames)
