"""The traffic of an in-process run in a child process (simbridge/inprocess_traffic.py), forked or
a fresh interpreter: the same run folder as with the traffic in the run's own process, its errors
raised in the run's process after the steps before them, the child ended when the run fails, the
trajectories written up to there; a fork only from a process without threads that could hang it."""

from __future__ import annotations

import dataclasses
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from obu.core.config import ConfigError
from obu.wire.canframes import VehicleSample
from simbridge import inprocess, inprocess_traffic
from simbridge.inprocess import run_inprocess
from simbridge.inprocess_traffic import AHEAD_ENV, JOIN_TIMEOUT_S, STEPS_PER_BATCH, TrafficAhead, ahead_wanted
from simbridge.scenario import load_scenario
from simbridge.sweep import local_pool
from simbridge.vehinputs import VehicleInput, from_rows

# 201 s of 0.25 s steps: 804, so the last batch is a short one
SHORT = ["traffic.duration_s=201", "equipment.alpha=0.1"]
REPO = Path(__file__).resolve().parents[2]


def _traffic_children() -> list[int]:
    """The pids of this process's children that run the traffic: fresh ones, and forked ones (this
    process's command line)."""
    out, mine = [], Path("/proc/self/cmdline").read_bytes()
    for d in Path("/proc").iterdir():
        try:
            stat, cmd = (d / "stat").read_text(), (d / "cmdline").read_bytes()
        except (OSError, ValueError):
            continue
        ours = b"simbridge.inprocess_traffic" in cmd or cmd == mine
        if int(stat.rsplit(")", 1)[1].split()[1]) == os.getpid() and ours:
            out.append(int(d.name))
    return out


@pytest.fixture(params=[True, False], ids=["forked", "fresh"])
def fork(request, monkeypatch):
    """Each test with the child forked and as a fresh interpreter."""
    monkeypatch.setattr(inprocess_traffic, "fork_safe", lambda: request.param)
    return request.param


