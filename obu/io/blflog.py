"""Vector's binary log (``.blf``) for ``obu replay`` (shell): the log's containers read and checked
here, their objects parsed into frames by python-can's BLFReader.

A ``.blf`` is a file header, then top-level objects: log containers (zlib-compressed or stored)
whose bytes, joined, are the stream of objects (frames and others), an object split between two
containers where one ends. python-can's reader trusts every size field, so that on outside bytes
it ends the replay at a broken block, inflates a zlib bomb whole, loops for ever on an object of
size 0 (python-can#1584), joins every later container to an object of a huge size and drops
frames of a log cut short without a word. So the containers are read here: each is checked
(a size within bounds, its own declared inflated size, a known compression method), its objects
are walked by python-can's own rule (the next "LOBJ" within 8 bytes of the last object's end) and
bounded, and only whole objects go on to python-can, in stored containers of this module's
making: the frames are python-can's reading of the same object bytes. A bad block is counted
(``on_bad``) and skipped; reading goes on at the next container (the first plausible object in it:
what it holds of an object begun in the bad block is dropped with it).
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
    NO_COMPRESSION,
    OBJ_HEADER_BASE_STRUCT,
    ZLIB_DEFLATE,
)

from obu.io.blfscan import ObjectWalk

log = logging.getLogger(__name__)

MAX_HEADER_BYTES = 1 << 16  # python-can writes 144; a larger size field is a broken file
MAX_CONTAINER_BYTES = 1 << 20  # a container's objects inflated (python-can and Vector's tools: 128 kB)
# deflate's worst case for that much (stored blocks: 5 bytes per 16 kB, and zlib's header and check)
MAX_CONTAINER_FILE_BYTES = MAX_CONTAINER_BYTES + (MAX_CONTAINER_BYTES >> 10) * 5 + 64
# bytes read and inflated in vain (bad blocks, the search for the next container) per byte of the
# file, beyond 64 MiB: then the rest is not read (crafted bytes cost time linear in their size)
WASTE_PER_FILE_BYTE = 8
CUT_SHORT = "the log is cut short"
# a compressed body is read in pieces from 1 kB, doubling to 1 MiB: a bad one fails early, cheaply
_FIRST_PIECE_BYTES, _MOST_PIECE_BYTES = 1 << 10, 1 << 20
# the search for the next container after a bad block: 1 kB first, doubling to 1 MiB
_FIRST_SCAN_BYTES, _SCAN_CHUNK_BYTES = 1 << 10, 1 << 20
_BASE = OBJ_HEADER_BASE_STRUCT.size
_CONTAINER_HEAD = _BASE + LOG_CONTAINER_STRUCT.size

OnBad = Callable[[str], None]


def read_blf(path: Path, on_bad: OnBad) -> Iterator[can.Message]:
    """The frames of ``path`` in file order; ``on_bad(why)`` for each block or object skipped and for
    an end cut short. A file whose header cannot be read is a ValueError."""
    with path.open("rb") as f:
        header = _file_header(f, path)
        blocks = _Containers(f, len(header), on_bad)
        try:
            reader = can.BLFReader(_Stream(header, blocks.objects()))
        except Exception as exc:  # python-can's reader on outside bytes
            raise ValueError(f"{path}: not a readable CAN log ({type(exc).__name__}: {exc})") from None
        try:
            yield from reader
        except Exception as exc:  # objects that passed the walk but not python-can's parser
            on_bad(f"python-can's reader stopped ({type(exc).__name__}: {exc}); no frame after it is read")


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


class _Containers:
    """The top-level objects of a log from ``start`` on, checked (``objects``: the whole objects
    of its containers, in order)."""

    def __init__(self, f: io.BufferedIOBase, start: int, on_bad: OnBad) -> None:
        self._f, self._start, self._on_bad = f, start, on_bad
        self._file_bytes = os.fstat(f.fileno()).st_size
        self._waste_left = WASTE_PER_FILE_BYTE * self._file_bytes + (64 << 20)
        self._work = 0  # bytes read and inflated
        self._walk = ObjectWalk()

    def _read(self, pos: int, n: int) -> bytes:
        self._f.seek(pos)
        data = self._f.read(max(0, min(n, self._file_bytes - pos)))  # a size field may ask for GBs
        self._work += len(data)
        return data

    def objects(self) -> Iterator[bytes]:
        pos: int | None = self._start
        while pos is not None and pos < self._file_bytes:
            if self._waste_left < 0:
                self._on_bad("so much of the log is damaged that the rest is not read")
                return
            head = self._read(pos, _BASE)
            if len(head) < _BASE:
                self._on_bad(CUT_SHORT)
                return
            sig, _hsize, _hver, size, kind = OBJ_HEADER_BASE_STRUCT.unpack(head)
            if sig != b"LOBJ" or not _CONTAINER_HEAD <= size <= _CONTAINER_HEAD + MAX_CONTAINER_FILE_BYTES:
                pos = self._skip_bad(pos, f"no object header at byte {pos}" if sig != b"LOBJ"
                                     else f"an object of {size} bytes at byte {pos}")
                continue
            if kind != LOG_CONTAINER:  # python-can skips it, but no writer puts one here: a broken field
                pos = self._skip_bad(pos, f"an object of type {kind} at byte {pos}, not a container")
                continue
            work = self._work
            data, why = self._container(pos, size)
            objects, problems = self._walk.take(data) if data else (b"", [])
            if why is not None or problems:
                self._waste_left -= self._work - work
            if objects:
                yield objects
            if why is None:  # (in a bad block, what its objects had wrong is that block's one count)
                for problem in problems:
                    self._on_bad(problem)
                pos = pos + size + size % 4  # python-can's padding of a top-level object
            elif why == CUT_SHORT:
                self._walk.lost()
                self._on_bad(why)
                return
            else:
                pos = self._skip_bad(pos, why)
        if self._walk.pending:
            self._on_bad(f"{CUT_SHORT} in an object")

    def _skip_bad(self, pos: int, why: str) -> int | None:
        """Count a bad block at ``pos``; where the next container after it begins (None: none)."""
        self._walk.lost()
        work = self._work
        at = self._next_container(pos + 1)
        self._waste_left -= self._work - work
        self._on_bad(f"{why}: skipped" + ("" if at is not None else "; no container after it"))
        return at

    def _next_container(self, start: int) -> int | None:
        """The offset of the first log container at or after ``start`` (an object header "LOBJ" of
        type LOG_CONTAINER, large enough for a container's headers), or None. It reads 1 kB when
        the container is near, twice as much at each step of the search on."""
        pos, chunk = start, _FIRST_SCAN_BYTES
        while pos < self._file_bytes:
            data = self._read(pos, chunk + _BASE - 1)
            k = data.find(b"LOBJ")
            while 0 <= k <= len(data) - _BASE:
                _sig, _hsize, _version, size, kind = OBJ_HEADER_BASE_STRUCT.unpack_from(data, k)
                if kind == LOG_CONTAINER and size >= _CONTAINER_HEAD:
                    return pos + k
                k = data.find(b"LOBJ", k + 1)
            pos += chunk  # the last bytes again: a header across the chunks' edge
            chunk = min(2 * chunk, _SCAN_CHUNK_BYTES)
        return None

    def _container(self, pos: int, size: int) -> tuple[bytes, str | None]:
        """The inflated bytes of the container at ``pos`` (what there is of them) and why it is a
        bad block (None: it is not; CUT_SHORT: the file ends in it). Its fields are checked before
        its body is read, and a compressed body is read and inflated piece by piece, so that a bad
        one costs what is read of it until it fails."""
        head = self._read(pos + _BASE, LOG_CONTAINER_STRUCT.size)
        if len(head) < LOG_CONTAINER_STRUCT.size:
            return b"", CUT_SHORT
        method, declared = LOG_CONTAINER_STRUCT.unpack(head)
        body_bytes = size - _CONTAINER_HEAD
        if method == NO_COMPRESSION:
            if declared != body_bytes:
                return b"", f"a stored container at byte {pos} of {body_bytes} bytes that declares {declared}"
            out = self._read(pos + _CONTAINER_HEAD, body_bytes)
            return out, None if len(out) == body_bytes else CUT_SHORT
        if method != ZLIB_DEFLATE:
            return b"", f"a container of compression method {method} at byte {pos}"
        if declared > MAX_CONTAINER_BYTES:
            return b"", f"a container at byte {pos} that declares {declared} bytes inflated"
        return self._inflate(pos, body_bytes, declared)

    def _inflate(self, pos: int, body_bytes: int, declared: int) -> tuple[bytes, str | None]:
        z, pieces, got = zlib.decompressobj(), [], 0
        at, left, step = pos + _CONTAINER_HEAD, body_bytes, _FIRST_PIECE_BYTES
        while left > 0 and not z.eof:
            chunk = self._read(at, min(left, step))
            if not chunk:
                return b"".join(pieces), CUT_SHORT
            at, left, step = at + len(chunk), left - len(chunk), min(2 * step, _MOST_PIECE_BYTES)
            try:
                piece = z.decompress(chunk, declared - got + 1)  # more than it declares: a bad block
            except zlib.error as exc:
                return b"", f"a container at byte {pos} that does not inflate ({exc})"
            pieces.append(piece)
            got += len(piece)
            self._work += len(piece)
            if got > declared:
                return b"", f"a container at byte {pos} that inflates beyond the {declared} bytes it declares"
        out = b"".join(pieces)
        if not z.eof or left > 0 or z.unused_data or got != declared:
            return out, (f"a container at byte {pos} whose body is not one zlib stream of the {declared} "
                         "bytes it declares")
        return out, None


class _Stream:
    """The file python-can's reader reads: the log's header, then each piece of whole objects in a
    stored container of its own (python-can reads a container's objects as they come)."""

    def __init__(self, header: bytes, pieces: Iterator[bytes]) -> None:
        self._buffer, self._pieces = header, pieces

    def read(self, n: int = -1) -> bytes:
        while (n < 0 or len(self._buffer) < n) and self._fill():
            pass
        n = len(self._buffer) if n < 0 else n
        out, self._buffer = self._buffer[:n], self._buffer[n:]
        return out

    def _fill(self) -> bool:
        piece = next(self._pieces, None)
        if piece is None:
            return False
        size = _CONTAINER_HEAD + len(piece)
        self._buffer += b"".join((OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", _BASE, 1, size, LOG_CONTAINER),
                                  LOG_CONTAINER_STRUCT.pack(NO_COMPRESSION, len(piece)), piece,
                                  bytes(size % 4)))
        return True

    def close(self) -> None:
        """(python-can's reader closes its file at the end; ``read_blf``'s ``with`` closes the log.)"""
