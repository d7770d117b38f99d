"""canio's plain-frame reader and frame sender against python-can's own wire-format functions.

``plain_frame_of_datagram`` must read every datagram as python-can's ``unpack_message(check=True)``
does (the same fields, or the same ``CanOperationError``), and ``send_frame`` must send the bytes
python-can's ``pack_message`` makes of the same message.
"""

from __future__ import annotations

import math
import random

import can
import msgpack
import pytest
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from obu.io import canio

FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
          "dlc", "data", "is_fd", "bitrate_switch", "error_state_indicator")


def _reference(data: bytes):
    """What python-can itself reads (its unpack, its checks), as the fields the OBU reads."""
    try:
        m = unpack_message(data, check=True)
    except Exception:
        return "unreadable"
    return (m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame, m.is_error_frame)


def _fast(data: bytes):
    try:
        m = canio.plain_frame_of_datagram(data)
    except can.CanOperationError:
        return "unreadable"
    return (m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame, m.is_error_frame)


def _plain(**over) -> dict:
    d = {"timestamp": 12.5, "arbitration_id": 0x120, "is_extended_id": False, "is_remote_frame": False,
         "is_error_frame": False, "channel": None, "dlc": 3, "data": b"\x01\x02\x03", "is_fd": False,
         "bitrate_switch": False, "error_state_indicator": False}
    d.update(over)
    return d


def _pack(d: object) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


HAND_MADE = [
    _plain(),  # a plain frame: the fast path
    _plain(arbitration_id=0x7FF), _plain(arbitration_id=0x800), _plain(arbitration_id=-1),
    _plain(is_extended_id=True, arbitration_id=0x1FFFFFFF),
    _plain(is_extended_id=True, arbitration_id=0x20000000),
    _plain(is_extended_id=1), _plain(is_extended_id=0), _plain(arbitration_id=True),
    _plain(is_remote_frame=True, data=b"", dlc=3), _plain(is_remote_frame=True), _plain(is_error_frame=True),
    _plain(is_remote_frame=True, is_error_frame=True, data=b""), _plain(is_fd=True),
    _plain(is_fd=True, dlc=12, data=bytes(12)),
    _plain(bitrate_switch=True), _plain(error_state_indicator=True), _plain(is_fd=0),
    _plain(dlc=2), _plain(dlc=9, data=bytes(9)), _plain(dlc=0, data=b""), _plain(dlc=8, data=bytes(8)),
    _plain(dlc=-1), _plain(dlc=3.0), _plain(dlc=None), _plain(data=None, dlc=None), _plain(data=None, dlc=0),
    _plain(data=[1, 2, 3]), _plain(data="abc"),
    _plain(timestamp=-0.1), _plain(timestamp=math.inf), _plain(timestamp=math.nan), _plain(timestamp=0),
    _plain(timestamp=7), _plain(timestamp=True), _plain(timestamp="1"),
    _plain(channel="vcan0"), _plain(channel=3),
    {k: v for k, v in _plain().items() if k != "channel"}, {k: v for k, v in _plain().items() if k != "dlc"},
    {**_plain(), "extra": 1}, {**_plain(), "is_rx": True}, {}, [1, 2], 3, "frame", None,
]


@pytest.mark.parametrize("d", HAND_MADE, ids=range(len(HAND_MADE)))
def test_hand_made_datagrams_read_as_python_can_reads_them(d):
    data = _pack(d)
    assert _fast(data) == _reference(data)


def test_the_plain_frame_takes_the_fast_path():
    assert isinstance(canio.plain_frame_of_datagram(_pack(_plain())), canio.Frame)
    other = canio.plain_frame_of_datagram(_pack(_plain(channel="x", is_extended_id=1)))
    assert not isinstance(other, canio.Frame)


def test_garbage_and_truncated_datagrams():
    good = _pack(_plain())
    for data in (b"", b"\xc1 not msgpack", good[:-1], good[:5], good + b"\x00", b"\x91\xc1"):
        assert _fast(data) == _reference(data) == "unreadable"


def test_random_messages_and_fields():
    rng = random.Random(1405)
    bools = [False, True, 0, 1]
    for _ in range(3000):
        ext = rng.choice(bools)
        n = rng.choice([0, 1, 3, 8, 8, 9, 12])
        d = _plain(arbitration_id=rng.choice([rng.randrange(0, 0x800), rng.randrange(0, 1 << 30), -5]),
                   is_extended_id=ext, data=rng.randbytes(n),
                   dlc=rng.choice([n, n, n, n + 1, max(n - 1, 0)]),
                   is_remote_frame=rng.random() < 0.1, is_error_frame=rng.random() < 0.1,
                   is_fd=rng.random() < 0.1, bitrate_switch=rng.random() < 0.05,
                   error_state_indicator=rng.random() < 0.05,
                   timestamp=rng.choice([0.0, 1e9 * rng.random(), -1.0]))
        if rng.random() < 0.05:
            d.pop(rng.choice(FIELDS))
        data = _pack(d)
        assert _fast(data) == _reference(data), d
        if rng.random() < 0.1:  # a flipped byte somewhere
            bad = bytearray(data)
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            assert _fast(bytes(bad)) == _reference(bytes(bad))


