"""The scenario PKI (deterministic from the seed), the verify service's checks in their order with
one counted reason each, the verdict cache, revocation, and the plausibility checks."""

from __future__ import annotations

import dataclasses

import pytest

from obu.core.model import FrontType
from obu.core.plausibility import Plausibility, distance_m
from obu.core.verify import Reason, TrustStore, VerdictCache, VerifyService
from obu.wire import geonet, seccrypto
from obu.wire.broadcast import encode_summary, summary_of
from obu.wire.denm import JamFrontDenm, encode_denm
from obu.wire.secbackend import CryptoBackend
from obu.wire.seccert import Permission, issue_certificate
from obu.wire.seccrypto import PSID_DEN, PSID_SENDER_SUMMARY
from obu.wire.secured import sign
from simbridge.pki import TEST_SALT, build_pki, derive_key

T32 = 724_464_005
T_MS = T32 * 1000
T64 = T32 * 1_000_000
PKI = build_pki(7, TEST_SALT, [1, 2, 3], T32, tickets_per_vehicle=2, ticket_hours=1)
LAT, LON = 48.7, 9.18


def _sender_frame(station: int, t_ms: int, lat: float = LAT, lon: float = LON, *, ticket=None,
                  with_certificate: bool = True, location: tuple[int, int] | None = None,
                  gen_us: int | None = None) -> bytes:
    lpv = geonet.position_vector(station, t_ms, lat, lon, 20.0, 90.0)
    inner = geonet.sender_frame(lpv, encode_summary(summary_of([], True)))
    t = ticket or PKI.tickets[station][0]
    loc = location or (lpv.lat_e7deg, lpv.lon_e7deg)
    sec = sign(geonet.encode_inner(inner), t.key, t.certificate, psid=PSID_SENDER_SUMMARY,
               generation_time_us=t_ms * 1000 if gen_us is None else gen_us, location_e7=loc,
               with_certificate=with_certificate)
    return geonet.encode_frame(geonet.SecuredFrame(sec, inner.lifetime_code, inner.remaining_hop_limit))


def _denm_frame(station: int, t_ms: int, *, ticket=None, psid: int = PSID_DEN) -> bytes:
    d = encode_denm(JamFrontDenm(origin_station_id=station, sequence_number=1, front=FrontType.UPSTREAM,
                                 detection_time_its_ms=t_ms, reference_time_its_ms=t_ms,
                                 latitude_e7=487_000_000, longitude_e7=91_800_000, heading_ddeg=900))
    lpv = geonet.position_vector(station, t_ms, LAT, LON, 20.0, 90.0)
    f = geonet.denm_frame(lpv, 1, geonet.circle_area(LAT, LON, 5000), d)
    t = ticket or PKI.tickets[station][0]
    sec = sign(geonet.encode_inner(f), t.key, t.certificate, psid=psid, generation_time_us=t_ms * 1000,
               location_e7=(lpv.lat_e7deg, lpv.lon_e7deg))
    return geonet.encode_frame(geonet.SecuredFrame(sec, f.lifetime_code, f.remaining_hop_limit))


def _service(**kw) -> VerifyService:
    return VerifyService(PKI.trust_store(), **kw)


# ---------------------------------------------------------------------- PKI
def test_pki_is_deterministic_from_seed_and_salt():
    again = build_pki(7, TEST_SALT, [3, 2, 1], T32, tickets_per_vehicle=2, ticket_hours=1)
    assert again.root.encoded == PKI.root.encoded and again.aa.encoded == PKI.aa.encoded
    def encoded(pki):
        return [t.certificate.encoded for t in pki.tickets[2]]
    assert encoded(again) == encoded(PKI)
    other = build_pki(8, TEST_SALT, [1], T32)
    assert other.root.verification_key != PKI.root.verification_key
    salted = build_pki(7, b"another-salt-of-16-bytes", [1], T32)
    assert salted.root.verification_key != PKI.root.verification_key
    assert derive_key(7, TEST_SALT, "at/1/0").private_numbers() == PKI.tickets[1][0].key.private_numbers()


def test_pki_shape():
    assert PKI.root.issuer is None and PKI.aa.issuer == PKI.root.digest
    t0, t1 = (t.certificate for t in PKI.tickets[1])
    assert (t0.start_s, t0.duration_s, t1.start_s) == (T32, 3600, T32 + 3600)
    assert t0.issuer == PKI.aa.digest and t0.permission(PSID_DEN).ssp == seccrypto.den_ssp([1, 27])
    assert PKI.ticket_at(1, T32 + 3600).certificate == t1 and PKI.ticket_at(1, T32).certificate == t0
    assert len({t.certificate.verification_key for ts in PKI.tickets.values() for t in ts}) == 6
    store = PKI.trust_store()
    assert store.accept(t0) is None and store.ticket(t0.digest) == t0


def test_trust_store_refuses_a_forged_authority():
    key = derive_key(1, TEST_SALT, "rogue")
    rogue = issue_certificate(seccrypto.compressed_point(key), key, PKI.root, start_s=T32, duration_hours=10,
                              permissions=[], name="aa", issue_psids=(37,))
    with pytest.raises(ValueError):
        TrustStore(PKI.root, [rogue], CryptoBackend())


