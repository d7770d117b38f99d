"""python-can shell: open a bus from config, send and drain frames (recorded logs: obu/io/canlog.py).

Network safety: ``udp_multicast`` is IPv4 only, with ``hop_limit=0`` so that no datagram leaves the
host, and one port per vehicle (two groups on one port hear each other).
"""

from __future__ import annotations

import ipaddress
import logging
import math
import re
import socket
import struct
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from msgpack import packb as _packb
from msgpack import unpackb as _unpackb

from obu.io.logpace import worth_logging

log = logging.getLogger(__name__)

INTERFACES = ("virtual", "udp_multicast", "socketcan", "zenoh")
# every udp_multicast bus of the project: multicast TTL 0, so no CAN datagram leaves this host
UDP_HOP_LIMIT = 0
# administratively scoped IPv4 multicast block for per-vehicle groups
BASE_GROUP = ipaddress.IPv4Address("239.77.0.0")
# the OBUs' output buses (JamWarning, ObuStatus) in co-simulation, as on a HIL rig: slot s writes
# on group OUT_BASE_GROUP + s, same port as its input bus (the reader turns IP_MULTICAST_ALL off)
OUT_BASE_GROUP = ipaddress.IPv4Address("239.78.0.0")


class BusOpenError(RuntimeError):
    """A bus could not be opened; the message names interface, channel and port."""


def udp_endpoint(slot: int, base_port: int) -> tuple[str, int]:
    """Group address and port of vehicle slot ``slot``: one port (and one group) per vehicle."""
    if not 0 <= slot < 65536:
        raise ValueError(f"slot {slot} outside 0..65535")
    port = base_port + slot
    if not 1024 <= port <= 65535:
        raise ValueError(f"port {port} (base {base_port} + slot {slot}) outside 1024..65535")
    return str(BASE_GROUP + slot), port


def udp_out_endpoint(slot: int, base_port: int) -> tuple[str, int]:
    """Group address and port of vehicle slot ``slot``'s output bus (what its OBU writes)."""
    _group, port = udp_endpoint(slot, base_port)
    return str(OUT_BASE_GROUP + slot), port


def check_multicast_group(channel: str) -> str:
    try:
        addr = ipaddress.ip_address(channel)
    except ValueError as exc:
        raise BusOpenError(f"udp_multicast channel {channel!r} is not an IP address") from exc
    if addr.version != 4 or not addr.is_multicast:
        raise BusOpenError(f"udp_multicast channel {channel!r} must be an IPv4 multicast group (224.0.0.0/4)")
    return str(addr)


RECEIVE_BUFFER_BYTES = 4 << 20


def _enlarge_receive_buffer(bus: can.BusABC) -> None:
    """Small frames cost ~1 kB of socket buffer each: the default holds only ~200 of them."""
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is None:
        return
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, RECEIVE_BUFFER_BYTES)
            return
        except OSError:
            continue


