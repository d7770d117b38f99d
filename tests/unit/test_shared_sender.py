"""What the cores of a host share of a sender frame's checks beyond its parse and signature (the
certificate's validity and permission, the digest of the signed data), and ``TrustStore.knows_all``
(the test that lets a core skip learning a judged broadcast's certificates): each core gets what
it gets judging alone."""

from __future__ import annotations

import dataclasses
import hashlib

from obu.core.verify import Reason, VerdictCache, VerifyService
from obu.wire.seccrypto import PSID_SENDER_SUMMARY
from tests.unit.test_verify import PKI, T64, T_MS, _sender_frame


class _Unshared(VerdictCache):
    def __init__(self) -> None:
        super().__init__()
        self.senders = None  # type: ignore[assignment]
        self.packets = None  # type: ignore[assignment]


def _frames() -> list[tuple[bytes, int]]:
    """(sender frame, receive time): honest ones with the certificate and by digest, one signed
    with a ticket not yet valid, one replayed, one of a station claiming another's ticket."""
    out = [(_sender_frame(1, T_MS), T64 + 1000),
           (_sender_frame(2, T_MS), T64 + 1000),
           (_sender_frame(1, T_MS, ticket=PKI.tickets[1][1]), T64 + 2000),
           (_sender_frame(1, T_MS), T64 + 3000),
           (_sender_frame(1, T_MS + 500, with_certificate=False), T64 + 501_000),
           (_sender_frame(3, T_MS + 500, with_certificate=False), T64 + 501_000),
           (_sender_frame(2, T_MS + 1000, ticket=PKI.tickets[1][0]), T64 + 1_001_000)]
    return out


def test_shared_sender_facts_give_each_core_its_own_verdicts():
    shared = VerdictCache()
    cores = [VerifyService(PKI.trust_store(), cache=shared) for _ in range(3)]
    alone = [VerifyService(PKI.trust_store(), cache=_Unshared()) for _ in range(3)]
    # core 2 learns station 3's ticket first: the digest-signed frame of 3 passes for it alone
    for v in (cores[2], alone[2]):
        assert v.verify_sender(_sender_frame(3, T_MS), T64 + 500).ok
    for frame, now_us in _frames():
        for a, b in zip(cores, alone, strict=True):
            va, vb = a.verify_sender(frame, now_us), b.verify_sender(frame, now_us)
            assert (va.reason, va.ssp) == (vb.reason, vb.ssp)
    for a, b in zip(cores, alone, strict=True):
        assert a.counters == b.counters
        assert a._seen == b._seen and a._stations == b._stations
        assert a.unknown_signers == b.unknown_signers
    # by hand: two honest frames and the digest one of station 1 pass; the early ticket is not valid
    # yet, the repeated frame is a replay, station 3 by digest is unknown (but to core 2), the
    # station that claims 1's ticket is inconsistent
    assert {k: n for k, n in cores[0].counters.items() if n} == {
        "sender_ok": 3, "certificate_not_valid": 1, "replay": 1, "unknown_signer": 1, "inconsistent": 1}
    assert cores[2].counters["sender_ok"] == 5 and cores[2].counters["unknown_signer"] == 0
    ssp = PKI.tickets[1][0].certificate.permission(PSID_SENDER_SUMMARY).ssp
    assert cores[1].verify_sender(_sender_frame(1, T_MS + 1500), T64 + 1_501_000).ssp == ssp
    # the replay window keeps the SHA-256 of each accepted frame's signed data
    p = cores[0].verify_sender(_sender_frame(1, T_MS + 2000), T64 + 2_001_000).packet
    assert cores[0]._seen[(PKI.tickets[1][0].certificate.digest, p.generation_time_us)] == \
        hashlib.sha256(p.tbs).digest()
    assert cores[0].verify_sender(_sender_frame(1, T_MS + 2000), T64 + 2_002_000).reason is Reason.REPLAY


def test_knows_all_is_true_exactly_when_accept_would_learn_nothing():
    trust = PKI.trust_store()
    c1, c2, c3 = (PKI.tickets[s][0].certificate for s in (1, 2, 3))
    assert trust.accept(c1) is None and trust.accept(c2) is None
    copy1 = dataclasses.replace(c1)  # equal, another object: accept takes it as known
    assert copy1 is not c1 and copy1 == c1
    cases = [({}, True), ({c1.digest: c1}, True), ({c1.digest: c1, c2.digest: c2}, True),
             ({c1.digest: copy1}, True), ({c1.digest: c1, c3.digest: c3}, False),
             ({c3.digest: c3}, False), ({c1.digest: c2}, False)]
    for by_digest, expected in cases:
        assert trust.knows_all(by_digest) is expected, by_digest.keys()
    # and where it says so, accept indeed changes nothing
    before = dict(trust._tickets)
    assert all(trust.accept(c) is None for c in (c1, c2, copy1)) and trust._tickets == before
    assert trust.accept(c3) is None and trust.knows_all({c3.digest: c3})


def test_the_backend_hands_out_one_certificate_object_per_encoding():
    from obu.wire import geonet
    from obu.wire.secbackend import CryptoBackend
    from obu.wire.secured import parse_signed

    backend = CryptoBackend()
    frames = [_sender_frame(s, T_MS + dt) for s, dt in ((1, 0), (1, 500), (2, 0))]
    secured = [geonet.decode_frame(f).secured for f in frames]
    parsed = [backend.parse(b) for b in secured]
    assert parsed == [parse_signed(b) for b in secured]  # the same values as a parse of its own
    assert parsed[0].certificate is parsed[1].certificate
    assert parsed[2].certificate is not parsed[0].certificate
    assert parsed[2].certificate == PKI.tickets[2][0].certificate
    # a trust store that learned the ticket from the first frame holds the second's very object
    trust = PKI.trust_store()
    assert trust.accept(parsed[0].certificate) is None
    assert trust.ticket(parsed[1].certificate.digest) is parsed[1].certificate


def test_message_checks_index_their_certificates_by_digest():
    from obu.core.shared_checks import MessageChecks

    c1, c2 = (PKI.tickets[s][0].certificate for s in (1, 2))
    assert MessageChecks(None, (), (c1, c2)).by_digest == {c1.digest: c1, c2.digest: c2}
    assert MessageChecks(None, (), ()).by_digest == {}  # (knows_all of it: nothing to learn)
