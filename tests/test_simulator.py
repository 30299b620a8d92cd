"""The simulated vehicle against physics computed independently of the plant's integrator.

References: scipy's solve_ivp on the coast-down ODE, the converter's published curves (stall
point), an algebraic steady-state solution of eq. 1-6 (brentq), the discrete energy identity.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from calib.vehicle import STANDARD_GRAVITY, VehicleDataSheet
from pipelines.simulator import default_vehicle, manoeuvres, run_plant, simulate
from pipelines.simulator.plant import CHANNELS
from pipelines.simulator.truth import friction_truth, road_law, road_load_truth, steady_cruise


@pytest.fixture(scope="session")
def vehicle():
    return default_vehicle()


def test_data_sheet_holds_only_published_facts(vehicle):
    sheet = vehicle.data_sheet()
    data = sheet.to_dict()
    assert VehicleDataSheet.from_dict(data) == sheet
    text = repr(data).lower()
    for hidden in ("friction", "inertia", "drag_torque", "mesh", "true_mass", "rolling"):
        assert hidden not in text
    # the converter curve is published: the sheet's R_TC is the plant's
    assert np.allclose(sheet.torque_ratio(np.array(vehicle.converter.speed_ratio)), vehicle.converter.torque_ratio)


def test_coastdown_matches_analytic_solution(vehicle):
    """Neutral coast-down vs m_eff dv/dt = -F_road(v), m_eff = m + J_wheel-side / r^2 (solve_ivp, rtol 1e-9).

    Tolerance: 0.05 m/s on the 100 Hz sensor speed (quantisation 0.0028 m/s, noise 0.007 m/s, 10 ms
    delay at 0.5 m/s^2 = 0.005 m/s); 0.2 % on the internal state (tire rolling slip is the only
    difference from the ODE).
    """
    run = manoeuvres.coastdown(start_speed_mps=100 / 3.6, end_speed_mps=60 / 3.6)
    result = simulate(vehicle, run, 0.0, seed=5, with_truth=False)
    mass = vehicle.mass_kg(0.0)
    t, w = vehicle.transmission, vehicle.wheels
    m_eff = mass + (4 * w.wheel_inertia_kg_m2 + t.output_inertia_kg_m2) / w.effective_radius_m**2
    end = float(result.states["time_s"].iloc[-1])
    solution = solve_ivp(lambda _t, v: -road_law(vehicle, v, mass) / m_eff, (0.0, end), [100 / 3.6],
                         rtol=1e-9, atol=1e-9, dense_output=True)
    states = result.states
    analytic = solution.sol(states["time_s"].to_numpy())[0]
    assert np.max(np.abs(states["speed_mps"].to_numpy() / analytic - 1.0)) < 2e-3
    sensors = result.sensors[result.sensors.index > 0.05]
    analytic_sensor = solution.sol(sensors.index.to_numpy())[0]
    assert np.max(np.abs(sensors["vehicle_speed"].to_numpy() - analytic_sensor)) < 0.05


def test_converter_stall_point_matches_its_curve(vehicle):
    """Brake held, full throttle: the engine settles where (omega / K(0))^2 + T_oil = T_full (brentq). 0.5 %."""
    run = manoeuvres.launch(throttle=1.0, step_time_s=0.5, throttle_duration_s=4.0, duration_s=4.5,
                            release_brake_s=10.0, hold_brake_pressure_Pa=16e6)
    result = simulate(vehicle, run, 0.0, seed=1, with_truth=False)
    e, c = vehicle.engine, vehicle.converter

    def balance(w):
        oil = e.oil_pump_torque_Nm + e.oil_pump_torque_per_rad_s * w
        return np.interp(w, e.speed_rad_s, e.full_load_torque_Nm) - oil - (w / c.capacity_factor[0]) ** 2

    stall = brentq(balance, 100.0, 600.0)
    late = result.sensors.loc[3.5:4.4]
    assert late["vehicle_speed"].abs().max() < 0.05
    assert late["engine_speed"].mean() == pytest.approx(stall, rel=5e-3)


@pytest.mark.parametrize(("gear", "speed_kmh"), [(1, 15.0), (3, 45.0), (5, 80.0)])
def test_steady_cruise_torque_balances_road_load_plus_friction(vehicle, gear, speed_kmh):
    """Eq. 6 on the simulated sensors (ECU gain removed, published R_TC(SR)) equals the road law plus
    the algebraic steady-state friction loss; 1 % (sensor noise and quantisation average out)."""
    speed = speed_kmh / 3.6
    result = simulate(vehicle, manoeuvres.cruise(gear, speed, duration_s=12.0), 0.0, seed=2, with_truth=False)
    late = result.sensors.loc[4.0:]
    sheet = vehicle.data_sheet()
    speed_ratio = np.minimum(late["turbine_speed"] / late["engine_speed"], 1.0)
    torque = late["engine_torque"] / result.sensor_effects["engine_torque_gain"]
    eq6 = (torque * sheet.torque_ratio(speed_ratio) * sheet.overall_ratio(gear) / sheet.tire_effective_radius_m).mean()
    friction = steady_cruise(vehicle, gear, speed, vehicle.reference_mass_kg)["friction_force_N"]
    assert late["vehicle_speed"].mean() == pytest.approx(speed, rel=5e-3)
    assert eq6 == pytest.approx(road_law(vehicle, speed, vehicle.reference_mass_kg) + friction, rel=0.01)


def test_energy_is_conserved_over_a_drive(vehicle):
    """Engine work = kinetic + potential + all losses (+ gear-set inertia switches) over an urban drive
    on a hilly road; the integrator's work terms are exact, so 1e-6 of the engine work."""
    run = manoeuvres.urban(np.random.default_rng(4), duration_s=90.0,
                           grade=manoeuvres.GradeProfile.random(np.random.default_rng(5)))
    states = run_plant(vehicle, run, vehicle.mass_kg(300.0))
    last = states.iloc[-1]
    losses = sum(last[name] for name in CHANNELS if name.startswith("loss_"))
    balance = (last["energy_kinetic_J"] - states.attrs["initial_kinetic_energy_J"] + last["energy_potential_J"]
               + last["energy_switch_J"] + losses)
    assert last["gear"] >= 0 and states["gear"].max() >= 3  # the drive did shift
    assert last["energy_engine_J"] > 1e5
    assert balance == pytest.approx(last["energy_engine_J"], rel=1e-6)


