"""The fast paths of a signed broadcast's sender frame give what the general paths give.

- ``FrameSigner`` signs with the certificate's SHA-256 that ``parse_certificate`` keeps
  (``Certificate.encoded_sha256``): the same bytes as ``obu.wire.secured.sign`` given a certificate
  whose hash hashlib computed, then ``geonet.encode_frame``, which pycrate's IEEE 1609.2 decoder
  reads back to the values signed.
- ``VerifyService.verify_sender`` without a sender memo (a host of one core) and with the GN frame
  the wire already read from the payload (``DenmBroadcastView.sender_inner``) finds what it finds
  with the memo and decoding the payload itself, on honest, forged, replayed, altered and
  truncated frames: the same verdicts, counters, replay window and station bindings.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from types import SimpleNamespace

from hypothesis import given, settings
from hypothesis import strategies as st

from obu.core.verify import Reason, VerdictCache, VerifyService
from obu.wire import geonet
from obu.wire.ivc_denm import _unwrap
from obu.wire.seccert import PYCRATE_LOCK
from obu.wire.seccrypto import PSID_DEN, PSID_SENDER_SUMMARY
from obu.wire.secsigner import FrameSigner
from obu.wire.secured import SecuredError, sign
from tests.unit.test_verify import PKI, T64, T_MS, _denm_frame, _sender_frame

TICKET = PKI.tickets[1][0]
SIGNER = FrameSigner(TICKET.certificate, TICKET.key)


def _general(frame: geonet.GnFrame, psid: int, gen_us: int, with_certificate: bool) -> bytes:
    """``sign`` with the certificate's hash from hashlib, then ``encode_frame``."""
    src = frame.source
    cert_hash = hashlib.sha256(TICKET.certificate.encoded).digest()
    certificate = replace(TICKET.certificate, encoded_sha256=cert_hash)
    packet = sign(geonet.encode_inner(frame), TICKET.key, certificate, psid=psid,
                  generation_time_us=gen_us, location_e7=(src.lat_e7deg, src.lon_e7deg),
                  with_certificate=with_certificate)
    return geonet.encode_frame(geonet.SecuredFrame(packet, frame.lifetime_code, frame.remaining_hop_limit))


def _pycrate_values(frame: bytes) -> dict:
    """The signed packet of a GN frame as pycrate's Ieee1609Dot2Data decodes it (and re-encodes)."""
    from pycrate_asn1dir import ITS_IEEE1609_2

    data = ITS_IEEE1609_2.Ieee1609Dot2.Ieee1609Dot2Data
    with PYCRATE_LOCK:
        data.from_oer(frame[4:])
        val = data.get_val()
        assert data.to_oer() == frame[4:]
    return val


@settings(max_examples=150, deadline=None)
@given(lat=st.integers(-900_000_000, 900_000_000), lon=st.integers(-1_800_000_000, 1_800_000_000),
       tst=st.integers(0, 2**32 - 1), gen_us=st.integers(0, 2**64 - 1), cert=st.booleans(),
       denm=st.booleans(), payload=st.binary(max_size=64))
def test_the_signer_fast_path_writes_the_general_paths_bytes(lat, lon, tst, gen_us, cert, denm, payload):
    lpv = geonet.LongPositionVector(1, tst, lat, lon, 500, 900)
    if denm:
        frame = geonet.denm_frame(lpv, 7, geonet.Area(lat, lon, 5000), payload)
        psid = PSID_DEN
        cert = True
    else:
        frame = geonet.sender_frame(lpv, payload)
        psid = PSID_SENDER_SUMMARY
    try:
        expected = _general(frame, psid, gen_us, cert)
    except SecuredError:  # (-180 degrees: no OneEightyDegreeInt) refused by both
        try:
            SIGNER._secure(frame, psid, gen_us, cert)
        except SecuredError:
            return
        raise AssertionError("the fast path signed what the general path refuses") from None
    got = SIGNER.message(frame, gen_us) if denm else SIGNER.sender(frame, gen_us, cert)
    assert got == expected
    # pycrate, independently: the header and signer hold what was signed
    val = _pycrate_values(got)
    tbs = val["content"][1]["tbsData"]
    header = tbs["headerInfo"]
    assert header == {"psid": psid, "generationTime": gen_us,
                      "generationLocation": {"latitude": lat, "longitude": lon, "elevation": 0xF000}}
    assert tbs["payload"]["data"]["content"] == ("unsecuredData", geonet.encode_inner(frame))
    signer = val["content"][1]["signer"]
    assert signer[0] == ("certificate" if cert else "digest")
    if not cert:
        assert signer[1] == TICKET.certificate.digest


