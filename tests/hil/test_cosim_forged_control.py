"""A forged control message from another client of the router, in a live co-simulation.

The control keys are not authenticated (docs/cosim.md, "Credentials": any client of the router may
publish on ``cosim/<run>/**``). A ``Release`` that simbridge did not send makes a host close a
running station; the run must count that and go on at its pace, not wait at every barrier step
for a station that is gone."""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from obu.cosim import protocol as cp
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


def test_a_forged_release_is_counted_and_the_run_goes_on(tmp_path):
    port = random.randint(30000, 39999)
    out = tmp_path / "run"
    sim = _start_run(out, port, step_timeout_s=3.0)
    assigns: list[tuple[float, str, str, int]] = []  # (when, run, host, station) in the order assigned
    seen = threading.Event()

    def on_down(sample) -> None:
        _, run, _, host = str(sample.key_expr).split("/")
        msg = cp.decode(sample.payload.to_bytes())
        if isinstance(msg, cp.Assign):
            assigns.append((time.monotonic(), run, host, msg.station))
            seen.set()

    session = None
    try:
        session = _open_client(f"tcp/127.0.0.1:{port}", time.monotonic() + 60)
        sub = session.declare_subscriber(f"{ks.COSIM_PREFIX}/*/down/*", on_down)
        assert seen.wait(60), "no Assign seen"
        time.sleep(2.0)
        # the vehicle that entered last but not just now (its station is running): the road is
        # pre-filled, and one of the first may be about to leave
        _, run, host, station = [a for a in assigns if a[0] < time.monotonic() - 0.5][-1]
        session.put(ks.down_key(run, host), cp.Release(station, -1).encode())
        _, err = sim.communicate(timeout=240)
        sub.undeclare()
        assert sim.returncode == 0, err
        report = json.loads((out / "cosim.json").read_text())
        forged = [f for f in report["faults"] if f["kind"] == "released_unasked"]
        assert [(f["vid"], f["host"]) for f in forged] == [(station, host)]
        assert report["counters"]["step_ack_timeouts"] == 0  # no barrier waited for the closed station
        assert report["counters"]["obus_killed"] == 1
    finally:
        if session is not None:
            session.close()
        if sim.poll() is None:
            sim.kill()


def test_a_hung_obu_is_given_up_after_one_timeout(tmp_path):
    # an OBU process stopped (SIGSTOP: it neither reads nor acks) is waited for once, then given
    # up like a dead one: the run goes on at its pace
    out = tmp_path / "run"
    sim = _start_run(out, random.randint(30000, 39999), step_timeout_s=5.0)
    stopped: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while not stopped and time.monotonic() < deadline:
            obus = _obu_processes(sim.pid)
            if len(obus) >= 3:  # the first: it runs a station or is about to get one
                stopped.append(obus[0])
                os.kill(obus[0], signal.SIGSTOP)
            time.sleep(0.2)
        assert stopped, "no OBU process came up"
        # waited for once: at a barrier step (then given up), a close, or its first Ready (then
        # its host gets no other station); before, every later barrier step or Ready waited again,
        # ~30 x step_timeout_s over the vehicle's time on the road
        _, err = sim.communicate(timeout=150)
        assert sim.returncode == 0, err
        report = json.loads((out / "cosim.json").read_text())
        counters, kinds = report["counters"], [f["kind"] for f in report["faults"]]
        assert counters["step_ack_timeouts"] + kinds.count("ready_timeout") >= 1
        assert counters["step_ack_timeouts"] <= 2 and kinds.count("ready_timeout") <= 1
    finally:
        for pid in stopped:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if sim.poll() is None:
            sim.kill()


def _obu_processes(pid: int) -> list[int]:
    """The OBU processes of simbridge ``pid``: the children of its zygote (``obu zygote`` forks
    them), oldest first."""
    procs = {}  # pid -> (ppid, start time, argv)
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
                procs[int(d.name)] = (int(stat[1]), int(stat[19]), (d / "cmdline").read_bytes())
            except OSError:
                continue
    zygotes = {p for p, (pp, _, argv) in procs.items() if pp == pid and b"zygote" in argv}
    return [p for _, p in sorted((t, p) for p, (pp, t, _) in procs.items() if pp in zygotes)]
