"""IEEE 1609.2 / ETSI TS 103 097 secured packets in COER (pure).

ASN.1 from pycrate's compiled ``pycrate_asn1dir.ITS_IEEE1609_2``: module ``Ieee1609Dot2``
{1 3 111 2 1609 2 1 1 2 3} (IEEE 1609.2-2016 with 1609.2a-2017: major version 2, minor 3, the
version TS 103 097 V1.3.1 imports), ``Ieee1609Dot2BaseTypes`` {... 1 2 2 2} and
``EtsiTs103097ExtensionModule``. pycrate has no ``EtsiTs103097Module``: its profile (the
``WITH COMPONENTS`` constraints on EtsiTs103097Data-Signed and EtsiTs103097Certificate) is
checked by hand (here and, for certificates, in ``seccert``).

A signed packet (``sign``) is an Ieee1609Dot2Data, protocolVersion 3, content signedData:
hashId sha256; tbsData.payload.data an Ieee1609Dot2Data (version 3) with unsecuredData = the
payload (for a GN frame: ``geonet.encode_inner(frame)``); headerInfo psid, generationTime
(Time64, TAI microseconds since 2004: ``TimeBase.time64_us``), optionally generationLocation
(1e-7 degree, the GN units; elevation "unknown") and inlineP2pcdRequest (HashedId3s of
certificates the sender lacks), nothing else; signer the full certificate (exactly one, as
TS 103 097 requires for DENMs) or its HashedId8 digest; signature ecdsaNistP256Signature with
an x-only rSig. Bytes in this profile decode; anything else raises ``SecuredError`` (after a
size check before any ASN.1 decoding), and what decodes re-encodes to the same bytes.

The certificates of signers and issuers (``Certificate``, ``issue_certificate``,
``parse_certificate``) are ``obu.wire.seccert``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from cryptography.hazmat.primitives.asymmetric import ec
from pycrate_asn1dir import ITS_IEEE1609_2
from pycrate_core.charpy import Charpy

from obu.wire import seccrypto
from obu.wire.seccert import MAX_PSID, PYCRATE_LOCK, Certificate, parse_certificate
from obu.wire.secheader import decode_header, encode_header, payload_of, read_length, tbs_data
from obu.wire.secprofile import SecuredError

PROTOCOL_VERSION = 3
# the largest secured packet in a GN frame (1500-byte frame less its 4-byte basic header); checked first
MAX_SECURED_BYTES = 1500 - 4
MAX_P2PCD_REQUESTS = 8  # HashedId3s per header (SequenceOfHashedId3 is unbounded in the ASN.1)
ELEVATION_UNKNOWN = 0xF000  # 1609.2 Elevation: 61440 = unknown
_MAX_TIME64 = 2**64 - 1

_D = ITS_IEEE1609_2.Ieee1609Dot2
_TBS_DATA = _D.ToBeSignedData
_HEADER = _D.HeaderInfo
# the fixed outer bytes of this profile (see parse_signed)
_PREFIX = bytes([PROTOCOL_VERSION, 0x81, 0x00])
_PREFIX_BYTES = len(_PREFIX)
_PAYLOAD_PREFIX = bytes([0x40, PROTOCOL_VERSION, 0x80])
_SIGNER_DIGEST = b"\x80"
_SIGNER_CERTIFICATE = b"\x81"
_SIGNATURE_TAGS = b"\x80\x80"
_SIGNATURE_FIELD_BYTES = len(_SIGNATURE_TAGS) + seccrypto.SIGNATURE_BYTES
_HEADER_ALLOWED = frozenset({"psid", "generationTime", "generationLocation", "inlineP2pcdRequest"})



@dataclass(frozen=True, slots=True)
class SignedPacket:
    """A signed Ieee1609Dot2Data, parsed; nothing about it is verified yet."""

    encoded: bytes
    tbs: bytes  # the COER of tbsData: what the signature covers (with the signer's certificate)
    psid: int
    generation_time_us: int
    location_e7: tuple[int, int] | None  # generationLocation latitude, longitude (1e-7 degree)
    signer_digest: bytes  # HashedId8 of the signing certificate
    certificate: Certificate | None  # the signer, when the packet carries it
    signature: bytes
    payload: bytes
    p2pcd_requests: tuple[bytes, ...] = ()



# ---------------------------------------------------------------------- signed packets
def sign(payload: bytes, key: ec.EllipticCurvePrivateKey, certificate: Certificate, *, psid: int,
         generation_time_us: int, location_e7: tuple[int, int] | None = None, with_certificate: bool = True,
         p2pcd_requests: Sequence[bytes] = ()) -> bytes:
    """The COER bytes of ``payload`` signed with ``key``, the private key of ``certificate``; the signer is
    the certificate (``with_certificate``) or its HashedId8."""
    if not isinstance(payload, bytes):
        raise SecuredError(f"payload is {type(payload).__name__}, not bytes")
    if isinstance(psid, bool) or not isinstance(psid, int) or not 0 <= psid <= MAX_PSID:
        raise SecuredError(f"psid {psid!r} is not a Psid")
    if not isinstance(generation_time_us, int) or not 0 <= generation_time_us <= _MAX_TIME64:
        raise SecuredError(f"generationTime {generation_time_us!r} is not a Time64")
    if len(p2pcd_requests) > MAX_P2PCD_REQUESTS or any(len(r) != 3 for r in p2pcd_requests):
        raise SecuredError(f"at most {MAX_P2PCD_REQUESTS} HashedId3 requests of 3 bytes")
    loc = None if location_e7 is None else (location_e7[0], location_e7[1], ELEVATION_UNKNOWN)
    fast = encode_header(psid, generation_time_us, loc, list(p2pcd_requests)) if all(
        isinstance(v, int) and not isinstance(v, bool) for v in (loc or ())) else None
    try:
        tbs = (tbs_data(payload, fast) if fast is not None  # (the bytes pycrate writes: a test compares)
               else _tbs_by_pycrate(payload, psid, generation_time_us, location_e7, p2pcd_requests))
        signature = seccrypto.sign_prehashed(key, tbs, certificate.encoded_sha256)
    except SecuredError:
        raise
    except Exception as exc:  # out-of-range values (e.g. a latitude) raise pycrate's errors
        raise SecuredError(f"secured packet cannot be encoded: {exc}") from exc
    signer = (_SIGNER_CERTIFICATE + b"\x01\x01" + certificate.encoded if with_certificate
              else _SIGNER_DIGEST + certificate.digest)
    encoded = _PREFIX + tbs + signer + _SIGNATURE_TAGS + signature
    if len(encoded) > MAX_SECURED_BYTES:
        raise SecuredError(f"secured packet of {len(encoded)} bytes exceeds {MAX_SECURED_BYTES}")
    return encoded


def _tbs_by_pycrate(payload: bytes, psid: int, generation_time_us: int,
                    location_e7: tuple[int, int] | None, p2pcd_requests: Sequence[bytes]) -> bytes:
    """ToBeSignedData by pycrate's encoder (``sign``, for a header its fixed form does not write)."""
    header: dict[str, Any] = {"psid": psid, "generationTime": generation_time_us}
    if location_e7 is not None:
        header["generationLocation"] = {"latitude": location_e7[0], "longitude": location_e7[1],
                                        "elevation": ELEVATION_UNKNOWN}
    if p2pcd_requests:
        header["inlineP2pcdRequest"] = list(p2pcd_requests)
    data = {"data": {"protocolVersion": PROTOCOL_VERSION, "content": ("unsecuredData", payload)}}
    with PYCRATE_LOCK:
        _TBS_DATA.set_val({"payload": data, "headerInfo": header})
        return _TBS_DATA.to_oer()


