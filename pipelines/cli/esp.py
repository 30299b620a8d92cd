"""``pipelines esp``: run an ESP case, or the whole matrix, on the simulated test vehicle.

One case: ``pipelines esp --vehicle V.toml [--calibration DIR] [--gains gains.json] --load 500 [--mass-estimate
REPLAY_OUT | --total-mass-kg KG] --manoeuvre dlc|iso3888-1|iso3888-2|sine-dwell --lac on|off [--esp on|off]
[--speed-kmh 80] -o OUTDIR`` writes OUTDIR/metrics.json, OUTDIR/timeseries.csv and the figures (PNG), and
prints the verdict and the mass line (total mass, what LAC saw, whether it switched).
The matrix (``--matrix``, also the default when neither ``--load`` nor ``--maneuver`` is given) is
:func:`pipelines.esp.study.run_esp_study`: 0 / 500 kg x {no ESP, ESP nominal, ESP with LAC} x the four
manoeuvres with pass bands over 40-120 km/h; writes OUTDIR/study.json (``cases``, ``lac_effect``),
OUTDIR/verdict.txt, OUTDIR/report.html and the figures.  Without ``--gains`` the committed table
``pipelines/esp/data/gains.json`` is used.  ``--json`` prints the study (matrix) or the rows (one case).
Each stage longer than 2 s shows one progress line on stderr (a terminal only).  ``--speed`` (of
``--speed-kmh``) and ``--mass`` (of ``--total-mass-kg``: the estimated total mass, where ``calib
--unloaded-mass-kg`` is the weighed unloaded one) are old spellings, still accepted with one ``warning:`` line.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd
from calib.cli._common import _OldSpelling
from logtools.errors import ConfigError
from logtools.io import atomic_write_bytes, atomic_write_text, read_toml, write_toml


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "esp", help="ESP simulation with load-adaptive control (one case or the matrix)",
        description="Simulates the ESP with and without load-adaptive control on the test vehicle's "
                    "two-track model: the paper's double lane change, ISO 3888-2, sine with dwell.")
    parser.add_argument("--vehicle", type=Path, help="vehicle data sheet (TOML; default: DIR/vehicle.toml of --calibration)")
    parser.add_argument("--gains", type=Path,
                        help="gain table from `pipelines esp-table`, JSON or TOML (default: the committed table when it "
                             "is this vehicle's, else a reduced one built here)")
    parser.add_argument("--calibration", type=Path, metavar="DIR",
                        help="folder holding friction.toml, inertia.toml [, vehicle.toml] (as `pipelines replay` takes it)")
    parser.add_argument("--friction", type=Path, help="friction calibration (for building the table)")
    parser.add_argument("--inertia", type=Path, help="inertia calibration (for building the table)")
    parser.add_argument("--load", type=float, help="extra load in the luggage compartment [kg]")
    parser.add_argument("--load-position", type=float, default=0.4, help="load position behind the rear axle [m]")
    estimate = parser.add_mutually_exclusive_group()
    estimate.add_argument("--mass-estimate", type=Path,
                          help="replay output folder or its estimates.csv (mean of the ok estimates at --load)")
    estimate.add_argument("--total-mass-kg", type=float, dest="mass", metavar="KG",
                          help="estimated total mass LAC sees [kg] (vehicle + extra load; default: the true mass)")
    estimate.add_argument("--mass", type=float, dest="mass", action=_OldSpelling, help=argparse.SUPPRESS)
    parser.add_argument("--estimator", default="paper",
                        help="which replay estimator's estimates to use (default paper; any if absent)")
    parser.add_argument("--manoeuvre", "--maneuver", dest="maneuver", choices=("dlc", "iso3888-1", "iso3888-2", "sine-dwell"),
                        help="manoeuvre of one case")
    parser.add_argument("--lac", choices=("on", "off"), default="on", help="load-adaptive control (default on)")
    parser.add_argument("--esp", choices=("on", "off"), default="on", help="ESP (default on)")
    parser.add_argument("--speed-kmh", type=float, default=80.0, metavar="KMH",
                        help="entry speed [km/h] (default 80; the one option not in SI: speeds of these tests are "
                             "given in km/h by ISO 3888 and FMVSS 126)")
    parser.add_argument("--speed", type=float, dest="speed_kmh", action=_OldSpelling, help=argparse.SUPPRESS)
    parser.add_argument("--friction-coefficient", type=float, default=0.9, help="road friction mu (default 0.9)")
    parser.add_argument("--lac-threshold", type=float, default=100.0, help="LAC switching threshold [kg]")
    parser.add_argument("--matrix", action="store_true", help="run the case matrix and write one report page")
    parser.add_argument("--driver", choices=("fixed", "adapted"), default="fixed",
                        help="closed-loop driver of the matrix: 'fixed' (tuned once on the unloaded car without ESP, "
                             "the default) or 'adapted' (its steer gain and preview shifted to the car it drives, as a "
                             "test driver learns the loaded car; docs/esp.md)")
    parser.add_argument("--no-limits", action="store_true", help="matrix without the pass-band speed sweeps")
    parser.add_argument("--robustness", action="store_true",
                        help="matrix: also the open-loop DLC over timings x mu 0.9/0.5/0.3 (robustness.json)")
    parser.add_argument("--online", action="store_true",
                        help="matrix: also LAC online after a launch, estimate right / 10 %% high / low (online.json)")
    parser.add_argument("--sensitivity", action="store_true",
                        help="matrix: also LAC's effect over tire, brake and load-position variants (sensitivity.json)")
    parser.add_argument("--workers", type=int, default=2, metavar="N",
                        help="parallel workers (processes) for the matrix's speed sweeps (default 2)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    parser.add_argument("--force", action="store_true", help="replace a non-empty output folder as a whole")
    parser.add_argument("--json", action="store_true", help="print the result rows as JSON")
    parser.set_defaults(func=_do_esp)


# ---------------------------------------------------------------- inputs
def mass_estimates_from(path: Path) -> pd.DataFrame:
    """The ok rows of a replay's estimates.csv (a folder holding it, or the file)."""
    import pandas as pd

    from logtools.io import COMPLETE_MARK, is_complete

    if path.is_dir() and not is_complete(path):
        raise ConfigError(f"{path}: not a finished replay output (no {COMPLETE_MARK}: the run that wrote it was "
                          "interrupted or is still running); run `pipelines replay` into it again")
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
    import pandas as pd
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
    from pipelines.esp.study import truth_plant as study_truth

    return study_truth(sheet)


