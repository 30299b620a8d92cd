"""The vectorised encoder against cantools' encode_message, and encode -> decode round trips."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from decode_support import opendbc_databases

from logtools.decode import decode
from logtools.encode import EncodeError, encode

ROWS = 12
DBCS = ("toyota_new_mc_pt_generated.dbc", "hyundai_kia_generic.dbc", "vw_mqb_2010.dbc", "honda_common_canfd_generated.dbc")


def _random_table(message, rng: np.random.Generator) -> tuple[pd.DataFrame, list[dict]]:
    """Physical values on the DBC's resolution grid (random raw values) for every signal."""
    columns: dict[str, np.ndarray] = {}
    for signal in message.signals:
        if signal.is_multiplexer:
            ids = sorted({i for s in message.signals if s.multiplexer_signal == signal.name for i in s.multiplexer_ids})
            raw = rng.choice(ids, ROWS) if ids else np.zeros(ROWS, int)
        elif signal.is_float:
            columns[signal.name] = rng.normal(0, 100, ROWS)
            continue
        elif signal.is_signed:
            bits = min(signal.length, 62)
            raw = rng.integers(-(2 ** (bits - 1)), 2 ** (bits - 1), ROWS)
        else:
            raw = rng.integers(0, 2 ** min(signal.length, 62), ROWS)
        if float(signal.scale) == 1 and float(signal.offset) == 0:
            columns[signal.name] = raw.astype(np.int64)
        else:
            columns[signal.name] = raw * signal.scale + signal.offset
    table = pd.DataFrame(columns, index=pd.Index(np.arange(ROWS) * 0.01, name="time_s"))
    rows = [{name: table[name].iloc[i].item() for name in table.columns} for i in range(ROWS)]
    return table, rows


@pytest.fixture(scope="module")
def databases(reference_dir):
    return opendbc_databases()


@pytest.mark.parametrize("dbc_name", DBCS)
def test_encode_equals_cantools(databases, dbc_name):
    # Reference: cantools 45.1 Message.encode(scaling=True, padding=False, strict=False) per row;
    # tolerance: byte-exact.
    database = databases[dbc_name]
    rng = np.random.default_rng(5)
    checked = 0
    for message in database.messages:
        table, rows = _random_table(message, rng)
        frames = encode({message.name: table}, database)
        for i, values in enumerate(rows):
            try:
                expected = message.encode(values, scaling=True, padding=False, strict=False)
            except Exception:  # overlapping signals: cantools cannot pack them
                continue
            assert frames.data[i, : message.length].tobytes() == expected, (message.name, values)
            checked += 1
    assert checked > 0.9 * ROWS * len(database.messages)


@pytest.mark.parametrize("dbc_name", DBCS)
def test_round_trip_is_exact_to_resolution(databases, dbc_name):
    # Reference: the DBC's resolution; physical -> raw rounds to the nearest step, so the decoded
    # value is within scale/2 of the input (plus 1e-9 relative float slack).
    database = databases[dbc_name]
    rng = np.random.default_rng(11)
    tables = {}
    for message in database.messages:
        table, _ = _random_table(message, rng)
        for signal in message.signals:
            if not signal.is_multiplexer and not signal.is_float and table[signal.name].dtype.kind == "f":
                # off-grid inputs, away from the rounding tie
                table[signal.name] += rng.uniform(-0.45, 0.45, ROWS) * abs(signal.scale)
        tables[message.name] = table
    decoded = decode(encode(tables, database), database)
    assert decoded.report.n_unknown == 0
    for name, table in tables.items():
        message = database.get_message_by_name(name)
        ours = decoded[name]
        overlapping = _overlapping(message)
        for signal in message.signals:
            if signal.name in overlapping:
                continue
            got = ours[signal.name].to_numpy()
            wanted = table[signal.name].to_numpy()
            present = ~np.isnan(got.astype(float))
            if signal.multiplexer_signal is None:
                assert present.all(), (name, signal.name)
            if signal.is_float and signal.length == 32:
                np.testing.assert_allclose(got[present], wanted[present], rtol=1e-6)
                continue
            tolerance = abs(float(signal.scale)) / 2 + 1e-9 * np.abs(wanted[present].astype(float))
            assert np.all(np.abs(got[present].astype(float) - wanted[present].astype(float)) <= tolerance), (
                name,
                signal.name,
            )


