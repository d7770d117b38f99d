"""What a radio hears in a lockstep cycle, and who is handed what (shell; no zenoh).

Every radio (the zenoh radio of one station, the fleet host's road subscription, the in-process
air) keeps what it hears in a ``Reception``: the one implementation of a lockstep cycle's
``wait_for`` and ``take``. An ivc key is parsed once, when the sample is buffered.

``route`` is the one delivery rule, applied before the core's exact range rule in every run
mode: each packet of the cycle is decoded once and the same immutable view goes to every
receiver within ``reach_m`` of the sender position in the packet; a receiver is not handed the
packet of its own station; a receiver without a position yet gets every packet (its core counts
it, no event); a packet that does not decode goes as bytes to every receiver (its core counts and
logs the rejection; given the receivers' cells, only those whose cells hold its key: a lockstep
host passes the cells each station had subscribed before the step, for a fleet's road radio and
a station's own radio alike). A radio that delivers a superset of the packets in range gives the same
event log, because the core counts out-of-range packets silently; ``reach_m`` is the largest
radio range plus ``PREFILTER_MARGIN_M``.
"""

from __future__ import annotations

import threading
import time
from bisect import bisect_left, bisect_right
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from obu.wire.keyspace import IvcKeyMemo, ProtocolError
from obu.wire.packet import PacketError, decode_packet_view

# sender station, the ivc cell it was sent from (None in process: no key), payload
Heard = tuple[int, int | None, bytes]

PREFILTER_MARGIN_M = 50.0  # well above the CAN position quantum; the core applies the exact rule
# In lockstep no packet of a later cycle can be heard before a close (see CycleBuffer); one that
# claims to be is kept for at most this far ahead, and at most this many of them, or dropped and
# counted (``early``): a sender's tag must not make a receiver keep its packets for ever.
MAX_AHEAD_MS = 10_000
MAX_KEPT_AHEAD = 4096
MAX_BUFFERED = 1 << 17  # packets waiting for a close (~500 a cycle at full equipment); more: ``overflow``


@dataclass(slots=True)
class CycleBuffer:
    """The ivc packets heard, released at a cycle close (pure).

    Packets of cycle k can only be published after every host acked the close of cycle k-1,
    so everything buffered when the close of k is processed belongs to cycle k.
    """

    # sender, arrival number, cycle (ms; None if the sample carried no cycle tag), cell, payload
    packets: list[tuple[int, int, int | None, int | None, bytes]] = field(default_factory=list)
    bad_keys: int = 0
    late: int = 0  # packets of an earlier cycle that arrived after its close: dropped
    early: int = 0  # packets tagged beyond MAX_AHEAD_MS (or beyond MAX_KEPT_AHEAD of them): dropped
    overflow: int = 0  # packets heard while MAX_BUFFERED waited: dropped
    keys: IvcKeyMemo = field(default_factory=IvcKeyMemo)
    _n: int = 0
    _now_ms: int = 0  # the memo's clock: the receiver's own time (``advance``), never a sender's tag

    def add(self, key: str, payload: bytes, cycle_ms: int | None = None) -> bool:
        """Buffer one received sample (its key parsed here, once); a malformed key is counted
        and dropped."""
        try:
            k = self.keys.parse(key, self._now_ms)
        except ProtocolError:
            self.bad_keys += 1
            return False
        self.add_from(k.station, payload, cycle_ms, k.cell)
        return True

    def add_from(self, sender: int, payload: bytes, cycle_ms: int | None, cell: int | None = None) -> None:
        """Buffer a packet whose sender is known (in process: no key, no cell)."""
        if len(self.packets) >= MAX_BUFFERED:
            self.overflow += 1
            return
        self._n += 1
        self.packets.append((sender, self._n, cycle_ms, cell, bytes(payload)))

    def advance(self, now_ms: int) -> None:
        """The receiver's clock for the key memo: a lockstep close taken, a free-running publish."""
        if now_ms > self._now_ms:
            self._now_ms = now_ms

    def senders(self, cycle_ms: int | None = None) -> set[int]:
        return {p[0] for p in self.packets if cycle_ms is None or p[2] is None or p[2] == cycle_ms}

    def missing(self, expected: set[int], cycle_ms: int | None = None) -> set[int]:
        return expected - self.senders(cycle_ms)

    def take(self, cycle_ms: int | None = None) -> list[Heard]:
        """The packets of cycle ``cycle_ms`` (and untagged ones) in ascending sender id (arrival
        order among equal ids). Packets of earlier cycles are dropped and counted in ``late``
        (delivering them a cycle late would make the log depend on timing); later ones stay, up
        to ``MAX_AHEAD_MS`` ahead and ``MAX_KEPT_AHEAD`` of them (more: dropped, ``early``)."""
        if cycle_ms is not None:
            self.advance(cycle_ms)
        out, keep = [], []
        for p in self.packets:
            if cycle_ms is None or p[2] is None or p[2] == cycle_ms:
                out.append(p)
            elif p[2] < cycle_ms:
                self.late += 1
            elif p[2] > cycle_ms + MAX_AHEAD_MS or len(keep) >= MAX_KEPT_AHEAD:
                self.early += 1
            else:
                keep.append(p)
        self.packets = keep
        out.sort(key=lambda p: (p[0], p[1]))
        return [(s, k, b) for s, _, _, k, b in out]


