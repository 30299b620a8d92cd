"""calib.inertia on analytic constant-acceleration runs (tests/calib_synthetic.py).

Reference: speed ramps integrated from (m + m_eq) dv/dt = F_drive - F_RL(v) - F_fric with a known
m_eq (eq. 7 with T_I = m_eq a_x r_eff), and a logged torque delayed by a known lag.
"""

from __future__ import annotations

import numpy as np
import pytest
from calib_synthetic import A_N, B_N_PER_MPS, C_N_PER_MPS2, MASS_KG, SHEET, constant_accel_log

from calib.errors import CalibrationError
from calib.friction import LogInput
from calib.inertia import (
    InertiaWindow,
    calibrate_inertia,
    estimate_torque_lag,
    inertia_json,
    inertia_torque,
    regress_inertia,
)
from calib.results import FrictionCalibration, GearFriction, RoadLoad
from calib.segments import Segment

FRICTION = FrictionCalibration(
    road_load=RoadLoad(a_N=A_N, b_N_per_mps=B_N_PER_MPS, c_N_per_mps2=C_N_PER_MPS2, reference_mass_kg=MASS_KG),
    gears=(GearFriction(gear=1, speed_mps=(5.0, 20.0), force_N=(100.0, 100.0), std_N=(1.0, 1.0)),
           GearFriction(gear=2, speed_mps=(5.0, 20.0), force_N=(80.0, 80.0), std_N=(1.0, 1.0))),
)


@pytest.fixture(scope="module")
def lagged_logs() -> list[LogInput]:
    # Throttle steps in gears 1 and 2 with m_eq = 250 kg and 120 kg; the torque arrives 50 ms late.
    return [LogInput(constant_accel_log(1, [60, 90, 120, 150], 250.0, 100.0, torque_lag_s=0.05), "g1", MASS_KG),
            LogInput(constant_accel_log(2, [80, 120, 160, 200], 120.0, 80.0, torque_lag_s=0.05), "g2", MASS_KG)]


def test_eq7_is_zero_for_a_massless_powertrain() -> None:
    # Eq. 7 by hand: drive 2000 N, resistance 500 N, m a = 1810 * 0.8287 N -> T_I = 0 at r = 0.35 m.
    acceleration = 1500.0 / 1810.0
    assert inertia_torque(np.array(2000.0), np.array(500.0), 1810.0, np.array(acceleration), 0.35) == \
        pytest.approx(0.0, abs=1e-9)
    assert inertia_torque(np.array(2000.0), np.array(500.0), 1810.0, np.array(0.5), 0.35) == \
        pytest.approx(0.35 * (1500.0 - 905.0))


def test_torque_lag_is_found(lagged_logs: list[LogInput]) -> None:
    # Reference: the 50 ms the generator delayed the torque by; 10 ms (one sample) tolerance.
    lag = estimate_torque_lag(lagged_logs, SHEET)
    assert lag.lag_s == pytest.approx(0.05, abs=0.01)
    assert lag.correlation > 0.8


def test_equivalent_mass_recovered_per_gear(lagged_logs: list[LogInput]) -> None:
    # Reference: m_eq = 250 kg (gear 1), 120 kg (gear 2) of the generator; noise-free, 1 %.
    result = calibrate_inertia(lagged_logs, SHEET, FRICTION)
    masses = {g.gear: g.equivalent_mass_kg for g in result.calibration.gears}
    assert masses[1] == pytest.approx(250.0, rel=0.01)
    assert masses[2] == pytest.approx(120.0, rel=0.01)
    assert all(g.r_squared > 0.99 for g in result.calibration.gears if not g.modelled)
    assert [g.gear for g in result.calibration.gears if g.modelled] == [3]  # no runs in gear 3: modelled
    assert result.calibration.torque_lag_s == pytest.approx(0.05, abs=0.01)
    summary = inertia_json(result.calibration)
    assert {"gear", "equivalent_mass_kg", "std_kg"} <= set(summary["inertia"][0])


