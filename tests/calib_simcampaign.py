"""A small calibration campaign simulated in memory (for the calib tests and the accuracy script).

Runs the simulator's manoeuvres the way a test engineer drives them: coast-down run pairs in both
directions of one road, steady cruises per gear at the truth's stated speeds, constant-acceleration
ramps in gears 1-3 at three rates; all at the reference mass.  Returns canonical sensor frames
(what ``logtools.read_log`` returns for the written logs) and the truth sidecars.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from calib.friction import LogInput


@dataclass(frozen=True)
class Campaign:
    sheet: object
    friction_logs: list[LogInput]
    inertia_logs: list[LogInput]
    truth: dict
    vehicle: object


def simulate_campaign(seed: int, gears: tuple[int, ...] = (1, 2, 3, 4, 5, 6), coast_pairs: int = 2,
                      grade: float = 0.004, head_wind_mps: float = 1.5, cruise_s: float = 15.0,
                      inertia_gears: tuple[int, ...] = (1, 2, 3), vehicle=None,
                      cruise_speeds_kmh: dict[int, tuple[float, ...]] | None = None) -> Campaign:
    from pipelines.simulator import manoeuvres as m
    from pipelines.simulator.simulation import simulate
    from pipelines.simulator.truth import (
        CONSTANT_ACCEL_RATES_MPS2,
        CONSTANT_ACCEL_SPEEDS_KMH,
        CRUISE_SPEEDS_KMH,
    )
    from pipelines.simulator.vehicle import default_vehicle

    vehicle = vehicle or default_vehicle()
    mass = vehicle.reference_mass_kg
    friction_logs: list[LogInput] = []
    inertia_logs: list[LogInput] = []
    truth = None
    k = 0
    for pair in range(coast_pairs):
        for direction in (1, -1):
            run = m.coastdown(direction=direction, grade=grade, head_wind_mps=head_wind_mps)
            result = simulate(vehicle, run, 0.0, seed=seed * 1000 + k, with_truth=truth is None)
            truth = truth or result.truth
            friction_logs.append(LogInput(result.sensors, f"coastdown_{pair}_{direction:+d}", mass))
            k += 1
    speeds = cruise_speeds_kmh or CRUISE_SPEEDS_KMH
    for gear in gears:
        for speed in speeds[gear]:
            for direction in (1, -1):  # both directions of the road, one after the other
                run = m.cruise(gear, speed / 3.6, duration_s=cruise_s, grade=grade, head_wind_mps=head_wind_mps,
                               direction=direction)
                result = simulate(vehicle, run, 0.0, seed=seed * 1000 + k, with_truth=False)
                friction_logs.append(LogInput(result.sensors, f"cruise_g{gear}_{speed:.0f}_{direction:+d}", mass))
                k += 1
    for gear in inertia_gears:
        v0, v1 = CONSTANT_ACCEL_SPEEDS_KMH[gear]
        for rate in CONSTANT_ACCEL_RATES_MPS2[gear]:
            run = m.constant_acceleration(gear, rate, v0 / 3.6, v1 / 3.6, grade=grade, head_wind_mps=head_wind_mps)
            result = simulate(vehicle, run, 0.0, seed=seed * 1000 + k, with_truth=False)
            inertia_logs.append(LogInput(result.sensors, f"accel_g{gear}_{rate}", mass))
            k += 1
    return Campaign(vehicle.data_sheet(), friction_logs, inertia_logs, truth, vehicle)


def frame_summary(frame: pd.DataFrame) -> str:
    return f"{len(frame)} samples, {frame.index[-1]:.1f} s"
