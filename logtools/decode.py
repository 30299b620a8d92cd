"""Vectorised CAN decoding: all frames of one message at once, one numpy pass per signal.

cantools supplies the definitions only (bit layout, scaling, multiplexing); the bits are
extracted here for every frame of a message together:

- frames are grouped by (frame ID, extended flag) with one stable argsort;
- for payloads up to 8 bytes the payload is read as one 64-bit word (little-endian for Intel
  signals, big-endian for Motorola ones) and a signal is ``(word >> shift) & mask``;
- for CAN FD payloads (up to 64 bytes) each signal is assembled from the bytes it spans;
- signed signals are sign-extended (two's complement), float signals reinterpret the raw bits
  (IEEE 754 binary32/binary64), then ``physical = raw * scale + offset`` as cantools does;
- a multiplexed signal is decoded on the rows where its multiplexer (itself possibly
  multiplexed) selects it and is NaN elsewhere.

Values equal cantools' ``decode_message(..., decode_choices=False, scaling=True)``: signals
with scale 1 and offset 0 stay integers (uint64/int64, exact even above 2**53) unless NaN is
needed (multiplexed or truncated frames), then float64.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from logtools.frames import Frames

if TYPE_CHECKING:  # only for annotations: `import logtools` must not load cantools and pandas (--help speed)
    from cantools.database import Database
    from cantools.database.can import Message, Signal

_EXTENDED_KEY = np.uint64(1) << np.uint64(32)


@dataclass
class DecodeReport:
    """What :func:`decode` did not decode, and why.

    Attributes:
        n_frames: frames considered (after the bus filter).
        n_decoded: frames of a message the DBC defines.
        unknown_frames: (frame ID, extended) -> number of frames the DBC has no message for.
        short_frames: message name -> frames shorter than the DBC's message length (signals that
            do not fit in the received bytes are NaN in those rows).
        unselected_multiplexer: message name -> frames whose multiplexer value selects no
            signal group the DBC defines.
        frames_by_bus, unknown_by_bus: bus -> frames considered / of an ID the DBC lacks.
    """

    n_frames: int = 0
    n_decoded: int = 0
    unknown_frames: dict[tuple[int, bool], int] = field(default_factory=dict)
    short_frames: dict[str, int] = field(default_factory=dict)
    unselected_multiplexer: dict[str, int] = field(default_factory=dict)
    frames_by_bus: dict[int, int] = field(default_factory=dict)
    unknown_by_bus: dict[int, int] = field(default_factory=dict)

    @property
    def n_unknown(self) -> int:
        return sum(self.unknown_frames.values())

    def summary(self) -> str:
        parts = [f"{self.n_decoded} of {self.n_frames} frames decoded"]
        if self.unknown_frames:
            parts.append(f"{self.n_unknown} frames of {len(self.unknown_frames)} IDs the DBC lacks")
        if self.short_frames:
            parts.append(f"{sum(self.short_frames.values())} frames shorter than their DBC length")
        return "; ".join(parts)


class DecodedMessages(dict):
    """``dict`` output name -> DataFrame, with the :class:`DecodeReport` as ``.report``.

    The output name is the DBC message name; for a J1939 message (DBC protocol j1939) it is
    ``"<name>.SA0x<source address>"`` (:func:`j1939_output_name`), one output per source
    address.  ``.sources`` maps each output name to ``(message name, source address or None)``.
    """

    report: DecodeReport
    sources: dict[str, tuple[str, int | None]]

    def outputs_of(self, message_name: str) -> dict[int | None, str]:
        """source address (None for a non-J1939 message) -> output name, for one DBC message."""
        return {address: name for name, (message, address) in self.sources.items() if message == message_name}


def j1939_output_name(message_name: str, source_address: int) -> str:
    """Output name of a J1939 message's frames from one source address (ID bits 0-7, SAE J1939-21)."""
    return f"{message_name}.SA0x{source_address:02X}"


