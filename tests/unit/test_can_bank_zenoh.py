"""simbridge's bank with vehicles on CAN over zenoh (a loopback router): a vehicle's frames are
tagged with the key of the host its OBU is on, and an OBU restarted on a host of another key (or
coming from a udp_multicast host) gets new buses, while the vehicle's recording goes on."""

from __future__ import annotations

import time

import can

from obu.cosim.control_seal import member_key
from obu.io import canio, radio
from obu.io.canlog import LogFrames
from simbridge.canbus import VehicleBusBank

RUN_KEY = bytes(range(32))
H1, H2 = member_key(RUN_KEY, "host", "h1"), member_key(RUN_KEY, "host", "h2")


def _until(cond, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.02)


def _take(bus: can.BusABC, n: int, timeout_s: float = 5.0) -> list[can.Message]:
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got += canio.drain(bus)
        time.sleep(0.02)
    return got + canio.drain(bus)


def _frame(fid: int) -> can.Message:
    return can.Message(arbitration_id=fid, data=b"\x00" * 8, is_extended_id=False)


def test_a_vehicle_moved_to_a_host_of_another_key_gets_new_buses_and_keeps_its_recording(tmp_path):
    with radio.Router() as r:  # (a free loopback port)
        sim, node = radio.open_client(r.endpoint), radio.open_client(r.endpoint)
        bank = VehicleBusBank(zenoh_session=sim, zenoh_run="r1", record_dir=tmp_path / "can")
        buses: list[can.BusABC] = []
        try:
            ep = bank.open(7, "zenoh", H1)
            assert (ep.interface, ep.channel, ep.out_channel) == ("zenoh", "can/r1/7/in", "can/r1/7/out")
            # the same host's key: the same buses, which take no output until the OBU's Ready
            assert bank.open(7, "zenoh", H1) == ep
            rx1 = canio.open_bus("zenoh", ep.channel, session=node, mac_key=H1, writer=bank.in_writer(7))
            out1 = canio.open_out_bus("zenoh", ep.out_channel, session=node, mac_key=H1)
            buses += [rx1, out1]
            time.sleep(0.2)
            out1.send(_frame(0x7FA))
            time.sleep(0.3)
            bank.drain(0.25)
            assert bank.counters["obu_frames_received"] == 0
            bank.take_only(7, out1.writer)  # (Ready.can_out_writer)
            assert bank.send(7, bank.encode_messages(7, 0.25, 20.0, 100.0, 0)) == 4
            assert len(_take(rx1, 4)) == 4
            out1.send(_frame(0x7FF))  # the first OBU writes a frame of no known id, not yet read
            time.sleep(0.3)
            # its OBU restarted on host h2: new buses under h2's key; h1's frame is read first
            assert bank.open(7, "zenoh", H2, t_s=0.5) == ep
            assert bank.counters["obu_frames_received"] == 1
            rx2 = canio.open_bus("zenoh", ep.channel, session=node, mac_key=H2, writer=bank.in_writer(7))
            buses.append(rx2)
            time.sleep(0.2)
            assert bank.send(7, bank.encode_messages(7, 0.75, 20.0, 105.0, 0)) == 4
            assert len(_take(rx2, 4)) == 4
            _until(lambda: rx1.bad_frames >= 4)
            assert canio.drain(rx1) == [] and rx1.bad_frames == 4  # h1's key opens none of them
            out1.send(_frame(0x7FE))  # h1 (or its key) writing for a vehicle of h2's
            time.sleep(0.3)
            bank.drain(1.0)
            assert bank.counters["obu_frames_received"] == 1
        finally:
            bank.close_all()
            for bus in buses:
                bus.shutdown()
            sim.close()
            node.close()
    assert bank.rejected.get("unauthenticated") == 2  # 0x7FA and 0x7FE, counted when the buses closed
    log = tmp_path / "can" / "obu-7.log"
    ids = [m.arbitration_id for m in LogFrames(log)]
    assert len(ids) == 4 + 1 + 4 and ids[4] == 0x7FF  # both OBUs' times in one recording


def test_a_vehicle_from_a_udp_host_to_a_joined_one_gets_zenoh_buses():
    with radio.Router() as r:  # (a free loopback port)
        sim = radio.open_client(r.endpoint)
        bank = VehicleBusBank(zenoh_session=sim, zenoh_run="r2")
        try:
            udp = bank.open(3)
            assert udp.interface == "udp_multicast"
            moved = bank.open(3, "zenoh", H2)
            assert (moved.interface, moved.channel) == ("zenoh", "can/r2/3/in")
            assert bank.send(3, bank.encode_messages(3, 0.25, 20.0, 100.0, 0)) == 4
            assert bank.drain(0.25) == [] and bank.stats()["open"] == 1
            assert bank.open(3) != moved and bank.open(3).interface == "udp_multicast"  # and back
        finally:
            bank.close_all()
            sim.close()