def open_bus(interface: str, channel: str, *, port: int | None = None, session: object = None,
             receive: bool = True, mac_key: bytes = b"", writer: bytes = b"") -> can.BusABC:
    """Open a python-can bus: ``virtual`` (one process), ``udp_multicast`` (IPv4, hop_limit=0),
    ``socketcan`` (a real interface such as can0) or ``zenoh`` (frames over zenoh between machines,
    ``obu/io/zenoh_can.py``: on the zenoh ``session`` given; ``receive=False``: send only; ``writer``:
    the one bus whose frames it takes).

    The simulated buses take exactly the arguments given here (``ignore_config``): python-can would
    otherwise merge in ~/.canrc and the like, so that a user's file could change the rig (an echo of
    a station's own frames), and its file parsers are garbage in reference cycles, one pile per bus
    opened, that a fleet host opening thousands of them keeps until a full collection. A real bus
    (``socketcan``) keeps python-can's configuration."""
    if interface not in INTERFACES:
        raise BusOpenError(f"CAN interface {interface!r}: use one of {', '.join(INTERFACES)}")
    try:
        if interface == "virtual":
            return can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                           ignore_config=True)
        if interface == "udp_multicast":
            group = check_multicast_group(channel)
            if port is None or not 1024 <= int(port) <= 65535:
                raise BusOpenError(f"udp_multicast needs a port in 1024..65535, got {port!r}")
            # hop_limit=0: the datagrams never leave this host; fd=False: classic CAN only
            bus = can.Bus(interface="udp_multicast", channel=group, port=int(port), hop_limit=UDP_HOP_LIMIT,
                          fd=False, ignore_config=True)
            _enlarge_receive_buffer(bus)
            return bus
        if interface == "zenoh":
            if session is None:
                raise BusOpenError(f"zenoh CAN bus {channel!r} needs a zenoh session")
            return can.Bus(interface="zenoh", channel=channel, session=session, receive=receive,
                           mac_key=mac_key, writer=writer, ignore_config=True)
        return can.Bus(interface="socketcan", channel=channel)
    except BusOpenError:
        raise
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        raise BusOpenError(f"cannot open {interface} bus {channel!r} port {port}: {exc}") from exc


def stop_receiving(bus: can.BusABC) -> bool:
    """Make a ``udp_multicast`` bus send-only: its socket leaves the group and stops taking the
    datagrams of groups other sockets joined (``IP_MULTICAST_ALL`` off), so the kernel no longer
    queues every frame on the bus (our own sends looped back, the OBU's output) into a buffer
    nobody reads. Sending is unchanged (python-can's wire format). False if not applicable."""
    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "_socket", None)
    group = getattr(mc, "group", None)
    if sock is None or not isinstance(group, str) or getattr(mc, "ip_version", 4) != 4:
        return False
    try:
        sock.setsockopt(socket.IPPROTO_IP, getattr(socket, "IP_MULTICAST_ALL", 49), 0)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_DROP_MEMBERSHIP,
                        socket.inet_aton(group) + socket.inet_aton("0.0.0.0"))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    except OSError as exc:
        log.debug("bus stays a receiver too: %s", exc)
        return False
    return True


def hear_only_own_group(bus: can.BusABC) -> bool:
    """Make a ``udp_multicast`` receiver take only the datagrams of the group it joined
    (``IP_MULTICAST_ALL`` off): other groups on the same port stay out. False if not applicable."""
    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "_socket", None)
    if sock is None or getattr(mc, "ip_version", 4) != 4:
        return False
    try:
        sock.setsockopt(socket.IPPROTO_IP, getattr(socket, "IP_MULTICAST_ALL", 49), 0)
    except OSError as exc:
        log.debug("bus hears every group on its port: %s", exc)
        return False
    return True


def open_out_bus(interface: str, channel: str, *, port: int | None = None,
                 session: object = None, mac_key: bytes = b"") -> can.BusABC:
    """A bus only written to (an OBU's separate output bus): ``open_bus``, then, for
    ``udp_multicast``, ``stop_receiving`` so that our own looped-back frames are not queued
    (``zenoh``: no subscriber)."""
    bus = open_bus(interface, channel, port=port, session=session, receive=False, mac_key=mac_key)
    if interface == "udp_multicast":
        stop_receiving(bus)
    return bus


def make_message(arbitration_id: int, data: bytes, timestamp_s: float = 0.0,
                 channel: str | None = None) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False,
                       timestamp=timestamp_s, channel=channel, is_rx=False)


