"""simbridge killed (SIGKILL) mid-run: every OBU process exits within 5 s, none is left behind."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]


def _descendants(pid: int) -> list[int]:
    """Children, grandchildren, ...: in process mode the OBU processes are forked by ``obu zygote``."""
    parent_of: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parent_of[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out: list[int] = []
    frontier = [pid]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parent_of.items() if pp == p]
        out.extend(kids)
        frontier.extend(kids)
    return out


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited (whoever adopted it may not have reaped it yet)


def _kill_all(sim: subprocess.Popen, kids: list[int]) -> None:
    """Never leave a process behind, even when the test fails."""
    if sim.poll() is None:
        sim.kill()
    for k in kids:
        if _running(k):
            os.kill(k, signal.SIGKILL)


def _obus_running(sim: subprocess.Popen, events: Path) -> list[int]:
    """simbridge's processes once OBU hosts run and stations exist (two event logs appeared)."""
    deadline = time.monotonic() + 60
    kids: list[int] = []
    while time.monotonic() < deadline:
        kids = _descendants(sim.pid)
        if kids and len(list(events.glob("obu-*.jsonl"))) >= 2:
            break
        assert sim.poll() is None, "simbridge ended early"
        time.sleep(0.1)
    assert kids, "no OBU host was started"
    return kids


@pytest.mark.parametrize("mode", ["process", "fleet"])
def test_obus_exit_when_simbridge_is_killed(tmp_path, mode):
    script = textwrap.dedent(f"""
        from simbridge import cosim
        from simbridge.scenario import SCENARIO_DIR, load_scenario
        sc = load_scenario(SCENARIO_DIR / "paper.toml", [
            "road.length_m=2000", "blockage.x_m=1500", "traffic.duration_s=600", "equipment.alpha=0.1",
            "cosim.router_port={random.randint(20000, 29999)}",
            "cosim.can_base_port=0"])
        cosim.run_{mode}(sc, {str(tmp_path)!r}, progress=False)
    """)
    sim = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    kids: list[int] = []
    try:
        kids = _obus_running(sim, tmp_path / "events")
        os.kill(sim.pid, signal.SIGKILL)
        sim.wait(5)
        t0 = time.monotonic()
        while any(_running(k) for k in kids) and time.monotonic() - t0 < 5.0:
            time.sleep(0.05)
        left = [k for k in kids if _running(k)]
        assert not left, f"OBU processes {left} still running 5 s after simbridge was killed"
    finally:
        _kill_all(sim, kids)


def test_simbridge_stopped_by_sigterm_writes_its_report(tmp_path):
    # SIGTERM (a timeout wrapper, systemd, kill): the run ends after its step, the report and the
    # run folder are written, the CLI says so in one line (exit 1), no OBU process is left
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "simbridge", "run", "config/scenarios/paper.toml", "--out", str(out),
           "--mode", "process", "--no-progress", "--no-figures",
           "--set", "road.length_m=2000", "--set", "blockage.x_m=1500", "--set", "traffic.duration_s=600",
           "--set", "equipment.alpha=0.1", "--set", f"cosim.router_port={random.randint(30000, 39999)}"]
    sim = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    kids: list[int] = []
    try:
        kids = _obus_running(sim, out / "events")
        os.kill(sim.pid, signal.SIGTERM)
        _, err = sim.communicate(timeout=60)
        assert sim.returncode == 1, err
        assert "Traceback" not in err and "stopped by SIGTERM" in err
        report = json.loads((out / "cosim.json").read_text())
        assert report["ended_early"] == "stopped by SIGTERM"
        assert (out / "run.json").is_file()
        assert not [k for k in kids if _running(k)]
    finally:
        _kill_all(sim, kids)
