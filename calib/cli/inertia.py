"""``calib inertia``: equivalent powertrain inertia per gear from constant-acceleration runs (eq. 7).

    calib inertia LOG... --vehicle VEHICLE.toml --friction friction.toml [--unloaded-mass-kg KG] -o inertia.toml
    calib inertia LOG... --vehicle VEHICLE.toml --calibration CALDIR -o CALDIR/inertia.toml   # CALDIR/friction.toml

LOG: log files, folders or manifest.csv (with a manifest, only its ``constant_accel`` rows unless
``--all-manoeuvres``; its other rows are read only for the turbine speed's delay behind the engine
speed, from their locked-converter stretches, which the J_E fit undoes).  The torque lag is
estimated from the logs (``--torque-lag S`` fixes it).
Writes inertia.toml (``InertiaCalibration``, units and input hashes in its header); ``--json``
prints a list of {gear, equivalent_mass_kg, std_kg}.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from calib.cli import _common

if TYPE_CHECKING:
    from calib.inertia import InertiaResult


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "inertia", help="equivalent powertrain inertia per gear (eq. 7) from constant-acceleration runs",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common.add_common_arguments(parser)
    friction = parser.add_mutually_exclusive_group(required=True)
    friction.add_argument("--friction", type=Path, help="friction calibration TOML (calib friction)")
    friction.add_argument("--calibration", type=Path, metavar="DIR",
                          help="folder holding friction.toml (as --friction DIR/friction.toml)")
    parser.add_argument("--gears", type=lambda text: [int(g) for g in text.split(",")], metavar="G,G,...",
                        help="gears to calibrate (default: every gear with windows and a friction calibration)")
    parser.add_argument("--torque-lag", type=float, metavar="S",
                        help="known delay of the torque signal behind the acceleration [s] (default: estimated)")
    parser.set_defaults(func=_do_inertia)


def _do_inertia(args: argparse.Namespace) -> int:
    from calib.inertia import inertia_json

    friction_toml = args.friction if args.friction is not None else args.calibration / "friction.toml"
    result = run_inertia(_common.CalibInputs.from_args(args), friction_toml=friction_toml, output=args.output,
                         force=args.force, plot=args.plot, gears=args.gears, torque_lag_s=args.torque_lag)
    calibration = result.calibration
    if args.json:
        _common.print_json(inertia_json(calibration))
    else:
        _print_summary(result, args.output)
    for note in result.notes:
        print(note if note.startswith("warning: ") else f"note: {note}", file=sys.stderr)
    return 0


def run_inertia(source: _common.CalibInputs, *, friction_toml: Path, output: Path, force: bool = False,
                plot: Path | None = None, gears: list[int] | None = None,
                torque_lag_s: float | None = None) -> InertiaResult:
    """Load the logs and the friction calibration, ``calib.inertia.calibrate_inertia``, write
    ``output`` (and the figures into ``plot``); returns the ``InertiaResult``."""
    from calib.inertia import calibrate_inertia
    from calib.results import FrictionCalibration
    from logtools.io import read_toml, write_toml
    from logtools.progress import stage

    inputs = _common.collect_inputs(source.logs, None if source.all_manoeuvres else ("constant_accel",),
                                    source.allow_outside_paths)
    # a manifest's other drives: their locked-converter stretches measure the turbine speed's delay
    ramp_paths = {log.path for log in inputs}
    others = [log for log in _common.collect_inputs(source.logs, None, source.allow_outside_paths)
              if log.path not in ramp_paths]
    _common.check_outputs(output, plot, ("inertia_regression", "torque_lag"), force,
                          (*(log.path for log in (*inputs, *others)), source.vehicle, friction_toml))
    sheet = _common.load_vehicle(source.vehicle)
    friction = FrictionCalibration.from_dict(read_toml(friction_toml), source=str(friction_toml))
    logs = _common.read_logs(inputs, sheet, source)
    lag_logs = _common.read_logs(others, sheet, source) if others else []
    sources = _common.source_files([*inputs, *others])
    with stage(f"calib inertia: torque lag, engine inertia and eq. 7 per gear from {len(logs)} logs"
               + (f" (and the turbine speed's delay from {len(lag_logs)} more)" if lag_logs else "")):
        result = calibrate_inertia(logs, sheet, friction, gears=gears,  # masses are per log (test_mass)
                                   torque_lag_s=torque_lag_s, sources=sources, lag_logs=lag_logs)
    calibration = result.calibration
    data = calibration.to_dict()
    data["regression"] = [{"gear": r.gear, "method": r.method, "intercept_N": r.intercept_N,
                           "curvature_t": r.curvature_t, "curvature_effect": r.curvature_effect,
                           "through_origin": r.through_origin, "acceleration_mps2": list(map(float, r.acceleration_mps2)),
                           "inertia_force_N": list(map(float, r.inertia_force_N))} for r in result.regressions]
    data["lag"] = {"torque_lag_s": result.lag.lag_s, "correlation": result.lag.correlation,
                   "n_samples": result.lag.n_samples}
    data["window"] = [{**row, "acceleration_mps2": w.acceleration_mps2, "inertia_force_N": w.inertia_force_N}
                      for row, w in zip(_common.segment_table([w.segment for w in result.windows]), result.windows,
                                        strict=True)]
    data["rejected"] = _common.rejected_table(result.rejected)
    data["notes"] = list(result.notes)
    data["friction_source"] = str(friction_toml)
    header = _common.header(
        "calib inertia: equivalent powertrain inertia per gear (eq. 7), as a mass at the wheels",
        ["equivalent_mass_kg = J_eq / r_eff^2 kg (engine inertia lumped in, T_Ein)",
         "equivalent_mass_engine_out_kg kg: eq. 7 with eq. 1 explicit, T_Eout = T_Ein - J_E domega_E/dt",
         "engine_inertia_kg_m2 = J_E kg m^2 (converter relation)",
         "engine_torque_lag_s s = torque signal behind engine speed (use with T_Eout)",
         "std_kg = standard error kg", "torque_lag_s s (lumped model: effective, includes the converter)",
         "reference_mass_kg kg", "r_squared of T_I / r_eff on a_x", "inertia_force_N = T_I / r_eff N",
         "acceleration m/s^2", f"engine torque divided by the friction calibration's gain "
                               f"{friction.engine_torque_gain:.4f}"],
        sources,
        [f"gear {g.gear}: {g.n_windows} windows, {g.duration_s:.1f} s" for g in calibration.gears]
        + [f"rejected: {len(result.rejected)} candidates (table [[rejected]])"])
    write_toml(output, data, header=header)
    if plot:
        with stage(f"calib inertia: figures into {plot}"):
            from calib import plots

            figures = {"inertia_regression": plots.inertia_figure(result)}
            if result.lag.lags_s.size:
                figures["torque_lag"] = plots.lag_figure(result.lag)
            _common.save_figures(figures, plot, force)
    return result


def _print_summary(result: InertiaResult, output: Path) -> None:
    calibration = result.calibration
    print(f"torque lag: {calibration.torque_lag_s * 1000:+.0f} ms; reference mass {calibration.reference_mass_kg:.0f} kg")
    print(f"engine inertia J_E (eq. 1): {calibration.engine_inertia_kg_m2:.4f} +- "
          f"{calibration.engine_inertia_std_kg_m2:.4f} kg m^2; torque behind engine speed "
          f"{calibration.engine_torque_lag_s * 1000:+.0f} ms, turbine speed behind it "
          f"{calibration.turbine_lag_s * 1000:+.1f} +- {calibration.turbine_lag_std_s * 1000:.1f} ms")
    print("gear  equivalent mass [kg]  std [kg]  R^2     windows  engine-out [kg]  std [kg]")
    for gear in calibration.gears:
        print(f"{gear.gear:4d}  {gear.equivalent_mass_kg:20.1f}  {gear.std_kg:8.1f}  {gear.r_squared:.4f}  "
              f"{gear.n_windows:7d}  {gear.equivalent_mass_engine_out_kg:15.1f}  {gear.std_engine_out_kg:8.1f}")
    for rejected in result.rejected:
        print(f"rejected {rejected.kind} {rejected.source} {rejected.start_s:.1f}-{rejected.end_s:.1f} s: "
              f"{rejected.reason}")
    print(f"wrote {output}")
