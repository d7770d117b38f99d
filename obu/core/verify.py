"""The verify service: IEEE 1609.2 / TS 103 097 checks of received frames, in a fixed order, each
failure counted by its reason (pure).

Two layers (issue 12; the framing in docs/v2x.md):

- ``verify_sender(frame, now_us)``: a broadcast's sender frame (a secured SHB, psid
  ``PSID_SENDER_SUMMARY``), in this order: size (``max_frame_bytes``, before any decoding) ->
  decodable (a secured GN frame holding a signed packet of this profile) -> signer known (a
  certificate signer whose chain to the root is valid, or the digest of one learned before) and
  not revoked -> certificate valid at generationTime and permitted for the psid -> generationTime
  within ``freshness_us`` before and ``max_skew_us`` after the receiver's clock -> not a replay
  (the (signer, generationTime) pair seen inside the window; what is kept is the digest of the
  signed content, not of the bytes, since an ECDSA signature (r, s) has a twin (r, n - s)) ->
  signature valid -> claimed position and station consistent (the signed GN position vector's
  timestamp and position equal the header's generationTime and generationLocation, one station
  id per certificate, and the station the radio layer names, when given).
- ``verify_message(frame, now_us)``: a message frame (a DENM signed by its originator and
  forwarded unchanged): size -> decodable -> profile (psid 37, the full certificate as signer,
  a generationLocation, TS 103 097 clause 7.1.2) -> chain -> not revoked -> certificate valid at
  the DENM's generationTime and permitted for psid 37 (the SSP is returned: the caller checks the
  DENM's cause with ``seccrypto.den_ssp_permits`` once it has decoded the DENM) -> signature.
  No freshness and no replay check: a forwarded DENM comes back for as long as it is valid (its
  expiry at detectionTime + validityDuration, and duplicates, are the store's business). The
  verdict depends only on the bytes and the trust anchors, so it is kept by the frame's bytes
  (``VerdictCache``; a fleet host may share one among its cores); revocation, which depends on
  the receiver's clock, is checked on every call.

The ASN.1 decoder and the ECDSA check are passed in (``obu.wire.secured.CryptoBackend``), so that
this core module loads neither pycrate nor the cryptography library (whose OpenSSL binding
starts with ``threading``, which the pure core may not import).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Protocol

from obu.core.agecache import AgeCache
from obu.core.shared_checks import BlockMemo, PacketMemo, SenderFacts, SenderMemo
from obu.wire import geonet
from obu.wire.geonet import GeoNetError, GnFrame, SecuredFrame
from obu.wire.secprofile import PSID_DEN, PSID_SENDER_SUMMARY, SecuredError, sha256

if TYPE_CHECKING:
    from obu.wire.seccert import Certificate
    from obu.wire.secured import SignedPacket


class Backend(Protocol):
    """The ASN.1 parser and the ECDSA check (``obu.wire.secured.CryptoBackend``)."""

    # keep=False: bytes that will not come again (a sender frame), so nothing of them is cached
    def parse(self, data: bytes, keep: bool = True) -> SignedPacket: ...

    def verify(self, point: bytes, signature: bytes, tbs: bytes, signer_encoded: bytes,
               keep: bool = True) -> bool: ...

    def advance(self, now_us: int) -> None: ...  # the receiver's clock, for the ages of its caches


# the OBU passes [ivc] freshness_s (by default min(1 s, cycle / 2): ObuConfig.freshness_window_s)
DEFAULT_FRESHNESS_US = 1_000_000
DEFAULT_MAX_SKEW_US = 100_000  # a sender clock this far ahead of ours is tolerated
DEFAULT_CACHE_ENTRIES = 65_536
DEFAULT_RETAIN_US = 600_000_000  # a DENM's default validityDuration (600 s, config [ivc] max_age_s)


class Reason(StrEnum):
    """Why a frame was refused, in the order of the checks."""

    TOO_LARGE = "too_large"
    UNDECODABLE = "undecodable"
    PROFILE = "profile"
    UNKNOWN_SIGNER = "unknown_signer"
    BAD_CHAIN = "bad_chain"
    REVOKED = "revoked"
    EXPIRED = "certificate_not_valid"
    NOT_PERMITTED = "not_permitted"
    STALE = "stale"
    FUTURE = "future"
    REPLAY = "replay"
    BAD_SIGNATURE = "bad_signature"
    INCONSISTENT = "inconsistent"


@dataclass(frozen=True, slots=True)
class Verdict:
    reason: Reason | None  # None: accepted
    packet: SignedPacket | None = None
    frame: GnFrame | None = None  # the unwrapped GN frame, once accepted
    ssp: bytes | None = None  # the signer's SSP for the psid

    @property
    def ok(self) -> bool:
        return self.reason is None


@dataclass(slots=True)
class RevocationList:
    """Revoked certificates (HashedId8) and the Time64 from which each is revoked; ``crl_serial``
    and ``crl_digest``: the signed list they came from (``obu.core.crl_check``; -1: none yet)."""

    revoked_from_us: dict[bytes, int] = field(default_factory=dict)
    crl_serial: int = -1
    crl_digest: bytes = b""

    def revoke(self, digest: bytes, from_time64_us: int) -> None:
        old = self.revoked_from_us.get(digest)
        self.revoked_from_us[digest] = from_time64_us if old is None else min(old, from_time64_us)

    def is_revoked(self, digest: bytes, now_us: int) -> bool:
        t = self.revoked_from_us.get(digest)
        return t is not None and now_us >= t


class TrustStore:
    """The trust anchors (root, authorization authorities) and the tickets learned from verified
    frames. The root must be self-signed and each AA signed by it; else ValueError at construction."""

    def __init__(self, root: Certificate, authorities: Iterable[Certificate], backend: Backend,
                 revocations: RevocationList | None = None) -> None:
        self.backend = backend
        if root.issuer is not None or not self._signed_by(root, root, b""):
            raise ValueError("the root certificate is not validly self-signed")
        self.root = root
        self.revocations = revocations if revocations is not None else RevocationList()
        self._cas: dict[bytes, Certificate] = {root.digest: root}
        for aa in authorities:
            if aa.issuer != root.digest or not aa.is_ca or not self._signed_by(aa, root, root.encoded):
                raise ValueError(f"authority {aa.name!r} is not a CA certificate signed by the root")
            self._cas[aa.digest] = aa
        self._tickets: dict[bytes, Certificate] = {}

    def _signed_by(self, cert: Certificate, issuer: Certificate, issuer_encoded: bytes) -> bool:
        return self.backend.verify(issuer.verification_key, cert.signature, cert.tbs, issuer_encoded)

    def ticket(self, digest: bytes) -> Certificate | None:
        return self._tickets.get(digest)

    def knows_all(self, by_digest: Mapping[bytes, Certificate]) -> bool:
        """Whether every certificate of ``by_digest`` (by its digest) is a learned ticket equal to
        it, so that ``accept`` would return None for each and change nothing."""
        return self._tickets.items() >= by_digest.items()

    def accept(self, cert: Certificate) -> Reason | None:
        """Check a ticket's chain (issuer a known AA, validity inside it, psids it may issue, its
        signature); on success it is learned, so that its digest is known from then on."""
        known = self._tickets.get(cert.digest)
        if known is cert or (known is not None and known == cert):
            return None
        issuer = self._cas.get(cert.issuer) if cert.issuer is not None else None
        if issuer is None or cert.is_ca or issuer is self.root:
            return Reason.BAD_CHAIN
        if not issuer.start_s <= cert.start_s or cert.end_s > issuer.end_s:
            return Reason.BAD_CHAIN
        if issuer.issue_psids is not None and any(p.psid not in issuer.issue_psids for p in cert.permissions):
            return Reason.BAD_CHAIN
        if not self._signed_by(cert, issuer, issuer.encoded):
            return Reason.BAD_CHAIN
        self._tickets[cert.digest] = cert
        return None

    def revoked(self, cert: Certificate, now_us: int) -> bool:
        r = self.revocations
        return r.is_revoked(cert.digest, now_us) or (
            cert.issuer is not None and r.is_revoked(cert.issuer, now_us))


class VerdictCache:
    """Message-layer verdicts by frame bytes; may be shared. An entry goes once unused for
    ``retain_us`` of the receivers' clock (``obu.core.agecache``: a frame nobody sent for as long as
    a DENM is valid is not coming back), and the one used longest ago beyond ``max_entries``.
    ``sender_memo`` False: no ``SenderMemo`` (a host of one core: no other core hears its frames)."""

    def __init__(self, max_entries: int = DEFAULT_CACHE_ENTRIES, retain_us: int = DEFAULT_RETAIN_US,
                 sender_memo: bool = True) -> None:
        self.max_entries = max_entries
        self._d: AgeCache[bytes, Verdict] = AgeCache(retain_us, max_entries)
        self.hits = 0
        # what the cores sharing this cache also share of the other checks (obu/core/shared_checks.py)
        self.senders: SenderMemo | None = SenderMemo() if sender_memo else None
        self.packets = PacketMemo()
        self.blocks = BlockMemo()

    def __len__(self) -> int:
        return len(self._d)

    def get(self, frame: bytes, now_us: int) -> Verdict | None:
        v = self._d.get(frame, now_us)
        if v is not None:
            self.hits += 1
        return v

    def put(self, frame: bytes, verdict: Verdict, now_us: int) -> None:
        self._d.put(frame, verdict, now_us)


class VerifyService:
    """One receiver's checks. ``counters`` has one entry per Reason plus ``sender_ok`` and
    ``message_ok``. Not thread-safe; the shared VerdictCache holds only immutable verdicts."""

    def __init__(self, trust: TrustStore, *,
                 max_frame_bytes: int = geonet.MAX_FRAME_BYTES, freshness_us: int = DEFAULT_FRESHNESS_US,
                 max_skew_us: int = DEFAULT_MAX_SKEW_US, cache: VerdictCache | None = None) -> None:
        self.trust = trust
        self._backend = trust.backend
        self.max_frame_bytes = max_frame_bytes
        self.freshness_us = freshness_us
        self.max_skew_us = max_skew_us
        self.cache = cache if cache is not None else VerdictCache(sender_memo=False)  # its own: unshared
        self.counters: dict[str, int] = {r.value: 0 for r in Reason} | {"sender_ok": 0, "message_ok": 0}
        self._seen: dict[tuple[bytes, int], bytes] = {}  # (signer, generationTime) -> tbs digest
        self._seen_order: deque[tuple[int, tuple[bytes, int]]] = deque()
        self._stations: dict[bytes, int] = {}  # signer -> the station id it claims
        self.unknown_signers: set[bytes] = set()  # HashedId3 to ask for (inlineP2pcdRequest)

    def _refuse(self, reason: Reason, packet: SignedPacket | None = None) -> Verdict:
        self.counters[reason.value] += 1
        return Verdict(reason, packet)

    def _decode(self, frame: bytes, keep: bool = True) -> SignedPacket | Reason:
        if not isinstance(frame, bytes) or len(frame) > self.max_frame_bytes:
            return Reason.TOO_LARGE
        try:
            gn = geonet.decode_frame(frame)
            if not isinstance(gn, SecuredFrame):
                return Reason.UNDECODABLE  # an unsigned frame where a signed one is required
            return self._backend.parse(gn.secured, keep)
        except (GeoNetError, SecuredError):
            return Reason.UNDECODABLE

    def _signer(self, p: SignedPacket, now_us: int) -> Certificate | Reason:
        if p.certificate is not None:
            reason = self.trust.accept(p.certificate)
            if reason is not None:
                return reason
            cert = p.certificate
        else:
            found = self.trust.ticket(p.signer_digest)
            if found is None:
                self.unknown_signers.add(p.signer_digest[-3:])
                return Reason.UNKNOWN_SIGNER
            cert = found
        self.unknown_signers.discard(cert.digest[-3:])
        if self.trust.revoked(cert, now_us):
            return Reason.REVOKED
        return cert

    def _certificate_checks(self, p: SignedPacket, cert: Certificate, psid: int) -> Reason | bytes | None:
        """Validity at generationTime, then the permission; the SSP (or None) when both hold."""
        if not cert.valid_at_us(p.generation_time_us):
            return Reason.EXPIRED
        perm = cert.permission(psid) if p.psid == psid else None
        if perm is None:
            return Reason.NOT_PERMITTED
        return perm.ssp

    def _prune(self, now_us: int) -> None:
        horizon = now_us - self.freshness_us
        while self._seen_order and self._seen_order[0][0] < horizon:
            _, key = self._seen_order.popleft()
            self._seen.pop(key, None)

    def verify_sender(self, frame: bytes, now_us: int, station_id: int | None = None,
                      inner: GnFrame | None = None) -> Verdict:
        """Check a sender frame received at Time64 ``now_us`` (``station_id``: who the radio says
        sent it, if it says; ``inner``: the GN frame the wire already read from this frame's
        payload, ``DenmBroadcastView.sender_inner``, so that it is not decoded twice)."""
        self._backend.advance(now_us)
        facts = self._sender_facts(frame, now_us)
        p = facts.packet
        if isinstance(p, Reason):
            return self._refuse(p)
        cert = self._signer(p, now_us)
        if isinstance(cert, Reason):
            return self._refuse(cert, p)
        ssp = self._sender_certificate_checks(facts, p, cert)
        if isinstance(ssp, Reason):
            return self._refuse(ssp, p)
        age_us = now_us - p.generation_time_us
        if age_us > self.freshness_us:
            return self._refuse(Reason.STALE, p)
        if -age_us > self.max_skew_us:
            return self._refuse(Reason.FUTURE, p)
        self._prune(now_us)
        key = (cert.digest, p.generation_time_us)
        if key in self._seen:
            return self._refuse(Reason.REPLAY, p)
        if not self._signature_ok(facts, p, cert):
            return self._refuse(Reason.BAD_SIGNATURE, p)
        if facts.inner is None:
            facts.inner = _inner_consistent(p, inner)
        found = self._consistent(facts.inner, cert, station_id)
        if found is None:
            return self._refuse(Reason.INCONSISTENT, p)
        if facts.tbs_digest is None:
            facts.tbs_digest = sha256(p.tbs)
        self._seen[key] = facts.tbs_digest
        self._seen_order.append((p.generation_time_us, key))
        self._stations.setdefault(cert.digest, found.source.station_id)
        self.counters["sender_ok"] += 1
        return Verdict(None, p, found, ssp)

    def _sender_facts(self, frame: bytes, now_us: int) -> SenderFacts:
        """The frame's receiver-independent facts, from the memo the cores of a host share
        (``shared_checks.SenderMemo``; a frame that does not parse is refused again each time).
        A sender frame is new each time: the backend keeps neither its parse nor its ECDSA verdict."""
        memo = getattr(self.cache, "senders", None)
        if memo is None or not isinstance(frame, bytes) or len(frame) > self.max_frame_bytes:
            return SenderFacts(self._decode(frame, False))
        facts = memo.get(frame, now_us)
        if facts is None:
            facts = SenderFacts(self._decode(frame, False))
            if not isinstance(facts.packet, Reason):
                memo.put(frame, facts, now_us)
        return facts

    def _sender_certificate_checks(self, facts: SenderFacts, p: SignedPacket, cert: Certificate
                                   ) -> Reason | bytes | None:
        """``_certificate_checks`` for the sender PSID: a function of the packet and the certificate
        alone, so asked once per sender frame and certificate."""
        return facts.for_certificate("certificate", cert,
                                     lambda: self._certificate_checks(p, cert, PSID_SENDER_SUMMARY))

    def _signature_ok(self, facts: SenderFacts, p: SignedPacket, cert: Certificate) -> bool:
        return facts.for_certificate("signature", cert, lambda: self._backend.verify(
            cert.verification_key, p.signature, p.tbs, cert.encoded, False))

    def _consistent(self, inner: GnFrame | bool, cert: Certificate, station_id: int | None) -> GnFrame | None:
        if not isinstance(inner, GnFrame):
            return None
        src = inner.source
        if station_id is not None and station_id != src.station_id:
            return None
        bound = self._stations.get(cert.digest)
        if bound is not None and bound != src.station_id:
            return None
        return inner

    def verify_message(self, frame: bytes, now_us: int) -> Verdict:
        """Check a message frame (a forwarded, originator-signed DENM) received at ``now_us``."""
        return self._replay_cached(self.message_verdict(frame, now_us), now_us)

    def message_verdict(self, frame: bytes, now_us: int) -> Verdict:
        """What ``verify_message`` finds from the bytes alone (cached), before this receiver's
        revocation check; nothing is counted."""
        self._backend.advance(now_us)
        cached = self.cache.get(frame, now_us) if isinstance(frame, bytes) else None
        if cached is not None:
            return cached
        verdict = self._message_verdict(frame)
        if verdict.reason not in (Reason.TOO_LARGE, Reason.UNDECODABLE) and isinstance(frame, bytes):
            self.cache.put(frame, verdict, now_us)  # undecodable junk is cheap to refuse again: not kept
        return verdict

    def _message_verdict(self, frame: bytes) -> Verdict:
        """Everything that depends on the bytes alone (not counted: the caller counts)."""
        p = self._decode(frame)
        if isinstance(p, Reason):
            return Verdict(p)
        cert = p.certificate
        if p.psid != PSID_DEN or cert is None or p.location_e7 is None:
            return Verdict(Reason.PROFILE, p)
        reason = self.trust.accept(cert)
        if reason is not None:
            return Verdict(reason, p)
        ssp = self._certificate_checks(p, cert, PSID_DEN)
        if isinstance(ssp, Reason):
            return Verdict(ssp, p)
        if not self._backend.verify(cert.verification_key, p.signature, p.tbs, cert.encoded):
            return Verdict(Reason.BAD_SIGNATURE, p)
        try:
            inner = geonet.decode_inner(p.payload)
        except GeoNetError:
            return Verdict(Reason.PROFILE, p)
        if not inner.header_type.is_gbc or inner.btp_port != geonet.BTP_PORT_DENM:
            return Verdict(Reason.PROFILE, p)
        return Verdict(None, p, inner, ssp)

    def _replay_cached(self, verdict: Verdict, now_us: int) -> Verdict:
        """Count a (possibly cached) verdict; revocation is checked here, at the receiver's time."""
        p = verdict.packet
        if verdict.ok and p is not None and p.certificate is not None:
            self.trust.accept(p.certificate)  # learned here too (a shared cache skips the chain check)
            if self.trust.revoked(p.certificate, now_us):
                verdict = Verdict(Reason.REVOKED, p)
        if verdict.reason is None:
            self.counters["message_ok"] += 1
        else:
            self.counters[verdict.reason.value] += 1
        return verdict


def _inner_consistent(p: SignedPacket, decoded: GnFrame | None = None) -> GnFrame | bool:
    """The inner GN frame of a sender frame if its header agrees with the signed header (an SHB
    to the sender-summary port, the same timestamp and position), else False. ``decoded``: that
    frame as the caller already decoded it from ``p.payload`` (else it is decoded here)."""
    if decoded is not None:
        inner = decoded
    else:
        try:
            inner = geonet.decode_inner(p.payload)
        except GeoNetError:
            return False
    src = inner.source
    if inner.header_type is not geonet.HeaderType.SHB or inner.btp_port != geonet.BTP_PORT_SENDER_SUMMARY:
        return False
    if src.timestamp_ms != geonet.tst_ms(p.generation_time_us // 1000):
        return False
    if p.location_e7 is not None and p.location_e7 != (src.lat_e7deg, src.lon_e7deg):
        return False
    return inner


__all__ = ["Reason", "RevocationList", "TrustStore", "Verdict", "VerdictCache", "VerifyService"]
