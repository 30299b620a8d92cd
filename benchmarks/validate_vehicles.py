"""Validate the chain on every car of the simulator's family (issue 10's "Done when").

    .venv/bin/python benchmarks/validate_vehicles.py [--json] [--vehicles NAME ...] [--small] [--seed N]
                                                     [--workers N] [--keep DIR]

For each vehicle: write its campaign as its test engineer planned it (``pipelines simulate
--vehicle NAME``; into a temporary folder, or ``--keep DIR/NAME``), then run the chain as a user
would, through the library calls the commands use: ``logtools.read_log`` with the car's DBC and
signal map, ``calib.friction.calibrate_friction`` on the coast-downs and cruises,
``calib.inertia.calibrate_inertia`` on the constant-acceleration runs, and
``pipelines.replay.replay_log`` with the default ``ReplayConfig()`` on every launch and urban drive.
Prints per vehicle: the calibration's error against the truth sidecars per gear (friction per
speed, and the equivalent mass the replay uses), measured and modelled apart (a friction point is
modelled when the calibration marks it so); drives estimated / drives; Table 2 of the paper
estimator per load (error of the average) and the worst single test.  ``--json`` prints
``{"vehicles": [{"name", "drives", "estimated", "calib_max_abs_error_pct_measured",
"calib_max_abs_error_pct_modelled", "avg_error_pct_by_load": {"<load kg>": pct},
"max_abs_single_error_pct", "calib_measured_within_2std_share"}]}`` (the last: the share of measured friction
points within two of their stated std of the truth).  A vehicle whose chain fails prints why in one line; the run
goes on.  Targets (issue 10): every drive estimated, |error of the average| <= 1 % per load, every
single test <= 3 %, measured calibration within 5 %, modelled within 10 %.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import tempfile
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CALIBRATION_MANOEUVRES = ("coastdown", "cruise")
INERTIA_MANOEUVRES = ("constant_accel",)
DRIVE_MANOEUVRES = ("launch", "urban")


def _point_modelled(gear: Any, index: int) -> bool:
    """Whether the calibration marks friction point ``index`` of ``gear`` as modelled (not measured);
    until the calibration marks any, every point counts as measured."""
    for attribute in ("modelled", "is_modelled", "source"):
        flag = getattr(gear, attribute, None)
        if flag is None:
            continue
        if isinstance(flag, str):
            return flag == "modelled"
        if isinstance(flag, bool):
            return flag
        try:
            item = flag[index]
        except (TypeError, IndexError):
            continue
        return item == "modelled" if isinstance(item, str) else bool(item)
    return False


def friction_errors(calibration: Any, truth: dict[str, Any]) -> list[dict[str, Any]]:
    """Per calibrated (gear, speed): calibrated and true friction [N], error [%], modelled or not.

    The truth is relative to what the calibration's road load is: a neutral coast-down measures the
    road load plus the output side's drag, so ``friction_vs_coastdown`` when the sidecar has it."""
    table = truth.get("friction_vs_coastdown", truth["friction"])
    rows = []
    for gear in calibration.gears:
        entry = table.get(str(gear.gear))
        if entry is None:
            continue
        stds = gear.std_N if len(gear.std_N) == len(gear.speed_mps) else (float("nan"),) * len(gear.speed_mps)
        for index, (speed, force, std) in enumerate(zip(gear.speed_mps, gear.force_N, stds, strict=True)):
            inside = entry["speed_mps"][0] - 1e-6 <= speed <= entry["speed_mps"][-1] + 1e-6
            expected = float(np.interp(speed, entry["speed_mps"], entry["force_N"]))
            rows.append({"gear": gear.gear, "speed_kmh": 3.6 * speed, "force_N": float(force), "truth_N": expected,
                         "std_N": float(std), "within_2std": bool(abs(force - expected) <= 2.0 * std),
                         "error_pct": 100.0 * (force - expected) / expected, "modelled": _point_modelled(gear, index),
                         "truth_stated": inside})
    return rows


