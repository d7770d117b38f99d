"""A run's security setup (simbridge side): the scenario PKI from the run seed and a salt only
simbridge knows, the credentials each OBU is handed, and the revocations due mid-run.

Scenario section ``[security]`` (all optional):

- ``salt = "text"``: a fixed salt (at least 16 bytes of UTF-8), so that the same seed gives the
  same certificates, signatures, logs and captures in every run mode (tests use it). Without it
  every run draws a fresh salt with ``os.urandom`` and its keys cannot be derived by anyone else.
- ``certificate_period_s``: how often a sender frame carries the full certificate instead of its
  digest (0, the default: every broadcast; see ``obu.core.security_gate``).
- ``revoke = [{ station = N, at_s = T }, ...]``: every ticket of vehicle N is revoked from
  simulated time T on; simbridge then issues a new revocation list signed by the root
  (``obu.wire.crl``), the OBUs check it (``obu.core.crl_check``) and refuse N's frames from then
  on (``RevocationSchedule``).

Whether a run is signed at all is the OBU setting ``obu.ivc.security`` (with the denm format).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from obu.wire.timebase import TimeBase
from simbridge.pki import ScenarioPki, build_pki

_KEYS = {"salt", "certificate_period_s", "revoke"}
SALT_BYTES = 32
# a signed list of this profile fits one secured packet (1496 bytes: about 90 entries of 15 bytes)
MAX_REVOCATIONS = 64


class SecuritySettingsError(ValueError):
    """A bad ``[security]`` section."""


@dataclass(frozen=True, slots=True)
class Revocation:
    station: int
    at_s: float


@dataclass(frozen=True, slots=True)
class SecuritySettings:
    salt: bytes | None  # None: a fresh salt per run
    certificate_period_s: float = 0.0
    revoke: tuple[Revocation, ...] = ()


def security_settings(scenario: Any) -> SecuritySettings:
    """The ``[security]`` section of a scenario, validated (unknown keys are errors)."""
    sect = scenario.section("security")
    extra = set(sect) - _KEYS
    if extra:
        raise SecuritySettingsError(f"[security] unknown keys {sorted(extra)}; known: {sorted(_KEYS)}")
    salt = sect.get("salt")
    if salt is not None and (not isinstance(salt, str) or len(salt.encode()) < 16):
        raise SecuritySettingsError("[security] salt must be a string of at least 16 bytes")
    period = sect.get("certificate_period_s", 0.0)
    if isinstance(period, bool) or not isinstance(period, int | float) or not 0.0 <= period <= 3600.0:
        raise SecuritySettingsError(f"[security] certificate_period_s = {period!r} is not in [0, 3600]")
    revs = []
    for i, r in enumerate(sect.get("revoke", [])):
        ok = (isinstance(r, dict) and set(r) == {"station", "at_s"} and isinstance(r["station"], int)
              and not isinstance(r["station"], bool) and isinstance(r["at_s"], int | float)
              and not isinstance(r["at_s"], bool) and r["at_s"] >= 0)
        if not ok:
            raise SecuritySettingsError(f"[security] revoke[{i}] = {r!r} is not {{ station = N, at_s = T }}")
        revs.append(Revocation(r["station"], float(r["at_s"])))
    if len({r.station for r in revs}) > MAX_REVOCATIONS:
        raise SecuritySettingsError(f"[security] revoke: at most {MAX_REVOCATIONS} stations (one list)")
    return SecuritySettings(None if salt is None else salt.encode(), float(period),
                            tuple(sorted(revs, key=lambda r: (r.at_s, r.station))))


def run_pki(scenario: Any, settings: SecuritySettings | None = None) -> ScenarioPki:
    """The PKI of one run: tickets are issued per vehicle when it is first equipped."""
    settings = settings or security_settings(scenario)
    salt = settings.salt if settings.salt is not None else os.urandom(SALT_BYTES)
    start_its_ms = TimeBase.from_utc(scenario.obu_config().start_utc).start_its_ms
    return build_pki(int(scenario.seed), salt, (), start_its_ms // 1000)


class RevocationSchedule:
    """The revocations of ``[security] revoke`` in time order; ``due(t_s)`` gives the new signed
    revocation list (``ScenarioPki.issue_crl``) when some take effect at or before t_s, else None."""

    def __init__(self, pki: ScenarioPki, settings: SecuritySettings, timebase: TimeBase) -> None:
        self._pki = pki
        self._pending = list(settings.revoke)
        self._timebase = timebase

    def due(self, t_s: float) -> bytes | None:
        from_us = None
        while self._pending and self._pending[0].at_s <= t_s + 1e-9:
            r = self._pending.pop(0)
            from_us = self._timebase.time64_us(r.at_s)
            self._pki.revoke(r.station, from_us)
        return None if from_us is None else self._pki.issue_crl(from_us)


def security_counts(run_dir: Any, core_counters: dict[str, int] | None = None) -> dict[str, int] | None:
    """The security gates' counters (``sec_*``, ``plaus_*``) summed over every OBU of a run, the
    same shape in every mode: an in-process run's from its ``core_`` counters, a process or fleet
    run's from the lines its OBUs wrote to ``obu_exits.jsonl`` at exit (obu/cosim/station.py; an
    OBU killed before its exit is missing). None for an unsigned run."""
    import json
    from pathlib import Path

    total: dict[str, int] = {}
    if core_counters and any(k.startswith("core_") for k in core_counters):  # in-process
        for k, v in core_counters.items():
            if k.startswith(("core_sec_", "core_plaus_")):
                total[k[len("core_"):]] = int(v)
        return dict(sorted(total.items())) or None
    exits = Path(run_dir) / "obu_exits.jsonl"
    lines = exits.read_text(encoding="utf-8", errors="replace").splitlines() if exits.exists() else []
    for line in lines:
        try:
            sec = json.loads(line).get("security")
        except (ValueError, AttributeError):
            continue  # a torn or foreign line: not counted
        if isinstance(sec, dict):
            for k, v in sec.items():
                if isinstance(v, int) and not isinstance(v, bool):
                    total[k] = total.get(k, 0) + v
    return dict(sorted(total.items())) or None


__all__ = ["Revocation", "RevocationSchedule", "SecuritySettings", "SecuritySettingsError", "run_pki",
           "security_counts", "security_settings"]


RECORDED_CREDENTIALS = "credentials"  # DIR/credentials/obu-<vid>.cred of a run with [record] can


def record_credentials(run_dir: Any, station: int, data: bytes) -> None:
    """Keep a vehicle's credentials with its recorded bus (``[record] can``), so that ``obu replay
    --credentials`` signs its frames as the live OBU did and the replayed event log is the live one
    byte for byte: a bench dump of a run's own keys, in a 0700 directory, the file 0600. A run
    whose keys must stay secret does not record its buses."""
    from pathlib import Path

    folder = Path(run_dir) / RECORDED_CREDENTIALS
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = folder / f"obu-{station}.cred"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
