"""The manoeuvres: the paper's open-loop double lane change, the ISO 3888-2 course with a driver,
and the FMVSS 126 / UN R140 sine with dwell (with the slowly increasing steer test that scales it).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from pipelines.esp.plant import PlantParameters
from pipelines.esp.simulation import SimulationResult, simulate

KPH = 1.0 / 3.6  # [m/s per km/h]
GRAVITY = 9.80665  # [m/s^2]


# ---------------------------------------------------------------- ISO 3888 courses
@dataclass(frozen=True)
class LaneChangeCourse:
    """ISO 3888-2:2011 obstacle-avoidance course or ISO 3888-1:2018 double lane change, from the vehicle width.

    ISO 3888-2: sections 12 / 13.5 / 11 / 12.5 / 12 m; lane widths 1.1 W + 0.25, W + 1 and
    1.3 W + 0.25 (at least 3 m); the side lane is offset 1 m to the left of lane 1's left edge,
    the exit lane is aligned with lane 1's right edge.
    ISO 3888-1: sections 15 / 30 / 25 / 25 / 15 m; lane widths 1.1 W + 0.25, 1.2 W + 0.25 and
    1.3 W + 0.25; the side lane's right edge 3.5 m left of lane 1's centre line, the exit lane
    aligned with lane 1's right edge (the layout of Project Chrono's ISO3888 helper,
    ``demo_VEH_HMMWV_DoubleLaneChange``).  x = 0 at the entry gate [m].

    Attributes:
        vehicle_width_m: W [m]. standard: ``iso3888-2`` or ``iso3888-1``.
        entry_width_m, side_width_m, exit_width_m: lane widths [m].
        side_lane_centre_m, exit_lane_centre_m: lateral positions of the lane centres [m].
    """

    vehicle_width_m: float
    standard: str = "iso3888-2"

    def __post_init__(self) -> None:
        if self.standard not in ("iso3888-2", "iso3888-1"):
            raise ValueError(f"unknown lane-change standard {self.standard!r}; expected iso3888-2 or iso3888-1")

    @property
    def entry_width_m(self) -> float:
        return 1.1 * self.vehicle_width_m + 0.25

    @property
    def side_width_m(self) -> float:
        if self.standard == "iso3888-1":
            return 1.2 * self.vehicle_width_m + 0.25
        return self.vehicle_width_m + 1.0

    @property
    def exit_width_m(self) -> float:
        if self.standard == "iso3888-1":
            return 1.3 * self.vehicle_width_m + 0.25
        return max(1.3 * self.vehicle_width_m + 0.25, 3.0)

    @property
    def side_lane_centre_m(self) -> float:
        if self.standard == "iso3888-1":
            return 3.5 + 0.5 * self.side_width_m
        return 0.5 * self.entry_width_m + 1.0 + 0.5 * self.side_width_m

    @property
    def exit_lane_centre_m(self) -> float:
        return -0.5 * self.entry_width_m + 0.5 * self.exit_width_m

    @property
    def section_x_m(self) -> tuple[float, float, float, float, float, float]:
        """Start and end of the entry, side and exit lanes along x [m]."""
        if self.standard == "iso3888-1":
            return (0.0, 15.0, 45.0, 70.0, 95.0, 110.0)
        return (0.0, 12.0, 25.5, 36.5, 49.0, 61.0)

    @property
    def length_m(self) -> float:
        return self.section_x_m[-1]

    # sections: (x_start, x_end, centre, width)
    def lanes(self) -> tuple[tuple[float, float, float, float], ...]:
        x = self.section_x_m
        return ((x[0], x[1], 0.0, self.entry_width_m),
                (x[2], x[3], self.side_lane_centre_m, self.side_width_m),
                (x[4], x[5], self.exit_lane_centre_m, self.exit_width_m))

    def cones(self, spacing_m: float = 2.0) -> np.ndarray:
        """Cone positions (x, y) [m] along both edges of each lane section, about ``spacing_m`` apart."""
        points = []
        for x0, x1, centre, width in self.lanes():
            n = max(round((x1 - x0) / spacing_m), 1)
            for x in np.linspace(x0, x1, n + 1):
                points.append((x, centre - 0.5 * width))
                points.append((x, centre + 0.5 * width))
        return np.array(points)

    def centreline(self, x_m: np.ndarray) -> np.ndarray:
        """Lateral position of the course's centre line [m]: lane centres joined by cosine ramps over the gaps."""
        lanes = self.lanes()
        return _ramped_path(np.asarray(x_m, dtype=float),
                            ((lanes[0][1], lanes[1][0], lanes[0][2], lanes[1][2]),
                             (lanes[1][1], lanes[2][0], lanes[1][2], lanes[2][2])))

    def driver_path(self, x_m: np.ndarray, front_length_m: float, rear_length_m: float,
                    margin_m: float = 0.15, body_fraction: float = 0.25) -> np.ndarray:
        """The line a driver aims the CG at [m]: the move starts once ``body_fraction`` of the body
        behind the CG has left a lane and ends that much of the front before the next (the body
        yaws, so the rear corner trails inside), and keeps to the side of each lane that shortens
        the next move (``margin_m`` from the cones).  front/rear_length_m: body extent ahead of /
        behind the CG [m]."""
        entry_y, side_y, exit_y = self.lane_levels(margin_m)
        lanes = self.lanes()
        rear = body_fraction * rear_length_m
        front = body_fraction * front_length_m
        first = (lanes[0][1] + rear, lanes[1][0] - front, entry_y, side_y)
        second = (lanes[1][1] + rear, lanes[2][0] - front, side_y, exit_y)
        return _ramped_path(np.asarray(x_m, dtype=float), (first, second))

    def lane_levels(self, margin_m: float = 0.15) -> tuple[float, float, float]:
        """The CG's lateral positions in the entry, side and exit lanes [m]: at the side nearer the next
        lane, ``margin_m`` from its cones."""
        lanes = self.lanes()
        half = 0.5 * self.vehicle_width_m + margin_m
        return (lanes[0][2] + max(0.5 * lanes[0][3] - half, 0.0), lanes[1][2] - max(0.5 * lanes[1][3] - half, 0.0),
                lanes[2][2] + max(0.5 * lanes[2][3] - half, 0.0))


