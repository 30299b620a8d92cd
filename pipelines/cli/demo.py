"""``pipelines demo --samples data_samples -o out``: the README's main job, end to end.

Stages: decode every sample log (through the Parquet cache, one log per task, serially or on Dask),
``calib friction``, ``calib inertia``, ``pipelines replay`` (Table 2), a reduced ESP gain table and
the four ESP cases; then ``out/report.html`` (one self-contained page) and ``out/report.md`` with
``out/figures/``, and ``out/summary.json`` (every stage's machine-readable output; the report's tables
are made from it).  The calibration, replay and ESP stages run the very commands the README
documents, in this process, with ``--json``; a stage whose command is not part of this build is
reported as "not available", and one that fails is reported with its reason, the others go on.

The output folder is the demo's own: an existing folder is reused only if an earlier demo made it
(it holds ``.pipelines-demo``) or with ``--force``; it can never be the samples folder.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib.util
import io
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from logtools.errors import ConfigError
from pipelines.fleet import add_fleet_arguments

MARKER = ".pipelines-demo"
REPLAY_RATE_HZ = 100.0  # as `pipelines replay` resamples by default
SAMPLE_FILES = ("manifest.csv", "vehicle.toml", "vehicle.dbc", "signal_map.toml")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo", help="run the whole chain on the shipped samples and write one report",
        description="Decode, calibrate (friction, inertia), replay with Table 2, ESP gain table and the "
                    "four ESP cases on a sample campaign; writes OUT/report.html and OUT/report.md. The gain "
                    "table is the reduced one (350 kg grid, 12 iterations per mass; `pipelines esp-table` "
                    "without --reduced builds the full one).")
    parser.add_argument("--samples", type=Path, default=Path("data_samples"),
                        help="campaign folder: manifest.csv, vehicle.toml, vehicle.dbc, signal_map.toml, logs")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output folder (the demo's own)")
    add_fleet_arguments(parser)
    parser.add_argument("--no-cache", action="store_true", help="do not cache decoded signals (OUT/cache)")
    parser.add_argument("--stages", default=",".join(STAGE_NAMES), type=_stage_list,
                        help=f"comma-separated stages to run (default all: {','.join(STAGE_NAMES)}); "
                             "a stage whose inputs were not made is reported as skipped")
    parser.add_argument("--force", action="store_true", help="reuse an output folder the demo did not make")
    parser.set_defaults(func=_do_demo)


# --- console ---------------------------------------------------------------------------------------

def _say(text: str = "") -> None:
    print(text, flush=True)


def _format_rows(df: pd.DataFrame, float_format: str = "{:.2f}") -> list[str]:
    shown = df.copy()
    for column in shown.columns:
        if pd.api.types.is_float_dtype(shown[column]):
            shown[column] = shown[column].map(lambda x: "—" if pd.isna(x) else float_format.format(x))
    return shown.to_string(index=False).splitlines()


# --- inputs ----------------------------------------------------------------------------------------

def _check_samples(samples: Path) -> pd.DataFrame:
    if not samples.is_dir():
        raise FileNotFoundError(f"{samples}: samples folder not found (expected data_samples/ from `pipelines simulate`)")
    missing = [name for name in SAMPLE_FILES if not (samples / name).is_file()]
    if missing:
        raise FileNotFoundError(f"{samples}: missing {', '.join(missing)} (a campaign as `pipelines simulate` writes it)")
    manifest = pd.read_csv(samples / "manifest.csv", dtype={"log": str, "manoeuvre": str})
    for column in ("log", "manoeuvre"):
        if column not in manifest.columns:
            raise ConfigError(f"{samples / 'manifest.csv'}: no column {column!r}; expected log, manoeuvre, "
                              "extra_load_kg, true_mass_kg, truth, seed")
    absent = [log for log in manifest["log"] if not (samples / log).is_file()]
    if absent:
        raise FileNotFoundError(f"{samples / 'manifest.csv'}: {len(absent)} log(s) not found: {', '.join(absent[:10])}")
    return manifest


def _prepare_output(output: Path, samples: Path, force: bool) -> None:
    resolved = output.resolve()
    if resolved == samples.resolve() or samples.resolve() in resolved.parents:
        raise FileExistsError(f"{output}: is inside the samples folder {samples}; refusing to write into an input")
    if output.exists():
        if not output.is_dir():
            raise FileExistsError(f"{output}: exists and is not a folder")
        if any(output.iterdir()) and not (output / MARKER).is_file() and not force:
            raise FileExistsError(f"{output}: exists and was not made by `pipelines demo`; pass --force to use it")
    output.mkdir(parents=True, exist_ok=True)
    (output / MARKER).write_text("made by `pipelines demo`; reused by later demo runs\n")


def _input_header(samples: Path, manifest: pd.DataFrame) -> dict[str, str]:
    from logtools.cache import code_version
    from logtools.io import sha256_file

    header = {"samples": str(samples)}
    for name in SAMPLE_FILES:
        header[f"{name} sha256"] = sha256_file(samples / name)
    logs = hashlib.sha256()
    for log in manifest["log"]:
        logs.update(f"{log}\0{sha256_file(samples / log)}\n".encode())
    header[f"{len(manifest)} logs sha256"] = logs.hexdigest()
    header["code version"] = code_version(("logtools", "calib", "pipelines"))
    header["python"] = sys.version.split()[0]
    return header


# --- running a documented command in this process --------------------------------------------------

def _available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def _run_command(main: Callable[[Sequence[str]], int], argv: list[str]) -> tuple[int, str]:
    """Run ``calib``/``pipelines`` ``argv`` here; return its exit status and what it printed on stdout
    (its progress bars and error line go to stderr, i.e. to the user)."""
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        status = main(argv)
    return int(status or 0), captured.getvalue()


def _json_from(stdout: str) -> Any:
    """The JSON document a ``--json`` command printed (the last one, if it printed other lines)."""
    text = stdout.strip()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        for start in (i for i, ch in enumerate(text) if ch in "[{"):
            with contextlib.suppress(json.JSONDecodeError):
                return json.loads(text[start:])
    raise ValueError("the command printed no JSON")


def _png_figures(folder: Path) -> list[tuple[str, bytes]]:
    if not folder.is_dir():
        return []
    return [(path.stem.replace("_", " "), path.read_bytes()) for path in sorted(folder.rglob("*.png"))]


# --- stages ----------------------------------------------------------------------------------------

def _stage_decode(args: argparse.Namespace, samples: Path, manifest: pd.DataFrame, output: Path):
    from pipelines.fleet import DecodeJob, FleetTask, decode_and_summarise, run_fleet
    from pipelines.report.demo import DONE, FAILED, StageResult
    from pipelines.report.html import HtmlReport

    if not _available("logtools.canonical"):
        return StageResult("decode", "not available", message="logtools.read_log is not part of this build")
    from logtools.cache import DirectoryJournal, code_version
    from logtools.io import sha256_file

    dbc, signal_map = samples / "vehicle.dbc", samples / "signal_map.toml"
    cache_dir = None if args.no_cache else str(output / "cache")
    version = code_version()
    shared = f"{sha256_file(dbc)}:{sha256_file(signal_map)}:{version}"
    tasks = [FleetTask(log, DecodeJob(str(samples / log), str(dbc), str(signal_map), cache_dir, vehicle="sample_suv"),
                       fingerprint=f"{sha256_file(samples / log)}:{shared}")
             for log in manifest["log"]]
    from tqdm import tqdm

    with tqdm(total=len(tasks), desc="decode", unit="log", file=sys.stderr, leave=False) as bar:
        outcome = run_fleet(decode_and_summarise, tasks, workers=args.workers, scheduler=args.scheduler,
                            journal=DirectoryJournal(output / "journal" / "decode"), progress=lambda _: bar.update())
    rows = []
    for (_, row), log_outcome in zip(manifest.iterrows(), outcome.outcomes, strict=True):
        result = log_outcome.result if log_outcome.ok else {}
        rows.append({"log": row["log"], "manoeuvre": row["manoeuvre"],
                     "duration_s": result.get("duration_s", math.nan), "samples": result.get("n_samples", 0),
                     "rate_hz": result.get("rate_hz", math.nan), "gaps": result.get("n_gaps", 0),
                     "status": "ok" if log_outcome.ok else f"failed: {log_outcome.reason}"})
    table = pd.DataFrame(rows)
    first_ok = next((o for o in outcome.outcomes if o.ok), None)
    section = HtmlReport("Decoded logs")
    section.add_paragraph(f"{len(tasks)} logs decoded to canonical SI signals ({outcome.where}; "
                          f"{outcome.n_from_journal} taken from an earlier run's journal).")
    with section.details(f"All {len(table)} logs: duration, samples, rate, gaps"):
        section.add_table(table, caption="Logs", float_format=".2f")
    console = [f"  {len(tasks) - len(outcome.failures)} of {len(tasks)} logs decoded ({outcome.where})"]
    if first_ok is not None:
        summary = first_ok.result["summary"]
        section.add_table(summary, caption=f"Signals of {first_ok.key} (SI units)", float_format=".4g")
        console += [f"  signals of {first_ok.key}:", *("    " + line for line in _format_rows(summary, "{:.4g}"))]
    data = {"where": outcome.where, "logs": table.to_dict(orient="records"),
            "failures": outcome.failures,
            "first_log_signals": first_ok.result["summary"].to_dict(orient="records") if first_ok else []}
    status = DONE if not outcome.failures else FAILED
    message = (f"{len(tasks)} logs" if not outcome.failures else
               f"{len(outcome.failures)} of {len(tasks)} logs failed: " + "; ".join(
                   f"{k}: {v}" for k, v in list(outcome.failures.items())[:3]))
    return StageResult("decode", status, message=message, data=data, section=section, console=console)


def _not_available(name: str, module: str):
    from pipelines.report.demo import NOT_AVAILABLE, StageResult

    return StageResult(name, NOT_AVAILABLE, message=f"{module} is not part of this build yet")


def _stage_calib_friction(args, samples, manifest, output, state):
    from pipelines.report.demo import DONE, FAILED, StageResult
    from pipelines.report.html import HtmlReport

    if not _available("calib.cli.friction"):
        return _not_available("calib friction", "calib friction")
    from calib.cli import main as calib_main

    logs = [log for log, kind in zip(manifest["log"], manifest["manoeuvre"], strict=True)
            if kind in ("coastdown", "cruise")]
    target = output / "calibration" / "friction.toml"
    figures = output / "calibration" / "friction_figures"
    # with a manifest, calib friction reads its coastdown and cruise rows
    argv = ["friction", str(samples / "manifest.csv"), "--vehicle", str(samples / "vehicle.toml"), "-o", str(target),
            "--force", "--json", "--plot", str(figures)]
    status, stdout = _run_command(calib_main, argv)
    if status != 0:
        return StageResult("calib friction", FAILED, message=f"`calib {' '.join(argv[:1])} ...` exited {status}")
    data = _json_from(stdout)
    state["friction"] = target
    section = HtmlReport("Calibration: friction loss (eq. 6) and road load")
    section.add_paragraph(f"`calib friction` on {len(logs)} coast-down and cruise logs; written to {target.name}.")
    rows = data.get("friction", data.get("gears", [])) if isinstance(data, dict) else []
    if rows:
        section.add_table(pd.DataFrame(rows), caption="Friction loss per gear and speed", float_format=".1f")
    for caption, png in _png_figures(figures):
        section.add_figure(png, caption=caption)
    return StageResult("calib friction", DONE, message=f"{len(logs)} logs -> {target.relative_to(output)}",
                       data=data, section=section)


def _stage_calib_inertia(args, samples, manifest, output, state):
    from pipelines.report.demo import DONE, FAILED, SKIPPED, StageResult
    from pipelines.report.html import HtmlReport

    if not _available("calib.cli.inertia"):
        return _not_available("calib inertia", "calib inertia")
    if "friction" not in state:
        return StageResult("calib inertia", SKIPPED, message="needs the friction calibration")
    from calib.cli import main as calib_main

    logs = list(manifest.loc[manifest["manoeuvre"] == "constant_accel", "log"])
    target = output / "calibration" / "inertia.toml"
    figures = output / "calibration" / "inertia_figures"
    # with a manifest, calib inertia reads its constant_accel rows at their true_mass_kg
    argv = ["inertia", str(samples / "manifest.csv"), "--vehicle", str(samples / "vehicle.toml"),
            "--friction", str(state["friction"]), "-o", str(target), "--force", "--json", "--plot", str(figures)]
    status, stdout = _run_command(calib_main, argv)
    if status != 0:
        return StageResult("calib inertia", FAILED, message=f"`calib inertia ...` exited {status}")
    data = _json_from(stdout)
    state["inertia"] = target
    section = HtmlReport("Calibration: equivalent inertia (eq. 7)")
    rows = data.get("inertia", data.get("gears", [])) if isinstance(data, dict) else data
    if rows:
        section.add_table(pd.DataFrame(rows), caption="Equivalent mass per gear", float_format=".1f")
    for caption, png in _png_figures(figures):
        section.add_figure(png, caption=caption)
    return StageResult("calib inertia", DONE, message=f"{len(logs)} logs -> {target.relative_to(output)}",
                       data=data, section=section)


def _replay_with_command(samples: Path, state: dict, target: Path) -> tuple[int, Any, str]:
    """`pipelines replay MANIFEST --vehicle --friction --inertia -o OUT --json` in this process."""
    from pipelines.cli import main as pipelines_main

    argv = ["replay", str(samples / "manifest.csv"), "--vehicle", str(samples / "vehicle.toml"),
            "--friction", str(state["friction"]), "--inertia", str(state["inertia"]), "-o", str(target),
            "--force", "--json"]
    status, stdout = _run_command(pipelines_main, argv)
    return status, _json_from(stdout) if status in (0, 1) else None, "pipelines " + " ".join(argv)


def _replay_on_fleet(args, samples: Path, state: dict, output: Path, target: Path) -> tuple[int, Any, str]:
    """The same replay as `pipelines replay` (its defaults, its writer), one log per Dask task
    (`pipelines fleet-replay`); decoded signals from OUT/cache, finished logs in OUT/replay/journal."""
    from pipelines.cli.fleet_replay import run_fleet_replay

    inputs = {"vehicle": samples / "vehicle.toml", "friction": Path(state["friction"]),
              "inertia": Path(state["inertia"]), "dbc": samples / "vehicle.dbc", "signal_map": samples / "signal_map.toml"}
    return run_fleet_replay(samples / "manifest.csv", inputs, target, rate_hz=REPLAY_RATE_HZ,
                            cache_dir=None if args.no_cache else output / "cache", vehicle_name="sample_suv",
                            workers=args.workers, scheduler=args.scheduler)


def replay_section(data: dict, figures_dir: Path, command: str):
    """The replay's part of the demo report, from its JSON rows (``--json``) and its figure files."""
    from pipelines.report.html import HtmlReport

    section = HtmlReport("Replay: mass estimation, Table 2 per estimator")
    section.add_code(command)
    section.add_paragraph("Targets (issue 5): error of the average within 0.5 %, every single test within 3 %, "
                          "within 5 % after 10 s of gated driving. The paper's field result: average within 1.5 %, "
                          "single tests up to 11 %.")
    table = pd.DataFrame(data.get("table", []))
    if not table.empty and "estimator" in table.columns:
        for estimator, group in table.groupby("estimator", sort=False):
            section.add_table(group.drop(columns="estimator"), caption=f"Table 2, estimator {estimator}",
                              float_format=".2f", index=False)
    if data.get("early_10s"):
        section.add_table(pd.DataFrame(data["early_10s"]), caption="Running estimate after 10 s of gated driving",
                          float_format=".2f", index=False)
    if data.get("failed"):
        section.add_table(pd.DataFrame(data["failed"]), caption="Logs without an estimate", index=False)
    if data.get("gate"):
        gate = data["gate"]
        section.add_table(pd.DataFrame({"threshold": list(gate), "value": list(gate.values())}),
                          caption="Gate thresholds used (Table 1 and additions)", index=False)
    if data.get("tests"):
        with section.details("Per-test estimates"):
            section.add_table(pd.DataFrame(data["tests"]), caption="Per test", float_format=".2f", index=False)
    pngs = sorted(figures_dir.glob("*.png")) if figures_dir.is_dir() else []
    if pngs:
        with section.details(f"Fig. 3-style plots: estimated mass over time, {len(pngs)} logs"):
            for path in pngs:
                section.add_figure(path.read_bytes(), caption=path.stem)
    return section


