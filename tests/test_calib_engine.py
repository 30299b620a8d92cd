"""J_E of eq. 1 from the converter relation (``calib.engine``), against the simulator's hidden truth
(``pipelines.simulator``: its plant integrates the engine, converter and driveline separately, with
J_E = 0.21 kg m^2 and transport delays of 30 ms on the torque, 15 ms on the engine speed)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from calib.engine import engine_inertia_fit, fit_engine_inertia
from calib.errors import CalibrationError
from calib.physics import engine_out_torque
from pipelines.simulator import default_vehicle, manoeuvres, simulate

VEHICLE = default_vehicle()
SHEET = VEHICLE.data_sheet()
TRUE_LAG_S = dict(VEHICLE.sensors.delay_s)["engine_torque"] - dict(VEHICLE.sensors.delay_s)["engine_speed"]


@pytest.fixture(scope="module")
def gear1_runs():
    return [simulate(VEHICLE, manoeuvres.constant_acceleration(1, rate, 8 / 3.6, 30 / 3.6), 0.0, seed=7,
                     with_truth=False) for rate in (0.6, 1.0, 1.4)]


def test_engine_out_torque_is_eq_1() -> None:
    # Reference: eq. 1 by hand, 200 N m - 0.21 kg m^2 x 100 rad/s^2 = 179 N m.
    assert engine_out_torque(np.array([200.0]), np.array([100.0]), 0.21)[0] == pytest.approx(179.0)


def test_engine_inertia_from_a_launch_at_the_true_lag() -> None:
    # Reference: the simulator's J_E (0.21 kg m^2); 7 %: a launch fits 0.197 at the true 15 ms lag
    # (the stall phase at SR 0.2-0.5, where K(SR) is steep and interpolated, weighs more than in the
    # constant-acceleration runs calib uses).
    result = simulate(VEHICLE, manoeuvres.launch(throttle=0.45), 300.0, seed=4, with_truth=False)
    inertia, offset, n = engine_inertia_fit(result.sensors, SHEET, result.sensor_effects["engine_torque_gain"],
                                            torque_lag_s=TRUE_LAG_S)
    assert n > 100
    assert inertia == pytest.approx(VEHICLE.engine.inertia_kg_m2, rel=0.07)
    assert 0.0 < offset < 5.0  # the oil-pump drag, 1.5 N m + 0.004 N m s / rad x omega_E


def test_engine_inertia_and_torque_lag_from_constant_acceleration_runs(gear1_runs) -> None:
    # Reference: J_E = 0.21 kg m^2 within 2 % and the torque's delay behind the engine speed, 15 ms,
    # within 5 ms (the flare at the throttle step: 10 ms of lag is ~5 % of J_E, so both are identified).
    logs = [(f"run{k}", run.sensors) for k, run in enumerate(gear1_runs)]
    fit = fit_engine_inertia(logs, SHEET, gear1_runs[0].sensor_effects["engine_torque_gain"])
    assert fit.engine_inertia_kg_m2 == pytest.approx(VEHICLE.engine.inertia_kg_m2, rel=0.02)
    assert fit.engine_torque_lag_s == pytest.approx(TRUE_LAG_S, abs=0.005)
    assert 0.0 < fit.std_kg_m2 < 0.01 and len(fit.sources) == 3
    # at zero lag the same runs give J_E about 10 % low: the lag is what makes it right
    at_zero = [engine_inertia_fit(df, SHEET, 1.02)[0] for _, df in logs]
    assert np.median(at_zero) < 0.95 * VEHICLE.engine.inertia_kg_m2


def test_steady_cruise_cannot_give_the_engine_inertia() -> None:
    cruise = simulate(VEHICLE, manoeuvres.cruise(gear=3, speed_mps=50 / 3.6, duration_s=8.0), 0.0, seed=1,
                      with_truth=False)
    with pytest.raises(CalibrationError, match=r"engine inertia J_E.*throttle step with the converter open"):
        fit_engine_inertia([("cruise", cruise.sensors)], SHEET)


def test_torque_gain_from_open_converter_transients() -> None:
    # Reference: the simulator's ECU torque gain (1.02 on the default car); the fit through four
    # launches' open-converter transients, with the torque lag scanned, within 1.5 % (measured +1.4 %,
    # 2.6 of its stated std: the bias calib.friction.TRANSIENT_TORQUE_GAIN_STD_FLOOR states; on the
    # family's ramps compact_fwd 0.977 for 0.975, suv_awd 1.042 for 1.04).  Two logs are too few to
    # trust: their jackknife cannot show a bias they share.
    from calib.engine import fit_transient_torque_gain

    logs = [(f"launch{seed}", simulate(VEHICLE, manoeuvres.launch(throttle=throttle), 150.0, seed=seed,
                                       with_truth=False).sensors)
            for seed, throttle in ((5, 0.35), (6, 0.5), (7, 0.42), (8, 0.6))]
    estimate = fit_transient_torque_gain(logs, SHEET)
    assert estimate is not None and estimate.n_logs == 4
    assert estimate.gain == pytest.approx(VEHICLE.sensors.engine_torque_gain, rel=0.015)
    assert fit_transient_torque_gain(logs[:2], SHEET) is None


def _locked_frame(lag_s: float, phase: float, seconds: float = 30.0) -> pd.DataFrame:
    """Engine speed omega(t) and turbine speed omega(t - lag_s) [rad/s] at 100 Hz with the lock-up
    closed, but open in the middle third (where the converter slips and nothing is measured)."""
    time = np.arange(0.0, seconds, 0.01)

    def omega(t: np.ndarray) -> np.ndarray:  # revving between 150 and 350 rad/s, up to ~90 rad/s^2
        return 250.0 + 100.0 * np.sin(2 * np.pi * 0.15 * t + phase)

    state = np.full(time.size, 2.0)
    state[time.size // 3: 2 * time.size // 3] = 0.0
    turbine = np.where(state == 2.0, omega(time - lag_s), 0.8 * omega(time))
    return pd.DataFrame({"engine_speed": omega(time), "turbine_speed": turbine, "lockup_state": state},
                        index=pd.Index(time, name="time"))


def test_turbine_lag_is_the_delay_difference_seen_with_the_clutch_locked() -> None:
    # Reference: the analytic delay. With omega_T = omega_E (locked), a turbine speed 12 ms late
    # differs by -0.012 s x domega/dt; the fit gets the 12 ms back and states at least the floor.
    from calib.engine import TURBINE_LAG_STD_FLOOR_S, estimate_turbine_lag

    logs = [(f"log{k}", _locked_frame(0.012, phase)) for k, phase in enumerate((0.0, 1.0, 2.0, 3.0))]
    lag = estimate_turbine_lag(logs)
    assert lag.measured and lag.n_logs == 4
    assert lag.lag_s == pytest.approx(0.012, abs=0.0005)
    assert lag.std_s == pytest.approx(TURBINE_LAG_STD_FLOOR_S)
    # a turbine speed that arrives early gives a negative lag
    assert estimate_turbine_lag([(f"log{k}", _locked_frame(-0.008, k)) for k in range(3)]).lag_s == \
        pytest.approx(-0.008, abs=0.0005)


def test_turbine_lag_not_measured_without_locked_speed_changes() -> None:
    # Two logs are too few; open-converter or steady locked logs measure nothing: lag 0 with the
    # unmeasured std, which calib inertia turns into J_E's share.
    from calib.engine import UNMEASURED_TURBINE_LAG_STD_S, estimate_turbine_lag

    two = estimate_turbine_lag([(f"log{k}", _locked_frame(0.012, k)) for k in range(2)])
    assert not two.measured and two.lag_s == 0.0 and two.std_s == UNMEASURED_TURBINE_LAG_STD_S
    steady = []
    for k in range(4):
        frame = _locked_frame(0.012, k)
        frame["engine_speed"] = frame["turbine_speed"] = 200.0
        steady.append((f"steady{k}", frame))
    assert not estimate_turbine_lag(steady).measured
    opened = []
    for k in range(4):
        frame = _locked_frame(0.012, k)
        frame["lockup_state"] = 0.0
        opened.append((f"open{k}", frame))
    assert estimate_turbine_lag(opened).n_logs == 0


def test_turbine_lag_from_launches_makes_the_engine_inertia_right() -> None:
    # Reference: the simulator's hidden truth on the compact car (lock-up from gear 2): J_E 0.13 kg m^2,
    # turbine speed 10 ms behind the engine speed.  Its launches' locked stretches measure the lag
    # (within its stated std), and the ramps' J_E with it undone comes within 1 %; with the
    # turbine taken as on time it is 3-4 % low (the pump torque follows the speed ratio).
    from calib.engine import estimate_turbine_lag
    from calib.vehicle import VehicleDataSheet
    from pipelines.simulator.family import data_sheet_dict, family_vehicle, member

    car = family_vehicle("compact_fwd", 1)
    sheet = VehicleDataSheet.from_dict(data_sheet_dict(member("compact_fwd")))
    delays = dict(car.sensors.delay_s)
    true_lag = delays["turbine_speed"] - delays["engine_speed"]
    launches = [(f"launch{seed}", simulate(car, manoeuvres.launch(throttle=throttle), 0.0, seed=seed,
                                           with_truth=False).sensors)
                for seed, throttle in ((1, 0.3), (2, 0.45), (3, 0.6))]
    lag = estimate_turbine_lag(launches)
    assert lag.measured and abs(lag.lag_s - true_lag) <= lag.std_s
    ramps = [(f"ramp{k}", simulate(car, manoeuvres.constant_acceleration(gear, rate, 8 / 3.6, end_kmh / 3.6), 0.0,
                                   seed=7, with_truth=False).sensors)
             for k, (gear, rate, end_kmh) in enumerate(((1, 0.6, 30), (1, 1.0, 30), (1, 1.4, 30), (2, 0.8, 60)))]
    gain = car.sensors.engine_torque_gain
    undone = fit_engine_inertia(ramps, sheet, gain, turbine_lag_s=lag.lag_s)
    on_time = fit_engine_inertia(ramps, sheet, gain)
    assert undone.engine_inertia_kg_m2 == pytest.approx(car.engine.inertia_kg_m2, rel=0.01)
    assert on_time.engine_inertia_kg_m2 < 0.975 * car.engine.inertia_kg_m2


def test_a_locked_clutch_next_to_an_open_stretch_does_not_bias_the_transient_gain() -> None:
    # Reference: the simulator's plant states themselves (no sensor delay, noise or gain: the true
    # gain is 1) of four launches of the compact car, whose lock-up closes right after the 1-2 shift.
    # The zero-phase filter spreads the locked clutch's torque, which is not in the converter relation,
    # about 1/cutoff into the open stretch; without that margin the fit gave 0.90, with it 0.994.
    from calib.engine import fit_transient_torque_gain
    from calib.vehicle import VehicleDataSheet
    from pipelines.simulator.family import data_sheet_dict, family_vehicle, member

    car = family_vehicle("compact_fwd", 1)
    sheet = VehicleDataSheet.from_dict(data_sheet_dict(member("compact_fwd")))
    logs = []
    for seed, throttle in ((5, 0.35), (6, 0.5), (7, 0.42), (8, 0.6)):
        states = simulate(car, manoeuvres.launch(throttle=throttle), 150.0, seed=seed, with_truth=True).states
        time = states["time_s"].to_numpy()
        grid = np.arange(0.0, time[-1], 0.01)
        columns = {"engine_speed": "engine_speed_rad_s", "turbine_speed": "turbine_speed_rad_s",
                   "engine_torque": "engine_torque_Nm", "gear": "gear", "gear_shift_active": "gear_shift_active",
                   "lockup_state": "lockup_state"}
        frame = pd.DataFrame({name: np.interp(grid, time, states[column].to_numpy(dtype=float))
                              for name, column in columns.items()}, index=pd.Index(grid, name="time_s"))
        for discrete in ("gear", "gear_shift_active", "lockup_state"):
            frame[discrete] = frame[discrete].round()
        logs.append((f"launch{seed}", frame))
    estimate = fit_transient_torque_gain(logs, sheet)
    assert estimate is not None
    assert estimate.gain == pytest.approx(1.0, abs=0.01)
