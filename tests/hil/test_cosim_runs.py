"""Multi-process co-simulation on real buses (udp_multicast CAN, zenoh on loopback).

The paper scenario, shortened with overrides (2 km road, 100 s, 10 % equipped so that a short run
has detections, predictions and many receptions). Each test uses its own random ports.
"""

from __future__ import annotations

import json
import os
import random
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from obu.io.canio import UDP_HOP_LIMIT
from obu.io.configfile import load_obu_config
from simbridge import cosim
from simbridge.inprocess import run_inprocess
from simbridge.recorder import read_trajectories, trajectory_arrays
from simbridge.scenario import SCENARIO_DIR, load_scenario

# every udp_multicast bus in this file is opened by obu.canio with hop_limit=UDP_HOP_LIMIT:
# multicast TTL 0, nothing leaves this machine
assert UDP_HOP_LIMIT == 0

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=100",
         "equipment.alpha=0.1"]


def _ports() -> list[str]:
    return [f"cosim.router_port={random.randint(20000, 29999)}",
            "cosim.can_base_port=0"]


def _scenario(*extra: str):
    return load_scenario(SCENARIO_DIR / "paper.toml", [*SHORT, *_ports(), *extra])


def _logs(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


def _events(run_dir: Path) -> dict[int, list[dict]]:
    out = {}
    for name, data in _logs(run_dir).items():
        out[int(name[4:-6])] = [json.loads(line) for line in data.decode().splitlines()]
    return out


def _faults(run_dir: Path) -> list[dict]:
    return json.loads((run_dir / "cosim.json").read_text())["faults"]


@pytest.fixture(scope="module")
def inprocess_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("inprocess")
    run_inprocess(_scenario(), out, progress=False)
    return out


@pytest.fixture(scope="module")
def process_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("process")
    result = cosim.run_process(_scenario(), out, progress=False)
    return out, result


def test_process_twice_fleet_and_inprocess_give_identical_event_logs(tmp_path, inprocess_run, process_run):
    first, result = process_run
    second = tmp_path / "second"
    cosim.run_process(_scenario(), second, progress=False)
    fleet = tmp_path / "fleet"
    cosim.run_fleet(_scenario("cosim.fleet_hosts=2"), fleet, progress=False)
    ref = _logs(inprocess_run)
    kinds = {e["kind"] for evs in _events(inprocess_run).values() for e in evs}
    assert len(ref) >= 10 and {"received", "detection", "prediction", "sent"} <= kinds  # not vacuous
    for run in (first, second, fleet):
        assert _faults(run) == []
        logs = _logs(run)
        assert logs.keys() == ref.keys()
        for name in ref:
            assert logs[name] == ref[name], f"{run.name}/{name} differs from the in-process log"
    assert result.counters["obus_started"] == len(ref) and result.counters["cycles"] > 0
    for name in ("run.json", "trajectories.parquet", "cosim.json"):
        assert (first / name).is_file()


def test_range_rule_against_trajectories(process_run):
    """No packet accepted from beyond range; every packet from a sender in range (other carriageway,
    the only one the core keeps) received, judged with the recorded true positions."""
    run, _ = process_run
    range_m = load_obu_config().range_m
    tr = trajectory_arrays(read_trajectories(run))
    pos = {(round(t * 1000), int(v)): (float(x), int(c))
           for t, v, x, c in zip(tr["t_s"], tr["vid"], tr["x_m"], tr["carriageway"], strict=True)}
    events = _events(run)
    sent: dict[int, set[int]] = {}
    received: set[tuple[int, int, int]] = set()
    for vid, evs in events.items():
        for e in evs:
            t_ms = round(e["t_s"] * 1000)
            if e["kind"] == "sent":
                sent.setdefault(t_ms, set()).add(vid)
            elif e["kind"] == "received":
                received.add((t_ms, vid, e["sender_id"]))
    tol = 0.01  # CAN position quantum is 1 mm
    in_range_pairs = 0
    for t_ms, stations in sent.items():
        for r in stations:
            xr, cr = pos[(t_ms, r)]
            for s in stations:
                if s == r:
                    continue
                xs, cs = pos[(t_ms, s)]
                d = abs(xs - xr)
                if cs != cr and d <= range_m - tol:
                    in_range_pairs += 1
                    assert (t_ms, r, s) in received, f"t={t_ms} ms: {r} missed {s} at {d:.1f} m"
                if d > range_m + tol:
                    assert (t_ms, r, s) not in received, f"t={t_ms} ms: {r} accepted {s} at {d:.1f} m"
    assert in_range_pairs > 50
    assert all(pos[(t, r)][1] != pos[(t, s)][1] for t, r, s in received)


def _run_in_thread(scenario, out: Path, **kw) -> tuple[cosim.Bridge, threading.Thread, dict]:
    bridge = cosim.Bridge(scenario, out, fleet=kw.pop("fleet", False), progress=False)
    box: dict = {}

    def target() -> None:
        try:
            box["result"] = bridge.run()
        except BaseException as exc:  # surfaced by the test
            box["error"] = exc

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return bridge, th, box


def _wait(cond, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.01)


def _kill_one_obu(bridge: cosim.Bridge, at_t_s: float) -> int:
    _wait(lambda: getattr(bridge, "t_s", 0.0) >= at_t_s and len(bridge.station_host) >= 3, 60)
    vid = sorted(bridge.station_host)[1]
    host = bridge.hosts[bridge.station_host[vid]]
    os.kill(host.proc.pid, signal.SIGKILL)
    return vid


@pytest.mark.parametrize("restart", [False, True])
def test_obu_killed_mid_run(tmp_path, restart):
    sc = _scenario(f"cosim.restart_killed={'true' if restart else 'false'}")
    bridge, th, box = _run_in_thread(sc, tmp_path)
    killed = _kill_one_obu(bridge, 40.0)
    th.join(120)
    assert not th.is_alive() and "error" not in box
    faults = _faults(tmp_path)
    died = [f for f in faults if f["kind"] == "host_died"]
    assert len(died) == 1 and died[0]["stations"] == [killed]
    assert box["result"].counters["obus_killed"] == 1
    assert box["result"].counters["obus_restarted"] == (1 if restart else 0)
    # every other OBU's log is complete: one "sent" per communication cycle while it was on the road
    tr = trajectory_arrays(read_trajectories(tmp_path))
    events = _events(tmp_path)
    t_end = max(e["t_s"] for evs in events.values() for e in evs)
    for vid, evs in events.items():
        times = tr["t_s"][(tr["vid"] == vid)]
        first, last = times.min(), times.max()
        cycles = [t for t in np.arange(np.ceil(first / 2) * 2, min(last, t_end) + 1e-9, 2.0)]
        sent = [e["t_s"] for e in evs if e["kind"] == "sent"]
        if vid == killed and not restart:
            assert len(sent) < len(cycles)
            continue
        if vid == killed:  # restarted: it was silent for at most a cycle or two, then sends again
            assert sent[-1] >= cycles[-1] - 2.0
            continue
        # the last recorded second may not be a full cycle: allow one
        assert abs(len(sent) - len(cycles)) <= 1, f"OBU {vid}: {len(sent)} sent, {len(cycles)} cycles"


@pytest.mark.parametrize("fleet", [False, True])
def test_garbage_on_an_ivc_key_is_rejected_and_the_obus_keep_running(tmp_path, fleet):

    from obu.io.radio import open_client
    from obu.wire import keyspace as ks

    sc = _scenario("traffic.duration_s=60")
    bridge, th, box = _run_in_thread(sc, tmp_path, fleet=fleet)
    _wait(lambda: getattr(bridge, "t_s", 0.0) >= 20.0 and len(bridge.station_host) >= 2, 60)
    session = open_client(bridge.router.endpoint)
    try:
        for cell in range(0, 9):
            for cw in (0, 1):
                session.put(ks.ivc_key(bridge.settings.road, cw, cell, 999_999), b"\x00 not a packet")
        session.put(f"ivc/{bridge.settings.road}/0/1/notanumber", b"bad key")
        # garbage control messages both ways: counted and dropped, the run goes on
        session.put(ks.up_key(bridge.run_id, "intruder"), b"\xc1junk")
        for hid in list(bridge.hosts):
            session.put(ks.down_key(bridge.run_id, hid), b"\x93\x01junk")
        t_garbage = bridge.t_s
    finally:
        session.close()
    th.join(120)
    assert not th.is_alive() and "error" not in box
    events = _events(tmp_path)
    rejected = {vid: [e for e in evs if e["kind"] == "rejected"] for vid, evs in events.items()}
    hit = [vid for vid, r in rejected.items() if r]
    assert hit, "no OBU logged the garbage packet"
    for vid in hit:
        assert all(e["reason"].startswith("packet:") for e in rejected[vid])
        later = [e for e in events[vid] if e["kind"] == "sent" and e["t_s"] > t_garbage + 4.0]
        assert later, f"OBU {vid} stopped after the garbage packet"
    assert _faults(tmp_path) == []
    counters = box["result"].counters
    assert (counters["control_refused"], counters["bad_messages"]) == (1, 0)  # no seal: refused


@pytest.mark.paced
def test_realtime_mode_paces_the_same_loop_and_reports_lag(tmp_path):
    dur = ["traffic.duration_s=30"]
    ref = tmp_path / "ref"
    run_inprocess(_scenario(*dur), ref, progress=False)
    out = tmp_path / "rt"
    factor = 10  # 30 s at 10x: 3 s paced, more than the lockstep loop needs unpaced (~1 s)
    result = cosim.run_process(_scenario(*dur, "cosim.mode=\"realtime\"", f"cosim.realtime_factor={factor}"),
                               out, progress=False)
    info = json.loads((out / "cosim.json").read_text())
    rt = info["realtime"]
    assert rt["periods"] == result.counters["steps"] == 120
    # paced: at least (nearly) simulated time / factor; no upper bound, the machine is noisy
    assert result.wall_s >= 0.9 * 30.0 / factor
    assert info["settings"]["mode"] == "realtime"
    assert _logs(out) == _logs(ref) and _logs(ref)


def test_a_host_that_cannot_start_is_a_clear_error_not_a_hang(tmp_path):
    bridge = cosim.Bridge(_scenario("cosim.ready_timeout_s=2.0"), tmp_path, fleet=False, progress=False)
    bridge.python = "/bin/false"  # every OBU process exits at once
    with pytest.raises(cosim.CosimError, match="no OBU host came up"):
        bridge.run()
    assert bridge.counters["hosts_started"] <= bridge.settings.warm_pool + 3
    assert all(h.proc.poll() is not None for h in bridge.hosts.values())