def test_launch_peaks_near_0_2_g(vehicle):
    """Paper Fig. 3: a step-throttle launch peaks at about 0.2 g (here 0.15-0.25 g, 0.2 s mean)."""
    result = simulate(vehicle, manoeuvres.launch(), 300.0, seed=3, with_truth=False)
    accel = result.sensors["longitudinal_acceleration"] - result.sensor_effects["accelerometer_bias_mps2"]
    peak = accel.rolling(20).mean().max() / STANDARD_GRAVITY
    assert 0.15 < peak < 0.25
    assert result.sensors["gear"].max() >= 2


def test_same_seed_same_log_other_seed_other_noise(vehicle):
    run = manoeuvres.cruise(2, 30 / 3.6, duration_s=3.0)
    a = simulate(vehicle, run, 0.0, seed=11, with_truth=False).sensors
    b = simulate(vehicle, run, 0.0, seed=11, with_truth=False).sensors
    c = simulate(vehicle, run, 0.0, seed=12, with_truth=False).sensors
    assert a.equals(b)
    assert not a["longitudinal_acceleration"].equals(c["longitudinal_acceleration"])


def test_truth_sidecar_road_load_and_friction(vehicle):
    """Road-load truth: the quadratic reproduces the true law within 0.5 % over 20-120 km/h and scales
    A, B with mass; friction truth is positive and grows with speed in every gear."""
    light, heavy = road_load_truth(vehicle, 1810.0), road_load_truth(vehicle, 2310.0)
    v = np.linspace(20, 120, 11) / 3.6
    quad = light["a_N"] + light["b_N_per_mps"] * v + light["c_N_per_mps2"] * v**2
    assert np.allclose(quad, road_law(vehicle, v, 1810.0), rtol=5e-3)
    assert heavy["a_N"] / light["a_N"] == pytest.approx(2310 / 1810, rel=1e-3)
    assert heavy["c_N_per_mps2"] == pytest.approx(light["c_N_per_mps2"], rel=2e-2)
    for entry in friction_truth(vehicle).values():
        assert np.all(np.asarray(entry["force_N"]) > 0) and np.all(np.diff(entry["force_N"]) > 0)


