"""Writers: Frames -> file -> Frames is exact (to the format's time resolution), and other readers open the files.

Oracles: our readers, python-can's readers (candump, ASC, BLF, MF4) and the mcap package's reader.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from formats_support import (
    RAV4_START_TIME,
    assert_same_frames,
    frames_from_messages,
    python_can_messages,
    rav4_frames,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from logtools.frames import Frames
from logtools.readers import read_frames, read_mcap_signals
from logtools.writers import write_frames, write_mcap_signals

# Format -> (suffix, time resolution [s], python-can's channel offset or None if python-can cannot read it).
FORMATS = {
    "candump": (".log", 1e-6, None),
    "asc": (".asc", 1e-6, 1),
    "blf": (".blf", 1e-9, 1),
    "mcap": (".mcap", 1e-9, None),
    "mf4": (".mf4", 1e-9, 0),
}


def mixed_frames() -> Frames:
    """Real RAV4 frames with some turned into extended and CAN FD frames of every FD length."""
    frames = rav4_frames(limit=3_000, fd=True)
    frames.bus = frames.bus + 1
    rng = np.random.default_rng(7)
    fd_rows = np.arange(0, len(frames), 7)
    frames.is_fd[fd_rows] = True
    lengths = np.array([0, 1, 5, 8, 12, 16, 20, 24, 32, 48, 64], np.uint8)
    frames.length[fd_rows] = lengths[np.arange(fd_rows.size) % lengths.size]
    frames.data[fd_rows] = rng.integers(0, 256, (fd_rows.size, 64), dtype=np.uint8)
    frames.data[np.arange(64)[None, :] >= frames.length[:, None]] = 0
    extended = np.arange(3, len(frames), 5)
    frames.is_extended[extended] = True
    frames.frame_id[extended] |= np.uint32(0x18DA0000)
    frames.start_time = RAV4_START_TIME + 0.25
    return frames


@pytest.fixture(scope="module")
def frames() -> Frames:
    return mixed_frames()


@pytest.mark.parametrize("kind", FORMATS)
def test_round_trip_exact(kind, frames, tmp_path):
    suffix, resolution, _ = FORMATS[kind]
    path = write_frames(frames, tmp_path / f"out{suffix}")
    back = read_frames(path)
    if kind == "candump":
        # candump numbers interfaces in order of first appearance (the Frames contract); names kept.
        names = back.metadata["bus_names"]
        assert [names[b] for b in back.bus.tolist()] == [f"can{b}" for b in frames.bus.tolist()]
        back.bus = frames.bus
    # Times to half the format's resolution (they were rounded to 1 µs before writing).
    assert_same_frames(back, frames, time_tolerance_s=resolution / 2)
    # start_time: ASC and BLF headers hold milliseconds; the others keep it fully.
    assert back.start_time == pytest.approx(frames.start_time, abs=1e-3 if kind in ("asc", "blf") else 1e-6)
    assert not list(tmp_path.glob(".*.tmp")), "atomic write left its temporary file"


@pytest.mark.parametrize("kind", [k for k, v in FORMATS.items() if v[2] is not None])
def test_python_can_reads_our_files(kind, frames, tmp_path):
    suffix, _, offset = FORMATS[kind]
    if kind == "asc":
        # An ASC CANFD line with data length 0 is a remote frame to python-can; leave those out.
        frames = frames.take(~(frames.is_fd & (frames.length == 0)))
    path = write_frames(frames, tmp_path / f"out{suffix}")
    expected = frames_from_messages(python_can_messages(path), bus_offset=offset)
    expected.time_s = expected.time_s + expected.start_time - round(frames.start_time, 3 if kind != "mf4" else 9)
    if kind == "asc":  # python-can's ASC reader returns the file's clock, not absolute times
        expected.time_s = expected.time_s - expected.time_s[0] + frames.time_s[0]
    # 2 µs: python-can adds the epoch start in float64.
    assert_same_frames(expected, frames, time_tolerance_s=2e-6)


def test_python_can_reads_our_candump(frames, tmp_path):
    path = write_frames(frames, tmp_path / "out.log")
    messages = python_can_messages(path)
    assert len(messages) == len(frames)
    assert [m.channel for m in messages[:2]] == [f"can{b}" for b in frames.bus[:2]]
    assert all(bytes(m.data) == bytes(frames.data[i, : frames.length[i]]) for i, m in enumerate(messages))
    assert [m.is_fd for m in messages] == frames.is_fd.tolist()


def test_mcap_package_reads_frame_convention(frames, tmp_path):
    path = write_frames(frames, tmp_path / "out.mcap")
    with open(path, "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        topics = sorted(c.topic for c in summary.channels.values())
        assert topics == ["/can/1", "/can/2"]
        schema = next(iter(summary.schemas.values()))
        assert (schema.name, schema.encoding) == ("logtools.CanFrame", "logtools.struct")
        first = next(reader.iter_messages())
        message = first[2]
        raw_id = int.from_bytes(message.data[:4], "little")
        assert raw_id & 0x1FFFFFFF == frames.frame_id[0] and message.data[5] == frames.length[0]
        assert message.log_time == round(frames.start_time * 1e9) + round(frames.time_s[0] * 1e9)
        assert summary.statistics.message_count == len(frames)


def test_mcap_signal_convention_round_trip(tmp_path):
    time_s = np.arange(200) * 0.01
    signals = pd.DataFrame(
        {
            "vehicle_speed": np.sin(time_s) * 20 + 20,
            "gear": (np.arange(200) // 40 + 1).astype(np.int64),
            "brake_switch": np.arange(200) % 50 < 10,
        },
        index=pd.Index(time_s, name="time"),
    )
    signals.loc[signals.index[17], "vehicle_speed"] = np.nan  # a dropped sample
    signals.attrs["start_time"] = RAV4_START_TIME
    path = write_mcap_signals(signals, tmp_path / "signals.mcap")
    back = read_mcap_signals(path)
    # Values exact (JSON keeps float64 repr); times to 1 ns, the MCAP log_time resolution.
    np.testing.assert_allclose(back.index.to_numpy(), time_s, rtol=0, atol=1e-9)
    for column in signals.columns:
        np.testing.assert_array_equal(back[column].to_numpy(), signals[column].to_numpy())
        assert back[column].dtype == signals[column].dtype
    assert back.attrs["units"]["vehicle_speed"] == "m/s"  # from the glossary
    assert back.attrs["start_time"] == RAV4_START_TIME
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        schema, channel, message = next(reader.iter_messages(topics=["/signals/gear"]))
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        assert json.loads(message.data) == {"value": 1}


def test_writer_refuses_to_overwrite_its_input(frames, tmp_path):
    path = write_frames(frames, tmp_path / "in.blf")
    back = read_frames(path)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="input"):
        write_frames(back, path)
    assert path.read_bytes() == before


FD_LENGTHS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]


@st.composite
def random_frames(draw) -> Frames:
    """Any mix of classic/FD, 11/29-bit IDs, lengths and payloads, on up to 3 buses."""
    n = draw(st.integers(1, 40))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    is_fd = rng.random(n) < 0.4
    is_extended = rng.random(n) < 0.4
    frame_id = np.where(is_extended, rng.integers(0, 2**29, n), rng.integers(0, 2**11, n)).astype(np.uint32)
    length = np.where(is_fd, rng.choice(FD_LENGTHS, n), rng.integers(0, 9, n)).astype(np.uint8)
    data = rng.integers(0, 256, (n, 64), dtype=np.uint8)
    data[np.arange(64)[None, :] >= length[:, None]] = 0
    steps_us = rng.integers(0, 20_000, n)  # ties (0 µs) included
    return Frames(
        time_s=np.cumsum(steps_us) / 1e6,
        bus=rng.integers(1, 4, n).astype(np.int16),
        frame_id=frame_id,
        is_extended=is_extended,
        is_fd=is_fd,
        length=length,
        data=data,
        start_time=1.6e9 + draw(st.integers(0, 10**6)) / 1e3,
    )


@pytest.mark.parametrize("kind", FORMATS)
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=random_frames())
def test_round_trip_random_frames(kind, frames, tmp_path):
    suffix, resolution, _ = FORMATS[kind]
    if kind == "asc":  # a 0-byte CANFD line is a remote frame in ASC (python-can's reading too)
        frames = frames.take(~(frames.is_fd & (frames.length == 0)))
        if len(frames) == 0:
            return
    path = write_frames(frames, tmp_path / f"random{suffix}")
    back = read_frames(path)
    if kind == "candump":
        names = back.metadata["bus_names"]
        back.bus = np.array([int(names[b][3:]) for b in back.bus.tolist()], np.int16)
        # candump states only absolute times: its log starts at the first frame.
        assert back.start_time == pytest.approx(frames.start_time + frames.time_s[0], abs=1e-6)
        back.time_s = back.time_s + frames.time_s[0]
    # Times exact to half the resolution: they are whole microseconds.
    assert_same_frames(back, frames, time_tolerance_s=resolution / 2)
