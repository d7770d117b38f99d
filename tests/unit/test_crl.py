"""The signed revocation list (issue 12): the CrlContents COER against asn1tools' OER codec of the
same ASN.1 (an independent implementation), and the OBU's checks before it applies a list: a
forged, unsigned, older or broken list is refused and counted, never applied, never a crash."""

from __future__ import annotations

import contextlib

import asn1tools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from obu.core.config import ObuConfig
from obu.core.obu_core import ObuCore
from obu.wire.crl import PSID_CRL, CrlContents, decode_crl_contents, encode_crl_contents, hashed_id10
from obu.wire.secprofile import PSID_SENDER_SUMMARY, SecuredError, sha256
from obu.wire.secured import sign
from obu.wire.timebase import TimeBase
from simbridge.pki import TEST_SALT, build_pki
from tests.corepair import cruise

# the subset of Ieee1609Dot2CrlBaseTypes (IEEE 1609.2-2022) that obu.wire.crl writes; Uint8/16/32,
# HashedId8/10 and Time32 spelled out. fullHashCrl and deltaHashCrl are the CHOICE's first two
# alternatives, so their automatic tags [0] and [1] are those of the full module.
ASN = """
Crl DEFINITIONS AUTOMATIC TAGS ::= BEGIN
CrlContents ::= SEQUENCE { version INTEGER (1), crlSeries INTEGER (0..65535),
  crlCraca OCTET STRING (SIZE (8)), issueDate INTEGER (0..4294967295),
  nextCrl INTEGER (0..4294967295), priorityInfo CrlPriorityInfo, typeSpecific TypeSpecificCrlContents }
CrlPriorityInfo ::= SEQUENCE { priority INTEGER (0..255) OPTIONAL, ... }
TypeSpecificCrlContents ::= CHOICE { fullHashCrl ToBeSignedHashIdCrl, deltaHashCrl ToBeSignedHashIdCrl, ... }
ToBeSignedHashIdCrl ::= SEQUENCE { crlSerial INTEGER (0..4294967295),
  entries SEQUENCE OF HashBasedRevocationInfo, ... }
HashBasedRevocationInfo ::= SEQUENCE { id OCTET STRING (SIZE (10)), expiry INTEGER (0..4294967295), ... }
END
"""
OER = asn1tools.compile_string(ASN, "oer")

CFG = ObuConfig(cycle_s=0.5)
TB = TimeBase.from_utc(CFG.start_utc)
T32 = TB.start_its_ms // 1000


def _asn1tools(c: CrlContents) -> bytes:
    body = {"crlSerial": c.serial, "entries": [{"id": i, "expiry": e} for i, e in c.entries]}
    return OER.encode("CrlContents", {
        "version": 1, "crlSeries": c.series, "crlCraca": c.craca, "issueDate": c.issue_time32_s,
        "nextCrl": c.next_time32_s, "priorityInfo": {},
        "typeSpecific": ("deltaHashCrl" if c.delta else "fullHashCrl", body)})


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=8, max_size=8), st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1),
       st.integers(0, 2**32 - 1), st.integers(0, 65535), st.booleans(),
       st.lists(st.tuples(st.binary(min_size=10, max_size=10), st.integers(0, 2**32 - 1)), max_size=300))
def test_contents_coer_equals_asn1tools_oer_and_decodes_back(craca, issue, nxt, serial, series, delta,
                                                            entries):
    c = CrlContents(craca, issue, nxt, serial, tuple(entries), series, delta)
    data = encode_crl_contents(c)
    assert data == _asn1tools(c)
    assert decode_crl_contents(data) == c


def test_contents_sizes_by_hand():
    # 1 version + 2 series + 8 craca + 4 + 4 dates + 1 priority preamble + 1 choice tag
    # + 1 preamble + 4 serial + 2 quantity (01 00) = 28; each entry 1 + 10 + 4 = 15
    empty = encode_crl_contents(CrlContents(b"\x11" * 8, 5, 6, 7))
    assert len(empty) == 28 and empty[-2:] == b"\x01\x00" and empty[20] == 0x80
    two = encode_crl_contents(CrlContents(b"\x11" * 8, 5, 6, 7, ((b"\x01" * 10, 9), (b"\x02" * 10, 9))))
    assert len(two) == 28 + 30 and two[26:28] == b"\x01\x02"


@settings(max_examples=2000, deadline=None)
@given(st.binary(max_size=200))
def test_contents_junk_is_a_secured_error(data):
    with contextlib.suppress(SecuredError):
        decode_crl_contents(data)


def test_hashed_id10_ends_with_the_hashed_id8():
    pki = build_pki(3, TEST_SALT, [1], T32)
    cert = pki.tickets_of(1)[0].certificate
    assert hashed_id10(cert.encoded) == sha256(cert.encoded)[-10:]
    assert hashed_id10(cert.encoded)[-8:] == cert.digest


# ---------------------------------------------------------------------- the OBU's checks
def _pair(pki):
    a = ObuCore(1, CFG, 0, pki.credentials(1).gate(CFG))
    b = ObuCore(2, CFG, 0, pki.credentials(2).gate(CFG))
    return a, b