def _stage_replay(args, samples, manifest, output, state):
    """``pipelines replay`` on the sample manifest: in this process by default, one log per Dask task
    with ``--workers``/``--scheduler`` (resumable through OUT/journal/replay); same outputs either way."""
    from pipelines.report.demo import DONE, FAILED, SKIPPED, StageResult

    if not (_available("pipelines.replay") and _available("pipelines.cli.replay")):
        return _not_available("replay", "pipelines replay")
    if "friction" not in state or "inertia" not in state:
        return StageResult("replay", SKIPPED, message="needs the friction and inertia calibrations")
    target = output / "replay"
    if args.workers is None and args.scheduler is None:
        status, data, command = _replay_with_command(samples, state, target)
    else:
        status, data, command = _replay_on_fleet(args, samples, state, output, target)
    if data is None:
        return StageResult("replay", FAILED, message=f"`pipelines replay ...` exited {status}")
    state["replay"] = target
    section = replay_section(data, target / "figures", command)
    table = pd.DataFrame(data.get("table", []))
    console = []
    highlights = []
    if not table.empty:
        columns = [c for c in ("estimator", "total_mass_kg", "extra_load_kg", "n_tests", "estimate_avg_kg",
                               "avg_error_pct", "min_abs_error_pct", "max_abs_error_pct") if c in table.columns]
        console += ["  Table 2 (per estimator and load; errors in %):",
                    *("    " + line for line in _format_rows(table[columns]))]
        paper = table[table["estimator"] == "paper"] if "estimator" in table.columns else table
        if not paper.empty:
            highlights.append(("Table 2, the paper's estimator (eq. 5 per gated window; errors in %)",
                               paper[columns].drop(columns="estimator", errors="ignore")))
    failed = data.get("failed", [])
    for failure in failed:
        console.append(f"  failed: {failure['log']}: {failure['reason']}")
    n_logs = len({row["log"] for row in data.get("tests", [])})
    return StageResult("replay", DONE if status == 0 else FAILED, highlights=highlights,
                       message=(f"{n_logs} logs, Table 2 in {target.relative_to(output)}" if status == 0 else
                                f"{len(failed)} log(s) failed (listed in the report)"),
                       data=data, section=section, console=console)