def send_frame(bus: can.BusABC, arbitration_id: int, data: bytes, timestamp_s: float = 0.0) -> None:
    """``bus.send(make_message(arbitration_id, data, timestamp_s))``; on a udp_multicast bus the
    datagram is packed here, field for field as python-can's ``pack_message`` packs that message
    (the same bytes), and sent by the bus's own socket wrapper (its errors: ``can.CanOperationError``)."""
    mc = getattr(bus, "_multicast", None)
    if mc is None or not isinstance(bus, UdpMulticastBus):
        bus.send(make_message(arbitration_id, data, timestamp_s))
        return
    datagram = plain_datagram(arbitration_id, data, timestamp_s)
    if datagram is not None:
        mc.send(datagram, None)
        return
    mc.send(_packb({"timestamp": timestamp_s, "arbitration_id": arbitration_id, "is_extended_id": False,
                    "is_remote_frame": False, "is_error_frame": False, "channel": None, "dlc": len(data),
                    "data": data, "is_fd": False, "bitrate_switch": False, "error_state_indicator": False},
                   use_bin_type=True), None)


def plain_datagram(arbitration_id: int, data: bytes, timestamp_s: float) -> bytes | None:
    """The datagram ``send_frame`` sends for a standard-id data frame (id < 0x800, at most 8 bytes,
    a float time stamp), written directly: msgpack's bytes of python-can's map (what
    ``_PLAIN_DATAGRAM`` reads); None for anything else (msgpack then packs it)."""
    if type(data) is not bytes or len(data) > 8 or type(timestamp_s) is not float \
            or type(arbitration_id) is not int or not 0 <= arbitration_id < 0x800:
        return None
    if arbitration_id < 0x80:  # msgpack's positive fixint, uint8, uint16
        arb = bytes((arbitration_id,))
    elif arbitration_id < 0x100:
        arb = bytes((0xCC, arbitration_id))
    else:
        arb = b"\xcd" + arbitration_id.to_bytes(2, "big")
    n = bytes((len(data),))
    return b"".join((_DATAGRAM_HEAD, _float64_pack(timestamp_s), _DATAGRAM_ID, arb, _DATAGRAM_FLAGS, n,
                     _DATAGRAM_DATA, n, data, _PLAIN_TAIL))


def send_frames(bus: can.BusABC, frames: Iterable[tuple[int, bytes]], *, timestamp_s: float = 0.0,
                recorder: can.Listener | None = None, channel: str | None = None) -> int:
    """Send frames in order; each is also handed to ``recorder`` (a can.Logger) if given."""
    n = 0
    for arbitration_id, data in frames:
        msg = make_message(arbitration_id, data, timestamp_s, channel)
        bus.send(msg)
        if recorder is not None:
            recorder.on_message_received(msg)
        n += 1
    return n


def recv_nowait(bus: can.BusABC, plain: bool = False) -> can.Message | Frame | None:
    """One waiting frame or None, without blocking.

    python-can's udp_multicast ``recv`` waits with ``select.select``, which fails for a file
    descriptor above 1023 (FD_SETSIZE): a process holding hundreds of vehicle buses (simbridge at
    100 % equipment) gets there. For that interface the datagram is read with a non-blocking
    ``recv`` on the bus's own socket and unpacked by python-can's own wire-format function; every
    other interface uses ``bus.recv(timeout=0)``. A datagram that is not a frame raises
    ``can.CanOperationError``, as python-can does. ``plain``: a plain datagram becomes a ``Frame``
    (``plain_frame_of_datagram``; a reader of the frames' fields only).
    """
    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "_socket", None)
    if sock is None:
        return bus.recv(timeout=0.0)
    try:
        data = sock.recv(getattr(mc, "max_buffer", 4096), socket.MSG_DONTWAIT)
    except (BlockingIOError, InterruptedError):
        return None
    except OSError as exc:
        raise can.CanOperationError(f"failed to receive on the udp_multicast socket: {exc}") from exc
    return plain_frame_of_datagram(data) if plain else frame_of_datagram(data)


def frame_of_datagram(data: bytes) -> can.Message:
    """One udp_multicast datagram as a frame, by python-can's own wire-format function (checked);
    raises ``can.CanOperationError`` (only) for a datagram that is not a frame."""
    from can.interfaces.udp_multicast.utils import unpack_message

    try:
        return unpack_message(data, check=True)
    except Exception as exc:  # msgpack or field errors: not a frame of python-can's wire format
        raise can.CanOperationError(f"not a python-can udp_multicast frame: {exc}") from exc