def inertia_errors(calibration: Any, truth: dict[str, Any]) -> list[dict[str, Any]]:
    """Per gear: the equivalent mass the replay uses (engine-out with J_E explicit, else lumped) against
    the truth [kg, %]; modelled when the calibration marks the gear so."""
    explicit = getattr(calibration, "has_engine_inertia", False)
    field = "equivalent_mass_engine_out_kg" if explicit else "equivalent_mass_kg"
    rows = []
    for gear in calibration.gears:
        entry = truth["inertia"].get(str(gear.gear))
        if entry is None or field not in entry:
            continue
        value = float(getattr(gear, field))
        expected = float(entry[field])
        rows.append({"gear": gear.gear, "quantity": field, "value_kg": value, "truth_kg": expected,
                     "error_pct": 100.0 * (value - expected) / expected, "modelled": _point_modelled(gear, 0)})
    return rows


def legacy_sheet(data: dict[str, Any]) -> dict[str, Any]:
    """The data sheet in the keys ``VehicleDataSheet.from_dict`` read before issue 10 (for ``--legacy-sheet``):
    ``transmission.lockup_gears`` instead of ``[lockup]`` (its speed rules dropped), the capacity
    as K in rad/s / sqrt(N m), no air density."""
    out = {key: dict(value) if isinstance(value, dict) else value for key, value in data.items()}
    lockup = out.pop("lockup", {"gears": []})
    out["transmission"]["lockup_gears"] = list(lockup["gears"])
    converter = out["torque_converter"]
    rpm = 2.0 * math.pi / 60.0
    if "k_factor_rpm_per_sqrt_Nm" in converter:
        converter["capacity_factor_rad_s_per_sqrt_Nm"] = [k * rpm for k in converter.pop("k_factor_rpm_per_sqrt_Nm")]
    if "capacity_Nm_per_rpm2" in converter:
        converter["capacity_factor_rad_s_per_sqrt_Nm"] = [rpm / math.sqrt(c)
                                                          for c in converter.pop("capacity_Nm_per_rpm2")]
    out["aero"].pop("air_density_kg_m3", None)
    return out


def _max_abs(values: list[float]) -> float | None:
    finite = [abs(v) for v in values if math.isfinite(v)]
    return max(finite) if finite else None


def validate_vehicle(name: str, seed: int, small: bool, keep: Path | None, legacy: bool = False) -> dict[str, Any]:
    """Generate one car's campaign and run the chain on it; the figures (see module docstring)."""
    with tempfile.TemporaryDirectory(prefix=f"validate_{name}_") as scratch:
        folder = (keep / name) if keep is not None else Path(scratch)
        return _validate_in(name, seed, small, folder, legacy)


def _validate_in(name: str, seed: int, small: bool, folder: Path, legacy: bool = False) -> dict[str, Any]:
    from pipelines.simulator.family import write_family_campaign

    started = time.perf_counter()
    write_family_campaign(name, folder, seed, small=small, force=True, progress=False)
    result = run_chain(name, folder, legacy)
    result["_detail"]["seconds"]["generate"] = time.perf_counter() - started - result["_detail"]["seconds"]["total"]
    result["_detail"]["seconds"]["total"] = time.perf_counter() - started
    return result


