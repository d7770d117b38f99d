"""simbridge's VehicleBusBank (the one bank of every run mode) on virtual buses with in-process OBU
nodes; endpoint derivation; the port blocks two runs reserve."""

from __future__ import annotations

import json

import pytest

from obu.core.obu_core import ObuCore
from obu.io.canio import UDP_HOP_LIMIT, BusOpenError, drain, open_bus, udp_endpoint
from obu.io.canlog import LogFrames
from obu.io.configfile import load_obu_config
from obu.io.node import ObuNode
from obu.io.radio import NullRadio
from obu.wire.canframes import JamWarningFrame, ObuStatusFrame, VehicleFrameEncoder, VehicleInputDecoder
from simbridge.canbus import Endpoint, PortBlocks, PortsInUseError, VehicleBusBank

# every udp_multicast bus in this file is opened by obu.canio with hop_limit=UDP_HOP_LIMIT:
# multicast TTL 0, nothing leaves this machine
assert UDP_HOP_LIMIT == 0

CONFIG = load_obu_config()


def test_udp_endpoints_one_group_and_port_per_slot():
    assert udp_endpoint(0, 50000) == ("239.77.0.0", 50000)
    assert udp_endpoint(1, 50000) == ("239.77.0.1", 50001)
    assert udp_endpoint(300, 50000) == ("239.77.1.44", 50300)
    with pytest.raises(ValueError):
        udp_endpoint(20000, 50000)  # port beyond 65535
    with pytest.raises(ValueError):
        udp_endpoint(-1, 50000)


def test_open_bus_refuses_unsafe_or_bad_channels():
    with pytest.raises(BusOpenError, match="IPv4 multicast"):
        open_bus("udp_multicast", "ff15::1", port=50000)
    with pytest.raises(BusOpenError, match="IPv4 multicast"):
        open_bus("udp_multicast", "127.0.0.1", port=50000)
    with pytest.raises(BusOpenError, match="port"):
        open_bus("udp_multicast", "239.77.0.1")
    with pytest.raises(BusOpenError, match="use one of"):
        open_bus("pcan", "x")
    with pytest.raises(BusOpenError):
        VehicleBusBank("kvaser")
    # the socketcan path exists for a real car; without such an interface it is a clear error
    with pytest.raises(BusOpenError, match="socketcan bus 'nosuchcan0'"):
        open_bus("socketcan", "nosuchcan0")


def test_endpoint_args():
    assert Endpoint("udp_multicast", "239.77.0.3", 50003, "239.78.0.3", 50003).obu_args() == [
        "--can-interface", "udp_multicast", "--can-channel", "239.77.0.3", "--can-port", "50003",
        "--can-out-channel", "239.78.0.3", "--can-out-port", "50003"]
    assert Endpoint("virtual", "veh-4", None, "veh-4-out", None).obu_args() == [
        "--can-interface", "virtual", "--can-channel", "veh-4", "--can-out-channel", "veh-4-out"]


def test_bank_encodes_as_the_codec_does_without_opening_a_bus():
    # the in-process mode uses only this: one encoder per vehicle, dropped when it leaves
    bank = VehicleBusBank(channel_prefix="test-bank-enc")
    ref = {1: VehicleFrameEncoder(), 2: VehicleFrameEncoder()}
    for k in range(3):
        for vid in (1, 2):
            assert bank.encode(vid, 0.5 * k, 20.0, 100.0 * vid + 10 * k, 0) == \
                ref[vid].encode_step(0.5 * k, 20.0, 100.0 * vid + 10 * k, 0)
    bank.forget(1)  # a vehicle that comes back starts a fresh encoder (E2E counter 0 again)
    assert bank.encode(1, 2.0, 20.0, 150.0, 0) == VehicleFrameEncoder().encode_step(2.0, 20.0, 150.0, 0)
    msgs = bank.encode_messages(2, 1.5, 20.0, 230.0, 0)
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in msgs] == [
        (fid, data, 1.5) for fid, data in ref[2].encode_step(1.5, 20.0, 230.0, 0)]
    assert bank.stats()["open"] == 0 and bank.port_blocks == []