def _overlapping(message) -> set[str]:
    """Signals sharing bits with another signal of the same multiplexer page (their bits mix)."""
    from logtools.decode import signal_layout

    bits = {}
    for signal in message.signals:
        layout = signal_layout(signal)
        positions = set()
        for offset, shift in enumerate(layout.shifts):
            for bit in range(8):
                if 0 <= shift + bit < signal.length:
                    positions.add((layout.first_byte + offset, bit))
        bits[signal.name] = (positions, signal.multiplexer_signal, tuple(signal.multiplexer_ids or ()))
    names = set()
    for a, (pa, ma, ia) in bits.items():
        for b, (pb, mb, ib) in bits.items():
            if a < b and pa & pb and (ma is None or mb is None or ma != mb or set(ia) & set(ib)):
                names |= {a, b}
    return names


def test_values_outside_the_raw_range_are_clipped(databases):
    database = databases["toyota_new_mc_pt_generated.dbc"]
    message = database.get_message_by_name("WHEEL_SPEEDS")  # 15-bit, scale 0.01 km/h, offset -67.67
    table = pd.DataFrame(
        {s.name: [1e9, -1e9] for s in message.signals}, index=pd.Index([0.0, 0.01], name="time_s")
    )
    decoded = decode(encode({"WHEEL_SPEEDS": table}, database), database)["WHEEL_SPEEDS"]
    signal = message.get_signal_by_name("WHEEL_SPEED_FL")
    # Reference: raw range 0 .. 2**15-1 of the 15-bit unsigned signal -> offset .. offset + 32767 * scale
    assert signal.length == 15 and not signal.is_signed
    np.testing.assert_allclose(
        decoded["WHEEL_SPEED_FL"].to_numpy(),
        [signal.offset + 32767 * signal.scale, signal.offset],
        rtol=1e-12,
    )


def test_frames_are_sorted_by_time(databases):
    database = databases["toyota_new_mc_pt_generated.dbc"]
    wheels = database.get_message_by_name("WHEEL_SPEEDS")
    steer = database.get_message_by_name("STEER_ANGLE_SENSOR")
    tables = {
        "WHEEL_SPEEDS": pd.DataFrame({s.name: [0.0, 0.0] for s in wheels.signals}, index=[0.0, 0.02]),
        "STEER_ANGLE_SENSOR": pd.DataFrame({s.name: [0.0, 0.0] for s in steer.signals}, index=[0.01, 0.03]),
    }
    frames = encode(tables, database)
    np.testing.assert_array_equal(frames.time_s, [0.0, 0.01, 0.02, 0.03])
    np.testing.assert_array_equal(frames.frame_id, [wheels.frame_id, steer.frame_id] * 2)


def test_encode_errors_name_message_and_signal(databases):
    database = databases["toyota_new_mc_pt_generated.dbc"]
    with pytest.raises(EncodeError, match=r"message 'NO_SUCH' is not in the DBC"):
        encode({"NO_SUCH": pd.DataFrame({"A": [1.0]})}, database)
    with pytest.raises(EncodeError, match=r"message WHEEL_SPEEDS: no signal\(s\) \['WHEEL_SPEED_XX'\]"):
        encode({"WHEEL_SPEEDS": pd.DataFrame({"WHEEL_SPEED_XX": [1.0]})}, database)
    with pytest.raises(EncodeError, match=r"signal WHEEL_SPEED_FL is NaN at row 1"):
        encode({"WHEEL_SPEEDS": pd.DataFrame({"WHEEL_SPEED_FL": [1.0, np.nan]}, index=[0.0, 0.1])}, database)
