"""Vector BLF reader: python-can's reference files and the real RAV4 BLF against python-can and comma.ai's arrays."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import can
import numpy as np
import pytest
from formats_support import (
    PYTHON_CAN_DIR,
    RAV4_DIR,
    assert_same_frames,
    frames_from_messages,
    python_can_messages,
    rav4_frames,
    write_with_python_can,
)

from logtools.errors import LogFormatError
from logtools.readers import read_frames

BLF_FILES = sorted(PYTHON_CAN_DIR.glob("*.blf"))


@pytest.mark.parametrize("path", BLF_FILES, ids=lambda p: p.name)
def test_reference_blf_matches_python_can(path: Path):
    ours = read_frames(path)
    expected = frames_from_messages(python_can_messages(path), bus_offset=1)
    expected.time_s = expected.time_s + (expected.start_time or 0.0) - (ours.start_time or 0.0)
    # 1 µs: python-can adds the epoch start in float64 (resolution 0.24 µs at 2^30 s); we keep offsets.
    assert_same_frames(ours, expected, time_tolerance_s=1e-6)


def test_issue_1905_fd64_padding():
    # python-can issue 1905: valid bytes exceed the stored data; CANoe pads with zeros.
    frames = read_frames(PYTHON_CAN_DIR / "issue_1905.blf")
    assert (frames.length == 64).all()
    assert (frames.data[:, 48:] == 0).all() and (frames.data[:, :48] == 0xFF).all()


def test_error_frames_counted():
    frames = read_frames(PYTHON_CAN_DIR / "test_CanErrorFrameExt.blf")
    assert len(frames) == 0
    assert frames.metadata["error_frames_skipped"] == 2


VECTOR_BLF_DIR = PYTHON_CAN_DIR.parent / "vector-blf"
ERROR_FILES = [*sorted(VECTOR_BLF_DIR.glob("events_from_*__test_Can*ErrorFrame*.blf")), PYTHON_CAN_DIR / "test_CanErrorFrameExt.blf"]


def _objects_by_type(path: Path) -> dict[int, list[tuple[int, int, int]]]:
    """{object type: [(timestamp flags, timestamp, first body bytes as u16)]}: an independent walk of the containers."""
    raw = path.read_bytes()
    found: dict[int, list[tuple[int, int, int]]] = {}
    pos = int.from_bytes(raw[4:8], "little")
    stream = b""
    while pos + 16 <= len(raw):
        size = int.from_bytes(raw[pos + 8 : pos + 12], "little")
        method = int.from_bytes(raw[pos + 16 : pos + 18], "little")
        body = raw[pos + 32 : pos + size]
        stream += zlib.decompress(body) if method == 2 else body
        pos += size + size % 4
    q = 0
    while (q := stream.find(b"LOBJ", q)) >= 0:
        header_size, _version, size, kind = struct.unpack_from("<HHLL", stream, q + 4)
        flags, stamp = struct.unpack_from("<L4xQ", stream, q + 16)
        found.setdefault(kind, []).append((flags, stamp, int.from_bytes(stream[q + header_size : q + header_size + 2], "little")))
        q += size
    return found


@pytest.mark.parametrize("path", ERROR_FILES, ids=lambda p: p.name)
def test_error_objects_are_records(path: Path):
    frames = read_frames(path)
    objects = _objects_by_type(path)
    # CAN_ERROR (2), CAN_ERROR_EXT (73), CAN_FD_ERROR_64 (104): one error record each, in file order.
    errors = [item for kind in (2, 73, 104) for item in objects.get(kind, [])]
    assert len(errors) > 0 and len(frames.error_frames) == len(errors)
    np.testing.assert_allclose(frames.error_frames.time_s, [s * (1e-5 if f == 1 else 1e-9) for f, s, _ in errors])
    channel_width = 0xFF if 104 in objects else 0xFFFF  # CAN_FD_ERROR_64 stores the channel in one byte
    assert frames.error_frames.bus.tolist() == [c & channel_width for _, _, c in errors]
    messages = python_can_messages(path)
    if 73 in objects:  # python-can 4.6 returns CAN_ERROR_EXT objects only
        assert sum(m.is_error_frame for m in messages) == len(frames.error_frames)
        assert [m.channel + 1 for m in messages if m.is_error_frame] == frames.error_frames.bus.tolist()


@pytest.fixture(scope="module")
def rav4_blf():
    return read_frames(RAV4_DIR / "rav4_seg40.blf")


def test_rav4_blf_matches_comma_arrays(rav4_blf):
    # Independent oracle: comma.ai's own numpy arrays of the same frames (buses 0 and 1).
    t = np.load(RAV4_DIR / "CAN_raw_can_t.npy")
    src = np.load(RAV4_DIR / "CAN_raw_can_src.npy")
    keep = src < 2
    assert len(rav4_blf) == int(keep.sum())
    expected = rav4_frames()
    assert np.array_equal(np.sort(rav4_blf.frame_id), np.sort(expected.frame_id))
    # The BLF stores times to 1 ns from its start: offsets equal comma's to 1 µs.
    np.testing.assert_allclose(np.sort(rav4_blf.time_s), np.sort(t[keep] - t[keep].min()), atol=1e-6)


def test_rav4_blf_matches_python_can(rav4_blf):
    path = RAV4_DIR / "rav4_seg40.blf"
    expected = frames_from_messages(python_can_messages(path), bus_offset=1)
    expected.time_s = expected.time_s + expected.start_time - rav4_blf.start_time
    # 1 µs: python-can adds the epoch start in float64.
    assert_same_frames(rav4_blf, expected, time_tolerance_s=1e-6)


def test_python_can_written_blf_with_objects_split_across_containers(tmp_path):
    # python-can's writer cuts containers at 128 KiB regardless of object borders: objects span two.
    expected = rav4_frames(limit=8_000)
    path = tmp_path / "pc.blf"
    with can.BLFWriter(str(path)) as writer:
        writer.max_container_size = 4096  # many containers, many split objects
        write_with_python_can(writer, expected)
    ours = read_frames(path)
    assert len(ours) == len(expected)
    np.testing.assert_array_equal(ours.frame_id, expected.frame_id)
    np.testing.assert_array_equal(ours.data, expected.data)
    # python-can writes channel c as c + 1.
    np.testing.assert_array_equal(ours.bus, expected.bus + 1)
    # 2 µs: python-can's writer and reader each go through float64 epoch times (0.24 µs steps).
    np.testing.assert_allclose(ours.time_s + ours.start_time, expected.time_s + expected.start_time, atol=2e-6)


def test_uncompressed_containers_from_python_can(tmp_path):
    # python-can writes method 0 (stored) containers with compression_level=0.
    expected = rav4_frames(limit=3_000)
    path = tmp_path / "stored.blf"
    with can.BLFWriter(str(path), compression_level=0) as writer:
        write_with_python_can(writer, expected)
    ours = read_frames(path)
    oracle = frames_from_messages(python_can_messages(path), bus_offset=1)
    oracle.time_s = oracle.time_s + oracle.start_time - ours.start_time
    # 1 µs: python-can adds the epoch start in float64.
    assert_same_frames(ours, oracle, time_tolerance_s=1e-6)
    assert len(ours) == len(expected)


def _containers(raw: bytes) -> list[tuple[int, int, int]]:
    """(file offset, method, stated uncompressed size) of each top-level LOG_CONTAINER."""
    found = []
    pos = int.from_bytes(raw[4:8], "little")
    while pos + 32 <= len(raw) and raw[pos : pos + 4] == b"LOBJ":
        size, kind = struct.unpack_from("<LL", raw, pos + 8)
        if kind == 10:
            method, uncompressed = struct.unpack_from("<H6xL", raw, pos + 16)
            found.append((pos, method, uncompressed))
        pos += size + size % 4
    return found


def test_sized_inflate_gives_zlibs_bytes_and_falls_back(tmp_path):
    # libdeflate's inflate into the stated size (the ``deflate`` package) must give exactly
    # zlib's content (the oracle); a container stating a wrong size is refused, naming both sizes.
    from logtools.readers import blf

    source = tmp_path / "python_can.blf"
    with can.BLFWriter(str(source)) as writer:
        writer.max_container_size = 64 * 1024
        write_with_python_can(writer, rav4_frames(limit=30_000))
    raw = source.read_bytes()
    containers = _containers(raw)
    assert len(containers) > 5 and all(method == 2 for _, method, _ in containers)
    view = memoryview(raw)
    for offset, method, stated in containers:
        size = int.from_bytes(raw[offset + 8 : offset + 12], "little")
        body = view[offset + 32 : offset + size]
        content, problem = blf._inflate((offset, method, stated, body))
        assert problem == "" and bytes(content) == zlib.decompress(body) and len(content) == stated
    offset = containers[2][0]
    for wrong in (containers[2][2] - 1, containers[2][2] + 48):
        damaged = bytearray(raw)
        struct.pack_into("<L", damaged, offset + 24, wrong)
        path = tmp_path / f"wrong_size_{wrong}.blf"
        path.write_bytes(bytes(damaged))
        with pytest.raises(LogFormatError, match=rf"byte {offset}: container holds {containers[2][2]} bytes, its header states {wrong}"):
            read_frames(path)
