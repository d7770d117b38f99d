"""The objects inside a ``.blf``'s containers, walked as python-can's reader walks them (pure but for
``next_container``'s reads), so that only whole, bounded objects reach that reader
(obu/io/blflog.py).

python-can's rule: an object begins where "LOBJ" is found within 8 bytes of the last object's end
(its padding), and ends its object size later; an object that ends beyond the container's bytes
continues in the next container; none found within 8 bytes is a parse error unless the bytes end
there.
"""

from __future__ import annotations

import io

from can.io.blf import (
    CAN_ERROR_EXT,
    CAN_FD_MESSAGE,
    CAN_FD_MESSAGE_64,
    CAN_MESSAGE,
    CAN_MESSAGE2,
    LOG_CONTAINER,
    OBJ_HEADER_BASE_STRUCT,
)

MAX_OBJECT_BYTES = 1 << 20  # objects python-can skips (text, markers, other buses): a few kB
# the objects python-can makes frames of are 48 to ~200 bytes: a larger size is a broken field,
# which would hide the frames after it inside the object
MAX_FRAME_OBJECT_BYTES = 1 << 10
FRAME_OBJECTS = frozenset((CAN_MESSAGE, CAN_MESSAGE2, CAN_ERROR_EXT, CAN_FD_MESSAGE, CAN_FD_MESSAGE_64))
_BASE = OBJ_HEADER_BASE_STRUCT.size
# the least size of an object by its header version: base header and v1 (16) or v2 (24) header
_LEAST_BY_VERSION = {1: _BASE + 16, 2: _BASE + 24}
_FIRST_SCAN_BYTES = 1 << 10
_SCAN_CHUNK_BYTES = 1 << 20


class ObjectWalk:
    """The object stream of a log's containers in order: ``whole(data)`` gives the whole objects of
    a container's bytes (with what the last one left), carrying an object that goes on into the
    next, and what was wrong in them; ``lost()`` after a bad block: what was carried is dropped,
    and the next container's bytes before its first plausible object are the end of an object
    begun in that block."""

    def __init__(self) -> None:
        self._tail = b""
        self._resuming = False

    def lost(self) -> None:
        self._tail, self._resuming = b"", True

    @property
    def pending(self) -> bool:
        """An object begun and not ended (at the log's end: the log is cut short in it)."""
        return b"LOBJ" in self._tail

    def whole(self, data: bytes) -> tuple[bytes, list[str]]:
        if self._resuming:
            k = first_object(data)
            if k is None:
                return b"", []  # all of it the end of a lost object (or no object): still resuming
            data, self._resuming = data[k:], False
        buf = self._tail + data if self._tail else data
        pos, end, wrong = 0, len(buf), []
        while True:
            k = buf.find(b"LOBJ", pos, pos + 8)
            if k < 0:
                if pos + 8 > end:
                    break  # padding at the bytes' end: the next container goes on
                return self._cut(buf, pos, wrong, f"no object where the next one must begin ({end - pos} "
                                 "bytes dropped)")
            if k + _BASE > end:
                break
            _sig, _hsize, version, size, kind = OBJ_HEADER_BASE_STRUCT.unpack_from(buf, k)
            if not _LEAST_BY_VERSION.get(version, _BASE) <= size <= _most(kind):
                return self._cut(buf, pos, wrong, f"an object of {size} bytes (header version {version})")
            if version not in _LEAST_BY_VERSION:
                wrong.append(f"an object of header version {version}, skipped")  # as python-can does
            if k + size > end:
                break  # continued in the next container
            pos = k + size
        self._tail = buf[pos:]
        return buf[:pos], wrong

    def _cut(self, buf: bytes, pos: int, wrong: list[str], why: str) -> tuple[bytes, list[str]]:
        self.lost()
        return buf[:pos], [*wrong, f"{why}: the rest of its container skipped"]


def _most(kind: int) -> int:
    return MAX_FRAME_OBJECT_BYTES if kind in FRAME_OBJECTS else MAX_OBJECT_BYTES


def first_object(data: bytes) -> int | None:
    """Where the first plausible object of ``data`` begins: "LOBJ", a known header version, a size
    within bounds, and the next object where python-can would look for it (or beyond the bytes)."""
    k = data.find(b"LOBJ")
    while 0 <= k <= len(data) - _BASE:
        _sig, _hsize, version, size, kind = OBJ_HEADER_BASE_STRUCT.unpack_from(data, k)
        nxt = k + size
        if (_LEAST_BY_VERSION.get(version, MAX_OBJECT_BYTES + 1) <= size <= _most(kind)
                and (nxt + 8 > len(data) or data.find(b"LOBJ", nxt, nxt + 8) >= 0)):
            return k
        k = data.find(b"LOBJ", k + 1)
    return None


def next_container(f: io.BufferedIOBase, start: int, file_bytes: int, least: int) -> tuple[int | None, int]:
    """The offset of the first log container at or after ``start`` (an object header "LOBJ" of
    type LOG_CONTAINER and a size of at least ``least``; None if there is none) and the bytes read
    to find it: 1 kB when it is near, more as the search goes on."""
    pos, chunk, read = start, _FIRST_SCAN_BYTES, 0
    while pos < file_bytes:
        f.seek(pos)
        data = f.read(chunk + _BASE - 1)
        read += len(data)
        k = data.find(b"LOBJ")
        while 0 <= k <= len(data) - _BASE:
            _sig, _hsize, _version, size, kind = OBJ_HEADER_BASE_STRUCT.unpack_from(data, k)
            if kind == LOG_CONTAINER and size >= least:
                return pos + k, read
            k = data.find(b"LOBJ", k + 1)
        pos += chunk  # the last bytes again: a header across the chunks' edge
        chunk = min(2 * chunk, _SCAN_CHUNK_BYTES)
    return None, read
