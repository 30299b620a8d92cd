"""Linux can-utils candump logs (``candump -l``, ``.log``).

One frame per line::

    (1436509052.249713) can0 123#DEADBEEF          classic frame, 3 hex digits: 11-bit ID
    (1436509052.249713) can0 18FEF100#0102         8 hex digits: 29-bit (extended) ID
    (1436509052.249713) can1 123##1DEADBEEF        CAN FD: '##', a flags nibble, then the data
    (1436509052.249713) can0 123#R                 remote frame: skipped and counted
    (1436509052.249713) can0 20000080#0000000000000000   error frame (CAN_ERR_FLAG): skipped, counted

A regular file (``candump -l`` of a classic bus) is parsed in numpy, 32,768 equal-length lines
at a time as one byte matrix (``_parse_regular``: no numba start-up); any other by one compiled
(numba) pass over the file into preallocated arrays, which also makes every error message.  No
Python object per frame either way.  Interfaces become bus numbers in order of first appearance; the names
are in ``frames.metadata["bus_names"]``.  Timestamps that look like Unix times (after 1980) give
``start_time`` = the first frame's time and ``time_s`` from it; otherwise the file's own clock is kept.
"""

from __future__ import annotations

import mmap
import sys
from pathlib import Path

import numpy as np

from logtools.errors import LogFormatError
from logtools.frames import ErrorFrames, Frames
from logtools.readers._common import bad_text_line, check_options, finish, read_input

_numpy_bytes = 0  # bytes this process has parsed with the numpy path (a count; no longer a bound)

# Unix time of 1980-01-01: smaller first timestamps are a relative clock (candump -t d/z).
_EPOCH_PLAUSIBLE_S = 315532800.0

_EXPECTED = {
    1: "expected '(' and a timestamp at the start of the line",
    2: "expected the timestamp's digits after '('",
    3: "expected ')' after the timestamp",
    4: "expected a blank, then an interface name of printable ASCII (e.g. can0) after the timestamp",
    5: "expected a CAN ID of 1 to 8 hex digits after the interface",
    6: "expected '#' (classic) or '##' (CAN FD) after the CAN ID",
    7: "expected the payload as pairs of hex digits",
    8: "expected at most 8 data bytes (classic) or 64 (CAN FD)",
    9: "expected a hex flags nibble after '##'",
    10: "expected a CAN FD length (0-8, 12, 16, 20, 24, 32, 48 or 64 bytes)",
    11: "expected at most 256 distinct interface names",
    13: "line too long",
    14: "expected an 11-bit CAN ID (at most 7FF) in 3 hex digits; write a 29-bit ID with 8 digits",
}

# The longest valid line, a 64-byte CAN FD frame with a long interface name, is under 200 bytes.
MAX_LINE_BYTES = 4096



_HEX = np.full(256, -1, np.int8)
for _value, _char in enumerate(b"0123456789ABCDEF"):
    _HEX[_char] = _value
    _HEX[bytes([_char]).lower()[0]] = _value


# Value of two hex digits read as one little-endian uint16 (first digit in the low byte), -1 if either is none.
_HEX_PAIR = np.full(1 << 16, -1, np.int16)
_hex_chars = np.flatnonzero(_HEX >= 0)
_HEX_PAIR[(_hex_chars[:, None] | (_hex_chars[None, :] << 8)).ravel()] = (
    _HEX[_hex_chars][:, None].astype(np.int16) * 16 + _HEX[_hex_chars][None, :]
).ravel()
# Bytes an interface name may hold in the numpy path: printable ASCII but '#', '(', ')' and '.'.
_NAME_BYTE = np.zeros(256, bool)
_NAME_BYTE[33:127] = True
_NAME_BYTE[[35, 40, 41, 46]] = False


def _decimal(digits: np.ndarray) -> np.ndarray:
    """Value of each row of decimal digit values (uint8, (n, width)), as int64.

    Up to 15 digits by one float64 matrix-vector product with the powers of ten (every product
    and partial sum is an integer below 2**53, so exact in any summation order), else digit by digit.
    """
    if digits.shape[1] <= 15:
        return (digits.astype(np.float64) @ (10.0 ** np.arange(digits.shape[1] - 1, -1, -1))).astype(np.int64)
    value = np.zeros(len(digits), np.int64)
    for column in range(digits.shape[1]):
        value *= 10
        value += digits[:, column]
    return value


