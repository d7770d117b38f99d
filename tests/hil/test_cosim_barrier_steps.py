"""The lockstep waits only at barrier steps (``obu.cosim.protocol.ack_due``: the cycle steps and the
step before each); between them the OBUs pipeline their frames. What must still hold, on real
buses (udp_multicast or zenoh CAN, zenoh on loopback), a short paper run whose first vehicles leave:

- a vehicle that leaves right after steps nobody acked: its OBU reads them all before it closes
  (the event logs equal the in-process run's, with CAN frames over zenoh, whose order against the
  control channel is not guaranteed, and with one process per vehicle, ``recycle_hosts = false``);
- ``acks = every_step`` (the protocol before barriers) gives the same logs;
- a host killed between two barrier steps is a ``host_died`` fault, not a hang or a timeout.
"""

from __future__ import annotations

import os
import random
import signal
import threading
import time
from pathlib import Path

import pytest

from obu.cosim import protocol as cp
from obu.io.canio import UDP_HOP_LIMIT
from simbridge import cosim
from simbridge.inprocess import run_inprocess
from simbridge.recorder import read_trajectories, trajectory_arrays
from simbridge.scenario import SCENARIO_DIR, load_scenario

# every udp_multicast bus in this file is opened by obu.canio with hop_limit=UDP_HOP_LIMIT:
# multicast TTL 0, nothing leaves this machine
assert UDP_HOP_LIMIT == 0

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=90", "traffic.duration_s=140",
         "equipment.alpha=0.1", "record.interval_s=0.25"]  # every step in the trajectories


def _scenario(*extra: str):
    ports = [f"cosim.router_port={random.randint(20000, 29999)}", "cosim.can_base_port=0"]
    return load_scenario(SCENARIO_DIR / "paper.toml", [*SHORT, *ports, *extra])


def _logs(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


def _faults(run_dir: Path) -> list[dict]:
    import json

    return json.loads((run_dir / "cosim.json").read_text())["faults"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("inprocess")
    run_inprocess(_scenario(), out, progress=False)
    return out


def _left_between_barriers(run_dir: Path, step_ms: int = 250, cycle_ms: int = 2000) -> list[int]:
    """Vehicles whose last step (their last frames) was not a barrier step, and which left before
    the run's end: their OBU had not acked it when it was released."""
    tr = trajectory_arrays(read_trajectories(run_dir))
    t_end = float(tr["t_s"].max())
    out = []
    for vid in sorted(set(tr["vid"][tr["equipped"]].tolist())):
        last = float(tr["t_s"][tr["vid"] == vid].max())
        if last < t_end - 1.0 and not cp.ack_due(round(last * 1000), step_ms, cycle_ms):
            out.append(vid)
    return out


@pytest.mark.parametrize("extra", [
    ("cosim.can_transport=zenoh", "cosim.recycle_hosts=false"),
    ("cosim.acks=every_step",),
], ids=["zenoh-can-no-recycle", "every-step"])
def test_releases_after_unacked_steps_lose_no_frame(tmp_path, reference, extra):
    cosim.run_process(_scenario(*extra), tmp_path, progress=False)
    assert _faults(tmp_path) == []  # among them: release_short, release_timeout
    ref, logs = _logs(reference), _logs(tmp_path)
    assert len(ref) >= 10 and logs.keys() == ref.keys()
    for name in ref:
        assert logs[name] == ref[name], f"{name} differs from the in-process log"
    names = {f"obu-{vid}.jsonl" for vid in _left_between_barriers(tmp_path)}
    assert names & set(ref), "no equipped vehicle left right after an unacked step: vacuous"


def test_fleet_hosts_with_every_step_acks_give_the_same_logs(tmp_path, reference):
    cosim.run_fleet(_scenario("cosim.fleet_hosts=2", "cosim.acks=every_step"), tmp_path, progress=False)
    assert _faults(tmp_path) == []
    assert _logs(tmp_path) == _logs(reference)


def test_a_host_killed_between_barrier_steps_is_a_fault_not_a_hang(tmp_path):
    bridge = cosim.Bridge(_scenario("traffic.duration_s=60"), tmp_path, fleet=False, progress=False)
    box: dict = {}

    def target() -> None:
        try:
            box["result"] = bridge.run()
        except BaseException as exc:  # surfaced by the test
            box["error"] = exc

    th = threading.Thread(target=target, daemon=True)
    th.start()
    deadline = time.monotonic() + 60
    while True:  # a step no station acks, with a few stations running
        t_ms = round(getattr(bridge, "t_s", 0.0) * 1000)
        if t_ms >= 20_000 and len(bridge.station_host) >= 3 and not bridge.barrier.is_barrier(t_ms) \
                and bridge.barrier.step_ms:
            break
        assert time.monotonic() < deadline, "the run did not reach a non-barrier step with 3 OBUs"
        time.sleep(0.0005)
    vid = sorted(bridge.station_host)[1]
    os.kill(bridge.hosts[bridge.station_host[vid]].proc.pid, signal.SIGKILL)
    th.join(120)
    assert not th.is_alive() and "error" not in box
    faults = _faults(tmp_path)
    assert [f["kind"] for f in faults] == ["host_died"] and faults[0]["stations"] == [vid]
    assert box["result"].counters["obus_killed"] == 1
    assert box["result"].counters["step_ack_timeouts"] == 0
