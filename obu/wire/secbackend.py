"""The secured-packet backend the pure verify service is given (``obu.core.verify.Backend``)."""

from __future__ import annotations

import dataclasses

from cryptography.hazmat.primitives.asymmetric import ec

from obu.core.agecache import AgeCache
from obu.core.verify import DEFAULT_RETAIN_US
from obu.wire import seccrypto
from obu.wire.seccert import Certificate
from obu.wire.secprofile import SecuredError
from obu.wire.secured import SignedPacket, parse_signed


class CryptoBackend:
    """What the pure verify service (``obu.core.verify``) is given: this module's parser and the
    ECDSA check, so that the core loads neither pycrate nor the cryptography library."""

    def __init__(self, max_keys: int = 65_536, max_cached: int = 16_384,
                 retain_us: int = DEFAULT_RETAIN_US) -> None:
        # what depends on the bytes alone is computed once per process (the cores of a host share
        # this backend): decompressed keys by their point, parsed packets by their bytes, ECDSA
        # verdicts by all their inputs, certificates by their encoding; each kept while in use on
        # the receivers' clock (``advance``: the verify service passes its time; obu/core/agecache.py
        # says why)
        self._keys: AgeCache[bytes, ec.EllipticCurvePublicKey] = AgeCache(retain_us, max_keys)
        self._parsed: AgeCache[bytes, SignedPacket] = AgeCache(retain_us, max_cached)
        self._certs: AgeCache[bytes, Certificate] = AgeCache(retain_us, max_cached)  # by their encoding
        self._verdicts: AgeCache[tuple[bytes, bytes, bytes, bytes], bool] = AgeCache(retain_us, max_cached)
        self._now_us = 0
        self.ecdsa_verifications = 0

    def advance(self, now_us: int) -> None:
        """The receivers' clock (Time64 us) for the caches' ages."""
        self._now_us = now_us

    def parse(self, data: bytes, keep: bool = True) -> SignedPacket:
        """``parse_signed`` of ``data``, kept by its bytes unless ``keep`` is false (bytes that will
        not come again: a sender frame; its certificate object is the one parsed first from the
        same bytes all the same, ``obu.wire.seccert.parse_certificate``)."""
        if not keep:
            return parse_signed(data)
        p = self._parsed.get(data, self._now_us)
        if p is None:
            p = parse_signed(data)  # SecuredError for junk: not kept
            p = self._intern(p)
            self._parsed.put(bytes(data), p, self._now_us)
        return p

    def _intern(self, p: SignedPacket) -> SignedPacket:
        """The packet with the certificate object parsed first from the same bytes: a sender signs
        every broadcast with its certificate, and each core's trust store then finds its learned
        ticket to be the very object (``TrustStore.accept``: ``known is cert``)."""
        cert = p.certificate
        if cert is None:
            return p
        known = self._certs.get(cert.encoded, self._now_us)
        if known is None:
            self._certs.put(cert.encoded, cert, self._now_us)
            return p
        return dataclasses.replace(p, certificate=known) if known is not cert and known == cert else p

    def verify(self, point: bytes, signature: bytes, tbs: bytes, signer_encoded: bytes,
               keep: bool = True) -> bool:
        """Whether ``signature`` over ``tbs`` is valid for the key ``point`` (a bad point: False);
        the verdict is kept by its inputs unless ``keep`` is false."""
        if not keep:
            return self._verify(point, signature, tbs, signer_encoded)
        k = (point, signature, tbs, signer_encoded)
        ok = self._verdicts.get(k, self._now_us)
        if ok is None:
            ok = self._verify(point, signature, tbs, signer_encoded)
            self._verdicts.put(k, ok, self._now_us)
        return ok

    def _verify(self, point: bytes, signature: bytes, tbs: bytes, signer_encoded: bytes) -> bool:
        self.ecdsa_verifications += 1
        key = self._keys.get(point, self._now_us)
        if key is None:
            try:
                key = seccrypto.public_key(point)
            except SecuredError:
                return False
            self._keys.put(point, key, self._now_us)
        return seccrypto.verify(key, signature, tbs, signer_encoded)


_BACKEND: CryptoBackend | None = None


def shared_backend() -> CryptoBackend:
    """One backend per process: its caches (decompressed keys, parsed packets, ECDSA verdicts by
    their inputs) serve every core of a host."""
    global _BACKEND
    if _BACKEND is None:
        _BACKEND = CryptoBackend()
    return _BACKEND


__all__ = ["CryptoBackend", "shared_backend"]
