"""The scenario PKI: a root CA, an authorization authority and pseudonym certificates
(authorization tickets) for every equipped vehicle, all derived from the run seed (pure).

It lives in simbridge, not in the OBU: simbridge plays the PKI operator, the only party that
knows the salt the keys come from and the only one that issues certificates; an OBU receives its
own tickets and keys (over a channel only it can read, set up at assignment), the root and AA
certificates and the revocation list (signed by the root, ``issue_crl``), and never creates keys
itself. Everything an OBU needs to
verify is in ``obu.core.verify`` and ``obu.wire.secured``.

Keys: HKDF-SHA256 (RFC 5869) of the run seed (8 bytes, big-endian) with the salt, one ``info``
label per key (``jamfront-pki/v1/root``, ``.../aa``, ``.../at/<station>/<index>``); 32 output
bytes become a P-256 scalar (``seccrypto.private_key``). With deterministic signatures the same
seed and salt give the same certificates, byte for byte, in every run mode. Tests use a fixed salt.

Certificates (TS 103 097 profile, ``obu.wire.seccert.issue_certificate``): the root is
self-signed, may issue for all psids, chain length 2; the AA is signed by the root and may issue
psid 37 (DEN) and the sender-summary psid; each ticket carries psid 37 with the DEN SSP of the
causes the vehicle may send, and the sender-summary psid, valid for ``ticket_hours`` from its own
start: a vehicle's tickets follow one another (ticket ``i`` starts ``i * ticket_hours`` after the
scenario start), so a run longer than one ticket changes pseudonyms.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from obu.core.verify import RevocationList, TrustStore
from obu.wire import seccrypto
from obu.wire.crl import PSID_CRL, CrlContents, encode_crl_contents, hashed_id10
from obu.wire.secbackend import CryptoBackend
from obu.wire.seccert import Certificate, Permission, issue_certificate
from obu.wire.seccrypto import PSID_DEN, PSID_SENDER_SUMMARY, den_ssp
from obu.wire.secsigner import Credentials
from obu.wire.secured import sign

TEST_SALT = b"jamfront-test-salt-not-secret"
# the causes this project's DENMs use (obu.wire.denm.CAUSE_BY_FRONT): 27 and 1
DEFAULT_CAUSES = (1, 27)
ROOT_HOURS = 24 * 365
AA_HOURS = 24 * 90
CRL_NEXT_S = 3600  # nextCrl: an hour after issueDate (not enforced by the OBUs: lists come on change)


def derive_key(seed: int, salt: bytes, label: str) -> ec.EllipticCurvePrivateKey:
    """The P-256 key of ``label`` for this run: HKDF-SHA256(seed, salt, info = label)."""
    if not isinstance(salt, bytes) or len(salt) < 16:
        raise ValueError("the PKI salt must be at least 16 bytes")
    okm = HKDF(algorithm=hashes.SHA256(), length=32, salt=salt,
               info=b"jamfront-pki/v1/" + label.encode()).derive((int(seed) & (2**64 - 1)).to_bytes(8, "big"))
    return seccrypto.private_key(okm)


@dataclass(frozen=True, slots=True)
class Ticket:
    """One authorization ticket with its private key (32-byte scalar, for the OBU's signer)."""

    certificate: Certificate
    key: ec.EllipticCurvePrivateKey

    def private_bytes(self) -> bytes:
        return self.key.private_numbers().private_value.to_bytes(32, "big")


@dataclass(frozen=True, slots=True)
class _Issuer:
    """What issuing a vehicle's tickets later needs (simbridge only: the AA key)."""

    seed: int
    salt: bytes
    aa_key: ec.EllipticCurvePrivateKey
    root_key: ec.EllipticCurvePrivateKey  # signs the revocation lists (the root is the CRACA)
    start_time32_s: int
    tickets_per_vehicle: int
    ticket_hours: int
    causes: tuple[int, ...]


@dataclass(slots=True)
class ScenarioPki:
    root: Certificate
    aa: Certificate
    tickets: dict[int, tuple[Ticket, ...]]
    revocations: RevocationList = field(default_factory=RevocationList)
    issuer: _Issuer | None = None
    crl: bytes = b""  # the latest signed revocation list (``issue_crl``; b"": none issued)
    _revoked: dict[bytes, int] = field(default_factory=dict)  # HashedId10 -> expiry Time32
    _crl_serial: int = -1

    def tickets_of(self, station_id: int) -> tuple[Ticket, ...]:
        """A vehicle's tickets, issued when first asked for (the same bytes whenever that is)."""
        own = self.tickets.get(station_id)
        if own is None:
            if self.issuer is None:
                raise KeyError(f"station {station_id} has no tickets")
            own = self.tickets[station_id] = _issue_tickets(self.issuer, self.aa, station_id)
        return own

    def forget(self, station_id: int) -> None:
        """Drop a vehicle's tickets (it left) when they can be issued again, the same bytes, by
        ``tickets_of``: so a run holds the tickets of the vehicles on the road, not of all it had."""
        if self.issuer is not None:
            self.tickets.pop(station_id, None)

    def credentials(self, station_id: int, time32_s: int | None = None, *,
                    certificate_period_ms: int = 0) -> Credentials:
        """What one OBU is handed: its ticket (the one valid at ``time32_s``, else the first) and
        key, the root and AA certificates and the revocation list as it stands."""
        own = self.tickets_of(station_id)
        t = own[0] if time32_s is None else self.ticket_at(station_id, time32_s)
        return Credentials(t.certificate, t.private_bytes(), self.root, self.aa, self.crl,
                           certificate_period_ms)

    def trust_store(self, backend: CryptoBackend | None = None) -> TrustStore:
        """What every OBU is given: the root, the AA, the revocation list (no ticket keys)."""
        return TrustStore(self.root, (self.aa,), backend or CryptoBackend(), self.revocations)

    def ticket_at(self, station_id: int, time32_s: int) -> Ticket:
        """The ticket a vehicle signs with at a time (the last one that has started)."""
        own = self.tickets_of(station_id)
        valid = [t for t in own if t.certificate.start_s <= time32_s]
        return valid[-1] if valid else own[0]

    def revoke(self, station_id: int, from_time64_us: int) -> None:
        """Revoke every ticket of a vehicle from ``from_time64_us`` on (the list OBUs receive)."""
        for t in self.tickets_of(station_id):
            self.revocations.revoke(t.certificate.digest, from_time64_us)
            self._revoked[hashed_id10(t.certificate.encoded)] = t.certificate.end_s

    def issue_crl(self, issue_time64_us: int) -> bytes:
        """The next full hash-based revocation list (every certificate revoked so far), issued at
        ``issue_time64_us`` (to the second, Time32) and signed by the root; kept as ``crl``."""
        if self.issuer is None:
            raise ValueError("this PKI holds no root key: it cannot sign a revocation list")
        issue_s = issue_time64_us // 1_000_000
        self._crl_serial += 1
        contents = CrlContents(self.root.digest, issue_s, issue_s + CRL_NEXT_S, self._crl_serial,
                               tuple(sorted(self._revoked.items())))
        self.crl = sign(encode_crl_contents(contents), self.issuer.root_key, self.root,
                        psid=PSID_CRL, generation_time_us=issue_s * 1_000_000, with_certificate=False)
        return self.crl


def build_pki(seed: int, salt: bytes, station_ids: Iterable[int], start_time32_s: int, *,
              tickets_per_vehicle: int = 1, ticket_hours: int = 24,
              causes: tuple[int, ...] = DEFAULT_CAUSES) -> ScenarioPki:
    """The PKI of one run: the same arguments give the same certificates."""
    root_key = derive_key(seed, salt, "root")
    root = issue_certificate(seccrypto.compressed_point(root_key), root_key, None, start_s=start_time32_s,
                             duration_hours=ROOT_HOURS, permissions=[], name="jamfront-root",
                             issue_psids=None, chain_below=2)
    aa_key = derive_key(seed, salt, "aa")
    aa = issue_certificate(seccrypto.compressed_point(aa_key), root_key, root, start_s=start_time32_s,
                           duration_hours=AA_HOURS, permissions=[], name="jamfront-aa",
                           issue_psids=(PSID_DEN, PSID_SENDER_SUMMARY))
    issuer = _Issuer(seed, salt, aa_key, root_key, start_time32_s, tickets_per_vehicle, ticket_hours,
                     tuple(causes))
    tickets = {sid: _issue_tickets(issuer, aa, sid) for sid in sorted(set(station_ids))}
    return ScenarioPki(root, aa, tickets, issuer=issuer)


def _issue_tickets(issuer: _Issuer, aa: Certificate, sid: int) -> tuple[Ticket, ...]:
    perms = [Permission(PSID_DEN, den_ssp(issuer.causes)), Permission(PSID_SENDER_SUMMARY)]
    own = []
    for i in range(issuer.tickets_per_vehicle):
        key = derive_key(issuer.seed, issuer.salt, f"at/{sid}/{i}")
        cert = issue_certificate(seccrypto.compressed_point(key), issuer.aa_key, aa,
                                 start_s=issuer.start_time32_s + i * issuer.ticket_hours * 3600,
                                 duration_hours=issuer.ticket_hours, permissions=perms)
        own.append(Ticket(cert, key))
    return tuple(own)


__all__ = ["TEST_SALT", "ScenarioPki", "Ticket", "build_pki", "derive_key"]