def test_fixed_step_is_converged(vehicle):
    """Integrator error: a launch (with shifts and lock-up) at 1 ms vs 0.25 ms; speed within 0.01 m/s
    (0.1 % of 14 m/s), engine speed within 2 rad/s during shifts, distance within 0.1 %."""
    run = manoeuvres.launch()
    coarse = run_plant(vehicle, run, 2110.0, step_s=0.001)
    fine = run_plant(vehicle, run, 2110.0, step_s=0.00025, record_every=4)
    t = coarse["time_s"].to_numpy()
    for column, tolerance in (("speed_mps", 0.01), ("engine_speed_rad_s", 2.0)):
        reference = np.interp(t, fine["time_s"].to_numpy(), fine[column].to_numpy())
        assert np.max(np.abs(coarse[column].to_numpy() - reference)) < tolerance, column
    assert coarse["distance_m"].iloc[-1] == pytest.approx(fine["distance_m"].iloc[-1], rel=1e-3)


@pytest.mark.parametrize("extra_load_kg", [0.0, 500.0])
def test_paper_model_with_true_quantities_recovers_the_mass(vehicle, extra_load_kg):
    """The plant is the paper's physics plus what the paper leaves out: eq. 1-5 with the true T_Eout
    (T_Ein - J_E domega_E/dt), the published R_TC(SR), the truth friction and the truth equivalent
    mass (engine-out fit), over the Table 1 gate of a launch, give the true mass within 2 %.  The
    residual is what the paper's model leaves out: the mesh loss (2.2-3 % of the transmitted torque
    in gears 1-3) grows with the extra mass's torque and is not in the reference-mass calibration
    (about +0.7 % at 500 kg), tire slip and load transfer."""
    from pipelines.simulator.truth import friction_force_truth, inertia_truth

    sheet = vehicle.data_sheet()
    r = sheet.tire_effective_radius_m
    inertia = inertia_truth(vehicle)
    states = simulate(vehicle, manoeuvres.launch(throttle=0.46), extra_load_kg, seed=1, with_truth=False,
                      record_every=10).states
    engine_accel = np.gradient(states["engine_speed_rad_s"].to_numpy(), states["time_s"].to_numpy())
    gate = (states["gear"].between(1, 3) & states["speed_ratio"].between(0.5, 0.8)
            & (states["engine_speed_rad_s"] > 1500 * np.pi / 30) & (states["acceleration_mps2"] > 0.1 * 9.80665)
            & (states["gear_shift_active"] == 0)).to_numpy()
    s = states[gate]
    gear = s["gear"].to_numpy().astype(int)
    ratio = np.array([sheet.overall_ratio(g) for g in gear])
    torque_out = s["engine_torque_Nm"].to_numpy() - vehicle.engine.inertia_kg_m2 * engine_accel[gate]  # eq. 1
    traction = torque_out * sheet.torque_ratio(s["speed_ratio"].to_numpy()) * ratio / r  # eq. 2-4
    v, a = s["speed_mps"].to_numpy(), s["acceleration_mps2"].to_numpy()
    friction = np.array([friction_force_truth(vehicle, g, x) for g, x in zip(gear, v, strict=True)])
    equivalent = np.array([inertia[str(g)]["equivalent_mass_engine_out_kg"] for g in gear])
    rolling_per_kg = road_law(vehicle, v, 1.0) - road_law(vehicle, v, 0.0)
    # eq. 5 with the mass-proportional rolling resistance on the left: m (a + r(v)) = F - R_fr - R_aero - m_eq a
    mass = np.sum(traction - friction - road_law(vehicle, v, 0.0) - equivalent * a) / np.sum(a + rolling_per_kg)
    assert gate.sum() > 100
    assert mass == pytest.approx(vehicle.mass_kg(extra_load_kg), rel=0.02)
