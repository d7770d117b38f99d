"""The message frames of denm broadcasts, decoded once per distinct block (pure).

A sender's broadcast repeats its message frames unchanged from cycle to cycle for as long as its
store does not change (up to 256 DENM frames, ~80 kB); a fleet host decodes each of ~100
broadcasts per cycle, and each frame of each of them cost a split, a SHA-256 for the summary
digest and a lookup of its decoding. ``BlockCache`` keeps, by the SHA-256 of the bytes after
the sender frame, what ``DenmWire.decode`` makes of them (the frames, their digest, the decoded
messages, terminations and the count of unsupported ones): the same bytes, the same result. Only
the framing of the header and the sender frame is read here; anything unusual (``split``
returns None) takes the strict path of ``obu.wire.broadcast.split_frames``, which says what is
wrong. The frames of the entries are interned, so that the blocks of many senders that carry the
same DENM hold one copy of its bytes.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

from obu.core.agecache import AgeCache
from obu.wire import broadcast as bc

BLOCK_RETAIN_MS = 5000  # a sender repeats its block every cycle (2 s in the paper)
BLOCK_ENTRIES = 4096
INTERN_LIMIT = 1 << 16  # distinct frames shared before the table starts again
_MIN_BYTES = bc.HEADER_BYTES + bc.LENGTH_BYTES


@dataclass(frozen=True, slots=True)
class Block:
    """What the message frames of a broadcast decode to."""

    frames: tuple[bytes, ...]  # every message frame, in order
    digest: bytes  # the summary digest over them (``obu.wire.broadcast.summary_of``)
    records: tuple[bytes, ...]  # the frames of the messages kept
    decoded: tuple[Any, ...]
    terminations: tuple[Any, ...]
    unsupported: int


class BlockCache:
    """``Block`` by the SHA-256 of a broadcast's bytes after its sender frame."""

    def __init__(self) -> None:
        self._d: AgeCache[bytes, Block] = AgeCache(BLOCK_RETAIN_MS, BLOCK_ENTRIES)
        self._intern: dict[bytes, bytes] = {}

    def __len__(self) -> int:
        return len(self._d)

    @staticmethod
    def split(data: Any) -> tuple[bytes, bytes, int] | None:
        """(sender frame, the bytes after it, the header's frame count) of a broadcast with
        message frames whose header and sender frame are well framed; else None."""
        if not isinstance(data, bytes) or not _MIN_BYTES <= len(data) <= bc.MAX_BROADCAST_BYTES:
            return None
        magic, version, n = bc._HEADER.unpack_from(data, 0)
        if magic != bc.MAGIC or version != bc.VERSION or not 2 <= n <= bc.MAX_FRAMES:
            return None
        (length,) = bc._LENGTH.unpack_from(data, bc.HEADER_BYTES)
        start = bc.HEADER_BYTES + bc.LENGTH_BYTES
        if not 1 <= length <= bc.MAX_FRAME_BYTES or start + length > len(data):
            return None
        return data[start:start + length], data[start + length:], n

    @staticmethod
    def key(rest: bytes) -> bytes:
        return hashlib.sha256(rest).digest()

    def get(self, key: bytes, n_messages: int, now_ms: int) -> Block | None:
        """The block of these bytes, if known and holding ``n_messages`` frames (a header that
        counts otherwise is refused by the strict path)."""
        hit = self._d.get(key, now_ms)
        return hit if hit is not None and len(hit.frames) == n_messages else None

    def put(self, key: bytes, block: Block, now_ms: int) -> None:
        self._d.put(key, block, now_ms)

    def intern(self, frame: bytes) -> bytes:
        if len(self._intern) >= INTERN_LIMIT:
            self._intern = {}
        return self._intern.setdefault(frame, frame)


__all__ = ["Block", "BlockCache"]
