"""The ESP study: every manoeuvre x load x {no ESP, ESP nominal, ESP with LAC}, judged over the whole
speed range, and LAC's effect decided per manoeuvre and load.  The library entry point of
``pipelines esp --matrix`` and of the report: :func:`run_esp_study` returns an :class:`EspStudy`.

Pass bands: every entry speed of the grid (default 40-120 km/h in 2 km/h steps) is run and the
passing speeds are given as ranges (pass/fail need not be monotonic in speed).  The sine with dwell
is run at the FMVSS 126 amplitude series of the vehicle *without* ESP at that load, so the three
cases of a load are compared at the same amplitudes, each amplitude's metrics reported.

LAC's effect (:func:`lac_effect`), ESP with LAC against ESP with the nominal model, in order:
1. the width of the pass band [km/h] (lane changes) or the number of passing amplitudes (sine with
   dwell), if they differ by more than one grid step / one amplitude;
2. the verdict at the study speed;
3. the peak sideslip [deg] at the study speed (lane changes: if it differs by more than 0.5 deg) or
   the smallest lateral displacement at >= 5A [m] (sine with dwell: more than 0.05 m).
The first that differs decides; if none does, the effect is ``same``.
Before these: when no run of any case passes (lane changes: every case fails at every speed of the
grid, or at the study speed without the sweeps; sine with dwell: every case fails every amplitude),
the effect is ``undecided``: a test nobody passes says the course or the driver limits, not the ESP, so
it is no evidence for a pass/fail comparison; its metrics stay in ``with_lac`` / ``without_lac`` (peak
sideslip [deg]) and it does not enter the headline of :func:`lac_verdict`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from calib.vehicle import VehicleDataSheet
from pipelines.esp import manoeuvres
from pipelines.esp.controller import DEFAULT_SETTINGS, EspSettings, controller_array
from pipelines.esp.driver import DRIVERS, driver_for
from pipelines.esp.lac import ControllerSetting, LoadAdaptiveControl
from pipelines.esp.metrics import LATERAL_DISPLACEMENT_MIN_M, CaseMetrics, cones_hit_mask, evaluate
from pipelines.esp.plant import ExtraLoad, PlantParameters
from pipelines.esp.simulation import SimulationResult
from pipelines.esp.table import GainTable

STUDY_MANOEUVRES = ("dlc", "iso3888-1", "iso3888-2", "sine-dwell")
CASES = ("no_esp", "esp_nominal", "esp_lac")
CLOSED_LOOP_MANOEUVRES = ("iso3888-1", "iso3888-2")
DEFAULT_SPEEDS_KMH = tuple(float(v) for v in np.arange(40.0, 120.0 + 1e-9, 2.0))


# ---------------------------------------------------------------- results
@dataclass(frozen=True)
class AmplitudeResult:
    """One sine-with-dwell run. amplitude_deg [deg], amplitude_factor: in units of A [1],
    yaw_rate_ratio_1s / _175s [1], lateral_displacement_m: at BOS + 1.07 s [m],
    peak_sideslip_deg [deg], brake_energy_kJ [kJ]."""

    amplitude_deg: float
    amplitude_factor: float
    passed: bool
    reason: str
    yaw_rate_ratio_1s: float
    yaw_rate_ratio_175s: float
    lateral_displacement_m: float
    peak_sideslip_deg: float
    brake_energy_kJ: float

    def to_dict(self) -> dict[str, Any]:
        return _clean(self.__dict__)


@dataclass(frozen=True)
class StudyCase:
    """One manoeuvre, load and case.

    Attributes:
        manoeuvre: ``dlc``, ``iso3888-1``, ``iso3888-2``, ``sine-dwell``. extra_load_kg: [kg].
        case: ``no_esp``, ``esp_nominal`` (ESP, nominal model whatever the load), ``esp_lac``.
        passed, reason: the verdict at the study speed (sine with dwell: over all amplitudes).
        pass_band_kmh: passing entry speeds as [from, to] ranges [km/h] (lane changes only).
        peak_sideslip_deg [deg], brake_energy_kJ [kJ]: at the study speed (sine with dwell: the largest
            amplitude). peak_sideslip_rate_deg_s [deg/s]. cones_hit: ISO courses at the study speed.
        lateral_offset_reached_m: open-loop DLC, the largest y before x = 45 m [m].
        yaw_rate_rms_error_rad_s: rms(r - r_ref) against the case's own reference [rad/s] (not
            comparable across cases: each case has its own reference).
        reference_mass_kg, characteristic_speed_mps: what the ESP assumed (None without ESP).
        amplitudes: sine with dwell, every amplitude's metrics.  amplitude_a_deg: A [deg].
    """

    manoeuvre: str
    extra_load_kg: float
    case: str
    passed: bool
    reason: str
    pass_band_kmh: tuple[tuple[float, float], ...] = ()
    peak_sideslip_deg: float = float("nan")
    brake_energy_kJ: float = float("nan")
    peak_sideslip_rate_deg_s: float = float("nan")
    cones_hit: int = 0
    lateral_offset_reached_m: float = float("nan")
    yaw_rate_rms_error_rad_s: float = float("nan")
    reference_mass_kg: float | None = None
    characteristic_speed_mps: float | None = None
    amplitudes: tuple[AmplitudeResult, ...] = ()
    amplitude_a_deg: float = float("nan")

    @property
    def pass_band_width_kmh(self) -> float:
        """Total width of the pass band [km/h] (a single passing speed counts as 0)."""
        return float(sum(b - a for a, b in self.pass_band_kmh))

    def to_dict(self) -> dict[str, Any]:
        row = _clean({k: v for k, v in self.__dict__.items() if k not in ("amplitudes", "pass_band_kmh")})
        row["pass_band_kmh"] = [[a, b] for a, b in self.pass_band_kmh]
        if self.manoeuvre == "sine-dwell":
            row["amplitudes"] = [a.to_dict() for a in self.amplitudes]
        else:
            row.pop("amplitude_a_deg", None)
        return row


@dataclass(frozen=True)
class LacEffect:
    """LAC's effect on one manoeuvre and load: effect ``better|same|worse|undecided``, the deciding
    metric (for ``undecided``: why) and its values with and without LAC (both ESP on)."""

    manoeuvre: str
    extra_load_kg: float
    effect: str
    deciding_metric: str
    with_lac: Any
    without_lac: Any

    def to_dict(self) -> dict[str, Any]:
        return _clean(self.__dict__)


@dataclass(frozen=True)
class LaneChangeTraces:
    """The three cases of one closed-loop lane change and load, run at the speed where ESP nominal and ESP
    with LAC differ (:func:`trace_speed_kmh`), for the figure that shows why.

    Attributes:
        manoeuvre, extra_load_kg [kg], speed_kmh: the entry speed of the runs [km/h].
        plant: the loaded test vehicle. cones: the course's cones (n x 2) [m].
        simulations, metrics: per case (``no_esp``, ``esp_nominal``, ``esp_lac``).
        cones_hit: per case, which cones of ``cones`` the body touched [bool per cone].
    """

    manoeuvre: str
    extra_load_kg: float
    speed_kmh: float
    plant: PlantParameters
    cones: np.ndarray
    simulations: dict[str, SimulationResult]
    metrics: dict[str, CaseMetrics]
    cones_hit: dict[str, np.ndarray]


@dataclass(frozen=True)
class EspStudy:
    """The study's outcome.  ``to_dict()`` is exactly the ``pipelines esp --matrix --json`` document
    (``cases``, ``lac_effect``); ``simulations`` holds the run at the study speed of each
    (manoeuvre, load, case) for the figures (sine with dwell: the largest amplitude); ``traces`` the
    closed-loop lane changes at the speed where LAC and the nominal ESP differ (:class:`LaneChangeTraces`);
    ``driver``: the closed-loop driver (``fixed`` or ``adapted``, :mod:`pipelines.esp.driver`)."""

    cases: tuple[StudyCase, ...]
    lac_effect: tuple[LacEffect, ...]
    speed_kmh: float
    road_friction: float
    load_behind_rear_axle_m: float
    speeds_kmh: tuple[float, ...]
    vehicle_width_m: float = float("nan")
    simulations: dict[tuple[str, float, str], SimulationResult] = field(default_factory=dict, compare=False,
                                                                         repr=False)
    settings: dict[tuple[float, str], ControllerSetting | None] = field(default_factory=dict, compare=False,
                                                                          repr=False)
    traces: dict[tuple[str, float], LaneChangeTraces] = field(default_factory=dict, compare=False, repr=False)
    driver: str = "fixed"

    def to_dict(self) -> dict[str, Any]:
        return {"cases": [c.to_dict() for c in self.cases], "lac_effect": [e.to_dict() for e in self.lac_effect]}

    def case(self, manoeuvre: str, extra_load_kg: float, case: str) -> StudyCase:
        for c in self.cases:
            if c.manoeuvre == manoeuvre and c.extra_load_kg == extra_load_kg and c.case == case:
                return c
        raise KeyError(f"no case {manoeuvre} / {extra_load_kg:g} kg / {case}")


def _clean(values: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for key, value in values.items():
        if isinstance(value, float | np.floating):
            value = float(value)
            value = None if not math.isfinite(value) else round(value, 6)
        elif isinstance(value, np.integer | np.bool_):
            value = value.item()
        out[key] = value
    return out


# ---------------------------------------------------------------- running
def pass_bands(speeds_kmh: Sequence[float], passed: Sequence[bool]) -> tuple[tuple[float, float], ...]:
    """Contiguous runs of passing speeds as (from, to) [km/h]."""
    bands: list[tuple[float, float]] = []
    start: float | None = None
    previous = float("nan")
    for speed, ok in zip(speeds_kmh, passed, strict=True):
        if ok and start is None:
            start = float(speed)
        if not ok and start is not None:
            bands.append((start, previous))
            start = None
        previous = float(speed)
    if start is not None:
        bands.append((start, previous))
    return tuple(bands)


def manoeuvre_at(name: str, speed_mps: float, road_friction: float, amplitude_rad: float = 0.0,
                 period_s: float = 2.0, hold_s: float = 1.0) -> manoeuvres.Manoeuvre:
    """The manoeuvre ``name`` at an entry speed [m/s] and friction [1]."""
    if name == "dlc":
        return manoeuvres.paper_double_lane_change(speed_mps, road_friction, amplitude_rad or math.radians(120.0),
                                                   period_s, hold_s)
    if name == "iso3888-2":
        return manoeuvres.iso3888_2(speed_mps, road_friction)
    if name == "iso3888-1":
        return manoeuvres.iso3888_1(speed_mps, road_friction)
    if name == "sine-dwell":
        return manoeuvres.sine_with_dwell(amplitude_rad, speed_mps, road_friction)
    raise ValueError(f"unknown manoeuvre {name!r}; expected one of {', '.join(STUDY_MANOEUVRES)}")


def _run_one(plant: PlantParameters, controller: np.ndarray, man: manoeuvres.Manoeuvre,
             driver: np.ndarray | None = None) -> tuple[CaseMetrics, SimulationResult]:
    result = manoeuvres.run(plant, controller, man, driver=driver)
    return evaluate(result, plant, man), result


def _speed_sweep(plant: PlantParameters, controller: np.ndarray, name: str, speeds_kmh: Sequence[float],
                 road_friction: float, driver: np.ndarray | None = None) -> list[bool]:
    """Pass/fail at each entry speed [km/h] (a pool task)."""
    return [_run_one(plant, controller, manoeuvre_at(name, v / 3.6, road_friction), driver)[0].passed
            for v in speeds_kmh]


def trace_speed_kmh(speeds_kmh: Sequence[float], nominal_passed: Sequence[bool], lac_passed: Sequence[bool],
                    study_speed_kmh: float) -> float:
    """The entry speed [km/h] at which to show why ESP nominal and ESP with LAC differ: of the contiguous
    runs of grid speeds where one passes and the other fails, the one nearest ``study_speed_kmh``, and
    its middle speed (the upper one of two); ``study_speed_kmh`` when they never differ."""
    differ = [a != b for a, b in zip(nominal_passed, lac_passed, strict=True)]
    runs = pass_bands(speeds_kmh, differ)
    if not runs:
        return float(study_speed_kmh)
    start, end = min(runs, key=lambda run: min(abs(run[0] - study_speed_kmh), abs(run[1] - study_speed_kmh)))
    inside = [float(v) for v in speeds_kmh if start <= v <= end]
    return inside[len(inside) // 2]


def sine_with_dwell_series(plant: PlantParameters, controller: np.ndarray, amplitude_a_rad: float, speed_mps: float,
                           road_friction: float) -> tuple[tuple[AmplitudeResult, ...], SimulationResult]:
    """Every FMVSS 126 amplitude from ``amplitude_a_rad``: (per-amplitude results, the last run)."""
    rows = []
    last: SimulationResult | None = None
    for amplitude in manoeuvres.sine_with_dwell_amplitudes(amplitude_a_rad):
        metric, last = _run_one(plant, controller, manoeuvre_at("sine-dwell", speed_mps, road_friction, amplitude))
        passed, reason = metric.passed, metric.reason
        judged = amplitude >= 5.0 * amplitude_a_rad - 1e-9
        if passed and judged and not metric.peak_lateral_deviation_m >= LATERAL_DISPLACEMENT_MIN_M:
            passed, reason = False, f"lateral displacement {metric.peak_lateral_deviation_m:.2f} m at BOS+1.07 s < 1.83 m"
        rows.append(AmplitudeResult(
            amplitude_deg=math.degrees(amplitude), amplitude_factor=amplitude / amplitude_a_rad, passed=passed,
            reason=reason, yaw_rate_ratio_1s=metric.yaw_rate_ratio_1s, yaw_rate_ratio_175s=metric.yaw_rate_ratio_175s,
            lateral_displacement_m=metric.peak_lateral_deviation_m,
            peak_sideslip_deg=math.degrees(metric.peak_sideslip_rad), brake_energy_kJ=metric.brake_energy_J / 1e3))
    assert last is not None
    return tuple(rows), last


@dataclass(frozen=True)
class _CaseSetup:
    manoeuvre: str
    extra_load_kg: float
    case: str
    plant: PlantParameters
    controller: np.ndarray
    setting: ControllerSetting | None
    driver: np.ndarray


def case_controller(sheet: VehicleDataSheet, lac: LoadAdaptiveControl, case: str, mass_estimate_kg: float,
                    settings: EspSettings = DEFAULT_SETTINGS) -> tuple[np.ndarray, ControllerSetting | None]:
    """The controller array of a case: only the data sheet, the table and the mass estimate enter."""
    if case == "no_esp":
        return controller_array(sheet, None, math.inf, settings), None
    setting = lac.select(mass_estimate_kg, enabled=case == "esp_lac")
    if settings.adapt_reference_transient:
        reference = setting.reference
    else:  # the desired transient is the nominal car's whatever the load; only v_ch follows the mass
        reference = lac.table.reference_model(lac.nominal_mass_kg)
    return controller_array(sheet, setting.gains, setting.characteristic_speed_mps, settings, reference), setting


def loaded(truth: PlantParameters, extra_load_kg: float, behind_rear_axle_m: float = 0.4,
           height_m: float = 0.75) -> PlantParameters:
    return truth.with_load(ExtraLoad(extra_load_kg, behind_rear_axle_m, height_m))


def run_esp_study(sheet: VehicleDataSheet, table: GainTable, *, truth: PlantParameters | None = None,
                  loads_kg: Sequence[float] = (0.0, 500.0), manoeuvre_names: Sequence[str] = STUDY_MANOEUVRES,
                  mass_estimates_kg: dict[float, float] | None = None, speed_kmh: float = 80.0,
                  road_friction: float = 0.9, load_behind_rear_axle_m: float = 0.4,
                  speeds_kmh: Sequence[float] = DEFAULT_SPEEDS_KMH, with_bands: bool = True,
                  lac_threshold_kg: float = 100.0, settings: EspSettings = DEFAULT_SETTINGS,
                  workers: int = 1, driver: str = "fixed") -> EspStudy:
    """Run the study on the test vehicle ``truth`` (default: the simulator's TrueVehicle when the data
    sheet is its, else :meth:`PlantParameters.hidden_truth`).

    mass_estimates_kg: total mass LAC sees per extra load [kg] (default: the true mass).
    speed_kmh: the study speed of the verdicts [km/h]; speeds_kmh: the pass-band grid [km/h];
    with_bands: False skips the speed sweeps; workers: processes for the sweeps.
    driver: the closed-loop driver of ISO 3888-1/-2, ``fixed`` (tuned once on the unloaded car without ESP,
    issue 12 item C) or ``adapted`` (the same driver after learning each loaded car: :mod:`pipelines.esp.driver`).
    """
    if driver not in DRIVERS:
        raise ValueError(f"unknown driver {driver!r}; expected one of {', '.join(DRIVERS)}")
    truth = truth or truth_plant(sheet)
    lac = LoadAdaptiveControl(table, sheet.nominal_mass_kg, threshold_kg=lac_threshold_kg)
    speed = speed_kmh / 3.6
    setups: list[_CaseSetup] = []
    settings_used: dict[tuple[float, str], ControllerSetting | None] = {}
    for load in loads_kg:
        plant = loaded(truth, load, load_behind_rear_axle_m)
        estimate = (mass_estimates_kg or {}).get(load, plant.mass_kg)
        steering = driver_for(driver, plant, truth)
        for case in CASES:
            controller, setting = case_controller(sheet, lac, case, estimate, settings)
            settings_used[(load, case)] = setting
            for name in manoeuvre_names:
                setups.append(_CaseSetup(name, load, case, plant, controller, setting, steering))
    # the speed sweeps (the bulk of the work) in a pool
    sweeps: dict[int, list[bool]] = {}
    band_jobs = [i for i, s in enumerate(setups) if with_bands and s.manoeuvre != "sine-dwell"]
    if workers > 1 and band_jobs:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {i: pool.submit(_speed_sweep, setups[i].plant, setups[i].controller, setups[i].manoeuvre,
                                      speeds_kmh, road_friction, setups[i].driver) for i in band_jobs}
            sweeps = {i: f.result() for i, f in futures.items()}
    else:
        sweeps = {i: _speed_sweep(setups[i].plant, setups[i].controller, setups[i].manoeuvre, speeds_kmh,
                                  road_friction, setups[i].driver) for i in band_jobs}
    # sine with dwell amplitude A per load: the vehicle without ESP (same amplitudes for every case)
    amplitude_a: dict[float, float] = {}
    for load in loads_kg:
        if "sine-dwell" in manoeuvre_names:
            plant = loaded(truth, load, load_behind_rear_axle_m)
            amplitude_a[load] = manoeuvres.slowly_increasing_steer_amplitude(
                plant, controller_array(sheet, None, math.inf, settings), speed, road_friction)
    cases: list[StudyCase] = []
    simulations: dict[tuple[str, float, str], SimulationResult] = {}
    for i, s in enumerate(setups):
        common: dict[str, Any] = dict(
            manoeuvre=s.manoeuvre, extra_load_kg=float(s.extra_load_kg), case=s.case,
            reference_mass_kg=s.setting.reference_mass_kg if s.setting else None,
            characteristic_speed_mps=s.setting.characteristic_speed_mps if s.setting else None)
        if s.manoeuvre == "sine-dwell":
            a = amplitude_a[s.extra_load_kg]
            rows, last = sine_with_dwell_series(s.plant, s.controller, a, speed, road_friction)
            failed = [r for r in rows if not r.passed]
            reason = (f"at {failed[0].amplitude_factor:.1f}A ({failed[0].amplitude_deg:.0f} deg): {failed[0].reason}"
                      if failed else f"all {len(rows)} amplitudes pass (A = {math.degrees(a):.1f} deg)")
            cases.append(StudyCase(passed=not failed, reason=reason, peak_sideslip_deg=rows[-1].peak_sideslip_deg,
                                   brake_energy_kJ=rows[-1].brake_energy_kJ, amplitudes=rows,
                                   amplitude_a_deg=math.degrees(a), yaw_rate_rms_error_rad_s=last.yaw_rate_rms_error_rad_s,
                                   **common))
            simulations[(s.manoeuvre, s.extra_load_kg, s.case)] = last
            continue
        metric, result = _run_one(s.plant, s.controller, manoeuvre_at(s.manoeuvre, speed, road_friction), s.driver)
        simulations[(s.manoeuvre, s.extra_load_kg, s.case)] = result
        cases.append(StudyCase(
            passed=metric.passed, reason=metric.reason,
            pass_band_kmh=pass_bands(speeds_kmh, sweeps[i]) if i in sweeps else (),
            peak_sideslip_deg=math.degrees(metric.peak_sideslip_rad), brake_energy_kJ=metric.brake_energy_J / 1e3,
            peak_sideslip_rate_deg_s=math.degrees(metric.peak_sideslip_rate_rad_s), cones_hit=metric.cones_hit,
            lateral_offset_reached_m=metric.lateral_offset_reached_m,
            yaw_rate_rms_error_rad_s=metric.yaw_rate_rms_error_rad_s, **common))
    traces = _lane_change_traces(setups, sweeps, speeds_kmh, speed_kmh, road_friction)
    step = float(np.min(np.diff(speeds_kmh))) if len(speeds_kmh) > 1 else 0.0
    effects = tuple(lac_effect([c for c in cases if c.manoeuvre == name and c.extra_load_kg == load], step, with_bands)
                    for name in manoeuvre_names for load in loads_kg)
    return EspStudy(cases=tuple(cases), lac_effect=effects, speed_kmh=speed_kmh, road_friction=road_friction,
                    load_behind_rear_axle_m=load_behind_rear_axle_m, speeds_kmh=tuple(float(v) for v in speeds_kmh),
                    vehicle_width_m=truth.vehicle_width_m, simulations=simulations, settings=settings_used,
                    traces=traces, driver=driver)


def _lane_change_traces(setups: Sequence[_CaseSetup], sweeps: dict[int, list[bool]], speeds_kmh: Sequence[float],
                        study_speed_kmh: float, road_friction: float) -> dict[tuple[str, float], LaneChangeTraces]:
    """Each closed-loop lane change and load with all three cases: the runs at :func:`trace_speed_kmh`."""
    traces: dict[tuple[str, float], LaneChangeTraces] = {}
    groups: dict[tuple[str, float], dict[str, int]] = {}
    for i, s in enumerate(setups):
        if s.manoeuvre in CLOSED_LOOP_MANOEUVRES:
            groups.setdefault((s.manoeuvre, s.extra_load_kg), {})[s.case] = i
    for (name, load), index in groups.items():
        if set(index) != set(CASES):
            continue
        nominal, with_lac = sweeps.get(index["esp_nominal"]), sweeps.get(index["esp_lac"])
        speed = (trace_speed_kmh(speeds_kmh, nominal, with_lac, study_speed_kmh) if nominal and with_lac
                 else float(study_speed_kmh))
        plant = setups[index["no_esp"]].plant
        cones = manoeuvres.course_of(name, plant.vehicle_width_m).cones()
        simulations, metrics, hit = {}, {}, {}
        for case, i in index.items():
            s = setups[i]
            metrics[case], simulations[case] = _run_one(s.plant, s.controller,
                                                        manoeuvre_at(name, speed / 3.6, road_friction), s.driver)
            hit[case] = cones_hit_mask(simulations[case], s.plant, cones)
        traces[(name, float(load))] = LaneChangeTraces(name, float(load), speed, plant, cones, simulations, metrics, hit)
    return traces


def truth_plant(sheet: VehicleDataSheet) -> PlantParameters:
    """The test vehicle: the simulator's TrueVehicle when the data sheet is its, else the hidden truth."""
    try:
        from pipelines.simulator.vehicle import default_vehicle

        vehicle = default_vehicle()
        if vehicle.data_sheet() == sheet:
            return PlantParameters.from_true_vehicle(vehicle)
    except ImportError:  # the simulator is optional for a user's own vehicle
        pass
    return PlantParameters.hidden_truth(sheet)


