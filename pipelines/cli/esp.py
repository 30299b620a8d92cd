"""``pipelines esp``: run an ESP case, or the whole matrix, on the simulated test vehicle.

One case: ``pipelines esp --vehicle V.toml --gains gains.toml --load 500 [--mass-estimate
REPLAY_OUT | --mass KG] --maneuver dlc|iso3888-2|sine-dwell --lac on|off [--esp on|off] -o OUTDIR``
writes OUTDIR/metrics.json, OUTDIR/timeseries.csv and the figures (PNG).
The matrix (``--matrix``, also the default when neither ``--load`` nor ``--maneuver`` is given):
0 / 500 kg x {no ESP, ESP without LAC, ESP with LAC} x the three manoeuvres, with the stability
limits; writes OUTDIR/report.html, report.md, results.json and the figures.  Without ``--gains`` a
reduced table is built first (OUTDIR/gains.toml).  ``--json`` prints the rows.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from logtools.errors import ConfigError
from logtools.io import atomic_write_bytes, atomic_write_text, check_output_path, read_toml, write_toml


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "esp", help="ESP simulation with load-adaptive control (one case or the matrix)",
        description="Simulates the ESP with and without load-adaptive control on the test vehicle's "
                    "two-track model: the paper's double lane change, ISO 3888-2, sine with dwell.")
    parser.add_argument("--vehicle", type=Path, required=True, help="vehicle data sheet (TOML)")
    parser.add_argument("--gains", type=Path, help="gain table from `pipelines esp-table` (default: build a reduced one)")
    parser.add_argument("--friction", type=Path, help="friction calibration (for building the table)")
    parser.add_argument("--inertia", type=Path, help="inertia calibration (for building the table)")
    parser.add_argument("--load", type=float, help="extra load in the luggage compartment [kg]")
    parser.add_argument("--load-position", type=float, default=0.4, help="load position behind the rear axle [m]")
    estimate = parser.add_mutually_exclusive_group()
    estimate.add_argument("--mass-estimate", type=Path,
                          help="replay output folder or its estimates.csv (mean of the ok estimates at --load)")
    estimate.add_argument("--mass", type=float, help="estimated total mass [kg] (default: the true mass)")
    parser.add_argument("--estimator", default="paper",
                        help="which replay estimator's estimates to use (default paper; any if absent)")
    parser.add_argument("--maneuver", choices=("dlc", "iso3888-2", "sine-dwell"), help="manoeuvre of one case")
    parser.add_argument("--lac", choices=("on", "off"), default="on", help="load-adaptive control (default on)")
    parser.add_argument("--esp", choices=("on", "off"), default="on", help="ESP (default on)")
    parser.add_argument("--speed", type=float, default=80.0, help="entry speed [km/h] (default 80)")
    parser.add_argument("--friction-coefficient", type=float, default=0.9, help="road friction mu (default 0.9)")
    parser.add_argument("--lac-threshold", type=float, default=100.0, help="LAC switching threshold [kg]")
    parser.add_argument("--matrix", action="store_true", help="run the case matrix and write one report page")
    parser.add_argument("--no-limits", action="store_true", help="matrix without the stability-limit speed sweeps")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    parser.add_argument("--force", action="store_true", help="write into an existing output folder")
    parser.add_argument("--json", action="store_true", help="print the result rows as JSON")
    parser.set_defaults(func=_do_esp)


# ---------------------------------------------------------------- inputs
def mass_estimates_from(path: Path) -> pd.DataFrame:
    """The ok rows of a replay's estimates.csv (a folder holding it, or the file)."""
    csv = path / "estimates.csv" if path.is_dir() else path
    if not csv.exists():
        raise FileNotFoundError(2, "No such file or directory (expected a replay output with estimates.csv)", str(csv))
    frame = pd.read_csv(csv)
    value = next((c for c in ("estimate_kg", "mass_kg", "estimated_mass_kg") if c in frame.columns), None)
    if value is None:
        raise ConfigError(f"{csv}: no estimate column (expected 'estimate_kg'); columns: {', '.join(frame.columns)}")
    if "status" in frame.columns:
        frame = frame[frame["status"].astype(str) == "ok"]
    frame = frame[np.isfinite(pd.to_numeric(frame[value], errors="coerce"))]
    return frame.rename(columns={value: "estimate_kg"})


def estimate_for_load(frame: pd.DataFrame, load_kg: float, source: str, estimator: str = "paper") -> float:
    """Mean estimate of ``estimator`` over the logs driven with ``load_kg`` (all rows when the file has
    no load column; the first estimator in name order when ``estimator`` is not in the file)."""
    rows = frame
    if "estimator" in rows.columns and rows["estimator"].nunique() > 1:
        preferred = estimator if estimator in set(rows["estimator"]) else sorted(rows["estimator"])[0]
        rows = rows[rows["estimator"] == preferred]
    if "extra_load_kg" in rows.columns:
        rows = rows[np.isclose(pd.to_numeric(rows["extra_load_kg"], errors="coerce"), load_kg)]
    if rows.empty:
        raise ConfigError(f"{source}: no ok mass estimate for an extra load of {load_kg:g} kg")
    return float(rows["estimate_kg"].mean())