class Frame:
    """A received classic CAN data frame, with the fields of a ``can.Message`` the OBU's decoder
    reads (``arbitration_id``, ``data``, ``is_extended_id``, ``is_remote_frame``,
    ``is_error_frame``): what ``drain_frames`` gives for a plain well-formed datagram, without
    building a python-can Message (which costs more than checking and decoding the frame)."""

    __slots__ = ("arbitration_id", "data", "is_extended_id")
    is_remote_frame = False
    is_error_frame = False

    def __init__(self, arbitration_id: int, data: bytes, is_extended_id: bool) -> None:
        self.arbitration_id = arbitration_id
        self.data = data
        self.is_extended_id = is_extended_id


# the fields python-can's pack_message writes, every one of them (a datagram with others, or
# without one of these, goes to python-can's own function and its verdict)
_WIRE_FIELDS = frozenset(("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
                          "is_error_frame", "channel", "dlc", "data", "is_fd", "bitrate_switch",
                          "error_state_indicator"))
_NUMBER = (float, int)


# python-can's datagram of a plain standard-id data frame with no channel, byte for byte as msgpack
# packs pack_message's map (its keys in its order): every such datagram decodes to that map, so
# reading the slots here reads what msgpack would (any other bytes: the general path below)
_PLAIN_DATAGRAM = re.compile(
    rb"\x8b\xa9timestamp\xcb(.{8})\xaearbitration_id(?:([\x00-\x7f])|\xcc(.)|\xcd(..))"
    rb"\xaeis_extended_id\xc2\xafis_remote_frame\xc2\xaeis_error_frame\xc2\xa7channel\xc0"
    rb"\xa3dlc([\x00-\x08])\xa4data\xc4([\x00-\x08])(.*)", re.DOTALL)
_PLAIN_TAIL = b"\xa5is_fd\xc2\xaebitrate_switch\xc2\xb5error_state_indicator\xc2"
_float64 = struct.Struct(">d").unpack
_float64_pack = struct.Struct(">d").pack
_DATAGRAM_HEAD = b"\x8b\xa9timestamp\xcb"  # (plain_datagram: the fixed parts of _PLAIN_DATAGRAM)
_DATAGRAM_ID = b"\xaearbitration_id"
_DATAGRAM_FLAGS = (b"\xaeis_extended_id\xc2\xafis_remote_frame\xc2\xaeis_error_frame\xc2\xa7channel\xc0"
                   b"\xa3dlc")
_DATAGRAM_DATA = b"\xa4data\xc4"


def plain_frame_of_datagram(data: bytes) -> Frame | can.Message:
    """``frame_of_datagram`` for the reader of a step's frames: a classic data frame that python-can
    would accept (every field of its wire format and no other, of the exact type, a standard or
    extended id in range, dlc = data length <= 8, a finite timestamp >= 0, no remote, error or FD
    flag) becomes a ``Frame``; any other datagram gets python-can's own function and its verdict
    (a Message, or ``can.CanOperationError``). Same fields either way (tests/unit/test_canio_frames.py)."""
    m = _PLAIN_DATAGRAM.match(data)
    if m is not None:
        ts_bytes, id7, id8, id16, dlc, n, rest = m.groups()
        size = n[0]
        if dlc[0] == size and rest[size:] == _PLAIN_TAIL and 0.0 <= _float64(ts_bytes)[0] < math.inf:
            arb = id7[0] if id7 is not None else id8[0] if id8 is not None else int.from_bytes(id16, "big")
            if arb < 0x800:
                return Frame(arb, rest[:size], False)
    try:
        d = _unpackb(data, raw=False)
    except Exception:  # not msgpack: python-can's function says so in its own words
        return frame_of_datagram(data)
    if type(d) is dict and len(d) == len(_WIRE_FIELDS) and d.keys() == _WIRE_FIELDS:
        arb, payload, ext = d["arbitration_id"], d["data"], d["is_extended_id"]
        ts, dlc = d["timestamp"], d["dlc"]
        if (type(arb) is int and type(payload) is bytes and type(dlc) is int and dlc == len(payload) <= 8
                and type(ts) in _NUMBER and 0.0 <= ts < math.inf
                and d["is_remote_frame"] is False and d["is_error_frame"] is False and d["is_fd"] is False
                and d["bitrate_switch"] is False and d["error_state_indicator"] is False
                and ((ext is False and 0 <= arb < 0x800) or (ext is True and 0 <= arb < 0x20000000))):
            return Frame(arb, payload, ext)
    return frame_of_datagram(data)


