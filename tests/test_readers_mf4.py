"""MDF4 bus-logging reader: the CSS CANedge files against python-can's MF4Reader (the oracle)."""

from __future__ import annotations

from pathlib import Path

import pytest
from formats_support import CANEDGE_DIR, assert_same_frames, frames_from_messages, python_can_messages

from logtools.readers import read_frames

MF4_FILES = sorted(CANEDGE_DIR.glob("*.MF4"))


@pytest.mark.parametrize("path", MF4_FILES, ids=lambda p: p.name[:40])
def test_canedge_matches_python_can(path: Path):
    ours = read_frames(path)
    # python-can's MF4Reader keeps BusChannel as stored and merges the groups by time.
    expected = frames_from_messages(python_can_messages(path), bus_offset=0)
    expected.time_s = expected.time_s + expected.start_time - ours.start_time
    # 1 µs: python-can adds the epoch start in float64 (0.24 µs resolution at 1.7e9 s).
    assert_same_frames(ours, expected, time_tolerance_s=1e-6)


def test_unfinalised_file_with_36_groups():
    path = CANEDGE_DIR / "other__asammdf-basics__input__00000001.MF4"
    assert path.read_bytes()[:7] == b"UnFinMF"
    frames = read_frames(path)
    assert len(frames) == 150_411  # python-can's MF4Reader count for the same file
    assert frames.is_extended.any()
    assert sorted(set(frames.bus.tolist())) == [1, 9]