def _header_of(header: dict[str, Any]) -> tuple[int, int, tuple[int, int] | None, tuple[bytes, ...]]:
    extra = set(header) - _HEADER_ALLOWED
    if extra:
        raise SecuredError(f"headerInfo fields outside this profile: {sorted(extra)}")
    if "generationTime" not in header:
        raise SecuredError("headerInfo has no generationTime (TS 103 097 requires it)")
    loc = header.get("generationLocation")
    requests = tuple(header.get("inlineP2pcdRequest", ()))
    if len(requests) > MAX_P2PCD_REQUESTS:
        raise SecuredError(f"{len(requests)} inlineP2pcdRequests exceed {MAX_P2PCD_REQUESTS}")
    return (header["psid"], header["generationTime"],
            None if loc is None else (loc["latitude"], loc["longitude"]), requests)


def _decode_prefix(asn_type: Any, data: bytes, offset: int, what: str) -> tuple[Any, int]:
    """Decode one ``asn_type`` at ``offset``: its value and the offset just after it."""
    try:
        with PYCRATE_LOCK:
            char = Charpy(data[offset:])
            asn_type.from_oer(char)
            rest_bits = char.len_bit()
            val = asn_type.get_val()
    except Exception as exc:  # pycrate raises many types on malformed input: all mean "not one"
        raise SecuredError(f"not a {what}: {type(exc).__name__}: {exc}") from exc
    return val, len(data) - rest_bits // 8


