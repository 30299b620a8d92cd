"""calib.segments and calib.friction on analytic drive logs (tests/calib_synthetic.py).

References: the closed-form coast-down of m_eff dv/dt = -(A + B v + C v^2 + m g sin(grade)), the
cruise torque that balances a known road load plus friction (eq. 6 inverted), the converter's
pump torque law T = (omega_E / K(SR))^2.  Tolerances are stated per assertion.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from calib_synthetic import (
    A_N,
    B_N_PER_MPS,
    C_N_PER_MPS2,
    MASS_KG,
    SHEET,
    coastdown_log,
    coastdown_speed,
    cruise_log,
)

from calib.errors import CalibrationError
from calib.friction import (
    LogInput,
    calibrate_friction,
    coastdown_intervals,
    estimate_torque_gain,
    fit_road_load,
    friction_json,
)
from calib.physics import pump_torque
from calib.segments import check_signals, find_coastdowns, find_cruises


def _road(speed: np.ndarray, mass: float = MASS_KG) -> np.ndarray:
    return (A_N + B_N_PER_MPS * speed) * mass / MASS_KG + C_N_PER_MPS2 * speed**2


def _intervals(logs: list[pd.DataFrame], mass: float = MASS_KG):
    out = []
    for index, frame in enumerate(logs):
        segments, _ = find_coastdowns(frame, SHEET, f"run{index}")
        assert len(segments) == 1
        out.append(coastdown_intervals(frame, segments[0], SHEET, mass))
    return out


def test_closed_form_coastdown_is_the_ode_solution() -> None:
    # Reference: m_eff dv/dt = -(A + B v + C v^2); the closed form must satisfy it to 1e-6 relative.
    time = np.linspace(0.0, 60.0, 6001)
    speed = coastdown_speed(time, 30.0, MASS_KG, A_N, B_N_PER_MPS, C_N_PER_MPS2)
    lhs = 1.015 * MASS_KG * np.gradient(speed, time, edge_order=2)
    assert np.allclose(lhs[5:-5], -_road(speed)[5:-5], rtol=1e-6)


def test_coastdown_finder_keeps_neutral_range_and_rejects_small_drops() -> None:
    frame = coastdown_log()
    segments, rejected = find_coastdowns(frame, SHEET, "run")
    assert len(segments) == 1 and not rejected
    speed = frame["wheel_speed_rear_left"]
    inside = speed[(speed.index >= segments[0].start_s) & (speed.index <= segments[0].end_s)]
    # The default range is 15-120 km/h; the segment stays inside it (0.1 km/h for the filter's edge).
    assert inside.max() * 3.6 <= 120.1 and inside.min() * 3.6 >= 14.9
    short = coastdown_log(v0=40 / 3.6, v_end=33 / 3.6)
    segments, rejected = find_coastdowns(short, SHEET, "short")
    # 13 s of coasting from 40 to 33 km/h: long enough, but far too small a speed drop.
    assert not segments and rejected
    drop = re.search(r"speed drop ([0-9.]+) km/h < 20 km/h", rejected[0].reason)
    assert drop and float(drop.group(1)) == pytest.approx(7.0, abs=0.15)  # the smoother rounds the corners


def test_road_load_recovered_from_an_opposite_grade_pair() -> None:
    # Reference: the coefficients the closed form was generated with; noise-free, so 0.5 %.
    grade = 0.004  # 0.4 %: +-71 N on A, which the run pair must cancel
    intervals = _intervals([coastdown_log(grade_rad=grade), coastdown_log(grade_rad=-grade)])
    fit = fit_road_load(intervals, SHEET, MASS_KG, rotating_mass_factor=0.015, grade_shape=False).fit
    speed = np.linspace(20, 120, 11) / 3.6
    assert np.allclose(fit.force(speed), _road(speed), rtol=0.005)
    assert fit.coefficients[2] == pytest.approx(C_N_PER_MPS2, rel=0.01)


def test_grade_in_one_pair_widens_the_uncertainty_instead_of_biasing() -> None:
    # Two run pairs; in the second, only the outbound run has a grade (an unbalanced pair).
    flat = _intervals([coastdown_log(seed=1, speed_noise=0.01), coastdown_log(seed=2, speed_noise=0.01)] * 2)
    graded = _intervals([coastdown_log(seed=1, speed_noise=0.01), coastdown_log(seed=2, speed_noise=0.01),
                         coastdown_log(grade_rad=0.003, seed=3, speed_noise=0.01),
                         coastdown_log(seed=4, speed_noise=0.01)])
    fit_flat = fit_road_load(flat, SHEET, MASS_KG).fit
    fit_graded = fit_road_load(graded, SHEET, MASS_KG).fit
    a_std_flat, a_std_graded = np.sqrt(fit_flat.covariance[0, 0]), np.sqrt(fit_graded.covariance[0, 0])
    # The half-cancelled grade (m g sin / 4 = 13 N on A) must show in A's standard error ...
    assert a_std_graded > 5 * a_std_flat
    # ... and the truth must stay inside 2 standard errors: uncertain, not silently biased.
    assert abs(fit_graded.coefficients[0] - A_N) < 2 * a_std_graded


def test_impossible_fit_is_rejected_with_what_was_expected() -> None:
    # A "coast-down" with a tenth of the data sheet's drag (a wrong speed scale, a towed car...).
    intervals = _intervals([coastdown_log(coefficients=(A_N, B_N_PER_MPS, 0.06))] * 2)
    with pytest.raises(CalibrationError, match=r"C = 0\.06\d* .*expected 0\.\d+ \(0\.5 rho c_d A"):
        fit_road_load(intervals, SHEET, MASS_KG)


def test_mass_scaling_keeps_aero_apart() -> None:
    # Coast-downs at 1810 kg and at 2310 kg (A, B scale with mass, C does not): the fit at the
    # reference mass must recover the 1810 kg coefficients (0.5 %, noise-free).
    intervals = _intervals([coastdown_log(), coastdown_log()]) + \
        _intervals([coastdown_log(mass_kg=2310.0), coastdown_log(mass_kg=2310.0)], mass=2310.0)
    fit = fit_road_load(intervals, SHEET, MASS_KG).fit
    speed = np.linspace(20, 120, 11) / 3.6
    assert np.allclose(fit.force(speed), _road(speed), rtol=0.005)


def test_eq6_friction_per_gear_from_steady_cruise() -> None:
    # Reference: cruises generated from the known road load plus 60 N (gear 4, locked) and 90 N
    # (gear 2, converter open at SR 0.95, R_TC from the data sheet).  The road load is itself
    # fitted from synthetic coast-downs, so allow 2 N.
    logs = [LogInput(coastdown_log(), "cd1", MASS_KG), LogInput(coastdown_log(), "cd2", MASS_KG),
            LogInput(cruise_log([10.0, 15.0, 20.0], 4, 60.0), "cruise4", MASS_KG),
            LogInput(cruise_log([8.0, 12.0], 2, 90.0, lockup=0), "cruise2", MASS_KG)]
    result = calibrate_friction(logs, SHEET, torque_gain=1.0)
    assert result.calibration.gear_friction(4).measured().speed_mps == pytest.approx((10.0, 15.0, 20.0), abs=0.05)
    assert np.allclose(result.calibration.gear_friction(4).measured().force_N, 60.0, atol=2.0)
    assert np.allclose(result.calibration.gear_friction(2).measured().force_N, 90.0, atol=2.0)
    summary = friction_json(result.calibration)
    assert {"gear", "speed_mps", "force_N", "std_N"} <= set(summary["friction"][0])
    assert summary["road_load"]["c_N_per_mps2"] == pytest.approx(C_N_PER_MPS2, rel=0.01)


def test_torque_gain_error_biases_friction_by_gain_times_total_resistance() -> None:
    # A torque signal reading 5 % high, taken as true: friction is biased by 0.05 R_total (eq. 6
    # is linear in the torque), which is what the README states.  Reference: 0.05 (F_RL + F_fric).
    speeds = [10.0, 20.0, 30.0]
    logs = [LogInput(coastdown_log(), "cd1", MASS_KG), LogInput(coastdown_log(), "cd2", MASS_KG),
            LogInput(cruise_log(speeds, 5, 50.0, torque_gain=1.05), "cruise5", MASS_KG)]
    biased = calibrate_friction(logs, SHEET, torque_gain=1.0).calibration.gear_friction(5).measured()
    expected_bias = 0.05 * (_road(np.array(speeds)) + 50.0)
    assert np.allclose(np.array(biased.force_N) - 50.0, expected_bias, atol=2.0)
    corrected = calibrate_friction(logs, SHEET, torque_gain=1.05).calibration.gear_friction(5).measured()
    assert np.allclose(corrected.force_N, 50.0, atol=2.0)


def test_torque_gain_estimate_recovers_a_known_gain() -> None:
    # Reference: logged torque = 1.03 (T_pump + 1.5 + 0.004 omega_E) with T_pump = (omega_E/K(SR))^2
    # of the data sheet; exact data, so the gain comes back to 1e-9.
    rng = np.random.default_rng(4)
    engine = rng.uniform(120.0, 300.0, 12)
    ratio = rng.uniform(0.3, 0.85, 12)
    logged = 1.03 * (pump_torque(engine, ratio, SHEET) + 1.5 + 0.004 * engine)
    points = [(t, w, w * r, 10.0) for t, w, r in zip(logged, engine, ratio, strict=True)]
    estimate = estimate_torque_gain(points, SHEET)
    assert estimate.applied and estimate.gain == pytest.approx(1.03, abs=1e-9)
    few = estimate_torque_gain(points[:3], SHEET)
    assert not few.applied and "need 5" in few.reason


def test_missing_manoeuvres_and_signals_are_named() -> None:
    with pytest.raises(CalibrationError, match=r"no usable coast-down.*coast-downs in neutral"):
        calibrate_friction([LogInput(cruise_log([10.0], 4, 60.0), "cruise", MASS_KG)], SHEET)
    logs = [LogInput(coastdown_log(), "cd1", MASS_KG), LogInput(coastdown_log(), "cd2", MASS_KG),
            LogInput(cruise_log([10.0], 4, 60.0), "cruise", MASS_KG)]
    with pytest.raises(CalibrationError, match=r"gear\(s\) \[2, 3\].*steady cruises"):
        calibrate_friction(logs, SHEET, gears=[2, 3, 4], torque_gain=1.0)
    no_torque = cruise_log([10.0], 4, 60.0).drop(columns=["engine_torque"])
    with pytest.raises(CalibrationError, match=r"engine_torque.*steady cruises"):
        check_signals(no_torque, "cruise", "car.blf")


def test_cruise_finder_rejects_unsteady_torque_with_the_reason() -> None:
    frame = cruise_log([15.0], 4, 60.0, duration_s=30.0, seed=1, torque_noise=25.0)
    used, rejected = find_cruises(frame, SHEET, "noisy")
    assert not used and rejected and "torque not steady" in rejected[0].reason
    steady, _ = find_cruises(cruise_log([15.0], 4, 60.0), SHEET, "steady")
    assert len(steady) == 1 and steady[0].gear == 4 and steady[0].lockup_engaged


def test_accelerometer_offset_from_one_pair_states_the_prior_drift_not_nan() -> None:
    # Several pairs: the offset's standard error and per-log drift from their sample scatter; one pair
    # cannot show the drift, so the stated prior stands for it (a NaN there read as 0 downstream).
    from calib.friction import UNMEASURED_OFFSET_LOG_STD_MPS2, _offset_from_pairs

    pairs = [0.010, 0.016, 0.004]
    several = _offset_from_pairs(pairs, "pairs", "none")
    assert several.offset_mps2 == pytest.approx(np.mean(pairs))
    assert several.std_mps2 == pytest.approx(np.std(pairs, ddof=1) / np.sqrt(3))
    assert several.log_std_mps2 == pytest.approx(np.std(pairs, ddof=1) * np.sqrt(2))
    one = _offset_from_pairs([0.010], "coast-down run pair(s)", "none")
    assert one.offset_mps2 == pytest.approx(0.010) and one.n_pairs == 1
    assert one.log_std_mps2 == UNMEASURED_OFFSET_LOG_STD_MPS2
    assert one.std_mps2 == pytest.approx(UNMEASURED_OFFSET_LOG_STD_MPS2 / np.sqrt(2))
    assert "one pair" in one.reason


def test_a_transient_torque_gain_that_disagrees_with_the_steady_one_widens_its_std() -> None:
    # Agreement within 2 combined std: the steady estimate stands.  Beyond: the midpoint, each of the
    # two within one (widened) std of it, and a warning.
    from calib.friction import TorqueGainEstimate, reconcile_torque_gains

    steady = TorqueGainEstimate(1.0197, 0.0021, 18, 2.0, True, "steady")
    agree = reconcile_torque_gains(steady, 1.0239, 0.0015, 30)
    assert (agree.gain, agree.std) == (1.0197, 0.0021) and agree.applied and "agree" in agree.reason
    biased = reconcile_torque_gains(TorqueGainEstimate(1.068, 0.0099, 6, 2.0, True, "steady"), 1.042, 0.004, 6)
    assert biased.gain == pytest.approx(0.5 * (1.068 + 1.042))
    assert biased.std == pytest.approx(0.5 * (1.068 - 1.042))
    assert biased.applied and biased.reason.startswith("warning:")


def test_modelled_friction_gets_back_the_errors_every_point_shares() -> None:
    # The loss model weighs points by their own errors; the road load's and the torque gain's, common to
    # all points, are added to the modelled points' std afterwards, the measured keep their full std.
    from calib.friction import ROTATING_MASS_FACTOR_STD, with_common_std
    from calib.results import GearFriction

    class Road:  # a road-load fit of 100 N +- 4 N at every speed
        def force(self, speed):
            return 100.0 + 0.0 * np.asarray(speed, dtype=float)

        def force_std(self, speed):
            return 4.0 + 0.0 * np.asarray(speed, dtype=float)

    own = GearFriction(gear=3, speed_mps=(10.0, 20.0, 30.0), force_N=(50.0, 55.0, 60.0), std_N=(2.0, 3.0, 5.0),
                       modelled=(False, False, True))
    measured = GearFriction(gear=3, speed_mps=(10.0, 20.0), force_N=(50.0, 55.0), std_N=(6.0, 7.0))
    full = with_common_std(own, measured, Road(), torque_gain_std=0.02)  # type: ignore[arg-type]
    common = np.sqrt(4.0 ** 2 + (ROTATING_MASS_FACTOR_STD * 100.0) ** 2 + (0.02 * 160.0) ** 2)
    assert full.std_N == pytest.approx((6.0, 7.0, np.hypot(5.0, common)))
    assert full.force_N == own.force_N and full.modelled == own.modelled


def test_cruises_driven_one_way_are_named_per_gear() -> None:
    # One cruise log per gear: one run per speed, so the wind and grade stay in each point; the
    # warning and the advice name those gears and no other.  Driven twice (a run pair), gear 4
    # drops out of both.
    coasts = [LogInput(coastdown_log(), "cd1", MASS_KG), LogInput(coastdown_log(), "cd2", MASS_KG)]
    once = [LogInput(cruise_log([10.0, 15.0, 20.0], 4, 60.0), "cruise4", MASS_KG),
            LogInput(cruise_log([8.0, 12.0], 2, 90.0, lockup=0), "cruise2", MASS_KG)]
    result = calibrate_friction(coasts + once, SHEET, torque_gain=1.0)
    warnings = [n for n in result.notes if "one run per speed" in n]
    assert len(warnings) == 1 and warnings[0].startswith("warning: gears [2, 4]:")
    assert any(s.startswith("the cruises in gears [2, 4] also the other way") for s in result.suggestions)
    twice = [*once, LogInput(cruise_log([10.0, 15.0, 20.0], 4, 60.0), "cruise4b", MASS_KG)]
    paired = calibrate_friction(coasts + twice, SHEET, torque_gain=1.0)
    assert next(n for n in paired.notes if "one run per speed" in n).startswith("warning: gears [2]:")
