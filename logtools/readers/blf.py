"""Vector Binary Logging Format (``.blf``).

Layout (after python-can's ``can/io/blf.py`` and Toby Lorenz' vector_blf): a 144-byte ``LOGG``
file header (file size, uncompressed size, object count, start/stop time as SYSTEMTIME), then
``LOBJ`` objects.  At the top level these are LOG_CONTAINERs (type 10) holding zlib-compressed
(method 2) or stored (method 0) bytes; the decompressed containers concatenated form one stream
of ``LOBJ`` objects, and an object may be split across two containers.  Objects read:

- CAN_MESSAGE (1) and CAN_MESSAGE2 (86): channel u16, flags u8 (0x80 remote), dlc u8, id u32
  (bit 31 extended), 8 data bytes;
- CAN_FD_MESSAGE (100): channel, flags, dlc, id, frame length, bit count, FD flags u8 (0x1 EDL),
  valid bytes u8, 64 data bytes;
- CAN_FD_MESSAGE_64 (101): channel u8, dlc, valid bytes, tx count, id u32, frame length, flags
  u32 (0x1000 EDL, 0x10 remote), ..., ext data offset u8, crc, then the data;
- CAN_ERROR_EXT (73): error frames, skipped and counted; other object types are counted.

Object timestamps are in 10 µs or 1 ns units (object flags 1 or 2) from the header's start
time: ``time_s`` is that offset, ``start_time`` the header's start (UTC).  Bus = the channel
number as stored (Vector channels start at 1; python-can subtracts 1).

The containers are inflated one call each (libdeflate's into a buffer of the size the
container states when ``deflate`` is installed, else ISA-L's when ``isal`` is, else zlib's: the
same bytes; a few hundred containers per million frames).  A regular stream (classic CAN_MESSAGE
objects only, what python-can's and our writers produce) is walked in numpy, about 1 MB at a time
as the containers are inflated, so each batch is read from the CPU cache; any other goes to a
compiled numba loop over each container's content in place, where only an object split across
two containers is copied to be joined.  Damage is an error naming the byte offset and how many
objects were read: a container running past the end of the file, a zlib stream that does not
decompress, a missing ``LOBJ`` signature, an object cut off at the end, fewer objects than the
header states.  ``allow_truncated=True`` keeps the objects read before the damage.
"""

from __future__ import annotations

import calendar
import datetime
import struct
import sys
import warnings
import zlib
from pathlib import Path

import numpy as np

from logtools.errors import LogFormatError
from logtools.frames import ErrorFrames, Frames
from logtools.readers._common import check_options, finish, read_input

try:  # libdeflate (the ``deflate`` package): whole-buffer inflate of a known size, 1.2-1.5x ISA-L's speed
    from deflate import DeflateError as _DeflateError
    from deflate import zlib_decompress as _inflate_sized
except ImportError:  # pragma: no cover - depends on the environment
    _inflate_sized = None  # type: ignore[assignment]
try:  # isal: ISA-L's inflate with zlib's API and output, twice zlib's speed (the fall-back)
    from isal.isal_zlib import decompress as _decompress
    from isal.isal_zlib import error as _isal_error

    _ZLIB_ERRORS: tuple[type[BaseException], ...] = (zlib.error, _isal_error)  # type: ignore[assignment]
except ImportError:  # pragma: no cover - depends on the environment
    _decompress = zlib.decompress
    _ZLIB_ERRORS = (zlib.error,)
# A container's stated size is trusted for libdeflate's output buffer only up to this (deflate
# expands at most 1032:1): a damaged header must not make a 4 GB allocation.
_SIZED_INFLATE_MAX_BYTES = 1 << 26

_FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
_OBJECT_HEADER = struct.Struct("<4sHHLL")
_CONTAINER_HEADER = struct.Struct("<H6xL4x")
LOG_CONTAINER = 10


# SYSTEMTIME members (start time at byte 40, stop time at byte 56, u16 each) and their valid ranges.
_SYSTEMTIME_FIELDS = (
    ("year", 1980, 2107), ("month", 1, 12), ("day of week", 0, 6), ("day", 1, 31),
    ("hour", 0, 23), ("minute", 0, 59), ("second", 0, 59), ("milliseconds", 0, 999),
)  # fmt: skip


