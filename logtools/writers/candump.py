"""candump ``-l`` log writer: ``(seconds.micros) <interface> <id>#<hex>``, ``##<flags>`` for CAN FD.

Interface names come from ``frames.metadata["bus_names"]`` (as the candump reader fills it), else
``can<bus>``.  Timestamps are absolute (start_time + time_s) at 1 µs resolution.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from logtools.frames import Frames
from logtools.io import atomic_write_bytes
from logtools.writers._common import absolute_microseconds, hex_payloads


def write_candump(frames: Frames, path: str | Path) -> Path:
    names = {int(k): str(v) for k, v in frames.metadata.get("bus_names", {}).items()}
    micros = absolute_microseconds(frames)
    seconds, fraction = np.divmod(micros, 1_000_000)
    buses = frames.bus.tolist()
    interface = {bus: names.get(bus, f"can{bus}") for bus in set(buses)}
    ids = frames.frame_id.tolist()
    extended = frames.is_extended.tolist()
    fd = frames.is_fd.tolist()
    payloads = hex_payloads(frames, "")
    lines = []
    for sec, frac, bus, ident, ext, is_fd, payload in zip(
        seconds.tolist(), fraction.tolist(), buses, ids, extended, fd, payloads, strict=True
    ):
        id_text = f"{ident:08X}" if ext else f"{ident:03X}"
        separator = "##0" if is_fd else "#"
        lines.append(f"({sec}.{frac:06d}) {interface[bus]} {id_text}{separator}{payload}\n")
    text = "".join(lines).encode("ascii")
    return atomic_write_bytes(path, text)