def test_window_regression_matches_numpy_polyfit() -> None:
    # Independent reference: numpy.polyfit on the same window points (equal durations, so equal weights).
    rng = np.random.default_rng(3)
    x = np.array([0.4, 0.7, 1.0, 1.3, 1.6])
    y = 210.0 * x + 35.0 + rng.normal(0.0, 4.0, x.size)
    windows = [InertiaWindow(Segment(kind="constant_accel", source="log", start_s=0.0, end_s=3.0, gear=2), MASS_KG, a, f, 10.0)
               for a, f in zip(x, y, strict=True)]
    regression = regress_inertia(windows, 2)
    slope, intercept = np.polyfit(x, y, 1)
    assert regression.equivalent_mass_kg == pytest.approx(slope, rel=1e-9)
    assert regression.intercept_N == pytest.approx(intercept, rel=1e-9)
    assert not regression.through_origin and np.isfinite(regression.std_kg)


def test_no_window_or_missing_gear_is_a_clear_error(lagged_logs: list[LogInput]) -> None:
    with pytest.raises(CalibrationError, match=r"gear\(s\) \[3\].*constant-acceleration runs"):
        calibrate_inertia(lagged_logs, SHEET, FRICTION, gears=[1, 2, 3])
    cruise_only = [LogInput(lagged_logs[0].frame.iloc[:250], "lead", MASS_KG)]  # the steady lead-in only
    with pytest.raises(CalibrationError, match="no constant-acceleration window"):
        calibrate_inertia(cruise_only, SHEET, FRICTION, torque_lag_s=0.0)


def test_referenced_regression_separates_rotating_mass_and_torque_loss() -> None:
    # Reference: exact window means T_I / r = (m_eq + kappa (m - m_ref)) a at two masses, m_eq = 140 kg
    # and kappa = 0.027 (a 2.6 % mesh loss, mu / (1 - mu)); recovered to rounding.  At one mass the
    # same data give the slope through the origin and kappa 0.
    from calib.inertia import regress_inertia_referenced

    windows = []
    for mass in (1810.0, 2310.0):
        for acceleration in (0.5, 0.8, 1.1):
            force = (140.0 + 0.027 * (mass - 1810.0)) * acceleration
            segment = Segment(kind="constant_accel", source=f"{mass}-{acceleration}", start_s=0.0, end_s=8.0, gear=2,
                              lockup_engaged=False, direction=1, mean_speed_mps=10.0)
            windows.append(InertiaWindow(segment, mass, acceleration, force, 10.0, n_references=2))
    fit = regress_inertia_referenced(windows, 2, reference_mass_kg=1810.0)
    assert fit.equivalent_mass_kg == pytest.approx(140.0, rel=1e-9)
    assert fit.mass_slope == pytest.approx(0.027, rel=1e-9)
    single = regress_inertia_referenced(windows[:3], 2, reference_mass_kg=1810.0)
    assert single.equivalent_mass_kg == pytest.approx(140.0, rel=1e-9) and single.mass_slope == 0.0


def _single_reference_windows(equivalent_mass_kg: float, friction_slope_N_per_mps: float,
                              accelerations_mps2: tuple[float, ...], reference_speed_mps: float = 2.5,
                              top_speed_mps: float = 9.0, seed: int = 0,
                              measured_to_mps: float = float("-inf")) -> list:
    """Ramps from one steady start, each with 10 Hz samples of eq. 7's force less the start's balance:
    m_eq a + d (max(v, v_m) - max(v_ref, v_m)) + noise, the analytic model of a friction measured up to
    v_m and modelled with the wrong slope beyond."""
    from calib.inertia import InertiaWindow

    rng = np.random.default_rng(seed)
    windows = []
    for index, acceleration in enumerate(accelerations_mps2):
        speed_step = np.arange(0.5, top_speed_mps - reference_speed_mps, acceleration * 0.1)
        samples = np.full(speed_step.size, acceleration) + rng.normal(0.0, 0.02, speed_step.size)
        beyond = np.maximum(reference_speed_mps + speed_step, measured_to_mps) \
            - max(reference_speed_mps, measured_to_mps)
        force = equivalent_mass_kg * samples + friction_slope_N_per_mps * beyond + rng.normal(0.0, 5.0, speed_step.size)
        segment = Segment(kind="constant_accel", source=f"ramp{index}", start_s=0.0,
                          end_s=float(speed_step.size) / 10.0, gear=1)
        windows.append(InertiaWindow(segment, MASS_KG, acceleration, float(np.mean(force)),
                                     reference_speed_mps + float(np.mean(speed_step)),
                                     sample_acceleration_mps2=samples, sample_force_N=force,
                                     sample_speed_step_mps=speed_step, n_references=1,
                                     reference_speed_mps=reference_speed_mps, friction_measured_to_mps=measured_to_mps))
    return windows


