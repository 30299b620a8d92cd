"""Vector BLF writer: CAN_MESSAGE (classic) and CAN_FD_MESSAGE (FD) objects in zlib LOG_CONTAINERs.

Layouts as ``logtools.readers.blf`` documents (and python-can writes): object header version 1,
timestamps in nanoseconds (flag 2) from the header's start time, which is ``start_time`` truncated
to the millisecond (SYSTEMTIME's resolution, UTC); ``time_s`` is kept to the nanosecond.  The
objects are laid out with numpy for all frames at once; the stream is cut into containers of
128 KiB uncompressed (objects may span two containers, as Vector's own files do).
"""

from __future__ import annotations

import struct
import time
import zlib
from pathlib import Path

import numpy as np

from logtools.frames import Frames
from logtools.io import atomic_write_bytes

_FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
_FILE_HEADER_SIZE = 144
_CONTAINER_BYTES = 128 * 1024
_CLASSIC_SIZE = 48  # 16 base header + 16 v1 header + 16 CAN_MESSAGE body
_FD_SIZE = 116  # 16 + 16 + 84 CAN_FD_MESSAGE body
_LENGTH_TO_DLC = np.array(
    [n if n <= 8 else 9 + [12, 16, 20, 24, 32, 48, 64].index(n) if n in (12, 16, 20, 24, 32, 48, 64) else 15 for n in range(65)],
    np.uint8,
)


def _systemtime(stamp: float) -> tuple[int, ...]:
    if stamp <= 0:
        return (0,) * 8
    parts = time.gmtime(int(stamp))
    millis = round((stamp - int(stamp)) * 1000) % 1000
    return (parts.tm_year, parts.tm_mon, (parts.tm_wday + 1) % 7, parts.tm_mday, parts.tm_hour, parts.tm_min, parts.tm_sec, millis)


def _put(rows: np.ndarray, column: int, values: np.ndarray, dtype: str) -> None:
    """Write little-endian ``values`` into the byte columns of ``rows`` starting at ``column``."""
    raw = np.ascontiguousarray(values.astype(dtype)).view(np.uint8).reshape(len(values), -1)
    rows[:, column : column + raw.shape[1]] = raw


def _objects(frames: Frames) -> bytes:
    n = len(frames)
    fd = frames.is_fd.astype(bool)
    sizes = np.where(fd, _FD_SIZE, _CLASSIC_SIZE)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    stream = np.zeros(int(offsets[-1]), np.uint8)
    stamps = np.round(frames.time_s * 1e9).astype(np.uint64)
    ids = frames.frame_id.astype(np.uint32) | np.where(frames.is_extended, np.uint32(0x80000000), np.uint32(0))
    for select, size, kind in ((~fd, _CLASSIC_SIZE, 1), (fd, _FD_SIZE, 100)):
        index = np.flatnonzero(select)
        if index.size == 0:
            continue
        count = index.size
        rows = np.zeros((count, size), np.uint8)
        rows[:, 0:4] = np.frombuffer(b"LOBJ", np.uint8)
        _put(rows, 4, np.full(count, 32), "<u2")  # header size
        _put(rows, 6, np.full(count, 1), "<u2")  # header version
        _put(rows, 8, np.full(count, size), "<u4")
        _put(rows, 12, np.full(count, kind), "<u4")
        _put(rows, 16, np.full(count, 2), "<u4")  # timestamps in ns
        _put(rows, 24, stamps[index], "<u8")
        _put(rows, 32, frames.bus[index], "<u2")
        lengths = frames.length[index]
        if kind == 1:
            rows[:, 35] = lengths
            _put(rows, 36, ids[index], "<u4")
            rows[:, 40:48] = frames.data[index, :8]
        else:
            rows[:, 35] = _LENGTH_TO_DLC[lengths]
            _put(rows, 36, ids[index], "<u4")
            rows[:, 45] = 0x1 | 0x2  # EDL, BRS
            rows[:, 46] = lengths
            width = min(frames.data.shape[1], 64)
            rows[:, 52 : 52 + width] = frames.data[index, :width]
        positions = offsets[index][:, None] + np.arange(size)
        stream[positions] = rows
    del n
    return stream.tobytes()


def write_blf(frames: Frames, path: str | Path, compression_level: int = 6) -> Path:
    """Write ``frames`` as a BLF file that python-can's BLFReader and ours read back identically."""
    objects = _objects(frames)
    body = bytearray()
    for start in range(0, len(objects), _CONTAINER_BYTES):
        chunk = objects[start : start + _CONTAINER_BYTES]
        compressed = zlib.compress(chunk, compression_level)
        obj_size = 32 + len(compressed)
        body += struct.pack("<4sHHLL", b"LOBJ", 16, 1, obj_size, 10)
        body += struct.pack("<H6xL4x", 2, len(chunk))
        body += compressed
        body += b"\x00" * (obj_size % 4)
    start_time = int((frames.start_time or 0.0) * 1000) / 1000
    stop_time = start_time + (float(frames.time_s[-1]) if len(frames) else 0.0)
    header = _FILE_HEADER.pack(
        b"LOGG", _FILE_HEADER_SIZE, 5, 0, 0, 0, 2, 6, 8, 1,
        _FILE_HEADER_SIZE + len(body), _FILE_HEADER_SIZE + len(objects) + 32 * ((len(objects) + _CONTAINER_BYTES - 1) // _CONTAINER_BYTES),
        len(frames), 0, *_systemtime(start_time), *_systemtime(stop_time),
    )  # fmt: skip
    header += b"\x00" * (_FILE_HEADER_SIZE - len(header))
    return atomic_write_bytes(path, bytes(header) + bytes(body))
