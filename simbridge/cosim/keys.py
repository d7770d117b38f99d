"""How a signed run's credentials reach the OBU processes (shell): one file per assignment in a
run-private directory (docs/cosim.md, "Credentials"); for a host that joined (maybe on another
machine) sealed to its X25519 key in the Assign instead (``sealed_credentials``, obu/cosim/credbox.py).

The directory is made by ``tempfile.mkdtemp`` (mode 0700, owned by the run's user, a random name
under the temporary directory, not in the run folder that others may read); each file is created
with ``O_CREAT | O_EXCL`` and mode 0600, so no other user can open it and no earlier file or link
can be taken over. Its path goes in the ``Assign`` message; the host reads it once and unlinks it
(``take_credentials`` in obu/cosim/station.py); what is left at the end of the run is removed
with the directory. The
zenoh control keys are not used for keys: any client of the router may subscribe to them. The
revocation list is public and signed by the root; it goes over the control channel
(``protocol.Revoke``).
"""

from __future__ import annotations

import itertools
import logging
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from obu.cosim import protocol as cp
from obu.wire.timebase import TimeBase

log = logging.getLogger(__name__)


class CredentialDrop:
    """The credentials of one signed run: the PKI, the private directory, the revocations due."""

    def __init__(self, scenario: Any, config: Any, record_dir: Path | None = None) -> None:
        from simbridge.security import RevocationSchedule, run_pki, security_settings

        settings = security_settings(scenario)
        self.pki = run_pki(scenario, settings)
        self.certificate_period_ms = round(settings.certificate_period_s * 1000.0)
        self._schedule = RevocationSchedule(self.pki, settings, TimeBase.from_utc(config.start_utc))
        self.dir = Path(tempfile.mkdtemp(prefix="jamfront-keys-"))
        self._n = itertools.count()
        self._record_dir = record_dir  # [record] can: keep each vehicle's credentials with its bus

    def credentials_file(self, station: int) -> str:
        """A new 0600 file with the credentials of ``station``; its path for the Assign."""
        path = self.dir / f"obu-{station}-{next(self._n)}.cred"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        data = self.pki.credentials(station, certificate_period_ms=self.certificate_period_ms).to_bytes()
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        if self._record_dir is not None:
            from simbridge.security import record_credentials

            record_credentials(self._record_dir, station, data)
        return str(path)

    def forget(self, station: int) -> None:
        """The vehicle left: its tickets need not be held (issued again, the same, if asked)."""
        self.pki.forget(station)

    def sealed_credentials(self, station: int, host_key: bytes, run_id: str, host_id: str) -> bytes:
        """The credentials of ``station`` sealed to a joined host's X25519 key (``Hello.box_key``;
        obu/cosim/credbox.py): only that host can open them, for this run, station and host. A
        host that sent no key gets none (b""): its station fails its Ready, as without credentials."""
        if not host_key:
            return b""
        from obu.cosim.credbox import CredentialBoxError, seal

        data = self.pki.credentials(station, certificate_period_ms=self.certificate_period_ms).to_bytes()
        try:
            box = seal(data, host_key, run_id, station, host_id)
        except CredentialBoxError as exc:  # a Hello with a key that is none: no credentials
            log.warning("host %s: cannot seal credentials for station %d: %s", host_id, station, exc)
            return b""
        if self._record_dir is not None:
            from simbridge.security import record_credentials

            record_credentials(self._record_dir, station, data)
        return box

    def revocations_due(self, t_s: float) -> cp.Revoke | None:
        crl = self._schedule.due(t_s)
        return cp.Revoke(crl) if crl is not None else None

    def close(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


__all__ = ["CredentialDrop"]
