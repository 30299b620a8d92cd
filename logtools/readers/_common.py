"""What every reader does after parsing: order checks, duplicates, the empty-file check, sniffing.

Kept apart from the format modules so that the strictness rules are the same for every format.
"""

from __future__ import annotations

import mmap
import os
import re
import warnings
from pathlib import Path

import numpy as np

from logtools.errors import LogFormatError
from logtools.frames import Frames

ON_BACKWARDS = ("error", "sort")
ON_DUPLICATES = ("keep", "drop")

# Magic bytes of the binary formats, to tell a user that a file's content is not what its suffix says.
_MAGIC = {b"LOGG": "Vector BLF", b"\x89MCAP": "MCAP", b"MDF ": "ASAM MDF", b"UnFinMF": "ASAM MDF (unfinalised)"}

# Bytes of CAN FD data length codes 0..15 (ISO 11898-1).
DLC_TO_LENGTH = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64], np.uint8)


def sniff(path: Path, head: bytes) -> str | None:
    """The format a file's first bytes announce, or None for text or unknown content."""
    for magic, name in _MAGIC.items():
        if head.startswith(magic):
            return name
    return None


_TEXT_FORMATS = {
    "Vector ASC": re.compile(rb"\s*(date|base)\s", re.I),
    "candump": re.compile(rb"\s*\(\d+(\.\d*)?\)\s+\S+\s+[0-9A-Fa-f]{1,8}#"),
}


def read_input(path: Path, expected: str, binary_magic: bytes | None = None) -> bytes | mmap.mmap:
    """The file's bytes; one-line errors for an empty file or a file of another format.

    Text logs are memory-mapped read-only: the parsers read the page cache in place (no copy of
    a file of hundreds of MB) and nothing can be written into the input.  Binary logs, compressed
    and small, are read whole (faster for their many small slices).
    """
    raw: bytes | mmap.mmap
    with open(path, "rb") as stream:
        size = os.fstat(stream.fileno()).st_size
        if binary_magic is not None or not size:  # compressed binary logs are small: read them whole
            raw = stream.read()
        else:
            raw = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
    return check_content(raw, path, expected, binary_magic)


def read_gzip(path: Path, expected: str) -> bytes:
    """The decompressed content of a gzip'd text log; one-line errors for a damaged or empty one."""
    import gzip
    import zlib

    with open(path, "rb") as stream:
        packed = stream.read()
    if not packed:
        raise LogFormatError(f"{path}: empty file; expected a gzip'd {expected} log")
    if packed[:2] != b"\x1f\x8b":
        raise LogFormatError(f"{path}: byte 0: expected the gzip signature 1f 8b, found {packed[:2].hex(' ')}")
    try:
        raw = gzip.decompress(packed)
    except EOFError:
        raise LogFormatError(
            f"{path}: byte {len(packed)}: gzip stream ends before its end marker (a truncated file); "
            f"expected a complete gzip file"
        ) from None
    except (OSError, zlib.error) as exc:  # BadGzipFile is an OSError; CRC and length checks fail here too
        raise LogFormatError(f"{path}: gzip content does not decompress ({exc}); expected a gzip'd {expected} log") from None
    return check_content(raw, path, expected, None)  # type: ignore[return-value]


def check_content(
    raw: bytes | mmap.mmap, path: Path, expected: str, binary_magic: bytes | None = None
) -> bytes | mmap.mmap:
    """``raw`` itself after the one-line checks for empty content or content of another format."""
    if not raw[:4096].strip() and not raw[:].strip():
        raise LogFormatError(f"{path}: empty file; expected a {expected} log")
    found = sniff(path, raw[:8])
    if found is None:
        found = next((name for name, pattern in _TEXT_FORMATS.items() if pattern.match(raw[:256])), None)
        if found == expected:
            found = None
    if binary_magic is None:
        if found is not None:
            raise LogFormatError(
                f"{path}: byte 0: content is {found}, but the suffix {path.suffix!r} means {expected}; "
                f"rename the file to its format's suffix"
            )
    elif raw[: len(binary_magic)] != binary_magic:
        what = found or "not recognised"
        raise LogFormatError(
            f"{path}: byte 0: expected the {expected} signature {binary_magic!r}, found {raw[:4]!r} "
            f"(content {what})"
        )
    return raw


