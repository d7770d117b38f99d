"""The fuzz ring's security decoders (the table of tests/fuzz/targets.py goes on here): IEEE 1609.2
secured packets and certificates, the revocation list (its COER ``CrlContents`` and the signed list
an OBU applies), the credentials an OBU reads at assignment and the sealed box a joined host opens.
"""

from __future__ import annotations

import functools
from typing import Any

from obu.cosim.credbox import CredentialBoxError
from obu.wire.secprofile import SecuredError
from tests.fuzz.target import Target, _denm_frames

T32_S = 724_464_005  # 2026-12-16 ~ 08:00 UTC in Time32 (seconds since 2004-01-01)


@functools.cache
def _pki() -> tuple[Any, Any, Any]:
    from obu.wire import seccrypto
    from obu.wire.seccert import Permission, issue_certificate
    from obu.wire.seccrypto import PSID_DEN, PSID_SENDER_SUMMARY, den_ssp

    root_key, at_key = seccrypto.private_key(b"\x01" * 32), seccrypto.private_key(b"\x03" * 32)
    root = issue_certificate(seccrypto.compressed_point(root_key), root_key, None, start_s=T32_S,
                             duration_hours=24 * 365, permissions=[], name="root", issue_psids=None)
    at = issue_certificate(seccrypto.compressed_point(at_key), root_key, root, start_s=T32_S,
                           duration_hours=24,
                           permissions=[Permission(PSID_DEN, den_ssp([1, 27])),
                                        Permission(PSID_SENDER_SUMMARY)])
    return root, at, at_key


@functools.cache
def _secured_seeds() -> tuple[bytes, ...]:
    from obu.wire import geonet as gn
    from obu.wire.seccrypto import PSID_DEN, PSID_SENDER_SUMMARY
    from obu.wire.secured import sign

    _, at, key = _pki()
    inner = gn.decode_frame(_denm_frames()[0])
    payload = gn.encode_inner(inner)
    t64 = T32_S * 1_000_000 + 123_456
    return (sign(payload, key, at, psid=PSID_DEN, generation_time_us=t64),
            sign(payload, key, at, psid=PSID_SENDER_SUMMARY, generation_time_us=t64 + 1,
                 location_e7=(487_000_000, 91_800_000), with_certificate=False, p2pcd_requests=[b"abc"]),
            sign(b"", key, at, psid=0, generation_time_us=0, with_certificate=False))


def _secured_decode(data: bytes) -> Any:
    from obu.wire.secured import parse_signed

    return parse_signed(data)


def _secured_check(data: bytes, p: Any) -> None:
    assert p.encoded == data and data[3:3 + len(p.tbs)] == p.tbs
    signer = b"\x80" + p.signer_digest if p.certificate is None else b"\x81\x01\x01" + p.certificate.encoded
    assert data == b"\x03\x81\x00" + p.tbs + signer + b"\x80\x80" + p.signature
    if p.certificate is not None:
        assert p.certificate.digest == p.signer_digest


def _cert_seeds() -> list[bytes]:
    root, at, _ = _pki()
    return [root.encoded, at.encoded]


def _cert_decode(data: bytes) -> Any:
    from obu.wire.seccert import parse_certificate

    return parse_certificate(data)


def _cert_check(data: bytes, c: Any) -> None:
    import hashlib

    from obu.wire.seccrypto import hashed_id8

    assert c.encoded == data and c.digest == hashed_id8(data) and c.tbs in data
    assert c.encoded_sha256 == hashlib.sha256(data).digest()


# ---------------------------------------------------------------------- the revocation list
def _crl_contents() -> list[Any]:
    from obu.wire.crl import CrlContents, hashed_id10

    root, at, _ = _pki()
    entry = (hashed_id10(at.encoded), T32_S + 86_400)
    return [CrlContents(root.digest, T32_S, T32_S + 3_600, 1, (entry,)),
            CrlContents(root.digest, T32_S, T32_S + 60, 7, ()),
            CrlContents(b"\x07" * 8, T32_S, T32_S + 1, 2**32 - 1, (entry, (bytes(10), 0)), 65_535, True)]


def _crl_contents_seeds() -> list[bytes]:
    from obu.wire.crl import encode_crl_contents

    return [encode_crl_contents(c) for c in _crl_contents()]