def _check_header(path: Path, header: tuple, size: int) -> None:
    """One-line errors naming the header field and its byte offset for values no valid file has.

    The signature is checked before; the application and version bytes (8-15) change nothing read.
    """
    header_size, stated_file_size = header[1], header[10]
    if not _FILE_HEADER.size <= header_size <= min(size, 4096):
        raise LogFormatError(
            f"{path}: byte 4: header field header size is {header_size}; expected {_FILE_HEADER.size} to "
            f"{min(size, 4096)} bytes"
        )
    if stated_file_size < size:  # a file shorter than stated is a truncation, located by the object walk
        raise LogFormatError(
            f"{path}: byte 16: header field file size states {stated_file_size} bytes, the file has {size}; "
            f"expected the file's size"
        )
    times = {"start": (40, header[14:22]), "stop": (56, header[22:30])}
    for name, (offset, values) in times.items():
        if not any(values):
            continue  # all zero: the time is not stated
        for index, (member, low, high) in enumerate(_SYSTEMTIME_FIELDS):
            if not low <= values[index] <= high:
                raise LogFormatError(
                    f"{path}: byte {offset + 2 * index}: header field {name} time {member} is {values[index]}; "
                    f"expected {low} to {high}"
                )
        try:
            datetime.date(values[0], values[1], values[3])
        except ValueError:
            raise LogFormatError(
                f"{path}: byte {offset + 6}: header field {name} time day {values[3]} does not exist in "
                f"{values[0]}-{values[1]:02d}"
            ) from None
    start, stop = _systemtime(header[14:22]), _systemtime(header[22:30])
    if start is not None and stop is not None and stop < start:
        raise LogFormatError(f"{path}: byte 56: header field stop time is before the start time; expected stop >= start")


def _systemtime(values: tuple[int, ...]) -> float | None:
    year, month, _weekday, day, hour, minute, second, millis = values
    if year < 1970 or not 1 <= month <= 12 or not 1 <= day <= 31:
        return None
    return calendar.timegm((year, month, day, hour, minute, second)) + millis / 1000.0


def _inflate(container: tuple[int, int, int, memoryview]) -> tuple[bytes | bytearray, str]:
    """(content, "") or (b"", what is wrong) for one container."""
    _, method, uncompressed, body = container
    content: bytes | bytearray | None = None
    if method == 2:
        if _inflate_sized is not None and 0 < uncompressed <= min(1032 * len(body) + 64, _SIZED_INFLATE_MAX_BYTES):
            try:
                content = _inflate_sized(body, uncompressed)
            except _DeflateError:
                content = None  # damaged, or not the stated size: the zlib-compatible inflate says which
        if content is None:
            try:
                content = _decompress(body)
            except _ZLIB_ERRORS as exc:
                return b"", f"container does not decompress ({exc})"
    elif method == 0:
        content = bytes(body)
    else:
        return b"", f"unknown container compression method {method} (expected 0 or 2)"
    assert content is not None
    if uncompressed and len(content) != uncompressed:
        return b"", f"container holds {len(content)} bytes, its header states {uncompressed}"
    return content, ""


def _inflated_or_none(container: tuple[int, int, int, memoryview]) -> bytes | bytearray | None:
    """One container's content, or None if it does not inflate to the size its header states."""
    content, problem = _inflate(container)
    return None if problem else content


# Decompressed bytes this process has walked with the numpy path (a count, no longer a bound: walked
# in cache-sized batches, the numpy path is as fast as the compiled walk, so it never hands over).
_numpy_bytes = 0
# Records walked per numpy pass: about 1 MB, so that a batch's ten column passes read it from the
# CPU cache instead of memory (and the inflated containers of one batch are freed before the next).
_BATCH_RECORDS = 21_846
# The first 16 bytes of a regular record as two little-endian u64: b"LOBJ", header size 32, header
# version 1; object size 48, object type 1 (CAN_MESSAGE).
_REGULAR_HEAD = np.array([0x000100204A424F4C, (1 << 32) | 48], np.uint64)


