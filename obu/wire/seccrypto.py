"""The cryptography of IEEE 1609.2 / ETSI TS 103 097 secured packets, without any ASN.1 (pure).

ECDSA over NIST P-256 with SHA-256 (``cryptography``), deterministic signatures (RFC 6979:
``ec.ECDSA(..., deterministic_signing=True)``, cryptography >= 43), so that the same key and
the same bytes always give the same signature and a run's captures repeat byte for byte.

IEEE 1609.2 clause 5.3.1 (as Vanetza and FlexStack compute it): what is signed is
``Hash(Hash(tbs) || Hash(signer))``, ``tbs`` the COER encoding of the ToBeSignedData (or of a
certificate's ToBeSignedCertificate) and ``signer`` the COER encoding of the signer's
certificate, the empty string for a self-signed certificate. ECDSA hashes its input once more,
so the message passed to ECDSA is ``Hash(tbs) || Hash(signer)``. A certificate's HashedId8 is
the last 8 bytes of the SHA-256 of its COER encoding, its HashedId3 the last 3.

The profile's constants, hashes and SSPs are in ``obu.wire.secprofile`` (no cryptography
library: the pure core imports it); ``obu.wire.secured`` does the ASN.1.
"""

from __future__ import annotations

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.utils import decode_dss_signature, encode_dss_signature
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

from obu.wire.secprofile import (  # noqa: F401  (re-exported: one place for the profile)
    DEN_SSP_CAUSES,
    PSID_DEN,
    PSID_SENDER_SUMMARY,
    SecuredError,
    den_ssp,
    den_ssp_permits,
    hashed_id3,
    hashed_id8,
    sha256,
)

CURVE = ec.SECP256R1()
# the order n of the P-256 group (FIPS 186-4 D.1.2.3)
P256_ORDER = 0xFFFFFFFF00000000FFFFFFFFFFFFFFFFBCE6FAADA7179E84F3B9CAC2FC632551
_ECDSA = ec.ECDSA(hashes.SHA256(), deterministic_signing=True)
_ECDSA_VERIFY = ec.ECDSA(hashes.SHA256())
SIGNATURE_BYTES = 64  # r || s, 32 bytes each
POINT_BYTES = 33  # SEC 1 compressed point: 0x02 / 0x03 then x


def _ecdsa_input(tbs: bytes, signer_encoded: bytes) -> bytes:
    return sha256(tbs) + sha256(signer_encoded)


def private_key(scalar: bytes) -> ec.EllipticCurvePrivateKey:
    """A P-256 key from 32 bytes, mapped into [1, n - 1] (an HKDF output is one)."""
    if not isinstance(scalar, bytes) or len(scalar) != 32:
        raise SecuredError("a private key is made from exactly 32 bytes")
    return ec.derive_private_key(int.from_bytes(scalar, "big") % (P256_ORDER - 1) + 1, CURVE)


def private_key_exact(value: bytes) -> ec.EllipticCurvePrivateKey:
    """The P-256 key whose private value is these 32 big-endian bytes (as ``Ticket.private_bytes``)."""
    if not isinstance(value, bytes) or len(value) != 32:
        raise SecuredError("a private value is exactly 32 bytes")
    d = int.from_bytes(value, "big")
    if not 0 < d < P256_ORDER:
        raise SecuredError("a private value must lie in [1, n - 1]")
    return ec.derive_private_key(d, CURVE)


def compressed_point(key: ec.EllipticCurvePublicKey | ec.EllipticCurvePrivateKey) -> bytes:
    """The SEC 1 compressed form of a public key (33 bytes)."""
    if isinstance(key, ec.EllipticCurvePrivateKey):
        key = key.public_key()
    return key.public_bytes(Encoding.X962, PublicFormat.CompressedPoint)


def public_key(point: bytes) -> ec.EllipticCurvePublicKey:
    """A public key from its compressed point; SecuredError when it is not on the curve."""
    try:
        return ec.EllipticCurvePublicKey.from_encoded_point(CURVE, point)
    except (ValueError, TypeError) as exc:
        raise SecuredError(f"verification key is not a P-256 point: {exc}") from exc


def sign(key: ec.EllipticCurvePrivateKey, tbs: bytes, signer_encoded: bytes) -> bytes:
    """r || s (64 bytes) over ``tbs`` by the holder of ``signer_encoded`` (b"" when self-signed)."""
    return sign_prehashed(key, tbs, sha256(signer_encoded))


def sign_prehashed(key: ec.EllipticCurvePrivateKey, tbs: bytes, signer_hash: bytes) -> bytes:
    """``sign`` with the signer's hash given (``sha256(signer_encoded)``: a signer signs with one
    certificate)."""
    r, s = decode_dss_signature(key.sign(sha256(tbs) + signer_hash, _ECDSA))
    return r.to_bytes(32, "big") + s.to_bytes(32, "big")


def verify(key: ec.EllipticCurvePublicKey, signature: bytes, tbs: bytes, signer_encoded: bytes) -> bool:
    """Whether ``signature`` (r || s) is valid for ``tbs`` signed with the signer's certificate."""
    if len(signature) != SIGNATURE_BYTES:
        return False
    r = int.from_bytes(signature[:32], "big")
    s = int.from_bytes(signature[32:], "big")
    if not (0 < r < P256_ORDER and 0 < s < P256_ORDER):
        return False
    try:
        key.verify(encode_dss_signature(r, s), _ecdsa_input(tbs, signer_encoded), _ECDSA_VERIFY)
    except InvalidSignature:
        return False
    return True
