"""candump reader: checked against python-can's CanutilsLogReader (the oracle) and the real RAV4 frames."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from formats_support import assert_same_frames, python_can_messages, rav4_frames, write_with_python_can

from logtools.readers import read_frames

CANDUMP_TEXT = """\
(1436509052.249713) can0 123#DEADBEEF
(1436509052.250001) can0 18FEF100#0102030405060708
(1436509052.250500) can1 0AB##1112233445566778899AABBCC
(1436509052.251000) can0 123#R
(1436509052.252000) can0 20000080#0000000000000000
(1436509052.253000) can1 7FF#
(1436509052.254000) can0 1F334455##0000102030405060708090A0B0C0D0E0F101112131415161718191A1B1C1D1E1F202122232425262728292A2B2C2D2E2F
"""


@pytest.fixture(scope="module")
def mixed_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("candump") / "mixed.log"
    path.write_text(CANDUMP_TEXT)
    return path


def test_mixed_frames_match_python_can(mixed_log):
    frames = read_frames(mixed_log)
    # Oracle: python-can's reader, data frames only (remote and error frames are skipped by us).
    messages = [m for m in python_can_messages(mixed_log) if not (m.is_remote_frame or m.is_error_frame)]
    assert len(frames) == len(messages) == 5
    names = frames.metadata["bus_names"]
    for row, message in enumerate(messages):
        assert names[int(frames.bus[row])] == message.channel
        assert frames.frame_id[row] == message.arbitration_id
        assert frames.is_extended[row] == message.is_extended_id
        assert frames.is_fd[row] == message.is_fd
        assert frames.length[row] == len(message.data)
        assert bytes(frames.data[row, : frames.length[row]]) == bytes(message.data)
        # Absolute time to 1 µs (the format's resolution).
        assert frames.start_time + frames.time_s[row] == pytest.approx(message.timestamp, abs=1e-6)
    assert frames.metadata["remote_frames_skipped"] == 1
    assert frames.metadata["error_frames_skipped"] == 1
    assert frames.data.shape[1] == 64


def test_start_time_and_relative_clock(mixed_log, tmp_path):
    frames = read_frames(mixed_log)
    assert frames.start_time == pytest.approx(1436509052.249713, abs=1e-6)
    assert frames.time_s[0] == 0.0
    relative = tmp_path / "relative.log"
    relative.write_text("(0.500000) can0 123#01\n(0.750000) can0 123#02\n")
    frames = read_frames(relative)
    # A clock that is not Unix time is kept as the file's own (no start_time).
    assert frames.start_time is None
    np.testing.assert_allclose(frames.time_s, [0.5, 0.75], atol=1e-12)


def test_python_can_written_rav4_log(tmp_path):
    expected = rav4_frames(limit=20_000)
    path = tmp_path / "pc.log"
    with can.CanutilsLogWriter(str(path), channel="vcan0") as writer:
        write_with_python_can(writer, expected, channel=lambda bus: f"can{bus}")
    frames = read_frames(path)
    # Tolerance 1 µs: candump's resolution; python-can formats float absolute times.
    assert_same_frames(frames, expected, time_tolerance_s=1.5e-6)
    assert frames.metadata["bus_names"] == {0: "can0", 1: "can1"}


def test_crlf_lines_and_direction_tokens(tmp_path):
    path = tmp_path / "crlf.log"
    path.write_bytes(b"(1436509052.249713) can0 123#DEADBEEF R\r\n(1436509052.249800) can0 124#01 T\r\n")
    frames = read_frames(path)
    messages = python_can_messages(path)  # python-can reads the trailing direction token too
    assert frames.frame_id.tolist() == [m.arbitration_id for m in messages] == [0x123, 0x124]
    assert [bytes(frames.data[i, : frames.length[i]]) for i in range(2)] == [bytes(m.data) for m in messages]


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_numpy_fast_path_equals_compiled_path(suffix, tmp_path, monkeypatch):
    """A regular file read by the numpy path (a fresh process' first read) and by the compiled one: same frames."""
    import sys

    from formats_support import assert_same_frames, rav4_frames

    from logtools.readers import read_frames
    from logtools.writers import write_frames

    frames = rav4_frames(limit=20_000)
    frames.is_extended[::9] = True
    path = write_frames(frames, tmp_path / f"regular{suffix}")
    kernel = "logtools.readers._candump_kernel" if suffix == ".log" else "logtools.readers._blf_kernel"
    monkeypatch.delitem(sys.modules, kernel, raising=False)
    reader = importlib.import_module("logtools.readers.candump" if suffix == ".log" else "logtools.readers.blf")
    monkeypatch.setattr(reader, "_numpy_bytes", 0)  # as in a fresh process
    fast = read_frames(path)
    assert kernel not in sys.modules  # the numpy path took it
    __import__(kernel)
    compiled = read_frames(path)
    assert_same_frames(fast, compiled)
    assert fast.metadata == compiled.metadata and fast.start_time == compiled.start_time
    assert_same_frames(fast, frames, time_tolerance_s=1e-9)


@pytest.mark.parametrize("layout", ["equal-length lines", "lengths and ID widths mixed", "a line breaks the layout"])
def test_numpy_line_matrix_equals_compiled_path_and_python_can(layout, tmp_path, monkeypatch):
    """The numpy path reads a file of equal-length lines as one byte matrix (a view) and mixed lengths
    as one matrix per length; both must give the compiled parser's frames and python-can's."""
    import sys

    from formats_support import assert_same_frames, frames_from_messages, rav4_frames

    from logtools.writers import write_frames

    frames = rav4_frames(limit=5000)
    if layout != "equal-length lines":
        frames.length[::3] = np.arange(len(frames))[::3] % 9  # 0-8 data bytes
        frames.is_extended[::7] = True
    path = write_frames(frames, tmp_path / "layout.log")
    if layout == "a line breaks the layout":  # a name of another width: not regular, the compiled parser reads it
        text = path.read_text().splitlines(keepends=True)
        text[2500] = text[2500].replace(" can0 ", " vcan0 ").replace(" can1 ", " vcan1 ")
        path.write_text("".join(text))
    monkeypatch.delitem(sys.modules, "logtools.readers._candump_kernel", raising=False)
    fast = read_frames(path)
    regular = "logtools.readers._candump_kernel" not in sys.modules
    assert regular == (layout != "a line breaks the layout")
    __import__("logtools.readers._candump_kernel")
    compiled = read_frames(path)
    assert_same_frames(fast, compiled)
    assert fast.metadata == compiled.metadata and fast.start_time == compiled.start_time
    oracle = frames_from_messages(python_can_messages(path))
    np.testing.assert_allclose(fast.time_s, oracle.time_s, atol=1e-6)
    np.testing.assert_array_equal(fast.frame_id, oracle.frame_id)
    np.testing.assert_array_equal(fast.length, oracle.length)


def test_batched_numpy_path_matches_python_can_across_batches(tmp_path, monkeypatch):
    # More equal-length lines than one numpy batch (32,768), an interface first seen in a later
    # batch, and a last batch laid out otherwise (a 5-character name, 5 fraction digits; each
    # batch takes its layout from its first line): each batch's clock, layout and bus numbers must
    # agree with python-can's reader (the oracle).
    from logtools.readers import candump

    monkeypatch.delitem(sys.modules, "logtools.readers._candump_kernel", raising=False)
    batch = candump._BATCH_LINES
    count = 2 * batch + 1_000  # the last batch is the other layout's
    rng = np.random.default_rng(7)
    lines = []
    for i in range(count):
        seconds, step = 1436509052 + i // 1000, i % 1000
        payload = bytes(rng.integers(0, 256, 8).astype(np.uint8)).hex().upper()
        frame_id = f"{int(rng.integers(0, 0x800)):03X}"
        if i >= 2 * batch:
            lines.append(f"({seconds}.{step:03d}{int(rng.integers(0, 100)):02d}) can10 {frame_id}#{payload}\n")
        else:
            interface = "can0" if i < batch + 100 or i % 2 else "can9"
            lines.append(f"({seconds}.{step:03d}{int(rng.integers(0, 1000)):03d}) {interface} {frame_id}#{payload}\n")
    assert len({len(line) for line in lines}) == 1  # one byte matrix, read in batches
    path = tmp_path / "batched.log"
    path.write_text("".join(lines))
    frames = read_frames(path)
    assert "logtools.readers._candump_kernel" not in sys.modules  # the numpy path read it
    messages = python_can_messages(path)
    assert len(frames) == len(messages) == count
    names = frames.metadata["bus_names"]
    assert names == {0: "can0", 1: "can9", 2: "can10"}
    assert [names[int(bus)] for bus in frames.bus] == [message.channel for message in messages]
    np.testing.assert_array_equal(frames.frame_id, [message.arbitration_id for message in messages])
    np.testing.assert_array_equal(frames.data, [list(message.data) for message in messages])
    absolute = frames.start_time + frames.time_s
    np.testing.assert_allclose(absolute, [message.timestamp for message in messages], rtol=0, atol=1e-6)
