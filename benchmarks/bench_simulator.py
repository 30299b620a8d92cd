"""Simulation speed of the longitudinal plant vs real time, on one core.

Side by side: the numba-compiled kernel (the product) and the very same kernel interpreted by
CPython (``integrate.py_func``, the alternative without numba), one run each after a warm-up
compile, reported as real-time factors and their ratio.  Run: ``.venv/bin/python benchmarks/bench_simulator.py``.
"""

from __future__ import annotations

import time

import numpy as np

from pipelines.simulator import default_vehicle, manoeuvres, plant, run_plant, simulation


def _time(function) -> float:
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


def main() -> None:
    vehicle = default_vehicle()
    urban = manoeuvres.urban(np.random.default_rng(1), duration_s=150.0,
                             grade=manoeuvres.GradeProfile.random(np.random.default_rng(2)))
    launch = manoeuvres.launch(duration_s=20.0, throttle_duration_s=11.0)
    run_plant(vehicle, launch, 2110.0)  # compile (or load the cache)
    urban_s = _time(lambda: run_plant(vehicle, urban, 2110.0))
    launch_s = _time(lambda: run_plant(vehicle, launch, 2110.0))
    compiled = plant.integrate
    simulation.integrate = compiled.py_func  # the same code, interpreted by CPython
    try:
        python_s = _time(lambda: run_plant(vehicle, launch, 2110.0))
    finally:
        simulation.integrate = compiled
    print("longitudinal plant, fixed 1 ms step, states recorded at 1 kHz, one core:")
    print(f"  urban drive {urban.duration_s:.0f} s, numba:   {urban_s:.3f} s = {urban.duration_s / urban_s:.0f}x real time")
    print(f"  launch {launch.duration_s:.0f} s, numba:        {launch_s:.3f} s = {launch.duration_s / launch_s:.0f}x real time")
    print(f"  launch {launch.duration_s:.0f} s, CPython:      {python_s:.3f} s = {launch.duration_s / python_s:.1f}x real time")
    print(f"  ratio numba / CPython on the launch: {python_s / launch_s:.0f}x")


if __name__ == "__main__":
    main()
