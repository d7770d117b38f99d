"""IEEE 1609.2 / ETSI TS 103 097 explicit certificates in COER (pure): the certificates of the
secured packets of ``obu.wire.secured``.

ASN.1 from pycrate's compiled ``pycrate_asn1dir.ITS_IEEE1609_2`` (module ``Ieee1609Dot2``, the
version TS 103 097 V1.3.1 imports; see ``obu.wire.secured``); the TS 103 097 profile of
EtsiTs103097Certificate is checked here by hand.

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
from obu.wire.secprofile import SecuredError, sha256

CERTIFICATE_VERSION = 3
MAX_CERTIFICATE_BYTES = 512  # ours are about 150 bytes; a bound for the parser, not the standard
MAX_PSID = 2**32 - 1  # Psid: a Uint32
CRACA_ID = b"\x00\x00\x00"  # TS 103 097 clause 6: cracaId 000000h, crlSeries 0
# 1609.2 Duration units in seconds (a "year" is 31 556 952 s there)
_DURATION_S = {"seconds": 1, "minutes": 60, "hours": 3600, "sixtyHours": 216_000, "years": 31_556_952}

_D = ITS_IEEE1609_2.Ieee1609Dot2
_CERT = _D.CertificateBase
_TBS_CERT = _D.ToBeSignedCertificate
# pycrate's compiled type objects hold the value being coded: every coder of them takes this lock
PYCRATE_LOCK = threading.Lock()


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

def _time32(value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
        raise SecuredError(f"Time32 {value!r} is not in [0, 2**32)")
    return value


def _permission_values(perms: Sequence[Permission]) -> list[dict[str, Any]]:
    out = []
    for p in perms:
        if not isinstance(p, Permission) or not 0 <= p.psid <= MAX_PSID:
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
        with PYCRATE_LOCK:
            _TBS_CERT.set_val(tbs_val)
            tbs = _TBS_CERT.to_oer()
        sig = seccrypto.sign(issuer_key, tbs, b"" if issuer is None else issuer.encoded)
        with PYCRATE_LOCK:
            _CERT.set_val({"version": CERTIFICATE_VERSION, "type": "explicit", "issuer": issuer_val,
                           "toBeSigned": tbs_val, "signature": _signature_value(sig)})
            encoded = _CERT.to_oer()
    except SecuredError:
        raise
    except Exception as exc:  # pycrate raises many types on out-of-range values
        raise SecuredError(f"certificate cannot be encoded: {exc}") from exc
    # not through the parse memo: an issuer (simbridge's PKI) would keep there every ticket it
    # ever issued, long after it forgot them (``ScenarioPki.forget``); a receiver parses the bytes itself
    return _certificate_of_bytes(encoded)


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
        with PYCRATE_LOCK:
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


def _certificate_of_bytes(data: bytes) -> Certificate:
    if not 0 < len(data) <= MAX_CERTIFICATE_BYTES:
        raise SecuredError(f"certificate of {len(data)} bytes is empty or over {MAX_CERTIFICATE_BYTES}")
    val = decode_ticket(data) or _decode(_CERT, data, "certificate")
    try:
        return _certificate_of(val, data)
    except SecuredError:
        raise
    except Exception as exc:
        raise SecuredError(f"certificate outside this profile: {type(exc).__name__}: {exc}") from exc


# a fleet host meets every sender's ticket every cycle, in the same order: an LRU smaller than the
# stations it hears never hits (5,000 a host at the 10,000 point), so it is sized above that
_parse_certificate = functools.lru_cache(maxsize=16_384)(_certificate_of_bytes)


__all__ = ["CERTIFICATE_VERSION", "CRACA_ID", "MAX_CERTIFICATE_BYTES", "MAX_PSID", "PYCRATE_LOCK",
           "Certificate", "Permission", "issue_certificate", "parse_certificate"]
