"""``pipelines decode``: one drive log -> canonical SI signals, summarised; optionally saved.

    pipelines decode LOG [--dbc DBC] [--signal-map MAP] [--rate-hz 100] [-o OUT.parquet|OUT.csv] [--json]

The DBC and signal map default to ``vehicle.dbc`` and ``signal_map.toml`` beside the log (or in its
parent folder, the layout of ``data_samples/``).  Decoded-signal MCAP files need neither.
"""

from __future__ import annotations

import argparse
import io
import json
import math
from pathlib import Path

from logtools.errors import ConfigError


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "decode", help="decode one log into canonical SI signals and print a per-signal summary",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", type=Path, help="candump .log, .asc, .blf, .mf4 or .mcap")
    parser.add_argument("--dbc", type=Path, help="the vehicle's DBC (default: vehicle.dbc beside the log)")
    parser.add_argument("--signal-map", type=Path, help="signal map TOML (default: signal_map.toml beside the log)")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="resampling rate [Hz] (default 100)")
    parser.add_argument("-o", "--output", type=Path, help="write the canonical signals (.parquet or .csv)")
    parser.add_argument("--force", action="store_true", help="replace an existing output")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=_do_decode)


def _beside(log: Path, name: str, explicit: Path | None) -> Path | None:
    if explicit is not None:
        return explicit
    for folder in (log.parent, log.parent.parent):
        if (folder / name).is_file():
            return folder / name
    return None


def _do_decode(args: argparse.Namespace) -> int:
    import logtools
    from logtools.io import atomic_write, atomic_write_text, check_output_path
    from pipelines.signal_summary import signal_summary

    if not args.log.is_file():
        raise FileNotFoundError(2, "No such file or directory", str(args.log))
    if args.output is not None:
        if args.output.suffix.lower() not in (".parquet", ".csv"):
            raise ConfigError(f"{args.output}: output must end in .parquet or .csv")
        check_output_path(args.output, args.force, (args.log,))
    dbc = _beside(args.log, "vehicle.dbc", args.dbc)
    signal_map = _beside(args.log, "signal_map.toml", args.signal_map)
    if args.log.suffix.lower() == ".mcap" and args.dbc is None and args.signal_map is None:
        # An MCAP may hold raw frames or decoded signals: try decoded first, then frames with the DBC.
        try:
            frame = logtools.read_log(args.log, rate_hz=args.rate_hz)
        except logtools.LogtoolsError:
            frame = logtools.read_log(args.log, dbc=dbc, signal_map=signal_map, rate_hz=args.rate_hz)
    else:
        frame = logtools.read_log(args.log, dbc=dbc, signal_map=signal_map, rate_hz=args.rate_hz)
    summary = signal_summary(frame)
    duration_s = float(frame.index[-1]) if len(frame) else 0.0
    unknown = frame.attrs.get("unknown_frames", {}) or {}
    if args.output is not None:
        if args.output.suffix.lower() == ".parquet":
            atomic_write(args.output, lambda stream: frame.to_parquet(stream))
        else:
            text = io.StringIO()
            frame.to_csv(text)
            atomic_write_text(args.output, text.getvalue())
    if args.json:
        records = [{key: (None if isinstance(value, float) and math.isnan(value) else value)
                    for key, value in row.items()} for row in summary.to_dict(orient="records")]
        print(json.dumps({"log": str(args.log), "duration_s": duration_s, "rate_hz": args.rate_hz,
                          "start_time": frame.attrs.get("start_time"), "unknown_frames": unknown,
                          "signals": records}, indent=2))
        return 0
    print(f"{args.log}: {duration_s:.2f} s at {args.rate_hz:g} Hz, {len(frame.columns)} canonical signals"
          + (f", {sum(unknown.values())} frames of {len(unknown)} IDs the DBC does not define (ignored)"
             if unknown else ""))
    print(summary.to_string(index=False, float_format=lambda value: f"{value:.4g}"))
    if args.output is not None:
        print(f"wrote {args.output}")
    return 0
