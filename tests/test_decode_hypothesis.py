"""Property tests: random signal layouts built as cantools objects; our decoder/encoder vs cantools.

Layouts: lengths 1-64, Intel and Motorola byte order, signed, float32/float64, scaled and offset,
an optional multiplexer selecting pages, classic (1-8 bytes) and CAN FD (up to 64 bytes) frames,
standard and extended IDs.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from cantools.database import Database
from cantools.database.can import Message, Signal
from cantools.database.conversion import BaseConversion
from cantools.database.errors import DecodeError
from decode_support import make_frames, values_equal
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from logtools.decode import decode
from logtools.encode import encode

SCALES = (1, 1, 0.5, 0.01, 0.1, 3, 1e-5, -0.25)
OFFSETS = (0, 0, -40, 100.5, 7)


def _bits(byte_order: str, start: int, length: int) -> set[int]:
    """Payload bit indices (8 * byte + bit-in-byte) a signal occupies (cantools' convention)."""
    if byte_order == "little_endian":
        return set(range(start, start + length))
    msb_stream = 8 * (start // 8) + 7 - start % 8
    return {8 * (p // 8) + 7 - p % 8 for p in range(msb_stream, msb_stream + length)}


@st.composite
def messages(draw) -> Message:
    length = draw(st.sampled_from((1, 2, 3, 4, 5, 6, 7, 8, 8, 8, 12, 16, 24, 32, 64)))
    total_bits = 8 * length
    occupied: set[int] = set()
    signals: list[Signal] = []
    multiplexed = draw(st.booleans()) and total_bits >= 4
    mux_length = 0
    if multiplexed:
        mux_length = draw(st.integers(1, 2))
        signals.append(Signal("MUX", 0, mux_length, "little_endian", is_multiplexer=True))
        occupied |= _bits("little_endian", 0, mux_length)
    for index in range(draw(st.integers(1, 6))):
        byte_order = draw(st.sampled_from(("little_endian", "big_endian")))
        signal_length = draw(st.integers(1, min(64, total_bits)))
        if byte_order == "little_endian":
            start = draw(st.integers(0, total_bits - signal_length))
        else:
            msb_stream = draw(st.integers(0, total_bits - signal_length))
            start = 8 * (msb_stream // 8) + 7 - msb_stream % 8
        bits = _bits(byte_order, start, signal_length)
        if bits & occupied:
            continue
        occupied |= bits
        is_float = signal_length in (32, 64) and draw(st.booleans())
        conversion = BaseConversion.factory(
            scale=draw(st.sampled_from(SCALES)), offset=draw(st.sampled_from(OFFSETS)), is_float=is_float
        )
        mux_ids = None
        if multiplexed and draw(st.booleans()):
            mux_ids = sorted(draw(st.sets(st.integers(0, 2**mux_length - 1), min_size=1, max_size=2)))
        signals.append(
            Signal(
                f"S{index}",
                start,
                signal_length,
                byte_order,
                is_signed=not is_float and draw(st.booleans()),
                conversion=conversion,
                multiplexer_ids=mux_ids,
                multiplexer_signal="MUX" if mux_ids else None,
            )
        )
    extended = draw(st.booleans())
    frame_id = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    return Message(
        frame_id=frame_id, name="M", length=length, signals=signals, is_extended_frame=extended, is_fd=length > 8
    )


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message=messages(), seed=st.integers(0, 2**32 - 1))
def test_random_layouts_decode_like_cantools(message, seed):
    # Reference: cantools 45.1 Message.decode(decode_choices=False, scaling=True);
    # tolerance: integers exact, floats 1e-9 relative.
    rng = np.random.default_rng(seed)
    payloads = [rng.integers(0, 256, message.length, dtype=np.uint8).tobytes() for _ in range(8)]
    frames = make_frames([message.frame_id] * 8, [message.is_extended_frame] * 8, payloads)
    table = decode(frames, Database(messages=[message]))["M"]
    for row, payload in enumerate(payloads):
        try:
            expected = message.decode(payload, decode_choices=False, scaling=True)
        except DecodeError:
            # the multiplexer value selects no page: only signals outside the pages are defined
            expected = {s.name: None for s in message.signals if s.multiplexer_signal is None}
            for signal in message.signals:
                if signal.multiplexer_signal is not None:
                    assert np.isnan(table[signal.name].iloc[row])
            continue
        for signal in message.signals:
            ours = table[signal.name].iloc[row]
            if signal.name in expected:
                assert values_equal(expected[signal.name], ours), (signal, payload.hex(), expected, ours)
            else:
                assert np.isnan(ours), (signal.name, payload.hex())


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message=messages(), seed=st.integers(0, 2**32 - 1))
def test_random_layouts_encode_like_cantools(message, seed):
    # Reference: cantools 45.1 Message.encode(scaling=True, padding=False, strict=False) on random
    # raw values scaled to physical; tolerance: byte-exact.
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(5):
        values = {}
        for signal in message.signals:
            if signal.is_multiplexer:
                pages = sorted({i for s in message.signals if s.multiplexer_ids for i in s.multiplexer_ids}) or [0]
                values[signal.name] = int(rng.choice(pages))
            elif signal.is_float:
                values[signal.name] = float(rng.normal(0, 1e3))
            else:
                bits = min(signal.length, 52)  # exact in float64 after scaling
                if signal.is_signed:
                    raw = int(rng.integers(-(2 ** (bits - 1)), 2 ** (bits - 1))) if bits > 1 else int(rng.integers(-1, 1))
                else:
                    raw = int(rng.integers(0, 2**bits))
                values[signal.name] = raw * signal.scale + signal.offset
        rows.append(values)
    table = pd.DataFrame(rows, index=np.arange(5) * 0.01)
    frames = encode({"M": table}, Database(messages=[message]))
    for row, values in enumerate(rows):
        selected = {
            name: value
            for name, value in values.items()
            if (s := message.get_signal_by_name(name)).multiplexer_signal is None
            or values["MUX"] in s.multiplexer_ids
        }
        expected = message.encode(selected, scaling=True, padding=False, strict=False)
        assert frames.data[row, : message.length].tobytes() == expected, (values, frames.data[row].tobytes().hex())