# ---------------------------------------------------------------- LAC's effect
def lac_effect(group: Sequence[StudyCase], speed_step_kmh: float = 2.0, with_bands: bool = True) -> LacEffect:
    """LAC's effect on one manoeuvre and load from its ``esp_nominal`` and ``esp_lac`` cases (module doc)."""
    by_case = {c.case: c for c in group}
    lac, nominal = by_case["esp_lac"], by_case["esp_nominal"]
    name, load = lac.manoeuvre, lac.extra_load_kg

    def decide(metric: str, with_lac: Any, without: Any, higher_is_better: bool = True) -> LacEffect:
        better = (with_lac > without) == higher_is_better
        return LacEffect(name, load, "better" if better else "worse", metric, with_lac, without)

    if not any(_passes_somewhere(c, with_bands) for c in group):
        runs = "every amplitude" if name == "sine-dwell" else ("every speed" if with_bands else "the study speed")
        return LacEffect(name, load, "undecided", f"every case fails at {runs}: the course/driver limits, not the ESP",
                         round(lac.peak_sideslip_deg, 2), round(nominal.peak_sideslip_deg, 2))
    if name == "sine-dwell":
        passed_lac = sum(a.passed for a in lac.amplitudes)
        passed_nominal = sum(a.passed for a in nominal.amplitudes)
        if passed_lac != passed_nominal:
            return decide("amplitudes_passed", passed_lac, passed_nominal)
        judged = [(a.lateral_displacement_m, b.lateral_displacement_m) for a, b in zip(lac.amplitudes, nominal.amplitudes,
                                                                                        strict=True)
                  if a.amplitude_factor >= 5.0 - 1e-9]
        if judged:
            worst_lac = min(a for a, _ in judged)
            worst_nominal = min(b for _, b in judged)
            if abs(worst_lac - worst_nominal) > 0.05:
                return decide("min_lateral_displacement_at_5A_m", round(worst_lac, 3), round(worst_nominal, 3))
        worst_lac = max(a.yaw_rate_ratio_1s for a in lac.amplitudes)
        worst_nominal = max(a.yaw_rate_ratio_1s for a in nominal.amplitudes)
        return LacEffect(name, load, "same", "amplitudes_passed", passed_lac, passed_nominal) if abs(
            worst_lac - worst_nominal) <= 0.05 else decide("max_yaw_rate_ratio_1s", round(worst_lac, 3),
                                                            round(worst_nominal, 3), higher_is_better=False)
    if with_bands and abs(lac.pass_band_width_kmh - nominal.pass_band_width_kmh) > speed_step_kmh + 1e-9:
        return decide("pass_band_width_kmh", lac.pass_band_width_kmh, nominal.pass_band_width_kmh)
    if lac.passed != nominal.passed:
        return decide("passed_at_study_speed", lac.passed, nominal.passed)
    if abs(lac.peak_sideslip_deg - nominal.peak_sideslip_deg) > 0.5:
        return decide("peak_sideslip_deg", round(lac.peak_sideslip_deg, 2), round(nominal.peak_sideslip_deg, 2),
                      higher_is_better=False)
    metric = "pass_band_width_kmh" if with_bands else "passed_at_study_speed"
    values = (lac.pass_band_width_kmh, nominal.pass_band_width_kmh) if with_bands else (lac.passed, nominal.passed)
    return LacEffect(name, load, "same", metric, *values)


