"""The revocation list on the wire: IEEE 1609.2 ``CrlContents`` (module ``Ieee1609Dot2CrlBaseTypes``,
1609.2-2022 / v3.2), hash-based form, in COER (pure: the standard library only).

pycrate 0.8 ships ``Ieee1609Dot2`` but not the CRL modules, so this module writes and reads the
subset this project issues by hand; ``tests/unit/test_crl.py`` checks the bytes against
asn1tools' OER codec of the same ASN.1 (an independent implementation)::

    CrlContents ::= SEQUENCE { version Uint8 (1), crlSeries Uint16, crlCraca HashedId8,
        issueDate Time32, nextCrl Time32, priorityInfo CrlPriorityInfo,
        typeSpecific TypeSpecificCrlContents }
    CrlPriorityInfo ::= SEQUENCE { priority Uint8 OPTIONAL, ... }
    TypeSpecificCrlContents ::= CHOICE { fullHashCrl ToBeSignedHashIdCrl,
        deltaHashCrl ToBeSignedHashIdCrl, fullLinkedCrl ..., deltaLinkedCrl ..., ... }
    ToBeSignedHashIdCrl ::= SEQUENCE { crlSerial Uint32, entries SEQUENCE OF
        HashBasedRevocationInfo, ... }
    HashBasedRevocationInfo ::= SEQUENCE { id HashedId10, expiry Time32, ... }

The signed list (``SecuredCrl``) is an Ieee1609Dot2Data SignedData with psid ``PSID_CRL`` (256,
``CrlPsid``) whose unsecuredData holds these bytes, signed by the scenario's root CA (the CRACA;
signer its HashedId8). One deviation from 1609.2 clause 7.4: the header carries a generationTime
(the issue date), since this project's signed-packet profile always has one.
"""

from __future__ import annotations

from dataclasses import dataclass

from obu.wire.secprofile import SecuredError, sha256

PSID_CRL = 256  # CrlPsid (IEEE 1609.2 Ieee1609Dot2Crl)
CRL_VERSION = 1
MAX_CRL_ENTRIES = 4096
_HEAD_BYTES = 1 + 2 + 8 + 4 + 4  # version, crlSeries, crlCraca, issueDate, nextCrl
_FULL, _DELTA = 0x80, 0x81  # the CHOICE tags of fullHashCrl and deltaHashCrl (context 0 and 1)
_ENTRY_BYTES = 1 + 10 + 4  # preamble (extension bit), HashedId10, Time32


def hashed_id10(encoded_certificate: bytes) -> bytes:
    """HashedId10 of a certificate: the low-order 10 bytes of the SHA-256 of its COER encoding
    (its last 8 bytes are the certificate's HashedId8)."""
    return sha256(encoded_certificate)[-10:]


@dataclass(frozen=True, slots=True)
class CrlContents:
    """One hash-based CRL: ``entries`` are (HashedId10 of a revoked certificate, its expiry Time32)."""

    craca: bytes  # HashedId8 of the CRACA's certificate (here: the root)
    issue_time32_s: int
    next_time32_s: int
    serial: int
    entries: tuple[tuple[bytes, int], ...] = ()
    series: int = 0
    delta: bool = False  # deltaHashCrl (only what changed since the previous serial)


def _uint(v: int, n: int, what: str) -> bytes:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 256 ** n:
        raise SecuredError(f"{what} {v!r} is not a Uint{8 * n}")
    return v.to_bytes(n, "big")


def _quantity(n: int) -> bytes:
    """A SEQUENCE OF's quantity: a length octet, then the count in the fewest octets (OER 8.6)."""
    body = n.to_bytes(max(1, (n.bit_length() + 7) // 8), "big")
    return bytes([len(body)]) + body


def encode_crl_contents(c: CrlContents) -> bytes:
    """The canonical COER of ``c``; SecuredError for values it cannot carry."""
    if not isinstance(c.craca, bytes) or len(c.craca) != 8:
        raise SecuredError("crlCraca is not a HashedId8")
    if len(c.entries) > MAX_CRL_ENTRIES:
        raise SecuredError(f"{len(c.entries)} entries, at most {MAX_CRL_ENTRIES}")
    out = [bytes([CRL_VERSION]), _uint(c.series, 2, "crlSeries"), c.craca,
           _uint(c.issue_time32_s, 4, "issueDate"), _uint(c.next_time32_s, 4, "nextCrl"),
           b"\x00",  # priorityInfo: no extension, no priority
           bytes([_DELTA if c.delta else _FULL]), b"\x00", _uint(c.serial, 4, "crlSerial"),
           _quantity(len(c.entries))]
    for digest, expiry in c.entries:
        if not isinstance(digest, bytes) or len(digest) != 10:
            raise SecuredError("a revocation entry's id is not a HashedId10")
        out += [b"\x00", digest, _uint(expiry, 4, "expiry")]
    return b"".join(out)


def _read_quantity(data: bytes, i: int) -> tuple[int, int]:
    if i >= len(data) or not 1 <= data[i] <= 2:
        raise SecuredError("entries: a quantity of 1 or 2 octets expected")
    n_len = data[i]
    body = data[i + 1:i + 1 + n_len]
    if len(body) != n_len or (n_len > 1 and body[0] == 0):
        raise SecuredError("entries: the quantity is cut or not minimal")
    return int.from_bytes(body, "big"), i + 1 + n_len


def decode_crl_contents(data: bytes) -> CrlContents:
    """A CrlContents of this profile from its canonical COER (strict: no extensions, no priority,
    hash-based only, nothing after it); raises only SecuredError."""
    if not isinstance(data, bytes) or len(data) < _HEAD_BYTES + 8:
        raise SecuredError("a CrlContents is at least 27 bytes")
    if data[0] != CRL_VERSION:
        raise SecuredError(f"CRL version {data[0]}, expected {CRL_VERSION}")
    series = int.from_bytes(data[1:3], "big")
    craca = data[3:11]
    issue, nxt = int.from_bytes(data[11:15], "big"), int.from_bytes(data[15:19], "big")
    if data[19] != 0x00:
        raise SecuredError("priorityInfo with a priority or an extension is outside this profile")
    if data[20] not in (_FULL, _DELTA) or data[21] != 0x00:
        raise SecuredError("typeSpecific is not a hash-based CRL without extensions")
    serial = int.from_bytes(data[22:26], "big")
    n, i = _read_quantity(data, 26)
    if n > MAX_CRL_ENTRIES or len(data) != i + n * _ENTRY_BYTES:
        raise SecuredError(f"{n} entries do not fill the {len(data) - i} bytes left")
    entries = []
    for k in range(n):
        e = data[i + k * _ENTRY_BYTES:i + (k + 1) * _ENTRY_BYTES]
        if e[0] != 0x00:
            raise SecuredError("a revocation entry with extensions is outside this profile")
        entries.append((e[1:11], int.from_bytes(e[11:15], "big")))
    return CrlContents(craca, issue, nxt, serial, tuple(entries), series, data[20] == _DELTA)


__all__ = ["CRL_VERSION", "PSID_CRL", "CrlContents", "decode_crl_contents", "encode_crl_contents",
           "hashed_id10"]
