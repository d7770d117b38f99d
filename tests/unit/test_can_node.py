"""ObuNode on an in-process virtual bus: detection, JamWarning from a received packet, status,
GNSS-time and wall-clock staleness."""

from __future__ import annotations

import dataclasses
import gc
import io
import json

import can
import pytest

from obu.core.model import FrontType, JamFrontMessage
from obu.core.obu_core import ObuCore
from obu.io.canio import drain, open_bus, send_frames
from obu.io.configfile import load_obu_config
from obu.io.node import ObuNode, warning_values
from obu.io.radio import NullRadio
from obu.wire.canframes import (
    JamWarningFrame,
    ObuOutputDecoder,
    ObuStatusFrame,
    VehicleFrameEncoder,
    load_dbc,
)
from obu.wire.packet import VERSION, Packet, encode_packet
from tests.replay.jam_profile import jam_profile

DB = load_dbc()
CONFIG = dataclasses.replace(load_obu_config(), wire="jf1")  # the tests hand the node jf1 packets
NONE_UP, NONE_DOWN = (JamWarningFrame(front=f, state=0, front_id=0, distance_m=0.0, time_to_front_s=1023.5,
                                      front_speed_kmh=0.0, position_sd_m=None) for f in (1, 2))


class _Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def buses(request):
    name = f"test-can-node-{request.node.name}"
    vehicle, obu = open_bus("virtual", name), open_bus("virtual", name)
    yield vehicle, obu
    vehicle.shutdown()
    obu.shutdown()


def _run(node, vehicle, obu_bus, steps, drop=lambda t, i: False, radio_packets=None):
    """Send each step's frames (optionally dropping some), let the node handle them, collect its
    output frames decoded, keyed by GNSS time."""
    enc, out_dec = VehicleFrameEncoder(DB), ObuOutputDecoder(DB)
    seen: dict[float, list] = {}
    for t, v, x, c in steps:
        frames = [f for i, f in enumerate(enc.encode_step(t, v, x, c)) if not drop(t, i)]
        send_frames(vehicle, frames)
        for msg in drain(obu_bus):
            sample = node.decoder.feed(msg.arbitration_id, msg.data)
            if sample is None:
                continue
            cycle = node.ingest(sample)
            if cycle:
                node.run_cycle(sample.t_s)
            node.deliver(sample.t_s, (radio_packets or {}).get(sample.t_s, []))
            node.finish(sample.t_s)
        for msg in drain(vehicle):
            frame = out_dec.feed(msg.arbitration_id, msg.data)
            if frame is not None:
                seen.setdefault(t, []).append(frame)
    assert sum(out_dec.rejected.values()) == 0
    return seen


def _events(buf: io.StringIO) -> list[dict]:
    return [json.loads(line) for line in buf.getvalue().splitlines()]