def check_options(on_backwards: str, duplicates: str) -> None:
    if on_backwards not in ON_BACKWARDS:
        raise ValueError(f"on_backwards must be one of {ON_BACKWARDS}, got {on_backwards!r}")
    if duplicates not in ON_DUPLICATES:
        raise ValueError(f"duplicates must be one of {ON_DUPLICATES}, got {duplicates!r}")


def finish(frames: Frames, path: Path, on_backwards: str, duplicates: str) -> Frames:
    """Enforce non-decreasing time (or sort and warn), count and optionally drop exact duplicates."""
    time_s = frames.time_s
    earlier = np.flatnonzero(time_s[1:] < time_s[:-1]) + 1
    backwards, index = len(earlier), int(earlier[0]) if len(earlier) else -1
    if backwards:
        if on_backwards == "error":
            raise LogFormatError(
                f"{path}: frame {index}: time {time_s[index]:.6f} s is before the previous frame's "
                f"{time_s[index - 1]:.6f} s ({backwards} backward jumps in all); expected "
                f"non-decreasing times (read with on_backwards='sort' to sort them)"
            )
        order = np.argsort(time_s, kind="stable")
        metadata = frames.metadata
        frames = frames.take(order)
        frames.metadata = metadata
        frames.metadata["sorted_backward_jumps"] = int(backwards)
        warnings.warn(
            f"{path}: {backwards} backward time jumps (first at frame {index}); frames sorted by time",
            stacklevel=3,
        )
    duplicate = duplicate_mask(frames)
    count = int(np.count_nonzero(duplicate))
    frames.metadata["duplicate_frames"] = count
    if count and duplicates == "drop":
        metadata = frames.metadata
        frames = frames.take(~duplicate)
        frames.metadata = metadata
        frames.metadata["dropped_duplicates"] = count
        warnings.warn(f"{path}: dropped {count} exact duplicate frames", stacklevel=3)
    return frames


