"""The whole job as library calls: calibration -> replay (Table 2) -> ESP with load-adaptive control.

    vehicle = load_calibrated_vehicle(Path("out/calibration"), vehicle_toml=Path("data_samples/vehicle.toml"))
    shipped = load_shipped_gain_table(vehicle.sheet)  # None when the shipped table is another vehicle's
    esp = run_esp(vehicle, mass_estimates_kg={0.0: 1815.0, 500.0: 2304.0}, gain_table=shipped,
                  gain_table_source=SHIPPED_GAIN_TABLE_SOURCE)  # gain_table=None: a reduced table built here
    esp.verdict        # one sentence: did LAC help, and on what evidence

Each stage is a function of typed, frozen dataclasses; the commands (``pipelines.cli.*``) load their
inputs, call these and write the result.  File reading is confined to the ``load_*`` helpers.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from calib.calibrated import CalibratedVehicle
from logtools.errors import ConfigError

if TYPE_CHECKING:
    import pandas as pd

    from calib.friction import FrictionResult
    from calib.inertia import InertiaResult
    from calib.vehicle import VehicleDataSheet
    from pipelines.esp.study import EspStudy
    from pipelines.esp.table import GainTable
    from pipelines.replay import ReplayConfig
    from pipelines.results import ReplayResult

ESP_LOADS_KG = (0.0, 500.0)  # the study's extra loads [kg] (the paper's 500 kg case)


# ------------------------------------------------------------------------------------------ inputs
def load_calibrated_vehicle(directory: Path | None = None, *, vehicle_toml: Path | None = None,
                            friction_toml: Path | None = None, inertia_toml: Path | None = None) -> CalibratedVehicle:
    """Read a calibrated vehicle: ``directory`` holding friction.toml, inertia.toml [, vehicle.toml],
    any of which an explicit path replaces."""
    from logtools.io import read_toml

    paths = {"vehicle": vehicle_toml or (directory / "vehicle.toml" if directory else None),
             "friction": friction_toml or (directory / "friction.toml" if directory else None),
             "inertia": inertia_toml or (directory / "inertia.toml" if directory else None)}
    absent = [name for name, path in paths.items() if path is None]
    if absent:
        raise ConfigError(f"no {' and no '.join(absent)} file: pass --calibration DIR or --{absent[0]} FILE")
    missing = [f"{name} {path}" for name, path in paths.items() if path is not None and not Path(path).is_file()]
    if missing:
        raise FileNotFoundError(2, "No such file or directory", "; ".join(missing))
    documents = {name: read_toml(Path(path)) for name, path in paths.items() if path is not None}
    return CalibratedVehicle.from_dicts(vehicle=documents["vehicle"], friction=documents["friction"],
                                        inertia=documents["inertia"],
                                        sources={name: str(path) for name, path in paths.items()})


# ------------------------------------------------------------------------------------------ ESP
SHIPPED_GAIN_TABLE_SOURCE = "the shipped full table pipelines/esp/data/gains.json"


def load_shipped_gain_table(sheet: VehicleDataSheet) -> GainTable | None:
    """The gain table shipped with the package (``pipelines/esp/data/gains.json``, the full table built
    by ``pipelines esp-table``) when it is this data sheet's vehicle (same name and curb mass), else None
    (as ``pipelines esp`` without ``--gains`` chooses)."""
    import json

    from pipelines.esp.table import COMMITTED_TABLE, GainTable

    if not COMMITTED_TABLE.is_file():
        return None
    table = GainTable.from_dict(json.loads(COMMITTED_TABLE.read_text(encoding="utf-8")), source=str(COMMITTED_TABLE))
    if table.vehicle != sheet.name or table.curb_mass_kg != sheet.nominal_mass_kg:
        return None
    return table


@dataclass(frozen=True, kw_only=True)
class EspResult:
    """The ESP stage: the gain table it used, the study (cases x loads x manoeuvres, LAC's effect)
    and the one-sentence verdict on LAC.  mass_estimates_kg: total mass LAC saw per extra load
    [kg] (None: the true masses).  gain_table_source: where the table came from (the shipped one,
    one given, or built here and how)."""

    gain_table: GainTable
    study: EspStudy
    verdict: str
    mass_estimates_kg: Mapping[float, float] | None = None
    gain_table_source: str = ""


def run_esp(vehicle: CalibratedVehicle, *, mass_estimates_kg: Mapping[float, float] | None = None,
            gain_table: GainTable | None = None, gain_table_source: str = "given", reduced: bool = True,
            loads_kg: tuple[float, ...] = ESP_LOADS_KG, workers: int = 2,
            progress: Callable[[int], None] | None = None) -> EspResult:
    """Run the ESP study (``pipelines.esp.study.run_esp_study`` with its defaults: 80 km/h, mu 0.9, the
    load 0.4 m behind the rear axle, pass bands over 40-120 km/h) with ``gain_table`` (described by
    ``gain_table_source``), or, when it is None, with a table built here from the calibrated vehicle
    (``reduced``: 350 kg grid, 12 iterations per mass; ``progress(1)`` twice per mass)."""
    from pipelines.esp.study import lac_verdict, run_esp_study, truth_plant
    from pipelines.esp.table import TableOptions, build_table

    if gain_table is None:
        options = replace(TableOptions.reduced() if reduced else TableOptions(), workers=max(1, workers))
        gain_table = build_table(vehicle.sheet, options, vehicle.friction, vehicle.inertia, progress=progress)
        gain_table_source = (("a reduced table (350 kg grid, 12 iterations per mass)" if reduced else "a full table")
                             + " built here from the calibration")
    study = run_esp_study(vehicle.sheet, gain_table, truth=truth_plant(vehicle.sheet), loads_kg=loads_kg,
                          mass_estimates_kg=dict(mass_estimates_kg) if mass_estimates_kg is not None else None,
                          workers=max(1, workers))
    return EspResult(gain_table=gain_table, study=study, verdict=lac_verdict(study),
                     mass_estimates_kg=mass_estimates_kg, gain_table_source=gain_table_source)


# ------------------------------------------------------------------------------------------ replay
def replay_manifest(selected: pd.DataFrame, load: Callable[[str], pd.DataFrame], vehicle: CalibratedVehicle,
                    config: ReplayConfig, *, figures: bool = True, progress: bool = True) -> ReplayResult:
    """Load (``load(log) -> canonical DataFrame``) and replay each manifest row of ``selected`` in
    this process, with a progress bar; a bad log is recorded with its one-line reason, not raised."""
    from logtools.errors import LogtoolsError
    from logtools.progress import bar
    from pipelines.accuracy import figure_png, mass_figure
    from pipelines.estimation.base import EstimationError
    from pipelines.replay import LogFailure, LogReplay, replay_log
    from pipelines.results import ReplayResult

    replays: list[LogReplay] = []
    failures: list[LogFailure] = []
    pngs: dict[str, bytes] = {}
    for row in bar(selected.to_dict("records"), desc="replay", unit="log", enabled=progress):
        log = str(row["log"])
        try:
            replay = replay_log(log, load(log), vehicle.sheet, vehicle.friction, vehicle.inertia, config)
        except (LogtoolsError, EstimationError, OSError, KeyError, ValueError) as exc:
            failures.append(LogFailure(log, f"{type(exc).__name__}: {exc}".splitlines()[0]))
            continue
        replays.append(replay)
        if figures:
            pngs[log] = figure_png(mass_figure(replay.trace, log, row.get("true_mass_kg"), config.estimators))
    return ReplayResult.build(replays=replays, failures=failures, selected=selected, config=config,
                              inertia=vehicle.inertia, figures=pngs)


# ------------------------------------------------------------------------------------------ the whole job
@dataclass(frozen=True, kw_only=True, eq=False)
class CampaignResult:
    """The whole job on one campaign folder.

    Attributes:
        vehicle: the calibrated vehicle (data sheet + friction + inertia).
        friction, inertia: the calibrations' full results (``calib.friction.FrictionResult``,
            ``calib.inertia.InertiaResult``: what was used, rejected and why).
        replay: the replay of the drives (Table 2). esp: the ESP study with the replay's estimates.
    """

    vehicle: CalibratedVehicle
    friction: FrictionResult
    inertia: InertiaResult
    replay: ReplayResult
    esp: EspResult


def mass_estimates_by_load(replay: ReplayResult, loads_kg: tuple[float, ...] = ESP_LOADS_KG,
                           estimator: str = "paper") -> dict[float, float]:
    """Mean ok estimate of ``estimator`` [kg] per extra load [kg] (as ``pipelines esp --mass-estimate``)."""
    import numpy as np

    rows = replay.estimates[(replay.estimates["status"] == "ok") & np.isfinite(replay.estimates["estimate_kg"])]
    if rows["estimator"].nunique() > 1:
        rows = rows[rows["estimator"] == (estimator if estimator in set(rows["estimator"]) else
                                          sorted(rows["estimator"])[0])]
    out = {}
    for load in loads_kg:
        chosen = rows[np.isclose(rows["extra_load_kg"].astype(float), load)]
        if chosen.empty:
            raise ConfigError(f"replay: no ok mass estimate for an extra load of {load:g} kg")
        out[load] = float(chosen["estimate_kg"].mean())
    return out


def run_campaign(folder: Path, *, figures: bool = False, workers: int = 2, progress: bool = True,
                 rebuild_gains: bool = False) -> CampaignResult:
    """Calibrate, replay and run the ESP on a campaign folder (manifest.csv, vehicle.toml, vehicle.dbc,
    signal_map.toml and the logs, as ``pipelines simulate`` writes it), with every command's
    defaults; nothing is written.  The ESP uses the shipped gain table when it is the campaign's
    vehicle (:func:`load_shipped_gain_table`, as ``pipelines esp`` does), else, or with
    ``rebuild_gains``, a reduced one built from the calibration."""
    from calib.cli._common import CalibInputs, collect_inputs, load_vehicle, read_logs, source_files
    from calib.friction import DEFAULT_ROTATING_MASS_FACTOR, calibrate_friction
    from calib.inertia import calibrate_inertia
    from logtools import read_log
    from logtools.progress import stage
    from pipelines.cli.replay import DEFAULT_MANOEUVRES, read_manifest, replay_config

    source = CalibInputs(logs=(folder / "manifest.csv",), vehicle=folder / "vehicle.toml")
    sheet = load_vehicle(source.vehicle)
    friction_logs = collect_inputs(source.logs, ("coastdown", "cruise"))
    friction_inputs = read_logs(friction_logs, sheet, source, progress=progress)
    inertia_logs = collect_inputs(source.logs, ("constant_accel",))
    inertia_inputs = read_logs(inertia_logs, sheet, source, progress=progress)
    with stage("friction calibration", enabled=progress):  # as `calib friction MANIFEST` does
        friction = calibrate_friction(friction_inputs, sheet, rotating_mass_factor=DEFAULT_ROTATING_MASS_FACTOR,
                                      sources=source_files([*friction_logs, *inertia_logs]),
                                      transient_logs=inertia_inputs)
    # as `calib inertia MANIFEST` does: the other rows measure the turbine speed's delay (J_E fit)
    read_paths = {log.path for log in (*friction_logs, *inertia_logs)}
    other_logs = [log for log in collect_inputs(source.logs, None) if log.path not in read_paths]
    other_inputs = read_logs(other_logs, sheet, source, progress=progress)
    lag_inputs = [*friction_inputs, *other_inputs]
    with stage("inertia calibration", enabled=progress):
        inertia = calibrate_inertia(inertia_inputs, sheet, friction.calibration, lag_logs=lag_inputs,
                                    sources=source_files([*inertia_logs, *friction_logs, *other_logs]))
    vehicle = CalibratedVehicle(sheet=sheet, friction=friction.calibration, inertia=inertia.calibration)
    manifest = read_manifest(folder / "manifest.csv")
    selected = manifest[manifest["manoeuvre"].isin(DEFAULT_MANOEUVRES)]
    config, _ = replay_config()

    already_read = {log.source: log.frame for log in other_inputs}  # the drives, read for the turbine lag

    def load(log: str) -> pd.DataFrame:
        frame = already_read.pop(str(folder / log), None)
        if frame is not None:
            return frame
        return read_log(folder / log, dbc=folder / "vehicle.dbc", signal_map=folder / "signal_map.toml", rate_hz=100.0)

    replay = replay_manifest(selected, load, vehicle, config, figures=figures, progress=progress)
    shipped = None if rebuild_gains else load_shipped_gain_table(sheet)
    with stage("ESP study" if shipped else "ESP gain table and study", enabled=progress):
        esp = run_esp(vehicle, mass_estimates_kg=mass_estimates_by_load(replay), workers=workers, gain_table=shipped,
                      gain_table_source=SHIPPED_GAIN_TABLE_SOURCE)
    return CampaignResult(vehicle=vehicle, friction=friction, inertia=inertia, replay=replay, esp=esp)
