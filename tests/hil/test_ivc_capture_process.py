"""The radio capture in process mode: ``[record] pcap`` byte-identical to the in-process mode's,
``simbridge capture`` attached to the running co-simulation gives the same frames, and
``obu replay --ivc`` reproduces a process-mode vehicle's event log from its recorded bus."""

from __future__ import annotations

import io
import json
import os
import random
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from obu.io.configfile import load_obu_config
from obu.io.pcap import read_frames
from obu.io.replay import replay_log
from simbridge.cosim import Bridge, run_fleet
from simbridge.inprocess import run_inprocess
from simbridge.scenario import SCENARIO_DIR, load_scenario

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=100",
         "equipment.alpha=0.1", "record.pcap=true", "record.can=true",
         "security.salt=jamfront-test-salt-not-secret"]  # same keys, same signatures in all modes
REPO = Path(__file__).resolve().parents[2]


def _scenario(*extra: str):
    return load_scenario(SCENARIO_DIR / "paper.toml", [
        *SHORT, f"cosim.router_port={random.randint(20000, 29999)}",
        "cosim.can_base_port=0", *extra])


class _AttachCapture:
    """A run observer that starts ``simbridge capture`` on the run as it opens, and waits until the
    capture says it listens (the bridge calls ``open`` before its first step)."""

    def __init__(self, bridge_ref: list, out: Path) -> None:
        self.bridge_ref = bridge_ref
        self.out = out
        self.proc: subprocess.Popen | None = None
        self.lines: list[str] = []

    def open(self, mode, counters=None, **_kw) -> None:
        b = self.bridge_ref[0]
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "simbridge", "capture", "--connect", b.control.endpoint, "--run", b.run_id,
             "--out", str(self.out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        ready = threading.Event()

        def read() -> None:
            for line in self.proc.stdout:
                self.lines.append(line)
                if line.startswith("capturing run"):
                    ready.set()
            ready.set()

        threading.Thread(target=read, daemon=True).start()
        assert ready.wait(60.0), self.lines
        assert self.proc.poll() is None, self.lines

    def frames(self, outputs) -> None:
        pass

    def step(self, t_s, snapshot, outputs=None) -> None:
        pass

    def close(self, info) -> None:
        pass


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("capture-process")
    inproc = root / "inprocess"
    run_inprocess(_scenario(), inproc, progress=False)
    proc = root / "process"
    ref: list = []
    obs = _AttachCapture(ref, root / "live.pcap")
    bridge = Bridge(_scenario(), proc, fleet=False, progress=False, observer=obs)
    ref.append(bridge)
    bridge.run()
    assert obs.proc is not None
    assert obs.proc.wait(timeout=60) == 0, obs.lines  # it ends by itself when the run's router goes
    return inproc, proc, root / "live.pcap"


def _records(path: Path) -> list[tuple[int, int | None, bytes]]:
    with path.open("rb") as fh:
        return [(r.time_us, r.station_id, r.frame) for r in read_frames(fh)]


def test_record_pcap_is_byte_identical_in_process_and_inprocess_mode(runs):
    inproc, proc, _live = runs
    a, b = (inproc / "ivc.pcap").read_bytes(), (proc / "ivc.pcap").read_bytes()
    assert len(_records(inproc / "ivc.pcap")) > 500
    assert a == b
    counters = json.loads((proc / "cosim.json").read_text())["counters"]
    assert counters["pcap_missing"] == 0 and counters["pcap_unreadable"] == 0
    assert counters["pcap_broadcasts"] == counters["packets_published"]


def test_record_pcap_in_fleet_mode(runs, tmp_path):
    inproc, _proc, _live = runs
    run_fleet(_scenario("cosim.fleet_hosts=2"), tmp_path, progress=False)
    assert (tmp_path / "ivc.pcap").read_bytes() == (inproc / "ivc.pcap").read_bytes()


def test_live_capture_has_the_same_frames(runs):
    _inproc, proc, live = runs
    recorded = _records(proc / "ivc.pcap")
    captured = _records(live)
    assert sorted(captured) == sorted(recorded)


def test_replay_of_a_process_mode_vehicle(runs):
    _inproc, proc, _live = runs
    config = load_obu_config(proc / "obu-config.json")
    ranked = []
    for path in sorted((proc / "events").glob("obu-*.jsonl")):
        kinds = [json.loads(line)["kind"] for line in path.read_text().splitlines()]
        if "received" in kinds:
            ranked.append((kinds.count("prediction"), int(path.name[4:-6])))
    n_predictions, vid = max(ranked)
    assert n_predictions > 0
    out = io.StringIO()
    replay_log(proc / "can" / f"obu-{vid}.log", config, station_id=vid, events=out, ivc=proc / "ivc.pcap",
               credentials=proc / "credentials" / f"obu-{vid}.cred")
    assert out.getvalue() == (proc / "events" / f"obu-{vid}.jsonl").read_text()