# ---------------------------------------------------------------------- sender frames, in order
def test_an_honest_sender_frame_is_accepted_then_its_replay_refused():
    v = _service()
    frame = _sender_frame(1, T_MS)
    ok = v.verify_sender(frame, T64 + 1000, station_id=1)
    assert ok.ok and ok.frame.source.station_id == 1 and v.counters["sender_ok"] == 1
    assert v.verify_sender(frame, T64 + 2000).reason is Reason.REPLAY
    # the same content with the digest as signer is the same (signer, generationTime): a replay too
    assert v.verify_sender(_sender_frame(1, T_MS, with_certificate=False), T64 + 3000).reason is Reason.REPLAY
    # the next cycle, signed by digest: the ticket was learned from the first frame
    assert v.verify_sender(_sender_frame(1, T_MS + 500, with_certificate=False), T64 + 501_000).ok
    assert v.counters["replay"] == 2


def test_each_check_refuses_with_its_reason():
    v = _service()
    assert v.verify_sender(b"\x00" * 1501, T64).reason is Reason.TOO_LARGE
    assert v.verify_sender(b"\x12\x00\x3c\x01garbage", T64).reason is Reason.UNDECODABLE
    unsigned = geonet.encode_frame(geonet.sender_frame(geonet.position_vector(1, T_MS, LAT, LON, 0, 0),
                                                       encode_summary(summary_of([], True))))
    assert v.verify_sender(unsigned, T64).reason is Reason.UNDECODABLE
    by_digest = _sender_frame(2, T_MS, with_certificate=False)
    assert v.verify_sender(by_digest, T64).reason is Reason.UNKNOWN_SIGNER
    assert PKI.tickets[2][0].certificate.digest[-3:] in v.unknown_signers
    # a ticket from another PKI: its chain does not reach our root
    foreign = build_pki(99, TEST_SALT, [1], T32).tickets[1][0]
    assert v.verify_sender(_sender_frame(1, T_MS, ticket=foreign), T64).reason is Reason.BAD_CHAIN
    # the second ticket starts an hour later: not valid at T
    early = _sender_frame(1, T_MS, ticket=PKI.tickets[1][1])
    assert v.verify_sender(early, T64).reason is Reason.EXPIRED
    assert v.verify_sender(_sender_frame(1, T_MS), T64 + 2_000_001).reason is Reason.STALE
    assert v.verify_sender(_sender_frame(1, T_MS + 200), T64).reason is Reason.FUTURE
    wrong_pos = _sender_frame(1, T_MS + 1000, location=(487_000_010, 91_800_000))
    assert v.verify_sender(wrong_pos, T64 + 1_000_000).reason is Reason.INCONSISTENT
    wrong_time = _sender_frame(1, T_MS + 1500, gen_us=(T_MS + 1499) * 1000)
    assert v.verify_sender(wrong_time, T64 + 1_500_000).reason is Reason.INCONSISTENT
    claimed = _sender_frame(1, T_MS + 2000)
    assert v.verify_sender(claimed, T64 + 2_000_000, station_id=3).reason is Reason.INCONSISTENT
    counted = {k: n for k, n in v.counters.items() if n}
    assert counted == {"too_large": 1, "undecodable": 2, "unknown_signer": 1, "bad_chain": 1,
                       "certificate_not_valid": 1, "stale": 1, "future": 1, "inconsistent": 3}


def test_altered_bytes_fail_the_signature_and_a_station_keeps_its_ticket():
    v = _service()
    frame = bytearray(_sender_frame(1, T_MS))
    frame[40] ^= 0x01  # inside the signed GN position vector
    assert v.verify_sender(bytes(frame), T64).reason is Reason.BAD_SIGNATURE
    assert v.verify_sender(_sender_frame(1, T_MS), T64).ok
    # the same ticket claiming another station later: inconsistent
    lpv_other = _sender_frame(2, T_MS + 500, ticket=PKI.tickets[1][0])
    assert v.verify_sender(lpv_other, T64 + 500_000).reason is Reason.INCONSISTENT


def test_not_permitted_psid():
    v = _service()
    key = PKI.tickets[1][0].key
    lpv = geonet.position_vector(1, T_MS, LAT, LON, 0, 0)
    inner = geonet.sender_frame(lpv, encode_summary(summary_of([], True)))
    sec = sign(geonet.encode_inner(inner), key, PKI.tickets[1][0].certificate, psid=36,
               generation_time_us=T64, location_e7=(lpv.lat_e7deg, lpv.lon_e7deg))
    frame = geonet.encode_frame(geonet.SecuredFrame(sec, inner.lifetime_code, inner.remaining_hop_limit))
    assert v.verify_sender(frame, T64).reason is Reason.NOT_PERMITTED


