"""The fixed-form ticket reader (obu/wire/seccertform.py) against pycrate's compiled IEEE 1609.2
module (the independent implementation): certificates that pycrate encodes from random values
read back to the same values, bytes laid out by hand read to the values written down, and on
mutated bytes the reader either leaves the decision to pycrate (None) or agrees with it."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from obu.wire.seccert import _CERT, PYCRATE_LOCK, _decode, parse_certificate
from obu.wire.seccertform import decode_ticket
from obu.wire.secprofile import SecuredError
from simbridge.pki import TEST_SALT, build_pki

UNITS = ("microseconds", "milliseconds", "seconds", "minutes", "hours", "sixtyHours", "years")
PKI = build_pki(7, TEST_SALT, [1, 2], 600_000_000)

permissions = st.lists(st.builds(
    lambda psid, ssp: {"psid": psid} if ssp is None else {"psid": psid, "ssp": ("bitmapSsp", ssp)},
    st.integers(0, 2**32 - 1), st.none() | st.binary(max_size=31)), max_size=5)
tickets = st.builds(
    lambda version, issuer, craca, crl, start, unit, n, perms, kind, x, r, s: {
        "version": version, "type": "explicit", "issuer": ("sha256AndDigest", issuer),
        "toBeSigned": {"id": ("none", 0), "cracaId": craca, "crlSeries": crl,
                       "validityPeriod": {"start": start, "duration": (unit, n)},
                       "appPermissions": perms,
                       "verifyKeyIndicator": ("verificationKey", ("ecdsaNistP256", (kind, x)))},
        "signature": ("ecdsaNistP256Signature", {"rSig": ("x-only", r), "sSig": s})},
    st.just(3), st.binary(min_size=8, max_size=8), st.binary(min_size=3, max_size=3),
    st.integers(0, 2**16 - 1), st.integers(0, 2**32 - 1), st.sampled_from(UNITS), st.integers(0, 2**16 - 1),
    permissions, st.sampled_from(("compressed-y-0", "compressed-y-1")),
    *(st.binary(min_size=32, max_size=32) for _ in range(3)))


def _encode(val: dict) -> bytes:
    with PYCRATE_LOCK:
        _CERT.set_val(val)
        return _CERT.to_oer()


@settings(max_examples=400, deadline=None)
@given(tickets)
def test_what_pycrate_encodes_reads_back_to_its_value(val):
    data = _encode(val)
    assert decode_ticket(data) == val == _decode(_CERT, data, "certificate")


def test_bytes_laid_out_by_hand():
    x, r, s = bytes(range(32)), bytes(range(32, 64)), bytes(range(64, 96))
    data = bytes.fromhex("80 03 00 80 0102030405060708 10 83 000000 0000 23c34600 84 0018"
                         "0102 80 0125 81 05 04 01800200 00 011d 8080 82") + x + b"\x80\x80" + r + s
    val = decode_ticket(data)
    tbs = val["toBeSigned"]
    assert val["issuer"] == ("sha256AndDigest", bytes([1, 2, 3, 4, 5, 6, 7, 8]))
    assert tbs["validityPeriod"] == {"start": 0x23C34600, "duration": ("hours", 24)}
    assert tbs["appPermissions"] == [{"psid": 37, "ssp": ("bitmapSsp", b"\x01\x80\x02\x00")}, {"psid": 29}]
    assert tbs["verifyKeyIndicator"][1][1] == ("compressed-y-0", x)
    assert val["signature"][1] == {"rSig": ("x-only", r), "sSig": s}
    assert val == _decode(_CERT, data, "certificate")


def test_the_run_pkis_tickets_and_what_is_left_to_pycrate():
    ticket = PKI.tickets_of(1)[0].certificate
    assert decode_ticket(ticket.encoded) == _decode(_CERT, ticket.encoded, "certificate")
    assert parse_certificate(ticket.encoded) == ticket
    assert decode_ticket(PKI.aa.encoded) is None and decode_ticket(PKI.root.encoded) is None  # names
    e = ticket.encoded
    assert decode_ticket(e[:-1]) is None and decode_ticket(e + b"\x00") is None
    i = e.index(bytes.fromhex("0125"))  # psid 37 in one byte: the same psid in two is not minimal
    assert decode_ticket(e[:i] + bytes.fromhex("020025") + e[i + 2:]) is None


@settings(max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from([t.certificate.encoded for t in PKI.tickets_of(1) + PKI.tickets_of(2)]),
       st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255), st.sampled_from("sid")), min_size=1,
                max_size=3))
def test_on_mutated_bytes_the_reader_agrees_with_pycrate_or_abstains(seed, edits):
    data = bytearray(seed)
    for pos, byte, kind in edits:
        pos %= len(data) + 1
        if kind == "s" and pos < len(data):
            data[pos] = byte
        elif kind == "i":
            data.insert(pos, byte)
        elif pos < len(data):
            del data[pos]
    data = bytes(data)
    fast = decode_ticket(data)
    if fast is None:
        return
    try:
        ref = _decode(_CERT, data, "certificate")
    except SecuredError as exc:
        raise AssertionError(f"the reader accepted what pycrate refuses: {exc}") from exc
    assert fast == ref
