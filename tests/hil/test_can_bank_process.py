"""HIL: simbridge's VehicleBusBank on udp_multicast with two real ``obu run`` processes, one channel
each, recorded to candump logs in a run folder (in the session's private network namespace, the
``private_netns`` fixture of tests/conftest.py, where the machine allows it).

``python -m tests.hil.test_can_bank_process BASE_PORT DIR`` is the harness; it prints one JSON object.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from obu.io.canio import UDP_HOP_LIMIT
from tests.hil.test_can_obu_process import ROOT
from tests.procs import terminate

# every udp_multicast bus in this file is opened by obu.canio with hop_limit=UDP_HOP_LIMIT:
# multicast TTL 0, nothing leaves this machine
assert UDP_HOP_LIMIT == 0

VIDS = (4, 9)
STEPS = 40  # 20 s of GNSS time

# paced: on the wall clock, so `make test` runs it alone; private_netns: tests/conftest.py
pytestmark = [pytest.mark.hil, pytest.mark.paced, pytest.mark.usefixtures("private_netns")]


def _x_m(vid: int, k: int) -> float:
    """25 m/s in the driving direction of carriageway vid % 2."""
    return 1000.0 * vid + 12.5 * k * (1 if vid % 2 == 0 else -1)


def harness(base_port: int, out: Path) -> dict[str, Any]:
    from obu.wire.canframes import ObuStatusFrame
    from simbridge.canbus import VehicleBusBank

    procs: dict[int, subprocess.Popen] = {}
    statuses: dict[int, list[bool]] = {v: [] for v in VIDS}
    with VehicleBusBank("udp_multicast", base_port=base_port, record_dir=out / "can") as bank:
        try:
            for vid in VIDS:
                ep = bank.open(vid)
                procs[vid] = subprocess.Popen(
                    [sys.executable, "-m", "obu", "run", "--station-id", str(vid), *ep.obu_args(),
                     "--events", str(out / "events" / f"obu-{vid}.jsonl"), "--wall-stale-timeout-s", "0"],
                    cwd=ROOT, stderr=subprocess.PIPE, text=True)
            # start-up: repeat the first step until both OBUs answer (the first status frame)
            deadline = time.monotonic() + 60.0
            answered: set[int] = set()
            k = 0
            while answered != set(VIDS):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"OBUs did not answer: {set(VIDS) - answered}")
                for vid in VIDS:
                    bank.send(vid, bank.encode_messages(vid, 0.5 * k, 25.0, _x_m(vid, k), vid % 2))
                k += 1
                time.sleep(0.1)
                answered |= {o.vid for o in bank.drain(0.5 * k)}
            k0 = k
            for k in range(k0, k0 + STEPS):
                t = 0.5 * k
                for vid in VIDS:
                    bank.send(vid, bank.encode_messages(vid, t, 25.0, _x_m(vid, k), vid % 2))
                time.sleep(0.01)
                for o in bank.drain(t):
                    if isinstance(o.frame, ObuStatusFrame):
                        statuses[o.vid].append(o.frame.stale)
            time.sleep(0.3)
            for o in bank.drain(0.5 * (k0 + STEPS)):
                if isinstance(o.frame, ObuStatusFrame):
                    statuses[o.vid].append(o.frame.stale)
            stats = bank.stats()
        finally:
            codes = {}
            for vid, p in procs.items():
                terminate(p)
                codes[vid] = p.returncode
    return {"statuses": {str(v): s for v, s in statuses.items()}, "stats": stats, "codes": codes,
            "k0": k0}


def test_bank_drives_obu_processes_and_records_both_directions(tmp_path):
    base_port = random.randint(40000, 59000)
    cmd = [sys.executable, "-m", "tests.hil.test_can_bank_process", str(base_port), str(tmp_path)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-4000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(res["codes"].values()) == {0}
    # one status per second of GNSS time from each OBU: about STEPS / 2, none stale
    for vid in VIDS:
        s = res["statuses"][str(vid)]
        assert STEPS // 2 - 2 <= len(s) <= STEPS // 2 + 2, s
        assert not any(s)
    assert res["stats"]["rejected"] == {} and res["stats"]["send_errors"] == 0
    # the run folder has a candump log per vehicle that cantools decodes, with both directions
    for vid in VIDS:
        log = tmp_path / "can" / f"obu-{vid}.log"
        with log.open("rb") as f:
            d = subprocess.run([sys.executable, "-m", "cantools", "decode",
                                str(ROOT / "config" / "vehicle.dbc")],
                               stdin=f, capture_output=True, text=True, timeout=120)
        assert d.returncode == 0
        assert d.stdout.count("GnssTime(") == res["k0"] + STEPS
        assert d.stdout.count("ObuStatus(") >= STEPS // 2 - 2
        events = (tmp_path / "events" / f"obu-{vid}.jsonl").read_text().splitlines()
        assert any(json.loads(e)["kind"] == "sent" for e in events)


if __name__ == "__main__":
    out_ = harness(int(sys.argv[1]), Path(sys.argv[2]))
    sys.stdout.write(json.dumps(out_) + "\n")
