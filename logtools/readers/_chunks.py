"""Chunked reading: a log as a sequence of ``Frames`` chunks of bounded size (``readers.iter_frames``).

- BLF: the file is read container by container (seek + read, never whole); each batch of
  containers holding about ``chunk_frames`` objects is walked (numpy for a regular stream, else the
  compiled walk); an object split across the batch boundary is carried into the next batch.
- text formats (candump, ASC, TRC, and the three gzip'd): the memory-mapped file (or the gzip
  stream, decompressed block by block) is cut into pieces at line ends of about ``chunk_frames``
  lines each, each piece parsed as a file of its own with the whole file's facts carried in
  (candump interfaces in order of first appearance and the clock anchor, the ASC header and running
  relative clock, the TRC header); positions in errors are counted from the file's start.
- MF4 (``mf4.iter_mf4``) and MCAP (``mcap.iter_mcap_frames``) have iterators of their own.

Every chunk has the whole file's ``start_time``, ``source`` and bus numbering; times are checked
non-decreasing across chunk boundaries too (``on_backwards="sort"`` sorts within chunks only).
Exact duplicates are counted within chunks (a duplicate pair split by a boundary is not counted).
"""

from __future__ import annotations

import mmap
import os
import re
import struct
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from logtools.errors import LogFormatError
from logtools.frames import ErrorFrames, Frames

_LINE_AT = re.compile(r"line (\d+) \(byte (\d+)\)")
_FRAME_AT = re.compile(r"\bframe (\d+):")


def _shift_position(error: LogFormatError, lines: int, offset: int) -> LogFormatError:
    """The same error with its line number and byte offset counted from the file's start."""
    text = _LINE_AT.sub(lambda m: f"line {int(m[1]) + lines} (byte {int(m[2]) + offset})", str(error), count=1)
    return LogFormatError(text)


def _shift_frames(error: LogFormatError, frames: int) -> LogFormatError:
    """The same error with a chunk's "frame N" counted from the file's first frame."""
    if not frames:
        return error
    return LogFormatError(_FRAME_AT.sub(lambda m: f"frame {int(m[1]) + frames}:", str(error), count=1))


