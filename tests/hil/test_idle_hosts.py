"""A warm OBU process waits for its vehicle as long as simbridge lives: with an idle timeout far
shorter than the run, the warm pool's idle hosts stay (before, each exited after the timeout and
was started again, and one that did so as it was assigned left its vehicle without OBU), while
the hosts that run vehicles keep hearing their frames."""

from __future__ import annotations

import json
import random

import pytest

from simbridge import cosim
from simbridge.scenario import SCENARIO_DIR, load_scenario

# paced: on the wall clock, so `make test` runs it alone; private_netns: tests/conftest.py
pytestmark = [pytest.mark.hil, pytest.mark.paced, pytest.mark.usefixtures("private_netns")]


def test_idle_warm_hosts_outlive_the_idle_timeout(tmp_path):
    # 80 simulated s paced at 10 x real time: ~8 s of wall time, five times the idle timeout; at 3 %
    # a vehicle enters every few wall seconds, so the warm pool waits longer than the timeout
    sc = load_scenario(SCENARIO_DIR / "paper.toml", [
        "road.length_m=2000", "blockage.x_m=1500", "traffic.duration_s=80", "equipment.alpha=0.03",
        'cosim.mode="realtime"', "cosim.realtime_factor=10.0", "cosim.idle_timeout_s=1.5",
        "cosim.warm_pool=3", f"cosim.router_port={random.randint(20000, 29999)}", "cosim.can_base_port=0"])
    result = cosim.run_process(sc, tmp_path, progress=False)
    faults = json.loads((tmp_path / "cosim.json").read_text())["faults"]
    assert faults == []
    logs = sorted((tmp_path / "logs").glob("host-*.log"))
    timed_out = [p.name for p in logs if "idle timeout" in p.read_text()]
    assert timed_out == []
    # each vehicle took a warm host and one was started in its place: no host started again
    c = result.counters
    assert c["obus_started"] >= 1 and c["hosts_started"] <= c["obus_started"] + 3
    logs = sorted((tmp_path / "events").glob("obu-*.jsonl"))
    assert len(logs) == result.counters["obus_started"] and all(p.stat().st_size > 0 for p in logs)