def duplicate_mask(frames: Frames) -> np.ndarray:
    """True for each frame equal to an earlier one (time, bus, ID, flags, length, payload); time-ordered frames.

    Exact duplicates share a timestamp, and on a real log few frames share one: only the frames of
    runs of equal times are compared.  A run of two (nearly all of them on a real log): its second
    frame against the first.  Longer runs: an integer sort of (run, bus, ID) finds the frames whose
    run holds their bus and ID twice (on a real log almost none), and only those are compared as one
    byte key each (time, bus, ID, flags, length and the payload up to the length); a frame whose key
    occurred earlier is a duplicate.  No array of the log's length but the result and one flag per
    frame: the work is proportional to the frames that share a time.
    """
    time_s = frames.time_s
    n = len(time_s)
    mask = np.zeros(n, bool)
    if n < 2:
        return mask
    # follows[k + 1]: frame k + 1 has frame k's time (padded with False at both ends), so that for
    # frame i, follows[i] says it continues a run, follows[i - 1] / follows[i + 1] its neighbours do.
    follows = np.zeros(n + 1, bool)
    np.equal(time_s[1:], time_s[:-1], out=follows[1:n])
    if not follows.any():
        return mask
    into, before, after = follows[1:n], follows[: n - 1], follows[2:]  # frames 1 .. n - 1
    second = np.flatnonzero(into & ~before & ~after) + 1  # second frames of runs of two
    if second.size:
        first_of = second - 1
        equal = (
            (frames.bus[first_of] == frames.bus[second]) & (frames.frame_id[first_of] == frames.frame_id[second])
            & (frames.is_extended[first_of] == frames.is_extended[second])
            & (frames.is_fd[first_of] == frames.is_fd[second]) & (frames.length[first_of] == frames.length[second])
        )  # fmt: skip
        candidates = second[equal]
        if candidates.size:
            valid = np.arange(frames.data.shape[1])[None, :] < frames.length[candidates][:, None]
            same_data = np.all((frames.data[candidates - 1] == frames.data[candidates]) | ~valid, axis=1)
            mask[candidates[same_data]] = True
    # Longer runs: their frames in order, each with its run's number.
    starts_long = into & ~before & after  # frame i + 1 is the second frame of a run of three or more
    if not starts_long.any():
        return mask
    member = np.zeros(n, bool)
    member[1:] = into & (before | after)
    member[:-1] |= starts_long  # the runs' first frames
    is_head = np.zeros(n, bool)
    is_head[:-1] = starts_long
    rows = np.flatnonzero(member)
    coarse = np.cumsum(is_head[rows])  # run number
    coarse <<= 34
    coarse |= (frames.bus[rows].astype(np.int64) & 0x3) << 32
    coarse |= frames.frame_id[rows]
    if not np.any((ordered := np.sort(coarse))[1:] == ordered[:-1]):
        return mask  # no run holds a bus and ID twice (the usual case): no duplicate in the long runs
    order = np.argsort(coarse, kind="stable")
    twice = coarse[order][1:] == coarse[order][:-1]
    pick = np.zeros(len(rows), bool)
    pick[1:] |= twice
    pick[:-1] |= twice
    rows = rows[np.sort(order[pick])]
    data = frames.data[rows].copy()
    data[np.arange(data.shape[1])[None, :] >= frames.length[rows][:, None]] = 0
    parts = [
        np.ascontiguousarray(time_s[rows]).view(np.uint8).reshape(len(rows), -1),
        np.ascontiguousarray(frames.bus[rows]).view(np.uint8).reshape(len(rows), -1),
        np.ascontiguousarray(frames.frame_id[rows]).view(np.uint8).reshape(len(rows), -1),
        np.stack([frames.is_extended[rows], frames.is_fd[rows]], axis=1).view(np.uint8),
        frames.length[rows][:, None],
        data,
    ]
    keys = np.ascontiguousarray(np.concatenate(parts, axis=1))
    keys = keys.view(np.dtype((np.void, keys.shape[1]))).ravel()
    _, first = np.unique(keys, return_index=True)  # the first occurrence of each distinct frame
    duplicate = np.ones(len(rows), bool)
    duplicate[first] = False
    mask[rows[duplicate]] = True
    return mask


def bad_text_line(
    raw: bytes | mmap.mmap, path: Path, expected: str, line: int, line_start: int, last_line: bool,
    allow_truncated: bool, metadata: dict,
) -> None:
    """Raise the one-line error for a text log's line that does not parse.

    A half-written last line read with ``allow_truncated`` is dropped instead: recorded in
    ``metadata["truncated"]`` and warned about (the frames before it are kept).
    """
    message = f"{path}: line {line} (byte {line_start}): {expected}; found {line_text(raw, line_start)!r}"
    if not (allow_truncated and last_line):
        if last_line:
            message += " (a half-written last line: read with allow_truncated=True to drop it)"
        raise LogFormatError(message)
    metadata["truncated"] = {"line": int(line), "byte_offset": int(line_start), "dropped_lines": 1}
    warnings.warn(f"{message}; dropped the half-written last line", stacklevel=3)  # the reader's caller


def line_text(raw: bytes | mmap.mmap, line_start: int) -> str:
    """The line starting at byte ``line_start``, shortened for an error message."""
    end = raw.find(b"\n", line_start)
    text = raw[line_start : end if end >= 0 else len(raw)].decode("utf-8", "replace").rstrip("\r")
    return text if len(text) <= 80 else text[:77] + "..."
