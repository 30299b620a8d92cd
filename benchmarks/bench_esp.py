"""ESP speed: a 10 s closed-loop manoeuvre at 1 kHz (numba vs the same code interpreted), and the
whole gain table on 2 cores.

    .venv/bin/python benchmarks/bench_esp.py            # full table
    .venv/bin/python benchmarks/bench_esp.py --reduced  # reduced table only

Requirements (issue 6): >= 100x real time on one core; the table in < 3 min on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SNIPPET = """
import math, time
from pipelines.esp import manoeuvres
from pipelines.esp.plant import ExtraLoad, PlantParameters
from pipelines.esp.controller import PidGains, controller_array
from pipelines.simulator.vehicle import default_vehicle
vehicle = default_vehicle()
sheet = vehicle.data_sheet()
plant = PlantParameters.from_true_vehicle(vehicle).with_load(ExtraLoad(500.0))
controller = controller_array(sheet, PidGains(150000.0, 4000.0, 3000.0), 27.0)
man = manoeuvres.paper_double_lane_change()
man = manoeuvres.Manoeuvre(**{**man.__dict__, "duration_s": DURATION})
manoeuvres.run(plant, controller, man)  # compile / warm up
best = math.inf
for _ in range(REPEATS):
    start = time.perf_counter()
    result = manoeuvres.run(plant, controller, man)
    best = min(best, time.perf_counter() - start)
print(best, result.duration_s)
"""


def closed_loop_seconds(duration_s: float, repeats: int, jit: bool) -> tuple[float, float]:
    env = dict(os.environ)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    code = SNIPPET.replace("DURATION", repr(duration_s)).replace("REPEATS", str(repeats))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    wall, simulated = map(float, out.stdout.split())
    return wall, simulated


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reduced", action="store_true", help="build only the reduced table")
    args = parser.parse_args()

    wall, simulated = closed_loop_seconds(10.0, 5, jit=True)
    wall_py, simulated_py = closed_loop_seconds(1.0, 1, jit=False)
    print(f"closed loop (plant + ESP, 1 kHz), numba:       {simulated:.1f} s simulated in {wall * 1e3:.1f} ms "
          f"-> {simulated / wall:.0f}x real time (requirement >= 100x)")
    print(f"closed loop, same code interpreted (no JIT):   {simulated_py:.1f} s simulated in {wall_py:.2f} s "
          f"-> {simulated_py / wall_py:.1f}x real time")
    print(f"numba / interpreted speed ratio: {(simulated / wall) / (simulated_py / wall_py):.0f}x")

    from pipelines.esp.table import TableOptions, build_table, mass_grid
    from pipelines.simulator.vehicle import default_vehicle

    sheet = default_vehicle().data_sheet()
    for name, options in (("reduced", TableOptions.reduced()),) + (() if args.reduced else (("full", TableOptions()),)):
        start = time.perf_counter()
        table = build_table(sheet, options)
        elapsed = time.perf_counter() - start
        evaluations = sum(e.evaluations for e in table.entries)
        print(f"gain table ({name}: {len(mass_grid(sheet.nominal_mass_kg, options))} masses, "
              f"{options.max_iterations} iterations, {options.workers} workers): {elapsed:.1f} s, "
              f"{evaluations} cost evaluations (requirement < 180 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
