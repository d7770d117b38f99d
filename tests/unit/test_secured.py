"""IEEE 1609.2 / TS 103 097 secured packets and certificates: sizes counted by hand from the ASN.1
(COER, X.696), signatures checked with an independent computation of the 1609.2 hash, RFC 6979
determinism, tshark's ieee1609dot2 dissector, strict parsing and fuzzing (only SecuredError)."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
from pathlib import Path

import pytest
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.utils import (
    Prehashed,
    decode_dss_signature,
    encode_dss_signature,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from pycrate_asn1dir import ITS_IEEE1609_2

import obu.wire.secured as secured_mod
from obu.wire import seccrypto
from obu.wire.seccert import MAX_CERTIFICATE_BYTES, Permission, issue_certificate, parse_certificate
from obu.wire.seccrypto import PSID_DEN, PSID_SENDER_SUMMARY, SecuredError, den_ssp, den_ssp_permits
from obu.wire.secured import MAX_SECURED_BYTES, parse_signed, sign

T32 = 724_464_005  # 2026-12-16T00:00:00Z as Time32 (TAI s since 2004; tests/unit/test_timebase.py)
T64 = T32 * 1_000_000
ROOT_KEY = seccrypto.private_key(b"\x01" * 32)
AA_KEY = seccrypto.private_key(b"\x02" * 32)
AT_KEY = seccrypto.private_key(b"\x03" * 32)
ROOT = issue_certificate(seccrypto.compressed_point(ROOT_KEY), ROOT_KEY, None, start_s=T32,
                         duration_hours=24 * 365, permissions=[], name="root", issue_psids=None,
                         chain_below=2)
AA = issue_certificate(seccrypto.compressed_point(AA_KEY), ROOT_KEY, ROOT, start_s=T32,
                       duration_hours=24 * 30, permissions=[], name="aa",
                       issue_psids=(PSID_DEN, PSID_SENDER_SUMMARY))
AT = issue_certificate(seccrypto.compressed_point(AT_KEY), AA_KEY, AA, start_s=T32, duration_hours=24,
                       permissions=[Permission(PSID_DEN, den_ssp([1, 27])), Permission(PSID_SENDER_SUMMARY)])
LOC = (487_000_000, 91_800_000)


def _hand_signature_input(tbs: bytes, signer: bytes) -> bytes:
    """IEEE 1609.2 clause 5.3.1, computed here with hashlib: SHA-256(SHA-256(tbs) || SHA-256(signer))."""
    return hashlib.sha256(hashlib.sha256(tbs).digest() + hashlib.sha256(signer).digest()).digest()


def _verify_independently(pub_point: bytes, sig: bytes, tbs: bytes, signer: bytes) -> bool:
    key = ec.EllipticCurvePublicKey.from_encoded_point(ec.SECP256R1(), pub_point)
    der = encode_dss_signature(int.from_bytes(sig[:32], "big"), int.from_bytes(sig[32:], "big"))
    try:
        key.verify(der, _hand_signature_input(tbs, signer), ec.ECDSA(Prehashed(hashes.SHA256())))
    except Exception:
        return False
    return True


# ---------------------------------------------------------------------- certificates
def test_authorization_ticket_bytes_counted_by_hand():
    # CertificateBase: preamble 1 (signature present) + version 1 + type 1 + issuer tag 1 + HashedId8 8 = 12
    # ToBeSignedCertificate: preamble 1 (appPermissions only) + id none tag 1 (NULL: 0 bytes)
    #   + cracaId 3 + crlSeries 2 + validity (start 4, duration tag 1 + hours 2) 7
    #   + appPermissions: quantity 2 + {preamble 1, psid 37 (length 1 + 1), ssp: extension alternative
    #     bitmapSsp tag 1 + open-type length 1 + octet-string length 1 + 4} 10 + {preamble 1, psid 2} 3
    #   + verifyKeyIndicator tags 3 + x 32 = 64
    # signature: tags 2 + r 32 + s 32 = 66        -> 12 + 64 + 66 = 142
    enc = AT.encoded
    assert len(enc) == 142
    assert enc[:4] == bytes.fromhex("80030080") and enc[4:12] == AA.digest
    assert enc[12:19] == bytes.fromhex("10830000000000")
    assert enc[19:23] == T32.to_bytes(4, "big") and enc[23:26] == bytes.fromhex("840018")
    assert enc[26:41] == bytes.fromhex("0102" "800125810504" "01800200" "00011d")
    assert AT.digest == hashlib.sha256(enc).digest()[-8:]
    assert (AT.issuer, AT.name, AT.issue_psids, AT.is_ca) == (AA.digest, None, (), False)
    assert (AT.start_s, AT.duration_s) == (T32, 86_400)
    assert AT.permissions == (Permission(37, b"\x01\x80\x02\x00"), Permission(0x1D, None))
    assert (ROOT.issuer, ROOT.issue_psids, ROOT.name) == (None, None, "root")
    assert AA.issue_psids == (37, 0x1D) and AA.is_ca


def test_certificate_signatures_follow_1609_2_clause_5_3_1():
    assert _verify_independently(ROOT.verification_key, ROOT.signature, ROOT.tbs, b"")  # self-signed
    assert _verify_independently(AA.verification_key and ROOT.verification_key, AA.signature, AA.tbs,
                                 ROOT.encoded)
    assert _verify_independently(AA.verification_key, AT.signature, AT.tbs, AA.encoded)
    assert not _verify_independently(ROOT.verification_key, AT.signature, AT.tbs, AA.encoded)
    assert AT.tbs == AT.encoded[12:12 + 64]
    assert parse_certificate(AT.encoded) == AT


def test_validity_period_bounds():
    assert AT.valid_at_us(T64) and AT.valid_at_us(T64 + 86_400_000_000 - 1)
    assert not AT.valid_at_us(T64 - 1) and not AT.valid_at_us(T64 + 86_400_000_000)


def test_den_ssp_bits_as_wireshark_decodes_them():
    # version 1, then trafficCondition 0x800000 ... dangerousEndOfQueue 0x000200 (its.denm.ssp.*)
    assert den_ssp([1]) == bytes.fromhex("01800000")
    assert den_ssp([27]) == bytes.fromhex("01000200")
    assert den_ssp([99]) == bytes.fromhex("01000001")
    ssp = den_ssp([1, 27])
    assert den_ssp_permits(ssp, 27) and den_ssp_permits(ssp, 1)
    assert not den_ssp_permits(ssp, 94) and not den_ssp_permits(ssp, 5) and not den_ssp_permits(None, 27)
    assert not den_ssp_permits(b"\x02\x80\x02\x00", 27)  # unknown SSP version
    with pytest.raises(ValueError):
        den_ssp([0])


# ---------------------------------------------------------------------- signed packets
@pytest.mark.parametrize("n", [0, 1, 100, 127])
def test_signed_packet_sizes_counted_by_hand(n):
    # 03 81 00 = 3; tbsData: SignedDataPayload preamble 1 + Ieee1609Dot2Data (version 1, tag 1,
    # length 1, n) ; HeaderInfo preamble 1 + psid 2 + generationTime 8 + generationLocation 10;
    # signer digest: tag 1 + 8; signature 66
    payload = bytes(range(n))
    with_digest = sign(payload, AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64, location_e7=LOC,
                       with_certificate=False)
    assert len(with_digest) == 3 + (4 + n) + 21 + 9 + 66 == 103 + n
    assert with_digest[:3] == bytes.fromhex("038100") and with_digest[3:7] == bytes([0x40, 3, 0x80, n])
    with_cert = sign(payload, AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64, location_e7=LOC)
    assert len(with_cert) == 3 + (4 + n) + 21 + 3 + 142 + 66 == 97 + n + len(AT.encoded)
    no_loc = sign(payload, AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64, with_certificate=False)
    assert len(no_loc) == 93 + n


def test_round_trip_and_the_signature_verifies_independently():
    payload = b"\x20\x50" + bytes(60)
    data = sign(payload, AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64 + 123, location_e7=LOC)
    p = parse_signed(data)
    assert (p.psid, p.generation_time_us, p.location_e7, p.payload) == (37, T64 + 123, LOC, payload)
    assert p.certificate == AT and p.signer_digest == AT.digest and p.encoded == data
    assert p.tbs == data[3:3 + 4 + len(payload) + 21]
    assert _verify_independently(AT.verification_key, p.signature, p.tbs, AT.encoded)
    assert seccrypto.verify(seccrypto.public_key(AT.verification_key), p.signature, p.tbs, AT.encoded)
    # pycrate decodes the whole packet and re-encodes it to the same bytes
    asn = ITS_IEEE1609_2.Ieee1609Dot2.Ieee1609Dot2Data
    asn.from_oer(data)
    assert asn.to_oer() == data
    short = parse_signed(sign(payload, AT_KEY, AT, psid=PSID_SENDER_SUMMARY, generation_time_us=T64,
                              with_certificate=False, p2pcd_requests=[b"abc"]))
    assert short.certificate is None and short.signer_digest == AT.digest
    assert short.p2pcd_requests == (b"abc",) and short.location_e7 is None


def test_signatures_are_deterministic_rfc6979():
    # RFC 6979 A.2.5, P-256, SHA-256, message "sample"
    x = int("C9AFA9D845BA75166B5C215767B1D6934E50C3DB36E89B127B8A622B120F6721", 16)
    key = ec.derive_private_key(x, ec.SECP256R1())
    r, s = decode_dss_signature(key.sign(b"sample", seccrypto._ECDSA))
    assert r == int("EFD48B2AACB6A8FD1140DD9CD45E81D69D2C877B56AAF991C34D0EA84EAF3716", 16)
    assert s == int("F7CB1C942D657C41D436C7A1B6E29F65F3E900DBB9AFF4064DC4AB2F843ACDA8", 16)
    a = sign(b"x", AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64, location_e7=LOC)
    assert a == sign(b"x", AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64, location_e7=LOC)
    assert a != sign(b"x", AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64 + 1, location_e7=LOC)


def test_sign_refuses_values_out_of_range():
    with pytest.raises(SecuredError):
        sign(b"x", AT_KEY, AT, psid=-1, generation_time_us=T64)
    with pytest.raises(SecuredError):
        sign(b"x", AT_KEY, AT, psid=37, generation_time_us=2**64)
    with pytest.raises(SecuredError):
        sign(b"x", AT_KEY, AT, psid=37, generation_time_us=T64, location_e7=(900_000_002, 0))
    with pytest.raises(SecuredError):
        sign(b"x" * MAX_SECURED_BYTES, AT_KEY, AT, psid=37, generation_time_us=T64)
    with pytest.raises(SecuredError):
        sign(b"x", AT_KEY, AT, psid=37, generation_time_us=T64, p2pcd_requests=[b"ab"])


# ---------------------------------------------------------------------- strict parsing
def _pycrate_signed(header_extra: dict, signer=None) -> bytes:
    """A signed packet outside this profile, built with pycrate directly (signature bytes arbitrary)."""
    asn = ITS_IEEE1609_2.Ieee1609Dot2.Ieee1609Dot2Data
    header = {"psid": 37, "generationTime": T64, **header_extra}
    asn.set_val({"protocolVersion": 3, "content": ("signedData", {
        "hashId": "sha256",
        "tbsData": {"payload": {"data": {"protocolVersion": 3, "content": ("unsecuredData", b"ab")}},
                    "headerInfo": header},
        "signer": signer or ("digest", AT.digest),
        "signature": ("ecdsaNistP256Signature", {"rSig": ("x-only", bytes(32)), "sSig": bytes(32)})})})
    return asn.to_oer()


def test_parse_accepts_a_pycrate_built_packet_of_the_profile():
    assert parse_signed(_pycrate_signed({})).generation_time_us == T64


@pytest.mark.parametrize("extra, signer", [
    ({"expiryTime": T64 + 1}, None),
    ({"p2pcdLearningRequest": b"abc"}, None),
    ({"missingCrlIdentifier": {"cracaId": b"abc", "crlSeries": 1}}, None),
    ({"pduFunctionalType": 1}, None),
    ({}, ("self", 0)),
])
def test_parse_refuses_what_the_profile_excludes(extra, signer):
    with pytest.raises(SecuredError):
        parse_signed(_pycrate_signed(extra, signer))


def test_parse_refuses_malformed_bytes():
    good = sign(b"abc", AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64, location_e7=LOC)
    for bad in (b"", good[:-1], good + b"\x00", b"\x02" + good[1:], good[:1] + b"\x80" + good[2:],
                good[:2] + b"\x01" + good[2:], bytes(50), b"\x03\x81\x00"):
        with pytest.raises(SecuredError):
            parse_signed(bad)
    with pytest.raises(SecuredError):
        parse_signed("text")  # type: ignore[arg-type]
    # a certificate signer with two certificates
    two = good.replace(b"\x81\x01\x01" + AT.encoded, b"\x81\x01\x02" + AT.encoded + AT.encoded)
    with pytest.raises(SecuredError):
        parse_signed(two)


def test_size_is_checked_before_any_asn1_decoding(monkeypatch):
    def boom(*_a, **_k):
        raise AssertionError("decoded an oversized packet")
    monkeypatch.setattr(secured_mod, "_decode_prefix", boom)
    with pytest.raises(SecuredError, match="over"):
        parse_signed(b"\x03\x81\x00" + bytes(MAX_SECURED_BYTES))
    with pytest.raises(SecuredError):
        parse_certificate(bytes(MAX_CERTIFICATE_BYTES + 1))


_GOOD = sign(b"\x20\x50" + bytes(40), AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64, location_e7=LOC)
_GOOD_DIGEST = sign(b"\x20\x50" + bytes(20), AT_KEY, AT, psid=PSID_SENDER_SUMMARY, generation_time_us=T64,
                    with_certificate=False, p2pcd_requests=[b"abc"])


def _only_secured_error(data: bytes) -> None:
    try:
        p = parse_signed(data)
    except SecuredError:
        return
    # what parses is one of ours, field for field what the bytes say
    assert p.encoded == data and data[3:3 + len(p.tbs)] == p.tbs


# 10,000 inputs in all: 2 x 2000 random, 3000 mutated packets, 2 x 1500 mutated certificates
@settings(max_examples=2000, deadline=None)
@given(st.binary(max_size=400))
def test_fuzz_random_bytes(data):
    _only_secured_error(data)
    _only_secured_error(b"\x03\x81\x00" + data)


@settings(max_examples=3000, deadline=None)
@given(st.sampled_from([_GOOD, _GOOD_DIGEST]), st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)),
                                                       min_size=1, max_size=4),
       st.integers(0, 3), st.integers(0, 400))
def test_fuzz_mutations_of_valid_packets(base, edits, kind, cut):
    data = bytearray(base)
    for pos, val in edits:
        data[pos % len(data)] = val
    if kind == 1:
        data = data[:cut % len(data)]
    elif kind == 2:
        data[cut % len(data):cut % len(data)] = bytes([edits[0][1]])
    _only_secured_error(bytes(data))


@settings(max_examples=1500, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255)), min_size=1, max_size=3),
       st.integers(0, 200))
def test_fuzz_certificates(edits, cut):
    data = bytearray(AT.encoded)
    for pos, val in edits:
        data[pos % len(data)] = val
    for candidate in (bytes(data), bytes(data[:cut % len(data)])):
        try:
            c = parse_certificate(candidate)
        except SecuredError:
            continue
        assert c.encoded == candidate


# ---------------------------------------------------------------------- tshark, an independent dissector
def test_tshark_decodes_a_secured_denm_frame(tmp_path: Path):
    if shutil.which("tshark") is None:
        pytest.skip("tshark is not installed: apt-get install tshark")
    from obu.core.model import FrontType
    from obu.io.pcap import PcapWriter
    from obu.wire import geonet
    from obu.wire.denm import JamFrontDenm, encode_denm
    t0 = T32 * 1000
    denm = encode_denm(JamFrontDenm(origin_station_id=12345, sequence_number=7, front=FrontType.UPSTREAM,
                                    detection_time_its_ms=t0, reference_time_its_ms=t0,
                                    latitude_e7=LOC[0], longitude_e7=LOC[1], heading_ddeg=900))
    frame = geonet.denm_frame(geonet.position_vector(12345, t0, 48.7, 9.18, 20.0, 90.0), 1,
                              geonet.circle_area(48.7, 9.18, 5000), denm)
    sec = sign(geonet.encode_inner(frame), AT_KEY, AT, psid=PSID_DEN, generation_time_us=T64, location_e7=LOC)
    path = tmp_path / "secured.pcap"
    with path.open("wb") as fh:
        PcapWriter(fh).write_frame(1.0, 12345, geonet.encode_frame(
            geonet.SecuredFrame(sec, frame.lifetime_code, frame.remaining_hop_limit)))
    fields = ["ieee1609dot2.psid", "ieee1609dot2.generationTime", "ieee1609dot2.latitude",
              "ieee1609dot2.sha256AndDigest", "ieee1609dot2.bitmapSsp", "its.originatingStationID",
              "its.causeCode", "_ws.expert", "_ws.malformed"]
    cmd = ["tshark", "-n", "-r", str(path), "-T", "fields", "-E", "separator=\t"]
    for f in fields:
        cmd += ["-e", f]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=60).stdout
    row = out.rstrip("\n").split("\t")
    assert row[0].split(",")[0] == "37" and row[1] == str(T64) and row[2].split(",")[0] == str(LOC[0])
    assert row[3].replace(":", "") == AA.digest.hex() and row[4].replace(":", "") == "01800200"
    assert (row[5], row[6], row[7], row[8]) == ("12345", "27", "", "")
