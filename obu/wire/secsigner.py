"""An OBU's signing side of IEEE 1609.2 / TS 103 097 and its credentials (wire; not pure: it holds
a private key and uses ``cryptography`` and pycrate through ``obu.wire.secured``).

``Credentials`` is what simbridge (the scenario PKI, ``simbridge/pki.py``) hands an OBU: its
authorization ticket with the private key, the root and AA certificates (the trust anchors) and
the revocation list as it stands, signed by the root (``obu.wire.crl``; checked like every later
list before it is applied, ``obu.core.crl_check``). ``to_bytes`` / ``from_bytes`` are the form
they travel in to an OBU process (a JSON object of hex strings; see docs/cosim.md, "Credentials").

``FrameSigner`` signs GN frames (``geonet.GnFrame``): a DENM frame once, at generation, with the
full certificate as signer (TS 103 097 clause 7.1.2), psid 37, generationTime and
generationLocation (the originator's position vector); a sender frame with psid
``PSID_SENDER_SUMMARY``, the certificate or its digest, and the HashedId3s of certificates the
sender asks for (inlineP2pcdRequest). The result is a GN frame with a secured packet
(basic header next header 2); its lifetime and hop limit are the unsecured frame's.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from cryptography.hazmat.primitives.asymmetric import ec

from obu.core.security_gate import SecurityGate
from obu.core.verify import TrustStore, VerdictCache, VerifyService
from obu.wire import geonet, seccrypto
from obu.wire.secbackend import CryptoBackend, shared_backend
from obu.wire.seccert import Certificate, parse_certificate
from obu.wire.secprofile import PSID_DEN, PSID_SENDER_SUMMARY, SecuredError
from obu.wire.secured import sign


class FrameSigner:
    """Signs this OBU's frames with its authorization ticket (deterministic ECDSA, RFC 6979)."""

    def __init__(self, certificate: Certificate, key: ec.EllipticCurvePrivateKey) -> None:
        if seccrypto.compressed_point(key) != certificate.verification_key:
            raise SecuredError("the private key does not belong to the certificate")
        self.certificate = certificate
        self._key = key

    @property
    def digest(self) -> bytes:
        return self.certificate.digest

    def _secure(self, frame: geonet.GnFrame, psid: int, generation_time_us: int, with_certificate: bool,
                requests: Sequence[bytes] = ()) -> bytes:
        src = frame.source
        packet = sign(geonet.encode_inner(frame), self._key, self.certificate, psid=psid,
                      generation_time_us=generation_time_us, location_e7=(src.lat_e7deg, src.lon_e7deg),
                      with_certificate=with_certificate, p2pcd_requests=requests)
        secured = geonet.SecuredFrame(packet, frame.lifetime_code, frame.remaining_hop_limit)
        return geonet.encode_frame(secured)

    def message(self, frame: geonet.GnFrame, generation_time_us: int) -> bytes:
        """A DENM frame signed by its originator (full certificate as signer)."""
        return self._secure(frame, PSID_DEN, generation_time_us, True)

    def sender(self, frame: geonet.GnFrame, generation_time_us: int, with_certificate: bool,
               requests: Sequence[bytes] = ()) -> bytes:
        """A broadcast's sender frame signed by the sender."""
        return self._secure(frame, PSID_SENDER_SUMMARY, generation_time_us, with_certificate, requests)


@dataclass(slots=True)
class Credentials:
    """One OBU's ticket and key, the trust anchors and the signed revocation list (public)."""

    ticket: Certificate
    key_scalar: bytes  # the ticket's private key, 32 bytes
    root: Certificate
    aa: Certificate
    crl: bytes = b""  # the root-signed revocation list as it stood at assignment (b"": none yet)
    certificate_period_ms: int = 0  # full certificate in sender frames this often (0: always)

    def signer(self) -> FrameSigner:
        return FrameSigner(self.ticket, seccrypto.private_key_exact(self.key_scalar))

    def verify_service(self, backend: CryptoBackend | None = None, cache: VerdictCache | None = None,
                       **kwargs: int) -> VerifyService:
        trust = TrustStore(self.root, (self.aa,), backend or shared_backend())
        return VerifyService(trust, cache=cache, **kwargs)

    def gate(self, config: Any, cache: VerdictCache | None = None,
             certificate_period_ms: int | None = None) -> SecurityGate:
        """The security gate of an ``ObuCore`` with these credentials (``cache``: a host's shared
        message-verdict cache)."""
        from obu.wire.ivc_denm import denm_wire_of

        timebase = denm_wire_of(config).timebase  # a signed OBU speaks denm (config.secured)
        fresh_us = round(config.freshness_window_s * 1_000_000)
        gate = SecurityGate(self.signer(), self.verify_service(cache=cache, freshness_us=fresh_us), timebase,
                            certificate_period_ms=(self.certificate_period_ms if certificate_period_ms is None
                                                   else certificate_period_ms))
        if self.crl:
            gate.apply_crl(self.crl)  # checked like any list: a refused one is counted, not applied
        return gate

    def to_bytes(self) -> bytes:
        return json.dumps({"ticket": self.ticket.encoded.hex(), "key": self.key_scalar.hex(),
                           "certificate_period_ms": self.certificate_period_ms,
                           "root": self.root.encoded.hex(), "aa": self.aa.encoded.hex(),
                           "crl": self.crl.hex()}, sort_keys=True).encode()

    @staticmethod
    def from_bytes(data: bytes) -> Credentials:
        """The inverse of ``to_bytes``; ValueError (SecuredError) for anything else."""
        try:
            d = json.loads(data)
            if "revoked" in d:  # the earlier form: plain entries nobody signed
                raise SecuredError("credentials with an unsigned revocation list (\"revoked\") are refused")
            period_ms = d.get("certificate_period_ms", 0)
            if type(period_ms) is not int or period_ms < 0:  # what to_bytes writes (1e999 is a float)
                raise SecuredError(f"certificate_period_ms {period_ms!r} is not a whole number of ms >= 0")
            return Credentials(parse_certificate(bytes.fromhex(d["ticket"])), bytes.fromhex(d["key"]),
                               parse_certificate(bytes.fromhex(d["root"])),
                               parse_certificate(bytes.fromhex(d["aa"])), bytes.fromhex(d.get("crl", "")),
                               period_ms)
        except SecuredError:
            raise
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise SecuredError(f"credentials cannot be read: {type(exc).__name__}: {exc}") from exc


__all__ = ["Credentials", "FrameSigner"]
