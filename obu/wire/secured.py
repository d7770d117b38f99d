"""IEEE 1609.2 / ETSI TS 103 097 secured packets and explicit certificates in COER (pure).

ASN.1 from pycrate's compiled ``pycrate_asn1dir.ITS_IEEE1609_2``: module ``Ieee1609Dot2``
{1 3 111 2 1609 2 1 1 2 3} (IEEE 1609.2-2016 with 1609.2a-2017: major version 2, minor 3, the
version TS 103 097 V1.3.1 imports), ``Ieee1609Dot2BaseTypes`` {... 1 2 2 2} and
``EtsiTs103097ExtensionModule``. pycrate has no ``EtsiTs103097Module``: its profile (the
``WITH COMPONENTS`` constraints on EtsiTs103097Data-Signed and EtsiTs103097Certificate) is
checked here by hand.

A signed packet (``sign``) is an Ieee1609Dot2Data, protocolVersion 3, content signedData:
hashId sha256; tbsData.payload.data an Ieee1609Dot2Data (version 3) with unsecuredData = the
payload (for a GN frame: ``geonet.encode_inner(frame)``); headerInfo psid, generationTime
(Time64, TAI microseconds since 2004: ``TimeBase.time64_us``), optionally generationLocation
(1e-7 degree, the GN units; elevation "unknown") and inlineP2pcdRequest (HashedId3s of
certificates the sender lacks), nothing else; signer the full certificate (exactly one, as
TS 103 097 requires for DENMs) or its HashedId8 digest; signature ecdsaNistP256Signature with
an x-only rSig. Bytes in this profile decode; anything else raises ``SecuredError`` (after a
size check before any ASN.1 decoding), and what decodes re-encodes to the same bytes.

Certificates (``issue_certificate``): version 3, explicit; issuer ``self`` (root) or the issuer's
HashedId8; id ``name`` (CA) or ``none`` (ticket), cracaId 000000, crlSeries 0, validityPeriod
(Time32, hours), appPermissions (bitmapSsp or none), certIssuePermissions for a CA, a compressed
P-256 key, the issuer's signature (``obu.wire.seccrypto``).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from cryptography.hazmat.primitives.asymmetric import ec
from pycrate_asn1dir import ITS_IEEE1609_2
from pycrate_core.charpy import Charpy

from obu.wire import seccrypto
from obu.wire.seccertform import decode_ticket
from obu.wire.seccrypto import POINT_BYTES
from obu.wire.secheader import decode_header, encode_header, payload_of, read_length, tbs_data
from obu.wire.secprofile import SecuredError, sha256

PROTOCOL_VERSION = 3
CERTIFICATE_VERSION = 3
# the largest secured packet in a GN frame (1500-byte frame less its 4-byte basic header); checked first
MAX_SECURED_BYTES = 1500 - 4
MAX_CERTIFICATE_BYTES = 512  # ours are about 150 bytes; a bound for the parser, not the standard
MAX_P2PCD_REQUESTS = 8  # HashedId3s per header (SequenceOfHashedId3 is unbounded in the ASN.1)
ELEVATION_UNKNOWN = 0xF000  # 1609.2 Elevation: 61440 = unknown
CRACA_ID = b"\x00\x00\x00"  # TS 103 097 clause 6: cracaId 000000h, crlSeries 0
# 1609.2 Duration units in seconds (a "year" is 31 556 952 s there)
_DURATION_S = {"seconds": 1, "minutes": 60, "hours": 3600, "sixtyHours": 216_000, "years": 31_556_952}
_MAX_TIME64 = 2**64 - 1
_MAX_PSID = 2**32 - 1

_D = ITS_IEEE1609_2.Ieee1609Dot2
_TBS_DATA = _D.ToBeSignedData
_HEADER = _D.HeaderInfo
_CERT = _D.CertificateBase
_TBS_CERT = _D.ToBeSignedCertificate
_LOCK = threading.Lock()  # pycrate's type objects hold the value being coded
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
class Permission:
    """One appPermissions entry: a psid and its bitmap SSP (None: the entry has no SSP)."""

    psid: int
    ssp: bytes | None = None


@dataclass(frozen=True, slots=True)
class Certificate:
    """An explicit certificate, parsed; ``encoded`` is its COER, ``tbs`` that of toBeSigned."""

    encoded: bytes
    tbs: bytes
    encoded_sha256: bytes  # what a signature by this certificate hashes (1609.2 clause 5.3.1)
    digest: bytes  # its HashedId8
    issuer: bytes | None  # the issuer's HashedId8; None for a self-signed (root) certificate
    name: str | None  # a CA's name; None for an authorization ticket (id none)
    start_s: int  # Time32: TAI seconds since 2004-01-01
    duration_s: int
    permissions: tuple[Permission, ...]
    issue_psids: tuple[int, ...] | None  # a CA's certIssuePermissions (None: all; () not a CA)
    verification_key: bytes  # compressed P-256 point
    signature: bytes  # r || s

    @property
    def is_ca(self) -> bool:
        return self.issue_psids != ()

    @property
    def end_s(self) -> int:
        return self.start_s + self.duration_s
    def valid_at_us(self, time64_us: int) -> bool:
        """Whether a Time64 lies inside the validity period (start inclusive, end exclusive)."""
        return self.start_s * 1_000_000 <= time64_us < self.end_s * 1_000_000

    def permission(self, psid: int) -> Permission | None:
        return next((p for p in self.permissions if p.psid == psid), None)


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


# ---------------------------------------------------------------------- certificates
def _time32(value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
        raise SecuredError(f"Time32 {value!r} is not in [0, 2**32)")
    return value


def _permission_values(perms: Sequence[Permission]) -> list[dict[str, Any]]:
    out = []
    for p in perms:
        if not isinstance(p, Permission) or not 0 <= p.psid <= _MAX_PSID:
            raise SecuredError(f"bad permission {p!r}")
        out.append({"psid": p.psid} if p.ssp is None else {"psid": p.psid, "ssp": ("bitmapSsp", p.ssp)})
    return out


def _issue_value(issue_psids: tuple[int, ...] | None, chain_below: int) -> list[dict[str, Any]]:
    if issue_psids is None:
        subject: tuple[str, Any] = ("all", 0)
    else:
        subject = ("explicit", [{"psid": p, "sspRange": ("all", 0)} for p in issue_psids])
    return [{"subjectPermissions": subject, "minChainLength": chain_below, "chainLengthRange": 0,
             "eeType": (1 << 7, 8)}]  # eeType app (bit 0)


def issue_certificate(verification_key: bytes, issuer_key: ec.EllipticCurvePrivateKey,
                      issuer: Certificate | None, *, start_s: int, duration_hours: int,
                      permissions: Sequence[Permission], name: str | None = None,
                      issue_psids: tuple[int, ...] | None = (), chain_below: int = 1) -> Certificate:
    """A certificate for ``verification_key`` signed by ``issuer_key`` (``issuer`` None: self-signed
    root). ``issue_psids`` () makes an end entity (authorization ticket); None a CA for all psids."""
    if not isinstance(verification_key, bytes) or len(verification_key) != POINT_BYTES:
        raise SecuredError("verification key must be a 33-byte compressed point")
    if not 1 <= duration_hours <= 65535:
        raise SecuredError(f"duration {duration_hours!r} h is not a Uint16")
    point = ("compressed-y-0" if verification_key[0] == 2 else "compressed-y-1", verification_key[1:])
    tbs_val: dict[str, Any] = {
        "id": ("none", 0) if name is None else ("name", name),
        "cracaId": CRACA_ID, "crlSeries": 0,
        "validityPeriod": {"start": _time32(start_s), "duration": ("hours", duration_hours)},
        "appPermissions": _permission_values(permissions),
        "verifyKeyIndicator": ("verificationKey", ("ecdsaNistP256", point)),
    }
    if issue_psids != ():
        tbs_val["certIssuePermissions"] = _issue_value(issue_psids, chain_below)
    issuer_val = ("self", "sha256") if issuer is None else ("sha256AndDigest", issuer.digest)
    try:
        with _LOCK:
            _TBS_CERT.set_val(tbs_val)
            tbs = _TBS_CERT.to_oer()
        sig = seccrypto.sign(issuer_key, tbs, b"" if issuer is None else issuer.encoded)
        with _LOCK:
            _CERT.set_val({"version": CERTIFICATE_VERSION, "type": "explicit", "issuer": issuer_val,
                           "toBeSigned": tbs_val, "signature": _signature_value(sig)})
            encoded = _CERT.to_oer()
    except SecuredError:
        raise
    except Exception as exc:  # pycrate raises many types on out-of-range values
        raise SecuredError(f"certificate cannot be encoded: {exc}") from exc
    return parse_certificate(encoded)


def _signature_value(sig: bytes) -> tuple[str, Any]:
    return ("ecdsaNistP256Signature", {"rSig": ("x-only", sig[:32]), "sSig": sig[32:]})


def _signature_of(val: Any) -> bytes:
    kind, body = val
    if kind != "ecdsaNistP256Signature" or body["rSig"][0] != "x-only":
        raise SecuredError(f"signature {kind} / {body['rSig'][0] if isinstance(body, dict) else '?'} "
                           "is not ecdsaNistP256 with an x-only r")
    return body["rSig"][1] + body["sSig"]


def _duration_s(val: Any) -> int:
    unit, n = val
    if unit not in _DURATION_S:
        raise SecuredError(f"validity duration in {unit} is not supported")
    return n * _DURATION_S[unit]


def _permissions_of(tbs: dict[str, Any]) -> tuple[Permission, ...]:
    out = []
    for p in tbs.get("appPermissions", []):
        ssp = p.get("ssp")
        if ssp is not None and ssp[0] != "bitmapSsp":
            raise SecuredError(f"SSP of psid {p['psid']} is {ssp[0]}, not a bitmapSsp")
        out.append(Permission(p["psid"], None if ssp is None else ssp[1]))
    return tuple(out)


def _issue_psids_of(tbs: dict[str, Any]) -> tuple[int, ...] | None:
    groups = tbs.get("certIssuePermissions")
    if groups is None:
        return ()
    if len(groups) != 1:
        raise SecuredError(f"{len(groups)} certIssuePermissions groups; this profile has one")
    kind, subject = groups[0]["subjectPermissions"]
    if kind == "all":
        return None
    return tuple(p["psid"] for p in subject)


def _certificate_of(val: dict[str, Any], encoded: bytes) -> Certificate:
    """A Certificate from a decoded value whose canonical encoding is ``encoded``."""
    if val["version"] != CERTIFICATE_VERSION or val["type"] != "explicit":
        raise SecuredError(f"certificate version {val['version']} / {val['type']} is not 3 / explicit")
    tbs = val["toBeSigned"]
    extra = set(tbs) - {"id", "cracaId", "crlSeries", "validityPeriod", "appPermissions",
                        "certIssuePermissions", "verifyKeyIndicator"}
    if extra:
        raise SecuredError(f"certificate fields outside this profile: {sorted(extra)}")
    id_kind, id_val = tbs["id"]
    if id_kind not in ("none", "name") or tbs["cracaId"] != CRACA_ID or tbs["crlSeries"] != 0:
        raise SecuredError("certificate id, cracaId or crlSeries outside the TS 103 097 profile")
    issuer_kind, issuer_val = val["issuer"]
    if issuer_kind not in ("self", "sha256AndDigest") or (issuer_kind == "self" and issuer_val != "sha256"):
        raise SecuredError(f"issuer {issuer_kind} is not sha256 self or sha256AndDigest")
    vki, key = tbs["verifyKeyIndicator"]
    if vki != "verificationKey" or key[0] != "ecdsaNistP256" or key[1][0] not in ("compressed-y-0",
                                                                                    "compressed-y-1"):
        raise SecuredError("verification key is not a compressed ecdsaNistP256 point")
    point = (b"\x02" if key[1][0] == "compressed-y-0" else b"\x03") + key[1][1]
    # canonical bytes (checked by the caller): preamble, version, type, issuer, toBeSigned, signature (66)
    tbs_start = 3 + (2 if issuer_kind == "self" else 9)
    tbs_bytes = encoded[tbs_start:len(encoded) - 66]
    encoded_sha256 = sha256(encoded)
    return Certificate(encoded, tbs_bytes, encoded_sha256, encoded_sha256[-8:],
                       None if issuer_kind == "self" else issuer_val,
                       id_val if id_kind == "name" else None, tbs["validityPeriod"]["start"],
                       _duration_s(tbs["validityPeriod"]["duration"]), _permissions_of(tbs),
                       _issue_psids_of(tbs), point, _signature_of(val["signature"]))


def _decode(asn_type: Any, data: bytes, what: str) -> Any:
    """Decode all of ``data`` as ``asn_type``; the value re-encodes to exactly ``data``."""
    try:
        with _LOCK:
            char = Charpy(data)
            asn_type.from_oer(char)
            if char.len_bit():
                raise SecuredError(f"{char.len_bit() // 8} bytes after the {what}")
            val = asn_type.get_val()
            if asn_type.to_oer() != data:
                raise SecuredError(f"{what} is not in canonical COER")
    except SecuredError:
        raise
    except Exception as exc:  # pycrate raises many types on malformed input: all mean "not one"
        raise SecuredError(f"not a {what}: {type(exc).__name__}: {exc}") from exc
    return val


def parse_certificate(data: bytes) -> Certificate:
    """A certificate from its COER bytes (strict; only SecuredError), parsed once per distinct bytes."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise SecuredError(f"certificate is {type(data).__name__}, not bytes")
    return _parse_certificate(bytes(data))