def test_bank_feeds_two_obus_and_reads_their_status(tmp_path):
    bank = VehicleBusBank("virtual", record_dir=tmp_path / "can", frames_path=tmp_path / "obu_frames.jsonl",
                          channel_prefix="test-bank")
    nodes, buses = {}, []
    try:
        for vid in (3, 8):
            ep = bank.open(vid)
            assert (ep.channel, ep.out_channel) == (f"test-bank-{vid}", f"test-bank-{vid}-out")
            bus, out_bus = open_bus(ep.interface, ep.channel), open_bus(ep.interface, ep.out_channel)
            buses += [bus, out_bus]
            nodes[vid] = (ObuNode(ObuCore(vid, CONFIG), bus, NullRadio(), CONFIG, out_bus=out_bus,
                                  wall_stale_timeout_s=0), bus)
        outputs = []
        for k in range(5):  # t = 0 .. 2 s
            t = 0.5 * k
            n = bank.send(3, bank.encode_messages(3, t, 30.0, 100.0 + 15 * k, 0))
            n += bank.send(8, bank.encode_messages(8, t, 20.0, 5000.0 - 10 * k, 1))
            assert n == 8  # VehicleSpeed, GnssLatHeading, GnssLonSpeed, GnssTime each
            for node, bus in nodes.values():
                for msg in drain(bus):
                    node.handle_frame(msg)
            outputs += bank.drain(t)
        # status at t = 0, 1, 2 from each OBU, ascending vid within a step; at the communication
        # cycles t = 0 and 2 first a JamWarning per front type (state none: no message received)
        w, st_ = "W", "S"
        kinds = [(o.vid, o.t_s, w if isinstance(o.frame, JamWarningFrame) else st_) for o in outputs]
        assert kinds == [(3, 0.0, w), (3, 0.0, w), (3, 0.0, st_), (8, 0.0, w), (8, 0.0, w), (8, 0.0, st_),
                         (3, 1.0, st_), (8, 1.0, st_),
                         (3, 2.0, w), (3, 2.0, w), (3, 2.0, st_), (8, 2.0, w), (8, 2.0, w), (8, 2.0, st_)]
        assert all(not o.frame.stale for o in outputs if isinstance(o.frame, ObuStatusFrame))
        warnings = [o.frame for o in outputs if isinstance(o.frame, JamWarningFrame)]
        assert [(f.front, f.state, f.front_id) for f in warnings] == [(1, 0, 0), (2, 0, 0)] * 4
        last = nodes[8][0].last_sample
        # map-matched from 1e-7 deg: the default road runs east at 48.137 N, 7.4 mm per 1e-7 deg
        assert last.x_m == pytest.approx(4960.0, abs=0.004) and last.carriageway == 1
        stats = bank.stats()
        assert stats["frames_sent"] == 40 and stats["obu_frames_received"] == 14 and stats["obu_status"] == 6
        assert (stats["jam_warning_frames"], stats["jam_warnings_none"], stats["jam_warnings"],
                stats["jam_warnings_cleared"]) == (8, 8, 0, 0)
    finally:
        bank.close_all()
        for bus in buses:
            bus.shutdown()
    raw_lines = (tmp_path / "obu_frames.jsonl").read_text().splitlines()
    lines = [json.loads(line) for line in raw_lines]
    assert raw_lines == [json.dumps(r, sort_keys=True) for r in lines]  # the log's one byte format
    assert [(r["vid"], r["t_s"], r["frame"]) for r in lines] == [
        (o.vid, o.t_s, "ObuStatus" if isinstance(o.frame, ObuStatusFrame) else "JamWarning") for o in outputs]
    # each vehicle's recording replays into the same samples, GnssTime-stamped in simulated time
    frames = list(LogFrames(tmp_path / "can" / "obu-8.log"))
    assert len(frames) == 20 + 3 + 4  # in: 5 steps of 4 frames; out: 3 status, 2 x 2 warnings
    assert frames[3].timestamp == 0.0 and frames[-1].timestamp == 2.0
    dec = VehicleInputDecoder()
    samples = [s for s in (dec.feed(m.arbitration_id, m.data) for m in frames) if s is not None]
    assert [s.t_s for s in samples] == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert dec.rejected_total == 0 and dec.ignored == 3 + 4


def test_bank_counts_corrupt_obu_frames():
    bank = VehicleBusBank("virtual", channel_prefix="test-bank-bad")
    try:
        ep = bank.open(1)
        obu = open_bus(ep.interface, ep.out_channel)
        try:
            import can

            obu.send(can.Message(arbitration_id=0x311, data=b"\x00" * 8, is_extended_id=False))
            obu.send(can.Message(arbitration_id=0x310, data=b"\x00" * 3, is_extended_id=False))
            assert bank.drain(0.0) == []
            assert bank.rejected == {"crc": 1, "length": 1}
            assert bank.counters["obu_frames_rejected"] == 2 and bank.counters["obu_frames_received"] == 2
        finally:
            obu.shutdown()
    finally:
        bank.close_all()


def test_bank_counts_send_failures_instead_of_crashing(monkeypatch):
    import can

    bank = VehicleBusBank("virtual", channel_prefix="test-bank-send")
    try:
        bank.open(1)
        bus = bank._open[1].bus
        calls = {"n": 0}

        def flaky_send(msg, timeout=None):
            calls["n"] += 1
            if calls["n"] == 2:
                raise can.CanOperationError("No buffer space available")

        monkeypatch.setattr(bus, "send", flaky_send)
        assert bank.send(1, bank.encode_messages(1, 0.0, 10.0, 5.0, 0)) == 3
        assert bank.stats()["send_errors"] == 1 and bank.frames_sent == 3
    finally:
        bank.close_all()


def test_port_blocks_given_base_is_contiguous_and_locked(tmp_path):
    a = PortBlocks(30010, lock_dir=tmp_path, block=16)
    try:
        assert [a.port(s) for s in (0, 5, 6, 21)] == [30010, 30015, 30016, 30031]
        assert a.blocks == [30000, 30016]  # aligned blocks of 16 that the ports touch
        b = PortBlocks(30030, lock_dir=tmp_path, block=16)
        with pytest.raises(PortsInUseError, match=r"30016\.\.30031"):
            b.port(0)
        assert b.port(2) == 30032  # the next block is free
        b.close()
    finally:
        a.close()
    c = PortBlocks(30010, lock_dir=tmp_path, block=16)  # released by close
    assert c.port(0) == 30010
    c.close()


def test_port_blocks_automatic_runs_get_disjoint_blocks(tmp_path):
    a = PortBlocks(0, lock_dir=tmp_path, auto=(20000, 20064), block=16)
    b = PortBlocks(0, lock_dir=tmp_path, auto=(20000, 20064), block=16)
    try:
        assert [a.port(s) for s in (0, 15)] == [20000, 20015]
        assert [b.port(s) for s in (0, 15, 16)] == [20016, 20031, 20032]
        assert a.port(16) == 20048  # a's second block: the first free one after b took 20032
        with pytest.raises(PortsInUseError, match="no free block"):
            b.port(32)
        assert a.blocks == [20000, 20048] and b.blocks == [20016, 20032]
    finally:
        a.close()
        b.close()
    assert a.blocks == [20000, 20048]  # still reported after close