def test_revocation_from_its_time_on():
    pki = build_pki(7, TEST_SALT, [1, 2], T32)
    v = VerifyService(pki.trust_store())
    assert v.verify_sender(_sender_frame(1, T_MS, ticket=pki.tickets[1][0]), T64).ok
    pki.revoke(1, T64 + 1_000_000)  # the list the OBUs hold is the same object here
    assert v.verify_sender(_sender_frame(1, T_MS + 500, ticket=pki.tickets[1][0]), T64 + 500_000).ok
    late = _sender_frame(1, T_MS + 1000, ticket=pki.tickets[1][0])
    assert v.verify_sender(late, T64 + 1_000_000).reason is Reason.REVOKED
    m = _denm_frame(1, T_MS, ticket=pki.tickets[1][0])
    assert v.verify_message(m, T64).ok and v.verify_message(m, T64 + 1_000_000).reason is Reason.REVOKED


# ---------------------------------------------------------------------- message frames
def test_message_layer_and_a_shared_cache():
    cache = VerdictCache()
    a, b = _service(cache=cache), _service(cache=cache)
    m = _denm_frame(2, T_MS)
    va = a.verify_message(m, T64 + 300_000_000)  # minutes later: no freshness at this layer
    assert va.ok and va.ssp == seccrypto.den_ssp([1, 27]) and va.frame.btp_port == geonet.BTP_PORT_DENM
    assert seccrypto.den_ssp_permits(va.ssp, 27) and not seccrypto.den_ssp_permits(va.ssp, 94)
    assert b.verify_message(m, T64).ok and cache.hits == 1
    assert b.trust.ticket(PKI.tickets[2][0].certificate.digest) is not None  # learned from the cache
    assert a.verify_message(m, T64).ok and a.counters["message_ok"] == 2  # a forwarded copy: fine
    wrong_psid = _denm_frame(2, T_MS, psid=PSID_SENDER_SUMMARY)
    assert a.verify_message(wrong_psid, T64).reason is Reason.PROFILE
    no_den = dataclasses.replace(PKI.tickets[3][0], certificate=issue_certificate(
        seccrypto.compressed_point(PKI.tickets[3][0].key), derive_key(7, TEST_SALT, "aa"), PKI.aa,
        start_s=T32, duration_hours=1, permissions=[Permission(PSID_SENDER_SUMMARY)]))
    assert a.verify_message(_denm_frame(3, T_MS, ticket=no_den), T64).reason is Reason.NOT_PERMITTED
    altered = bytearray(m)
    altered[60] ^= 0x80
    assert a.verify_message(bytes(altered), T64).reason in (Reason.BAD_SIGNATURE, Reason.UNDECODABLE)
    digest_signed = _sender_frame(2, T_MS, with_certificate=False)
    assert a.verify_message(digest_signed, T64).reason is Reason.PROFILE


# ---------------------------------------------------------------------- plausibility
def test_distance_by_hand():
    # 0.001 degree of latitude = 111.195 km / 1000 on a sphere of 6371.0088 km
    assert distance_m(480_000_000, 90_000_000, 480_010_000, 90_000_000) == pytest.approx(111.1951, abs=1e-3)


class _Road:
    """A stand-in for RoadGeometry.match: on the road within 25 m of latitude 48.7."""

    def match(self, lat, lon, heading=None, *, max_distance_m=25.0):
        off_m = abs(lat - 48.7) * 111_195.0
        return type("Refusal", (), {"reason": "off_road"})() if off_m > max_distance_m else object()


def test_plausibility_checks_count_their_reasons():
    pl = Plausibility()
    assert pl.sender_position(_Road(), 487_000_000, 91_800_000)
    assert not pl.sender_position(_Road(), 487_010_000, 91_800_000)  # ~111 m off the road
    s = b"signer01"
    assert pl.sender_speed(s, T64, 487_000_000, 91_800_000)
    # 500 ms later, 0.0002 deg of longitude = 14.7 m at 48.7 N: 29 m/s, plausible
    assert pl.sender_speed(s, T64 + 500_000, 487_000_000, 91_802_000)
    # 100 m more in the next 500 ms: 200 m/s
    assert not pl.sender_speed(s, T64 + 1_000_000, 487_000_000, 91_815_600)
    trace = [(487_000_000, 91_800_000, T_MS), (487_000_000, 91_790_000, T_MS - 5000)]  # 73.5 m in 5 s
    assert pl.front_near_trace((487_000_000, 91_800_100), trace, (487_000_000, 91_800_000))
    assert not pl.front_near_trace((487_000_000, 92_100_000), trace)  # a front 2.2 km ahead
    assert not pl.front_near_trace((487_000_000, 91_800_000), trace, (487_000_000, 91_500_000))
    assert not pl.front_near_trace((487_000_000, 91_800_000),
                                   [(487_000_000, 91_800_000, T_MS), (487_000_000, 91_700_000, T_MS - 1000)])
    assert pl.detection_time(T_MS + 100, T_MS) and not pl.detection_time(T_MS + 101, T_MS)
    assert pl.counters == {"off_road": 1, "too_fast": 1, "front_far_from_trace": 1,
                           "front_far_from_originator": 1, "trace_too_fast": 1, "detection_in_future": 1}