def body_clears(path_x: np.ndarray, path_y: np.ndarray, edges: np.ndarray, front_length_m: float,
                rear_length_m: float, half_width_m: float) -> bool:
    """Whether the body rectangle (``front``/``rear_length_m`` ahead of / behind the CG, ``half_width_m``
    either side), yawed along the path's heading at every point of (path_x, path_y), keeps every
    lane-edge point of ``edges`` (n x 2) outside it [m]."""
    heading = np.arctan(np.gradient(path_y, path_x))
    centre = 0.5 * (front_length_m - rear_length_m)
    cx = path_x + centre * np.cos(heading)
    cy = path_y + centre * np.sin(heading)
    dx = edges[None, :, 0] - cx[:, None]
    dy = edges[None, :, 1] - cy[:, None]
    along = dx * np.cos(heading)[:, None] + dy * np.sin(heading)[:, None]
    across = -dx * np.sin(heading)[:, None] + dy * np.cos(heading)[:, None]
    inside = (np.abs(along) <= 0.5 * (front_length_m + rear_length_m)) & (np.abs(across) <= half_width_m)
    return not bool(inside.any())


@functools.lru_cache(maxsize=64)
def planned_ramps(vehicle_width_m: float, standard: str, front_length_m: float, rear_length_m: float,
                  margin_m: float) -> tuple[tuple[float, float, float, float], ...]:
    """The two longest cone-clearing lane-change ramps (x_start, x_end, y_from, y_to) [m]: what bounds the
    course's speed for any driver (:func:`course_speed_limit_mps`); the driver's own line is
    :meth:`LaneChangeCourse.driver_path`.

    Each ramp is the longest cosine ramp between the lane levels (:meth:`LaneChangeCourse.lane_levels`)
    whose body, yawed along the path, clears the edges of the two lanes it joins by ``margin_m``
    (grid search, 0.25 m): the longest ramp has the smallest peak curvature ``pi^2 dy / (2 l^2)``,
    i.e. the lowest lateral acceleration at a given speed.  A yawed body may start turning while its
    rear is still in the lane behind (the rear swings away from the inner cones), which a ramp
    between the lane ends alone does not use.
    """
    course = LaneChangeCourse(vehicle_width_m, standard)
    lanes = course.lanes()
    levels = course.lane_levels(margin_m)
    half = 0.5 * vehicle_width_m + 0.5 * margin_m  # the levels keep margin_m; the check asks for half of it
    ramps: list[tuple[float, float, float, float]] = []
    earliest = lanes[0][0]
    step = 0.5
    for k in range(2):
        behind, ahead = lanes[k], lanes[k + 1]
        edges = _lane_edges((behind, ahead), spacing_m=0.25)
        starts = np.arange(max(earliest, behind[0]), behind[1] + rear_length_m + 1e-9, step)
        ends = np.arange(ahead[0] - front_length_m, ahead[1] + 1e-9, step)
        gap_centre = 0.5 * (behind[1] + ahead[0])
        candidates = sorted(((float(a), float(b)) for a in starts for b in ends if b - a > 1.0),
                            key=lambda ab: (-(ab[1] - ab[0]), abs(0.5 * (ab[0] + ab[1]) - gap_centre)))
        best = (behind[1] + rear_length_m, ahead[0] - front_length_m)  # if none clears: between the lane ends
        for x0, x1 in candidates:
            px = np.arange(x0 - rear_length_m - 1.0, x1 + front_length_m + 1.0 + 1e-9, 0.25)
            py = _ramped_path(px, ((x0, x1, levels[k], levels[k + 1]),))
            near = edges[(edges[:, 0] >= px[0] - front_length_m) & (edges[:, 0] <= px[-1] + rear_length_m)]
            if body_clears(px, py, near, front_length_m, rear_length_m, half):
                best = (x0, x1)
                break
        ramps.append((best[0], best[1], levels[k], levels[k + 1]))
        earliest = best[1]
    return tuple(ramps)