def test_the_signer_takes_the_general_path_for_requests_and_refuses_what_it_refuses():
    lpv = geonet.position_vector(1, T_MS, 48.7, 9.18, 20.0, 90.0)
    frame = geonet.sender_frame(lpv, b"s")
    asks = (b"abc", b"def")
    got = SIGNER.sender(frame, T64, False, asks)
    packet = sign(geonet.encode_inner(frame), TICKET.key, TICKET.certificate, psid=PSID_SENDER_SUMMARY,
                  generation_time_us=T64, location_e7=(lpv.lat_e7deg, lpv.lon_e7deg),
                  with_certificate=False, p2pcd_requests=asks)
    secured = geonet.SecuredFrame(packet, frame.lifetime_code, frame.remaining_hop_limit)
    assert got == geonet.encode_frame(secured)
    assert _pycrate_values(got)["content"][1]["tbsData"]["headerInfo"]["inlineP2pcdRequest"] == list(asks)
    for bad_us in (-1, 2**64, 1.5):
        try:
            SIGNER.sender(frame, bad_us, True)  # type: ignore[arg-type]
        except SecuredError:
            continue
        raise AssertionError(f"generationTime {bad_us!r} was signed")
    big = geonet.sender_frame(lpv, bytes(1300))  # fits a GN frame, not with the certificate and signature
    for fn in (lambda: SIGNER.sender(big, T64, True), lambda: _general(big, PSID_SENDER_SUMMARY, T64, True)):
        try:
            fn()
        except SecuredError:
            continue
        raise AssertionError("a secured packet over the limit was written")


# ---------------------------------------------------------------------- receiving
def _frames() -> list[tuple[bytes, int]]:
    """(sender frame, receive time) of every kind, by hand: honest (certificate and digest signers),
    a replay, a forged one (signed with another station's key under station 1's ticket), a
    station that claims another's ticket, a frame whose header location disagrees with its GN
    position, stale and future ones, a DENM frame where a sender frame belongs."""
    forged = SimpleNamespace(certificate=PKI.tickets[1][0].certificate, key=PKI.tickets[2][0].key)
    return [(_sender_frame(1, T_MS), T64 + 1000), (_sender_frame(2, T_MS), T64 + 1000),
           (_sender_frame(1, T_MS), T64 + 2000),
           (_sender_frame(1, T_MS + 500, with_certificate=False), T64 + 501_000),
           (_sender_frame(3, T_MS + 600, ticket=PKI.tickets[1][0]), T64 + 601_000),
           (_sender_frame(2, T_MS + 700, location=(1, 2)), T64 + 701_000),
           (_sender_frame(2, T_MS + 800), T64 + 800_000 + 5_000_000),
           (_sender_frame(2, T_MS + 900), T64 + 900_000 - 3_000_000),
           (_denm_frame(1, T_MS + 950), T64 + 951_000),
           (_sender_frame(1, T_MS + 990, ticket=forged), T64 + 991_000)]


def _wire_inner(frame: bytes) -> geonet.GnFrame | None:
    """The GN frame ``DenmWire.decode`` reads from a secured sender frame (None where it cannot)."""
    try:
        f = geonet.decode_frame(frame)
        return _unwrap(f) if isinstance(f, geonet.SecuredFrame) else None
    except geonet.GeoNetError:
        return None