class _Recorder:
    def __init__(self) -> None:
        self.sent: list[tuple[bytes, float | None]] = []

    def send(self, data: bytes, timeout: float | None = None) -> None:
        self.sent.append((data, timeout))


def test_send_frame_packs_what_python_can_packs():
    bus = UdpMulticastBus.__new__(UdpMulticastBus)  # only its socket wrapper is used: a recorder
    bus._multicast = _Recorder()
    rng = random.Random(7)
    for _ in range(200):
        arb, data, ts = rng.randrange(0, 0x800), rng.randbytes(rng.randrange(0, 9)), 1.7e9 * rng.random()
        canio.send_frame(bus, arb, data, ts)
        sent, timeout = bus._multicast.sent[-1]
        assert sent == pack_message(canio.make_message(arb, data, ts)) and timeout is None


def test_send_frame_at_the_bounds_of_msgpack_ints_and_of_the_fast_path():
    """Ids at the edges of msgpack's int forms (fixint, uint8, uint16), empty and full data, and
    what the direct datagram does not write (an int time stamp, a bytearray, an extended id):
    python-can's bytes every time."""
    bus = UdpMulticastBus.__new__(UdpMulticastBus)
    bus._multicast = _Recorder()
    cases = [(arb, data, ts) for arb in (0, 0x7F, 0x80, 0xFF, 0x100, 0x310, 0x7FF)
             for data in (b"", b"\x00", bytes(range(8)), bytearray(b"\x01\x02"))
             for ts in (0.0, 1.5, 1765940000.123456, 3)]
    for arb, data, ts in cases:
        canio.send_frame(bus, arb, data, ts)
        assert bus._multicast.sent[-1][0] == pack_message(canio.make_message(arb, data, ts))
    assert canio.plain_datagram(0x800, b"", 0.0) is None and canio.plain_datagram(0x10, b"", 1) is None
    assert canio.plain_datagram(0x10, bytes(9), 0.0) is None


def test_send_frame_on_another_bus_sends_the_message():
    bus = can.Bus(interface="virtual", channel="test_canio_frames", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="test_canio_frames", receive_own_messages=False)
    try:
        canio.send_frame(bus, 0x311, b"\x05\x06", 3.0)
        m = rx.recv(timeout=1.0)
        assert m is not None and m.arbitration_id == 0x311 and bytes(m.data) == b"\x05\x06"
        assert not m.is_extended_id  # (the virtual bus stamps its own receive time)
    finally:
        bus.shutdown()
        rx.shutdown()


def test_plain_datagrams_are_read_without_msgpack(monkeypatch):
    """python-can's datagram of a plain frame is read from its bytes (the template of
    ``_PLAIN_DATAGRAM``), ids of every msgpack int width below 0x800, every length to 8."""
    datagrams = [pack_message(canio.make_message(arb, bytes(range(n)), 1.7e9 + arb))
                 for arb in (0, 5, 0x7F, 0x80, 0xFF, 0x100, 0x7FF) for n in range(9)]
    want = [_reference(d) for d in datagrams]

    used = []
    monkeypatch.setattr(canio, "_unpackb", lambda *a, **k: used.append(a) or msgpack.unpackb(*a, **k))
    assert [_fast(d) for d in datagrams] == want
    assert all(isinstance(canio.plain_frame_of_datagram(d), canio.Frame) for d in datagrams)
    assert used == []


def test_template_like_bytes_read_as_python_can_reads_them():
    """Bytes of the template's shape with a slot off: a non-canonical int width for the id, a
    data length other than dlc, a short or long tail, a NaN, negative or infinite timestamp, an id
    of 0x800 and above: python-can's verdict each time."""
    base = pack_message(canio.make_message(0x120, b"\x01\x02\x03", 5.0))
    ts_at = base.index(b"\xcb") + 1
    id_at = base.index(b"arbitration_id") + len(b"arbitration_id")
    variants = [
        base[:id_at] + b"\xcd\x01\x20" + base[id_at + 3:],  # (0x120 as uint16: the canonical form)
        base[:id_at] + b"\xcd\x00\x05" + base[id_at + 3:],  # 5 as uint16: valid msgpack, same value
        base[:id_at] + b"\xcc\x05" + base[id_at + 3:],
        base[:id_at] + b"\xcd\x08\x00" + base[id_at + 3:],  # 0x800: not a standard id
        base[:id_at] + b"\xcd\xff\xff" + base[id_at + 3:],
        base[:-1], base + b"\xc2", base[:-1] + b"\xc3",
        base.replace(b"dlc\x03", b"dlc\x02"), base.replace(b"\xc4\x03", b"\xc4\x02"),
        base.replace(b"\xc4\x03", b"\xc4\x04"),
    ]
    nan, minus_one = b"\x7f\xf8" + bytes(6), b"\xbf\xf0" + bytes(6)
    inf, minus_zero = b"\x7f\xf0" + bytes(6), b"\x80" + bytes(7)
    for bad_ts in (nan, minus_one, inf, minus_zero):
        variants.append(base[:ts_at] + bad_ts + base[ts_at + 8:])
    for v in variants:
        assert _fast(v) == _reference(v), v