def course_speed_limit_mps(vehicle_width_m: float, standard: str, front_length_m: float, rear_length_m: float,
                           lateral_acceleration_mps2: float, margin_m: float = 0.15) -> float:
    """The highest speed at which the CG can follow the :func:`planned_ramps` line with a peak lateral
    acceleration of ``lateral_acceleration_mps2`` [m/s]: a cosine ramp of length l and offset dy has peak
    curvature ``pi^2 dy / (2 l^2)``, so ``v = sqrt(a_y / kappa_max)`` (kinematic, no sideslip)."""
    ramps = planned_ramps(vehicle_width_m, standard, round(front_length_m, 6), round(rear_length_m, 6),
                          round(margin_m, 6))
    curvature = max(math.pi**2 * abs(y1 - y0) / (2.0 * (x1 - x0) ** 2) for x0, x1, y0, y1 in ramps)
    return math.sqrt(lateral_acceleration_mps2 / curvature)


def _lane_edges(lanes: tuple[tuple[float, float, float, float], ...], spacing_m: float) -> np.ndarray:
    points = []
    for x0, x1, centre, width in lanes:
        for x in np.linspace(x0, x1, max(round((x1 - x0) / spacing_m), 1) + 1):
            points.append((x, centre - 0.5 * width))
            points.append((x, centre + 0.5 * width))
    return np.array(points)


def _ramped_path(x: np.ndarray, ramps: tuple[tuple[float, float, float, float], ...]) -> np.ndarray:
    """y(x) holding each level and moving between them by a cosine ramp (x_start, x_end, y_from, y_to)."""
    y = np.full_like(x, ramps[0][2])
    for x0, x1, y0, y1 in ramps:
        ramp = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
        y = np.where(x >= x0, y0 + (y1 - y0) * 0.5 * (1.0 - np.cos(np.pi * ramp)), y)
    return y


