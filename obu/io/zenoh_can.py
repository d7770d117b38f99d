"""CAN frames over zenoh: a python-can interface (shell) for a vehicle bus between machines.

A ``udp_multicast`` bus (hop_limit 0) stays on its machine; a fleet node on another machine gets
its vehicles' frames this way instead. ``can.Bus(interface="zenoh", channel=KEY, session=...)``
(registered as the ``can.interface`` entry point ``zenoh``) is one bus on zenoh key ``KEY``
(co-simulation: ``can/<run>/<vid>/in`` simbridge -> OBU, ``can/<run>/<vid>/out`` OBU ->
simbridge, ``can_key``). Every frame is one sample in python-can's own wire format (the
``udp_multicast`` interface's msgpack ``pack_message``), reliable and in order per sender.

- ``session``: a zenoh session to share (a fleet host has hundreds of buses on one session);
  without it the bus opens its own client session to ``endpoint`` (``obu.io.radio`` rules).
- ``receive=False``: send only (no subscriber).
- Like a CAN controller, a bus does not hear its own frames (``receive_own_messages=False``): each
  sample carries the sending bus's id in its attachment.
- ``_recv_internal`` never blocks the zenoh thread: frames go from the subscriber callback into a
  queue, and a socket pair makes the bus selectable (``fileno``), as the hosts' event loops need.
- ``mac_key`` (the key of the host the vehicle's OBU is on, obu/cosim/control_seal.py): every
  frame is authenticated, as SecOC does on a vehicle bus: the attachment is ``bus id (8) | seq (8) | tag
  (16)``, the tag keyed BLAKE2s-128 (RFC 7693's MAC mode; a third of HMAC-SHA256's cost, and this
  runs per frame) over id, seq, the bus's key expression, 0 and the frame's bytes, keyed with
  ``can_mac_key(mac_key)`` (HMAC-SHA256 of the label ``jamfront-can/v1``: a key of its own); the
  seq rises per sending bus. A frame without a right tag, or with a seq not above the last one of
  its sender, is counted (``bad_frames``) and dropped. Without a key the attachment is the bus
  id alone (any client of the router could then write on the bus).
- ``writer`` (with a key): the ``writer`` of the one bus that may send here, taken from it when
  this bus is made (``Assign.can_in_writer``): frames of any other bus, and the writer's frames
  up to that point, are dropped and counted. A new receiver (an OBU restarted on a joined host)
  would otherwise take every earlier frame of the vehicle played to it again, in order.
  ``take_only(writer)`` binds a bus already open the same way (simbridge binds a vehicle's output
  bus to its OBU's, named in ``Ready.can_out_writer``); ``take_none`` refuses every frame until then.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import hmac
import logging
import os
import select
import socket
import time
from typing import Any

import can
import zenoh
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from obu.cosim.control_seal import TAG_BYTES, check_key
from obu.io.logpace import worth_logging
from obu.wire.keyspace import ProtocolError, _check_chunk

log = logging.getLogger(__name__)

CAN_PREFIX = "can"
NOBODY = b"\xff" * 9  # as ``_only``: no sending bus has this id (they are 8 bytes)
DIRECTIONS = ("in", "out")
# frames a bus holds unread (a udp_multicast bus's 4 MiB socket buffer holds about as many): a
# reader that stops does not make its bus take all memory
MAX_QUEUED_FRAMES = 4096


def can_key(run: str, vid: int, direction: str) -> str:
    """``can/<run>/<vid>/in|out``: the zenoh key of one vehicle's input or output bus."""
    if direction not in DIRECTIONS:
        raise ProtocolError(f"CAN direction {direction!r}: use in or out")
    if isinstance(vid, bool) or not isinstance(vid, int) or vid < 0:
        raise ProtocolError(f"vehicle id {vid!r} is not an integer >= 0")
    return f"{CAN_PREFIX}/{_check_chunk('run', run)}/{vid}/{direction}"


def can_mac_key(key: bytes) -> bytes:
    """The frames' own MAC key, derived from the key of the vehicle's host (module docstring)."""
    return hmac.digest(check_key(key), b"jamfront-can/v1", hashlib.sha256)


def check_can_channel(channel: str) -> str:
    """A bus channel is a plain zenoh key (no wildcard) under ``can/``."""
    parts = str(channel or "").split("/")
    if len(parts) < 2 or parts[0] != CAN_PREFIX:
        raise ProtocolError(f"zenoh CAN channel {channel!r} is not a key under {CAN_PREFIX}/")
    for p in parts[1:]:
        _check_chunk("channel part", p)
    return str(channel)


