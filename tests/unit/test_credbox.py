"""Credentials sealed to a joined host's X25519 key (obu/cosim/credbox.py): they open only with
that host's key, for the run, station and host they were sealed for; a changed byte, another key
or another assignment is refused with a clear error; the station refuses to start without them."""

from __future__ import annotations

import pytest
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
from cryptography.hazmat.primitives.ciphers.aead import AESGCM
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from obu.core.config import ObuConfig
from obu.cosim import protocol as cp
from obu.cosim.credbox import INFO, CredentialBoxError, HostKey, associated_data, seal
from obu.cosim.station import HostOptions, _gate
from obu.wire.timebase import TimeBase
from simbridge.pki import TEST_SALT, build_pki

SECRET = b'{"key": "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"}'


def test_a_box_opens_with_the_hosts_key_for_its_assignment_only():
    host = HostKey()
    box = seal(SECRET, host.public, "run1", 7, "node2")
    assert SECRET not in box and len(box) == 32 + 12 + len(SECRET) + 16
    assert host.open(box, "run1", 7, "node2") == SECRET
    assert seal(SECRET, host.public, "run1", 7, "node2") != box  # a fresh ephemeral key and nonce
    for run, station, node in (("run2", 7, "node2"), ("run1", 8, "node2"), ("run1", 7, "node3")):
        with pytest.raises(CredentialBoxError, match="do not open"):
            host.open(box, run, station, node)
    with pytest.raises(CredentialBoxError, match="do not open"):
        HostKey().open(box, "run1", 7, "node2")  # any other client: its own key does not open it


def test_every_changed_byte_is_refused_with_a_clear_error():
    host = HostKey()
    box = seal(SECRET, host.public, "r", 1, "n")
    for i in range(len(box)):
        bad = box[:i] + bytes([box[i] ^ 0x01]) + box[i + 1:]
        with pytest.raises(CredentialBoxError, match="changed on the way"):
            host.open(bad, "r", 1, "n")
    for cut in (b"", box[:59], box[:-1]):
        with pytest.raises(CredentialBoxError):
            host.open(cut, "r", 1, "n")
    for key in (b"", b"\x01" * 31, "not bytes"):
        with pytest.raises(CredentialBoxError):
            seal(SECRET, key, "r", 1, "n")  # type: ignore[arg-type]


def test_the_box_is_the_hpke_pattern_written_out():
    """Opened here with the primitives by hand, from the formula of the module docstring."""
    node = X25519PrivateKey.generate()
    from cryptography.hazmat.primitives import serialization

    raw = serialization.Encoding.Raw, serialization.PublicFormat.Raw
    node_pub = node.public_key().public_bytes(*raw)
    box = seal(SECRET, node_pub, "run1", 7, "node2")
    eph, nonce, ct = box[:32], box[32:44], box[44:]
    shared = node.exchange(X25519PublicKey.from_public_bytes(eph))
    key = HKDF(algorithm=hashes.SHA256(), length=32, salt=eph + node_pub, info=INFO).derive(shared)
    assert associated_data("run1", 7, "node2") == b"jamfront-cred/v1\x00run1\x007\x00node2"
    assert AESGCM(key).decrypt(nonce, ct, b"jamfront-cred/v1\x00run1\x007\x00node2") == SECRET


def _assign(box: bytes = b"", path: str = "") -> cp.Assign:
    return cp.Assign(4, "virtual", "c", 0, "", 0, "/tmp/x.jsonl", {}, 0, 0.0, path, box)


def test_a_joined_station_opens_its_credentials_in_memory_and_refuses_a_tampered_box():
    cfg = ObuConfig()
    pki = build_pki(3, TEST_SALT, [], TimeBase.from_utc(cfg.start_utc).start_its_ms // 1000)
    data = pki.credentials(4).to_bytes()
    key = HostKey()
    opts = HostOptions("tcp/127.0.0.1:7447", "run9", "j1", box_key=key)
    box = seal(data, key.public, "run9", 4, "j1")
    assert _gate(_assign(box), cfg, opts).signer.digest == pki.tickets_of(4)[0].certificate.digest
    bad = box[:-1] + bytes([box[-1] ^ 0x80])
    with pytest.raises(CredentialBoxError, match="changed on the way"):
        _gate(_assign(bad), cfg, opts)
    with pytest.raises(ValueError, match="no key"):
        _gate(_assign(box), cfg, HostOptions("tcp/127.0.0.1:7447", "run9", "j1"))
    with pytest.raises(ValueError, match="no credentials"):
        _gate(_assign(), cfg, opts)
    # the Assign with a box goes through the control protocol's codec unchanged
    assert cp.decode(_assign(box).encode()) == _assign(box)
    assert cp.decode(cp.Hello("j1", 5, 10, key.public).encode()).box_key == key.public