def test_jam_profile_detections_status_and_no_warning_without_messages(buses):
    vehicle, obu_bus = buses
    ev = io.StringIO()
    node = ObuNode(ObuCore(7, CONFIG), obu_bus, NullRadio(), CONFIG, events=ev, wall_stale_timeout_s=0)
    steps = list(jam_profile())
    seen = _run(node, vehicle, obu_bus, steps)
    kinds = [e["kind"] for e in _events(ev)]
    det = [e for e in _events(ev) if e["kind"] == "detection"]
    assert [d["front"] for d in det] == [FrontType.UPSTREAM, FrontType.DOWNSTREAM]
    # the braking phase starts at t = 60 s, the acceleration at t = 136 s
    assert 60.0 < det[0]["t_s"] < 76.0 and 136.0 < det[1]["t_s"] < 161.0
    # no received message -> no prediction -> no warning (own messages are not predicted from):
    # at every communication cycle (even seconds) one JamWarning per front type with state none
    frames = [f for fs in seen.values() for f in fs]
    warnings = {t: [f for f in fs if isinstance(f, JamWarningFrame)] for t, fs in seen.items()}
    assert sorted(t for t, w in warnings.items() if w) == [2.0 * k for k in range(int(steps[-1][0]) // 2 + 1)]
    assert all(w == [NONE_UP, NONE_DOWN] for w in warnings.values() if w)
    status = [f for f in frames if isinstance(f, ObuStatusFrame)]
    # one status per second of GNSS time: t = 0, 1, ..., 201
    t_end = steps[-1][0]
    assert len(status) == int(t_end) + 1
    assert not any(s.stale or s.input_errors for s in status)
    assert status[-1].stored_messages == 2
    assert "sent" in kinds and node.decoder.rejected_total == 0


def _packet_from_opposite(x_sender_m: float, t_s: float, messages: tuple[JamFrontMessage, ...]) -> bytes:
    return encode_packet(Packet(VERSION, 99, 1, x_sender_m, t_s, messages))


def test_jam_warning_from_a_received_message(buses):
    vehicle, obu_bus = buses
    ev = io.StringIO()
    node = ObuNode(ObuCore(7, CONFIG), obu_bus, NullRadio(), CONFIG, events=ev, wall_stale_timeout_s=0)
    # own vehicle at 30 m/s from x = 1000; an upstream front reported at x = 4000, t = 1 s
    steps = [(0.5 * k, 30.0, 1000.0 + 15.0 * k, 0) for k in range(13)]
    msg = JamFrontMessage(origin_id=42, seq=0, front=FrontType.UPSTREAM, carriageway=0, x_m=4000.0, t_s=1.0)
    packets = {2.5: [_packet_from_opposite(1080.0, 2.0, (msg,))]}
    seen = _run(node, vehicle, obu_bus, steps, radio_packets=packets)
    warnings = {t: [f for f in fs if isinstance(f, JamWarningFrame)] for t, fs in seen.items()}
    warnings = {t: w for t, w in warnings.items() if w}
    # a frame per front type every cycle; received at 2.5 s, so none until the prediction at the
    # next cycle t = 4 s, active from then on with front id 1
    assert sorted(warnings) == [0.0, 2.0, 4.0, 6.0]
    assert warnings[0.0] == warnings[2.0] == [NONE_UP, NONE_DOWN]
    # at t = 4: own x = 1120; a standing front at 4000: gap 2880 m, 96 s at 30 m/s
    assert warnings[4.0] == [JamWarningFrame(front=1, state=1, front_id=1, distance_m=2880.0,
                                             time_to_front_s=96.0, front_speed_kmh=0.0, position_sd_m=None),
                             NONE_DOWN]
    # two seconds later: 60 m closer, 2 s less
    assert warnings[6.0][0].distance_m == 2820.0 and warnings[6.0][0].time_to_front_s == 94.0
    assert (warnings[6.0][0].state, warnings[6.0][0].front_id) == (1, 1)
    kinds = [e["kind"] for e in _events(ev)]
    assert kinds.count("received") == 1 and kinds.count("prediction") == 1
    changes = [(e["t_s"], e["front"], e["front_id"], e["state"])
               for e in _events(ev) if e["kind"] == "warning"]
    assert changes == [(4.0, 1, 1, "active")]


def test_warning_values_by_hand():
    class P:
        x_ref_m, t_ref_s, c_mps = 5000.0, 100.0, -15.0 / 3.6  # a front moving towards -x

    # carriageway 0 at x = 3000, t = 100, 25 m/s: gap 2000; closing 25 + 4.1667 -> 68.57 s
    d, t, c = warning_values(P, 100.0, 3000.0, 25.0, 0)
    assert c == pytest.approx(-15.0)
    assert t == pytest.approx(2000.0 / (25.0 + 15.0 / 3.6))
    assert d == pytest.approx(25.0 * t)
    # on carriageway 1 the same front moves with the traffic (+15 km/h in the driving direction)
    # and lies behind a vehicle at x = 3000: negative gap, never met
    d, t, c = warning_values(P, 100.0, 3000.0, 25.0, 1)
    assert c == pytest.approx(15.0) and d == pytest.approx(-2000.0) and t == float("inf")


def test_stale_speed_reported_and_recovered(buses):
    vehicle, obu_bus = buses
    ev = io.StringIO()
    node = ObuNode(ObuCore(7, CONFIG), obu_bus, NullRadio(), CONFIG, events=ev, wall_stale_timeout_s=0)
    steps = list(jam_profile())

    # speed frames (index 0) missing for 30 s in the free-flow phase, t in (20, 50]
    def drop(t, i):
        return i == 0 and 20.0 < t <= 50.0

    seen = _run(node, vehicle, obu_bus, steps, drop=drop)
    status = {t: f for t, fs in seen.items() for f in fs if isinstance(f, ObuStatusFrame)}
    stale_times = [t for t, s in status.items() if s.speed_stale]
    # last good speed at 20.0; stale once older than 1.0 s: first status second is 22; the first
    # speed frame back (50.5) is a counter jump, the next (51.0) is good: last stale status at 50
    assert stale_times == [float(t) for t in range(22, 51)]
    assert not status[53.0].stale  # the first frame after the gap counts as a jump, then good
    faults = [e for e in _events(ev) if e["kind"] == "fault"]
    assert [(f["stale"]) for f in faults] == [True, False]
    assert faults[0]["t_s"] == 21.5
    # detection resumes: the jam is still detected after the outage
    det = [e for e in _events(ev) if e["kind"] == "detection"]
    assert [d["front"] for d in det] == [1, 2]
    assert node.decoder.rejected["counter_jump"] == 1


def test_wall_clock_time_stale(buses):
    vehicle, obu_bus = buses
    clock = _Clock()
    ev = io.StringIO()
    node = ObuNode(ObuCore(7, CONFIG), obu_bus, NullRadio(), CONFIG, events=ev, monotonic=clock)
    enc, out_dec = VehicleFrameEncoder(DB), ObuOutputDecoder(DB)
    for k in range(4):
        send_frames(vehicle, enc.encode_step(0.5 * k, 20.0, 10.0 * k, 0))
        for msg in drain(obu_bus):
            node.handle_frame(msg)
        clock.now += 0.05
    drain(vehicle)
    clock.now += CONFIG.stale_timeout_s * 0.9
    node.check_wall_clock()
    assert not node.stale and drain(vehicle) == []
    clock.now += CONFIG.stale_timeout_s * 0.2
    node.check_wall_clock()
    frames = [out_dec.feed(m.arbitration_id, m.data) for m in drain(vehicle)]
    assert node.stale and frames == [ObuStatusFrame(speed_stale=False, position_stale=False, time_stale=True,
                                                    input_errors=False, stored_messages=0, rejected_frames=0)]
    assert [(e["kind"], e.get("stale"), e["t_s"]) for e in _events(ev) if e["kind"] != "sent"] == [
        ("fault", True, 1.5)]
    # frames return: stale clears at the first sample
    send_frames(vehicle, enc.encode_step(5.0, 20.0, 100.0, 0))
    for msg in drain(obu_bus):
        node.handle_frame(msg)
    assert not node.stale and not node.time_stale
    assert [(e["kind"], e["stale"]) for e in _events(ev) if e["kind"] == "fault"] == [("fault", True),
                                                                                     ("fault", False)]


def test_bad_frames_counted_in_status(buses):
    vehicle, obu_bus = buses
    node = ObuNode(ObuCore(7, CONFIG), obu_bus, NullRadio(), CONFIG, wall_stale_timeout_s=0)
    enc, out_dec = VehicleFrameEncoder(DB), ObuOutputDecoder(DB)
    frames = enc.encode_step(0.0, 20.0, 10.0, 0)
    bad = [(frames[0][0], frames[0][1][:3]), (0x123, b"\x01"), *frames]
    send_frames(vehicle, bad)
    for msg in drain(obu_bus):
        node.handle_frame(msg)
    out = [out_dec.feed(m.arbitration_id, m.data) for m in drain(vehicle)]
    # t = 0 is a communication cycle: the (none) warnings, then the status
    assert out == [NONE_UP, NONE_DOWN,
                   ObuStatusFrame(speed_stale=False, position_stale=False, time_stale=False,
                                  input_errors=True, stored_messages=0, rejected_frames=1)]
    assert node.decoder.ignored == 1


def test_obu_run_cli_refuses_bad_bus_and_config(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent.parent
    base = [sys.executable, "-m", "obu", "run", "--station-id", "1", "--events", str(tmp_path / "e.jsonl")]
    # a unicast address is refused before any socket opens (buses are multicast with hop_limit=0 only)
    r = subprocess.run([*base, "--can-interface", "udp_multicast", "--can-channel", "10.1.2.3",
                        "--can-port", "50000"], cwd=root, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "IPv4 multicast" in r.stderr
    r = subprocess.run([*base, "--can-interface", "virtual", "--can-channel", "x",
                        "--set", "can.stale_timeout_s=-1"],
                       cwd=root, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "stale_timeout_s" in r.stderr
    assert not (tmp_path / "e.jsonl").exists() or (tmp_path / "e.jsonl").read_text() == ""


def test_obu_run_cli_refuses_bad_output_paths(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent.parent
    base = [sys.executable, "-m", "obu", "run", "--station-id", "1", "--can-interface", "virtual",
            "--can-channel", "x"]
    r = subprocess.run([*base, "--events", str(tmp_path / "e.jsonl"), "--can-log", str(tmp_path / "bus.txt")],
                       cwd=root, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "cannot record the bus" in r.stderr
    (tmp_path / "file").write_text("")
    r = subprocess.run([*base, "--events", str(tmp_path / "file" / "e.jsonl")],
                       cwd=root, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "cannot open the event log" in r.stderr


def test_out_bus_takes_the_writes_and_the_input_bus_only_the_reads(request):
    name = f"test-can-node-out-{request.node.name}"
    vehicle, obu_in = open_bus("virtual", f"{name}-in"), open_bus("virtual", f"{name}-in")
    obu_out, reader = open_bus("virtual", f"{name}-out"), open_bus("virtual", f"{name}-out")
    try:
        ev = io.StringIO()
        node = ObuNode(ObuCore(7, CONFIG), obu_in, NullRadio(), CONFIG, events=ev, out_bus=obu_out,
                       wall_stale_timeout_s=0)
        # 30 m/s from x = 1000, an upstream front reported at x = 4000 (as in the test above)
        steps = [(0.5 * k, 30.0, 1000.0 + 15.0 * k, 0) for k in range(13)]
        msg = JamFrontMessage(origin_id=42, seq=0, front=FrontType.UPSTREAM, carriageway=0, x_m=4000.0,
                              t_s=1.0)
        packets = {2.5: [_packet_from_opposite(1080.0, 2.0, (msg,))]}
        enc, out_dec = VehicleFrameEncoder(DB), ObuOutputDecoder(DB)
        for t, v, x, c in steps:
            send_frames(vehicle, enc.encode_step(t, v, x, c))
            for m in drain(obu_in):
                sample = node.decoder.feed(m.arbitration_id, m.data)
                if sample is None:
                    continue
                if node.ingest(sample):
                    node.run_cycle(sample.t_s)
                node.deliver(sample.t_s, packets.get(sample.t_s, []))
                node.finish(sample.t_s)
        frames = [out_dec.feed(m.arbitration_id, m.data) for m in drain(reader)]
        assert not drain(vehicle) and not drain(obu_in)  # nothing written on the input bus
        assert sum(out_dec.rejected.values()) == 0 and None not in frames
        status = [f for f in frames if isinstance(f, ObuStatusFrame)]
        warnings = [f for f in frames if isinstance(f, JamWarningFrame) and f.state == 1]
        assert len(status) == 7  # t = 0, 1, ..., 6 s
        # first prediction at the cycle t = 4 s, then t = 6 s: 2880 m / 96 s, then 2820 m / 94 s
        assert [(w.distance_m, w.time_to_front_s) for w in warnings] == [(2880.0, 96.0), (2820.0, 94.0)]
        assert node.frames_out == len(frames) and node.outbox == []
    finally:
        for b in (vehicle, obu_in, obu_out, reader):
            b.shutdown()


def test_a_simulated_bus_takes_only_the_arguments_given(monkeypatch) -> None:
    # python-can merges a user's configuration (CAN_CONFIG, ~/.canrc) into a bus's arguments: a
    # receive queue of one frame there would drop a station's frames on the rig's buses
    monkeypatch.setenv("CAN_CONFIG", '{"rx_queue_size": 1}')
    gc.collect()
    tx, rx = open_bus("virtual", "test-args-only"), open_bus("virtual", "test-args-only")
    try:
        for i in range(3):
            tx.send(can.Message(arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False),
                    timeout=0.5)  # (with that queue, the second frame's send would wait on a full one)
        got = [rx.recv(timeout=1.0) for _ in range(3)]
        assert [m.arbitration_id for m in got if m is not None] == [0x100, 0x101, 0x102]
    finally:
        tx.shutdown()
        rx.shutdown()
    # and the configuration's file parsers (reference cycles, one pile per bus) are not made
    assert gc.collect() < 10
