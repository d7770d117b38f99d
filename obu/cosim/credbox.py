"""Credentials for a host on another machine (shell): sealed to the host's own X25519 key, so that
they may travel on the zenoh control keys, which every client of the router can read.

The HPKE pattern (RFC 9180, base mode, written out with ``cryptography``'s primitives): the
joining host makes an X25519 key pair when it starts (``HostKey``; the private key never leaves
its memory) and sends the public key with its ``Hello``. For each assignment simbridge makes a
fresh ephemeral X25519 key pair, and ``seal``:

    shared = X25519(eph_private, host_public)
    key = HKDF-SHA256(ikm = shared, salt = eph_public || host_public, info = INFO, 32 bytes)
    box = eph_public (32) || nonce (12, random) || AES-256-GCM(key, nonce, credentials, aad)

with the associated data ``aad = "jamfront-cred/v1" 0 run_id 0 station 0 host_id``: a box opens
only for the run, the station and the host it was sealed for, so it cannot be moved to another
assignment. ``HostKey.open`` undoes it in memory (no file) and raises ``CredentialBoxError``, with
a message that says why, for anything that is not such a box.
"""

from __future__ import annotations

import os

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
from cryptography.hazmat.primitives.ciphers.aead import AESGCM
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

INFO = b"jamfront-cred/v1 x25519-hkdf-sha256-aes256gcm"
KEY_BYTES = 32
NONCE_BYTES = 12
TAG_BYTES = 16


class CredentialBoxError(ValueError):
    """A sealed-credentials box that cannot be opened (tampered, cut, or sealed for another run,
    station or host)."""


def associated_data(run_id: str, station: int, host_id: str) -> bytes:
    return b"\0".join((b"jamfront-cred/v1", run_id.encode(), str(int(station)).encode(), host_id.encode()))


def _key(shared: bytes, eph_public: bytes, host_public: bytes) -> bytes:
    return HKDF(algorithm=hashes.SHA256(), length=32, salt=eph_public + host_public, info=INFO).derive(shared)


def _raw(public: X25519PublicKey) -> bytes:
    return public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def seal(credentials: bytes, host_public: bytes, run_id: str, station: int, host_id: str) -> bytes:
    """The box of ``credentials`` for the host whose X25519 public key is ``host_public``."""
    if not isinstance(host_public, bytes) or len(host_public) != KEY_BYTES:
        raise CredentialBoxError(f"a host key is {KEY_BYTES} bytes of X25519, not {len(host_public)}")
    try:
        host_key = X25519PublicKey.from_public_bytes(host_public)
    except ValueError as exc:
        raise CredentialBoxError(f"not an X25519 public key: {exc}") from exc
    eph = X25519PrivateKey.generate()
    eph_public = _raw(eph.public_key())
    key = _key(eph.exchange(host_key), eph_public, host_public)
    nonce = os.urandom(NONCE_BYTES)
    ct = AESGCM(key).encrypt(nonce, credentials, associated_data(run_id, station, host_id))
    return eph_public + nonce + ct


class HostKey:
    """A host's X25519 key pair for the credentials of its assignments (made at start, in memory)."""

    def __init__(self) -> None:
        self._private = X25519PrivateKey.generate()
        self.public = _raw(self._private.public_key())

    def open(self, box: bytes, run_id: str, station: int, host_id: str) -> bytes:
        """The credentials in ``box``; CredentialBoxError if it is not a box sealed to this key for
        this run, station and host, or was changed on the way."""
        if not isinstance(box, bytes) or len(box) < KEY_BYTES + NONCE_BYTES + TAG_BYTES:
            raise CredentialBoxError("sealed credentials too short to be a box")
        eph_public, nonce = box[:KEY_BYTES], box[KEY_BYTES:KEY_BYTES + NONCE_BYTES]
        ct = box[KEY_BYTES + NONCE_BYTES:]
        try:
            shared = self._private.exchange(X25519PublicKey.from_public_bytes(eph_public))
            key = _key(shared, eph_public, self.public)
            return AESGCM(key).decrypt(nonce, ct, associated_data(run_id, station, host_id))
        except (InvalidTag, ValueError) as exc:
            raise CredentialBoxError(
                "sealed credentials do not open with this host's key: changed on the way, or sealed for "
                f"another run, station or host (run {run_id}, station {station}, host {host_id})") from exc


__all__ = ["CredentialBoxError", "HostKey", "associated_data", "seal"]