def _tbs_of(data: bytes) -> tuple[bytes, dict[str, Any], int]:
    """(payload, headerInfo value, offset after tbsData) of ``data`` (the packet less its signature).

    SignedDataPayload with data only is preamble ``40``, then the inner Ieee1609Dot2Data
    ``03 80`` + length + payload; read directly, so a nested signed packet never reaches the
    ASN.1 decoder (pycrate spends seconds on some). HeaderInfo is decoded by pycrate and must
    re-encode to the same bytes."""
    if data[_PREFIX_BYTES:_PREFIX_BYTES + 3] != _PAYLOAD_PREFIX:
        raise SecuredError("tbsData payload is not data (no extDataHash) with unsecuredData of version 3")
    ln = read_length(data, _PREFIX_BYTES + 3)
    if ln is None:
        raise SecuredError("payload length determinant is not canonical")
    n, start = ln
    if start + n > len(data):
        raise SecuredError(f"payload of {n} bytes runs past the end")
    fast = decode_header(data, start + n)
    if fast is not None:
        return data[start:start + n], fast[0], fast[1]
    header, end = _decode_prefix(_HEADER, data, start + n, "HeaderInfo")
    try:
        with PYCRATE_LOCK:
            _HEADER.set_val(header)
            canonical = _HEADER.to_oer() == data[start + n:end]
    except Exception as exc:
        raise SecuredError(f"headerInfo cannot be re-encoded: {exc}") from exc
    if not canonical:
        raise SecuredError("headerInfo is not in canonical COER")
    return data[start:start + n], header, end


def _signer_of(signer: bytes) -> tuple[bytes, Certificate | None]:
    """(signer digest, certificate or None) from the signer field's bytes."""
    if signer[:1] == _SIGNER_DIGEST and len(signer) == 9:
        return signer[1:], None
    if signer[:3] != _SIGNER_CERTIFICATE + b"\x01\x01":
        raise SecuredError("signer is neither a digest nor a sequence of exactly one certificate")
    cert = parse_certificate(signer[3:])
    return cert.digest, cert


def parse_signed(data: bytes) -> SignedPacket:
    """A signed packet from its COER bytes (strict; size checked first); raises only SecuredError.

    The outer layers of this profile have a fixed form (SignedData has no extension marker and
    no optional component), so they are read directly: ``03 81 00`` (protocolVersion 3, choice
    signedData, hashId sha256), tbsData (decoded by pycrate and required to re-encode to the same
    bytes), the signer (``80`` + HashedId8, or ``81 01 01`` + one certificate), and the
    signature ``80 80`` + r + s (ecdsaNistP256Signature, x-only rSig), ending the packet."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise SecuredError(f"secured packet is {type(data).__name__}, not bytes")
    data = bytes(data)
    if not 0 < len(data) <= MAX_SECURED_BYTES:
        raise SecuredError(f"secured packet of {len(data)} bytes is empty or over {MAX_SECURED_BYTES}")
    if data[:_PREFIX_BYTES] != _PREFIX:
        raise SecuredError(f"not a signed packet of protocolVersion 3 with sha256: {data[:3].hex()}")
    sig_start = len(data) - _SIGNATURE_FIELD_BYTES
    if sig_start < _PREFIX_BYTES or data[sig_start:sig_start + 2] != _SIGNATURE_TAGS:
        raise SecuredError("the packet does not end with an ecdsaNistP256Signature with an x-only r")
    payload, header, tbs_end = _tbs_of(data[:sig_start])
    digest, cert = _signer_of(data[tbs_end:sig_start])
    try:
        psid, gen_us, loc, requests = _header_of(header)
    except SecuredError:
        raise
    except Exception as exc:
        raise SecuredError(f"headerInfo outside this profile: {type(exc).__name__}: {exc}") from exc
    return SignedPacket(data, data[_PREFIX_BYTES:tbs_end], psid, gen_us, loc, digest, cert,
                        data[sig_start + 2:], payload, requests)


__all__ = ["MAX_SECURED_BYTES", "PROTOCOL_VERSION", "SecuredError", "SignedPacket", "parse_signed",
           "payload_of", "sign"]
