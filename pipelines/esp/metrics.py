"""Judging a manoeuvre: pass/fail and why, and the per-case figures of merit."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from pipelines.esp.manoeuvres import LaneChangeCourse, Manoeuvre, completion_of_steer_s, course_of
from pipelines.esp.plant import PlantParameters
from pipelines.esp.simulation import SimulationResult

SPIN_SIDESLIP_RAD = math.radians(10.0)  # beyond ~10 deg of body sideslip a driver cannot recover (van Zanten 2000)
# sideslip rate above which the open-loop DLC fails: no standard gives one; the project's choice, about
# twice the peak rate of the unloaded car with ESP at 80 km/h, and reported in every row
SIDESLIP_RATE_LIMIT_RAD_S = math.radians(20.0)
YAW_RATIO_1S_LIMIT = 0.35  # FMVSS 126 S5.2.1: yaw rate 1.0 s after the completion of steer / peak
YAW_RATIO_175S_LIMIT = 0.20  # FMVSS 126 S5.2.2: at 1.75 s
LATERAL_DISPLACEMENT_MIN_M = 1.83  # FMVSS 126 S5.3, vehicles up to 3500 kg GVWR, for amplitudes >= 5A


@dataclass(frozen=True)
class CaseMetrics:
    """Figures of merit of one manoeuvre.

    Attributes:
        maneuver: manoeuvre name. passed: verdict. reason: why (the first failed criterion, or what passed).
        yaw_rate_rms_error_rad_s: RMS of r - r_ref [rad/s]. peak_sideslip_rad: max |beta| [rad].
        peak_lateral_deviation_m: max |y - course centre line| inside the course (DLC, ISO 3888-2),
            or the lateral displacement 1.07 s after the start of steer (sine with dwell) [m].
        brake_energy_J: energy dissipated by the brakes [J]. cones_hit: ISO 3888-2 cones touched.
        entry_speed_mps: [m/s]. exit_speed_mps: at the end of the record [m/s].
        yaw_rate_ratio_1s, yaw_rate_ratio_175s: sine with dwell, yaw rate 1.0 / 1.75 s after the
            completion of steer over the first peak [1].
        amplitude_rad: steering-wheel amplitude [rad]. lateral_offset_reached_m: open-loop DLC, the
            largest y before x = 45 m (the side lane) [m].
        peak_sideslip_rate_rad_s: max |d beta / dt| [rad/s]. final_heading_rad: yaw angle at the end [rad].
    """

    maneuver: str
    passed: bool
    reason: str
    yaw_rate_rms_error_rad_s: float
    peak_sideslip_rad: float
    peak_lateral_deviation_m: float
    brake_energy_J: float
    cones_hit: int = 0
    entry_speed_mps: float = float("nan")
    exit_speed_mps: float = float("nan")
    yaw_rate_ratio_1s: float = float("nan")
    yaw_rate_ratio_175s: float = float("nan")
    amplitude_rad: float = float("nan")
    lateral_offset_reached_m: float = float("nan")
    peak_sideslip_rate_rad_s: float = float("nan")
    final_heading_rad: float = float("nan")

    def to_dict(self) -> dict[str, object]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def cones_hit(result: SimulationResult, plant: PlantParameters, cones: np.ndarray) -> int:
    """Cones inside the body rectangle at any recorded instant (body centre at mid-wheelbase)."""
    return int(cones_hit_mask(result, plant, cones).sum())


def cones_hit_mask(result: SimulationResult, plant: PlantParameters, cones: np.ndarray) -> np.ndarray:
    """For each cone of ``cones`` (n x 2, x and y [m]): was it inside the body rectangle (length x width,
    centred at mid-wheelbase, yawed with the car) at any recorded instant [bool per cone]."""
    x = result.column("x")
    y = result.column("y")
    psi = result.column("yaw_angle")
    offset = 0.5 * plant.wheelbase_m - plant.front_axle_to_cg_m  # body centre ahead of the CG [m]
    cx = x + offset * np.cos(psi)
    cy = y + offset * np.sin(psi)
    dx = cones[None, :, 0] - cx[:, None]
    dy = cones[None, :, 1] - cy[:, None]
    along = dx * np.cos(psi)[:, None] + dy * np.sin(psi)[:, None]
    across = -dx * np.sin(psi)[:, None] + dy * np.cos(psi)[:, None]
    inside = (np.abs(along) <= 0.5 * plant.vehicle_length_m) & (np.abs(across) <= 0.5 * plant.vehicle_width_m)
    return np.asarray(inside.any(axis=0))


def brake_yaw_moment_N_m(result: SimulationResult, plant: PlantParameters) -> np.ndarray:
    """The yaw moment of the four brake torques about the CG [N m] per record, positive to the left:
    a wheel's brake force ``T / r_w`` acts backwards half a track width from the centre line, so
    ``M_z = ((T_fl - T_fr) t_f + (T_rl - T_rr) t_r) / (2 r_w)`` (the inverse of the controller's
    allocation ``T = |M_z| r_w / (t / 2)``; lateral forces and longitudinal load transfer not counted)."""
    front = (result.column("brake_fl") - result.column("brake_fr")) * plant.track_width_front_m
    rear = (result.column("brake_rl") - result.column("brake_rr")) * plant.track_width_rear_m
    return (front + rear) / (2.0 * plant.wheel_radius_m)


def side_lane_entry_m(plant: PlantParameters) -> float:
    """The lateral position of the CG [m] at which the body is fully inside the ISO 3888-2 side lane
    (its right edge plus half the vehicle width): what the open-loop DLC must reach before x = 45 m."""
    course = course_of("dlc", plant.vehicle_width_m)
    return course.side_lane_centre_m - 0.5 * course.side_width_m + 0.5 * plant.vehicle_width_m


def _course_deviation(result: SimulationResult, course: LaneChangeCourse) -> float:
    x = result.column("x")
    inside = (x >= 0.0) & (x <= course.length_m)
    if not inside.any():
        return float("nan")
    return float(np.max(np.abs(result.column("y")[inside] - course.centreline(x[inside]))))


def peak_sideslip_rate(result: SimulationResult) -> float:
    """max |d beta / dt| over the record [rad/s] (central differences on the recorded sideslip)."""
    t = result.column("time")
    if t.size < 3:
        return float("nan")
    return float(np.max(np.abs(np.gradient(result.column("sideslip"), t))))


def yaw_rate_ratios(result: SimulationResult, completion_of_steer_s: float) -> tuple[float, float]:
    """|r| at COS + 1.0 s and COS + 1.75 s over the peak |r| before COS [1] (FMVSS 126 S5.2 form); NaN
    when the run ended earlier."""
    t = result.column("time")
    r = result.column("yaw_rate")
    before = t <= completion_of_steer_s
    peak = float(np.max(np.abs(r[before]))) if before.any() else float("nan")
    ratios = []
    for after in (1.0, 1.75):
        ratios.append(abs(float(np.interp(completion_of_steer_s + after, t, r))) / peak
                      if t[-1] >= completion_of_steer_s + after and peak > 0 else float("nan"))
    return ratios[0], ratios[1]


def evaluate(result: SimulationResult, plant: PlantParameters, manoeuvre: Manoeuvre) -> CaseMetrics:
    """Pass/fail with the reason, and the metrics, of ``result`` for ``manoeuvre``.

    ISO 3888-1/-2 (driver): no spin (|beta| <= 10 deg), through the exit gate, no cone hit.
    Open-loop DLC, judged as FMVSS 126 judges the sine with dwell: the car reaches the ISO 3888-2
    side lane (fully inside it before x = 45 m: responsiveness), no spin, sideslip rate within
    :data:`SIDESLIP_RATE_LIMIT_RAD_S`, and the yaw rate decays after the completion of steer (<= 35 %
    of its peak at COS + 1.0 s, <= 20 % at COS + 1.75 s: lateral stability).  Where the car is
    10 s later is not judged (an open-loop steer gives no heading correction).
    """
    common: dict[str, Any] = dict(maneuver=manoeuvre.name, yaw_rate_rms_error_rad_s=result.yaw_rate_rms_error_rad_s,
                  peak_sideslip_rad=result.peak_sideslip_rad, brake_energy_J=result.brake_energy_J,
                  entry_speed_mps=manoeuvre.speed_mps, exit_speed_mps=float(result.column("vx")[-1]),
                  peak_sideslip_rate_rad_s=peak_sideslip_rate(result),
                  final_heading_rad=float(result.column("yaw_angle")[-1]))
    if manoeuvre.name == "sine-dwell":
        return _evaluate_sine_with_dwell(result, manoeuvre, common)
    course = course_of(manoeuvre.name, plant.vehicle_width_m)
    deviation = _course_deviation(result, course)
    x = result.column("x")
    y = result.column("y")
    spun = result.peak_sideslip_rad > SPIN_SIDESLIP_RAD
    spun_reason = f"spun: sideslip {math.degrees(result.peak_sideslip_rad):.1f} deg > 10 deg"
    if manoeuvre.name in ("iso3888-2", "iso3888-1"):
        hit = cones_hit(result, plant, course.cones())
        if spun:
            verdict, reason = False, spun_reason
        elif x[-1] < course.length_m:
            verdict, reason = False, f"did not reach the exit gate (stopped at x = {x[-1]:.1f} m)"
        elif hit:
            verdict, reason = False, f"{hit} cone(s) hit"
        else:
            verdict, reason = True, "no cone hit, no spin"
        return CaseMetrics(passed=verdict, reason=reason, peak_lateral_deviation_m=deviation, cones_hit=hit, **common)
    side_lane_entry = side_lane_entry_m(plant)
    first_half = x <= 45.0
    reached = float(np.max(y[first_half])) if first_half.any() else float(np.max(y))
    completion = manoeuvre.completion_of_steer_s
    ratio1, ratio175 = yaw_rate_ratios(result, completion) if math.isfinite(completion) else (math.nan, math.nan)
    rate = common["peak_sideslip_rate_rad_s"]
    if spun:
        verdict, reason = False, spun_reason
    elif reached < side_lane_entry:
        verdict, reason = False, (f"no lane change: lateral offset {reached:.2f} m < {side_lane_entry:.2f} m "
                                  f"(vehicle fully in the ISO 3888-2 side lane)")
    elif rate > SIDESLIP_RATE_LIMIT_RAD_S:
        verdict, reason = False, (f"sideslip rate {math.degrees(rate):.1f} deg/s > "
                                  f"{math.degrees(SIDESLIP_RATE_LIMIT_RAD_S):.0f} deg/s")
    elif not (ratio1 <= YAW_RATIO_1S_LIMIT):
        verdict, reason = False, f"yaw rate at COS+1.0 s is {100 * ratio1:.0f} % of its peak (> 35 %)"
    elif not (ratio175 <= YAW_RATIO_175S_LIMIT):
        verdict, reason = False, f"yaw rate at COS+1.75 s is {100 * ratio175:.0f} % of its peak (> 20 %)"
    else:
        verdict, reason = True, (f"reached {reached:.2f} m; yaw-rate ratios {100 * ratio1:.0f} % / "
                                 f"{100 * ratio175:.0f} %")
    return CaseMetrics(passed=verdict, reason=reason, peak_lateral_deviation_m=deviation,
                       amplitude_rad=manoeuvre.amplitude_rad, lateral_offset_reached_m=reached,
                       yaw_rate_ratio_1s=ratio1, yaw_rate_ratio_175s=ratio175, **common)


def _evaluate_sine_with_dwell(result: SimulationResult, manoeuvre: Manoeuvre, common: dict[str, Any]) -> CaseMetrics:
    """FMVSS 126 S5.2: yaw rate at COS + 1.0 s <= 35 % and at COS + 1.75 s <= 20 % of the first peak;
    S5.3: lateral displacement >= 1.83 m at BOS + 1.07 s (judged for amplitudes >= 5A; reported always)."""
    t = result.column("time")
    r = result.column("yaw_rate")
    y = result.column("y")
    bos = manoeuvre.begin_steer_s
    cos_time = completion_of_steer_s(bos)
    first = (t >= bos) & (t <= bos + 0.75 / 0.7)
    peak = float(np.max(np.abs(r[first]))) if first.any() else float("nan")
    r1 = float(np.interp(cos_time + 1.0, t, r)) if t[-1] >= cos_time + 1.0 else float("nan")
    r175 = float(np.interp(cos_time + 1.75, t, r)) if t[-1] >= cos_time + 1.75 else float("nan")
    ratio1 = abs(r1) / peak if peak > 0 else float("nan")
    ratio175 = abs(r175) / peak if peak > 0 else float("nan")
    displacement = float(np.interp(bos + 1.07, t, y)) if t[-1] >= bos + 1.07 else float("nan")
    if not math.isfinite(ratio1) or not math.isfinite(ratio175):
        verdict, reason = False, "run ended before COS + 1.75 s (vehicle stopped)"
    elif ratio1 > 0.35:
        verdict, reason = False, f"yaw rate at COS+1.0 s is {100 * ratio1:.0f} % of the first peak (> 35 %)"
    elif ratio175 > 0.20:
        verdict, reason = False, f"yaw rate at COS+1.75 s is {100 * ratio175:.0f} % of the first peak (> 20 %)"
    else:
        verdict, reason = True, f"yaw-rate ratios {100 * ratio1:.0f} % / {100 * ratio175:.0f} %"
    return CaseMetrics(passed=verdict, reason=reason, peak_lateral_deviation_m=displacement,
                       yaw_rate_ratio_1s=ratio1, yaw_rate_ratio_175s=ratio175,
                       amplitude_rad=manoeuvre.amplitude_rad, **common)
