"""What every reader does after parsing: order checks, duplicates, the empty-file check, sniffing.

Kept apart from the format modules so that the strictness rules are the same for every format.
"""

from __future__ import annotations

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


def read_input(path: Path, expected: str, binary_magic: bytes | None = None) -> bytes:
    """The file's bytes; one-line errors for an empty file or a file of another format."""
    raw = path.read_bytes()
    if not raw.strip():
        raise LogFormatError(f"{path}: empty file; expected a {expected} log")
    found = sniff(path, raw[:8])
    if binary_magic is None:
        if found is not None:
            raise LogFormatError(
                f"{path}: byte 0: content is {found}, but the suffix {path.suffix!r} means {expected}; "
                f"rename the file to its format's suffix"
            )
    elif not raw.startswith(binary_magic):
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


def _duplicate_mask(frames: Frames) -> np.ndarray:
    """True for each frame that repeats an earlier frame exactly (time, bus, ID, flags, length, data).

    Exact duplicates share a timestamp, so only runs of equal times need comparing: cheap on a
    real log where ties are rare.
    """
    n = len(frames)
    mask = np.zeros(n, bool)
    if n < 2:
        return mask
    tie = frames.time_s[1:] == frames.time_s[:-1]
    if not tie.any():
        return mask
    in_run = np.zeros(n, bool)
    in_run[1:] |= tie
    in_run[:-1] |= tie
    rows = np.flatnonzero(in_run)
    key = np.concatenate(
        [
            frames.time_s[rows].view(np.uint8).reshape(-1, 8),
            frames.bus[rows].astype(np.int16).view(np.uint8).reshape(-1, 2),
            frames.frame_id[rows].astype(np.uint32).view(np.uint8).reshape(-1, 4),
            frames.is_extended[rows].view(np.uint8).reshape(-1, 1),
            frames.is_fd[rows].view(np.uint8).reshape(-1, 1),
            frames.length[rows].reshape(-1, 1),
            frames.data[rows],
        ],
        axis=1,
    )
    _, first = np.unique(key, axis=0, return_index=True)
    keep = np.zeros(len(rows), bool)
    keep[first] = True
    mask[rows[~keep]] = True
    return mask


def finish(frames: Frames, path: Path, on_backwards: str, duplicates: str) -> Frames:
    """Enforce non-decreasing time (or sort and warn), count and optionally drop exact duplicates."""
    time_s = frames.time_s
    if len(time_s) > 1:
        step = np.diff(time_s)
        backwards = np.flatnonzero(step < 0)
        if backwards.size:
            index = int(backwards[0]) + 1
            if on_backwards == "error":
                raise LogFormatError(
                    f"{path}: frame {index}: time {time_s[index]:.6f} s is before the previous frame's "
                    f"{time_s[index - 1]:.6f} s ({backwards.size} backward jumps in all); expected "
                    f"non-decreasing times (read with on_backwards='sort' to sort them)"
                )
            order = np.argsort(time_s, kind="stable")
            metadata = frames.metadata
            frames = frames.take(order)
            frames.metadata = metadata
            frames.metadata["sorted_backward_jumps"] = int(backwards.size)
            warnings.warn(
                f"{path}: {backwards.size} backward time jumps (first at frame {index}); frames sorted by time",
                stacklevel=3,
            )
    duplicate = _duplicate_mask(frames)
    count = int(duplicate.sum())
    frames.metadata["duplicate_frames"] = count
    if count and duplicates == "drop":
        metadata = frames.metadata
        frames = frames.take(~duplicate)
        frames.metadata = metadata
        frames.metadata["dropped_duplicates"] = count
        warnings.warn(f"{path}: dropped {count} exact duplicate frames", stacklevel=3)
    return frames


def line_text(raw: bytes, line_start: int) -> str:
    """The line starting at byte ``line_start``, shortened for an error message."""
    end = raw.find(b"\n", line_start)
    text = raw[line_start : end if end >= 0 else len(raw)].decode("utf-8", "replace").rstrip("\r")
    return text if len(text) <= 80 else text[:77] + "..."
