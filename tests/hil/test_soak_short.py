"""A short soak (bench/soak.py): process mode, a blockage that comes back, memory sampled on the
simulated-time grid, and every OBU's log as long as the count it reported at exit."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest

from obu.io.canio import UDP_HOP_LIMIT
from tests.benchmod import load_bench

assert UDP_HOP_LIMIT == 0  # every CAN bus of the run: multicast TTL 0, nothing leaves this machine

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py


def _soak():
    return load_bench("soak")


def test_short_soak_loses_no_event(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    soak = _soak()
    out = tmp_path / "run"
    args = ["--duration-s", "240", "--warmup-s", "60", "--sample-s", "30", "--min-span-h", "0",
            "--out", str(out),
            "--set", "road.length_m=2000", "--set", "blockage.x_m=1500", "--set", "blockage.start_s=20",
            "--set", "blockage.period_s=100", "--set", "equipment.alpha=0.1",
            "--set", f"cosim.router_port={random.randint(20000, 29999)}"]
    soak.main(args)
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ev = report["events"]
    assert ev["obus"] > 5 and ev["obus_without_report"] == 0 and ev["n_mismatched"] == 0 and ev["none_lost"]
    assert ev["events_in_logs"] == ev["events_reported"] > 0
    procs = report["memory"]["private"]["processes"]
    assert report["memory"]["rss"]["processes"]["simbridge"]["n"] == 7
    # samples at 60, 90, ..., 240 s: 7 for the processes that lived through the run
    assert procs["simbridge"]["n"] == 7 and procs["zygote"]["n"] == 7
    assert any(k.startswith("h") and v["n"] >= 3 for k, v in procs.items())
    # a host's own warm-up (--host-warmup-s, default --warmup-s = 60 s): its samples from 60 s
    # after the tick at which it first had a station; every sample after the run's warm-up in
    # private_from_run_warmup
    everything = report["memory"]["private_from_run_warmup"]["processes"]
    lived_through = [k for k, v in everything.items() if k.startswith("h") and v["n"] == 7]
    assert lived_through
    for k in lived_through:
        first = procs[k].get("first_station_t_s")
        want = 0 if first is None else sum(1 for t in range(60, 241, 30) if t >= first + 60)
        assert procs[k]["n"] == want, (k, first, procs[k]["n"])
    # the blockage came back: detections after each onset (20, 120, 220 s) are in the logs
    events = [json.loads(line) for p in (out / "events").glob("obu-*.jsonl")
              for line in p.read_text().splitlines()]
    det_t = [e["t_s"] for e in events if e["kind"] == "detection"]
    assert any(120.0 < t < 220.0 for t in det_t)