def _parse_regular(buf: np.ndarray, max_line_bytes: int, anchor: tuple[int, float] | None = None):
    """The frames of a regular candump log in numpy, or None: then the compiled parser reads the file.

    Regular: every line ``(<seconds>.<fraction>) <interface> <ID>#<hex data>\n`` with one space
    between fields, classic data frames only (no ``##``, ``R``, error frames or direction token),
    11-bit IDs of 3 digits at most 7FF, 29-bit IDs of 8, interface names of 1-8 printable bytes
    (no ``#``, ``(``, ``)`` or ``.``).  That is what ``candump -l`` writes for a classic bus; numpy
    then parses it without numba's start-up (about 0.5 s in a fresh process).  Anything else, valid
    or not, goes to the compiled parser, which also makes every error message.

    Lines of one length share one layout (the ID's 3 or 8 digits and the data's 0-16 differ in
    parity, so the length fixes both once the timestamp's and the name's widths are known from the
    group's first line): each group of equal-length lines is one (lines, length) byte matrix whose
    columns are checked and converted at once; a file of equal-length lines is that matrix without
    a copy.
    """
    n_bytes = buf.size
    if n_bytes == 0 or buf[-1] != 10:
        return None
    first_width = int(np.argmax(buf[: max_line_bytes + 1] == 10))
    if buf[first_width] == 10 and n_bytes % (first_width + 1) == 0 and first_width >= 8:
        # Every line as long as the first (the usual candump -l file): one matrix, a view of the bytes;
        # every column is checked, so a line of another length cannot pass.
        block = buf.reshape(-1, first_width + 1)
        if np.all(block[:, first_width] == 10):
            return _parse_in_batches(block, first_width, anchor)
    ends = np.flatnonzero(buf == 10)
    n = ends.size
    starts = np.empty(n, np.int64)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    widths = ends - starts  # bytes before the newline
    if widths.min() < 8 or widths.max() > max_line_bytes:
        return None
    seconds = np.empty(n, np.int64)
    fraction = np.empty(n, np.float64)
    frame_id = np.empty(n, np.uint32)
    extended = np.empty(n, bool)
    length = np.empty(n, np.uint8)
    data = np.zeros((n, 8), np.uint8)
    keys = np.zeros(n, np.uint64)
    for width in np.flatnonzero(np.bincount(widths)).tolist():
        rows = np.flatnonzero(widths == width)
        parsed = _parse_block(buf[starts[rows][:, None] + np.arange(width + 1)], width)
        if parsed is None:
            return None
        seconds[rows], fraction[rows], frame_id[rows], extended[rows], length[rows], data[rows], keys[rows] = parsed
    numbered = _with_buses((seconds, fraction, frame_id, extended, length, data, keys), buf, starts)
    if numbered is None:
        return None
    seconds, fraction, bus, frame_id, extended, data, names, length = numbered
    clock = anchor if anchor is not None else (int(seconds[0]), float(fraction[0]))
    time_s = np.subtract(seconds, clock[0], dtype=np.float64)  # exact: integers below 2**53
    time_s += fraction
    time_s -= clock[1]
    return time_s, clock, bus, frame_id, extended, data, names, length


def _with_buses(parsed: tuple, raw: np.ndarray, starts: np.ndarray | None = None):
    """``_parse_regular``'s result: interfaces numbered in order of first appearance (their name keys
    compared once per interface: they are few), names read from each one's first line."""
    seconds, fraction, frame_id, extended, length, data, keys = parsed
    bus = np.full(len(keys), -1, np.int16)
    names: dict[int, str] = {}
    while True:
        left = np.flatnonzero(bus < 0)
        if left.size == 0:
            break
        if len(names) == 256:
            return None
        first = int(left[0])
        bus[left[keys[left] == keys[first]]] = len(names)
        line = raw[first].tobytes() if starts is None else raw[starts[first] : starts[first] + 4096].tobytes()
        names[len(names)] = line.split(b"\n", 1)[0].split(b" ")[1].decode("ascii")
    return seconds, fraction, bus, frame_id, extended, data, names, length


