"""Channel faults (burst loss, duplication, delay) give byte-identical event logs in-process and in
process mode (real OBU processes, udp_multicast CAN, zenoh on loopback)."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest

from obu.io.canio import UDP_HOP_LIMIT
from simbridge import cosim
from simbridge.inprocess import run_inprocess
from simbridge.scenario import SCENARIO_DIR, load_scenario

assert UDP_HOP_LIMIT == 0  # multicast TTL 0: nothing leaves this machine

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=60",
         "equipment.alpha=0.1"]
FAULTS = ["obu.ivc.loss_probability=0.05", "obu.ivc.burst_p_good_to_bad=0.1",
          "obu.ivc.burst_p_bad_to_good=0.3", "obu.ivc.duplicate_probability=0.2",
          "obu.ivc.delay_probability=0.3", "obu.ivc.max_delay_cycles=2"]


def _scenario():
    ports = [f"cosim.router_port={random.randint(20000, 29999)}",
             "cosim.can_base_port=0"]
    return load_scenario(SCENARIO_DIR / "paper.toml", [*SHORT, *FAULTS, *ports])


def _logs(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


def test_faulty_channel_gives_the_same_logs_in_process_and_inprocess(tmp_path):
    inproc = run_inprocess(_scenario(), tmp_path / "inprocess", progress=False)
    c = inproc.counters
    assert c["core_lost"] > 0 and c["core_duplicated"] > 0 and c["core_delayed"] > 0  # not vacuous
    ref = _logs(tmp_path / "inprocess")
    kinds = {json.loads(line)["kind"] for data in ref.values() for line in data.decode().splitlines()}
    assert len(ref) >= 5 and "received" in kinds
    cosim.run_process(_scenario(), tmp_path / "process", progress=False)
    logs = _logs(tmp_path / "process")
    assert logs.keys() == ref.keys()
    for name in ref:
        assert logs[name] == ref[name], f"process/{name} differs from the in-process log"
