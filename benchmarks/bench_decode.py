"""Decoding speed, file -> per-message DataFrames: the usual per-frame path vs logtools, in one run.

    .venv/bin/python benchmarks/bench_decode.py [--frames 1000000] [--baseline-frames 200000] [--workdir DIR]
        [--first-frames 500000] [--stream-frames 10000000,50000000] [--chunk-frames 1000000]

The log is the real comma2k19 RAV4 segment (buses 0 and 1, 98,800 frames in 60 s) tiled in time
to ``--frames`` frames, written as BLF, candump, ASC (logtools writers) and MF4 (asammdf), decoded
with opendbc's ``toyota_new_mc_pt_generated.dbc``.  Cases, each in its own subprocess (so that
peak memory, ``VmHWM``, is the case's own, imports included):

- ``baseline``: python-can's reader for the format + ``cantools`` ``decode_message`` per frame,
  rows collected per message into DataFrames (the usual path).  It runs on the first
  ``--baseline-frames`` frames and its time is extrapolated linearly to the full log (printed as such).
- ``ours``: ``logtools.read_frames`` + ``logtools.decode`` on the whole file.
- ``asammdf`` (MF4 only): ``MDF.extract_bus_logging`` with the same DBC, on the whole file.
- ``first`` (BLF, candump): ``ours`` as the first call of a fresh process, no warm-up read (what a
  one-file ``pipelines decode`` or a fresh worker pays: numba's start-up, if the reader needs numba,
  and the first touch of every page of memory the call uses), on a log of ``--first-frames`` frames
  (goal: 20x the per-frame path, its time extrapolated to that log); imports, the format's reader
  module included (``read_frames`` imports it lazily), are timed apart and not counted (the
  reader's import time is printed); the start-up is this time minus a warm call's on the same log
  in the same process (printed).
- ``stream`` (``--stream-frames``): ``pipelines decode LOG --dbc DBC -o OUT`` (per-message Parquet,
  streamed by ``logtools.stream.stream_decode``, ``--chunk-frames`` per chunk) in its own process
  on BLF logs of 10 M and 50 M frames (written container by container under the work folder, never
  whole in memory); its peak RSS is the figure of merit (goal: under 0.5 GB).

Each subprocess first reads a tiny file of the same format so that imports and numba's on-disk
cache are loaded before timing (a one-off cost of about a second per process), then times its
case ``--repeat`` times and keeps the best (the machine is shared; the best run is the least
disturbed one, for both sides alike).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PROJECT_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PROJECT_ROOT))
REFERENCE = PROJECT_ROOT.parent / "shared" / "reference"
RAV4_DIR = REFERENCE / "logs" / "comma2k19-rav4"
DBC_PATH = REFERENCE / "dbc" / "opendbc" / "toyota_new_mc_pt_generated.dbc"
SEGMENT_S = 60.0
FORMATS = {"blf": ".blf", "candump": ".log", "asc": ".asc", "mf4": ".mf4"}


def build_frames(count: int):
    """The RAV4 frames (buses 0, 1) tiled in time to ``count`` frames."""
    from logtools.frames import Frames

    t = np.load(RAV4_DIR / "CAN_raw_can_t.npy")
    address = np.load(RAV4_DIR / "CAN_raw_can_address.npy")
    src = np.load(RAV4_DIR / "CAN_raw_can_src.npy")
    data = np.load(RAV4_DIR / "CAN_raw_can_data.npy").view(np.uint8).reshape(-1, 8)
    keep = src < 2
    order = np.argsort(t[keep], kind="stable")
    time_s = np.round((t[keep][order] - t[keep].min()) * 1e6) / 1e6
    tiles = -(-count // len(time_s))
    tiled_time = (time_s[None, :] + SEGMENT_S * np.arange(tiles)[:, None]).ravel()[:count]
    pick = np.tile(np.arange(len(time_s)), tiles)[:count]
    return Frames(
        time_s=tiled_time,
        bus=(src[keep][order][pick] + 1).astype(np.int16),
        frame_id=address[keep][order][pick].astype(np.uint32),
        is_extended=np.zeros(count, bool),
        is_fd=np.zeros(count, bool),
        length=np.full(count, 8, np.uint8),
        data=data[keep][order][pick],
        start_time=1533198887.0,
    )


def write_big_blf(path: Path, count: int, chunk: int = 1_000_000) -> Path:
    """A BLF of ``count`` tiled RAV4 frames written chunk by chunk (bounded memory), as logtools' writer lays it out."""
    import struct
    import zlib

    from logtools.writers import blf

    segment = build_frames(min(count, chunk))
    written = uncompressed = containers = 0
    with open(path, "wb") as stream:
        stream.write(b"\x00" * blf._FILE_HEADER_SIZE)
        pending = b""
        while written < count:
            n = min(chunk, count - written)
            frames = segment.take(np.arange(n))
            frames.time_s = segment.time_s[:n] + (written // len(segment)) * (segment.time_s[-1] + 0.001)
            pending += blf._objects(frames)
            written += n
            offset = 0
            while len(pending) - offset >= blf._CONTAINER_BYTES or (written == count and offset < len(pending)):
                piece = pending[offset : offset + blf._CONTAINER_BYTES]
                offset += len(piece)
                compressed = zlib.compress(piece, 1)
                size = 32 + len(compressed)
                stream.write(struct.pack("<4sHHLL", b"LOBJ", 16, 1, size, 10) + struct.pack("<H6xL4x", 2, len(piece)))
                stream.write(compressed + b"\x00" * (size % 4))
                uncompressed += len(piece)
                containers += 1
            pending = pending[offset:]
        size = stream.tell()
        start = blf._systemtime(1533198887.0)
        header = blf._FILE_HEADER.pack(
            b"LOGG", blf._FILE_HEADER_SIZE, 5, 0, 0, 0, 2, 6, 8, 1, size,
            blf._FILE_HEADER_SIZE + uncompressed + 32 * containers, count, 0, *start, *start,
        )  # fmt: skip
        stream.seek(0)
        stream.write(header + b"\x00" * (blf._FILE_HEADER_SIZE - len(header)))
    return path


def _peak_rss_mb() -> float:
    """This process's peak resident memory [MB] (VmHWM: unlike ru_maxrss it is not inherited over exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_case(case: str, kind: str, path: Path, warm: Path, limit: int, repeat: int) -> dict:
    """One case inside this (fresh) process, timed ``repeat`` times (best kept); seconds, frames, peak RSS."""
    import can
    import pandas as pd

    from logtools.dbc import load_dbc
    from logtools.decode import decode
    from logtools.readers import read_frames

    dbc = load_dbc(DBC_PATH)
    by_id = {message.frame_id: message for message in dbc.messages}

    def ours() -> tuple[int, int]:
        frames = read_frames(path)
        messages = decode(frames, dbc)
        return len(frames), sum(len(df) for df in messages.values())

    def asammdf_case(target: Path) -> tuple[int, int]:
        from asammdf import MDF

        with MDF(str(target)) as mdf:
            decoded = mdf.extract_bus_logging({"CAN": [(str(DBC_PATH), 0)]})
            return -1, sum(int(group.channel_group.cycles_nr) for group in decoded.groups)

    def baseline() -> tuple[int, int]:
        readers = {"blf": can.BLFReader, "candump": can.CanutilsLogReader, "asc": can.ASCReader, "mf4": can.MF4Reader}
        collected: dict[str, tuple[list, list]] = {}
        count = 0
        for message in readers[kind](str(path)):
            if count == limit:
                break
            count += 1
            definition = by_id.get(message.arbitration_id)
            if definition is None:
                continue
            try:
                values = dbc.decode_message(message.arbitration_id, message.data, decode_choices=False)
            except Exception:  # short or malformed frames: skipped as a user's loop would
                continue
            times, rows_list = collected.setdefault(definition.name, ([], []))
            times.append(message.timestamp)
            rows_list.append(values)
        messages = {name: pd.DataFrame(rows_list, index=times) for name, (times, rows_list) in collected.items()}
        return count, sum(len(df) for df in messages.values())

    if case == "stream":
        import contextlib
        import io
        import shutil

        from pipelines.cli import main as pipelines_main

        out = path.with_suffix(".decoded")
        start = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()) as printed:
            status = pipelines_main(["decode", str(path), "--dbc", str(DBC_PATH), "-o", str(out), "--force",
                                     "--chunk-frames", str(limit), "--json"])
        seconds = time.perf_counter() - start
        summary = json.loads(printed.getvalue())
        shutil.rmtree(out, ignore_errors=True)
        if status:
            raise SystemExit(f"pipelines decode failed with status {status}")
        return {"seconds": seconds, "frames": summary["frames"],
                "decoded_rows": sum(entry["frames"] for entry in summary["messages"]), "peak_mb": _peak_rss_mb()}
    if case == "first":
        # The format's reader module is imported here, untimed like every other import (it is
        # imported lazily by read_frames; its import time is returned apart).
        import importlib

        start = time.perf_counter()
        importlib.import_module(f"logtools.readers.{kind}")
        reader_import = time.perf_counter() - start
        start = time.perf_counter()
        count, rows = ours()  # no warm-up: the process's first read and decode
        first = time.perf_counter() - start
        start = time.perf_counter()
        ours()
        return {"seconds": first, "warm_seconds": time.perf_counter() - start, "frames": count, "decoded_rows": rows,
                "peak_mb": _peak_rss_mb(), "reader_import_seconds": reader_import, "load": os.getloadavg()[0]}
    if case == "ours":
        decode(read_frames(warm), dbc)  # imports, numba caches
        run = ours
    elif case == "asammdf":
        asammdf_case(warm)
        run = lambda: asammdf_case(path)  # noqa: E731
    else:
        run = baseline
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        count, rows = run()
        best = min(best, time.perf_counter() - start)
    if count < 0:
        count = len(read_frames(path))
    return {"seconds": best, "frames": count, "decoded_rows": rows, "peak_mb": _peak_rss_mb()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--baseline-frames", type=int, default=200_000)
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--first-frames", type=int, default=500_000, help="frames of the log of the 'first' case")
    parser.add_argument("--repeat", type=int, default=3, help="timings per case and process, best kept (default 3)")
    parser.add_argument("--rounds", type=int, default=2, help="processes per case, alternating the cases (default 2)")
    parser.add_argument("--stream-frames", default="", help="comma-separated BLF sizes for the streaming case, e.g. 10000000,50000000")
    parser.add_argument("--chunk-frames", type=int, default=1_000_000, help="frames per chunk of the streaming case")
    parser.add_argument("--skip-speed", action="store_true", help="only the streaming case")
    parser.add_argument("--case", help=argparse.SUPPRESS)
    parser.add_argument("--kind", help=argparse.SUPPRESS)
    parser.add_argument("--path", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--warm", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(run_case(args.case, args.kind, args.path, args.warm, args.baseline_frames, args.repeat)))
        return

    from logtools.writers import write_frames

    with tempfile.TemporaryDirectory(dir=args.workdir) as folder:
        workdir = Path(folder)
        frames = build_frames(2_000 if args.skip_speed else args.frames)
        small = build_frames(2_000)
        first_frames = build_frames(args.first_frames)
        paths = {}
        start = time.perf_counter()
        for kind, suffix in ({} if args.skip_speed else FORMATS).items():
            paths[kind] = write_frames(frames, workdir / f"log{suffix}")
            write_frames(small, workdir / f"warm{suffix}")
            if kind in ("blf", "candump"):
                write_frames(first_frames, workdir / f"first{suffix}")
        print(f"log: {len(frames):,} frames (RAV4 comma2k19 segment tiled), written as "
              + ", ".join(f"{k} {paths[k].stat().st_size / 1e6:.0f} MB" for k in paths)
              + f" in {time.perf_counter() - start:.1f} s")
        print(f"baseline timed on the first {args.baseline_frames:,} frames and extrapolated to the whole log; "
              f"each case in its own process, best of {args.rounds} x {args.repeat} runs\n")
        load_start = os.getloadavg()[0]
        header = f"{'format':8} {'case':48} {'time [s]':>9} {'M frames/s':>10} {'peak MB':>8} {'ratio':>7}"
        print(header)
        print("-" * len(header))
        for kind in [] if args.skip_speed else FORMATS:
            cases = ["baseline", "asammdf", "ours"] if kind == "mf4" else ["baseline", "ours"]
            if kind in ("blf", "candump"):
                cases.append("first")
            measured: dict[str, dict] = {}
            # Rounds alternate the cases so that a burst of load from other users of the machine
            # does not fall on one side only; the best time of each case is kept.
            for _ in range(args.rounds):
                for case in cases:
                    target = workdir / f"first{FORMATS[kind]}" if case == "first" else paths[kind]
                    output = subprocess.run(
                        [sys.executable, __file__, "--case", case, "--kind", kind, "--path", str(target),
                         "--warm", str(workdir / f"warm{FORMATS[kind]}"),
                         "--baseline-frames", str(args.baseline_frames), "--repeat", str(args.repeat)],
                        check=True, capture_output=True, text=True,
                    ).stdout  # fmt: skip
                    result = json.loads(output.strip().splitlines()[-1])
                    if case == "baseline":
                        result["seconds"] *= len(frames) / result["frames"]  # extrapolated to the whole log
                    best = measured.get(case)
                    if best is None or result["seconds"] < best["seconds"]:
                        result["peak_mb"] = max(result["peak_mb"], best["peak_mb"] if best else 0.0)
                        measured[case] = result
            for case in cases:
                result = measured[case]
                seconds = result["seconds"]
                rate = result["frames"] / seconds / 1e6
                reference = measured["asammdf" if (kind == "mf4" and case == "ours") else "baseline"]["seconds"]
                if case == "first":  # the baseline's time on this case's log (per-frame: linear in frames)
                    reference *= result["frames"] / len(frames)
                label = {
                    "baseline": f"python-can {kind} reader + cantools/frame" + (" (extrap.)" if result["frames"] < len(frames) else ""),
                    "ours": "logtools read_frames + decode",
                    "asammdf": "asammdf extract_bus_logging",
                    "first": f"logtools, first call of a fresh process, {result['frames'] / 1e3:.0f} k",
                }[case]
                print(f"{kind:8} {label:48} {seconds:9.2f} {rate:10.2f} {result['peak_mb']:8.0f} {reference / seconds:6.1f}x")
                if case == "first":
                    print(f"{'':8} {'  start-up: first call - warm call, same log':48} "
                          f"{seconds - result['warm_seconds']:9.3f}   (reader module import, untimed: "
                          f"{result['reader_import_seconds']:.3f} s)")
            if kind == "blf":
                decoded_share = measured["ours"]["decoded_rows"] / len(frames)
            if kind == "mf4":
                ratio = measured["baseline"]["seconds"] / measured["ours"]["seconds"]
                print(f"{'':8} {'(ours vs the per-frame baseline)':48} {'':9} {'':10} {'':8} {ratio:6.1f}x")
        if not args.skip_speed:
            print(f"\n{decoded_share:.0%} of the frames belong to a message of the DBC and are decoded (both sides); "
                  "the others are counted and skipped")
        for count in [int(text) for text in args.stream_frames.split(",") if text]:
            big = write_big_blf(workdir / f"big{count}.blf", count)
            output = subprocess.run(
                [sys.executable, __file__, "--case", "stream", "--kind", "blf", "--path", str(big), "--warm", str(big),
                 "--baseline-frames", str(args.chunk_frames)],
                check=True, capture_output=True, text=True,
            ).stdout  # fmt: skip
            result = json.loads(output.strip().splitlines()[-1])
            print(f"pipelines decode -o (streamed) BLF {count / 1e6:.0f} M frames ({big.stat().st_size / 1e6:.0f} MB), chunks of "
                  f"{args.chunk_frames:,}: {result['seconds']:.1f} s, {count / result['seconds'] / 1e6:.2f} M frames/s, "
                  f"peak RSS {result['peak_mb']:.0f} MB, {result['decoded_rows']:,} rows written")
            big.unlink()
        print(f"load average (1 min) at start {load_start:.1f}, at end {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        print("ratio: baseline time / this case's time (for MF4 ours: asammdf time / ours)")


if __name__ == "__main__":
    main()
