"""simbridge reads back what the OBUs write, on a separate output bus per vehicle (as on a HIL
rig): ``DIR/obu_frames.jsonl``, the counters in ``cosim.json`` and, with ``record_can``, the rx
frames in each vehicle's candump log. A short paper run in process mode (own random ports)."""

from __future__ import annotations

import itertools
import json
import math
import random
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from obu.io.canio import UDP_HOP_LIMIT
from obu.io.canlog import LogFrames
from simbridge import cosim
from simbridge.scenario import SCENARIO_DIR, load_scenario

# every udp_multicast bus in this file is opened by obu.canio with hop_limit=UDP_HOP_LIMIT:
# multicast TTL 0, nothing leaves this machine
assert UDP_HOP_LIMIT == 0

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]
SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=100",
         "equipment.alpha=0.1"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("obu-frames")
    ports = [f"cosim.router_port={random.randint(40000, 44999)}",
             "cosim.can_base_port=0", "cosim.record_can=true"]
    cosim.run_process(load_scenario(SCENARIO_DIR / "paper.toml", [*SHORT, *ports]), out, progress=False)
    return out


def _events(run_dir: Path) -> dict[int, list[dict]]:
    return {int(p.name[4:-6]): [json.loads(line) for line in p.read_text().splitlines()]
            for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


def _frames(run_dir: Path) -> list[dict]:
    lines = (run_dir / "obu_frames.jsonl").read_text().splitlines()
    out = [json.loads(line) for line in lines]
    assert all(line == json.dumps(f, sort_keys=True) for line, f in zip(lines, out, strict=True))
    return out


def test_status_of_every_obu_and_a_warning_for_every_prediction(run_dir):
    events, frames = _events(run_dir), _frames(run_dir)
    info = json.loads((run_dir / "cosim.json").read_text())
    c = info["counters"]
    assert not info["faults"] and c["obu_frames_rejected"] == 0
    assert info["obu_frames_rejected_by_reason"] == {}
    status = [f for f in frames if f["frame"] == "ObuStatus"]
    warnings = [f for f in frames if f["frame"] == "JamWarning"]
    assert len(status) + len(warnings) == len(frames) == c["obu_frames_received"]
    assert (len(status), len(warnings)) == (c["obu_status"], c["jam_warning_frames"])
    by_state = Counter(f["state"] for f in warnings)
    assert (by_state[0], by_state[1], by_state[2]) == (c["jam_warnings_none"], c["jam_warnings"],
                                                       c["jam_warnings_cleared"])
    assert c["obu_status_speed_stale"] == sum(f["speed_stale"] for f in status) == 0
    # every OBU wrote its status (once per second of GNSS time while on the road)
    assert {f["vid"] for f in status} == set(events)
    assert {p.name for p in (run_dir / "can").glob("obu-*.log")} == {f"obu-{v}.log" for v in events}
    # a JamWarning per front type at every communication cycle of every OBU (none included)
    cycles = Counter((vid, e["t_s"]) for vid, evs in events.items() for e in evs if e["kind"] == "sent")
    assert Counter((f["vid"], f["t_s"]) for f in warnings) == Counter({k: 2 * n for k, n in cycles.items()})
    # active warnings exactly for the vehicles whose lifecycle activated one, and at each
    # prediction of an active warning a frame of that front with (quantised to 1 m) distance
    predictions = {vid: [e for e in evs if e["kind"] == "prediction"] for vid, evs in events.items()}
    predictions = {vid: p for vid, p in predictions.items() if p}
    assert predictions, "the short run should predict"
    changes = {vid: [e for e in evs if e["kind"] == "warning"] for vid, evs in events.items()}
    assert {f["vid"] for f in warnings if f["state"] == 1} == {v for v, ch in changes.items() if ch}
    by_step: dict[tuple[int, float, int], dict] = {(f["vid"], f["t_s"], f["front"]): f for f in warnings}
    n_checked = 0
    for vid, preds in predictions.items():
        for p in preds:
            w = by_step[(vid, p["t_s"], p["front"])]
            if w["state"] == 1 and p["d_hat_m"] is not None:
                assert abs(w["distance_m"] - p["d_hat_m"]) <= 0.5 + 1e-9
                n_checked += 1
    assert n_checked > 0
    # each change of state is the state of that cycle's frame; no active frame before the first
    for vid, chs in changes.items():
        for e in chs:
            w = by_step[(vid, e["t_s"], e["front"])]
            assert (w["state"], w["front_id"]) == ({"none": 0, "active": 1, "cleared": 2}[e["state"]],
                                                   0 if e["state"] == "none" else e["front_id"])
        first = min((e["t_s"] for e in chs if e["state"] == "active"), default=math.inf)
        assert all(f["t_s"] >= first for f in warnings if f["vid"] == vid and f["state"] == 1)


def test_candump_logs_hold_both_directions_and_decode(run_dir):
    frames = _frames(run_dir)
    vid = Counter(f["vid"] for f in frames if f["frame"] == "JamWarning").most_common(1)[0][0]
    path = run_dir / "can" / f"obu-{vid}.log"
    msgs = list(LogFrames(path))
    rx = Counter(m.arbitration_id for m in msgs if m.is_rx)
    tx = Counter(m.arbitration_id for m in msgs if not m.is_rx)
    assert set(tx) == {0x100, 0x102, 0x103, 0x104}  # speed, time, the GNSS fix (lat, lon)
    mine = Counter(0x310 if f["frame"] == "JamWarning" else 0x311 for f in frames if f["vid"] == vid)
    assert rx == mine and rx[0x310] > 0 and rx[0x311] > 0
    assert all(a.timestamp <= b.timestamp for a, b in itertools.pairwise(msgs))
    res = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "config" / "vehicle.dbc")],
                         stdin=path.open("rb"), capture_output=True, check=True, timeout=60)
    text = res.stdout.decode()
    assert text.count("JamWarning(") == rx[0x310] and text.count("ObuStatus(") == rx[0x311]
    assert "VehicleSpeed(" in text