def _crl_contents_decode(data: bytes) -> Any:
    from obu.wire.crl import decode_crl_contents

    return decode_crl_contents(data)


def _crl_contents_check(data: bytes, c: Any) -> None:
    from obu.wire.crl import encode_crl_contents

    assert encode_crl_contents(c) == data  # COER is canonical: one encoding per value


@functools.cache
def _secured_crl_seeds() -> tuple[bytes, ...]:
    from obu.wire.crl import PSID_CRL
    from obu.wire.secured import sign

    root, _, _ = _pki()
    root_key = _root_key()
    first, second, _ = _crl_contents_seeds()
    t64 = T32_S * 10**6
    return (sign(first, root_key, root, psid=PSID_CRL, generation_time_us=t64, with_certificate=False),
            sign(second, root_key, root, psid=PSID_CRL, generation_time_us=t64))


def _root_key() -> Any:
    from obu.wire import seccrypto

    return seccrypto.private_key(b"\x01" * 32)  # the root key of _pki


@functools.cache
def _trust() -> Any:
    from obu.core.verify import TrustStore
    from obu.wire.secbackend import CryptoBackend

    root, _, _ = _pki()
    return TrustStore(root, (), CryptoBackend())


def _secured_crl_apply(data: bytes) -> Any:
    """What an OBU does with a list off the control channel: ``apply_crl`` never raises; it
    returns None (applied), "held" or a refusal reason."""
    from obu.core.crl_check import apply_crl
    from obu.core.verify import RevocationList

    trust = _trust()
    trust.revocations = RevocationList()
    return apply_crl(trust, data), trust.revocations


def _secured_crl_check(_data: bytes, result: Any) -> None:
    from obu.core.crl_check import CRL_REASONS

    reason, revocations = result
    if reason is None:  # applied: only a list the root signed, which a mutation cannot make anew
        assert _data in _secured_crl_seeds() and revocations.crl_serial >= 1
    else:
        assert reason in CRL_REASONS and not revocations.revoked_from_us and revocations.crl_serial == -1


# ---------------------------------------------------------------------- credentials and the sealed box
def _credentials() -> Any:
    from obu.wire.secsigner import Credentials

    root, at, _ = _pki()
    return Credentials(at, b"\x03" * 32, root, root, _secured_crl_seeds()[0], 1000)


def _credentials_seeds() -> list[bytes]:
    return [_credentials().to_bytes()]


def _credentials_decode(data: bytes) -> Any:
    from obu.wire.secsigner import Credentials

    return Credentials.from_bytes(data)


def _credentials_check(_data: bytes, c: Any) -> None:
    from obu.wire.secsigner import Credentials

    assert Credentials.from_bytes(c.to_bytes()).to_bytes() == c.to_bytes()


_BOX_FOR = ("run-7", 42, "node-b")  # run, station, host the seed box is sealed for


@functools.cache
def _host_key() -> Any:
    from obu.cosim.credbox import HostKey

    return HostKey()


@functools.cache
def _box_seeds() -> tuple[bytes, ...]:
    from obu.cosim.credbox import seal

    return (seal(_credentials_seeds()[0], _host_key().public, *_BOX_FOR),)


def _box_open(data: bytes) -> Any:
    return _host_key().open(data, *_BOX_FOR)


def _box_check(data: bytes, opened: bytes) -> None:
    # AES-GCM: only the box as sealed opens; any changed byte is refused
    assert data in _box_seeds() and opened == _credentials_seeds()[0]


def security_targets() -> list[Target]:
    secured = (SecuredError,)
    return [
        Target("secured_packet", _secured_decode, secured, _secured_seeds, _secured_check),
        Target("certificate", _cert_decode, secured, _cert_seeds, _cert_check),
        Target("crl_contents", _crl_contents_decode, secured, _crl_contents_seeds, _crl_contents_check),
        Target("secured_crl", _secured_crl_apply, (), _secured_crl_seeds, _secured_crl_check),
        Target("credentials", _credentials_decode, secured, _credentials_seeds, _credentials_check,
               (b'"ticket"', b'"key"', b'"root"', b'"aa"', b'"crl"', b'"revoked"', b'"certificate_period_ms"',
                b":", b",", b"{", b"}", b'""', b"null", b"1e999", b"-1", b"\\u0000")),
        Target("credential_box", _box_open, (CredentialBoxError,), _box_seeds, _box_check),
    ]
