"""HIL: a real ``obu run`` process on udp_multicast, driven by this harness over a real bus.

The harness runs in the test session's private network namespace (the ``private_netns`` fixture
of tests/conftest.py) when that works here, else on the host with hop_limit=0; either way nothing
leaves the machine. It is this module's ``__main__``: ``python -m tests.hil.test_can_obu_process
SCENARIO BASE_PORT DIR`` prints one JSON object as its last line, which the tests assert on.

Timing assertions use GNSS time, read from the OBU's own ``--can-log`` (frames in and out in the
order the OBU handled them), never the wall clock.
"""

from __future__ import annotations

import itertools
import json
import os
import random
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from tests.procs import terminate

if TYPE_CHECKING:
    import can

    from obu.wire.canframes import ObuOutputDecoder, VehicleFrameEncoder

ROOT = Path(__file__).resolve().parent.parent.parent
STATION = 7
OTHER = 99  # the scripted vehicle on the opposite carriageway
V_FREE_MPS = 120.0 / 3.6
X_START_M = 1000.0
PRE_STEPS = 240  # 120 s of free flow before the jam profile: OBU start-up, EMA settled
STEP_PAUSE_S = 0.002
RELAY_AFTER_S = 8.0  # GNSS time from the OBU's first answer to the first relayed packet
JAM_WARNING_ID = 0x310

# paced: on the wall clock, so `make test` runs it alone; private_netns: tests/conftest.py
pytestmark = [pytest.mark.hil, pytest.mark.paced, pytest.mark.usefixtures("private_netns")]