def test_obu_run_writes_on_its_can_out_channel(tmp_path):
    import signal
    import time

    from obu.io.canio import drain, hear_only_own_group, open_bus, send_frames
    from obu.wire.canframes import ObuOutputDecoder, ObuStatusFrame, VehicleFrameEncoder

    port = random.randint(50000, 59000)
    base = [sys.executable, "-m", "obu", "run", "--station-id", "5", "--events", str(tmp_path / "e.jsonl"),
            "--can-interface", "udp_multicast", "--can-channel", "239.77.200.1", "--can-port", str(port)]
    bad = subprocess.run([*base, "--can-out-channel", "10.0.0.1", "--can-out-port", str(port)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "IPv4 multicast" in bad.stderr
    vehicle = open_bus("udp_multicast", "239.77.200.1", port=port)
    hear_only_own_group(vehicle)
    reader = open_bus("udp_multicast", "239.78.200.1", port=port)
    hear_only_own_group(reader)
    proc = subprocess.Popen([*base, "--can-out-channel", "239.78.200.1", "--can-out-port", str(port),
                             "--wall-stale-timeout-s", "0"], cwd=ROOT)
    try:
        enc, dec = VehicleFrameEncoder(), ObuOutputDecoder(max_delta_counter=16)
        out, on_input, k = [], [], 0
        deadline = time.monotonic() + 60.0
        while sum(isinstance(f, ObuStatusFrame) for f in out) < 3 and time.monotonic() < deadline:
            send_frames(vehicle, enc.encode_step(0.5 * k, 25.0, 100.0 + 12.5 * k, 0))
            k += 1
            time.sleep(0.02)
            out += [dec.feed(m.arbitration_id, m.data) for m in drain(reader)]
            on_input += [m for m in drain(vehicle) if m.arbitration_id in dec.ids]
        statuses = [f for f in out if isinstance(f, ObuStatusFrame)]
        assert len(statuses) >= 3 and all(f is not None for f in out)
        assert on_input == []  # nothing written on the input bus
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        vehicle.shutdown()
        reader.shutdown()