def run_chain(name: str, folder: Path, legacy: bool = False) -> dict[str, Any]:
    """The chain on a written campaign in ``folder`` (manifest, logs, truth, vehicle.toml, DBC, map)."""
    import pandas as pd

    import logtools
    from calib.friction import LogInput, calibrate_friction
    from calib.inertia import calibrate_inertia
    from calib.vehicle import VehicleDataSheet
    from logtools.io import read_toml
    from pipelines.accuracy import table2
    from pipelines.estimation.base import EstimationError
    from pipelines.replay import LogFailure, ReplayConfig, estimate_rows, replay_log
    started = time.perf_counter()
    sheet_data = read_toml(folder / "vehicle.toml")
    sheet = VehicleDataSheet.from_dict(legacy_sheet(sheet_data) if legacy else sheet_data,
                                       source=str(folder / "vehicle.toml"))
    dbc = logtools.load_dbc(folder / "vehicle.dbc")
    signal_map = logtools.load_signal_map(folder / "signal_map.toml")
    with open(folder / "manifest.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))

    frames: dict[str, Any] = {}  # each log read once: calibration, turbine lag and replay share them

    def read(row: dict[str, str]) -> Any:
        if row["log"] not in frames:
            frames[row["log"]] = logtools.read_log(folder / row["log"], dbc=dbc, signal_map=signal_map, rate_hz=100.0)
        return frames[row["log"]]

    friction_logs = [LogInput(read(r), r["log"], float(r["true_mass_kg"])) for r in rows
                     if r["manoeuvre"] in CALIBRATION_MANOEUVRES]
    inertia_logs = [LogInput(read(r), r["log"], float(r["true_mass_kg"])) for r in rows
                    if r["manoeuvre"] in INERTIA_MANOEUVRES]
    truth = json.loads((folder / rows[0]["truth"]).read_text())
    friction = calibrate_friction(friction_logs, sheet, transient_logs=inertia_logs)  # as calib friction MANIFEST does
    lag_logs = [LogInput(read(r), r["log"], float(r["true_mass_kg"])) for r in rows
                if r["manoeuvre"] not in INERTIA_MANOEUVRES]
    inertia = calibrate_inertia(inertia_logs, sheet, friction.calibration,  # as calib inertia MANIFEST does
                                lag_logs=lag_logs)
    calibrated_s = time.perf_counter() - started

    drives = [r for r in rows if r["manoeuvre"] in DRIVE_MANOEUVRES]
    replays, failures = [], []
    config = ReplayConfig()
    for row in drives:
        try:
            replays.append(replay_log(row["log"], read(row), sheet, friction.calibration, inertia.calibration, config))
        except (EstimationError, logtools.LogtoolsError, KeyError, ValueError) as exc:
            failures.append(LogFailure(row["log"], f"{type(exc).__name__}: {exc}".splitlines()[0]))
    manifest = pd.DataFrame(drives)
    for column in ("extra_load_kg", "true_mass_kg"):
        manifest[column] = manifest[column].astype(float)
    estimates = estimate_rows(replays, manifest, failures)
    table = table2(estimates)
    paper = table[table["estimator"] == "paper"]
    paper_tests = estimates[(estimates["status"] == "ok") & (estimates["estimator"] == "paper")]

    friction_rows = friction_errors(friction.calibration, truth)
    inertia_rows = inertia_errors(inertia.calibration, truth)
    calibration_rows = [dict(r, kind="friction") for r in friction_rows] + [dict(r, kind="inertia") for r in inertia_rows]
    # only where the truth sidecar states a value (a held-flat truth beyond its grid is no oracle)
    measured = [r["error_pct"] for r in calibration_rows if not r["modelled"] and r.get("truth_stated", True)]
    modelled = [r["error_pct"] for r in calibration_rows if r["modelled"] and r.get("truth_stated", True)]
    single = [float(v) for v in paper_tests["error_pct"]]
    stated = [r for r in friction_rows if r["truth_stated"] and not r["modelled"]]
    return {
        "name": name,
        "drives": len(drives),
        "estimated": len({r.log for r in replays}),
        "calib_max_abs_error_pct_measured": _max_abs(measured),
        "calib_max_abs_error_pct_modelled": _max_abs(modelled),
        "avg_error_pct_by_load": {f"{row.extra_load_kg:g}": float(row.avg_error_pct) for row in paper.itertuples()},
        "max_abs_single_error_pct": _max_abs(single),
        # how honest the stated uncertainty is: measured friction points within 2 of their stated std
        "calib_measured_within_2std_share": (sum(r["within_2std"] for r in stated) / len(stated)) if stated else None,
        "_detail": {
            "friction": friction_rows, "inertia": inertia_rows,
            "failures": [{"log": f.log, "reason": f.reason} for f in failures],
            "table2": paper.to_dict("records"),
            "worst_test": (paper_tests.loc[paper_tests["error_pct"].abs().idxmax(), ["log", "error_pct"]].to_dict()
                           if len(paper_tests) else None),
            "n_gears": len(sheet.gear_ratios),
            "calibrated_gears": [g.gear for g in friction.calibration.gears],
            "inertia_gears": [g.gear for g in inertia.calibration.gears],
            "notes": list(getattr(friction, "notes", ())) + list(getattr(inertia, "notes", ())),
            "seconds": {"generate": 0.0, "calibrate": calibrated_s,
                        "total": time.perf_counter() - started},
        },
    }


def _run_one(name: str, seed: int, small: bool, keep: str | None, legacy: bool = False) -> dict[str, Any]:
    try:
        return validate_vehicle(name, seed, small, Path(keep) if keep else None, legacy)
    except Exception as exc:  # a car whose chain fails is reported, the others still run
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return {"name": name, "error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''} "
                                       f"({Path(where.filename).name}:{where.lineno})"}


def _pct(value: float | None) -> str:
    return "  n/a" if value is None else f"{value:5.2f} %"


def print_report(result: dict[str, Any]) -> None:
    name = result["name"]
    if "error" in result:
        print(f"== {name}: chain failed: {result['error']}")
        return
    detail = result["_detail"]
    print(f"== {name}: {result['estimated']}/{result['drives']} drives estimated; calibration max |error| measured "
          f"{_pct(result['calib_max_abs_error_pct_measured'])}, modelled {_pct(result['calib_max_abs_error_pct_modelled'])}"
          f"  ({detail['seconds']['generate']:.0f} s generate, {detail['seconds']['total']:.0f} s total)")
    by_gear: dict[int, list[str]] = {}
    for row in detail["friction"]:
        flag = "M" if row["modelled"] else ""
        stated = "" if row["truth_stated"] else "?"
        by_gear.setdefault(row["gear"], []).append(f"{row['speed_kmh']:.0f}{flag}{stated} {row['error_pct']:+.1f}% "
                                                   f"({row['force_N'] - row['truth_N']:+.0f} N)")
    for gear in sorted(by_gear):
        print(f"   friction gear {gear} [km/h error]: " + ", ".join(by_gear[gear]))
    if result.get("calib_measured_within_2std_share") is not None:
        print(f"   measured friction points within 2 stated std of the truth: "
              f"{100 * result['calib_measured_within_2std_share']:.0f} %")
    missing = sorted(set(range(1, detail["n_gears"] + 1)) - set(by_gear))
    if missing:
        print(f"   friction: no calibration for gear(s) {missing}")
    for row in detail["inertia"]:
        print(f"   {row['quantity']} gear {row['gear']}: {row['value_kg']:.1f} kg vs {row['truth_kg']:.1f} kg "
              f"({row['error_pct']:+.1f} %){' modelled' if row['modelled'] else ''}")
    for row in detail["table2"]:
        print(f"   paper {row['extra_load_kg']:5.0f} kg: {row['n_tests']} tests, error of the average "
              f"{row['avg_error_pct']:+.2f} %, max single {row['max_abs_error_pct']:.2f} %")
    if detail["worst_test"]:
        print(f"   worst single test: {detail['worst_test']['log']} {detail['worst_test']['error_pct']:+.2f} %")
    for failure in detail["failures"]:
        print(f"   no estimate: {failure['log']}: {failure['reason']}")


def main(argv: list[str] | None = None) -> int:
    from pipelines.simulator.family import FAMILY

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--vehicles", nargs="+", choices=list(FAMILY), default=list(FAMILY), metavar="NAME",
                        help=f"vehicles to validate (default: all: {', '.join(FAMILY)})")
    parser.add_argument("--small", action="store_true", help="the small campaigns (fast, fewer drives)")
    parser.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    parser.add_argument("--workers", type=int, default=1, help="vehicles validated in parallel (processes)")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="write the campaigns into DIR/NAME and keep them")
    parser.add_argument("--legacy-sheet", action="store_true",
                        help="read the data sheets in the pre-issue-10 keys (lock-up speed rules and the makers' "
                             "converter forms converted or dropped): the chain as it was")
    args = parser.parse_args(argv)
    jobs = [(name, args.seed, args.small, str(args.keep) if args.keep else None, args.legacy_sheet)
            for name in args.vehicles]
    if args.workers > 1:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            results = list(pool.map(_run_one, *zip(*jobs, strict=True)))
    else:
        results = [_run_one(*job) for job in jobs]
    if args.json:
        keys = ("name", "drives", "estimated", "calib_max_abs_error_pct_measured", "calib_max_abs_error_pct_modelled",
                "avg_error_pct_by_load", "max_abs_single_error_pct", "calib_measured_within_2std_share")
        for result in results:
            if "error" in result:
                print(f"{result['name']}: chain failed: {result['error']}", file=sys.stderr)
        print(json.dumps({"vehicles": [{key: r.get(key) for key in keys} for r in results]}, indent=1))
    else:
        for result in results:
            print_report(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
