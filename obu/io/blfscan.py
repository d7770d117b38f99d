"""The objects inside a ``.blf``'s containers, walked as python-can's reader walks them (pure), so
that only whole, bounded objects reach that reader (obu/io/blflog.py).

python-can's rule: an object begins where "LOBJ" is found within 8 bytes of the last object's end
(its padding), and ends its object size later; an object that ends beyond the container's bytes
continues in the next container; none found within 8 bytes is a parse error unless the bytes end
there.
"""

from __future__ import annotations

from can.io.blf import (
    CAN_ERROR_EXT,
    CAN_ERROR_EXT_STRUCT,
    CAN_FD_MESSAGE,
    CAN_FD_MESSAGE_64,
    CAN_FD_MSG_64_STRUCT,
    CAN_FD_MSG_STRUCT,
    CAN_MESSAGE,
    CAN_MESSAGE2,
    CAN_MSG_STRUCT,
    OBJ_HEADER_BASE_STRUCT,
    OBJ_HEADER_V1_STRUCT,
    OBJ_HEADER_V2_STRUCT,
)

MAX_OBJECT_BYTES = 1 << 20  # objects python-can skips (text, markers, other buses): a few kB
_BASE = OBJ_HEADER_BASE_STRUCT.size
# an object's headers by header version (python-can skips an object of another version)
_HEADERS_BY_VERSION = {1: _BASE + OBJ_HEADER_V1_STRUCT.size, 2: _BASE + OBJ_HEADER_V2_STRUCT.size}
# the bytes after the headers of the objects python-can makes frames of: its struct (the least, or
# it would read the next object's bytes as the frame's) to a few bytes more (Vector's CAN_MESSAGE2
# adds 8; CAN FD 64 carries its data and extended data after the struct): a size outside is a
# broken field, and a larger one would hide the frames after it inside the object
_FRAME_BODY_BYTES = {
    CAN_MESSAGE: (CAN_MSG_STRUCT.size, CAN_MSG_STRUCT.size + 8),
    CAN_MESSAGE2: (CAN_MSG_STRUCT.size, CAN_MSG_STRUCT.size + 8),
    CAN_ERROR_EXT: (CAN_ERROR_EXT_STRUCT.size, CAN_ERROR_EXT_STRUCT.size + 8),
    CAN_FD_MESSAGE: (CAN_FD_MSG_STRUCT.size, CAN_FD_MSG_STRUCT.size + 8),
    CAN_FD_MESSAGE_64: (CAN_FD_MSG_64_STRUCT.size, CAN_FD_MSG_64_STRUCT.size + 64 + 64),
}


def size_ok(kind: int, version: int, size: int) -> bool:
    """Whether an object of type ``kind``, header version ``version`` and ``size`` bytes can be
    one: at least its base header (python-can steps on by the size: 0 would be the same object
    again), its version's headers if python-can reads them, and a frame's body bounds."""
    headers = _HEADERS_BY_VERSION.get(version)
    if headers is None:
        return _BASE <= size <= MAX_OBJECT_BYTES  # python-can skips it unread
    least, most = _FRAME_BODY_BYTES.get(kind, (0, MAX_OBJECT_BYTES - headers))
    return headers + least <= size <= headers + most


class ObjectWalk:
    """The object stream of a log's containers in order. ``take(data)`` gives the whole objects of a
    container's bytes (after what the last container left) and what was wrong in them, and carries
    an object that goes on into the next container; ``lost()`` after a bad block: what was carried
    is dropped, and the next container's bytes before its first plausible object are the end of an
    object begun in that block."""

    def __init__(self) -> None:
        self._tail: list[bytes] = []  # what the last containers left: padding, an object begun
        self._held = 0  # its bytes
        self._needed = 0  # the bytes that object needs from the tail's start (0: not known)
        self._resuming = False

    def lost(self) -> None:
        self._tail, self._held, self._needed, self._resuming = [], 0, 0, True

    @property
    def pending(self) -> bool:
        """An object begun and not ended, or its first bytes (at the log's end: cut short in it);
        an object's padding is zeros."""
        return any(part.strip(b"\0") for part in self._tail)

    def take(self, data: bytes) -> tuple[bytes, list[str]]:
        if self._resuming:
            k = first_object(data)
            if k is None:
                return b"", []  # all of it the end of a lost object (or no object): still resuming
            data, self._resuming = data[k:], False
        if self._needed and self._held + len(data) < self._needed:
            self._tail.append(data)  # a long object across many containers: joined once, when whole
            self._held += len(data)
            return b"", []
        buf = b"".join((*self._tail, data)) if self._tail else data
        self._needed = 0
        pos, end, problems = 0, len(buf), []
        while True:
            k = buf.find(b"LOBJ", pos, pos + 8)
            if k < 0:
                if pos + 8 > end:
                    break  # padding at the bytes' end: the next container goes on
                return self._cut(buf, pos, problems, f"no object where the next one must begin "
                                 f"({end - pos} bytes dropped)")
            if k + _BASE > end:
                break
            _sig, _hsize, version, size, kind = OBJ_HEADER_BASE_STRUCT.unpack_from(buf, k)
            if not size_ok(kind, version, size):
                return self._cut(buf, pos, problems, f"an object of type {kind} of {size} bytes")
            if version not in _HEADERS_BY_VERSION:
                problems.append(f"an object of header version {version}, skipped")  # as python-can does
            if k + size > end:
                self._needed = k + size - pos
                break  # continued in the next container
            pos = k + size
        rest = buf[pos:]
        self._tail, self._held = ([rest] if rest else []), len(rest)
        return buf[:pos], problems

    def _cut(self, buf: bytes, pos: int, problems: list[str], why: str) -> tuple[bytes, list[str]]:
        self.lost()
        return buf[:pos], [*problems, f"{why}: the rest of its container skipped"]


def first_object(data: bytes) -> int | None:
    """Where the first plausible object of ``data`` begins: "LOBJ", a header version python-can
    reads (stricter than the walk: this is a guess among any bytes), a size ``size_ok``, and the
    next object where python-can would look for it (or beyond the bytes)."""
    k = data.find(b"LOBJ")
    while 0 <= k <= len(data) - _BASE:
        _sig, _hsize, version, size, kind = OBJ_HEADER_BASE_STRUCT.unpack_from(data, k)
        nxt = k + size
        if (version in _HEADERS_BY_VERSION and size_ok(kind, version, size)
                and (nxt + 8 > len(data) or data.find(b"LOBJ", nxt, nxt + 8) >= 0)):
            return k
        k = data.find(b"LOBJ", k + 1)
    return None