def run_harness(scenario: str, tmp_path: Path) -> dict[str, Any]:
    base_port = random.randint(40000, 59000)  # other engineers run tests at the same time
    cmd = [sys.executable, "-m", "tests.hil.test_can_obu_process", scenario, str(base_port), str(tmp_path)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, f"harness failed:\n{r.stdout[-3000:]}\n{r.stderr[-5000:]}"
    return json.loads(r.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------- harness (in the namespace)
def _timeline() -> list[tuple[float, float, float, int]]:
    from tests.replay.jam_profile import jam_profile

    pre = [(0.5 * k, V_FREE_MPS, X_START_M + V_FREE_MPS * 0.5 * k, 0) for k in range(PRE_STEPS)]
    t0 = 0.5 * PRE_STEPS
    return pre + list(jam_profile(t0_s=t0, x0_m=X_START_M + V_FREE_MPS * t0))


def _frames_by_gnss_time(log_path: Path) -> list[tuple[float, str, Any, str]]:
    """(GNSS time of the step, message name, decoded frame, data in hex) for every OBU frame in the
    OBU's log."""
    from obu.io.canlog import LogFrames
    from obu.wire.canframes import ObuOutputDecoder, VehicleInputDecoder

    vin, out = VehicleInputDecoder(), ObuOutputDecoder()
    t = -1.0
    rows = []
    for m in LogFrames(log_path):
        if m.arbitration_id in out.ids:
            f = out.feed(m.arbitration_id, bytes(m.data))
            if f is not None:
                rows.append((t, type(f).__name__, f, bytes(m.data).hex()))
        else:
            s = vin.feed(m.arbitration_id, bytes(m.data))
            if s is not None:
                t = s.t_s
    return rows


def _send_garbage(group: str, port: int) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)  # never leaves the host
        sock.sendto(b"\x93not a python-can frame", (group, port))


@dataclass
class _Vehicle:
    """The harness on the bus: sends the vehicle's frames of a step (with the scenario's faults) and
    keeps what it hears of the OBU, with the GNSS time of the step at which it came back."""

    scenario: str
    group: str
    port: int
    bus: can.BusABC
    enc: VehicleFrameEncoder
    dec: ObuOutputDecoder
    received: list[tuple[float, Any]] = field(default_factory=list)
    raw_warnings: list[str] = field(default_factory=list)  # the JamWarning frames heard, in hex, in order

    def heard(self, msgs: list[Any]) -> list[Any]:
        self.raw_warnings.extend(bytes(m.data).hex() for m in msgs if m.arbitration_id == JAM_WARNING_ID)
        return [f for f in (self.dec.feed(m.arbitration_id, bytes(m.data)) for m in msgs) if f is not None]

    def listen(self, t: float) -> list[Any]:
        from obu.io.canio import drain

        # our own frames come back too (multicast loop); the decoder ignores them
        got = self.heard(drain(self.bus))
        self.received += [(t, f) for f in got]
        return got

    def send_step(self, t: float, v: float, x: float, c: int) -> None:
        import can

        frames = self.enc.encode_step(t, v, x, c)
        if self.scenario == "stale" and 0.5 * PRE_STEPS + 80.0 < t <= 0.5 * PRE_STEPS + 100.0:
            frames = frames[1:]  # the speed frame is missing for 20 s of GNSS time
        if self.scenario == "stale" and t == 0.5 * PRE_STEPS + 10.0:
            # bad input of two kinds: a datagram that is no CAN frame at all, a frame with a bad CRC
            _send_garbage(self.group, self.port)
            bad = bytearray(frames[0][1])
            bad[0] ^= 0x5A
            self.bus.send(can.Message(arbitration_id=frames[0][0], data=bytes(bad), is_extended_id=False))
        for arbitration_id, data in frames:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def stale_pause(self, t: float, result: dict[str, Any]) -> None:
        """The vehicle stops sending anything for three stale timeouts (wall clock)."""
        from obu.io.canio import drain
        from obu.wire.canframes import ObuStatusFrame

        stale_seen_after_s = None
        t_pause = time.monotonic()
        while time.monotonic() - t_pause < 3.0:
            for f in self.heard(drain(self.bus)):
                self.received.append((t, f))
                if isinstance(f, ObuStatusFrame) and f.time_stale and stale_seen_after_s is None:
                    stale_seen_after_s = time.monotonic() - t_pause
            time.sleep(0.01)
        result["pause_time_stale_statuses"] = sum(
            1 for tt, f in self.received if tt == t and isinstance(f, ObuStatusFrame) and f.time_stale)
        result["time_stale_seen_after_s"] = stale_seen_after_s  # information only


def _relayed_block(x_jam_m: float) -> tuple[Any, Any]:
    """The OBU's wire (config/obu.toml) and a block with origin 42's front record, which OTHER relays."""
    from obu.core.model import FrontType, JamFrontMessage
    from obu.io.configfile import load_obu_config
    from obu.wire.ivc import OwnState, wire_of

    msg = JamFrontMessage(origin_id=42, seq=0, front=FrontType.UPSTREAM, carriageway=0, x_m=x_jam_m,
                          t_s=5.0)
    wire = wire_of(load_obu_config())
    record = wire.own_record(42, msg, OwnState(5.0, x_jam_m, 0.0, 0), [])[0]
    return wire, wire.block([record])


def _drive(vehicle: _Vehicle, timeline: list[tuple[float, float, float, int]], obu: subprocess.Popen[str],
           other: Any, relay: tuple[Any, Any], result: dict[str, Any]) -> None:
    """Every step of the timeline; slowly until the OBU answers, then at STEP_PAUSE_S."""
    from obu.wire.ivc import OwnState

    wire, block = relay
    t_started = None  # the step at which the OBU was first heard
    pause_done = False
    for k, (t, v, x, c) in enumerate(timeline):
        vehicle.send_step(t, v, x, c)
        if (other is not None and t_started is not None and t_started + RELAY_AFTER_S <= t
                <= t_started + RELAY_AFTER_S + 40.0 and round(t * 2) % 4 == 0):
            # the opposite vehicle passes by and relays the front message every cycle, from a
            # few cycles after the OBU was first heard (so that it reports none first)
            other.publish(wire.broadcast(OTHER, OwnState(t, x + 60.0, 30.0, 1), block, 1), t, x + 60.0, 1)
        got = vehicle.listen(t)
        if got and t_started is None:
            t_started = t
        if t_started is None:
            if k >= PRE_STEPS - 1:
                raise RuntimeError("the OBU never answered during the pre-roll")
            if obu.poll() is not None:
                raise RuntimeError(f"obu run exited early: {obu.stderr.read()[-3000:]}")
            time.sleep(0.05)  # until the OBU answers, pre-roll steps go slowly
        if vehicle.scenario == "stale" and not pause_done and t >= 0.5 * PRE_STEPS + 30.0:
            pause_done = True
            vehicle.stale_pause(t, result)
        time.sleep(STEP_PAUSE_S)



def _bus_result(vehicle: _Vehicle) -> dict[str, Any]:
    from obu.wire.canframes import JamWarningFrame, ObuStatusFrame

    received = vehicle.received
    return {"bus_rejected": dict(vehicle.dec.rejected),
            "bus_warnings": [[f.front, f.state, f.front_id, f.distance_m, f.time_to_front_s,
                              f.front_speed_kmh, f.position_sd_m]
                             for _, f in received if isinstance(f, JamWarningFrame)],
            "bus_raw_warnings": vehicle.raw_warnings,
            "bus_statuses": [[f.speed_stale, f.position_stale, f.time_stale, f.input_errors,
                              f.stored_messages, f.rejected_frames]
                             for _, f in received if isinstance(f, ObuStatusFrame)]}


def _log_result(events_path: Path, obu_log: Path) -> dict[str, Any]:
    events = [json.loads(line) for line in events_path.read_text().splitlines()] \
        if events_path.exists() else []
    rows = _frames_by_gnss_time(obu_log) if obu_log.exists() else []
    return {"events": events,
            "log_warnings": [[t, f.front, f.state, f.front_id, f.distance_m, f.time_to_front_s, raw]
                             for t, name, f, raw in rows if name == "JamWarningFrame"],
            "log_statuses": [[t, f.speed_stale, f.position_stale, f.time_stale]
                             for t, name, f, _ in rows if name == "ObuStatusFrame"]}


def harness(scenario: str, base_port: int, out_dir: Path) -> dict[str, Any]:
    from obu.io.canio import drain, open_bus, udp_endpoint
    from obu.wire.canframes import ObuOutputDecoder, VehicleFrameEncoder

    group, port = udp_endpoint(0, base_port)
    events_path, obu_log = out_dir / "events.jsonl", out_dir / "obu.log"
    bus = open_bus("udp_multicast", group, port=port)
    vehicle = _Vehicle(scenario, group, port, bus, VehicleFrameEncoder(), ObuOutputDecoder())
    router = other = None
    cmd = [sys.executable, "-m", "obu", "run", "--station-id", str(STATION),
           "--can-interface", "udp_multicast", "--can-channel", group, "--can-port", str(port),
           "--events", str(events_path), "--can-log", str(obu_log)]
    timeline = _timeline()
    t_jam_s = 0.5 * PRE_STEPS + 63.0  # where the profile's braking is detected (tests/data replay)
    x_jam_m = next(x for t, _, x, _ in timeline if t == t_jam_s)
    if scenario == "jam":
        from obu.io.radio import Router, open_free_running_radio

        router = Router()
        cmd += ["--radio", "zenoh", "--zenoh-endpoint", router.endpoint]
    obu = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    result: dict[str, Any] = {"scenario": scenario}
    try:
        if router is not None:
            other = open_free_running_radio(router.endpoint, "road", OTHER, 250.0)
        _drive(vehicle, timeline, obu, other, _relayed_block(x_jam_m), result)
        time.sleep(0.3)
        vehicle.received += [(timeline[-1][0], f) for f in vehicle.heard(drain(bus))]
    finally:
        err = terminate(obu)
        if other is not None:
            other.close()
        if router is not None:
            router.close()
        bus.shutdown()
    result.update(returncode=obu.returncode, stderr_tail=err[-2000:], t0_s=0.5 * PRE_STEPS, x_jam_m=x_jam_m,
                  t_jam_s=t_jam_s)
    return result | _bus_result(vehicle) | _log_result(events_path, obu_log)


# ---------------------------------------------------------------------- tests
def _detections(res: dict[str, Any]) -> list[tuple[int, float]]:
    return [(e["front"], e["t_s"]) for e in res["events"] if e["kind"] == "detection"]


@pytest.fixture(scope="module")
def jam_run(tmp_path_factory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("obu-jam")
    return run_harness("jam", out), out


def test_obu_process_detects_the_jam_and_warns_on_the_bus(jam_run, tmp_path):
    res, run_dir = jam_run
    assert res["returncode"] == 0, res["stderr_tail"]
    t0 = res["t0_s"]
    det = _detections(res)
    # the OBU crosses the jam: upstream front when braking, downstream front when accelerating
    # at the profile's own times (tests/replay/test_can_replay.py): the free-flow pre-roll does not
    # move the EMA, whatever number of its steps the OBU heard
    assert det == [(1, t0 + 63.0), (2, t0 + 139.5)]
    # active JamWarning frames on the bus: upstream front from the relayed message (a standing
    # front: one message); the downstream front is never predicted (own messages are not used)
    active = [w for w in res["bus_warnings"] if w[1] == 1]
    assert active and all(w[0] == 1 and w[5] == 0.0 and w[6] is None for w in active)
    assert all(w[1:3] == [0, 0] for w in res["bus_warnings"] if w[0] == 2)
    # in the OBU's log: warnings at communication cycles (even seconds) before it reaches the front;
    # the distance shrinks with the own travel (120 km/h: 66.7 m per cycle)
    lw = [w for w in res["log_warnings"] if w[0] < res["t_jam_s"] and w[2] == 1]
    assert len(lw) >= 5 and all(round(w[0] * 1000) % 2000 == 0 for w in res["log_warnings"])
    first = lw[0]
    x_own = 1000.0 + (120.0 / 3.6) * first[0]
    # DistanceToFront is rounded to 1 m, TimeToFront to 0.5 s; the position on CAN to 1 mm
    assert first[4] == pytest.approx(res["x_jam_m"] - x_own, abs=0.5 + 0.001)
    assert first[5] == pytest.approx((res["x_jam_m"] - x_own) / (120.0 / 3.6), abs=0.25 + 0.001)
    dists = [w[4] for w in lw]
    assert all(a > b for a, b in itertools.pairwise(dists))
    # a detection event was logged after the warnings began (the warning came first)
    assert lw[0][0] < det[0][1]
    kinds = {e["kind"] for e in res["events"]}
    assert {"received", "prediction", "detection", "sent", "warning"} <= kinds
    assert res["bus_rejected"] == {}
    # obu replay of the process's own recording gives the same detections as the live run
    from obu.io.configfile import load_obu_config
    from obu.io.replay import replay_log

    out = tmp_path / "replayed.jsonl"
    with out.open("w") as f:
        replay_log(run_dir / "obu.log", load_obu_config(), station_id=STATION, events=f)
    replay_det = [json.loads(line) for line in out.read_text().splitlines()]
    live_det = [e for e in res["events"] if e["kind"] == "detection"]
    assert [e for e in replay_det if e["kind"] == "detection"] == live_det


def test_obu_process_warning_lifecycle_on_the_bus(jam_run):
    """Through the jam and past it: none before the first message, active with a distance that
    does not grow while the supporting messages stay the same, cleared after the front for
    exactly CLEARED_CYCLES cycles, none after. Frames decoded with cantools from the DBC alone."""
    import cantools

    from obu.core.warning import CLEARED_CYCLES

    res, _ = jam_run
    assert res["returncode"] == 0, res["stderr_tail"]
    db = cantools.database.load_file(str(ROOT / "config" / "vehicle.dbc"))
    bus = [db.decode_message(JAM_WARNING_ID, bytes.fromhex(h), decode_choices=False)
           for h in res["bus_raw_warnings"]]
    # the frames heard on the bus are the ones the OBU logged as written, in that order (the
    # harness may stop listening a step or two before the OBU's last frames)
    logged = res["log_warnings"]
    assert len(bus) >= len(logged) - 4 and res["bus_raw_warnings"] == [w[6] for w in logged[:len(bus)]]
    times = [w[0] for w in logged[:len(bus)]]
    # one frame per front type every cycle, upstream first; the downstream one always none
    assert [f["FrontType"] for f in bus] == [1, 2] * (len(bus) // 2)
    assert all(times[k] == times[k + 1] for k in range(0, len(bus) - 1, 2))
    assert all((f["State"], f["FrontId"]) == (0, 0) for f in bus[1::2])
    up = list(zip(times[0::2], bus[0::2], strict=True))
    assert all(b - a == 2.0 for a, b in itertools.pairwise(t for t, _ in up))  # no cycle missing
    states = [f["State"] for _, f in up]
    # none until the first relayed message arrives (before the next cycle), then active
    t_first_rx = min(e["t_s"] for e in res["events"] if e["kind"] == "received")
    n_none = states.index(1)
    assert n_none >= 1 and all(s == 0 for s in states[:n_none])
    assert up[n_none - 1][0] <= t_first_rx < up[n_none][0]
    # active, one front id, while the vehicle approaches the (standing) front at x_jam
    n_active = states.index(2) - n_none
    active = up[n_none:n_none + n_active]
    assert all(f["State"] == 1 and f["FrontId"] == 1 for _, f in active)
    # every prediction rests on the one relayed message: the distance never grows
    assert {tuple(map(tuple, e["keys"])) for e in res["events"] if e["kind"] == "prediction"} == {((42, 0),)}
    dists = [f["DistanceToFront"] for _, f in active]
    assert all(b <= a for a, b in itertools.pairwise(dists)) and dists[0] > dists[-1]
    # the vehicle is at x_jam at t_jam (an odd second, so gap 0 was never a cycle): the last active
    # cycle is t_jam - 1, the first cleared one t_jam + 1
    t_jam = res["t_jam_s"]
    assert active[-1][0] == t_jam - 1.0 and up[n_none + n_active][0] == t_jam + 1.0
    cleared = states[n_none + n_active:]
    assert cleared[:CLEARED_CYCLES] == [2] * CLEARED_CYCLES
    assert all(f["FrontId"] == 1 for _, f in up[n_none + n_active:n_none + n_active + CLEARED_CYCLES])
    # then none, to the end of the run (well past the downstream front)
    after = up[n_none + n_active + CLEARED_CYCLES:]
    assert len(after) >= 10 and all((f["State"], f["FrontId"]) == (0, 0) for _, f in after)
    assert all((f["DistanceToFront"], f["TimeToFront"], f["PositionSigma"]) == (0, 1023.5, 510)
               for _, f in after)
    # the event log has each change of state, at those cycles
    changes = [(e["t_s"], e["front"], e["front_id"], e["state"], e["reason"])
               for e in res["events"] if e["kind"] == "warning"]
    assert changes == [(up[n_none][0], 1, 1, "active", "prediction"),
                       (t_jam + 1.0, 1, 1, "cleared", "passed"),
                       (t_jam + 1.0 + 2.0 * CLEARED_CYCLES, 1, 1, "none", "cleared_sent")]


def test_obu_process_stale_input_reported_and_recovered(tmp_path):
    res = run_harness("stale", tmp_path)
    assert res["returncode"] == 0, res["stderr_tail"]
    t0 = res["t0_s"]
    # 1) all frames stop (wall clock): the status frame reports TimeStale during the pause
    assert res["pause_time_stale_statuses"] >= 1
    statuses = res["bus_statuses"]
    assert any(s[2] for s in statuses) and not statuses[-1][2]
    # 2) speed frames missing in (t0+80, t0+100] GNSS time: SpeedStale within the timeout
    # last good speed at t0+80, stale once older than 1 s (stale_timeout_s): first status second
    # t0+82; the first speed frame back (t0+100.5) is a counter jump, the next one is good
    speed_stale_t = [s[0] for s in res["log_statuses"] if s[1]]
    assert speed_stale_t == [t0 + k for k in range(82, 101)], res["log_statuses"]
    # fault events: wall-clock outage and speed outage, each followed by recovery
    faults = [e["stale"] for e in res["events"] if e["kind"] == "fault"]
    assert faults == [True, False, True, False]
    # detection resumes after both outages: the downstream front is still detected
    det = _detections(res)
    assert [f for f, _ in det] == [1, 2]
    assert det[1][1] > t0 + 101.0
    # bad input was counted, not fatal: the undecodable datagram, the bad CRC, the counter jump
    # after the speed outage; the process ran to the end and exited cleanly
    last = statuses[-1]
    assert last[3] is True and last[5] == 3


if __name__ == "__main__":
    import logging

    logging.basicConfig(level=logging.WARNING)
    scenario_, port_, dir_ = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    out = harness(scenario_, port_, dir_)
    sys.stdout.write(json.dumps(out) + "\n")