def _folder(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_the_traffic_ahead_gives_the_same_run_folder(tmp_path, monkeypatch):
    assert 804 % STEPS_PER_BATCH != 0
    sc = load_scenario("paper", [*SHORT, "record.can=true", "record.pcap=true",
                                 'security.salt="fixed: the same keys in both runs"'])
    here = run_inprocess(sc, tmp_path / "here", progress=False, traffic_ahead=False)
    a = _folder(tmp_path / "here")
    assert {"trajectories.parquet", "run.json"} <= set(a) and len(a) > 10
    assert here.counters["obus_started"] > 5 and here.counters["events"] > 100
    for fork in (True, False):
        monkeypatch.setattr(inprocess_traffic, "fork_safe", lambda fork=fork: fork)
        ahead = run_inprocess(sc, tmp_path / f"ahead-{fork}", progress=False, traffic_ahead=True)
        b = _folder(tmp_path / f"ahead-{fork}")
        assert sorted(a) == sorted(b) and [k for k in a if a[k] != b[k]] == []
        assert ahead.counters == here.counters and ahead.sim_s == here.sim_s == pytest.approx(201.0)


def test_where_the_traffic_goes_ahead(monkeypatch):
    long_run, short_run = load_scenario("paper", []), load_scenario("paper", SHORT)
    tiny_run = load_scenario("paper", ["traffic.duration_s=99"])
    assert float(long_run.traffic.duration_s) == 1200.0
    monkeypatch.delenv(AHEAD_ENV, raising=False)
    monkeypatch.setattr(inprocess_traffic, "fork_safe", lambda: False)  # a fresh child: slow to start
    assert ahead_wanted(long_run, None) is (len(os.sched_getaffinity(0)) >= 2)
    assert ahead_wanted(long_run, object()) is False  # a live view reads whole snapshots
    assert ahead_wanted(short_run, None) is False  # too short to win the child's start back
    monkeypatch.setattr(inprocess_traffic, "fork_safe", lambda: True)  # a forked one: quick
    assert ahead_wanted(short_run, None) is (len(os.sched_getaffinity(0)) >= 2)
    assert ahead_wanted(tiny_run, None) is False
    with local_pool(1) as pool:  # a worker of a sweep's pool leaves the other cores to its siblings
        assert pool.submit(ahead_wanted, long_run, None).result(timeout=120) is False
    monkeypatch.setenv(AHEAD_ENV, "0")
    assert ahead_wanted(long_run, None) is False
    monkeypatch.setenv(AHEAD_ENV, "1")
    assert ahead_wanted(short_run, None) is True and ahead_wanted(short_run, object()) is False


def test_a_backend_that_cannot_open_is_said_before_any_child_starts(tmp_path, monkeypatch):
    def no_child(*_args):
        raise AssertionError("a child was started")

    monkeypatch.setattr(inprocess_traffic.subprocess, "Popen", no_child)
    sc = load_scenario("paper", SHORT)
    broken = dataclasses.replace(sc, traffic=dataclasses.replace(sc.traffic, backend="no such backend"))
    with pytest.raises(ConfigError, match="no such backend"):
        run_inprocess(broken, tmp_path / "run", progress=False, traffic_ahead=True)
    monkeypatch.setitem(sys.modules, "libsumo", None)  # import libsumo now raises ImportError here
    sumo = load_scenario(REPO / "config" / "scenarios" / "sumo-paper.toml", ["traffic.duration_s=900"])
    with pytest.raises(ConfigError, match="'sumo' extra"):
        run_inprocess(sumo, tmp_path / "sumo", progress=False, traffic_ahead=True)


def test_an_error_of_the_traffic_process_is_raised_in_the_run(tmp_path, monkeypatch, fork):
    sc = load_scenario("paper", SHORT)
    if fork:  # the forked child has this process's modules: their open_traffic refuses
        def refuse(scenario):
            raise ConfigError("traffic.backend 'no such backend' is not known")

        monkeypatch.setattr("simbridge.trafficsource.open_traffic", refuse)
    else:  # the check before the start skipped: the fresh child's own open_traffic refuses the backend
        monkeypatch.setattr("simbridge.trafficsource.check_traffic", lambda scenario: None)
        sc = dataclasses.replace(sc, traffic=dataclasses.replace(sc.traffic, backend="no such backend"))
    with pytest.raises(ConfigError, match="no such backend") as info:
        run_inprocess(sc, tmp_path / "run", progress=False, traffic_ahead=True)
    assert any("in the traffic process" in n for n in getattr(info.value, "__notes__", []))
    assert _traffic_children() == []


class _Pipe:
    def __init__(self) -> None:
        self.sent: list[tuple] = []
        self.closed = False

    def send(self, msg: tuple) -> None:
        self.sent.append(pickle.loads(pickle.dumps(msg)))  # what the other end would read

    def close(self) -> None:
        self.closed = True


class _FailingTraffic:
    """A traffic source that fails at its 31st step, with ``error``."""

    def __init__(self, error: BaseException) -> None:
        self.error, self.n_steps, self.t_s, self.closed = error, 100, 0.0, False

    def steps(self):
        for k in range(30):
            t_s = 0.25 * (k + 1)
            sample = VehicleSample(t_s, 30.0, 100.0 + k, 0, False, k == 3)
            inputs = [VehicleInput(k, sample, "", 0), VehicleInput(99, None, "too fast", 2)]
            yield t_s, inputs, "a whole snapshot"
        raise self.error

    def close(self) -> None:
        self.closed = True


@pytest.mark.parametrize("picklable", [True, False])
def test_the_child_sends_the_steps_before_an_error_then_the_error(picklable):
    error = ValueError("the world broke") if picklable else ValueError("the world broke", lambda: 0)
    pipe, traffic = _Pipe(), _FailingTraffic(error)
    inprocess_traffic._produce(pipe, None, "/nonexistent", open_steps=lambda *_: traffic)
    assert traffic.closed and pipe.closed
    assert [m[0] for m in pipe.sent] == ["start", "steps", "steps", "error"]
    steps = [s for m in pipe.sent if m[0] == "steps" for s in m[1]]
    assert [s[0] for s in steps] == [0.25 * (k + 1) for k in range(30)]  # every step before the error
    # the inputs as plain tuples (vid, sample's fields, error, rejected frames), made whole again
    rows = [[(k, (0.25 * (k + 1), 30.0, 100.0 + k, 0, False, k == 3), "", 0), (99, None, "too fast", 2)]
            for k in range(30)]
    assert [s[1] for s in steps] == rows and all(type(r[1]) is tuple for s in steps for r in s[1][:1])
    again = from_rows(steps[3][1])
    assert again[0].sample.stale and again[0].sample.x_m == 103.0 and again[1].error == "too fast"
    assert all(s[2] is None for s in steps)  # the whole snapshot stays in the child
    # the run's process raises it as itself, or (one that does not pickle) as its text
    with pytest.raises(ValueError if picklable else RuntimeError, match="the world broke") as info:
        inprocess_traffic._raise_from_child(*pipe.sent[-1][1:])
    where = "".join(getattr(info.value, "__notes__", [])) + str(info.value)
    assert "in the traffic process" in where or "the traffic process failed" in where
    assert "raise self.error" in where  # the child's traceback comes along


def test_an_exception_that_does_not_load_comes_as_its_text():
    # an exception of a class the run's process cannot import (a module only the child has):
    # pickle's protocol 0 for "call traffic_only_module.SumoError()"
    pickled = b"ctraffic_only_module\nSumoError\n(tR."
    with pytest.raises(ModuleNotFoundError):
        pickle.loads(pickled)
    with pytest.raises(RuntimeError, match="the traffic process failed:\nTraceback text"):
        inprocess_traffic._raise_from_child(pickled, "Traceback text")
    with pytest.raises(RuntimeError, match="failed:\nno pickle"):
        inprocess_traffic._raise_from_child(None, "no pickle")
    with pytest.raises(RuntimeError, match="failed:\nnot even a pickle"):
        inprocess_traffic._raise_from_child(b"\x80\x05junk", "not even a pickle")


def test_a_failing_run_ends_the_traffic_process_and_keeps_the_trajectories(tmp_path, monkeypatch, fork):
    steps = []

    def step(self, t_s, *columns):
        steps.append(t_s)
        if len(steps) == 200:
            raise RuntimeError("the OBUs failed")
        return real_step(self, t_s, *columns)

    real_step = inprocess.InProcessFleet.step
    monkeypatch.setattr(inprocess.InProcessFleet, "step", step)
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="the OBUs failed"):
        run_inprocess(load_scenario("paper", SHORT), tmp_path, progress=False, traffic_ahead=True)
    assert time.monotonic() - t0 < JOIN_TIMEOUT_S  # the child ended at its send, it was not killed
    assert _traffic_children() == []
    times = pq.read_table(tmp_path / "trajectories.parquet").column("t_s").to_pylist()
    # recorded every 1 s of traffic: at least up to the failed step (50 s), at most the whole run
    assert 50.0 <= max(times) <= 201.0
    assert len(list((tmp_path / "events").glob("obu-*.jsonl"))) > 0  # the OBUs' logs flushed


