"""python-can's udp_multicast datagrams of the vehicle frames, made from one template per frame
layout (shell helper of ``simbridge.canbus``).

A udp_multicast datagram is python-can's ``pack_message`` of the frame: a msgpack map of every
``can.Message`` field. Per step only the timestamp (a float64) and the data bytes change, so a
template of the frame id and data length, made by ``pack_message`` itself, with those two slots
cut out, gives the same bytes without building a ``can.Message`` and a dict per frame. The
template checks itself against ``pack_message`` when it is made; a python-can whose datagrams do
not have that shape gives no template (``DatagramTemplate.of`` returns None) and the caller sends
through the bus as before.

The vehicles' input buses share one socket (``SharedInputSocket``): python-can's udp_multicast
``send`` is one ``sendto`` of that datagram to the bus's (group, port), which any socket of the
same kind can do, so a vehicle's input bus is a ``DestinationBus`` on the shared socket and
simbridge holds one socket per vehicle (its output bus) instead of two: 10,000 vehicles fit in
a process's 20,000 file descriptors.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
from can.interfaces.udp_multicast.utils import pack_message

from obu.io.canio import make_message, open_bus, stop_receiving

__all__ = ["DatagramTemplate", "DestinationBus", "SharedInputSocket", "StepFrames", "Templates",
           "datagram_socket", "send_datagrams"]

_FLOAT64 = b"\xcb"   # msgpack: float 64, big-endian
_BIN8 = b"\xc4"      # msgpack: bin 8 (length byte, then the bytes)
_pack_float64 = struct.Struct(">d").pack
_PROBE_T_S = 1234.5678125  # an exact binary fraction: its 8 bytes are found once in the template


class DatagramTemplate:
    """The datagram of frame ``arbitration_id`` with ``length`` data bytes (standard id, classic
    CAN), as ``pack_message(make_message(arbitration_id, data, t_s))`` gives it."""

    __slots__ = ("_head", "_middle", "_tail", "arbitration_id", "length")

    def __init__(self, arbitration_id: int, length: int, head: bytes, middle: bytes, tail: bytes) -> None:
        self.arbitration_id = arbitration_id
        self.length = length
        self._head, self._middle, self._tail = head, middle, tail

    @staticmethod
    def of(arbitration_id: int, length: int) -> DatagramTemplate | None:
        """The template, or None if python-can's datagram is not of the expected shape."""
        if not 0 <= length <= 8:
            return None
        probe = bytes(range(0xA1, 0xA1 + length))
        packed = pack_message(make_message(arbitration_id, probe, _PROBE_T_S))
        t_slot = _FLOAT64 + _pack_float64(_PROBE_T_S)
        d_slot = _BIN8 + bytes((length,)) + probe
        i, j = packed.find(t_slot), packed.find(d_slot)
        if i < 0 or j < 0 or packed.count(t_slot) != 1 or packed.count(d_slot) != 1 or j < i + len(t_slot):
            return None
        t_end, d_start = i + len(t_slot), j + 2
        tpl = DatagramTemplate(arbitration_id, length, packed[:i + 1], packed[t_end:d_start],
                               packed[d_start + length:])
        for t_s, data in ((0.0, bytes(length)), (-1.5, b"\xff" * length), (86400.25, probe[::-1])):
            if tpl.pack(t_s, data) != pack_message(make_message(arbitration_id, data, t_s)):
                return None
        return tpl

    def pack(self, t_s: float, data: bytes) -> bytes:
        """The datagram of this frame with ``data`` (of ``length`` bytes) stamped ``t_s``."""
        return b"".join((self._head, _pack_float64(t_s), self._middle, data, self._tail))

    def around(self, t_s: float) -> tuple[bytes, bytes]:
        """What comes before and after the data bytes in a datagram stamped ``t_s``: ``pack(t_s,
        data)`` is ``before + data + after`` (every vehicle's frame of a step shares them)."""
        return self._head + _pack_float64(t_s) + self._middle, self._tail