def truth_plant(sheet):
    """The test vehicle: the simulator's TrueVehicle when the data sheet is its, else the hidden truth."""
    from pipelines.esp.plant import PlantParameters

    try:
        from pipelines.simulator.vehicle import default_vehicle

        vehicle = default_vehicle()
        if vehicle.data_sheet() == sheet:
            return PlantParameters.from_true_vehicle(vehicle)
    except ImportError:  # the simulator is optional for a user's own vehicle
        pass
    return PlantParameters.hidden_truth(sheet)


def _table(args: argparse.Namespace, sheet, output: Path):
    from pipelines.cli.esp_table import load_inputs
    from pipelines.esp.table import GainTable, TableOptions, build_table

    if args.gains:
        return GainTable.from_dict(read_toml(args.gains), source=str(args.gains))
    _, friction, inertia = load_inputs(args)
    table = build_table(sheet, TableOptions.reduced(), friction, inertia)
    write_toml(output / "gains.toml", table.to_dict(), header="reduced ESP gain table built by `pipelines esp`")
    return table


def _png(fig) -> bytes:
    from pipelines.report.html import render_png

    png = render_png(fig)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return png


def _jsonable(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.floating | np.integer):
        return _jsonable(value.item())
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def _rows_json(rows: list[dict]) -> str:
    return json.dumps([{k: _jsonable(v) for k, v in row.items()} for row in rows], indent=2)


# ---------------------------------------------------------------- command
def _do_esp(args: argparse.Namespace) -> int:
    from calib.vehicle import VehicleDataSheet
    from pipelines.esp.cases import (
        CaseSpec,
        amplitude_sweep,
        matrix_specs,
        run_case,
        run_matrix,
        stability_limit,
        timing_sweep,
    )
    from pipelines.esp.lac import LoadAdaptiveControl

    inputs = tuple(p for p in (args.vehicle, args.gains, args.friction, args.inertia, args.mass_estimate) if p)
    output = Path(args.output)
    if output.exists() and any(output.iterdir()) and not args.force:
        raise FileExistsError(f"{output}: exists and is not empty; pass --force to write into it")
    check_output_path(output, True, inputs)
    sheet = VehicleDataSheet.from_dict(read_toml(args.vehicle), source=str(args.vehicle))
    output.mkdir(parents=True, exist_ok=True)
    estimates = mass_estimates_from(args.mass_estimate) if args.mass_estimate else None
    table = _table(args, sheet, output)
    lac = LoadAdaptiveControl(table, sheet.nominal_mass_kg, threshold_kg=args.lac_threshold)
    truth = truth_plant(sheet)
    speed = args.speed / 3.6
    matrix = args.matrix or (args.load is None and args.maneuver is None)
    if matrix:
        loads = (0.0, 500.0) if args.load is None else (0.0, args.load)
        guesses = ({load: estimate_for_load(estimates, load, str(args.mass_estimate), args.estimator) for load in loads}
                   if estimates is not None else None)
        specs = matrix_specs(loads, mass_estimates=guesses, speed_mps=speed)
        specs = [replace(s, road_friction=args.friction_coefficient, load_behind_rear_axle_m=args.load_position)
                 for s in specs]
        results = run_matrix(truth, sheet, lac, specs, with_limits=not args.no_limits)
        rows = [r.row() for r in results]
        dlc_specs = [spec for spec in specs if spec.maneuver == "dlc"] if not args.no_limits else []
        sweep = [row for spec in dlc_specs for row in amplitude_sweep(truth, sheet, lac, spec)]
        timing = [row for spec in dlc_specs for row in timing_sweep(truth, sheet, lac, spec)]
        _write_matrix_report(output, table, results, rows, args, sweep, timing)
    else:
        if args.load is None or args.maneuver is None:
            raise ConfigError("one case needs --load and --maneuver (or use --matrix)")
        if args.mass is not None:
            mass_estimate = args.mass
        elif estimates is not None:
            mass_estimate = estimate_for_load(estimates, args.load, str(args.mass_estimate), args.estimator)
        else:
            mass_estimate = None
        spec = CaseSpec(load_kg=args.load, esp=args.esp == "on", lac=args.lac == "on", maneuver=args.maneuver,
                        mass_estimate_kg=mass_estimate, speed_mps=speed, road_friction=args.friction_coefficient,
                        load_behind_rear_axle_m=args.load_position)
        result = run_case(truth, sheet, lac, spec)
        if spec.maneuver in ("dlc", "iso3888-2"):
            limit, no_spin = stability_limit(truth, sheet, lac, spec)
            result = replace(result, stability_limit_mps=limit, extras={**result.extras, "spin_free_limit_mps": no_spin})
        rows = [result.row()]
        _write_case(output, result, rows)
    if args.json:
        print(_rows_json(rows))
    else:
        for row in rows:
            verdict = "PASS" if row["passed"] else "FAIL"
            mode = "no ESP" if not row["esp"] else ("LAC on" if row["lac"] else "LAC off")
            print(f"{row['maneuver']:>10}  {row['load_kg']:>5.0f} kg  {mode:<7}  {verdict}  {row['reason']}")
        print(f"wrote {output}")
    return 0


