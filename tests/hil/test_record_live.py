"""The recorder of tests/data/live_jam/ still works: a fresh live ``obu run`` recording (the same
harness, into a temporary folder) replays to its own event log apart from the radio lines, by the
rule of tests/replay/test_replay_live.py. About 5 s."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from obu.io.canio import UDP_HOP_LIMIT
from tests.replay import record_live
from tests.replay.test_replay_live import reproduced

# the harness's udp_multicast bus and the OBU's are opened by obu.canio with hop_limit=0
assert UDP_HOP_LIMIT == 0

# paced: on the wall clock, so `make test` runs it alone; private_netns: tests/conftest.py
pytestmark = [pytest.mark.hil, pytest.mark.paced, pytest.mark.usefixtures("private_netns")]


def test_a_fresh_live_recording_replays_to_its_own_can_lines(tmp_path):
    record_live.record(tmp_path)
    meta = json.loads((tmp_path / "meta.json").read_text())
    live = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    out = tmp_path / "replayed.jsonl"
    r = subprocess.run([sys.executable, "-m", "obu", "replay", str(tmp_path / "obu.log"), "--station-id",
                        str(meta["station_id"]), "--events", str(out), "--set", record_live.JF1_WIRE],
                       cwd=record_live.ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    replayed = [json.loads(line) for line in out.read_text().splitlines()]
    assert [e for e in replayed if reproduced(e)] == [e for e in live if reproduced(e)]
    t0 = meta["t0_s"]
    assert [(e["front"], e["t_s"]) for e in live if e["kind"] == "detection"] == [(1, t0 + 63.0),
                                                                                  (2, t0 + 139.5)]
    assert sum(e["kind"] == "received" for e in live) >= 10  # the relayed packets came over zenoh
