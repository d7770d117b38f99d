"""OBU_PART_TIMES in real processes: a started ``obu replay`` and one forked by the zygote each
write their part times at their end, with the same calls, and the core got one sample per GNSS
time frame of the recorded log (counted here with python-can's reader and the DBC)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest

from obu.io.parttimes import NAMES_ENV, PARTS_ENV

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "tests" / "data" / "jam_profile.log"
NAMES = "obu.core.obu_core:ObuCore.on_sample,obu.io.node:ObuNode.run_cycle,obu.no_such:f"


def _reports(d: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(d.glob("parts-*.json"))]


def _gnss_time_frames() -> int:
    db = cantools.database.load_file(ROOT / "config" / "vehicle.dbc")
    frame_id = db.get_message_by_name("GnssTime").frame_id
    with can.LogReader(str(LOG)) as reader:
        return sum(1 for m in reader if m.arbitration_id == frame_id and not m.is_error_frame)


def test_started_and_forked_processes_report_the_same_calls(tmp_path):
    direct_dir, forked_dir = tmp_path / "direct", tmp_path / "forked"
    direct_dir.mkdir()
    forked_dir.mkdir()
    replay = ["--log-level", "ERROR", "replay", str(LOG), "--events", str(tmp_path / "ev.jsonl")]
    subprocess.run([sys.executable, "-m", "obu", *replay], cwd=ROOT, check=True, timeout=60,
                   env={**os.environ, PARTS_ENV: str(direct_dir), NAMES_ENV: NAMES})
    env = {**os.environ, PARTS_ENV: str(forked_dir), NAMES_ENV: NAMES}
    z = subprocess.Popen([sys.executable, "-m", "obu", "--log-level", "ERROR", "zygote", "--parent-pid",
                          str(os.getpid())], cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
    try:
        request = {"tag": "a", "argv": replay, "log": str(tmp_path / "a.log")}
        z.stdin.write(json.dumps(request).encode() + b"\n")
        z.stdin.flush()
        pid = json.loads(z.stdout.readline())["pid"]
        assert json.loads(z.stdout.readline()) == {"exit": pid, "code": 0}
    finally:
        z.stdin.close()
        assert z.wait(timeout=20) == 0
    (direct,) = _reports(direct_dir)
    by_command = {r["command"]: r for r in _reports(forked_dir)}
    assert set(by_command) == {"replay", "zygote"}   # the child's and, at its end, the zygote's
    forked = by_command["replay"]
    assert forked["pid"] == pid and by_command["zygote"]["parts"] == {}  # the zygote ran no part
    calls = {k: v["calls"] for k, v in direct["parts"].items()}
    assert calls == {k: v["calls"] for k, v in forked["parts"].items()}
    assert calls["ObuCore.on_sample"] == _gnss_time_frames()
    assert 0 < calls["ObuNode.run_cycle"] < calls["ObuCore.on_sample"]
    assert direct["missing"] == forked["missing"] == ["obu.no_such:f"]