def _write_case(output: Path, result, rows: list[dict]) -> None:
    from pipelines.esp import figures

    atomic_write_text(output / "metrics.json", _rows_json(rows))
    atomic_write_text(output / "timeseries.csv", result.simulation.to_pandas().to_csv())
    atomic_write_bytes(output / "yaw_rate.png", _png(figures.yaw_rate_figure(result)))
    if result.spec.maneuver == "sine-dwell":
        atomic_write_bytes(output / "sine_with_dwell.png", _png(figures.sine_with_dwell_figure(result)))
    else:
        atomic_write_bytes(output / "trajectory.png", _png(figures.trajectory_figure([result], result.spec.label)))


def _case_name(row: dict) -> str:
    return f"{row['load_kg']:.0f} kg, " + ("no ESP" if not row["esp"] else ("LAC" if row["lac"] else "no LAC"))


def _write_matrix_report(output: Path, table, results, rows: list[dict], args: argparse.Namespace,
                         sweep: list[dict], timing: list[dict]) -> None:
    from pipelines.esp import figures
    from pipelines.report.html import HtmlReport

    report = HtmlReport("ESP with load-adaptive control: case matrix",
                        header={"vehicle": table.vehicle, "gain table": str(args.gains or "reduced, built here"),
                                "entry speed": f"{args.speed:g} km/h", "road friction": f"{args.friction_coefficient:g}",
                                "load position": f"{args.load_position:g} m behind the rear axle"})
    frame = pd.DataFrame(rows)
    shown = frame[["maneuver", "load_kg", "esp", "lac", "passed", "reason", "yaw_rate_rms_error_rad_s",
                   "peak_sideslip_rad", "peak_lateral_deviation_m", "brake_energy_J", "stability_limit_mps",
                   "spin_free_limit_mps", "reference_mass_kg", "characteristic_speed_mps"]]
    report.add_heading("Verdicts and metrics")
    report.add_table(shown, caption="One row per case (SI units; limits = highest passing entry speed, m/s)",
                     float_format=".3g")
    if sweep:
        report.add_heading("Open-loop DLC at other steering amplitudes")
        report.add_paragraph("Lateral offset reached before x = 45 m [m] (pass needs the vehicle fully in the "
                             "ISO 3888-2 side lane, then back in its own lane, no spin); / = verdict.")
        pivot = pd.DataFrame(sweep)
        pivot["case"] = [_case_name(r) for r in sweep]
        pivot["cell"] = [f"{r['lateral_offset_reached_m']:.2f} / {'pass' if r['passed'] else 'fail'}" for r in sweep]
        report.add_table(pivot.pivot(index="case", columns="amplitude_deg", values="cell").reset_index(),
                         caption="rows: case; columns: steering-wheel amplitude [deg]")
        atomic_write_text(output / "amplitude_sweep.json", _rows_json(sweep))
    if timing:
        report.add_heading("Open-loop DLC with other timings (+/-120 deg)")
        frame = pd.DataFrame(timing)
        frame["case"] = [_case_name(r) for r in timing]
        frame["timing"] = [f"{r['period_s']:g} s / {r['hold_s']:g} s" for r in timing]
        frame["cell"] = ["pass" if r["passed"] else "fail: " + str(r["reason"]).split(":")[0] for r in timing]
        report.add_table(frame.pivot(index="case", columns="timing", values="cell").reset_index(),
                         caption="columns: sine period / straight hold between the two lane changes")
        atomic_write_text(output / "timing_sweep.json", _rows_json(timing))
    images: dict[str, bytes] = {"gain_table.png": _png(figures.gain_table_figure(table))}
    for maneuver in dict.fromkeys(r.spec.maneuver for r in results):
        group = [r for r in results if r.spec.maneuver == maneuver]
        if maneuver != "sine-dwell":
            images[f"trajectory_{maneuver}.png"] = _png(figures.trajectory_figure(group, f"{maneuver}: trajectories"))
        for r in group:
            stem = f"{maneuver}_{r.spec.load_kg:.0f}kg_{'noesp' if not r.spec.esp else ('lac' if r.spec.lac else 'nolac')}"
            images[f"yaw_rate_{stem}.png"] = _png(figures.yaw_rate_figure(r))
            if maneuver == "sine-dwell":
                images[f"swd_{stem}.png"] = _png(figures.sine_with_dwell_figure(r))
    report.add_heading("Figures")
    for name, png in images.items():
        atomic_write_bytes(output / name, png)
        report.add_figure(png, caption=name[:-4].replace("_", " "))
    atomic_write_text(output / "report.html", report.to_html())
    markdown, md_images = report.to_markdown("figures")
    atomic_write_text(output / "report.md", markdown)
    for name, png in md_images.items():
        atomic_write_bytes(output / "figures" / name, png)
    atomic_write_text(output / "results.json", _rows_json(rows))
