"""Vector's binary log (``.blf``) for ``obu replay`` (shell): python-can's reader, kept going past a
bad block and kept from the two ways its reader fails on crafted bytes.

python-can's BLFReader reads top-level objects (log containers, zlib-compressed), each as its
header, its data and its padding, and parses a container's objects, an object split between two
containers carried over. On outside bytes it raises on a broken block and ends there; this reader
goes on at the next container instead, given the file's header again (its time base), and drops
what that container holds of an object begun in the bad block. It also refuses, as a bad block:
- a container that inflates beyond ``MAX_CONTAINER_BYTES`` (python-can inflates it whole: a
  zlib bomb of a few kB would take GBs of memory);
- an object smaller than its own header, where python-can's parser would loop on the same
  object for ever (python-can#1584: size 0).
"""

from __future__ import annotations

import io
import logging
import os
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

import can
from can.io.blf import (
    FILE_HEADER_STRUCT,
    LOG_CONTAINER,
    LOG_CONTAINER_STRUCT,
    OBJ_HEADER_BASE_STRUCT,
    ZLIB_DEFLATE,
    BLFParseError,
)

log = logging.getLogger(__name__)

MAX_HEADER_BYTES = 1 << 16  # python-can writes 144; a larger size field is a broken file
MAX_CONTAINER_BYTES = 1 << 24  # a container's objects inflated (python-can and Vector's tools: 128 kB)
_HEADER = OBJ_HEADER_BASE_STRUCT.size
_SCAN_CHUNK_BYTES = 1 << 20


def read_blf(path: Path, on_bad: Callable[[str], None]) -> Iterator[can.Message]:
    """The frames of ``path`` in file order; ``on_bad(why)`` for each block skipped and for an
    end cut short. A file whose header cannot be read is a ValueError."""
    with path.open("rb") as f:
        feed = _Feed(f, _file_header(f, path))
        try:
            reader: can.BLFReader = _Reader(feed)
        except Exception as exc:  # python-can's reader on outside bytes
            raise ValueError(f"{path}: not a readable CAN log ({type(exc).__name__}: {exc})") from None
        while True:
            try:
                yield from reader
                if feed.cut_short:  # python-can reads what there is of the last object
                    on_bad("the log is cut short in its last block")
                return
            except Exception as exc:  # python-can's reader on a block of outside bytes
                at = _next_container(f, feed.object_start + 1)
                on_bad(f"unreadable block at byte {feed.object_start} skipped ({type(exc).__name__}: {exc})"
                       + ("" if at is not None else "; no container after it"))
                if at is None:
                    return
                feed.restart(at)
                reader = _Reader(feed, resuming=True)


def _file_header(f: io.BufferedIOBase, path: Path) -> bytes:
    """The file header of a ``.blf`` (its own size field says how long), or ValueError."""
    head = f.read(FILE_HEADER_STRUCT.size)
    if len(head) < FILE_HEADER_STRUCT.size or head[:4] != b"LOGG":
        raise ValueError(f"{path}: not a readable CAN log (no BLF file header)")
    size = FILE_HEADER_STRUCT.unpack(head)[1]
    if not FILE_HEADER_STRUCT.size <= size <= MAX_HEADER_BYTES:
        raise ValueError(f"{path}: not a readable CAN log (a BLF header of {size} bytes)")
    f.seek(0)
    header = f.read(size)
    if len(header) < size:
        raise ValueError(f"{path}: not a readable CAN log (its header is cut short)")
    return header


def _next_container(f: io.BufferedIOBase, start: int) -> int | None:
    """The offset of the first log container at or after ``start`` (an object header "LOBJ" of
    type LOG_CONTAINER, large enough for its own header), or None."""
    pos, least = start, _HEADER + LOG_CONTAINER_STRUCT.size
    while True:
        f.seek(pos)
        data = f.read(_SCAN_CHUNK_BYTES + _HEADER - 1)
        k = data.find(b"LOBJ")
        while 0 <= k <= len(data) - _HEADER:
            _sig, _hsize, _hver, obj_size, obj_type = OBJ_HEADER_BASE_STRUCT.unpack_from(data, k)
            if obj_type == LOG_CONTAINER and obj_size >= least:
                return pos + k
            k = data.find(b"LOBJ", k + 1)
        if len(data) < _SCAN_CHUNK_BYTES + _HEADER - 1:
            return None
        pos += _SCAN_CHUNK_BYTES  # the last bytes again: a header across the chunks' edge


