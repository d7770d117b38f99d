"""The fixed-form HeaderInfo codec (obu/wire/secheader.py) against pycrate's compiled IEEE 1609.2
module (the independent implementation): the same bytes for the same values, the same values
back, and None (pycrate decides) for any other form."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from obu.wire.seccert import PYCRATE_LOCK
from obu.wire.secheader import decode_header, encode_header, tbs_data
from obu.wire.secured import _HEADER, _TBS_DATA

headers = st.tuples(
    st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1),
    st.none() | st.tuples(st.integers(-900_000_000, 900_000_001), st.integers(-1_799_999_999, 1_800_000_001),
                          st.integers(0, 2**16 - 1)),
    st.lists(st.binary(min_size=3, max_size=3), max_size=8))


def _pycrate(psid, gen_us, loc, requests) -> dict:
    val = {"psid": psid, "generationTime": gen_us}
    if loc is not None:
        val["generationLocation"] = {"latitude": loc[0], "longitude": loc[1], "elevation": loc[2]}
    if requests:
        val["inlineP2pcdRequest"] = list(requests)
    return val


@settings(max_examples=300, deadline=None)
@given(headers, st.binary(max_size=300))
def test_header_and_tbs_bytes_equal_pycrates(h, payload):
    val = _pycrate(*h)
    with PYCRATE_LOCK:
        _HEADER.set_val(val)
        ref = _HEADER.to_oer()
        _TBS_DATA.set_val({"payload": {"data": {"protocolVersion": 3, "content": ("unsecuredData", payload)}},
                           "headerInfo": val})
        ref_tbs = _TBS_DATA.to_oer()
    assert encode_header(*h) == ref
    assert tbs_data(payload, ref) == ref_tbs
    assert decode_header(b"\x99" + ref + b"tail", 1) == (val, 1 + len(ref))


def test_other_forms_are_left_to_pycrate():
    ref = encode_header(37, 5, None, ())
    assert decode_header(ref[:-1], 0) is None  # truncated
    assert decode_header(bytes([0x60]) + ref[1:], 0) is None  # expiryTime present: not this form
    assert decode_header(bytes([ref[0], 2, 0]) + ref[2:], 0) is None  # psid not minimal
    assert decode_header(b"\x00" + ref[1:], 0) is None  # no generationTime