def test_one_reference_ramps_fit_the_friction_error_slope_with_the_equivalent_mass():
    # Analytic oracle: T_I / r_eff - F_ref = m_eq a + d (v - v_ref).  Ramps at three accelerations over
    # the same speeds tell d from m_eq; the window-means fit through the origin puts d into m_eq.
    from calib.inertia import regress_inertia_referenced

    windows = _single_reference_windows(500.0, 9.0, (0.6, 1.0, 1.4, 0.6, 1.0, 1.4))
    fit = regress_inertia_referenced(windows, 1)
    assert fit.method.startswith("referenced (samples, one friction-error slope")
    assert fit.equivalent_mass_kg == pytest.approx(500.0, rel=0.02)
    assert fit.friction_error_slope_N_per_mps == pytest.approx(9.0, abs=0.5)
    assert fit.friction_error_from_mps == pytest.approx(2.5)
    biased = regress_inertia(windows, 1, min_windows=len(windows) + 1)  # the former fit of these windows
    assert biased.equivalent_mass_kg > 1.05 * 500.0


def test_one_acceleration_leaves_the_slope_unresolved():
    from calib.inertia import regress_inertia_referenced

    fit = regress_inertia_referenced(_single_reference_windows(500.0, 9.0, (1.0, 1.0, 1.0)), 1)
    assert fit.friction_error_slope_N_per_mps == 0.0 and "window means" in fit.method


def test_one_ramp_that_holds_its_end_speed_does_not_switch_the_slope_off():
    # Same oracle; one run of six also has a steady stretch after it (its samples are still taken from
    # its start).  The slope is fitted while most runs have only the stretch before; not when few do.
    from dataclasses import replace

    from calib.inertia import regress_inertia_referenced

    windows = _single_reference_windows(500.0, 9.0, (0.6, 1.0, 1.4, 0.6, 1.0, 1.4))
    mostly_single = [replace(w, n_references=2) if i == 0 else w for i, w in enumerate(windows)]
    fit = regress_inertia_referenced(mostly_single, 1)
    assert fit.friction_error_slope_N_per_mps == pytest.approx(9.0, abs=0.5)
    assert fit.equivalent_mass_kg == pytest.approx(500.0, rel=0.02)
    mostly_double = [replace(w, n_references=2) if i < 4 else w for i, w in enumerate(windows)]
    assert regress_inertia_referenced(mostly_double, 1).friction_error_slope_N_per_mps == 0.0


def test_friction_correction_round_trips_and_holds_beyond_the_ramps():
    from calib.results import GearInertia, InertiaCalibration

    entry = GearInertia(gear=1, equivalent_mass_kg=500.0, std_kg=5.0, friction_slope_N_per_mps=9.0,
                        friction_slope_from_mps=2.5, friction_slope_to_mps=9.0)
    np.testing.assert_allclose(entry.friction_correction_N([1.0, 2.5, 5.0, 9.0, 20.0]),
                               [0.0, 0.0, 22.5, 58.5, 58.5])
    calibration = InertiaCalibration(gears=(entry,), reference_mass_kg=MASS_KG)
    back = InertiaCalibration.from_dict(calibration.to_dict())
    assert back.gear_inertia(1).friction_correction_N(5.0) == pytest.approx(22.5)
    assert GearInertia(gear=2, equivalent_mass_kg=1.0, std_kg=1.0).friction_correction_N(5.0) == 0.0


def test_the_friction_error_grows_only_beyond_the_measured_speeds():
    # Same oracle with the friction measured by cruises up to 5 m/s: the error starts there.
    from calib.inertia import regress_inertia_referenced

    windows = _single_reference_windows(500.0, 12.0, (0.6, 1.0, 1.4, 0.6, 1.0, 1.4), measured_to_mps=5.0)
    fit = regress_inertia_referenced(windows, 1)
    assert fit.equivalent_mass_kg == pytest.approx(500.0, rel=0.02)
    assert fit.friction_error_slope_N_per_mps == pytest.approx(12.0, abs=0.7)
    assert fit.friction_error_from_mps == pytest.approx(5.0)


def test_traction_slip_is_force_over_stiffness_times_load():
    # s = F_x / (C m g): 1500 kg, C = 15, F_x = 2206.5 N -> s = 0.01 exactly
    from calib.physics import STANDARD_GRAVITY_MPS2, traction_slip

    force = 0.01 * 15.0 * 1500.0 * STANDARD_GRAVITY_MPS2
    assert traction_slip(np.array([force, 0.0]), 1500.0, 15.0) == pytest.approx([0.01, 0.0])
    assert traction_slip(force, 1500.0, float("nan")) == 0.0  # not fitted: no slip taken out


