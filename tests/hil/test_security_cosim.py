"""A signed co-simulation in process mode: credentials reach each OBU through a 0600 file in a
run-private directory (read once, unlinked), a revocation mid-run makes every OBU refuse the
revoked vehicle from then on (the list signed by the root; a forged list before it changes
nothing), the event logs equal the in-process run's byte for byte, and so do the security
counters summed for summary.json (the forged list's refusals among them)."""

from __future__ import annotations

import json
import os
import random
import stat
from collections import Counter
from pathlib import Path

import pytest

from obu.wire.crl import PSID_CRL, CrlContents, encode_crl_contents, hashed_id10
from obu.wire.secured import sign
from simbridge import cosim
from simbridge.cosim import keys
from simbridge.inprocess import run_inprocess
from simbridge.pki import build_pki
from simbridge.scenario import SCENARIO_DIR, load_scenario
from simbridge.security import RevocationSchedule, security_counts

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

SHORT = ["road.length_m=2000", "blockage.x_m=1500", "blockage.start_s=20", "traffic.duration_s=100",
         "equipment.alpha=0.1", "security.salt=jamfront-test-salt-not-secret"]
REVOKE_AT_S = 50.0
FORGED_AT_S = 30.0


def _scenario(*extra: str):
    ports = [f"cosim.router_port={random.randint(20000, 29999)}",
             "cosim.can_base_port=0"]
    return load_scenario(SCENARIO_DIR / "paper.toml", [*SHORT, *ports, *extra])


def _logs(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run_dir / "events").glob("obu-*.jsonl"))}


def _received_from(run_dir: Path, after_s: float) -> Counter:
    c: Counter = Counter()
    for data in _logs(run_dir).values():
        for line in data.decode().splitlines():
            e = json.loads(line)
            if e["kind"] == "received" and e["t_s"] >= after_s:
                c[e["sender_id"]] += 1
    return c


def _forge_a_list_at(t_s: float, victim: int, monkeypatch) -> None:
    """At ``t_s`` simbridge hands out, besides the real lists, a list revoking ``victim`` that
    claims the run's root as signer but is signed with another key (an attacker's)."""
    due = RevocationSchedule.due

    def forged_due(self, now_s: float):
        crl = due(self, now_s)
        if crl is None and abs(now_s - t_s) < 1e-6:
            pki = self._pki
            evil = build_pki(1, b"attacker-salt-0123456789", [], pki.root.start_s)
            cert = pki.tickets_of(victim)[0].certificate
            issue = self._timebase.time64_us(t_s) // 1_000_000
            body = encode_crl_contents(CrlContents(pki.root.digest, issue, issue + 3600, 99,
                                                   ((hashed_id10(cert.encoded), cert.end_s),)))
            return sign(body, evil.issuer.root_key, pki.root, psid=PSID_CRL,
                        generation_time_us=issue * 1_000_000, with_certificate=False)
        return crl
    monkeypatch.setattr(RevocationSchedule, "due", forged_due)


def test_revocation_mid_run_in_process_and_process_mode(tmp_path, monkeypatch):
    plain = run_inprocess(_scenario(), tmp_path / "plain", progress=False)
    assert plain.counters["core_sec_sender_ok"] > 0
    victim, heard = _received_from(tmp_path / "plain", REVOKE_AT_S).most_common(1)[0]
    assert heard > 0
    revoke = f"security.revoke=[{{station={victim}, at_s={REVOKE_AT_S}}}]"
    _forge_a_list_at(FORGED_AT_S, victim, monkeypatch)  # in both modes: refused, counted, no effect
    inproc = run_inprocess(_scenario(revoke), tmp_path / "inprocess", progress=False)
    assert _received_from(tmp_path / "inprocess", REVOKE_AT_S)[victim] == 0
    assert inproc.counters["core_sec_revoked"] >= heard
    before = {k: v for k, v in _received_from(tmp_path / "plain", 0.0).items()}
    assert _received_from(tmp_path / "inprocess", 0.0)[victim] == before[victim] - heard
    made: list[Path] = []
    modes: list[int] = []
    init, write = keys.CredentialDrop.__init__, keys.CredentialDrop.credentials_file

    def record_init(self, *a, **kw):
        init(self, *a, **kw)
        made.append(self.dir)
        modes.append(stat.S_IMODE(self.dir.stat().st_mode))

    def record_file(self, station):
        path = write(self, station)
        modes.append(stat.S_IMODE(os.stat(path).st_mode))  # before the host has the path
        return path

    monkeypatch.setattr(keys.CredentialDrop, "__init__", record_init)
    monkeypatch.setattr(keys.CredentialDrop, "credentials_file", record_file)
    cosim.run_process(_scenario(revoke), tmp_path / "process", progress=False)
    assert modes[0] == 0o700 and len(modes) > 10 and set(modes[1:]) == {0o600}
    assert len(made) == 1 and not made[0].exists()  # read, unlinked, the directory removed
    assert _logs(tmp_path / "process") == _logs(tmp_path / "inprocess")
    # the gates' counters as summary.json has them: the process-mode run's, summed from what its
    # OBUs report at exit, equal the in-process run's; the signed list was applied, nothing refused
    counts = security_counts(tmp_path / "inprocess", inproc.counters)
    assert counts["sec_crl_ok"] > 0 and counts["sec_revoked"] >= heard
    assert counts["sec_crl_bad_signature"] > 0  # the forged list, at every OBU running at 30 s
    assert not any(v for k, v in counts.items()
                   if k.startswith("sec_crl_") and k not in ("sec_crl_ok", "sec_crl_bad_signature"))
    assert security_counts(tmp_path / "process") == counts