# ---------------------------------------------------------------- manoeuvre specifications
@dataclass(frozen=True)
class Manoeuvre:
    """A manoeuvre ready to simulate.

    Attributes:
        name: ``dlc``, ``iso3888-2``, ``sine-dwell``, ``sis``.
        speed_mps: entry speed [m/s]. duration_s: [s]. road_friction: mu [1].
        steer_profile: steering-wheel angle per 1 ms step [rad] (open loop) or None (driver).
        start_x_m: initial x of the vehicle relative to the course entry [m].
        amplitude_rad: sine-with-dwell amplitude [rad]; begin_steer_s: its start [s].
        completion_of_steer_s: when the open-loop steering returns to zero for good [s] (NaN: driver).
    """

    name: str
    speed_mps: float
    duration_s: float
    road_friction: float = 0.9
    steer_profile: np.ndarray | None = None
    start_x_m: float = 0.0
    amplitude_rad: float = 0.0
    begin_steer_s: float = 0.0
    completion_of_steer_s: float = float("nan")


def double_lane_change_profile(amplitude_rad: float = math.radians(120.0), period_s: float = 2.0,
                               hold_s: float = 1.0, start_s: float = 1.0, duration_s: float = 10.0,
                               dt: float = 1e-3) -> np.ndarray:
    """Open-loop double lane change: one full sine period of ``amplitude_rad`` to the left, a
    straight hold, one full sine period back (the paper's +/-120 deg steering-wheel input, sec. 5).

    The paper gives amplitude, speed and friction, not timing: a 2 s period moves a car by
    about the ISO 3888-2 side-lane offset at 80 km/h in the linear range.  Returns rad per step.
    """
    t = np.arange(round(duration_s / dt) + 1) * dt
    steer = np.zeros_like(t)
    first = (t >= start_s) & (t < start_s + period_s)
    steer[first] = amplitude_rad * np.sin(2 * np.pi * (t[first] - start_s) / period_s)
    second_start = start_s + period_s + hold_s
    second = (t >= second_start) & (t < second_start + period_s)
    steer[second] = -amplitude_rad * np.sin(2 * np.pi * (t[second] - second_start) / period_s)
    return steer


def paper_double_lane_change(speed_mps: float = 80 * KPH, road_friction: float = 0.9,
                             amplitude_rad: float = math.radians(120.0), period_s: float = 2.0,
                             hold_s: float = 1.0) -> Manoeuvre:
    """The paper's test: mu 0.9, 80 km/h, +/-120 deg steering wheel, open loop (sec. 5).

    ``period_s`` / ``hold_s``: the sine period and the straight hold between the two lane changes
    [s] (the paper gives neither).  The run lasts until 2.5 s after the completion of steer."""
    lead_m = speed_mps * 1.0 - 12.0  # the first steer (t = 1 s) starts at the entry lane's end
    completion = 1.0 + 2.0 * period_s + hold_s
    duration = max(10.0, completion + 2.5)
    return Manoeuvre(name="dlc", speed_mps=speed_mps, duration_s=duration, road_friction=road_friction,
                     steer_profile=double_lane_change_profile(amplitude_rad, period_s, hold_s, duration_s=duration),
                     start_x_m=-lead_m, amplitude_rad=amplitude_rad, completion_of_steer_s=completion)


def iso3888_2(speed_mps: float = 80 * KPH, road_friction: float = 0.9) -> Manoeuvre:
    """ISO 3888-2 with the path-following driver: 30 m run-up at the entry speed held, throttle released
    at the entry gate (ISO 3888-2:2011 Annex A), coasting through the course."""
    return Manoeuvre(name="iso3888-2", speed_mps=speed_mps, duration_s=(30.0 + 100.0) / speed_mps,
                     road_friction=road_friction, start_x_m=-30.0)