def test_a_forged_list_revoking_an_honest_vehicle_is_refused_and_its_messages_stay_accepted():
    pki = build_pki(3, TEST_SALT, [], T32)
    a, b = _pair(pki)
    cruise(a, b, 0, 51)  # 0 .. 5 s: 11 broadcasts of a
    ok = b.counters["sec_sender_ok"]
    assert ok == 11
    # the attacker: a PKI of its own (another salt), its root "revoking" vehicle 1
    evil = build_pki(3, b"attacker-salt-0123456789", [], T32)
    victim = pki.tickets_of(1)[0].certificate
    entries = ((hashed_id10(victim.encoded), victim.end_s),)
    contents = encode_crl_contents(CrlContents(pki.root.digest, T32 + 5, T32 + 3605, 0, entries))
    # signed by the attacker's root as itself: not our root
    own = sign(contents, evil.issuer.root_key, evil.root, psid=PSID_CRL, generation_time_us=(T32 + 5) * 10**6,
               with_certificate=False)
    assert b.security.apply_crl(own) == "unknown_signer"
    # claiming our root as signer (its digest, and its certificate), signed with the attacker's key
    for with_cert in (False, True):
        claim = sign(contents, evil.issuer.root_key, pki.root, psid=PSID_CRL,
                     generation_time_us=(T32 + 5) * 10**6, with_certificate=with_cert)
        assert b.security.apply_crl(claim) == "bad_signature"
    # unsigned: the bare contents, and a list signed by a vehicle's ticket
    assert b.security.apply_crl(contents) == "undecodable"
    t = pki.tickets_of(2)[0]
    ticket_signed = sign(contents, t.key, t.certificate, psid=PSID_CRL, generation_time_us=(T32 + 5) * 10**6)
    assert b.security.apply_crl(ticket_signed) == "unknown_signer"
    wrong_psid = sign(contents, pki.issuer.root_key, pki.root, psid=PSID_SENDER_SUMMARY,
                      generation_time_us=(T32 + 5) * 10**6, with_certificate=False)
    assert b.security.apply_crl(wrong_psid) == "profile"
    c = b.counters
    assert (c["sec_crl_unknown_signer"], c["sec_crl_bad_signature"], c["sec_crl_undecodable"],
            c["sec_crl_profile"], c["sec_crl_ok"]) == (2, 2, 1, 1, 0)
    assert not b.security.verify.trust.revocations.revoked_from_us
    cruise(a, b, 51, 101)  # 5.1 .. 10 s: 10 more broadcasts, all accepted
    assert b.counters["sec_sender_ok"] == ok + 10 and b.counters["sec_revoked"] == 0


def test_the_roots_list_revokes_an_older_one_is_refused_and_the_same_one_is_no_refusal():
    pki = build_pki(3, TEST_SALT, [], T32)
    a, b = _pair(pki)
    cruise(a, b, 0, 51)
    empty0 = pki.issue_crl(TB.time64_us(2.0))  # serial 0: nobody revoked
    pki.revoke(1, TB.time64_us(5.0))
    list1 = pki.issue_crl(TB.time64_us(5.0))  # serial 1: vehicle 1
    gate = b.security
    assert gate.apply_crl(list1) is None
    assert gate.apply_crl(list1) is None  # held already: not counted
    assert gate.apply_crl(empty0) == "old"
    assert gate.apply_crl(b"\x00" * 70_000) == "too_large"
    assert gate.apply_crl("not bytes") == "too_large"  # type: ignore[arg-type]
    c = b.counters
    assert (c["sec_crl_ok"], c["sec_crl_old"], c["sec_crl_too_large"]) == (1, 1, 2)
    cruise(a, b, 51, 71)  # 5.1 .. 7 s: a's 4 broadcasts refused
    assert b.counters["sec_revoked"] == 4
    # a list whose nextCrl is not after its issueDate, signed by the root: invalid
    bad = encode_crl_contents(CrlContents(pki.root.digest, T32 + 9, T32 + 9, 5))
    signed = sign(bad, pki.issuer.root_key, pki.root, psid=PSID_CRL, generation_time_us=(T32 + 9) * 10**6,
                  with_certificate=False)
    assert gate.apply_crl(signed) == "invalid"


def test_credentials_carry_the_signed_list_and_a_new_obu_applies_it():
    pki = build_pki(3, TEST_SALT, [], T32)
    pki.revoke(1, TB.time64_us(3.0))
    pki.issue_crl(TB.time64_us(3.0))
    b = ObuCore(2, CFG, 0, pki.credentials(2).gate(CFG))
    assert b.counters["sec_crl_ok"] == 1
    assert pki.tickets_of(1)[0].certificate.digest in b.security.verify.trust.revocations.revoked_from_us


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_junk_lists_are_counted_never_raised(data):
    gate = build_pki(3, TEST_SALT, [], T32).credentials(2).gate(CFG)
    reason = gate.apply_crl(data)
    assert reason is not None and gate.counters[f"sec_crl_{reason}"] == 1


def test_pki_without_root_key_cannot_sign():
    from simbridge.pki import ScenarioPki

    pki = build_pki(3, TEST_SALT, [], T32)
    with pytest.raises(ValueError):
        ScenarioPki(pki.root, pki.aa, {}).issue_crl(0)


def test_the_most_revocations_a_scenario_may_ask_for_fit_one_signed_list():
    from simbridge.security import MAX_REVOCATIONS, SecuritySettingsError, security_settings

    pki = build_pki(3, TEST_SALT, [], T32)
    for sid in range(MAX_REVOCATIONS):
        pki.revoke(sid, TB.time64_us(1.0))
    crl = pki.issue_crl(TB.time64_us(1.0))
    gate = build_pki(3, TEST_SALT, [], T32).credentials(500).gate(CFG)
    assert gate.apply_crl(crl) is None
    assert len(gate.verify.trust.revocations.revoked_from_us) == MAX_REVOCATIONS

    class _Sc:
        def __init__(self, n: int) -> None:
            self.n = n

        def section(self, name: str) -> dict:
            return {"revoke": [{"station": i, "at_s": 1.0} for i in range(self.n)]}

    assert len(security_settings(_Sc(MAX_REVOCATIONS)).revoke) == MAX_REVOCATIONS
    with pytest.raises(SecuritySettingsError, match="at most"):
        security_settings(_Sc(MAX_REVOCATIONS + 1))