def test_a_child_that_hangs_is_killed_with_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(inprocess_traffic, "fork_safe", lambda: True)  # the child has this patch:
    monkeypatch.setattr("simbridge.trafficsource.open_traffic", lambda scenario: time.sleep(60))
    monkeypatch.setattr(inprocess_traffic, "SILENCE_S", 1.0)
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="sent nothing for 1 s: killed"):
        run_inprocess(load_scenario("paper", SHORT), tmp_path, progress=False, traffic_ahead=True)
    assert time.monotonic() - t0 < 20.0 and _traffic_children() == []


def test_closing_before_the_end_ends_the_child_at_its_next_send(tmp_path, fork):
    t0 = time.monotonic()
    with TrafficAhead(load_scenario("paper", ["traffic.duration_s=3600"]), tmp_path) as traffic:
        assert traffic.n_steps == 14_400
        assert _traffic_children() == [traffic._proc.pid]  # (what the other tests look for)
        next(iter(traffic.steps()))
    assert _traffic_children() == [] and traffic._proc.returncode == 0
    assert time.monotonic() - t0 < JOIN_TIMEOUT_S  # ended by the closed pipe, not killed
    assert pq.read_table(tmp_path / "trajectories.parquet").num_rows > 0  # written up to there


FORK_SAFE_PROBE = """
import threading, time
import numpy, pyarrow as pa, pyarrow.parquet as pq
from obu.io.radio import zenoh_config
from simbridge.inprocess_traffic import fork_safe
pq.write_table(pa.table({"a": [1, 2]}), "probe.parquet")  # (pyarrow's allocator thread runs)
print(fork_safe())
stop = threading.Event()
worker = threading.Thread(target=stop.wait)
worker.start()
print(fork_safe())
stop.set()
worker.join()
print(fork_safe())
import zenoh
zenoh.open(zenoh_config("peer")).close()  # (no endpoint: it listens nowhere)
time.sleep(0.2)
print(fork_safe())  # zenoh's runtime threads stay after its session closes
"""


def test_a_fork_only_from_a_process_without_threads_that_could_hang_it(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", FORK_SAFE_PROBE], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    # numpy and pyarrow alone; a Python thread; that thread ended; zenoh's runtime
    assert out.stdout.split() == ["True", "False", "True", "False"]
