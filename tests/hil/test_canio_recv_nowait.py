"""canio.recv_nowait: reads udp_multicast frames without select(), also on file descriptors > 1023."""

from __future__ import annotations

import logging
import os
import random
import socket
import time
from collections import Counter

import can
import pytest

from obu.io import canio

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py


def _pair():
    group, port = canio.udp_endpoint(random.randrange(200, 60000), 1024 + random.randrange(0, 4000))
    return (canio.open_bus("udp_multicast", group, port=port),
            canio.open_bus("udp_multicast", group, port=port))


def _wait_frame(bus, tries: int = 200):
    for _ in range(tries):
        m = canio.recv_nowait(bus)
        if m is not None:
            return m
        time.sleep(0.005)
    return None


def test_frames_none_and_garbage():
    a, b = _pair()
    try:
        assert canio.recv_nowait(b) is None
        a.send(canio.make_message(0x310, b"\x01\x02\x03"))
        m = _wait_frame(b)
        assert m is not None and m.arbitration_id == 0x310 and bytes(m.data) == b"\x01\x02\x03"
        mc = a._multicast
        mc._socket.sendto(b"\xc1 not msgpack", (mc.group, mc.port))
        with pytest.raises(can.CanOperationError):
            for _ in range(200):
                canio.recv_nowait(b)
    finally:
        a.shutdown()
        b.shutdown()


def test_plain_reads_the_same_fields_and_refuses_the_same_garbage():
    a, b = _pair()
    try:
        assert canio.recv_nowait(b, plain=True) is None
        a.send(canio.make_message(0x310, b"\x01\x02\x03"))
        a.send(can.Message(arbitration_id=0x1ABCDE, data=b"\x09", is_extended_id=True))
        got = []
        for _ in range(400):
            m = canio.recv_nowait(b, plain=True)
            if m is not None:
                got.append((m.arbitration_id, bytes(m.data), m.is_extended_id))
            if len(got) == 2:
                break
            time.sleep(0.005)
        assert got == [(0x310, b"\x01\x02\x03", False), (0x1ABCDE, b"\x09", True)]
        mc = a._multicast
        mc._socket.sendto(b"\xc1 not msgpack", (mc.group, mc.port))
        with pytest.raises(can.CanOperationError):
            for _ in range(200):
                canio.recv_nowait(b, plain=True)
    finally:
        a.shutdown()
        b.shutdown()


def test_works_where_python_can_recv_cannot(tmp_path):
    """Push the buses' sockets above FD_SETSIZE (1024), where select.select refuses them."""
    filler = [os.open(os.devnull, os.O_RDONLY) for _ in range(1100)]
    try:
        a, b = _pair()
        try:
            assert b._multicast._socket.fileno() >= 1024
            with pytest.raises((ValueError, can.CanOperationError)):
                b.recv(timeout=0.0)  # python-can's own path: select() on a high fd
            a.send(canio.make_message(0x311, b"\x07"))
            m = _wait_frame(b)
            assert m is not None and m.arbitration_id == 0x311
        finally:
            a.shutdown()
            b.shutdown()
    finally:
        for fd in filler:
            os.close(fd)


def test_virtual_bus_uses_python_can_recv():
    ch = f"nowait-{random.random()}"
    a, b = canio.open_bus("virtual", ch), canio.open_bus("virtual", ch)
    try:
        a.send(canio.make_message(0x100, b"\x00"))
        assert canio.recv_nowait(b).arbitration_id == 0x100
        assert canio.recv_nowait(b) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_every_udp_multicast_bus_has_hop_limit_zero():
    """Nothing may leave this machine: the multicast TTL of input and output buses is 0."""
    slot, base = random.randrange(200, 20000), 1024 + random.randrange(0, 4000)
    group, port = canio.udp_endpoint(slot, base)
    out_group, out_port = canio.udp_out_endpoint(slot, base)
    buses = [canio.open_bus("udp_multicast", group, port=port),
             canio.open_out_bus("udp_multicast", out_group, port=out_port)]
    try:
        for bus in buses:
            ttl = bus._multicast._socket.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL)
            assert ttl == canio.UDP_HOP_LIMIT == 0
    finally:
        for bus in buses:
            bus.shutdown()


def test_drain_counts_unreadable_datagrams_and_logs_few_of_them(caplog):
    # a flood of datagrams that are no frames: each counted where the OBU's status frame reads its
    # rejections, the good frames between them kept, and the log at the pace 1, 2, 4, 8, ...
    a, b = _pair()
    try:
        mc = a._multicast
        for i in range(20):
            mc._socket.sendto(b"\xc1 not msgpack %d" % i, (mc.group, mc.port))
            if i % 5 == 4:
                a.send(canio.make_message(0x310 + i, b"\x01"))
        rejected: Counter[str] = Counter()
        got = []
        caplog.set_level(logging.WARNING, logger="obu.io.canio")
        for _ in range(200):
            got += canio.drain_frames(b, rejected=rejected)
            if len(got) == 4 and rejected["unreadable"] == 20:
                break
            time.sleep(0.005)
        assert [m.arbitration_id for m in got] == [0x314, 0x319, 0x31E, 0x323]
        assert rejected == Counter(unreadable=20)
        assert len([r for r in caplog.records if "unreadable" in r.getMessage()]) == 5  # 1 2 4 8 16
    finally:
        a.shutdown()
        b.shutdown()