def is_j1939(message: Message, j1939: bool | None = None) -> bool:
    """A J1939 message (extended ID, and the DBC's protocol j1939 unless ``j1939`` says it):
    matched by PGN, split by source address."""
    return bool(message.is_extended_frame) and (message.protocol == "j1939" if j1939 is None else j1939)


@dataclass(frozen=True)
class _Layout:
    """Where a signal's bits are: per byte of the payload, the shift to apply (see signal_layout)."""

    first_byte: int
    shifts: tuple[int, ...]  # shift of byte first_byte + k into the raw value (negative: right)
    word_shift: int  # shift of the 64-bit word (LE or BE) for 8-byte payloads; -1 if it does not fit
    bytes_needed: int


def signal_layout(signal: Signal) -> _Layout:
    """Bit positions of ``signal`` as per-byte shifts (cantools' start-bit convention).

    Intel (little_endian): bit k of the payload is bit k % 8 of byte k // 8; the signal's LSB is
    ``signal.start``.  Motorola (big_endian): cantools' ``start`` is the MSB in the DBC's
    sawtooth numbering; in the big-endian bit stream (stream position 0 = MSB of byte 0) it is
    at ``8 * (start // 8) + 7 - start % 8`` and the signal runs to higher stream positions.
    """
    length = signal.length
    if signal.byte_order == "little_endian":
        low = signal.start
        high = low + length - 1
        first, last = low // 8, high // 8
        # Byte b holds payload bits 8b..8b+7, i.e. signal bits 8b - low ...
        shifts = tuple(8 * b - low for b in range(first, last + 1))
        word_shift = low if high < 64 else -1
    else:
        msb_stream = 8 * (signal.start // 8) + 7 - signal.start % 8
        lsb_stream = msb_stream + length - 1
        first, last = msb_stream // 8, lsb_stream // 8
        # Byte b's LSB sits at stream position 8b + 7, weight 2**(lsb_stream - 8b - 7).
        shifts = tuple(lsb_stream - 8 * b - 7 for b in range(first, last + 1))
        word_shift = 63 - lsb_stream if lsb_stream < 64 else -1
    return _Layout(first, shifts, word_shift, last + 1)


def _mask(length: int) -> np.uint64:
    return np.uint64(0xFFFFFFFFFFFFFFFF) if length >= 64 else np.uint64((1 << length) - 1)


def _raw_values(signal: Signal, layout: _Layout, data: np.ndarray, words: dict[str, np.ndarray] | None) -> np.ndarray:
    mask = _mask(signal.length)
    if words is not None and layout.word_shift >= 0:
        word = words["little_endian" if signal.byte_order == "little_endian" else "big_endian"]
        raw = word >> np.uint64(layout.word_shift)
        raw &= mask
        return raw
    raw = np.zeros(data.shape[0], np.uint64)
    for offset, shift in enumerate(layout.shifts):
        if shift >= 64 or shift <= -8:
            continue
        column = data[:, layout.first_byte + offset].astype(np.uint64)
        raw |= column << np.uint64(shift) if shift >= 0 else column >> np.uint64(-shift)
    return raw & mask


def _to_number(signal: Signal, raw: np.ndarray) -> np.ndarray:
    """Raw bits -> the raw number (signed, float) cantools would compute before scaling."""
    length = signal.length
    if signal.is_float:
        if length == 32:
            return raw.astype(np.uint32).view(np.float32).astype(np.float64)
        if length == 64:
            return raw.view(np.float64)
        raise ValueError(f"float signal {signal.name} has length {length}, expected 32 or 64")
    if signal.is_signed:
        if length == 64:
            return raw.view(np.int64)
        # Two's complement: (raw ^ 2**(length-1)) - 2**(length-1) subtracts 2**length where the
        # sign bit is set (raw < 2**length), in two in-place passes.
        sign_bit = np.int64(1 << (length - 1))
        number = raw.astype(np.int64)
        number ^= sign_bit
        number -= sign_bit
        return number
    return raw


def _physical(signal: Signal, number: np.ndarray) -> np.ndarray:
    """raw * scale + offset, integer-valued like cantools when scale and offset are integers."""
    scale, offset = signal.scale, signal.offset
    if not signal.is_float and float(scale).is_integer() and float(offset).is_integer():
        if scale == 1 and offset == 0:
            return number
        if signal.length < 53:  # the product stays exact in int64
            physical = number.astype(np.int64)  # a copy: ``number`` may be the cached raw bits
            physical *= np.int64(int(scale))
            physical += np.int64(int(offset))
            return physical
    physical = np.multiply(number, float(scale), dtype=np.float64)  # as number.astype(float64) * scale
    physical += float(offset)
    return physical


def _words(data: np.ndarray) -> dict[str, np.ndarray]:
    block = np.ascontiguousarray(data[:, :8])
    return {
        "little_endian": block.view("<u8").reshape(-1).astype(np.uint64, copy=False),
        "big_endian": block.view(">u8").reshape(-1).astype(np.uint64),
    }


def decode_message_frames(
    message: Message,
    data: np.ndarray,
    lengths: np.ndarray,
    report: DecodeReport | None = None,
    choices: bool = False,
) -> dict[str, np.ndarray]:
    """Decode every row of ``data`` as ``message``: signal name -> array of physical values."""
    n = data.shape[0]
    # Signals may lie past the DBC length (load_dbc warns); zero padding keeps indexing in range
    # and the rows of frames too short for a signal are NaN (valid_rows).
    layouts = {signal.name: signal_layout(signal) for signal in message.signals}
    needed = max([message.length, *(layout.bytes_needed for layout in layouts.values())])
    shortest = int(lengths.min()) if n else 0  # a signal within every frame's bytes needs no row mask
    if data.shape[1] < needed:
        data = np.pad(data, ((0, 0), (0, needed - data.shape[1])))
    words = _words(data) if data.shape[1] >= 8 and message.length <= 8 else None
    raw_by_name: dict[str, np.ndarray] = {}
    valid_by_name: dict[str, np.ndarray | None] = {}
    values: dict[str, np.ndarray] = {}
    short_any = np.zeros(n, bool)
    signals = list(message.signals)
    by_name = {signal.name: signal for signal in signals}

    def valid_rows(signal: Signal) -> np.ndarray | None:
        """Rows where the signal is present (None: all rows)."""
        if signal.name in valid_by_name:
            return valid_by_name[signal.name]
        layout = layouts[signal.name]
        valid: np.ndarray | None = None
        if layout.bytes_needed > shortest:
            valid = lengths >= layout.bytes_needed
        if signal.multiplexer_signal is not None:
            selector = by_name[signal.multiplexer_signal]
            selector_raw = raw_of(selector)
            selected = np.isin(selector_raw, np.asarray(signal.multiplexer_ids, np.uint64))
            selector_valid = valid_rows(selector)
            if selector_valid is not None:
                selected &= selector_valid
            valid = selected if valid is None else valid & selected
        valid_by_name[signal.name] = valid
        return valid

    def raw_of(signal: Signal) -> np.ndarray:
        if signal.name not in raw_by_name:
            raw_by_name[signal.name] = _raw_values(signal, layouts[signal.name], data, words)
        return raw_by_name[signal.name]

    for signal in signals:
        raw = raw_of(signal)
        physical = _physical(signal, _to_number(signal, raw))
        valid = valid_rows(signal)
        if valid is not None and not valid.all():
            if signal.multiplexer_signal is None:
                short_any |= ~valid
            if physical.dtype.kind in "iu":
                physical = physical.astype(np.float64)
            else:
                physical = physical.copy()
            physical[~valid] = np.nan
        if choices and signal.choices:
            # cantools looks choices up by the raw value; unlabelled values stay numeric
            number = _to_number(signal, raw)
            labelled = physical.astype(object)
            for key, label in signal.choices.items():
                labelled[number == int(key)] = str(label)
            if valid is not None:
                labelled[~valid] = np.nan
            physical = labelled
        values[signal.name] = physical

    if report is not None:
        short = np.count_nonzero(lengths < message.length)
        if short:
            report.short_frames[message.name] = report.short_frames.get(message.name, 0) + int(short)
        unselected = _count_unselected(message, raw_by_name, valid_by_name, n)
        if unselected:
            report.unselected_multiplexer[message.name] = report.unselected_multiplexer.get(message.name, 0) + unselected
    return values


def _count_unselected(message: Message, raw_by_name: dict, valid_by_name: dict, n: int) -> int:
    """Frames whose top-level multiplexer value selects no defined signal group."""
    count = 0
    for signal in message.signals:
        if signal.is_multiplexer and signal.multiplexer_signal is None:
            known = sorted({i for s in message.signals if s.multiplexer_signal == signal.name for i in s.multiplexer_ids or ()})
            count += int(np.count_nonzero(~np.isin(raw_by_name[signal.name], np.asarray(known, np.uint64))))
    return count


def j1939_pgn(frame_id):
    """SAE J1939-21 parameter group number of a 29-bit ID (scalar or array).

    PGN = bits 8-25 of the ID (EDP, DP, PDU format, PDU specific); for PDU1 formats (PF < 240)
    the PDU-specific byte is a destination address, not part of the PGN.
    """
    pdu_format = (frame_id >> 16) & 0xFF
    return np.where(pdu_format < 240, (frame_id >> 8) & 0x3FF00, (frame_id >> 8) & 0x3FFFF)


def _match_j1939(frames: Frames, messages: list[Message], matched: np.ndarray, codes: np.ndarray,
                 j1939: bool | None = None) -> None:
    """Give frames of no exact ID the code of the J1939 message (DBC protocol j1939) of their PGN.

    J1939 DBCs define a message once, with one priority and source address, while ECUs send it
    with their own: as asammdf's ``extract_bus_logging`` does, a frame matches by PGN.
    An exact ID match (done before) wins.
    """
    by_pgn: dict[int, int] = {}
    for code, message in enumerate(messages):
        if is_j1939(message, j1939):
            by_pgn.setdefault(int(j1939_pgn(np.int64(message.frame_id))), code)
    if not by_pgn:
        return
    candidates = np.flatnonzero(~matched & frames.is_extended)
    if len(candidates) == 0:
        return
    pgn_keys = np.array(sorted(by_pgn), np.int64)
    pgn_codes = np.array([by_pgn[int(key)] for key in pgn_keys], codes.dtype)
    pgn = j1939_pgn(frames.frame_id[candidates].astype(np.int64))
    position = np.minimum(np.searchsorted(pgn_keys, pgn), len(pgn_keys) - 1)
    hit = pgn_keys[position] == pgn
    codes[candidates[hit]] = pgn_codes[position[hit]]
    matched[candidates[hit]] = True


def _bus_mask(frames: Frames, bus: int | Iterable[int] | None) -> np.ndarray | None:
    if bus is None:
        return None
    buses = [bus] if isinstance(bus, (int, np.integer)) else list(bus)
    return np.isin(frames.bus, np.asarray(buses, frames.bus.dtype))


def decode(
    frames: Frames,
    dbc: Database,
    bus: int | Iterable[int] | None = None,
    choices: bool = False,
    messages: Iterable[str] | None = None,
    j1939: bool | None = None,
) -> DecodedMessages:
    """Decode all frames of the messages ``dbc`` defines.

    Args:
        frames: the log's frames.
        dbc: the message definitions (``logtools.load_dbc``).
        bus: only frames of this bus (or these buses); None: all buses.
        choices: replace enumerated values by their DBC labels (object columns) instead of the
            numeric values.
        messages: only these message names (faster when a few signals are needed).
        j1939: None: the DBC's protocol says which messages are J1939 (matched by PGN, one output
            per source address); True: every extended-ID message is (for J1939 DBCs that do not
            state ``ProtocolType``, as CSS Electronics' ``tp_j1939.dbc``); False: none is.

    Returns:
        output name -> DataFrame indexed by time [s] (index name ``time_s``), one column per
        signal in the DBC's physical units; ``.report`` is a :class:`DecodeReport`.  A message
        with no frames in the log is absent.  The output name is the message name, or for a
        J1939 message one ``"<name>.SA0x<source address>"`` per source address sending it
        (:class:`DecodedMessages`).
    """
    report = DecodeReport()
    result = DecodedMessages()
    result.report = report
    result.sources = {}
    mask = _bus_mask(frames, bus)
    if mask is not None:
        frames = frames.take(mask)
    report.n_frames = len(frames)
    if len(frames) == 0:
        return result

    wanted = None if messages is None else set(messages)
    definitions: dict[int, Message] = {}
    for message in dbc.messages:
        definitions[int(message.frame_id) | (int(bool(message.is_extended_frame)) << 32)] = message
    known_keys = np.array(sorted(definitions), np.uint64)
    ordered_messages = [definitions[int(key)] for key in known_keys]

    # Group by a small code (index of the DBC message, or len(known) for unknown IDs): a table
    # look-up for 11-bit IDs, a searchsorted into the few DBC keys for the others, then a stable
    # radix argsort of 16-bit codes, O(n).
    unknown_code = len(known_keys)
    code_type = np.int16 if unknown_code < np.iinfo(np.int16).max else np.int32
    standard_codes = np.full(0x800, unknown_code, code_type)
    for code, key in enumerate(known_keys.tolist()):
        if key < 0x800:  # an 11-bit ID (extended keys have bit 32 set)
            standard_codes[key] = code
    frame_ids = frames.frame_id
    by_table = ~frames.is_extended & (frame_ids < 0x800)
    all_standard = bool(by_table.all())
    if all_standard:
        codes = standard_codes.take(frame_ids)
    else:
        codes = np.full(len(frame_ids), unknown_code, code_type)
        codes[by_table] = standard_codes[frame_ids[by_table]]
        others = np.flatnonzero(~by_table)
        other_keys = frame_ids[others].astype(np.uint64) | (frames.is_extended[others].astype(np.uint64) << np.uint64(32))
        if unknown_code:
            position = np.minimum(np.searchsorted(known_keys, other_keys), unknown_code - 1)
            hit = known_keys[position] == other_keys
            codes[others[hit]] = position[hit]
    matched = codes != unknown_code
    _match_j1939(frames, ordered_messages, matched, codes, j1939)
    order = np.argsort(codes, kind="stable")
    # Frames per 11-bit ID by one bincount of the IDs: the unknown IDs' counts, and (when every ID
    # is an 11-bit one) the messages' counts too, summed per code over the 2048-entry table.
    per_id = np.bincount(frame_ids if all_standard else frame_ids[by_table], minlength=0x800)
    if all_standard:
        counts = np.zeros(unknown_code + 1, np.int64)
        np.add.at(counts, standard_codes.astype(np.intp), per_id)
    else:
        counts = np.bincount(codes, minlength=unknown_code + 1)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))

    if counts[unknown_code]:
        for frame_id in np.flatnonzero(per_id * (standard_codes == unknown_code)).tolist():
            report.unknown_frames[(frame_id, False)] = int(per_id[frame_id])
        rest = None if all_standard else ~matched & ~by_table
        if rest is not None and rest.any():
            unknown_keys = frame_ids[rest].astype(np.uint64) | (frames.is_extended[rest].astype(np.uint64) << np.uint64(32))
            other, other_counts = np.unique(unknown_keys, return_counts=True)
            for key, count in zip(other.tolist(), other_counts.tolist(), strict=True):
                report.unknown_frames[(key & 0xFFFFFFFF, bool(key >> 32))] = count
    report.n_decoded = int(len(codes) - counts[unknown_code])
    # Frames per bus (bus numbers are small integers): a few buses by one comparison each (no
    # log-length integer temporaries), many by one bincount.
    lowest, highest = int(frames.bus.min()), int(frames.bus.max())
    unknown_rows_of = ~matched if counts[unknown_code] else None
    if highest - lowest < 8:
        per_bus = np.zeros(highest - lowest + 1, np.int64)
        unknown_per_bus = np.zeros_like(per_bus) if unknown_rows_of is not None else None
        for index in range(highest - lowest + 1):
            on_bus = frames.bus == index + lowest
            per_bus[index] = np.count_nonzero(on_bus)
            if unknown_per_bus is not None and per_bus[index]:
                unknown_per_bus[index] = np.count_nonzero(on_bus & unknown_rows_of)
    else:
        offset_bus = frames.bus.astype(np.intp) - lowest
        per_bus = np.bincount(offset_bus)
        unknown_per_bus = (
            np.bincount(offset_bus[unknown_rows_of], minlength=len(per_bus)) if unknown_rows_of is not None else None
        )
    for index in np.flatnonzero(per_bus).tolist():
        report.frames_by_bus[index + lowest] = int(per_bus[index])
        if unknown_per_bus is not None and unknown_per_bus[index]:
            report.unknown_by_bus[index + lowest] = int(unknown_per_bus[index])

    import pandas as pd

    for code, message in enumerate(ordered_messages):
        count = int(counts[code])
        if count == 0 or (wanted is not None and message.name not in wanted):
            continue
        rows = order[starts[code] : starts[code] + count]
        width = max(8, message.length)
        groups: list[tuple[str, int | None, np.ndarray]] = [(message.name, None, rows)]
        if is_j1939(message, j1939):
            # one output per source address: two ECUs sending one PGN are two signals (as asammdf)
            address = (frames.frame_id[rows] & 0xFF).astype(np.intp)
            groups = [(j1939_output_name(message.name, int(sa)), int(sa), rows[address == sa])
                      for sa in np.flatnonzero(np.bincount(address, minlength=256))]
        for name, source_address, group_rows in groups:
            # np.take of whole rows is several times faster than fancy indexing with a column slice
            columns = min(width, frames.data.shape[1])
            if columns == frames.data.shape[1]:
                data = frames.data.take(group_rows, axis=0)
            else:
                data = frames.data[group_rows, :columns]
            values = decode_message_frames(message, data, frames.length[group_rows], report, choices)
            index = pd.Index(frames.time_s[group_rows], name="time_s")
            result[name] = pd.DataFrame(values, index=index, copy=False)
            result.sources[name] = (message.name, source_address)
    return result


def unknown_share(reports: Iterable[DecodeReport]) -> tuple[int, int]:
    """(frames of IDs the DBC lacks, frames considered) over the buses where the DBC knows any frame.

    A bus the DBC knows nothing of (a radar or body bus next to the powertrain one) does not make
    a log look like the wrong car's; when the DBC knows no frame on any bus, every bus counts.
    """
    frames: dict[int, int] = {}
    unknown: dict[int, int] = {}
    for report in reports:
        for bus, count in report.frames_by_bus.items():
            frames[bus] = frames.get(bus, 0) + count
        for bus, count in report.unknown_by_bus.items():
            unknown[bus] = unknown.get(bus, 0) + count
    known_buses = [bus for bus in frames if unknown.get(bus, 0) < frames[bus]]
    buses = known_buses or list(frames)
    return sum(unknown.get(bus, 0) for bus in buses), sum(frames[bus] for bus in buses)


def decode_report(frames: Frames, dbc: Database, bus: int | Iterable[int] | None = None) -> DecodeReport:
    """The :class:`DecodeReport` of ``decode(frames, dbc, bus)`` (frames counted, none decoded)."""
    return decode(frames, dbc, bus=bus, messages=()).report
