"""The compiled (numba) BLF object walk: every object type the reader knows, split objects, damage codes.

``logtools.readers.blf`` imports it only when its numpy fast path does not take a file (see there),
so that a regular log costs no numba start-up.  After editing, delete ``__pycache__/*.nb*``.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _u16(buf, p):
    return np.int64(buf[p]) | (np.int64(buf[p + 1]) << 8)


@numba.njit(cache=True, inline="always")
def _u32(buf, p):
    return _u16(buf, p) | (_u16(buf, p + 2) << 16)


@numba.njit(cache=True, inline="always")
def _u64(buf, p):
    return np.uint64(_u32(buf, p)) | (np.uint64(_u32(buf, p + 4)) << np.uint64(32))


@numba.njit(cache=True, inline="always")
def _find_lobj(buf, pos, n):
    """Next 'LOBJ' within the 8 bytes of padding python-can and Vector allow; -1 if absent."""
    for q in range(pos, min(pos + 8, n - 3)):
        if buf[q] == 76 and buf[q + 1] == 79 and buf[q + 2] == 66 and buf[q + 3] == 74:
            return q
    return -1


@numba.njit(cache=True)
def _walk(buf, start, k0, time_s, bus, frame_id, is_ext, is_fd, length, data, is_tx, brs, esi, error_time, error_bus, e0):
    """One pass over the objects of one container's content from byte ``start``, rows from ``k0``.

    Error objects (CAN_ERROR 2, CAN_ERROR_EXT 73, CAN_FD_ERROR_64 104) are recorded from row ``e0``
    of ``error_time``/``error_bus``.  Returns (next row, objects, remote, error frames, other
    objects, has_fd, status, offset):
    status 0 ok, 1 missing signature at offset, 2 object cut off at offset (it continues in the
    next container), 3 bad header at offset, 4 a CAN FD object met with 8-byte rows (the caller
    retries with 64).
    """
    fill = True
    n = buf.size
    pos = start
    k = k0
    objects = 0
    remote = 0
    error_frames = 0
    other = 0
    has_fd = False
    width = data.shape[1]
    while True:
        if pos >= n:
            break
        q = _find_lobj(buf, pos, n)
        if q < 0:
            # Only zero padding may follow the last object, or the start of one cut by the container's end.
            for r in range(pos, n):
                if buf[r] != 0:
                    if n - pos < 16:
                        return k, objects, remote, error_frames, other, has_fd, 2, pos
                    return k, objects, remote, error_frames, other, has_fd, 1, pos
            break
        pos = q
        if pos + 16 > n:
            return k, objects, remote, error_frames, other, has_fd, 2, pos
        header_size = _u16(buf, pos + 4)
        header_version = _u16(buf, pos + 6)
        obj_size = _u32(buf, pos + 8)
        obj_type = _u32(buf, pos + 12)
        if obj_size < 16:
            return k, objects, remote, error_frames, other, has_fd, 3, pos
        if pos + obj_size > n:
            return k, objects, remote, error_frames, other, has_fd, 2, pos
        nxt = pos + obj_size
        if obj_type != 115:  # restore-point objects are not in the header's object count
            objects += 1
        if header_version == 1:
            body = pos + 32
        elif header_version == 2:
            body = pos + 40
        else:
            other += 1
            pos = nxt
            continue
        if obj_type == 1 or obj_type == 86 or obj_type == 100 or obj_type == 101:
            stamp_flags = _u32(buf, pos + 16)
            stamp = _u64(buf, pos + 24)
            scale = 1e-5 if stamp_flags == 1 else 1e-9
            # Smallest body of each object type: CAN_MESSAGE(2) 16, CAN_FD_MESSAGE 84, CAN_FD_MESSAGE_64 40.
            fd_object = obj_type >= 100
            if body + (16 if not fd_object else 84 if obj_type == 100 else 40) > nxt:
                return k, objects, remote, error_frames, other, has_fd, 3, pos
            if (_u32(buf, body + 12) & 0x10) if obj_type == 101 else (buf[body + 2] & 0x80):
                remote += 1
                pos = nxt
                continue
            if fd_object:
                has_fd = True
                if width < 64:
                    return k, objects, remote, error_frames, other, has_fd, 4, pos
            if fill:
                if obj_type == 1 or obj_type == 86:
                    nbytes = min(np.int64(buf[body + 3]), 8)
                    ident = _u32(buf, body + 4)
                    for j in range(nbytes):  # type: ignore[call-overload]
                        data[k, j] = buf[body + 8 + j]
                    channel = _u16(buf, body)
                    fd_frame = False
                    tx = (buf[body + 2] & 0x1) != 0
                    switch = False
                    passive = False
                elif obj_type == 100:
                    nbytes = min(np.int64(buf[body + 14]), 64, width)
                    ident = _u32(buf, body + 4)
                    for j in range(nbytes):
                        data[k, j] = buf[body + 20 + j]
                    channel = _u16(buf, body)
                    fd_flags = buf[body + 13]
                    fd_frame = (fd_flags & 1) != 0
                    tx = (buf[body + 2] & 0x1) != 0
                    switch = (fd_flags & 0x2) != 0
                    passive = (fd_flags & 0x4) != 0
                else:
                    flags = _u32(buf, body + 12)
                    valid = min(np.int64(buf[body + 2]), 64, width)
                    ext_offset = np.int64(buf[body + 35])
                    # Issue 1905: valid bytes may exceed the data stored; pad with zeros as CANoe does.
                    available = (ext_offset if ext_offset else obj_size) - header_size - 40
                    stored = max(min(valid, available), 0)
                    for j in range(stored):
                        data[k, j] = buf[body + 40 + j]
                    nbytes = valid
                    ident = _u32(buf, body + 4)
                    channel = np.int64(buf[body])
                    fd_frame = (flags & 0x1000) != 0
                    tx = buf[body + 34] != 0
                    switch = (flags & 0x2000) != 0
                    passive = (flags & 0x4000) != 0
                is_tx[k] = tx
                brs[k] = switch
                esi[k] = passive
                time_s[k] = stamp * scale
                bus[k] = channel
                frame_id[k] = ident & 0x1FFFFFFF
                is_ext[k] = (ident & 0x80000000) != 0
                is_fd[k] = fd_frame
                length[k] = nbytes
            k += 1
        elif obj_type == 2 or obj_type == 73 or obj_type == 104:
            if body + 2 > nxt:
                return k, objects, remote, error_frames, other, has_fd, 3, pos
            stamp_flags = _u32(buf, pos + 16)
            stamp = _u64(buf, pos + 24)
            error_time[e0 + error_frames] = stamp * (1e-5 if stamp_flags == 1 else 1e-9)
            error_bus[e0 + error_frames] = np.int64(buf[body]) if obj_type == 104 else _u16(buf, body)
            error_frames += 1
        else:
            other += 1
        pos = nxt
    return k, objects, remote, error_frames, other, has_fd, 0, pos


def walk_containers(pieces: list[bytes | bytearray], arrays: tuple[np.ndarray, ...]):
    """Walk every container's content in turn; an object split across containers is joined alone.

    Returns (frames, objects, remote, error frames, other objects, status, (container, offset)).
    Avoids concatenating the whole decompressed stream (one copy of ~48 bytes per frame).
    """
    k = objects = remote = error_frames = other = 0
    carry: bytes | bytearray = b""
    for index, piece in enumerate(pieces):
        start = 0
        if carry:
            head = carry.lstrip(b"\x00")  # padding before the split object
            if len(head) < 16:
                head = head + piece[: 16 - len(head)]
            if len(head) < 16:
                carry += piece
                continue
            needed = int.from_bytes(head[8:12], "little")
            body = carry.lstrip(b"\x00")
            if needed > len(body) + len(piece):
                carry += piece
                continue
            start = max(needed - len(body), 0)
            joined = np.frombuffer(body + piece[:start], np.uint8)
            k, n_obj, n_rem, n_err, n_oth, _, status, offset = _walk(joined, 0, k, *arrays, error_frames)  # type: ignore[call-arg]
            objects, remote, error_frames, other = objects + n_obj, remote + n_rem, error_frames + n_err, other + n_oth
            if status:
                return k, objects, remote, error_frames, other, status, (index, 0)
            carry = b""
        k, n_obj, n_rem, n_err, n_oth, _, status, offset = _walk(  # type: ignore[call-arg]
            np.frombuffer(piece, np.uint8), start, k, *arrays, error_frames
        )
        objects, remote, error_frames, other = objects + n_obj, remote + n_rem, error_frames + n_err, other + n_oth
        if status == 2:
            carry = piece[offset:]
        elif status:
            return k, objects, remote, error_frames, other, status, (index, offset)
    if carry.strip(b"\x00"):
        return k, objects, remote, error_frames, other, 2, (len(pieces) - 1, len(pieces[-1]) - len(carry))
    return k, objects, remote, error_frames, other, 0, None


