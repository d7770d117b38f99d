"""The attacker scenario on real processes (config/scenarios/attack.toml, shortened): an attacker
process on the zenoh IVC keys against OBU processes (process mode) and an OBU fleet (fleet mode).

Security off (unsigned DENM broadcasts): the attack does damage (predictions of honest OBUs
resting on invented or altered messages, counted from the logs by simbridge/analysis/attack.py),
and it is part of the lockstep cycle (the same seed gives the same attack and the same logs in
process and fleet mode). Security on (signed, verified): no phantom prediction, and the honest
logs are those of the same run without an attacker, apart from the ``rejected`` lines of the
packets that do not even decode (random bytes, broken frames); everything the security gate
refuses is counted, not logged.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from obu.io.canio import UDP_HOP_LIMIT
from simbridge.attack_plan import KINDS

# every udp_multicast bus is opened by obu.canio with hop_limit=UDP_HOP_LIMIT (TTL 0), zenoh on
# 127.0.0.1 with scouting off; the session runs in the private network namespace
assert UDP_HOP_LIMIT == 0

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]
START_S = 40.0
# the paper scenario on a 2 km road with the jam early; the attack from 40 s to the end, its
# invented fronts 800 m ahead (2 km would leave the road), late replays after 30 s
SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=150",
         "equipment.alpha=0.1", "security.salt=jamfront-test-salt-not-secret"]
OFF, ON = ['obu.ivc.security="off"'], ['obu.ivc.security="on"']
ATTACK = [f"attack.start_s={START_S}", "attack.stop_s=150", "attack.replay_delay_s=30",
          "attack.forged_ahead_m=800"]


def _run(out: Path, scenario: str, mode: str, sets: list[str]) -> dict:
    cmd = [sys.executable, "-m", "simbridge", "run", str(ROOT / "config" / "scenarios" / scenario), "--out",
           str(out), "--mode", mode, "--no-progress", "--no-figures"]
    for s in sets:
        cmd += ["--set", s]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def _logs(out: Path) -> dict[str, list[str]]:
    return {p.name: p.read_text().splitlines() for p in sorted((out / "events").glob("obu-*.jsonl"))}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("attack")
    out = {k: base / k for k in ("off-process", "off-fleet", "on-process", "on-honest")}
    _run(out["off-process"], "attack.toml", "process", SHORT + OFF + ATTACK)
    _run(out["off-fleet"], "attack.toml", "fleet", SHORT + OFF + ATTACK)
    _run(out["on-process"], "attack.toml", "process", SHORT + ON + ATTACK)
    _run(out["on-honest"], "paper.toml", "process", SHORT + ON)  # the same run, no attacker
    return out


def _check_attack_ran(run: Path) -> dict:
    a = json.loads((run / "summary.json").read_text())["attack"]
    assert set(a["injected"]) == set(KINDS) and all(a["injected"][k] > 0 for k in KINDS), a["injected"]
    assert a["injected_total"] == sum(a["injected"].values())
    lines = [json.loads(x) for x in (run / "attack.jsonl").read_text().splitlines()]
    assert len(lines) == a["injected_total"] and min(x["t_ms"] for x in lines) >= START_S * 1000
    cosim = json.loads((run / "cosim.json").read_text())
    assert cosim["attack"]["returncode"] == 0 and cosim["attack"]["timeouts"] == 0
    assert cosim["attack"]["packets"] == a["injected_total"]
    assert cosim["counters"]["packets_missing"] == 0, cosim["faults"][:5]
    return a


def test_with_security_off_the_attack_makes_phantom_predictions(runs):
    a = _check_attack_ran(runs["off-process"])
    assert a["phantom_predictions"] > 0 and a["obus_with_phantom"] > 0
    assert a["first_phantom_t_s"] >= START_S
    # random bytes and broken copies reach the OBUs and are counted as rejected packets
    assert sum(a["rejected_by_reason"].values()) > 0


def test_the_attack_is_deterministic_in_process_and_fleet_mode(runs):
    assert _logs(runs["off-process"]) == _logs(runs["off-fleet"])
    process, fleet = (runs[k] / "attack.jsonl" for k in ("off-process", "off-fleet"))
    assert process.read_bytes() == fleet.read_bytes()


def test_with_security_on_the_attack_changes_no_honest_result(runs):
    a = _check_attack_ran(runs["on-process"])
    assert a["phantom_predictions"] == 0 and a["predictions"] > 0
    attacked, honest = _logs(runs["on-process"]), _logs(runs["on-honest"])
    assert set(attacked) == set(honest)  # the same vehicles carry OBUs

    def kept(lines: list[str]) -> list[str]:
        return [x for x in lines if json.loads(x)["kind"] != "rejected"]

    assert {k: kept(v) for k, v in attacked.items()} == {k: kept(v) for k, v in honest.items()}
    # the attack reached them: undecodable packets were logged, the rest refused by the gate
    rejected = sum(len(v) - len(kept(v)) for v in attacked.values())
    assert rejected > 0 and not any(len(v) != len(kept(v)) for v in honest.values())
    s_att, s_hon = (json.loads((runs[k] / "summary.json").read_text()) for k in ("on-process", "on-honest"))
    for key in ("first_warning", "predictions", "final_error"):
        assert s_att[key] == s_hon[key], key
    assert "attack" not in s_hon
    # the gates' refusals reach summary.json in process mode (summed from the OBUs' exit reports)
    sec_att, sec_hon = s_att["security_counters"], s_hon["security_counters"]
    assert sec_att["sec_bad_chain"] > 0 and sec_att["sec_replay"] > 0 and sec_att["sec_stale"] > 0
    assert sec_hon["sec_bad_chain"] == sec_hon["sec_replay"] == sec_hon["sec_stale"] == 0