# a fleet host meets every sender's ticket every cycle, in the same order: an LRU smaller than the
# stations it hears never hits (5,000 a host at the 10,000 point), so it is sized above that
@functools.lru_cache(maxsize=16_384)
def _parse_certificate(data: bytes) -> Certificate:
    if not 0 < len(data) <= MAX_CERTIFICATE_BYTES:
        raise SecuredError(f"certificate of {len(data)} bytes is empty or over {MAX_CERTIFICATE_BYTES}")
    val = decode_ticket(data) or _decode(_CERT, data, "certificate")
    try:
        return _certificate_of(val, data)
    except SecuredError:
        raise
    except Exception as exc:
        raise SecuredError(f"certificate outside this profile: {type(exc).__name__}: {exc}") from exc


# ---------------------------------------------------------------------- signed packets
def sign(payload: bytes, key: ec.EllipticCurvePrivateKey, certificate: Certificate, *, psid: int,
         generation_time_us: int, location_e7: tuple[int, int] | None = None, with_certificate: bool = True,
         p2pcd_requests: Sequence[bytes] = ()) -> bytes:
    """The COER bytes of ``payload`` signed with ``key``, the private key of ``certificate``; the signer is
    the certificate (``with_certificate``) or its HashedId8."""
    if not isinstance(payload, bytes):
        raise SecuredError(f"payload is {type(payload).__name__}, not bytes")
    if isinstance(psid, bool) or not isinstance(psid, int) or not 0 <= psid <= _MAX_PSID:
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
    with _LOCK:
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
        with _LOCK:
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
        with _LOCK:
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


__all__ = ["MAX_SECURED_BYTES", "PROTOCOL_VERSION", "Certificate", "Permission", "SecuredError",
           "SignedPacket", "issue_certificate", "parse_certificate", "parse_signed", "payload_of", "sign"]
