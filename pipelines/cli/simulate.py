"""``pipelines simulate --seed S -o DIR [--small] [--force]``: write a simulated test-drive campaign.

Logs (BLF; launches also MCAP; one cruise as candump), manifest.csv (+ manifest_mcap.csv), truth/<log>.json,
vehicle.toml (the data sheet), vehicle.dbc and signal_map.toml.  ``data_samples/`` is ``--seed 1``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate", help="write a simulated test-drive campaign (logs, manifest, truth, DBC, data sheet)",
        description="Simulate the project's SUV through a test engineer's campaign (coast-downs, cruise per gear, "
                    "constant-acceleration runs, launches at several loads, urban drives) and write the logs.")
    parser.add_argument("--seed", type=int, required=True, help="campaign seed (data_samples/ is seed 1)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    parser.add_argument("--small", action="store_true", help="a short campaign for quick checks")
    parser.add_argument("--only", nargs="+", metavar="STEM", help="only these logs (file stems)")
    parser.add_argument("--force", action="store_true", help="replace an existing campaign in the folder")
    parser.add_argument("--json", action="store_true", help="print the manifest rows as JSON")
    parser.set_defaults(func=_do_simulate)


def _do_simulate(args: argparse.Namespace) -> int:
    from pipelines.simulator.campaign import write_campaign

    rows = write_campaign(args.output, args.seed, small=args.small, force=args.force, progress=not args.json,
                          only=args.only)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"wrote {len(rows)} logs to {args.output} (manifest.csv)")
    return 0