def _regular_records(buffer, m: int, out: tuple[np.ndarray, ...], row: int) -> bool:
    """Convert ``m`` back-to-back regular CAN_MESSAGE records of ``buffer`` into ``out`` from ``row``.

    False (nothing trustworthy written) when a record is not regular: see :func:`_walk_regular`.
    The records are read as integer columns, one pass each, no per-record string compare: 12 u32
    words, the 64-bit stamp at word 6, channel/flags/dlc in word 8, the ID in word 9, data in 10-11.
    """
    quads = np.frombuffer(buffer, "<u8", count=6 * m).reshape(m, 6)
    # (count_nonzero of one strided column at a time: several times faster than a 2-D compare)
    if np.count_nonzero(quads[:, 0] != _REGULAR_HEAD[0]) or np.count_nonzero(quads[:, 1] != _REGULAR_HEAD[1]):
        return False
    words = np.frombuffer(buffer, "<u4", count=12 * m).reshape(m, 12)
    record = np.frombuffer(buffer, np.uint8, count=48 * m).reshape(m, 48)
    flags = record[:, 34]
    if np.count_nonzero(flags >= 0x80):  # remote frames: counted by the compiled walk
        return False
    stamp_flags = words[:, 4]
    ten_us = stamp_flags == 1
    time_s, bus, frame_id, is_ext, length, data, is_tx = out
    rows = slice(row, row + m)
    if ten_us.all():
        np.multiply(quads[:, 3], 1e-5, out=time_s[rows])
    elif not ten_us.any() and np.all(stamp_flags == 2):
        np.multiply(quads[:, 3], 1e-9, out=time_s[rows])
    elif np.all(ten_us | (stamp_flags == 2)):
        np.multiply(quads[:, 3], np.where(ten_us, 1e-5, 1e-9), out=time_s[rows])
    else:
        return False
    np.copyto(bus[rows], np.frombuffer(buffer, "<u2", count=24 * m).reshape(m, 24)[:, 16], casting="unsafe")
    ident = words[:, 9]
    np.bitwise_and(ident, np.uint32(0x1FFFFFFF), out=frame_id[rows])
    np.greater_equal(ident, np.uint32(0x80000000), out=is_ext[rows])
    nbytes = np.minimum(record[:, 35], np.uint8(8), out=length[rows])
    block = data[rows]
    np.copyto(block.view(np.uint64).reshape(m), quads[:, 5])  # the 8 data bytes as one u64 each
    if np.count_nonzero(nbytes < 8):
        block[np.arange(8)[None, :] >= nbytes[:, None]] = 0
    np.not_equal(flags & 1, 0, out=is_tx[rows])
    return True


WALK_PROBLEMS = {
    1: "expected an object signature 'LOBJ'",
    2: "object cut off by the end of the data",
    3: "object smaller than its CAN record",
}
"""What the compiled walk's status codes 1-3 mean (status 4: a CAN FD object met with 8-byte rows)."""


