"""Forged control messages and a hung OBU, in a live co-simulation.

Any client of the router may publish on ``cosim/<run>/**``; every control message is sealed with
the run's control key (obu/cosim/control_seal.py), so what a client without it forges or plays
again is refused and counted, and the run goes on at its pace. An OBU that hangs is given up
after one timeout rather than waited for at every later barrier step."""

from __future__ import annotations

import contextlib
import json
import os
import random
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from obu.cosim import protocol as cp
from obu.cosim.control_seal import HEADER_BYTES, KEY_BYTES, NONCE_BYTES, TAG_BYTES, seal
from obu.io import radio
from obu.wire import keyspace as ks

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]


def _open_client(endpoint: str, deadline: float):
    while True:
        try:
            return radio.open_client(endpoint)
        except radio.RadioError:
            assert time.monotonic() < deadline, f"no router at {endpoint}"
            time.sleep(0.2)


def _start_run(out: Path, port: int, *, step_timeout_s: float) -> subprocess.Popen:
    """A short process-mode run of the paper scenario (240 s, 2 km, 10 %) on router ``port``."""
    sets = ["road.length_m=2000", "blockage.x_m=1500", "traffic.duration_s=240", "equipment.alpha=0.1",
            f"cosim.router_port={port}", f"cosim.step_timeout_s={step_timeout_s}"]
    cmd = [sys.executable, "-m", "simbridge", "run", "config/scenarios/paper.toml", "--out", str(out),
           "--mode", "process", "--no-progress", "--no-figures", *(a for s in sets for a in ("--set", s))]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_forged_and_replayed_control_messages_are_refused_and_the_run_goes_on(tmp_path):
    # a client of the router without the run's control key: what it forges or plays again is
    # refused and counted on both ends; before the seal, its Release closed a running station
    port = random.randint(30000, 39999)
    out = tmp_path / "run"
    sim = _start_run(out, port, step_timeout_s=3.0)
    assigns: list[tuple[float, str, str, int, bytes]] = []  # (when, run, host, station, the sample)
    heard: dict[tuple[str, str, type], bytes] = {}  # (host, way, kind) -> the last such sample
    seen = threading.Event()

    def on_sample(sample) -> None:
        _, run, way, host = str(sample.key_expr).split("/")
        data = sample.payload.to_bytes()
        msg = cp.decode(data[HEADER_BYTES:-TAG_BYTES])  # sealed, not encrypted: anyone can read it
        heard[host, way, type(msg)] = data
        if isinstance(msg, cp.Assign):
            assigns.append((time.monotonic(), run, host, msg.station, data))
            seen.set()

    session = None
    try:
        session = _open_client(f"tcp/127.0.0.1:{port}", time.monotonic() + 60)
        sub = session.declare_subscriber(f"{ks.COSIM_PREFIX}/**", on_sample)
        assert seen.wait(60), "no Assign seen"
        time.sleep(2.0)
        _, run, host, station, assign = [a for a in assigns if a[0] < time.monotonic() - 0.5][-1]
        wrong_key = secrets.token_bytes(KEY_BYTES)
        nonce = next(d for (h, way, _), d in list(heard.items()) if (h, way) == (host, "up"))[:NONCE_BYTES]
        release = cp.Release(station, -1).encode()
        down = seal(wrong_key, "down", run, host, nonce, 1 << 40, release)
        close = heard[host, "down", cp.CycleClose]
        for forged in (release, down, assign, close):  # unsealed, another key, two played again
            session.put(ks.down_key(run, host), forged)
        released = cp.Released(host, station, -1).encode()
        up = seal(wrong_key, "up", run, host, nonce, 1 << 40, released)
        for forged in (released, up, heard[host, "up", cp.StepAck]):
            session.put(ks.up_key(run, host), forged)
        _, err = sim.communicate(timeout=240)
        sub.undeclare()
        assert sim.returncode == 0, err
        report = json.loads((out / "cosim.json").read_text())
        assert report["faults"] == [] and report["counters"]["obus_killed"] == 0
        assert report["counters"]["step_ack_timeouts"] == 0
        assert report["counters"]["control_refused"] == 3
        host_log = (out / "logs" / f"host-{host}.log").read_text()
        assert "dropped a bad control message (4 so far)" in host_log, host_log[-2000:]
    finally:
        if session is not None:
            session.close()
        if sim.poll() is None:
            sim.kill()


def test_a_hung_obu_is_given_up_after_one_timeout(tmp_path):
    # an OBU process stopped (SIGSTOP: it neither reads nor acks) is waited for once, then given
    # up like a dead one: the run goes on at its pace. The one stopped is the host of the first
    # Ready, the moment it is heard (its pid from its Hello), so that it holds a station: an idle
    # warm host stopped before its Hello was never given one, and one whose vehicle had left was
    # never waited for
    port = random.randint(30000, 39999)
    out = tmp_path / "run"
    sim = _start_run(out, port, step_timeout_s=5.0)
    pids: dict[str, int] = {}  # host -> its process (Hello)
    stopped: list[int] = []
    done = threading.Event()

    def on_sample(sample) -> None:
        if done.is_set():
            return
        host = str(sample.key_expr).split("/")[-1]
        data = sample.payload.to_bytes()
        msg = cp.decode(data[HEADER_BYTES:-TAG_BYTES])  # sealed, not encrypted: anyone can read it
        if isinstance(msg, cp.Hello):
            pids[msg.host] = msg.pid
        elif isinstance(msg, cp.Ready) and msg.ok and host in pids:
            os.kill(pids[host], signal.SIGSTOP)
            stopped.append(pids[host])
            done.set()

    session = None
    try:
        session = _open_client(f"tcp/127.0.0.1:{port}", time.monotonic() + 60)
        sub = session.declare_subscriber(f"{ks.COSIM_PREFIX}/**", on_sample)
        assert done.wait(60), "no Ready of a host heard saying Hello"
        # waited for once: at a barrier step (then given up), a close, or its first Ready (then
        # its host gets no other station); before, every later barrier step or Ready waited again,
        # ~30 x step_timeout_s over the vehicle's time on the road
        _, err = sim.communicate(timeout=150)
        sub.undeclare()
        assert sim.returncode == 0, err
        report = json.loads((out / "cosim.json").read_text())
        counters, kinds = report["counters"], [f["kind"] for f in report["faults"]]
        assert counters["step_ack_timeouts"] + kinds.count("ready_timeout") >= 1
        assert counters["step_ack_timeouts"] <= 2 and kinds.count("ready_timeout") <= 1
    finally:
        for pid in stopped:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if session is not None:
            session.close()
        if sim.poll() is None:
            sim.kill()