class Reception:
    """A ``CycleBuffer`` behind a lock: filled by another thread (``hear``, a zenoh callback) or
    pulled by the waiting one (``_pull``, overridden by a radio that reads a channel).

    ``wait_for`` blocks (with a timeout) until the packets of the given senders are in; ``take``
    releases a cycle's packets in ascending sender id.
    """

    # the wait re-checks after FIRST_PAUSE_S, doubling up to MAX_PAUSE_S (``hear`` wakes it at once)
    FIRST_PAUSE_S = 0.25
    MAX_PAUSE_S = 0.25

    def __init__(self) -> None:
        self._buffer = CycleBuffer()
        self._cond = threading.Condition()
        self.heard = 0  # samples buffered by ``hear`` (a good key)
        self._told = (0, 0)  # what ``counts_since_last`` has reported

    def _pull(self) -> None:
        """Move what arrived into the buffer (called with the lock held)."""

    def hear(self, key: str, payload: bytes, cycle_ms: int | None) -> bool:
        """Buffer one sample from another thread; False if its key is malformed."""
        with self._cond:
            ok = self._buffer.add(key, payload, cycle_ms)
            self.heard += ok
            self._cond.notify_all()
        return ok

    def hear_from(self, sender: int, payload: bytes, cycle_ms: int | None) -> None:
        with self._cond:
            self._buffer.add_from(sender, payload, cycle_ms)
            self._cond.notify_all()

    def wait_for(self, senders: set[int], timeout_s: float, abort: Callable[[], bool] | None = None,
                 cycle_ms: int | None = None) -> set[int]:
        """Block until packets (of cycle ``cycle_ms``) of all ``senders`` are buffered, at most
        ``timeout_s`` or until ``abort()``; return the senders still missing."""
        deadline = time.monotonic() + timeout_s
        pause_s = self.FIRST_PAUSE_S
        with self._cond:
            while True:
                self._pull()
                missing = self._buffer.missing(senders, cycle_ms)
                remaining = deadline - time.monotonic()
                if not missing or remaining <= 0 or (abort is not None and abort()):
                    return missing
                self._cond.wait(min(remaining, pause_s))
                pause_s = min(2 * pause_s, self.MAX_PAUSE_S)

    def advance(self, now_ms: int) -> None:
        with self._cond:
            self._buffer.advance(now_ms)

    def take(self, cycle_ms: int | None = None) -> list[Heard]:
        with self._cond:
            self._pull()
            return self._buffer.take(cycle_ms)

    @property
    def bad_keys(self) -> int:
        with self._cond:
            return self._buffer.bad_keys

    @property
    def late(self) -> int:
        with self._cond:
            return self._buffer.late

    def counts_since_last(self) -> tuple[int, int]:
        """(samples on malformed keys, packets dropped: late, early or overflow) since the last call."""
        with self._cond:
            b = self._buffer
            now = (b.bad_keys, b.late + b.early + b.overflow)
            since = (now[0] - self._told[0], now[1] - self._told[1])
            self._told = now
            return since


def route(heard: Iterable[Heard], receivers: Sequence[tuple[int, float | None]], reach_m: float,
          cells: Mapping[int, frozenset[int]] | None = None,
          decode: Callable[[bytes], Any] = decode_packet_view) -> dict[int, list[Any]]:
    """What each receiver ``(station, x_m or None)`` is handed of a cycle's packets, by the rule of
    the module docstring, in the order of ``heard`` (ascending sender id). ``cells``: the cells
    each receiver listens to, for a radio that hears the whole road (a fleet host's), so that a
    packet that does not decode reaches the receivers that would have heard it on their own.
    ``decode``: the receivers' wire format (``obu.wire.ivc.wire_of(config).decode``; jf1 by
    default); it raises PacketError for a packet that does not decode."""
    out: dict[int, list[Any]] = {sid: [] for sid, _ in receivers}
    placed = sorted((x, sid) for sid, x in receivers if x is not None)
    xs = [p[0] for p in placed]
    unplaced = [sid for sid, x in receivers if x is None]
    for sender, cell, payload in heard:
        try:
            view = decode(payload)
        except PacketError:
            for sid, items in out.items():
                if sid != sender and (cells is None or cell is None or cell in cells.get(sid, ())):
                    items.append(payload)
            continue
        lo = bisect_left(xs, view.sender_x_m - reach_m)
        hi = bisect_right(xs, view.sender_x_m + reach_m)
        for _x, sid in placed[lo:hi]:
            if sid != sender:
                out[sid].append(view)
        for sid in unplaced:
            if sid != sender:
                out[sid].append(view)
    return out