def walk_compiled(pieces: list[bytes | bytearray], total: int) -> tuple[tuple[np.ndarray, ...], tuple]:
    """The compiled walk (``_blf_kernel.walk_containers``) over containers' contents of ``total`` bytes.

    A CAN object has at least 48 bytes: an upper bound on the frame count without a counting pass
    (untouched capacity costs address space only); an error object at least 36 (CAN_ERROR).  CAN FD
    objects restart the walk with 64-byte rows.  Returns the arrays and the walk's counts and status.
    """
    from logtools.readers._blf_kernel import walk_containers

    capacity = total // 48 + 1
    for width in (8, 64):
        arrays = (
            np.empty(capacity, np.float64), np.empty(capacity, np.int16), np.empty(capacity, np.uint32),
            np.empty(capacity, np.bool_), np.empty(capacity, np.bool_), np.empty(capacity, np.uint8),
            np.zeros((capacity, width), np.uint8), np.empty(capacity, np.bool_), np.empty(capacity, np.bool_),
            np.empty(capacity, np.bool_), np.empty(total // 36 + 1, np.float64), np.empty(total // 36 + 1, np.int16),
        )  # fmt: skip
        walked = walk_containers(pieces, arrays)
        if walked[-2] != 4:
            break
    return arrays, walked


def _walk_regular(pieces, total: int):
    """(arrays, walk result) as ``walk_containers`` gives them, in numpy, for a regular stream; else None.

    ``pieces``: the containers' contents in order (bytes-like, or None for a container that does
    not inflate: then None), e.g. a generator inflating them one by one.  Regular: the contents
    joined are back-to-back 48-byte CAN_MESSAGE objects (type 1, header version 1 of 32 bytes,
    timestamps in 10 µs or 1 ns), no remote frames: what python-can's and our writers produce for
    a classic bus.  Anything else goes to the compiled walk.  The stream is walked in batches of
    about 1 MB, each as soon as its containers are inflated (cache-hot, no copy of the whole
    stream); an object split across two containers is joined with the next batch.
    """
    if total == 0 or total % 48:
        return None
    n = total // 48
    out = (np.empty(n, np.float64), np.empty(n, np.int16), np.empty(n, np.uint32), np.empty(n, np.bool_),
           np.empty(n, np.uint8), np.empty((n, 8), np.uint8), np.empty(n, np.bool_))  # fmt: skip
    row = 0
    batch: list = []
    batch_bytes = 0
    batch_limit = 48 * _BATCH_RECORDS

    def flush(batch: list, last: bool) -> bytes | None:
        nonlocal row
        joined = batch[0] if len(batch) == 1 else b"".join(batch)
        m = len(joined) // 48
        if row + m > n or (last and m * 48 != len(joined)):
            return None
        for start in range(0, m, _BATCH_RECORDS):  # one big piece (a single container): in batches too
            count = min(_BATCH_RECORDS, m - start)
            if not _regular_records(memoryview(joined)[48 * start : 48 * (start + count)], count, out, row):
                return None
            row += count
        return bytes(joined[48 * m :])

    for piece in pieces:
        if piece is None:
            return None
        batch.append(piece)
        batch_bytes += len(piece)
        if batch_bytes >= batch_limit:
            carry = flush(batch, False)
            if carry is None:
                return None
            batch, batch_bytes = ([carry], len(carry)) if carry else ([], 0)
    if batch and flush(batch, True) is None:
        return None
    if row != n:
        return None
    time_s, bus, frame_id, is_ext, length, data, is_tx = out
    arrays = (
        time_s, bus, frame_id, is_ext, np.zeros(n, bool), length, data, is_tx, np.zeros(n, bool), np.zeros(n, bool),
        np.zeros(0), np.zeros(0, np.int16),
    )  # fmt: skip
    return arrays, (n, n, 0, 0, 0, 0, None)


def read_blf(
    path: str | Path,
    *,
    on_backwards: str = "error",
    allow_truncated: bool = False,
    duplicates: str = "keep",
) -> Frames:
    """All CAN and CAN FD data frames of a BLF file; see the module docstring."""
    path = Path(path)
    check_options(on_backwards, duplicates)
    raw = read_input(path, "Vector BLF", binary_magic=b"LOGG")
    if len(raw) < _FILE_HEADER.size:
        raise LogFormatError(f"{path}: byte {len(raw)}: file ends inside the {_FILE_HEADER.size}-byte BLF header")
    header = _FILE_HEADER.unpack_from(raw)
    header_size, stated_file_size, stated_uncompressed, stated_objects = header[1], header[10], header[11], header[12]
    _check_header(path, header, len(raw))
    start_time = _systemtime(header[14:22])
    # Walk the containers first, then inflate them (ISA-L's inflate when installed: twice zlib's speed).
    containers: list[tuple[int, int, int, memoryview]] = []  # (file offset, method, size stated, body)
    damage: tuple[int, str] | None = None
    view = memoryview(raw)
    pos = header_size
    size = len(raw)
    while pos < size:
        if raw[pos : pos + 4] != b"LOBJ":
            if not raw[pos:].strip(b"\x00"):
                break  # zero padding at the end
            damage = (pos, f"expected an object signature 'LOBJ', found {raw[pos : pos + 4]!r}")
            break
        if pos + _OBJECT_HEADER.size > size:
            damage = (pos, "file ends inside an object header")
            break
        _, _, _, obj_size, obj_type = _OBJECT_HEADER.unpack_from(raw, pos)
        if obj_size < _OBJECT_HEADER.size:
            damage = (pos, f"object size {obj_size} is smaller than its header")
            break
        if pos + obj_size > size:
            damage = (pos, f"container of {obj_size} bytes runs past the end of the file ({size - pos} bytes left)")
            break
        if obj_type == LOG_CONTAINER:
            method, uncompressed = _CONTAINER_HEADER.unpack_from(raw, pos + _OBJECT_HEADER.size)
            body = view[pos + _OBJECT_HEADER.size + _CONTAINER_HEADER.size : pos + obj_size]
            containers.append((pos, method, uncompressed, body))
        pos += obj_size + obj_size % 4
    global _numpy_bytes
    fresh = "logtools.readers._blf_kernel" not in sys.modules  # the tests load it to compare both paths
    regular = None
    if fresh and damage is None and all(method == 2 and stated for _, method, stated, _ in containers):
        # The regular path inflates and walks batch by batch (each container's content is walked
        # while in the CPU cache and freed); the contents' sizes are the ones the headers state.
        stated_total = sum(container[2] for container in containers)
        regular = _walk_regular((_inflated_or_none(container) for container in containers), stated_total)
    if regular is not None:
        arrays, walked = regular
        n_pieces, total = len(containers), stated_total
        _numpy_bytes += total
    else:
        contents = [_inflate(container) for container in containers]
        pieces: list[bytes | bytearray] = []
        container_offsets: list[int] = []  # file byte offset of each container
        for (offset, _, _, _), (content, problem) in zip(containers, contents, strict=True):
            if problem:
                damage = (offset, problem)  # the first damaged container, before any later damage
                break
            pieces.append(content)
            container_offsets.append(offset)
        del contents
        n_pieces, total = len(pieces), sum(len(piece) for piece in pieces)
        arrays, walked = walk_compiled(pieces, total)
    del view
    time_s, bus, frame_id, is_ext, is_fd, length, data, is_tx, brs, esi, error_time, error_bus = arrays
    filled, objects, remote, error_frames, other, status, where = walked
    if status and damage is None:
        index, offset = where
        damage = (container_offsets[index], f"{WALK_PROBLEMS[status]} at byte {offset} of the container's content")
    if damage is None and objects < stated_objects:
        damage = (pos, f"the header states {stated_objects} objects, the file holds {objects}")
    if damage is None and size < stated_file_size:
        damage = (size, f"header field file size (byte 16) states {stated_file_size} bytes, the file has {size}")
    if damage is None and objects > stated_objects:
        raise LogFormatError(
            f"{path}: byte 32: header field object count states {stated_objects} objects, the file holds {objects}; "
            f"expected the count of the objects in the containers"
        )
    expected_uncompressed = header_size + total + 32 * n_pieces
    if damage is None and stated_uncompressed != expected_uncompressed:
        raise LogFormatError(
            f"{path}: byte 24: header field uncompressed size states {stated_uncompressed} bytes, the file's "
            f"containers make {expected_uncompressed}; expected the header plus each container's content and header"
        )
    sl = slice(0, filled)
    time_s, bus, frame_id, is_ext, is_fd, length, data, is_tx, brs, esi = (
        time_s[sl], bus[sl], frame_id[sl], is_ext[sl], is_fd[sl], length[sl], data[sl], is_tx[sl], brs[sl], esi[sl],
    )  # fmt: skip
    errors = ErrorFrames(time_s=error_time[:error_frames].copy(), bus=error_bus[:error_frames].copy())
    metadata: dict = {
        "format": "blf",
        "remote_frames_skipped": int(remote),
        "error_frames_skipped": int(error_frames),
        "other_objects_skipped": int(other),
        "objects_read": int(objects),
    }
    if damage is not None:
        offset, what = damage
        message = (
            f"{path}: byte {offset}: {what}; {objects} objects ({filled} frames) read before it"
        )
        if not allow_truncated:
            raise LogFormatError(message + " (read with allow_truncated=True to keep them)")
        metadata["truncated"] = {
            "byte_offset": int(offset),
            "objects_read": int(objects),
            "frames_read": int(filled),
            "objects_stated": int(stated_objects),
            "bytes_dropped": int(size - offset),
        }
        warnings.warn(f"{message}; kept them, dropped {size - offset} bytes", stacklevel=2)
    frames = Frames(
        time_s=time_s, bus=bus, frame_id=frame_id, is_extended=is_ext, is_fd=is_fd, length=length,
        data=data, start_time=start_time, source=str(path), metadata=metadata, is_tx=is_tx, brs=brs, esi=esi,
        error_frames=errors,
    )  # fmt: skip
    return finish(frames, path, on_backwards, duplicates)
