"""Helpers the text writers share."""

from __future__ import annotations

import numpy as np

from logtools.frames import Frames

_HEX_UPPER = np.array([f"{value:02X}" for value in range(256)])


def absolute_microseconds(frames: Frames) -> np.ndarray:
    """Each frame's time as integer microseconds of the absolute clock (start_time + time_s)."""
    start_us = round((frames.start_time or 0.0) * 1e6)
    return start_us + np.round(frames.time_s * 1e6).astype(np.int64)


def hex_payloads(frames: Frames, separator: str) -> list[str]:
    """Each frame's payload as upper-case hex byte pairs joined by ``separator``."""
    table = _HEX_UPPER[frames.data]
    lengths = frames.length.astype(np.intp)
    return [separator.join(row[:n]) for row, n in zip(table.tolist(), lengths.tolist(), strict=True)]