def _check_container(header: bytes, data: bytes) -> None:
    """Raise BLFParseError for a zlib log container that inflates beyond MAX_CONTAINER_BYTES."""
    if len(header) < _HEADER or len(data) < LOG_CONTAINER_STRUCT.size:
        return  # python-can fails on it by itself
    if OBJ_HEADER_BASE_STRUCT.unpack(header)[4] != LOG_CONTAINER:
        return
    method, _declared = LOG_CONTAINER_STRUCT.unpack_from(data)
    if method != ZLIB_DEFLATE:
        return  # stored as it is: no larger in memory than in the file
    try:
        size = len(zlib.decompressobj().decompress(memoryview(data)[LOG_CONTAINER_STRUCT.size:],
                                                   MAX_CONTAINER_BYTES + 1))
    except zlib.error:
        return  # python-can's own error for it
    if size > MAX_CONTAINER_BYTES:
        raise BLFParseError(f"a container that inflates beyond {MAX_CONTAINER_BYTES} bytes")


class _Feed:
    """A ``.blf`` as a file for python-can's reader: the file's header, then its bytes from the
    offset of the last ``restart`` on. python-can reads each top-level object in three reads (header,
    data, padding): ``object_start`` is where the last object began (where a failed block began), a
    container's data is checked (``_check_container``) before python-can inflates it, and
    ``cut_short`` tells that a read found fewer bytes than asked (other than none for a header: the end)."""

    def __init__(self, f: io.BufferedIOBase, header: bytes) -> None:
        self._file, self._header = f, header
        self._file_bytes = os.fstat(f.fileno()).st_size
        self.restart(len(header))

    def restart(self, offset: int) -> None:
        self._file.seek(offset)
        self._pending, self.object_start, self.cut_short = self._header, offset, False
        self._part, self._object_header = 0, b""

    def read(self, n: int = -1) -> bytes:
        if self._pending:
            n = len(self._pending) if n < 0 else n
            head, self._pending = self._pending[:n], self._pending[n:]
            return head
        at = self._file.tell()
        # a size field of a broken object may ask for GBs: no buffer larger than what is left
        data = self._file.read(min(n, max(0, self._file_bytes - at)) if n >= 0 else n)
        part, self._part = self._part, (self._part + 1) % 3
        if part == 0:
            self.object_start, self._object_header = at, data
            self.cut_short = self.cut_short or 0 < len(data) < n
        else:
            self.cut_short = self.cut_short or len(data) < n
            if part == 1:
                _check_container(self._object_header, data)
        return data

    def close(self) -> None:
        """(python-can's reader closes its file at the end; ``read_blf``'s ``with`` does.)"""


def _object_smaller_than_header(data: bytes) -> int | None:
    """python-can's walk over a container's objects (the next "LOBJ" within 8 bytes, then on by
    the object's size): the size of the first object smaller than its base header, or None."""
    pos, end = 0, len(data)
    while True:
        k = data.find(b"LOBJ", pos, pos + 8)
        if k < 0 or k + _HEADER > end:
            return None  # python-can: the container's end, or its own error
        obj_size = OBJ_HEADER_BASE_STRUCT.unpack_from(data, k)[3]
        if obj_size < _HEADER:
            return obj_size
        if k + obj_size > end:
            return None  # continued in the next container
        pos = k + obj_size


class _Reader(can.BLFReader):
    """python-can's BLF reader with the container check of this module; ``resuming``: it starts at
    a container after a bad block, whose first bytes before an object header are the end of an
    object begun in that block, dropped."""

    def __init__(self, feed: _Feed, resuming: bool = False) -> None:
        super().__init__(feed)
        self._resuming = resuming

    def _parse_container(self, data: bytes) -> Iterator[can.Message]:
        if self._resuming:
            k = data.find(b"LOBJ")
            if k < 0:
                return  # all of it the end of that object: the next container goes on
            self._resuming, data = False, data[k:]
        size = _object_smaller_than_header(self._tail + data)
        if size is not None:
            self._tail = b""
            raise BLFParseError(f"an object of {size} bytes, less than its header")
        yield from super()._parse_container(data)