# Lines parsed per numpy pass: about 1.5 MB of text, so that the pass's temporaries stay in the CPU
# cache and are reused from one batch to the next (fresh memory costs a page fault per 4 kB: most
# of what a process's first call used to pay over the next ones).
_BATCH_LINES = 1 << 15


def _parse_in_batches(block: np.ndarray, width: int, anchor: tuple[int, float] | None):
    """``_parse_regular``'s result for a (lines, width + 1) byte matrix of equal-length lines, parsed
    ``_BATCH_LINES`` lines at a time (each batch checked with the layout of its own first line): per
    batch the time from the clock (``anchor``, else the first line's) and the bus numbers (interfaces
    in order of first appearance), so that no whole-file temporaries are made; or None."""
    count = len(block)
    time_s = np.empty(count, np.float64)
    bus = np.empty(count, np.int16)
    frame_id = np.empty(count, np.uint32)
    extended = np.empty(count, np.bool_)
    length = np.empty(count, np.uint8)
    data = np.empty((count, 8), np.uint8)
    numbers: dict[int, int] = {}  # interface name key -> bus number
    names: dict[int, str] = {}
    clock = anchor
    for start in range(0, count, _BATCH_LINES):
        lines = block[start : start + _BATCH_LINES]
        parsed = _parse_block(lines, width, check_names=False)
        if parsed is None:
            return None
        seconds, fraction, ids, ext, nbytes, payload, keys = parsed
        rows = slice(start, start + len(lines))
        if clock is None:
            clock = (int(seconds[0]), float(fraction[0]))
        part = time_s[rows]
        np.subtract(seconds, clock[0], out=part, dtype=np.float64)  # exact: integers below 2**53
        part += fraction
        part -= clock[1]
        frame_id[rows], extended[rows], length[rows], data[rows] = ids, ext, nbytes, payload
        left = np.arange(len(lines))
        while left.size:  # a few interfaces: one comparison each
            first = int(left[0])
            key = int(keys[first])
            if not _name_ok(lines[first]):  # each distinct name of each batch, once
                return None
            if key not in numbers:
                if len(numbers) == 256:
                    return None
                numbers[key] = len(numbers)
                names[numbers[key]] = lines[first].tobytes().split(b" ")[1].decode("ascii")
            hit = keys[left] == keys[first]
            bus[start + left[hit]] = numbers[key]
            left = left[~hit]
    return time_s, clock, bus, frame_id, extended, data, names, length