def test_slip_stiffness_from_the_accelerometer_against_the_wheels():
    # All wheels driven: over a ramp, accelerometer - dv/dt of the wheels changes by -a s with
    # s = (F_x / m g) / C.  Windows built from that law with C = 13 and accelerometer noise give C back.
    from calib.inertia import InertiaWindow, estimate_slip_stiffness

    rng = np.random.default_rng(1)
    windows = []
    for index, acceleration in enumerate((0.35, 0.55, 0.75, 0.6, 1.0, 1.4, 0.5, 0.8, 1.1)):
        traction_per_weight = acceleration / 9.80665 + 0.02
        change = -acceleration * traction_per_weight / 13.0 + rng.normal(0.0, 0.0005)
        segment = Segment(kind="constant_accel", source=f"ramp{index}", start_s=0.0, end_s=5.0, gear=1)
        windows.append(InertiaWindow(segment, MASS_KG, acceleration, 0.0, 10.0, accelerometer_change_mps2=change,
                                     traction_per_weight=traction_per_weight))
    stiffness, note = estimate_slip_stiffness(windows)
    assert stiffness == pytest.approx(13.0, rel=0.1)
    assert "slip taken out" in note
    assert np.isnan(estimate_slip_stiffness(windows[:3])[0])  # too few ramps: said, not guessed
    flat = [InertiaWindow(w.segment, MASS_KG, w.acceleration_mps2, 0.0, 10.0, accelerometer_change_mps2=0.0,
                          traction_per_weight=w.traction_per_weight) for w in windows]
    assert np.isnan(estimate_slip_stiffness(flat)[0])  # no slip seen: C outside the tyre range


def test_slip_stiffness_round_trips_through_the_inertia_file():
    from calib.results import GearInertia, InertiaCalibration

    gears = (GearInertia(gear=1, equivalent_mass_kg=500.0, std_kg=5.0),)
    with_slip = InertiaCalibration(gears=gears, reference_mass_kg=MASS_KG, tire_slip_stiffness_per_load=12.4)
    assert InertiaCalibration.from_dict(with_slip.to_dict()).tire_slip_stiffness_per_load == pytest.approx(12.4)
    without = InertiaCalibration(gears=gears, reference_mass_kg=MASS_KG)
    assert "tire_slip_stiffness_per_load" not in without.to_dict()
    assert InertiaCalibration.from_dict(without.to_dict()) == without  # 0: not fitted, no slip taken out


def test_an_engine_inertia_larger_than_the_masses_allow_is_warned() -> None:
    # Reference: eq. 2-4's reflection by hand.  Wheels 60 kg at the wheel, turbine side 0.05 kg m^2
    # and the engine 0.20 kg m^2 at turbine speed: lumped m_eq(g) = 60 + 0.25 rho^2, rho = i/r.  With
    # J_E fitted right the engine-out masses grow by 0.05 rho^2: no warning.  J_E fitted at 0.40 (a
    # torque gain off by 10 % did that on a perturbed car) leaves them falling by 0.15 rho^2: warned.
    from calib.inertia import engine_inertia_warning
    from calib.results import GearInertia

    def entries(fitted_engine_inertia: float) -> list[GearInertia]:
        out = []
        for gear in (1, 2, 3):
            rho2 = (SHEET.overall_ratio(gear) / SHEET.tire_effective_radius_m) ** 2
            lumped = 60.0 + 0.25 * rho2
            out.append(GearInertia(gear=gear, equivalent_mass_kg=lumped, std_kg=2.0, r_squared=1.0, n_windows=4,
                                   duration_s=20.0, equivalent_mass_engine_out_kg=lumped - fitted_engine_inertia * rho2,
                                   std_engine_out_kg=2.0))
        return out

    assert engine_inertia_warning(entries(0.20), SHEET, 0.20) is None
    warning = engine_inertia_warning(entries(0.40), SHEET, 0.40)
    assert warning is not None and warning.startswith("warning: J_E 0.400") and "gears [1, 2, 3]" in warning
    assert engine_inertia_warning(entries(0.40)[:1], SHEET, 0.40) is None  # one gear: no slope