def _table(args: argparse.Namespace, sheet, output: Path):
    from pipelines.cli.esp_table import load_inputs, read_gain_table
    from pipelines.esp.table import COMMITTED_TABLE, TableOptions, build_table

    if args.gains:
        return read_gain_table(args.gains)
    if COMMITTED_TABLE.exists():
        committed = read_gain_table(COMMITTED_TABLE)
        if committed.vehicle == sheet.name and committed.curb_mass_kg == sheet.nominal_mass_kg:
            return committed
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
    from logtools.io import check_not_input, output_folder
    from pipelines.cli.esp_table import input_paths

    paths = input_paths(args)
    args.vehicle, args.friction, args.inertia = paths["vehicle"], paths["friction"], paths["inertia"]
    inputs = tuple(p for p in (*paths.values(), args.gains, args.mass_estimate) if p)
    shown = Path(args.output)
    check_not_input(shown, inputs)
    sheet = VehicleDataSheet.from_dict(read_toml(args.vehicle), source=str(args.vehicle))
    estimates = mass_estimates_from(args.mass_estimate) if args.mass_estimate else None
    # built whole beside the folder and renamed into place (a non-empty folder needs --force)
    with output_folder(shown, force=args.force, inputs=inputs, command="pipelines esp") as output:
        return _esp_into(args, sheet, estimates, output, shown)