def drain_frames(bus: can.BusABC, max_frames: int = 100_000, rejected: Counter[str] | None = None
                 ) -> list[Frame | can.Message]:
    """``drain`` for a reader that only reads the frames' fields (a lockstep host's station): on a
    udp_multicast bus each plain datagram becomes a ``Frame`` (``plain_frame_of_datagram``)."""
    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "_socket", None)
    if sock is None:
        return list(drain(bus, max_frames, rejected))
    return _drain_socket(sock, getattr(mc, "max_buffer", 4096), max_frames, plain_frame_of_datagram,
                         rejected)


def drain(bus: can.BusABC, max_frames: int = 100_000, rejected: Counter[str] | None = None
          ) -> list[can.Message]:
    """Every frame already waiting on the bus, without blocking (``recv_nowait``: any fd number).
    A datagram that is no frame is dropped and counted in ``rejected["unreadable"]`` (the
    decoder's counters: the OBU's status frame reports them), as ``obu run`` counts it; a zenoh
    bus's dropped samples in ``rejected["unauthenticated"]``."""
    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "_socket", None)
    if sock is not None:
        return _drain_socket(sock, getattr(mc, "max_buffer", 4096), max_frames, None, rejected)
    out: list[can.Message] = []
    while len(out) < max_frames:
        try:
            msg = recv_nowait(bus)
        except can.CanOperationError as exc:  # e.g. a datagram that does not unpack to a frame
            _unreadable(rejected, exc)
            continue
        if msg is None:
            break
        out.append(msg)
    take_bad = getattr(bus, "take_bad_frames", None)
    if take_bad is not None and rejected is not None:
        for reason, n in take_bad().items():
            rejected[reason] += n
    return out


def _drain_socket(sock: socket.socket, max_buffer: int, max_frames: int,
                  unpack: Callable[[bytes], Any] | None = None, rejected: Counter[str] | None = None
                  ) -> list[Any]:
    """``drain`` of a udp_multicast bus: ``recv_nowait``'s read and unpack (``unpack``: default
    ``frame_of_datagram``), the socket looked up once."""
    unpack = unpack if unpack is not None else frame_of_datagram
    out: list[Any] = []
    recv, dontwait = sock.recv, socket.MSG_DONTWAIT
    while len(out) < max_frames:
        try:
            data = recv(max_buffer, dontwait)
        except (BlockingIOError, InterruptedError):
            break
        except OSError as exc:
            _unreadable(rejected, f"failed to receive on the udp_multicast socket: {exc}")
            continue
        try:
            out.append(unpack(data))
        except can.CanOperationError as exc:
            _unreadable(rejected, exc)
    return out


_UNREADABLE: Counter[str] = Counter()  # of a drain without counters: only for the log's pace


def _unreadable(rejected: Counter[str] | None, why: object) -> None:
    """Count an unreadable datagram; log the 1st, 2nd, 4th, 8th, ... (a flood of them must not
    flood the log too)."""
    counts = rejected if rejected is not None else _UNREADABLE
    counts["unreadable"] += 1
    if worth_logging(n := counts["unreadable"]):
        log.warning("dropped an unreadable frame (%d so far): %s", n, why)
