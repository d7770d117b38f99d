"""A station released before its last frames came: the host reads up to the step the Release
names before it closes the station (``obu/cosim/host.py`` ``_catch_up``).

simbridge sends a vehicle's last frames on its CAN bus and then ``Release(station, last_t_ms)`` on
the zenoh control channel; the two are not ordered against each other, and with acks only at
barrier steps the host may be several steps behind. Here the order is forced the wrong way round:
a real ``obu run --cosim-run`` process (udp_multicast CAN with hop_limit 0, zenoh on loopback, a
private network namespace) gets the Release first and the frames of six steps, none of them a
barrier step, only 0.3 s later. Its ``Released`` must say it read up to the last of them (without
the catch-up it answers at once, having read nothing: -1).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid

import pytest

from obu.cosim import protocol as cp
from obu.io.canio import UDP_HOP_LIMIT
from simbridge.canbus import VehicleBusBank
from simbridge.cosim.control import ControlChannel
from simbridge.cosim.settings import full_obu_tree
from simbridge.scenario import SCENARIO_DIR, load_scenario

# every udp_multicast bus here is opened by obu.canio with hop_limit=UDP_HOP_LIMIT: multicast TTL 0
assert UDP_HOP_LIMIT == 0

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

STATION = 7
STEP_MS = 250
LAST_T_MS = 1500  # steps 250 .. 1500: with a 2 s cycle none is a barrier step (the first is 1750)


def _wait_for(ch: ControlChannel, kind: type, timeout_s: float = 20.0) -> cp.Message:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = ch.recv(0.1)
        if isinstance(msg, kind):
            return msg
    raise AssertionError(f"no {kind.__name__} within {timeout_s} s")


def test_a_release_that_overtakes_the_frames_waits_for_them(tmp_path):
    assert not any(cp.ack_due(t, STEP_MS, 2000) for t in range(STEP_MS, LAST_T_MS + 1, STEP_MS))
    tree = full_obu_tree(load_scenario(SCENARIO_DIR / "paper.toml", ["obu.ivc.security=off"]))
    run = uuid.uuid4().hex[:12]
    ch = ControlChannel(run)  # simbridge's side: the router on a free loopback port
    ch.add_host("h1")
    events = tmp_path / "events" / f"obu-{STATION}.jsonl"
    # its own key, as simbridge gives it to the hosts it starts
    host = subprocess.Popen([sys.executable, "-m", "obu", "run", "--cosim-run", run, "--host-id", "h1",
                             "--zenoh-endpoint", ch.endpoint, "--close-timeout-s", "5",
                             "--parent-pid", str(os.getpid())],
                            env={**os.environ, "OBU_CONTROL_KEY": f"host h1 {ch.host_key('h1').hex()}"})
    try:
        _wait_for(ch, cp.Hello)
        with VehicleBusBank("udp_multicast") as bank:
            ep = bank.open(STATION)
            ch.send("h1", cp.Assign(STATION, ep.interface, ep.channel, int(ep.port or 0), ep.out_channel,
                                    int(ep.out_port or 0), str(events), tree, 1, 100.0, step_ms=STEP_MS))
            ready = _wait_for(ch, cp.Ready)
            assert ready.ok, ready.error
            ch.send("h1", cp.Release(STATION, LAST_T_MS))  # before any of the frames it names
            time.sleep(0.3)
            for t_ms in range(STEP_MS, LAST_T_MS + 1, STEP_MS):
                t_s = t_ms / 1000.0
                bank.send(STATION, bank.encode_step(STATION, t_s, 20.0, 100.0 + 20.0 * t_s, 0))
            released = _wait_for(ch, cp.Released)
        assert (released.station, released.last_t_ms) == (STATION, LAST_T_MS)
        ch.send("h1", cp.Shutdown("done"))
        assert host.wait(timeout=20) == 0
    finally:
        if host.poll() is None:
            host.kill()
        ch.close()