def _esp_into(args: argparse.Namespace, sheet, estimates, output: Path, shown: Path) -> int:
    from logtools.progress import stage
    from pipelines.esp.cases import CaseSpec, run_case, stability_limit
    from pipelines.esp.lac import LoadAdaptiveControl

    table = _table(args, sheet, output)
    lac = LoadAdaptiveControl(table, sheet.nominal_mass_kg, threshold_kg=args.lac_threshold)
    truth = truth_plant(sheet)
    speed = args.speed_kmh / 3.6
    matrix = args.matrix or (args.load is None and args.maneuver is None)
    if matrix:
        from pipelines.esp.study import lac_verdict, loaded, run_esp_study

        loads = (0.0, 500.0) if args.load is None else (0.0, args.load)
        guesses = ({load: estimate_for_load(estimates, load, str(args.mass_estimate), args.estimator) for load in loads}
                   if estimates is not None else None)
        with stage("esp: case matrix (manoeuvres x loads x cases, pass bands)"):
            study = run_esp_study(sheet, table, truth=truth, loads_kg=loads, mass_estimates_kg=guesses,
                                  speed_kmh=args.speed_kmh, road_friction=args.friction_coefficient,
                                  load_behind_rear_axle_m=args.load_position, with_bands=not args.no_limits,
                                  lac_threshold_kg=args.lac_threshold, workers=max(1, args.workers),
                                  driver=args.driver)
        _write_study(output, table, study, args)
        online_rows = None
        if args.robustness:
            from pipelines.esp.study import robustness_table

            with stage("esp: robustness (DLC timings x road friction)"):
                rows = robustness_table(sheet, table, truth, loads_kg=loads, speed_kmh=args.speed_kmh,
                                        load_behind_rear_axle_m=args.load_position)
            atomic_write_text(output / "robustness.json", json.dumps(rows, indent=2))
        if args.online:
            from pipelines.esp.online import online_lac_study

            with stage("esp: LAC online (launch, RLS, manoeuvres)"):
                online_rows = online_lac_study(sheet, table, truth, extra_load_kg=loads[-1],
                                               workers=max(1, args.workers), speed_kmh=args.speed_kmh,
                                               with_bands=not args.no_limits)
            atomic_write_text(output / "online.json", json.dumps(online_rows, indent=2))
        if args.sensitivity:
            from pipelines.esp.study import sensitivity_table

            with stage("esp: sensitivity (tire, brake and load-position variants)"):
                rows = sensitivity_table(sheet, table, truth, extra_load_kg=loads[-1], workers=max(1, args.workers),
                                         driver=args.driver)
            atomic_write_text(output / "sensitivity.json", json.dumps(rows, indent=2))
        if args.json:
            print(json.dumps(study.to_dict(), indent=2))
            return 0
        for case in study.cases:
            bands = ", ".join(f"{a:g}-{b:g}" for a, b in case.pass_band_kmh) or "-"
            print(f"{case.manoeuvre:>10}  {case.extra_load_kg:>5.0f} kg  {case.case:<11}  "
                  f"{'PASS' if case.passed else 'FAIL'}  band {bands} km/h  {case.reason}")
        for load in loads:
            mass = loaded(truth, load, args.load_position).mass_kg
            seen = (guesses or {}).get(load)
            print(mass_line(load, mass, seen, study.settings.get((load, "esp_lac"))))
        for row in online_rows or ():
            when = (f"switched at {row['switched_at_s']:g} s of the launch to {row['reference_mass_kg']:.0f} kg"
                    if row.get("switched_at_s") is not None else "did not switch")
            print(f"LAC online, drive-torque error {100 * row['torque_error']:+.0f} %: true "
                  f"{row['true_mass_kg']:.0f} kg, estimate {row['final_estimate_kg']:.0f} kg at the end of the "
                  f"launch; LAC {when}")
        print(lac_verdict(study))
        print(f"wrote {shown}")
        return 0
    if args.load is None or args.maneuver is None:
        raise ConfigError("one case needs --load and --manoeuvre (or use --matrix)")
    if args.mass is not None:
        mass_estimate, source = args.mass, "--total-mass-kg"
    elif estimates is not None:
        mass_estimate = estimate_for_load(estimates, args.load, str(args.mass_estimate), args.estimator)
        source = f"replay estimate ({args.mass_estimate})"
    else:
        mass_estimate, source = None, "true mass"
    spec = CaseSpec(load_kg=args.load, esp=args.esp == "on", lac=args.lac == "on", maneuver=args.maneuver,
                    mass_estimate_kg=mass_estimate, speed_mps=speed, road_friction=args.friction_coefficient,
                    load_behind_rear_axle_m=args.load_position)
    with stage(f"esp: {args.maneuver} at {args.load:g} kg, and its pass band over 40-120 km/h"):
        result = run_case(truth, sheet, lac, spec)
        if spec.maneuver in ("dlc", "iso3888-1", "iso3888-2"):
            limit, no_spin = stability_limit(truth, sheet, lac, spec)
            result = replace(result, stability_limit_mps=limit,
                             extras={**result.extras, "spin_free_limit_mps": no_spin})
    rows = [result.row()]
    _write_case(output, result, rows)
    if args.json:
        print(_rows_json(rows))
        return 0
    for row in rows:
        verdict = "PASS" if row["passed"] else "FAIL"
        mode = "no ESP" if not row["esp"] else ("LAC on" if row["lac"] else "LAC off")
        print(f"{row['maneuver']:>10}  {row['load_kg']:>5.0f} kg  {mode:<7}  {verdict}  {row['reason']}")
    print(mass_line(args.load, result.plant.mass_kg, mass_estimate, result.setting, source))
    print(f"wrote {shown}")
    return 0