class Templates:
    """The templates met so far, by (frame id, length); a layout without one: None."""

    def __init__(self) -> None:
        self._by_layout: dict[tuple[int, int], DatagramTemplate | None] = {}

    def template(self, arbitration_id: int, length: int) -> DatagramTemplate | None:
        key = (arbitration_id, length)
        by_layout = self._by_layout
        return by_layout[key] if key in by_layout else by_layout.setdefault(key, DatagramTemplate.of(*key))

    def step_datagrams(self, t_s: float, ids: tuple[int, ...], data: np.ndarray) -> list[bytes] | None:
        """The datagrams of n vehicles' frames ``data`` ((n, len(ids), length) uint8, the frames
        of each vehicle in the order of ``ids``) stamped ``t_s``, vehicle by vehicle; None if a
        frame has no template. What ``datagrams`` gives for each vehicle, built as one array."""
        n, n_frames, length = data.shape
        tpls = [self.template(fid, length) for fid in ids]
        if not all(tpls):
            return None
        parts = [tpl.around(t_s) for tpl in tpls]
        sizes = {len(before) + length + len(after) for before, after in parts}
        if len(sizes) != 1:  # (python-can's datagrams of these ids differ in length)
            return [before + bytes(data[i, j]) + after for i in range(n)
                    for j, (before, after) in enumerate(parts)]
        size = sizes.pop()
        grams = np.empty((n, n_frames, size), dtype=np.uint8)
        for j, (before, after) in enumerate(parts):
            grams[:, j, :len(before)] = np.frombuffer(before, dtype=np.uint8)
            grams[:, j, len(before):len(before) + length] = data[:, j]
            grams[:, j, len(before) + length:] = np.frombuffer(after, dtype=np.uint8)
        raw = grams.tobytes()
        return [raw[k:k + size] for k in range(0, len(raw), size)]

    def datagrams(self, t_s: float, frames: list[tuple[int, bytes]]) -> list[bytes] | None:
        """The datagrams of ``frames`` stamped ``t_s``; None if a frame has no template."""
        out = []
        template = self.template
        for fid, data in frames:
            tpl = template(fid, len(data))
            if tpl is None:
                return None
            out.append(tpl.pack(t_s, data))
        return out


@dataclass(frozen=True, slots=True)
class StepFrames:
    """One vehicle's frames of a step as (id, data), GnssTime last, and their datagrams (or None)."""

    t_s: float
    frames: list[tuple[int, bytes]]
    datagrams: list[bytes] | None

    def messages(self) -> list[can.Message]:
        return [make_message(fid, data, self.t_s) for fid, data in self.frames]


class DestinationBus(can.BusABC):
    """A send-only udp_multicast bus to (group, port) through a socket it does not own: ``send``
    writes python-can's datagram of the frame, as python-can's bus would (classic CAN only)."""

    def __init__(self, sock: socket.socket, group: str, port: int, **kwargs: Any) -> None:
        self.sock, self.dest = sock, (group, port)
        self.channel_info = f"udp_multicast {group}:{port} (shared socket)"
        super().__init__(channel=group, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)
        try:
            sent = self.sock.sendto(data, self.dest)
        except OSError as exc:
            raise can.CanOperationError(f"failed to send via {self.channel_info}: {exc}") from exc
        if sent != len(data):
            raise can.CanOperationError(f"partial write via {self.channel_info}")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False  # never receives: the vehicle's OBU reads this bus

    def shutdown(self) -> None:
        super().shutdown()  # the socket is the SharedInputSocket's


class SharedInputSocket:
    """The one socket every vehicle's input bus writes through: a python-can udp_multicast bus
    opened by ``canio.open_bus`` (hop_limit 0) on the first vehicle's group, made send-only."""

    def __init__(self) -> None:
        self._bus: can.BusABC | None = None

    def bus_for(self, group: str, port: int) -> DestinationBus:
        if self._bus is None:
            bus = open_bus("udp_multicast", group, port=port, receive=False)
            stop_receiving(bus)
            self._bus = bus
        sock, _dest = datagram_socket(self._bus)
        if sock is None:  # a python-can without that socket: no sharing possible
            raise OSError("python-can's udp_multicast bus has no socket to share")
        return DestinationBus(sock, group, port)

    def close(self) -> None:
        if self._bus is not None:
            bus, self._bus = self._bus, None
            bus.shutdown()


def datagram_socket(bus: can.BusABC) -> tuple[socket.socket | None, Any]:
    """A python-can udp_multicast bus's socket and destination, (None, None) for any other bus."""
    if isinstance(bus, DestinationBus):
        return bus.sock, bus.dest
    mc = getattr(bus, "_multicast", None)
    sock, dest = getattr(mc, "_socket", None), getattr(mc, "_send_destination", None)
    return (sock, dest) if isinstance(sock, socket.socket) and dest is not None else (None, None)


def send_datagrams(sock: socket.socket, dest: Any, step: StepFrames) -> tuple[int, list[tuple[int, str]]]:
    """Write a step's datagrams to a udp_multicast bus's socket, in order, as python-can's
    ``send`` does; (number sent, [(frame id, why not)] of those the socket refused)."""
    sendto = sock.sendto
    sent = 0
    refused: list[tuple[int, str]] = []
    for (fid, _data), datagram in zip(step.frames, step.datagrams or (), strict=True):
        try:
            if sendto(datagram, dest) == len(datagram):
                sent += 1
                continue
            refused.append((fid, "partial write"))
        except OSError as exc:
            refused.append((fid, str(exc)))
    return sent, refused
