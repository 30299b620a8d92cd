"""Eq. 1 made explicit: the engine inertia J_E and the engine-out equivalent mass, against the
simulator's hidden truth (``pipelines.simulator``: its plant integrates the engine, converter and
driveline separately, so these are independent references)."""

from __future__ import annotations

import pytest

from calib.results import FrictionCalibration, GearFriction, RoadLoad
from pipelines.estimation.engine import fit_engine_out_inertia
from pipelines.estimation.model import engine_inertia_fit
from pipelines.simulator import default_vehicle, manoeuvres, simulate

VEHICLE = default_vehicle()
SHEET = VEHICLE.data_sheet()


def truth_friction(truth: dict) -> FrictionCalibration:
    """Friction calibration built from the truth sidecar (TRUTH-CALIBRATED: tests only)."""
    road = truth["road_load"]
    gears = tuple(GearFriction(int(g), tuple(d["speed_mps"]), tuple(d["force_N"]), tuple(0.0 for _ in d["force_N"]))
                  for g, d in truth["friction"].items())
    return FrictionCalibration(RoadLoad(road["a_N"], road["b_N_per_mps"], road["c_N_per_mps2"], road["mass_kg"]),
                               gears, engine_torque_gain=truth["sensor"]["engine_torque_gain"])


@pytest.fixture(scope="module")
def gear1_runs():
    runs = []
    for rate in (0.6, 1.0, 1.4):
        result = simulate(VEHICLE, manoeuvres.constant_acceleration(1, rate, 8 / 3.6, 30 / 3.6), 0.0, seed=7,
                          log_name=f"ca{rate}")
        runs.append(result)
    return runs


def test_engine_inertia_from_the_converter_relation() -> None:
    # Reference: the simulator's J_E (EngineParameters.inertia_kg_m2 = 0.21 kg m^2); tolerance 5 %
    # (noise, the oil pump's speed-dependent drag left in the constant term)
    result = simulate(VEHICLE, manoeuvres.launch(throttle=0.45), 300.0, seed=4, with_truth=False)
    inertia, offset, n = engine_inertia_fit(result.sensors, SHEET, result.sensor_effects["engine_torque_gain"])
    assert n > 100
    assert inertia == pytest.approx(VEHICLE.engine.inertia_kg_m2, rel=0.05)
    assert 0.0 < offset < 5.0  # the oil-pump drag, 1.5 N m + 0.004 N m s / rad x omega_E


def test_engine_out_equivalent_mass_matches_the_truth(gear1_runs) -> None:
    # Reference: the truth sidecar's engine-out equivalent mass of gear 1 (eq. 7 with eq. 1 explicit on
    # noise-free runs); tolerance 20 %: a through-origin fit over three windows (the truth's fit has an
    # intercept), wheel-speed acceleration and the logged signals' noise, delays and quantisation
    truth = gear1_runs[0].truth
    logs = [(f"run{k}", run.sensors, run.true_mass_kg) for k, run in enumerate(gear1_runs)]
    fit = fit_engine_out_inertia(logs, SHEET, truth_friction(truth), torque_lag_s=0.0,
                                 engine_inertia_kg_m2=VEHICLE.engine.inertia_kg_m2)
    gear1 = dict(fit.rotating_mass_kg)[1]
    assert gear1 == pytest.approx(truth["inertia"]["1"]["equivalent_mass_engine_out_kg"], rel=0.20)
    # steady runs excite J_E less than launches (their own fit is low by ~10 %): that is why the
    # replay takes the drives' median; the runs' own median is still within 15 %
    alone = fit_engine_out_inertia(logs, SHEET, truth_friction(truth), torque_lag_s=0.0)
    assert alone.engine_inertia_kg_m2 == pytest.approx(VEHICLE.engine.inertia_kg_m2, rel=0.15)


def test_engine_out_inertia_file_round_trip() -> None:
    from logtools.errors import ConfigError
    from pipelines.estimation.engine import EngineOutInertia

    fit = EngineOutInertia(0.21, ((1, 236.0, 9.0, 0.0, 3), (2, 146.0, 5.0, 1.5, 3)))
    assert EngineOutInertia.from_dict(fit.to_dict()) == fit
    assert dict(fit.rotating_mass_kg) == {1: 236.0, 2: 146.0}
    with pytest.raises(ConfigError, match=r"engine_inertia\.toml: not an engine-out inertia file"):
        EngineOutInertia.from_dict({"gear": []}, source="engine_inertia.toml")