def _passes_somewhere(case: StudyCase, with_bands: bool = True) -> bool:
    """Did any run of the case pass: an amplitude (sine with dwell), a speed of the band (lane changes
    with the sweeps) or the study speed."""
    if case.manoeuvre == "sine-dwell":
        return any(a.passed for a in case.amplitudes) or (case.passed and not case.amplitudes)
    return case.passed or (with_bands and bool(case.pass_band_kmh))


def lac_verdict(study: EspStudy) -> str:
    """One sentence: did LAC help, and on what evidence (the loaded cases' lac_effect rows)."""
    loaded_rows = [e for e in study.lac_effect if e.extra_load_kg > 0]
    if not loaded_rows:
        return "LAC was not tested: the study has no extra load."
    counts = {k: sum(e.effect == k for e in loaded_rows) for k in ("better", "same", "worse", "undecided")}
    decided = len(loaded_rows) - counts["undecided"]
    loads = "/".join(f"{v:g}" for v in sorted({e.extra_load_kg for e in loaded_rows}))
    evidence = "; ".join(f"{e.manoeuvre} at {e.extra_load_kg:g} kg {e.effect} ({_metric_text(e)})" for e in loaded_rows)
    undecided = [e.manoeuvre for e in loaded_rows if e.effect == "undecided"]
    excluded = (f"; not counted: {', '.join(dict.fromkeys(undecided))}, which every case fails (the course/driver "
                f"limits, not the ESP)" if undecided else "")
    if not decided:
        return (f"LAC's effect is undecided with {loads} kg of extra load: every case fails every test "
                f"({evidence}).")
    if counts["better"] and not counts["worse"]:
        head = "LAC helped"
    elif counts["worse"] and not counts["better"]:
        head = "LAC made the ESP worse"
    elif counts["better"] and counts["worse"]:
        head = "LAC helped on some tests and hurt on others"
    else:
        head = "LAC made no difference"
    return (f"{head} with {loads} kg of extra load: better on {counts['better']}, same on {counts['same']}, "
            f"worse on {counts['worse']} of {decided} decided tests{excluded} ({evidence}).")