def _stage_esp(args, samples, manifest, output, state):
    """``pipelines esp-table --reduced`` then ``pipelines esp --matrix`` with the replay's mass estimates."""
    from pipelines.report.demo import DONE, FAILED, SKIPPED, StageResult
    from pipelines.report.html import HtmlReport

    if not (_available("pipelines.cli.esp") and _available("pipelines.cli.esp_table")):
        return _not_available("ESP", "pipelines esp / esp-table")
    if "friction" not in state or "inertia" not in state:
        return StageResult("ESP", SKIPPED, message="needs the friction and inertia calibrations")
    from pipelines.cli import main as pipelines_main

    target = output / "esp"
    gains = target / "gains.toml"
    vehicle = ["--vehicle", str(samples / "vehicle.toml")]
    calibration = ["--friction", str(state["friction"]), "--inertia", str(state["inertia"])]
    _say("      gain table (reduced grid: 350 kg steps, 12 Nelder-Mead iterations per mass) ...")
    status, stdout = _run_command(pipelines_main, ["esp-table", *vehicle, *calibration, "-o", str(gains), "--reduced",
                                                   "--force", "--json"])
    if status != 0:
        return StageResult("ESP", FAILED, message=f"`pipelines esp-table ...` exited {status}")
    gain_table = _json_from(stdout)
    _say("      case matrix (0 and 500 kg; no ESP, ESP without LAC, ESP with LAC; dlc, iso3888-2, sine-dwell) ...")
    argv = ["esp", *vehicle, "--gains", str(gains), "--matrix", "-o", str(target / "matrix"), "--force", "--json"]
    if "replay" in state:
        argv += ["--mass-estimate", str(state["replay"])]
    status, stdout = _run_command(pipelines_main, argv)
    if status != 0:
        return StageResult("ESP", FAILED, message=f"`pipelines esp --matrix ...` exited {status}")
    rows = _json_from(stdout)
    cases = pd.DataFrame(rows)
    section = HtmlReport("ESP with load-adaptive control (Fig. 5-8 style)")
    section.add_paragraph("Gain table: reduced (350 kg grid, 12 iterations per mass; the full table is "
                          "`pipelines esp-table` without --reduced). Mass estimates: "
                          + ("the replay's, per load." if "replay" in state else "the true masses (no replay)."))
    case_columns = [c for c in ("maneuver", "load_kg", "esp", "lac", "passed") if c in cases.columns]
    metric_columns = [c for c in ("mass_estimate_kg", "yaw_rate_rms_error_rad_s", "peak_sideslip_rad",
                                  "peak_lateral_deviation_m", "brake_energy_J", "cones_hit", "stability_limit_mps")
                      if c in cases.columns]
    if not cases.empty:
        section.add_table(cases[[*case_columns, *(["reason"] if "reason" in cases.columns else [])]],
                          caption="Verdict per case, and why", index=False)
        section.add_table(cases[case_columns + metric_columns], caption="Metrics per case (SI units)",
                          float_format=".4g", index=False)
    entries = (gain_table.get("entries") or gain_table.get("entry")) if isinstance(gain_table, dict) else None
    if entries:
        section.add_table(pd.DataFrame(entries), caption="Gain table (reduced)", float_format=".4g")
    pngs = sorted((target / "matrix").glob("*.png"))
    headline = [p for p in pngs if p.stem.startswith(("gain_table", "trajectory"))]
    for path in headline:
        section.add_figure(path.read_bytes(), caption=path.stem.replace("_", " "))
    with section.details("Yaw rate against reference and sine-with-dwell per case"):
        for path in pngs:
            if path not in headline:
                section.add_figure(path.read_bytes(), caption=path.stem.replace("_", " "))
    console = ["  ESP verdicts:"]
    for row in rows:
        mode = "no ESP" if not row.get("esp", True) else ("LAC on" if row.get("lac") else "LAC off")
        console.append(f"    {row.get('maneuver', '?'):>10}  {float(row.get('load_kg', 0)):>5.0f} kg  {mode:<7}  "
                       f"{'PASS' if row.get('passed') else 'FAIL'}  {row.get('reason', '')}")
    n_passed = sum(bool(r.get("passed")) for r in rows)
    highlights = []
    if not cases.empty:
        short = [c for c in ("maneuver", "load_kg", "esp", "lac", "passed", "reason") if c in cases.columns]
        highlights.append(("ESP verdicts per case", cases[short]))
    return StageResult("ESP", DONE, highlights=highlights, message=f"{len(rows)} cases, {n_passed} passed; outputs in {target.relative_to(output)}",
                       data={"gain_table": gain_table, "cases": rows}, section=section, console=console)


