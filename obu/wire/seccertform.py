"""The fixed form of an authorization ticket in COER, read without the ASN.1 decoder (pure).

Every OBU meets the ticket of every vehicle it hears and decodes each once; pycrate takes
0.2-1 ms for one, the byte walk below a few microseconds. pycrate stays the reference:
``obu.wire.secured`` asks it for any certificate this module does not read (a CA's, anything
outside the form), and the tests check both decoders value for value, also on mutated bytes.

An explicit end-entity certificate (EtsiTs103097Certificate), as ``issue_certificate`` writes it::

    80                 CertificateBase preamble: signature present
    03 00              version: Uint8 (3), the only value the ASN.1 allows; type explicit
    80 + 8             issuer sha256AndDigest (HashedId8)
    10                 ToBeSignedCertificate preamble: no extension, appPermissions only
    83                 id none
    cracaId       3    crlSeries 2
    start         4    Time32; duration: tag 80..86 (microseconds .. years) + Uint16
    01 n               appPermissions: quantity n, then n PsidSsp:
                         00 | 80 (ssp present), psid (length 1..4 + minimal unsigned),
                         ssp: 81 (bitmapSsp, an extension) + open-type length + length + bytes
    80 80 82|83 + 32   verifyKeyIndicator verificationKey ecdsaNistP256 compressed-y-0 | -y-1
    80 80 + 32 + 32    signature ecdsaNistP256Signature, rSig x-only, sSig

Each field has one encoding only (fixed sizes, short lengths, minimal integers), so what this
module accepts is canonical COER, as pycrate's decode-and-re-encode check demands.
"""

from __future__ import annotations

from typing import Any

_HEAD = b"\x80"  # CertificateBase preamble: the signature is present
_VERSION_EXPLICIT = b"\x03\x00"  # version 3, type explicit
_ISSUER_DIGEST = b"\x80"
_TBS_PREAMBLE_ID_NONE = b"\x10\x83"  # appPermissions only; id none
_DURATION_UNITS = ("microseconds", "milliseconds", "seconds", "minutes", "hours", "sixtyHours", "years")
_BITMAP_SSP = 0x81
_MAX_BITMAP_SSP = 31  # BitmapSsp ::= OCTET STRING (SIZE(0..31))
_KEY_TAGS = b"\x80\x80"  # verificationKey, ecdsaNistP256
_POINT_KINDS = {0x82: "compressed-y-0", 0x83: "compressed-y-1"}
_SIGNATURE_TAGS = b"\x80\x80"  # ecdsaNistP256Signature, rSig x-only
_TAIL_BYTES = 2 + 1 + 32 + 2 + 32 + 32  # key tags + point + signature


def _psid_ssp(data: bytes, i: int, end: int) -> tuple[dict[str, Any], int] | None:
    """One PsidSsp at ``i`` (pycrate's value) and the offset after it, or None."""
    if i + 2 > end or data[i] not in (0x00, 0x80):
        return None
    has_ssp, n = data[i] == 0x80, data[i + 1]
    start = i + 2
    if not 1 <= n <= 4 or start + n > end or (n > 1 and data[start] == 0):
        return None
    entry: dict[str, Any] = {"psid": int.from_bytes(data[start:start + n], "big")}
    i = start + n
    if has_ssp:
        if i + 3 > end or data[i] != _BITMAP_SSP:
            return None
        open_len, ssp_len = data[i + 1], data[i + 2]
        if ssp_len > _MAX_BITMAP_SSP or open_len != ssp_len + 1 or i + 3 + ssp_len > end:
            return None
        entry["ssp"] = ("bitmapSsp", data[i + 3:i + 3 + ssp_len])
        i += 3 + ssp_len
    return entry, i


def _permissions(data: bytes, i: int, end: int) -> tuple[list[dict[str, Any]], int] | None:
    if i + 2 > end or data[i] != 1:
        return None
    count, i = data[i + 1], i + 2
    out = []
    for _ in range(count):
        got = _psid_ssp(data, i, end)
        if got is None:
            return None
        out.append(got[0])
        i = got[1]
    return out, i


def decode_ticket(data: bytes) -> dict[str, Any] | None:
    """The certificate value pycrate gives for ``data`` (the whole of it), when ``data`` is an
    end-entity certificate of the form above; None otherwise (the caller then asks pycrate)."""
    if len(data) < 28 + _TAIL_BYTES or data[:1] != _HEAD or data[1:3] != _VERSION_EXPLICIT \
            or data[3:4] != _ISSUER_DIGEST or data[12:14] != _TBS_PREAMBLE_ID_NONE:
        return None
    unit = data[23] - 0x80
    if not 0 <= unit < len(_DURATION_UNITS):
        return None
    tail = len(data) - _TAIL_BYTES
    perms = _permissions(data, 26, tail)
    if perms is None or perms[1] != tail:
        return None
    point_kind = _POINT_KINDS.get(data[tail + 2])
    if data[tail:tail + 2] != _KEY_TAGS or point_kind is None \
            or data[tail + 35:tail + 37] != _SIGNATURE_TAGS:
        return None
    key = ("ecdsaNistP256", (point_kind, data[tail + 3:tail + 35]))
    tbs = {"id": ("none", 0), "cracaId": data[14:17], "crlSeries": int.from_bytes(data[17:19], "big"),
           "validityPeriod": {"start": int.from_bytes(data[19:23], "big"),
                              "duration": (_DURATION_UNITS[unit], int.from_bytes(data[24:26], "big"))},
           "appPermissions": perms[0],
           "verifyKeyIndicator": ("verificationKey", key)}
    return {"version": 3, "type": "explicit", "issuer": ("sha256AndDigest", data[4:12]),
            "toBeSigned": tbs,
            "signature": ("ecdsaNistP256Signature", {"rSig": ("x-only", data[tail + 37:tail + 69]),
                                                     "sSig": data[tail + 69:tail + 101]})}


__all__ = ["decode_ticket"]