def iso3888_1(speed_mps: float = 80 * KPH, road_friction: float = 0.9) -> Manoeuvre:
    """ISO 3888-1 double lane change with the path-following driver: 30 m run-up at the entry speed held,
    throttle released at the entry gate, coasting through the course."""
    return Manoeuvre(name="iso3888-1", speed_mps=speed_mps, duration_s=(30.0 + 150.0) / speed_mps,
                     road_friction=road_friction, start_x_m=-30.0)


def course_of(manoeuvre_name: str, vehicle_width_m: float) -> LaneChangeCourse:
    """The ISO 3888 course a manoeuvre is judged on (the open-loop DLC: the ISO 3888-2 lanes)."""
    return LaneChangeCourse(vehicle_width_m, "iso3888-1" if manoeuvre_name == "iso3888-1" else "iso3888-2")


def sine_with_dwell_profile(amplitude_rad: float, begin_steer_s: float = 0.5, duration_s: float = 5.0,
                            frequency_hz: float = 0.7, dwell_s: float = 0.5, dt: float = 1e-3) -> np.ndarray:
    """FMVSS 126 S7.9 / UN R140 Annex 3 sine with dwell: 0.7 Hz sine, 500 ms dwell at the second peak.

    Left first (positive); the steer completes at begin + 1/f + dwell [s].  Returns rad per step.
    """
    t = np.arange(round(duration_s / dt) + 1) * dt - begin_steer_s
    period = 1.0 / frequency_hz
    steer = np.zeros_like(t)
    first = (t >= 0) & (t < 0.75 * period)
    steer[first] = amplitude_rad * np.sin(2 * np.pi * frequency_hz * t[first])
    dwell = (t >= 0.75 * period) & (t < 0.75 * period + dwell_s)
    steer[dwell] = -amplitude_rad
    last = (t >= 0.75 * period + dwell_s) & (t < period + dwell_s)
    steer[last] = amplitude_rad * np.sin(2 * np.pi * frequency_hz * (t[last] - dwell_s))
    return steer


def completion_of_steer_s(begin_steer_s: float = 0.5, frequency_hz: float = 0.7, dwell_s: float = 0.5) -> float:
    return begin_steer_s + 1.0 / frequency_hz + dwell_s


def sine_with_dwell(amplitude_rad: float, speed_mps: float = 80 * KPH, road_friction: float = 0.9) -> Manoeuvre:
    return Manoeuvre(name="sine-dwell", speed_mps=speed_mps, duration_s=completion_of_steer_s() + 2.0,
                     road_friction=road_friction, steer_profile=sine_with_dwell_profile(amplitude_rad, duration_s=
                                                                                        completion_of_steer_s() + 2.0),
                     amplitude_rad=amplitude_rad, begin_steer_s=0.5)


def slowly_increasing_steer_amplitude(plant: PlantParameters, controller: np.ndarray, speed_mps: float = 80 * KPH,
                                      road_friction: float = 0.9, rate_rad_s: float = math.radians(13.5)) -> float:
    """A of FMVSS 126 S7.6: steering-wheel angle giving 0.3 g in a 13.5 deg/s ramp at 80 km/h [rad].

    The standard fits SWA on a_y by linear regression over 0.1-0.375 g; speed is held here (the
    standard keeps 80 +/- 2 km/h).
    """
    duration = 8.0
    t = np.arange(round(duration / 1e-3) + 1) * 1e-3
    profile = np.clip(t - 0.5, 0.0, None) * rate_rad_s
    result = simulate(plant, controller, speed_mps, duration, road_friction=road_friction, steer_profile=profile,
                      speed_target_mps=speed_mps)
    ay = result.column("lateral_acceleration")
    swa = result.column("steering_wheel_angle")
    window = (ay > 0.1 * GRAVITY) & (ay < 0.375 * GRAVITY)
    if window.sum() < 10:
        raise ValueError("slowly increasing steer did not reach 0.1-0.375 g")
    slope, intercept = np.polyfit(ay[window], swa[window], 1)
    return float(slope * 0.3 * GRAVITY + intercept)


