"""The checks of a signed revocation list before an OBU applies it (pure).

A list (``obu.wire.crl``: a ``SecuredCrl``, an IEEE 1609.2 SignedData of psid 256 holding a
hash-based ``CrlContents``) is applied only when, in this order: it is bytes no larger than
``MAX_CRL_BYTES`` (before any decoding) -> it decodes as a signed packet -> psid ``PSID_CRL`` ->
its signer is the trust store's root (the CRACA: its HashedId8, or the root certificate itself)
-> the root's signature holds -> the contents decode, version 1, crlSeries 0, crlCraca the
root, a full hash-based list, nextCrl strictly after issueDate (1609.2 clause 7.3) -> its
crlSerial is newer than the list held. Then every entry (HashedId10; its low-order 8 bytes are
the certificate's HashedId8) is revoked from the list's issueDate on. A refusal changes nothing.

The same list twice (the serial held, the same signed content) is no refusal: a station handed
the list with its credentials may get it once more on the control channel, and whether it does
depends on the run mode's ordering of assignment and broadcast of the list.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from obu.wire.crl import PSID_CRL, decode_crl_contents
from obu.wire.secprofile import SecuredError, sha256

if TYPE_CHECKING:
    from obu.core.verify import TrustStore

MAX_CRL_BYTES = 1500 - 4  # a secured packet of this profile (obu.wire.secured.MAX_SECURED_BYTES)
CRL_REASONS = ("too_large", "undecodable", "profile", "unknown_signer", "bad_signature", "invalid", "old")
HELD = "held"  # the list held already: nothing to do, not counted


def apply_crl(trust: TrustStore, data: bytes) -> str | None:
    """Check a signed list against ``trust`` and apply it to ``trust.revocations``: None when
    applied, ``HELD`` when it is the list held, else the refusal reason (``CRL_REASONS``)."""
    if not isinstance(data, bytes) or len(data) > MAX_CRL_BYTES:
        return "too_large"
    try:
        p = trust.backend.parse(data)
    except SecuredError:
        return "undecodable"
    if p.psid != PSID_CRL:
        return "profile"
    root = trust.root
    if p.signer_digest != root.digest or (p.certificate is not None and p.certificate != root):
        return "unknown_signer"
    if not trust.backend.verify(root.verification_key, p.signature, p.tbs, root.encoded):
        return "bad_signature"
    try:
        c = decode_crl_contents(p.payload)
    except SecuredError:
        return "invalid"
    if c.series != 0 or c.craca != root.digest or c.delta or c.next_time32_s <= c.issue_time32_s:
        return "invalid"
    rev = trust.revocations
    digest = sha256(p.tbs)
    if c.serial == rev.crl_serial and digest == rev.crl_digest:
        return HELD
    if c.serial <= rev.crl_serial:
        return "old"
    from_us = c.issue_time32_s * 1_000_000
    for id10, _expiry in c.entries:
        rev.revoke(id10[-8:], from_us)
    rev.crl_serial, rev.crl_digest = c.serial, digest
    return None


__all__ = ["CRL_REASONS", "HELD", "MAX_CRL_BYTES", "apply_crl"]