def _text_pieces(path: Path, gzipped: bool, kind: str, chunk_frames: int) -> Iterator[tuple[bytes, int, bool]]:
    """(piece, byte offset of its start, last piece) of a text log cut at line ends, about
    ``chunk_frames`` lines each; the content checks of the whole-file reader on the first bytes.

    A plain file is memory-mapped and sliced; a gzip'd one is decompressed block by block
    (``gzip.GzipFile``), the partial last line of a block carried into the next piece.
    """
    from logtools.readers._common import check_content

    expected = _EXPECTED_FORMAT[kind]
    if not gzipped:
        with open(path, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            if size == 0:
                raise LogFormatError(f"{path}: empty file; expected a {expected} log")
            whole = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            check_content(whole, path, expected)
            sample = whole[: 1 << 20]
            step = max(chunk_frames * max(len(sample) // max(sample.count(b"\n"), 1), 9), 1 << 16)
            start = 0
            while start < size:
                end = whole.find(b"\n", min(start + step, size - 1))
                end = size if end < 0 else end + 1
                yield whole[start:end], start, end >= size
                start = end
        finally:
            whole.close()
        return
    import gzip
    import zlib

    size = path.stat().st_size
    with open(path, "rb") as raw_stream:
        magic = raw_stream.read(2)
        if not magic:
            raise LogFormatError(f"{path}: empty file; expected a gzip'd {expected} log")
        if magic != b"\x1f\x8b":
            raise LogFormatError(f"{path}: byte 0: expected the gzip signature 1f 8b, found {magic.hex(' ')}")
        raw_stream.seek(0)
        unpacked = gzip.GzipFile(fileobj=raw_stream, mode="rb")
        step = 0
        carry = b""
        start = 0
        first = True
        pending: bytes | None = None  # a piece is yielded once the next block tells whether it is the last
        while True:
            try:
                block = unpacked.read(step or (1 << 16))  # the first block sizes the others
            except EOFError:
                raise LogFormatError(
                    f"{path}: byte {size}: gzip stream ends before its end marker (a truncated file); "
                    f"expected a complete gzip file"
                ) from None
            except (OSError, zlib.error) as exc:  # BadGzipFile is an OSError; CRC and length checks fail here
                raise LogFormatError(
                    f"{path}: gzip content does not decompress ({exc}); expected a gzip'd {expected} log"
                ) from None
            text = carry + block
            if first and (text.strip() or not block):
                if not text.strip():
                    raise LogFormatError(f"{path}: empty file; expected a {expected} log")
                check_content(text, path, expected)
                first = False
            if not block:
                last = (pending or b"") + text
                yield last, start, True
                return
            if not step:
                sample = text[: 1 << 20]
                step = max(chunk_frames * max(len(sample) // max(sample.count(b"\n"), 1), 9), 1 << 16)
            cut = text.rfind(b"\n") + 1
            if cut:  # else a line longer than the block so far: read on
                if pending is not None:
                    yield pending, start, False
                    start += len(pending)
                pending = text[:cut]
            carry = text[cut:]


_EXPECTED_FORMAT = {"candump": "candump", "asc": "Vector ASC", "trc": "PCAN TRC"}


def iter_text(path: Path, kind: str, gzipped: bool, chunk_frames: int, options: dict[str, Any]) -> Iterator[Frames]:
    """candump, ASC or TRC chunks (plain or gzip'd), each piece of lines parsed as a file of its own.

    The whole file's facts are carried into every piece: the candump clock anchor and interface
    numbering, the ASC header (base, relative or absolute times, date) and running clock, the TRC
    header (version, columns, start time).  Positions in errors are counted from the file's start.
    The skipped-event warning is issued once, after the last chunk, with the counts of the file.
    """
    from logtools.errors import SkippedEventsWarning

    names: dict[str, int] = {}
    anchor: tuple[int, float] | None = None
    start_time: float | None = None
    header: Any = None
    clock = np.zeros(1, np.float64)
    last_time = -np.inf
    lines = frames_before = 0
    skipped: dict[str, int] = {}
    truncated_payloads = 0
    for piece, start, final in _text_pieces(path, gzipped, kind, chunk_frames):
        chunk_options = {**options, "allow_truncated": bool(options.get("allow_truncated")) and final}
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                frames = _parse_piece(kind, piece, path, chunk_options, anchor, header, clock)
        except LogFormatError as error:
            raise _shift_frames(_shift_position(error, lines, start), frames_before) from None
        for warning in caught:
            if not issubclass(warning.category, SkippedEventsWarning):
                warnings.warn(_shift_frames(_shift_position(LogFormatError(str(warning.message)), lines, start),
                                            frames_before).args[0], warning.category, stacklevel=3)  # fmt: skip
        for event, count in frames.metadata.get("other_events_by_kind", {}).items():
            skipped[event] = skipped.get(event, 0) + count
        truncated_payloads += int(frames.metadata.get("classic_payloads_truncated", 0))
        if kind == "candump":
            local = frames.metadata["bus_names"]
            mapping = np.array([names.setdefault(local[i], len(names)) for i in range(len(local))] or [0], np.int16)
            frames.bus = mapping[frames.bus] if len(frames) else frames.bus
            frames.error_frames = ErrorFrames(frames.error_frames.time_s, mapping[frames.error_frames.bus])
            if anchor is None and len(frames):  # the file's first frame: every later chunk's clock zero
                anchor, start_time = frames.metadata["clock_anchor"], frames.start_time
            frames.start_time = start_time
            frames.metadata["bus_names"] = {number: name for name, number in names.items()}
        elif header is None:
            header = _text_header(kind, piece, frames)
        if len(frames) and frames.time_s[0] < last_time and options.get("on_backwards", "error") == "error":
            raise LogFormatError(
                f"{path}: line {lines + 1} or after (byte {start}): time {frames.time_s[0]:.6f} s is before the previous "
                f"frame's {last_time:.6f} s; expected non-decreasing times (read with on_backwards='sort')"
            )
        if len(frames):
            last_time = float(frames.time_s[-1])
        lines += piece.count(b"\n")
        frames_before += len(frames)
        yield frames
    _warn_skipped(path, kind, skipped, truncated_payloads)


def _text_header(kind: str, first_piece: bytes, frames: Frames) -> Any:
    """The header facts of an ASC or TRC file, from its first piece and its frames (the header opens the file)."""
    if kind == "asc":
        meta = frames.metadata
        return (10 if meta["base"] == "dec" else 16, meta["timestamps"] == "relative", frames.start_time, meta["date"])
    from logtools.readers.trc import _header as trc_header

    return trc_header(first_piece[: 1 << 20].split(b"\n"))


def _parse_piece(kind: str, piece: bytes, path: Path, options: dict[str, Any], anchor: Any, header: Any,
                 clock: np.ndarray) -> Frames:  # fmt: skip
    if kind == "candump":
        from logtools.readers.candump import parse_candump

        return parse_candump(piece, path, **options, anchor=anchor)
    if kind == "asc":
        from logtools.readers.asc import parse_asc

        return parse_asc(piece, path, **options, header=header, clock=clock)
    from logtools.readers.trc import parse_trc

    return parse_trc(piece, path, **options, header=header)


def _warn_skipped(path: Path, kind: str, skipped: dict[str, int], truncated_payloads: int) -> None:
    """The readers' skipped-event warnings, once for the whole file (the chunks' counts summed)."""
    from logtools.errors import SkippedEventsWarning

    if truncated_payloads:
        warnings.warn(f"{path}: {truncated_payloads} classic frames held more data bytes than their code says; "
                      f"kept the first ones (truncate_classic_payloads=True)", SkippedEventsWarning, stacklevel=4)
    if kind == "asc":
        from logtools.readers.asc import _QUIET_KINDS

        loud = {event: number for event, number in skipped.items() if event not in _QUIET_KINDS}
        what = "event lines"
    else:
        loud, what = skipped, "lines"
    if loud:
        listing = ", ".join(f"{number} {event!r}" for event, number in loud.items())
        warnings.warn(f"{path}: skipped {sum(loud.values())} {what} of kinds the reader does not read: {listing}",
                      SkippedEventsWarning, stacklevel=4)  # fmt: skip


def iter_blf(path: Path, chunk_frames: int, options: dict[str, Any]) -> Iterator[Frames]:
    """BLF chunks, container by container; the damage checks of ``read_blf`` at the point they meet."""
    from logtools.readers import blf

    allow_truncated = bool(options.get("allow_truncated", False))
    with open(path, "rb") as stream:
        size = os.fstat(stream.fileno()).st_size
        raw_header = stream.read(blf._FILE_HEADER.size)
        if not raw_header:
            raise LogFormatError(f"{path}: empty file; expected a Vector BLF log")
        if raw_header[:4] != b"LOGG":
            raise LogFormatError(f"{path}: byte 0: expected the Vector BLF signature b'LOGG', found {raw_header[:4]!r}")
        if len(raw_header) < blf._FILE_HEADER.size:
            raise LogFormatError(f"{path}: byte {len(raw_header)}: file ends inside the {blf._FILE_HEADER.size}-byte BLF header")
        header = blf._FILE_HEADER.unpack_from(raw_header)
        blf._check_header(path, header, size)
        start_time = blf._systemtime(header[14:22])
        stated_objects = header[12]
        pos = header[1]
        batch: list[bytes | bytearray] = []
        batch_total = 0
        carry = b""
        objects = frames_read = 0
        batch_bytes = chunk_frames * 48
        yielded = False
        while True:
            damage = None
            done = pos >= size
            if not done:
                stream.seek(pos)
                head = stream.read(32)
                if head[:4] != b"LOBJ":
                    if head.strip(b"\x00") or stream.read(1 << 20).strip(b"\x00"):
                        damage = (pos, f"expected an object signature 'LOBJ', found {head[:4]!r}")
                    done = True
                elif len(head) < 16:
                    damage = (pos, "file ends inside an object header")
                else:
                    obj_size, obj_type = struct.unpack_from("<LL", head, 8)
                    if obj_size < 16:
                        damage = (pos, f"object size {obj_size} is smaller than its header")
                    elif pos + obj_size > size:
                        damage = (pos, f"container of {obj_size} bytes runs past the end of the file ({size - pos} bytes left)")
                    elif obj_type == blf.LOG_CONTAINER:
                        method, uncompressed = blf._CONTAINER_HEADER.unpack_from(head, 16)
                        body = stream.read(obj_size - 32)
                        content, problem = blf._inflate((pos, method, uncompressed, memoryview(body)))
                        if problem:
                            damage = (pos, problem)
                        else:
                            batch.append(content)
                            batch_total += len(content)
                    pos += obj_size + obj_size % 4
            if damage is not None:
                message = f"{path}: byte {damage[0]}: {damage[1]}; {objects} objects ({frames_read} frames) read before it"
                if not allow_truncated:
                    raise LogFormatError(message + " (read with allow_truncated=True to keep them)")
                warnings.warn(message + "; kept them", stacklevel=3)
                done = True
            if batch and (done or batch_total >= batch_bytes):
                pieces, batch, batch_total = ([carry, *batch] if carry else batch), [], 0
                frames, walked_objects, carry = _walk_batch(path, pieces, done)  # frees the pieces as it joins them
                objects += walked_objects
                frames_read += len(frames)
                frames.start_time = start_time
                if len(frames) or len(frames.error_frames):
                    yielded = True
                    yield frames
            if done:
                break
        if carry.strip(b"\x00") and not allow_truncated:
            raise LogFormatError(f"{path}: byte {size}: object cut off by the end of the data; {objects} objects read")
        if damage is None and objects != stated_objects and not allow_truncated:
            raise LogFormatError(
                f"{path}: byte 32: header field object count states {stated_objects} objects, the file holds {objects}"
            )
        if not yielded:  # no frame and no error record: one empty chunk, as read_blf's empty Frames
            empty = Frames.empty(source=str(path))
            empty.start_time = start_time
            empty.metadata = {"format": "blf", "objects_read": objects}
            yield empty


def _walk_batch(path: Path, pieces: list[bytes | bytearray], last: bool) -> tuple[Frames, int, bytes]:
    """(frames, objects, bytes of an object cut off at the end) of one batch of container contents."""
    from logtools.readers import blf

    total = sum(len(p) for p in pieces)
    carry = b""
    regular = None
    fresh = "logtools.readers._blf_kernel" not in sys.modules
    if fresh:
        # One joined copy, the pieces freed: a regular stream cut inside an object carries the partial object.
        joined = pieces[0] if len(pieces) == 1 else b"".join(pieces)
        cut = total if last else total - total % 48
        candidate = blf._walk_regular([memoryview(joined)[:cut]], cut)
        if candidate is not None:
            pieces.clear()
            regular, carry = candidate, bytes(joined[cut:])
    if regular is not None:
        arrays, walked = regular
    else:
        arrays, walked = blf.walk_compiled(pieces, total)
        filled, _objects, _remote, _errors, _other, status, where = walked
        if status == 2 and not last and where is not None and where[0] == len(pieces) - 1:
            carry = b"".join(pieces)[-(len(pieces[-1]) - where[1]) :]  # an object continued in the next batch
        elif status:
            raise LogFormatError(f"{path}: {blf.WALK_PROBLEMS[status]} in a container's content; {filled} frames "
                                 "read before it")
    filled, objects, remote, error_frames, other, _status, _where = walked
    sl = slice(0, filled)
    time_s, bus, frame_id, is_ext, is_fd, length, data, is_tx, brs, esi, error_time, error_bus = arrays
    frames = Frames(
        time_s=time_s[sl], bus=bus[sl], frame_id=frame_id[sl], is_extended=is_ext[sl], is_fd=is_fd[sl],
        length=length[sl], data=data[sl], source=str(path), is_tx=is_tx[sl], brs=brs[sl], esi=esi[sl],
        error_frames=ErrorFrames(error_time[:error_frames].copy(), error_bus[:error_frames].copy()),
        metadata={"format": "blf", "remote_frames_skipped": int(remote), "error_frames_skipped": int(error_frames),
                  "other_objects_skipped": int(other), "objects_read": int(objects)},
    )  # fmt: skip
    return frames, int(objects), carry


def iter_whole(frames: Frames, chunk_frames: int) -> Iterator[Frames]:
    """Slices of frames already read whole (formats without a chunked reader yet)."""
    for start in range(0, max(len(frames), 1), chunk_frames):
        chunk = frames.take(np.arange(start, min(start + chunk_frames, len(frames))))
        if start:
            chunk.error_frames = ErrorFrames.empty()  # the error records go with the first chunk
        yield chunk
