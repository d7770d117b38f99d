"""SUMO as the traffic of a co-simulation: the same seed gives byte-identical OBU event logs in-process
(twice), with one real OBU process per equipped vehicle and with a fleet host, on real buses
(udp_multicast CAN, zenoh on loopback). The short SUMO scenario (tests/data/sumo/short.toml): 2 km,
both lanes of carriageway 0 closed at 1.5 km from 20 s, 100 s, 10 % equipped. Skipped with the
reason without libsumo (failed under CI=true)."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest

from obu.io.canio import UDP_HOP_LIMIT
from simbridge import cosim
from simbridge.inprocess import run_inprocess
from simbridge.scenario import load_scenario
from tests.sumo_support import DATA, require_libsumo

assert UDP_HOP_LIMIT == 0  # every CAN bus of these runs stays on this machine

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]


def _scenario(*extra: str):
    require_libsumo()
    ports = [f"cosim.router_port={random.randint(20000, 29999)}",
             "cosim.can_base_port=0"]
    return load_scenario(DATA / "short.toml", [*ports, *extra])


def _logs(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


def test_sumo_runs_give_the_same_event_logs_in_every_run_mode(tmp_path):
    first, second = tmp_path / "inprocess", tmp_path / "inprocess2"
    proc, fleet = tmp_path / "process", tmp_path / "fleet"
    run_inprocess(_scenario(), first, progress=False)
    run_inprocess(_scenario(), second, progress=False)
    result = cosim.run_process(_scenario(), proc, progress=False)
    cosim.run_fleet(_scenario("cosim.fleet_hosts=1"), fleet, progress=False)
    ref = _logs(first)
    kinds = {json.loads(line)["kind"] for data in ref.values() for line in data.decode().splitlines()}
    assert len(ref) >= 10 and {"received", "detection", "sent"} <= kinds  # not vacuous
    for run in (proc, fleet):
        assert json.loads((run / "cosim.json").read_text())["faults"] == []
    assert result.counters["obus_started"] == len(ref)
    for run in (second, proc, fleet):
        logs = _logs(run)
        assert logs.keys() == ref.keys()
        for name in ref:
            assert logs[name] == ref[name], f"{run.name}/{name} differs from the first in-process log"