def sine_with_dwell_amplitudes(a_rad: float) -> list[float]:
    """The FMVSS 126 S7.9.4 series [rad]: 1.5A in 0.5A steps up to the greater of 6.5A and 270 deg
    (the last run at exactly 270 deg when 6.5A is smaller); when a step exceeds 300 deg, the
    final run is 300 deg."""
    final = max(6.5 * a_rad, math.radians(270.0))
    amplitudes = []
    factor = 1.5
    while factor * a_rad < final - 1e-9:
        amplitudes.append(factor * a_rad)
        factor += 0.5
    amplitudes.append(final)
    cap = math.radians(300.0)
    if amplitudes[-1] > cap or any(a > cap for a in amplitudes):
        amplitudes = [a for a in amplitudes if a < cap] + [cap]
    return amplitudes


def run(plant: PlantParameters, controller: np.ndarray, manoeuvre: Manoeuvre,
        driver: np.ndarray | None = None, body_fraction: float = 0.25) -> SimulationResult:
    """Simulate a manoeuvre on ``plant`` with ``controller``; x is shifted to the course frame."""
    if manoeuvre.steer_profile is None:
        course = course_of(manoeuvre.name, plant.vehicle_width_m)
        path_x = np.arange(-200.0, 400.0, 0.5)
        overhang = 0.5 * (plant.vehicle_length_m - plant.wheelbase_m)
        path = (path_x - manoeuvre.start_x_m,
                course.driver_path(path_x, plant.front_axle_to_cg_m + overhang, plant.rear_axle_to_cg_m + overhang,
                                   body_fraction=body_fraction))
        result = simulate(plant, controller, manoeuvre.speed_mps, manoeuvre.duration_s,
                          road_friction=manoeuvre.road_friction, path=path,
                          driver=driver if driver is not None else DEFAULT_DRIVER,
                          speed_target_mps=manoeuvre.speed_mps, release_at_x_m=-manoeuvre.start_x_m)
    else:
        result = simulate(plant, controller, manoeuvre.speed_mps, manoeuvre.duration_s,
                          road_friction=manoeuvre.road_friction, steer_profile=manoeuvre.steer_profile)
    records = result.records.copy()
    records[:, 1] += manoeuvre.start_x_m
    return SimulationResult(records=records, brake_energy_J=result.brake_energy_J,
                            yaw_rate_squared_error_integral=result.yaw_rate_squared_error_integral,
                            duration_s=result.duration_s, peak_sideslip_rad=result.peak_sideslip_rad,
                            peak_lateral_acceleration_mps2=result.peak_lateral_acceleration_mps2)


# The closed-loop driver (:func:`pipelines.esp.simulation.preview_driver_steer`): preview time [s],
# neuromuscular lag [s], max steering-wheel rate [rad/s], min preview [m], understeer gradient of the
# feed-forward [rad/(m/s^2)] (a driver who knows the unloaded car: about its nominal gradient), lateral
# gain [1], heading gain [1], feed-forward preview T_0 [s] and its growth with speed T_1 [s^2/m].
# Tuned once, on the unloaded car without ESP on ISO 3888-1 (grid over preview 0.4-1.5 s, gains,
# feed-forward timing; docs/esp.md), then fixed for every case; lag 0.1 s and 800 deg/s: a trained
# test driver (MacAdam 1981: preview 0.5-1 s, lag 0.1-0.2 s).  The grid's best heading gain is 0:
# the lateral error is taken at the preview point along the current heading, so it already holds
# the heading error (e_y(d) = e_y + d e_psi).
DEFAULT_DRIVER = np.array([0.8, 0.1, math.radians(800.0), 5.0, 0.0038, 0.1, 0.0, 0.0, 0.0125])
# the slots of the car-specific feed-forward (understeer gradient, T_0, T_1), which a driver adapted
# to another car changes (:mod:`pipelines.esp.driver`)
D_UNDERSTEER_GRADIENT, D_FEED_FORWARD_T0, D_FEED_FORWARD_T1 = 4, 7, 8