STAGES = (
    ("calib friction", _stage_calib_friction),
    ("calib inertia", _stage_calib_inertia),
    ("replay", _stage_replay),
    ("ESP", _stage_esp),
)
STAGE_NAMES = ("decode", "friction", "inertia", "replay", "esp")


def _stage_list(text: str) -> tuple[str, ...]:
    chosen = tuple(s.strip().lower() for s in text.split(",") if s.strip())
    unknown = [s for s in chosen if s not in STAGE_NAMES]
    if unknown or not chosen:
        raise argparse.ArgumentTypeError(f"unknown stage(s) {', '.join(unknown) or '(none)'}; "
                                         f"expected some of {','.join(STAGE_NAMES)}")
    return chosen


def _do_demo(args: argparse.Namespace) -> int:
    from logtools.io import atomic_write_bytes, atomic_write_text
    from pipelines.fleet import failure_reason
    from pipelines.report.demo import FAILED, StageResult, demo_report

    started = time.perf_counter()
    samples, output = Path(args.samples), Path(args.output)
    manifest = _check_samples(samples)
    _prepare_output(output, samples, args.force)
    _say(f"pipelines demo: {len(manifest)} logs in {samples} -> {output}")
    header = _input_header(samples, manifest)

    stages: list[StageResult] = []
    state: dict[str, Path] = {}
    # a stage left out with --stages leaves its earlier output in place for the later stages
    for key, stage_key, path in (("friction", "friction", output / "calibration" / "friction.toml"),
                                 ("inertia", "inertia", output / "calibration" / "inertia.toml"),
                                 ("replay", "replay", output / "replay" / "estimates.csv")):
        if stage_key not in args.stages and path.is_file():
            state[key] = path if key != "replay" else path.parent
            _say(f"  using the earlier {path.relative_to(output)}")
    runners: list[tuple[str, Callable[[], StageResult]]] = [
        ("decode", lambda: _stage_decode(args, samples, manifest, output)),
        *((name, (lambda run=run: run(args, samples, manifest, output, state))) for name, run in STAGES),
    ]
    runners = [(name, run) for (name, run), key in zip(runners, STAGE_NAMES, strict=True) if key in args.stages]
    for number, (name, run) in enumerate(runners, start=1):
        _say(f"[{number}/{len(runners)}] {name} ...")
        stage_start = time.perf_counter()
        try:
            result = run()
        except Exception as exc:  # one stage's bug must not lose the others' results
            if getattr(args, "debug", False):
                raise
            result = StageResult(name, FAILED, message=failure_reason(exc))
        result.seconds = time.perf_counter() - stage_start
        stages.append(result)
        _say(f"      {result.status} in {result.seconds:.1f} s" + (f": {result.message}" if result.message else ""))
        for line in result.console:
            _say(line)

    report = demo_report("Enhanced ESP: demo report", header, stages)
    html_path = atomic_write_text(output / "report.html", report.to_html())
    markdown, images = report.to_markdown("figures")
    for name, png in images.items():
        atomic_write_bytes(output / "figures" / name, png)
    for stale in (output / "figures").glob("figure-*.png"):  # an earlier run's figures that this report lacks
        if stale.name not in images:
            stale.unlink()
    atomic_write_text(output / "report.md", markdown)
    summary = {"header": header,
               "stages": [{"name": s.name, "status": s.status, "seconds": round(s.seconds, 3),
                           "message": s.message, "data": s.data} for s in stages]}
    atomic_write_text(output / "summary.json", json.dumps(summary, indent=2, default=_json_default) + "\n")

    _say()
    for stage in stages:
        _say(f"  {stage.name:<15} {stage.status}")
    _say(f"Report: {html_path}  ({html_path.resolve().as_uri()}; Markdown: {output / 'report.md'}); "
         f"total {time.perf_counter() - started:.0f} s")
    # exit 1 when a stage failed; a stage not part of this build (and what it would feed) is not a failure
    return 1 if any(s.status == FAILED for s in stages) else 0


def _json_default(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, pd.DataFrame):
        return value.to_dict(orient="records")
    return str(value)
