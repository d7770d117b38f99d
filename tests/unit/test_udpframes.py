"""simbridge.udpframes: the vehicle frames' udp_multicast datagrams from templates, byte for byte
python-can's own ``pack_message`` (the independent implementation), and the bank's send of them."""

from __future__ import annotations

import random
import time

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from obu.io.canio import UDP_HOP_LIMIT, hear_only_own_group, make_message, open_bus, recv_nowait
from simbridge.canbus import VehicleBusBank
from simbridge.udpframes import DatagramTemplate, StepFrames, Templates, send_datagrams

# every udp_multicast bus in this file is opened by obu.canio with hop_limit=UDP_HOP_LIMIT:
# multicast TTL 0, nothing leaves this machine
assert UDP_HOP_LIMIT == 0


@pytest.mark.parametrize("fid", [0x000, 0x05, 0x7F, 0x80, 0xFF, 0x100, 0x310, 0x7FF])
def test_template_gives_python_cans_datagram(fid):
    rng = random.Random(fid)
    for length in range(9):
        tpl = DatagramTemplate.of(fid, length)
        assert tpl is not None
        for _ in range(50):
            t_s = rng.choice([0.0, 0.25, 1e-3 * rng.randrange(0, 10**9), -0.0, rng.uniform(-1e6, 1e6)])
            data = bytes(rng.randrange(256) for _ in range(length))
            assert tpl.pack(t_s, data) == pack_message(make_message(fid, data, t_s))
            back = unpack_message(tpl.pack(t_s, data))
            assert (back.arbitration_id, bytes(back.data), back.timestamp) == (fid, data, t_s)
            assert back.dlc == length


def test_no_template_for_a_frame_classic_can_cannot_carry():
    assert DatagramTemplate.of(0x100, 9) is None
    assert Templates().datagrams(1.0, [(0x100, b"\x01"), (0x101, bytes(12))]) is None


def test_bank_step_frames_are_the_encoders_frames_and_their_datagrams():
    bank = VehicleBusBank(channel_prefix="test-udpframes-a")
    ref = VehicleBusBank(channel_prefix="test-udpframes-b")
    for k in range(6):
        t_s = 0.25 * k
        step = bank.encode_step(7, t_s, 27.5 - k, 1200.0 + 7 * k, k % 2)
        frames = ref.encode(7, t_s, 27.5 - k, 1200.0 + 7 * k, k % 2)  # cantools + E2E, a second encoder
        assert step.frames == frames and len(frames) == 4
        assert step.datagrams == [pack_message(make_message(fid, data, t_s)) for fid, data in frames]
        assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in step.messages()] == \
            [(fid, data, t_s) for fid, data in frames]


class _Refusing:
    def __init__(self, refuse: set[int]) -> None:
        self.refuse, self.n, self.got = refuse, 0, []

    def sendto(self, datagram, dest):
        self.n += 1
        if self.n in self.refuse:
            raise OSError("No buffer space available")
        self.got.append((datagram, dest))
        return len(datagram) - (1 if self.n == 3 else 0)  # the third: a short write


def test_send_datagrams_counts_what_the_socket_refuses():
    frames = [(0x100 + i, bytes([i])) for i in range(4)]
    step = StepFrames(2.0, frames, Templates().datagrams(2.0, frames))
    sock = _Refusing({2})
    sent, refused = send_datagrams(sock, ("239.77.0.1", 30001), step)
    assert sent == 2 and [fid for fid, _ in refused] == [0x101, 0x102]
    assert [d for d, _ in sock.got] == [step.datagrams[0], step.datagrams[2], step.datagrams[3]]


@pytest.mark.hil
@pytest.mark.usefixtures("private_netns")
def test_bank_sends_step_frames_on_udp_as_python_can_would():
    with VehicleBusBank("udp_multicast") as bank:  # a free block of ports (another run may hold some)
        ep = bank.open(5)
        rx = open_bus(ep.interface, ep.channel, port=ep.port)
        hear_only_own_group(rx)
        try:
            sent = []
            for k in range(3):
                step = bank.encode_step(5, 0.25 * k, 20.0, 500.0 + 5 * k, 0)
                assert bank.send(5, step) == 4
                sent += step.messages()
            got: list[can.Message] = []
            deadline = time.monotonic() + 5.0
            while len(got) < len(sent) and time.monotonic() < deadline:
                m = recv_nowait(rx)
                if m is None:
                    time.sleep(0.005)
                else:
                    got.append(m)
            assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in got] == \
                [(m.arbitration_id, bytes(m.data), m.timestamp) for m in sent]
            assert bank.frames_sent == 12 and bank.send_errors == 0
        finally:
            rx.shutdown()


def _open_fds() -> int:
    import os

    return len(os.listdir("/proc/self/fd"))


@pytest.mark.hil
@pytest.mark.usefixtures("private_netns")
def test_the_input_buses_share_one_socket_and_each_vehicle_hears_only_its_own():
    """40 vehicles cost the bank 41 sockets (their output buses and the one shared input socket),
    not 80; each OBU-side bus gets its own vehicle's frames, sent through the shared socket both as
    datagrams and, with a recorder (python-can's send path), as frames."""
    before = _open_fds()
    with VehicleBusBank("udp_multicast") as bank:
        eps = {vid: bank.open(vid) for vid in range(1, 41)}
        assert _open_fds() - before <= 41 + 2  # (+ the port block's lock file and the selector)
        rxs = {}
        for vid in (3, 17, 40):
            rxs[vid] = open_bus(eps[vid].interface, eps[vid].channel, port=eps[vid].port)
            hear_only_own_group(rxs[vid])
        try:
            sent = {}
            for vid in rxs:
                step = bank.encode_step(vid, 0.25, 10.0 + vid, 100.0 * vid, 0)
                assert bank.send(vid, step) == 4
                assert bank.send(vid, step.messages()) == 4  # python-can's send path (DestinationBus)
                sent[vid] = [(m.arbitration_id, bytes(m.data)) for m in step.messages()] * 2
            for vid, rx in rxs.items():
                got: list[can.Message] = []
                deadline = time.monotonic() + 5.0
                while len(got) < 8 and time.monotonic() < deadline:
                    m = recv_nowait(rx)
                    if m is None:
                        time.sleep(0.005)
                    else:
                        got.append(m)
                assert [(m.arbitration_id, bytes(m.data)) for m in got] == sent[vid]
                assert recv_nowait(rx) is None
        finally:
            for rx in rxs.values():
                rx.shutdown()
    assert _open_fds() <= before + 1  # all closed again