def _metric_text(effect: LacEffect) -> str:
    if effect.effect == "undecided":
        return (f"{effect.deciding_metric.split(':')[0]}; peak sideslip {_short(effect.with_lac)} vs {_short(effect.without_lac)} "
                "deg with vs without LAC")
    labels = {"pass_band_width_kmh": "pass band {} vs {} km/h wide", "passed_at_study_speed": "passes: {} vs {}",
              "peak_sideslip_deg": "peak sideslip {} vs {} deg", "amplitudes_passed": "{} vs {} amplitudes pass",
              "min_lateral_displacement_at_5A_m": "lateral displacement at >= 5A {} vs {} m",
              "max_yaw_rate_ratio_1s": "yaw-rate ratio at COS+1 s {} vs {}"}
    return labels.get(effect.deciding_metric, effect.deciding_metric + " {} vs {}").format(
        _short(effect.with_lac), _short(effect.without_lac)) + " with vs without LAC"


def _short(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


# ---------------------------------------------------------------- robustness and sensitivity
def robustness_table(sheet: VehicleDataSheet, table: GainTable, truth: PlantParameters | None = None, *,
                     loads_kg: Sequence[float] = (0.0, 500.0), frictions: Sequence[float] = (0.9, 0.5, 0.3),
                     periods_s: Sequence[float] = (1.6, 2.0, 2.4, 2.8), holds_s: Sequence[float] = (0.5, 1.0, 2.0),
                     speed_kmh: float = 80.0, load_behind_rear_axle_m: float = 0.4,
                     settings: EspSettings = DEFAULT_SETTINGS) -> list[dict[str, Any]]:
    """The open-loop DLC (+/-120 deg) over sine periods x holds x road friction, every case: rows
    ``extra_load_kg, case, road_friction, period_s, hold_s, passed, reason, peak_sideslip_deg``."""
    truth = truth or truth_plant(sheet)
    lac = LoadAdaptiveControl(table, sheet.nominal_mass_kg)
    rows = []
    for load in loads_kg:
        plant = loaded(truth, load, load_behind_rear_axle_m)
        for case in CASES:
            controller, _ = case_controller(sheet, lac, case, plant.mass_kg, settings)
            for mu in frictions:
                for period in periods_s:
                    for hold in holds_s:
                        metric, _ = _run_one(plant, controller, manoeuvre_at("dlc", speed_kmh / 3.6, mu, 0.0, period, hold))
                        rows.append(_clean({"extra_load_kg": float(load), "case": case, "road_friction": mu,
                                            "period_s": period, "hold_s": hold, "passed": metric.passed,
                                            "reason": metric.reason,
                                            "peak_sideslip_deg": math.degrees(metric.peak_sideslip_rad)}))
    return rows


def sensitivity_variants(truth: PlantParameters) -> dict[str, PlantParameters]:
    """The test vehicle with the uncertain physics varied (issue 12 item F): tire load sensitivity
    p_Ky2 1.5 / 1.8 / 2.0 / 2.5 / 3.0 with F_z0 at the rated wheel load, brake dead time 30 ms with lags 0.10 / 0.15 s.
    (The load position is varied through ``load_behind_rear_axle_m``.)  Rated wheel load: the
    heaviest static wheel load at +700 kg (the table's end), standing in for the tire's load index."""
    heavy = truth.with_load(ExtraLoad(700.0, 0.4))
    rated = max(heavy.static_wheel_loads_N())
    variants = {"baseline": truth}
    for p_ky2 in (1.5, 1.8, 2.0, 2.5, 3.0):
        tire_f = replace(truth.tire_front, stiffness_peak_load_factor=p_ky2, nominal_load_N=rated)
        tire_r = replace(truth.tire_rear, stiffness_peak_load_factor=p_ky2, nominal_load_N=rated)
        variants[f"p_Ky2 {p_ky2:g}, F_z0 rated"] = replace(truth, tire_front=tire_f, tire_rear=tire_r)
    for lag in (0.10, 0.15):
        variants[f"brake dead time 30 ms, lag {lag:g} s"] = replace(truth, brake_dead_time_s=0.03,
                                                                   brake_time_constant_s=lag)
    return variants


def sensitivity_table(sheet: VehicleDataSheet, table: GainTable, truth: PlantParameters | None = None, *,
                      extra_load_kg: float = 500.0, load_positions_m: Sequence[float] = (0.0, 0.4, 0.8),
                      manoeuvre_names: Sequence[str] = ("dlc", "iso3888-1", "sine-dwell"), workers: int = 1,
                      speeds_kmh: Sequence[float] = DEFAULT_SPEEDS_KMH[::2], driver: str = "fixed"
                      ) -> list[dict[str, Any]]:
    """LAC's effect at ``extra_load_kg`` per plant variant and load position: rows ``variant,
    load_behind_rear_axle_m`` + the :class:`LacEffect` fields.  Does the effect keep its sign?"""
    truth = truth or truth_plant(sheet)
    rows = []
    for name, plant in sensitivity_variants(truth).items():
        positions = load_positions_m if name == "baseline" else (0.4,)
        for position in positions:
            study = run_esp_study(sheet, table, truth=plant, loads_kg=(extra_load_kg,), manoeuvre_names=manoeuvre_names,
                                  load_behind_rear_axle_m=position, speeds_kmh=speeds_kmh, workers=workers,
                                  driver=driver)
            for effect in study.lac_effect:
                rows.append({"variant": name, "load_behind_rear_axle_m": position, **effect.to_dict()})
    return rows
