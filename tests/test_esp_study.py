"""The ESP study: ISO 3888-1 geometry and the driver on it, pass bands, LAC's effect rule, the
friction estimate, LAC online with the replay's RLS, and the study's JSON schema."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipelines.esp import manoeuvres
from pipelines.esp.lac import LoadAdaptiveControl
from pipelines.esp.metrics import cones_hit
from pipelines.esp.online import online_lac
from pipelines.esp.plant import PlantParameters
from pipelines.esp.simulation import simulate
from pipelines.esp.study import AmplitudeResult, StudyCase, lac_effect, lac_verdict, loaded, pass_bands
from pipelines.esp.table import GainTable, GainTableEntry, controller_array_for
from pipelines.simulator.vehicle import default_vehicle

SHEET = default_vehicle().data_sheet()


@pytest.fixture(scope="module")
def truth() -> PlantParameters:
    return PlantParameters.from_true_vehicle(default_vehicle())


def test_iso3888_1_course_follows_the_standard() -> None:
    # Reference: ISO 3888-1:2018 as laid out by Project Chrono's ISO3888_Helper: sections 15 / 30 / 25 / 25 / 15 m,
    # widths 1.1 W + 0.25, 1.2 W + 0.25, 1.3 W + 0.25; side lane's right edge 3.5 m left of lane 1's centre;
    # exit lane's right edge on lane 1's right edge.
    course = manoeuvres.LaneChangeCourse(1.89, "iso3888-1")
    lanes = course.lanes()
    assert [(a, b) for a, b, _, _ in lanes] == [(0.0, 15.0), (45.0, 70.0), (95.0, 110.0)]
    assert [w for *_, w in lanes] == pytest.approx([1.1 * 1.89 + 0.25, 1.2 * 1.89 + 0.25, 1.3 * 1.89 + 0.25])
    assert lanes[1][2] - 0.5 * lanes[1][3] == pytest.approx(3.5)
    assert lanes[2][2] - 0.5 * lanes[2][3] == pytest.approx(-0.5 * lanes[0][3])


def test_driver_takes_iso3888_1_at_70_kmh_with_the_unloaded_car_without_esp(truth: PlantParameters) -> None:
    # Reference: the ISO 3888-1 cone positions (geometry above); the requirement: >= 70 km/h, no ESP.
    man = manoeuvres.iso3888_1(70 / 3.6)
    result = manoeuvres.run(truth, controller_array_for(truth, None, math.inf), man)
    course = manoeuvres.course_of(man.name, truth.vehicle_width_m)
    assert cones_hit(result, truth, course.cones()) == 0
    assert result.column("x")[-1] > course.length_m


def test_pass_bands_are_the_contiguous_runs_of_passing_speeds() -> None:
    # Reference: by hand.
    speeds = [40, 42, 44, 46, 48, 50]
    assert pass_bands(speeds, [True, True, False, True, False, True]) == ((40, 42), (46, 46), (50, 50))
    assert pass_bands(speeds, [False] * 6) == ()


def _case(case: str, band: tuple[tuple[float, float], ...], passed: bool = True, beta: float = 3.0) -> StudyCase:
    return StudyCase(manoeuvre="dlc", extra_load_kg=500.0, case=case, passed=passed, reason="", pass_band_kmh=band,
                     peak_sideslip_deg=beta)


def test_lac_effect_is_decided_by_band_width_then_verdict_then_sideslip() -> None:
    # Reference: the rule of pipelines.esp.study's module doc, applied by hand.
    wider = lac_effect([_case("esp_lac", ((40, 94),)), _case("esp_nominal", ((40, 86),))])
    assert (wider.effect, wider.deciding_metric, wider.with_lac, wider.without_lac) == (
        "better", "pass_band_width_kmh", 54, 46)
    one_step = lac_effect([_case("esp_lac", ((40, 88),), beta=4.0), _case("esp_nominal", ((40, 86),), beta=3.0)])
    assert (one_step.effect, one_step.deciding_metric) == ("worse", "peak_sideslip_deg")
    same = lac_effect([_case("esp_lac", ((40, 86),)), _case("esp_nominal", ((40, 86),))])
    assert same.effect == "same"


def _course(case: str, band: tuple[tuple[float, float], ...], beta: float) -> StudyCase:
    return StudyCase(manoeuvre="iso3888-2", extra_load_kg=500.0, case=case, passed=False, reason="cone hit",
                     pass_band_kmh=band, peak_sideslip_deg=beta, cones_hit=2)


def test_a_test_every_case_fails_at_every_speed_is_undecided_and_not_in_the_headline() -> None:
    # Reference: the rule of pipelines.esp.study's module doc, by hand: no case passes at any speed of the grid, so
    # the 0.56 deg sideslip difference (which alone would say "worse") decides nothing; the metrics are kept.
    all_fail = lac_effect([_course("no_esp", (), 5.0), _course("esp_nominal", (), 3.12),
                           _course("esp_lac", (), 3.68)])
    assert all_fail.effect == "undecided" and "every case fails" in all_fail.deciding_metric
    assert (all_fail.with_lac, all_fail.without_lac) == (3.68, 3.12)
    from pipelines.esp.study import EspStudy

    dlc_same = lac_effect([_case("esp_lac", ((40, 86),)), _case("esp_nominal", ((40, 86),))])
    study = EspStudy(cases=(), lac_effect=(dlc_same, all_fail), speed_kmh=80.0, road_friction=0.9,
                     load_behind_rear_axle_m=0.4, speeds_kmh=())
    sentence = lac_verdict(study)
    assert sentence.startswith("LAC made no difference") and "worse on 0 of 1 decided" in sentence
    assert "iso3888-2 at 500 kg undecided" in sentence
    only = EspStudy(cases=(), lac_effect=(all_fail,), speed_kmh=80.0, road_friction=0.9, load_behind_rear_axle_m=0.4,
                    speeds_kmh=())
    assert lac_verdict(only).startswith("LAC's effect is undecided")


def test_a_test_one_case_passes_somewhere_is_decided() -> None:
    # Reference: by hand. The car without ESP passes at 44-46 km/h, so the course can be driven: the rule's
    # ordinary steps apply and the sideslip (3.68 vs 3.12 deg, > 0.5 deg) decides "worse".
    one_passes = lac_effect([_course("no_esp", ((44, 46),), 5.0), _course("esp_nominal", (), 3.12),
                             _course("esp_lac", (), 3.68)])
    assert (one_passes.effect, one_passes.deciding_metric) == ("worse", "peak_sideslip_deg")
    # without the sweeps only the study speed is known: a pass there by any case makes the test decidable
    at_speed = lac_effect([replace(_course("no_esp", (), 5.0), passed=True), _course("esp_nominal", (), 3.12),
                           _course("esp_lac", (), 3.68)], with_bands=False)
    assert at_speed.effect == "worse"
    nobody = lac_effect([_course("esp_nominal", (), 3.12), _course("esp_lac", (), 3.68)], with_bands=False)
    assert nobody.effect == "undecided" and "study speed" in nobody.deciding_metric


def test_sine_with_dwell_effect_counts_the_passing_amplitudes() -> None:
    def amp(factor: float, passed: bool) -> AmplitudeResult:
        return AmplitudeResult(30.0 * factor, factor, passed, "", 0.1, 0.05, 2.0, 3.0, 50.0)

    lac = StudyCase("sine-dwell", 500.0, "esp_lac", True, "", amplitudes=(amp(1.5, True), amp(5.0, True)))
    nominal = StudyCase("sine-dwell", 500.0, "esp_nominal", False, "", amplitudes=(amp(1.5, True), amp(5.0, False)))
    effect = lac_effect([lac, nominal])
    assert (effect.effect, effect.deciding_metric, effect.with_lac, effect.without_lac) == (
        "better", "amplitudes_passed", 2, 1)
    # every amplitude failed by every case: undecided (Reference: the module doc's rule, by hand)
    failing = tuple(replace(a, passed=False) for a in lac.amplitudes)
    none = lac_effect([replace(lac, passed=False, amplitudes=failing), replace(nominal, amplitudes=failing)])
    assert none.effect == "undecided" and "every amplitude" in none.deciding_metric


def test_friction_estimate_finds_a_low_friction_road(truth: PlantParameters) -> None:
    # Reference: the road's friction coefficient 0.3 the plant runs on (the estimate sees only the accelerometer,
    # the speed, the steering and the yaw rate). A steering ramp into saturation at 20 m/s; the reference bound
    # max(0.85 mu_est, mu_demonstrated) g / v must end within 10 % of 0.3 g / v (the estimate comes down to the
    # road's 0.3; the bound keeps a margin of 1 on what the tyres demonstrate).
    from pipelines.esp.controller import PidGains, controller_array

    controller = controller_array(SHEET, PidGains(1.0, 0.0, 0.0), 27.0)  # ESP on, negligible moment
    t = np.arange(4001) * 1e-3
    profile = np.clip(t - 0.5, 0.0, 1.5) * math.radians(60.0)  # up to 90 deg of steering wheel
    result = simulate(truth, controller, 20.0, 4.0, road_friction=0.3, steer_profile=profile, speed_target_mps=20.0)
    bound = 0.3 * 9.80665 / 20.0
    assert abs(result.column("yaw_rate_reference")[-1]) == pytest.approx(bound, rel=0.1)


def _table() -> GainTable:
    return GainTable(vehicle="t", curb_mass_kg=1810.0, entries=(
        GainTableEntry(1810.0, 27.0, 1e5, 1e3, 1e3), GainTableEntry(2510.0, 100.0, 3e5, 2e3, 0.0)))


@pytest.mark.parametrize("torque_error", [0.0, 0.10, -0.10])
def test_online_rls_estimate_converges_to_the_true_mass_and_lac_switches(truth: PlantParameters,
                                                                         torque_error: float) -> None:
    # Reference: the plant's true mass (2310 kg with 500 kg); a drive-torque signal e % off biases F = m a by e %.
    # Tolerance 1.5 % (the rotating-mass correction uses the design model's generic wheel inertia).
    lac = LoadAdaptiveControl(_table(), 1810.0)
    switch = online_lac(loaded(truth, 500.0), SHEET, lac, torque_error=torque_error)
    assert switch.final_estimate_kg == pytest.approx(2310.0 * (1 + torque_error), rel=0.015)
    assert switch.setting.switched and math.isfinite(switch.switched_at_s)


def test_lac_verdict_names_the_evidence() -> None:
    from pipelines.esp.study import EspStudy

    effect = lac_effect([_case("esp_lac", ((40, 94),)), _case("esp_nominal", ((40, 86),))])
    study = EspStudy(cases=(), lac_effect=(effect,), speed_kmh=80.0, road_friction=0.9, load_behind_rear_axle_m=0.4,
                     speeds_kmh=())
    sentence = lac_verdict(study)
    assert sentence.startswith("LAC helped") and "54 vs 46" in sentence
    assert set(study.to_dict()) == {"cases", "lac_effect"}


def test_the_adapted_drivers_feed_forward_puts_the_loaded_car_on_the_commanded_curvature(truth: PlantParameters
                                                                                         ) -> None:
    # Reference: geometry. A car steered at its steady-state angle for a curvature kappa drives a circle of
    # curvature kappa: r / v = kappa. The feed-forward alone (delta = (L + K_us v^2) kappa, no feedback) at 20 m/s and
    # 2 m/s^2 (the a_y of the v_ch runs): within 5 % with the adapted gradient; the fixed driver's (the unloaded
    # car's) steers the loaded car, which yaws more per degree, on a circle more than 25 % tighter.
    from pipelines.esp.driver import D_UNDERSTEER_GRADIENT, adapted_driver

    heavy = loaded(truth, 500.0)
    adapted = adapted_driver(heavy, truth)
    assert np.array_equal(adapted_driver(truth, truth), manoeuvres.DEFAULT_DRIVER)
    speed, curvature = 20.0, 2.0 / 20.0**2
    off = controller_array_for(heavy, None, math.inf)
    achieved = {}
    for name, gradient in (("adapted", adapted[D_UNDERSTEER_GRADIENT]),
                           ("fixed", manoeuvres.DEFAULT_DRIVER[D_UNDERSTEER_GRADIENT])):
        steer = (heavy.wheelbase_m + gradient * speed**2) * curvature * heavy.steering_ratio
        profile = np.minimum(np.arange(4001) / 300.0, 1.0) * steer
        result = simulate(heavy, off, speed, 4.0, steer_profile=profile, speed_target_mps=speed)
        tail = result.column("time") > 3.0
        achieved[name] = float(np.mean(result.column("yaw_rate")[tail] / result.column("vx")[tail]))
    assert achieved["adapted"] == pytest.approx(curvature, rel=0.05)
    assert achieved["fixed"] > 1.25 * curvature


def test_the_adapted_driver_steers_earlier_by_the_loaded_cars_extra_yaw_delay(truth: PlantParameters) -> None:
    # Reference: the 2-DOF bicycle model's yaw delay (controller.bicycle_yaw_lag_s, Mitschke & Wallentowitz) of the
    # two cars at 70 km/h; the driver's feed-forward preview T_0 + T_1 v moves by their difference, to within the
    # straight line's fit over 40-120 km/h (0.02 s).
    from pipelines.esp.driver import (
        D_FEED_FORWARD_T0,
        D_FEED_FORWARD_T1,
        adapted_driver,
        yaw_response_delay_s,
    )

    heavy = loaded(truth, 500.0)
    adapted, fixed = adapted_driver(heavy, truth), manoeuvres.DEFAULT_DRIVER
    v = 70 / 3.6
    shift = (adapted[D_FEED_FORWARD_T0] + adapted[D_FEED_FORWARD_T1] * v) - (
        fixed[D_FEED_FORWARD_T0] + fixed[D_FEED_FORWARD_T1] * v)
    assert shift == pytest.approx(yaw_response_delay_s(heavy, v) - yaw_response_delay_s(truth, v), abs=0.02)
    assert shift > 0.05  # the loaded car answers later


def test_trace_speed_is_the_middle_of_the_nearest_run_where_the_esp_cases_differ() -> None:
    # Reference: by hand.
    from pipelines.esp.study import trace_speed_kmh

    speeds = [60, 62, 64, 66, 68, 70, 72, 74]
    nominal = [False, True, False, True, True, True, True, False]
    lac = [False, False, False, False, False, False, False, False]
    assert trace_speed_kmh(speeds, nominal, lac, 80.0) == 70.0  # runs 62 and 66-72: the nearer, its upper middle
    assert trace_speed_kmh(speeds, nominal, nominal, 80.0) == 80.0


def test_the_iso3888_1_figure_shows_the_runs_the_study_judged(truth: PlantParameters, tmp_path: Path) -> None:
    # Reference: the study's own pass bands and cone counts (an independent path: the sweeps judge every speed
    # separately; the figure's runs are re-run at the chosen speed): the figure's case at that speed passes exactly
    # when the speed is in that case's band, its path is the run's, and the cones it marks are the ones counted.
    from argparse import Namespace

    from pipelines.cli.esp import _write_study
    from pipelines.cli.esp_table import read_gain_table
    from pipelines.esp.figures import lac_overlay_figure
    from pipelines.esp.study import run_esp_study
    from pipelines.esp.table import COMMITTED_TABLE

    table = read_gain_table(COMMITTED_TABLE)
    study = run_esp_study(SHEET, table, truth=truth, loads_kg=(500.0,), manoeuvre_names=("iso3888-1",),
                          speeds_kmh=tuple(float(v) for v in range(64, 76, 2)))
    traces = study.traces[("iso3888-1", 500.0)]
    for case, metric in traces.metrics.items():
        band = study.case("iso3888-1", 500.0, case).pass_band_kmh
        assert metric.passed == any(a <= traces.speed_kmh <= b for a, b in band), case
        assert int(traces.cones_hit[case].sum()) == metric.cones_hit
    figure = lac_overlay_figure(study, 500.0, "iso3888-1")
    path_axis = figure.axes[0]
    for sim in traces.simulations.values():
        lines = [line for line in path_axis.get_lines() if np.array_equal(line.get_xdata(), sim.column("x"))]
        assert lines and np.array_equal(lines[0].get_ydata(), sim.column("y"))
    markers = sum(int(np.size(line.get_xdata())) for line in path_axis.get_lines() if line.get_marker() == "x")
    assert markers == sum(m.cones_hit for m in traces.metrics.values())
    args = Namespace(gains=None, speed_kmh=80.0, friction_coefficient=0.9, load_position=0.4)
    _write_study(tmp_path, table, study, args)
    assert (tmp_path / "lac_overlay_iso3888-1_500kg.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