def mass_line(load_kg: float, true_mass_kg: float, estimate_kg: float | None, setting, source: str = "") -> str:
    """One line: the mass the case ran with, what LAC saw and whether (and when) it switched."""
    seen = true_mass_kg if estimate_kg is None else estimate_kg
    origin = source or ("true mass" if estimate_kg is None else "mass estimate")
    head = f"mass: {load_kg:g} kg extra load, total {true_mass_kg:.0f} kg"
    if setting is None:
        return f"{head}; no ESP (LAC not used)"
    if setting.switched:
        return (f"{head}; LAC saw {seen:.0f} kg ({origin}) and switched before the manoeuvre: "
                f"{setting.reason}; v_ch {setting.characteristic_speed_mps:.1f} m/s")
    return (f"{head}; LAC saw {seen:.0f} kg ({origin}) and did not switch: {setting.reason}; "
            f"reference {setting.reference_mass_kg:.0f} kg, v_ch {setting.characteristic_speed_mps:.1f} m/s")


def _write_case(output: Path, result, rows: list[dict]) -> None:
    from pipelines.esp import figures

    atomic_write_text(output / "metrics.json", _rows_json(rows))
    atomic_write_text(output / "timeseries.csv", result.simulation.to_pandas().to_csv())
    atomic_write_bytes(output / "yaw_rate.png", _png(figures.yaw_rate_figure(result)))
    if result.spec.maneuver == "sine-dwell":
        atomic_write_bytes(output / "sine_with_dwell.png", _png(figures.sine_with_dwell_figure(result)))
    else:
        atomic_write_bytes(output / "trajectory.png", _png(figures.trajectory_figure([result], result.spec.label)))


def _write_study(output: Path, table, study, args: argparse.Namespace) -> None:
    """study.json, verdict.txt, the LAC overlay figures and a one-page report.html."""
    import pandas as pd

    from pipelines.esp import figures
    from pipelines.esp.study import lac_verdict
    from pipelines.report.html import HtmlReport

    verdict = lac_verdict(study)
    atomic_write_text(output / "study.json", json.dumps(study.to_dict(), indent=2))
    atomic_write_text(output / "verdict.txt", verdict + "\n")
    report = HtmlReport("ESP with load-adaptive control: the study",
                        header={"vehicle": table.vehicle, "gain table": str(args.gains or "committed / reduced"),
                                "study speed": f"{args.speed_kmh:g} km/h", "road friction": f"{args.friction_coefficient:g}",
                                "load position": f"{args.load_position:g} m behind the rear axle"})
    report.add_paragraph(verdict)
    rows = []
    for case in study.cases:
        row = case.to_dict()
        row.pop("amplitudes", None)
        row["pass_band_kmh"] = ", ".join(f"{a:g}-{b:g}" for a, b in case.pass_band_kmh)
        rows.append(row)
    report.add_heading("Cases")
    report.add_table(pd.DataFrame(rows), caption="One row per manoeuvre, load and case", float_format=".3g")
    report.add_heading("LAC's effect")
    report.add_table(pd.DataFrame([e.to_dict() for e in study.lac_effect]), caption="ESP with LAC vs ESP nominal")
    images = {"gain_table.png": _png(figures.gain_table_figure(table))}
    for load in sorted({c.extra_load_kg for c in study.cases if c.extra_load_kg > 0}):
        for name in dict.fromkeys(c.manoeuvre for c in study.cases):
            images[f"lac_overlay_{name}_{load:.0f}kg.png"] = _png(figures.lac_overlay_figure(study, load, name))
    for name, png in images.items():
        atomic_write_bytes(output / name, png)
        report.add_figure(png, caption=name[:-4].replace("_", " "))
    atomic_write_text(output / "report.html", report.to_html())