def _parse_block(block: np.ndarray, width: int, check_names: bool = True):
    """(seconds, fraction, ID, extended, length, data, name keys) of a (lines, width + 1)
    byte matrix of equal-length candump lines, or None if one of them is not a regular line.

    ``check_names=False``: the interface names' bytes are left to the caller, which checks them
    once per distinct name key (:func:`_name_ok`); lines of one matrix share the name's width, so
    equal keys mean equal names.
    """
    head = block[0, :width].tobytes()
    dot, close = head.find(b"."), head.find(b")")
    space = close + 1
    name_end = head.find(b" ", space + 1)
    hash_at = head.find(b"#", name_end + 1)
    if not (head[:1] == b"(" and 1 < dot < close and head[space : space + 1] == b" " and name_end > space + 1
            and hash_at > name_end):  # fmt: skip
        return None
    seconds_width, fraction_width = dot - 1, close - dot - 1
    name_width, id_width, data_width = name_end - space - 1, hash_at - name_end - 1, width - hash_at - 1
    if not (1 <= seconds_width <= 18 and fraction_width <= 18 and 1 <= name_width <= 8 and id_width in (3, 8)
            and data_width % 2 == 0 and data_width <= 16):  # fmt: skip
        return None
    punctuation = block[:, [0, dot, close, space, name_end, hash_at]]
    if not np.array_equal(punctuation, np.broadcast_to(np.frombuffer(b"(.)  #", np.uint8), punctuation.shape)):
        return None
    digits = block[:, 1:dot] - np.uint8(48)
    fraction_digits = block[:, dot + 1 : close] - np.uint8(48)
    if np.any(digits > 9) or np.any(fraction_digits > 9):  # uint8: bytes below '0' wrapped round
        return None
    name_bytes = block[:, space + 1 : name_end]
    if check_names and not np.all(_NAME_BYTE[name_bytes]):
        return None
    id_digits = _HEX[block[:, name_end + 1 : hash_at]]
    # the data as uint16 pairs of hex digits: one table look-up per byte
    pairs = _HEX_PAIR[block[:, hash_at + 1 : width].view("<u2")]
    if np.any(id_digits < 0) or np.any(pairs < 0):
        return None
    frame_id = id_digits.astype(np.int64) @ (16 ** np.arange(id_width - 1, -1, -1, dtype=np.int64))
    extended = id_width == 8
    if np.any(frame_id > (0x1FFFFFFF if extended else 0x7FF)):
        return None  # out of range, or CAN_ERR_FLAG error frames: the compiled parser says which
    count = len(block)
    data = np.zeros((count, 8), np.uint8)
    data[:, : data_width // 2] = pairs
    padded = np.zeros((count, 8), np.uint8)  # the name's bytes, zero-padded, as one little-endian u64
    padded[:, :name_width] = name_bytes
    keys = padded.view("<u8").reshape(count)
    return (_decimal(digits), _decimal(fraction_digits) / 10.0**fraction_width, frame_id.astype(np.uint32),
            np.full(count, extended), np.full(count, data_width // 2, np.uint8), data, keys)


def _name_ok(line: np.ndarray) -> bool:
    """The interface name of one regular line (its bytes after ") " up to the next blank) is
    1-8 bytes the numpy path accepts (``_NAME_BYTE``)."""
    name = line.tobytes().split(b" ")[1]
    return 1 <= len(name) <= 8 and bool(np.all(_NAME_BYTE[np.frombuffer(name, np.uint8)]))


def read_candump(
    path: str | Path,
    *,
    on_backwards: str = "error",
    allow_truncated: bool = False,
    duplicates: str = "keep",
    max_line_bytes: int = MAX_LINE_BYTES,
) -> Frames:
    """All data frames of a candump log; see the module docstring for the format and the options.

    ``max_line_bytes``: a longer line is an error (the leniency: a larger bound).
    """
    path = Path(path)
    check_options(on_backwards, duplicates)
    raw = read_input(path, "candump")
    return parse_candump(raw, path, on_backwards=on_backwards, allow_truncated=allow_truncated,
                         duplicates=duplicates, max_line_bytes=max_line_bytes)


def parse_candump(
    raw: bytes | mmap.mmap,
    path: Path,
    *,
    on_backwards: str = "error",
    allow_truncated: bool = False,
    duplicates: str = "keep",
    max_line_bytes: int = MAX_LINE_BYTES,
    anchor: tuple[int, float] | None = None,
) -> Frames:
    """The frames of candump text ``raw`` (the bytes of ``path``, or of its decompressed content).

    ``anchor``: (seconds, fraction) of the time that is ``time_s == 0`` (default: the first frame's),
    so that the chunks of one file share the whole file's clock.
    """
    buf = np.frombuffer(raw, np.uint8)
    # The numpy path costs no numba start-up (about 0.5 s in a fresh process) and, reading equal-length
    # lines as one byte matrix, is as fast as the compiled parser or faster: it is taken for every
    # regular file until the process has loaded the compiled parser for another one (the tests load
    # it to compare both paths).
    global _numpy_bytes
    fresh = "logtools.readers._candump_kernel" not in sys.modules
    regular = _parse_regular(buf, max_line_bytes, anchor) if fresh else None
    _numpy_bytes += len(raw) if regular is not None else 0
    if regular is not None:
        relative_time, anchor, bus, frame_id, is_ext, data, names, length = regular  # time from the clock anchor
        count = len(relative_time)
        seconds, fraction = np.zeros(0, np.int64), np.zeros(0)
        is_fd = np.zeros(count, bool)
        flags = [np.zeros(count, bool) for _ in range(3)]
        error_seconds, error_fraction, error_bus = np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int16)
        remote = error_frames = code = 0
    else:
        from logtools.readers._candump_kernel import parse

        # The shortest line, "(1) a 1#\n", has 9 bytes: an upper bound on the frame count without a
        # pass over the file.  Unused capacity is never touched, so it costs address space, not memory.
        capacity = len(raw) // 9 + 1
        for width in (8, 64):
            seconds = np.empty(capacity, np.int64)
            fraction = np.empty(capacity, np.float64)
            bus = np.empty(capacity, np.int16)
            table_start = np.zeros(256, np.int64)
            table_len = np.zeros(256, np.int64)
            table_hash = np.zeros(256, np.int64)
            frame_id = np.empty(capacity, np.uint32)
            is_ext = np.empty(capacity, np.bool_)
            is_fd = np.empty(capacity, np.bool_)
            length = np.empty(capacity, np.uint8)
            data = np.zeros((capacity, width), np.uint8)
            flags = [np.empty(capacity, np.bool_) for _ in range(3)]
            error_seconds = np.empty(capacity, np.int64)
            error_fraction = np.empty(capacity, np.float64)
            error_bus = np.empty(capacity, np.int16)
            count, remote, error_frames, code, line, line_start = parse(  # type: ignore[call-arg]
                buf, max_line_bytes, seconds, fraction, bus, table_start, table_len, table_hash, frame_id, is_ext,
                is_fd, length, data, *flags, error_seconds, error_fraction, error_bus,
            )  # fmt: skip
            if code != 12:
                break
        names = {}
        for index in range(int(np.count_nonzero(table_len))):
            start = int(table_start[index])
            names[index] = raw[start : start + int(table_len[index])].decode("utf-8", "replace")
    metadata: dict = {"format": "candump", "remote_frames_skipped": int(remote), "error_frames_skipped": int(error_frames)}
    if code == 13:
        raise LogFormatError(
            f"{path}: line {line} (byte {line_start}): line longer than {max_line_bytes} bytes; expected a candump "
            f"line (read with a larger max_line_bytes if the file really holds such lines)"
        )
    if code:
        last_line = raw.find(b"\n", line_start) < 0 or not raw[raw.find(b"\n", line_start) :].strip()
        bad_text_line(raw, path, _EXPECTED[code], line, line_start, last_line, allow_truncated, metadata)
    sl = slice(0, count)
    metadata["bus_names"] = names
    sec = seconds[sl]
    frac = fraction[sl]
    start_time = None
    error_sec = error_seconds[:error_frames]
    error_frac = error_fraction[:error_frames]
    if count or anchor is not None:
        sec0, frac0 = anchor if anchor is not None else (int(sec[0]), float(frac[0]))
        metadata["clock_anchor"] = (sec0, frac0)  # the first frame's (seconds, fraction): chunks share it
        if regular is not None:
            time_s = relative_time
        else:
            time_s = np.subtract(sec, sec0, dtype=np.float64)  # exact: integers below 2**53, as (sec - sec0) is
            time_s += frac
            time_s -= frac0
        error_time = (error_sec - sec0).astype(np.float64) + (error_frac - frac0)
        first = float(sec0) + float(frac0)
        if first >= _EPOCH_PLAUSIBLE_S:
            start_time = first
        else:
            time_s += first
            error_time += first
    else:
        time_s = np.zeros(0)
        # No data frame to anchor the clock: error frames keep the file's own clock.
        error_time = error_sec.astype(np.float64) + error_frac
    frames = Frames(
        time_s=time_s,
        bus=bus[sl],
        frame_id=frame_id[sl],
        is_extended=is_ext[sl],
        is_fd=is_fd[sl],
        length=length[sl],
        data=data[sl],
        start_time=start_time,
        source=str(path),
        metadata=metadata,
        is_tx=flags[0][sl],
        brs=flags[1][sl],
        esi=flags[2][sl],
        error_frames=ErrorFrames(time_s=error_time, bus=error_bus[:error_frames].copy()),
    )
    return finish(frames, path, on_backwards, duplicates)
