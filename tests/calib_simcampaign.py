"""Calibration campaigns simulated in memory (for the calib tests and the accuracy script).

Uses the simulator's own campaign plan (``pipelines.simulator.campaign``): coast-down run pairs
and cruises per gear in both directions on proving-ground roads (grade and wind per pair),
constant-acceleration ramps in gears 1-3, all at the reference mass, from a seed.  The frames are
the simulator's sensor-level canonical signals (what ``logtools.read_log`` returns for the
written logs, without the CAN quantisation); the truth is the sidecar dict.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from calib.friction import LogInput
from calib.vehicle import VehicleDataSheet

CALIBRATION_KINDS = ("coastdown", "cruise", "constant_accel")


@dataclass(frozen=True)
class Campaign:
    """Friction logs (coast-downs, cruises), inertia logs (constant acceleration), truth, data sheet."""

    sheet: VehicleDataSheet
    friction_logs: list[LogInput]
    inertia_logs: list[LogInput]
    truth: dict[str, Any]
    vehicle: Any


def simulate_campaign(seed: int, small: bool = False, vehicle: Any = None, sensors: Any = None) -> Campaign:
    """The calibration part of ``plan_campaign(small)`` for ``seed``; ``sensors`` replaces the sensor model."""
    from pipelines.simulator.campaign import _streams, build_manoeuvre, campaign_vehicle, plan_campaign
    from pipelines.simulator.simulation import simulate

    vehicle = vehicle or campaign_vehicle(seed)
    if sensors is not None:
        vehicle = vehicle.with_changes(sensors=sensors)
    friction_logs: list[LogInput] = []
    inertia_logs: list[LogInput] = []
    truth: dict[str, Any] = {}
    for plan in plan_campaign(small):
        if plan.kind not in CALIBRATION_KINDS:
            continue
        _, sensor_seed, _ = _streams(seed, plan.index)
        result = simulate(vehicle, build_manoeuvre(plan, seed), plan.extra_load_kg, seed=sensor_seed,
                          with_truth=not truth)
        truth = truth or result.truth
        log = LogInput(result.sensors, plan.stem, vehicle.mass_kg(plan.extra_load_kg))
        (inertia_logs if plan.kind == "constant_accel" else friction_logs).append(log)
    return Campaign(vehicle.data_sheet(), friction_logs, inertia_logs, truth, vehicle)
