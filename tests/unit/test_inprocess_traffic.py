"""The traffic of an in-process run in a child process (simbridge/inprocess_traffic.py): the same
run folder as with the traffic in the run's own process, its errors raised in the run's process,
the child ended when the run fails, the trajectories written up to there."""

from __future__ import annotations

import dataclasses
import multiprocessing
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from obu.core.config import ConfigError
from simbridge import inprocess
from simbridge.inprocess import run_inprocess
from simbridge.inprocess_traffic import ahead_wanted
from simbridge.scenario import load_scenario

SHORT = ["traffic.duration_s=200", "equipment.alpha=0.1"]
REPO = Path(__file__).resolve().parents[2]


def _folder(d: Path) -> dict[str, bytes]:
    """Every file of a run folder but run.json (which holds the wall time)."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.name != "run.json"}


def test_the_traffic_ahead_gives_the_same_run_folder(tmp_path):
    sc = load_scenario("paper", [*SHORT, "record.can=true", "record.pcap=true",
                                 'security.salt="fixed: the same keys in both runs"'])
    here = run_inprocess(sc, tmp_path / "here", progress=False, traffic_ahead=False)
    ahead = run_inprocess(sc, tmp_path / "ahead", progress=False, traffic_ahead=True)
    a, b = _folder(tmp_path / "here"), _folder(tmp_path / "ahead")
    assert sorted(a) == sorted(b) and "trajectories.parquet" in a and len(a) > 10
    assert [k for k in a if a[k] != b[k]] == []
    assert ahead.counters == here.counters and ahead.sim_s == here.sim_s == pytest.approx(200.0)
    assert here.counters["obus_started"] > 5 and here.counters["events"] > 100


def test_where_the_traffic_goes_ahead():
    long_run = load_scenario("paper", [])
    assert float(long_run.traffic.duration_s) == 1200.0
    assert ahead_wanted(long_run, None) is (len(__import__("os").sched_getaffinity(0)) >= 2)
    assert ahead_wanted(long_run, object()) is False  # a live view reads whole snapshots
    assert ahead_wanted(load_scenario("paper", SHORT), None) is False  # too short to win the start back
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:  # a worker of a pool (a sweep's) leaves the other cores to its siblings
        assert pool.apply(ahead_wanted, (long_run, None)) is False


def test_a_backend_that_cannot_open_is_said_before_the_child_starts(tmp_path, monkeypatch):
    sc = load_scenario("paper", SHORT)
    broken = dataclasses.replace(sc, traffic=dataclasses.replace(sc.traffic, backend="no such backend"))
    with pytest.raises(ConfigError, match="no such backend") as info:
        run_inprocess(broken, tmp_path / "run", progress=False, traffic_ahead=True)
    assert not getattr(info.value, "__notes__", [])  # from this process, not the child's
    monkeypatch.setitem(sys.modules, "libsumo", None)  # import libsumo now raises ImportError here
    sumo = load_scenario(REPO / "config" / "scenarios" / "sumo-paper.toml", ["traffic.duration_s=900"])
    with pytest.raises(ConfigError, match="'sumo' extra"):
        run_inprocess(sumo, tmp_path / "sumo", progress=False, traffic_ahead=True)
    assert multiprocessing.active_children() == []


def test_an_error_of_the_traffic_process_is_raised_in_the_run(tmp_path, monkeypatch):
    # the check before the start skipped: the child's open_traffic refuses the backend
    monkeypatch.setattr("simbridge.trafficsource.check_traffic", lambda scenario: None)
    sc = load_scenario("paper", SHORT)
    broken = dataclasses.replace(sc, traffic=dataclasses.replace(sc.traffic, backend="no such backend"))
    with pytest.raises(ConfigError, match="no such backend") as info:
        run_inprocess(broken, tmp_path / "run", progress=False, traffic_ahead=True)
    assert any("in the traffic process" in n for n in getattr(info.value, "__notes__", []))
    assert multiprocessing.active_children() == []


def test_a_failing_run_ends_the_traffic_process_and_keeps_the_trajectories(tmp_path, monkeypatch):
    steps = []

    def step(self, t_s, *columns):
        steps.append(t_s)
        if len(steps) == 200:
            raise RuntimeError("the OBUs failed")
        return real_step(self, t_s, *columns)

    real_step = inprocess.InProcessFleet.step
    monkeypatch.setattr(inprocess.InProcessFleet, "step", step)
    with pytest.raises(RuntimeError, match="the OBUs failed"):
        run_inprocess(load_scenario("paper", SHORT), tmp_path, progress=False, traffic_ahead=True)
    assert multiprocessing.active_children() == []
    times = pq.read_table(tmp_path / "trajectories.parquet").column("t_s").to_pylist()
    # recorded every 1 s of traffic: at least up to the failed step (50 s), at most the whole run
    assert 50.0 <= max(times) <= 200.0
    assert len(list((tmp_path / "events").glob("obu-*.jsonl"))) > 0  # the OBUs' logs flushed