class ZenohCanBus(can.BusABC):
    """One CAN bus on one zenoh key (see the module docstring)."""

    def __init__(self, channel: Any, can_filters: Any = None, *, session: zenoh.Session | None = None,
                 endpoint: str | None = None, receive: bool = True, receive_own_messages: bool = False,
                 mac_key: bytes = b"", writer: bytes = b"", **kwargs: Any) -> None:
        try:
            key = check_can_channel(channel)
        except ProtocolError as exc:
            raise can.CanInterfaceNotImplementedError(str(exc)) from exc
        self._own_session = session is None
        if session is None:
            from obu.io.radio import RadioError, check_endpoint, open_client

            try:
                session = open_client(check_endpoint(endpoint or ""))
            except RadioError as exc:
                raise can.CanInitializationError(f"zenoh CAN bus {key}: {exc}") from exc
        self._session = session
        self._key = key
        self._id = os.urandom(8)  # this bus's own frames carry it: not heard back
        self._receive_own = receive_own_messages
        self._queue: collections.deque[can.Message] = collections.deque()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.bad_frames = 0  # samples that are not python-can frames, or not authenticated (dropped)
        self.overflow = 0  # frames that came while MAX_QUEUED_FRAMES waited unread (dropped)
        self._bad_taken = self._overflow_taken = 0
        self._mac = can_mac_key(mac_key) if mac_key else b""
        self._key_z = key.encode() + b"\0"
        self._seq = 0
        self._last_seq: dict[bytes, int] = {}  # sending bus id -> the last seq taken
        self._only = b""  # with ``writer``: the one sending bus id taken
        if writer and self._mac and not self.take_only(writer):
            raise can.CanInitializationError(f"zenoh CAN bus {key}: a writer is 16 bytes, got {writer!r}")
        self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                              reliability=zenoh.Reliability.RELIABLE)
        self._sub = session.declare_subscriber(key, self._on_sample) if receive else None
        self.channel_info = f"zenoh {key}"
        super().__init__(channel=key, can_filters=can_filters, **kwargs)

    # zenoh thread: unpack, queue, wake the reader
    def _on_sample(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        att_bytes = att.to_bytes() if att is not None else b""
        if not self._receive_own and att_bytes[:8] == self._id:
            return
        data = sample.payload.to_bytes()
        try:
            if self._mac:
                self._check(att_bytes, data)
            msg = unpack_message(data, check=True)
        except Exception as exc:  # not python-can's wire format, or not ours: counted, never a crash
            self.bad_frames += 1
            if worth_logging(self.bad_frames):
                log.warning("%s: dropped a sample (%d so far): %s", self.channel_info, self.bad_frames, exc)
            return
        msg.channel = self._key
        msg.is_rx = True
        if len(self._queue) >= MAX_QUEUED_FRAMES:  # as a full socket buffer drops what comes
            self.overflow += 1
            if worth_logging(self.overflow):
                log.warning("%s: %d frames wait unread, dropped one (%d so far)", self.channel_info,
                            MAX_QUEUED_FRAMES, self.overflow)
            return
        self._queue.append(msg)
        with contextlib.suppress(BlockingIOError):
            self._wake_w.send(b"\0")

    def _tag(self, head: bytes, data: bytes) -> bytes:
        return hashlib.blake2s(head + self._key_z + data, key=self._mac, digest_size=TAG_BYTES).digest()

    def _check(self, att: bytes, data: bytes) -> None:
        if len(att) != 16 + TAG_BYTES or not hmac.compare_digest(att[16:], self._tag(att[:16], data)):
            raise ValueError("a frame without a valid tag (forged, altered, or another key)")
        sender, seq = att[:8], int.from_bytes(att[8:16], "big")
        if self._only and sender != self._only:
            raise ValueError("a frame of another bus than this one's writer")
        if seq <= self._last_seq.get(sender, 0):
            raise ValueError(f"a frame played again (seq {seq})")
        self._last_seq[sender] = seq

    def take_only(self, writer: bytes) -> bool:
        """From now on take only the frames ``writer`` (``ZenohCanBus.writer`` of the sending bus)
        sends after it was read; False (and nothing changed) for a writer of another size."""
        if not isinstance(writer, bytes) or len(writer) != 16:
            return False
        sender, seq = writer[:8], int.from_bytes(writer[8:], "big")
        # (never below what was taken: a frame taken before cannot be played again; the floor
        # first, then the sender, as the zenoh thread reads them)
        self._last_seq = {sender: max(seq, self._last_seq.get(sender, 0))}
        self._only = sender
        return True

    def take_none(self) -> None:
        """Take no frame until ``take_only`` names the next writer (a new OBU on a reused bus)."""
        self._only = NOBODY

    def take_bad_frames(self) -> dict[str, int]:
        """The samples dropped since the last call, by reason (``unauthenticated``: not python-can's
        frames or not this bus's writer's; ``overflow``: the queue was full); a host counts them with
        its CAN input's."""
        bad, over = self.bad_frames, self.overflow
        out = {"unauthenticated": bad - self._bad_taken, "overflow": over - self._overflow_taken}
        self._bad_taken, self._overflow_taken = bad, over
        return {reason: n for reason, n in out.items() if n}

    @property
    def writer(self) -> bytes:
        """This bus as a writer: its id and its last seq (a receiver made with it takes only the
        frames this bus sends from now on)."""
        return self._id + self._seq.to_bytes(8, "big")

    def _attachment(self, data: bytes) -> bytes:
        if not self._mac:
            return self._id
        self._seq += 1
        head = self._id + self._seq.to_bytes(8, "big")
        return head + self._tag(head, data)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        data = pack_message(msg)
        try:
            self._pub.put(data, attachment=self._attachment(data))
        except zenoh.ZError as exc:
            raise can.CanOperationError(f"{self.channel_info}: send failed: {exc}") from exc

    def _take(self) -> can.Message | None:
        q = self._queue
        try:
            msg = q.popleft()
        except IndexError:
            return None
        if not q:
            # the socket is readable exactly while frames wait: clear it, then re-arm if a frame
            # came in between
            with contextlib.suppress(BlockingIOError, OSError):
                while self._wake_r.recv(4096):
                    pass
            if q:
                with contextlib.suppress(BlockingIOError):
                    self._wake_w.send(b"\0")
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self._take()
        if msg is not None or timeout == 0:
            return msg, False
        deadline = None if timeout is None else time.monotonic() + timeout
        while msg is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None, False
            select.select([self._wake_r], [], [], left)
            msg = self._take()
        return msg, False

    def fileno(self) -> int:
        return self._wake_r.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        for ent in (self._sub, self._pub):
            if ent is not None:
                with contextlib.suppress(Exception):
                    ent.undeclare()
        if self._own_session:
            with contextlib.suppress(Exception):
                self._session.close()
        self._wake_r.close()
        self._wake_w.close()

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return []  # keys are given by the co-simulation, nothing to scan