def _altered(frames: list[tuple[bytes, int]], data) -> list[tuple[bytes, int]]:
    out = []
    for frame, now_us in frames:
        i = data.draw(st.integers(0, len(frame) - 1))
        flip = data.draw(st.integers(1, 255))
        out.append((frame[:i] + bytes([frame[i] ^ flip]) + frame[i + 1:], now_us))
        out.append((frame[:data.draw(st.integers(0, len(frame) - 1))], now_us))
    return out


def _outcome(v: VerifyService, frame: bytes, now_us: int, inner) -> tuple:
    verdict = v.verify_sender(frame, now_us, inner=inner)
    src = verdict.frame.source if verdict.frame is not None else None
    return verdict.reason, verdict.ssp, verdict.packet, src


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_verify_sender_without_memo_and_with_the_wires_frame_equals_the_strict_path(data):
    frames = _frames()
    frames += _altered(frames, data)
    frames = [frames[i] for i in data.draw(st.permutations(range(len(frames))))]
    strict = VerifyService(PKI.trust_store(), cache=VerdictCache())  # memo on, payload decoded here
    fast = VerifyService(PKI.trust_store(), cache=VerdictCache(sender_memo=False))
    assert strict.cache.senders is not None and fast.cache.senders is None
    for frame, now_us in frames:
        assert _outcome(fast, frame, now_us, _wire_inner(frame)) == _outcome(strict, frame, now_us, None)
    assert fast.counters == strict.counters
    assert fast._seen == strict._seen and fast._stations == strict._stations
    assert fast.unknown_signers == strict.unknown_signers


def test_the_kinds_of_sender_frames_are_refused_for_their_reasons():
    """By hand, on the fast path: what each frame of ``_frames`` is (in that order)."""
    v = VerifyService(PKI.trust_store(), cache=VerdictCache(sender_memo=False))
    got = [v.verify_sender(f, t, inner=_wire_inner(f)).reason for f, t in _frames()]
    assert got == [None, None, Reason.REPLAY, None, Reason.INCONSISTENT, Reason.INCONSISTENT, Reason.STALE,
                   Reason.FUTURE, Reason.NOT_PERMITTED, Reason.BAD_SIGNATURE]


def test_a_service_of_its_own_keeps_no_sender_memo_and_the_backend_keeps_no_sender_frame():
    v = VerifyService(PKI.trust_store())
    assert v.cache.senders is None
    backend = v.trust.backend
    assert v.verify_sender(_sender_frame(1, T_MS + 2000), T64 + 2_001_000).ok  # the ticket's chain: kept
    before = (len(backend._parsed), len(backend._verdicts), backend.ecdsa_verifications)
    assert v.verify_sender(_sender_frame(1, T_MS + 3000), T64 + 3_001_000).ok
    assert (len(backend._parsed), len(backend._verdicts)) == before[:2]
    assert backend.ecdsa_verifications > before[2]


def test_the_view_carries_the_sender_frames_inner_frame():
    from obu.core.config import ObuConfig
    from obu.wire.ivc_base import OwnState
    from obu.wire.ivc_denm import denm_wire_of
    from obu.wire.secured import parse_signed

    wire = denm_wire_of(ObuConfig())
    here = OwnState(10.0, 1200.0, 25.0, 0)
    plain = wire.decode(wire.broadcast(4, here, b"", 0))
    assert plain.sender_inner is None and plain.sender_frame == b""
    view = wire.decode(wire.broadcast(4, here, b"", 0, SIGNER, b"", True))
    inner = geonet.decode_inner(parse_signed(view.sender_frame[4:]).payload)  # the verify service's read
    got = view.sender_inner
    assert (got.header_type, got.source, got.btp_port, got.payload) == \
        (inner.header_type, inner.source, inner.btp_port, inner.payload)
    assert view.subset([]).sender_inner is got
