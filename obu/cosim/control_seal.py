"""The control channel's seal: every co-simulation control message authenticated end to end (pure).

Any client of the run's zenoh router may publish on ``cosim/<run>/**`` (TLS, with
``allow_remote``, only protects each link, and a router of the mesh relays in the clear). So
every control message carries a MAC made with the key of its host: ``member_key(run key, "host",
host id)``, derived from the run's control key (32 random bytes that simbridge keeps;
obu/io/control_key.py). simbridge derives every host's key; a node that joins holds only its own
(``obu tls --name NODE`` writes it), so it can speak for no other host, and a mesh router holds
its own ``router`` key, which proves its presence and nothing else:

    sealed = nonce (8) | seq (8, big-endian) | body (the protocol's msgpack) | tag (16)
    tag    = HMAC-SHA256(host key, CONTEXT | direction | 0 | run | 0 | host | 0 | nonce | seq | body)[:16]

``direction`` is ``up`` (host -> simbridge) or ``down``; ``host`` is the host id of the key
(``cosim/<run>/up/<host>``, ``.../down/<host>``), so a message cannot be moved to another host's
key or another run. ``nonce`` is the host process's own random number: sent in its ``Hello``
and in every later message, and it is the nonce of every ``down`` message to it, so what was
sent to an earlier process of the same host id does not open for a new one. ``seq`` rises by
one per message and direction: a receiver takes only a ``seq`` above the last it took
(zenoh keeps each publisher's order), so a recorded message cannot be played again.
A message that fails any of this is a ``SealError`` (a ``ProtocolError``), counted and dropped.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
from dataclasses import dataclass, field

from obu.wire.keyspace import ProtocolError

CONTEXT = b"jamfront-control/v1\0"
KEY_BYTES = 32
NONCE_BYTES = 8
SEQ_BYTES = 8
TAG_BYTES = 16
HEADER_BYTES = NONCE_BYTES + SEQ_BYTES
MAX_HOST_KEYS = 65536  # derived host keys simbridge keeps


class SealError(ProtocolError):
    """A control message without a valid seal: forged, altered, for another host or run, replayed."""


class SupersededError(SealError):
    """A right seal for another process of this host id after this one was the host: a later
    process said Hello (simbridge seals to the last Hello's nonce), so this one is not the host."""


@functools.lru_cache(maxsize=4096)
def _context(direction: str, run: str, host: str) -> bytes:
    return b"".join((CONTEXT, direction.encode(), b"\0", run.encode(), b"\0", host.encode(), b"\0"))


def tag_of(key: bytes, direction: str, run: str, host: str, header: bytes, body: bytes) -> bytes:
    """The truncated HMAC of one message (the layout of the module docstring)."""
    data = b"".join((_context(direction, run, host), header, body))
    return hmac.digest(key, data, hashlib.sha256)[:TAG_BYTES]


def seal(key: bytes, direction: str, run: str, host: str, nonce: bytes, seq: int, body: bytes) -> bytes:
    header = nonce + seq.to_bytes(SEQ_BYTES, "big")
    return header + body + tag_of(key, direction, run, host, header, body)


def unseal(key: bytes, direction: str, run: str, host: str, data: bytes) -> tuple[bytes, int, bytes]:
    """``(nonce, seq, body)`` of a sealed message whose tag is right; SealError otherwise."""
    if len(data) < HEADER_BYTES + TAG_BYTES:
        raise SealError(f"a control message of {len(data)} bytes is shorter than its seal")
    header, body, tag = data[:HEADER_BYTES], data[HEADER_BYTES:-TAG_BYTES], data[-TAG_BYTES:]
    if not hmac.compare_digest(tag, tag_of(key, direction, run, host, header, body)):
        raise SealError(f"a {direction} control message for host {host!r} without a valid seal "
                        "(forged, altered, or made with another control key)")
    return header[:NONCE_BYTES], int.from_bytes(header[NONCE_BYTES:], "big"), body


CHALLENGE_BYTES = 16
MEMBER_ROLES = ("host", "router")


def member_name_ok(name: str) -> bool:
    """A member's name is one word that can be a key chunk: no space, none of ``/ * $ ? #`` (a key
    file holds it between spaces, ``obu/io/control_key.py``)."""
    return isinstance(name, str) and bool(name) and not any(c.isspace() or c in "/*$?#" for c in name)


def member_key(key: bytes, role: str, name: str) -> bytes:
    """The key of one member of the run (a host or a mesh router, by its id), derived from the run's
    control key: HMAC-SHA256(key, ``jamfront-<role>-key/v1`` | 0 | name). The member's key opens
    nothing of another member's, and the run's key cannot be found from it."""
    if role not in MEMBER_ROLES:
        raise ValueError(f"a member is a {' or a '.join(MEMBER_ROLES)}, not {role!r}")
    if not isinstance(name, str) or not name:
        raise ValueError("a member has a name")
    return hmac.digest(check_key(key), f"jamfront-{role}-key/v1\0{name}".encode(), hashlib.sha256)


def proof(key: bytes, what: str, challenge: bytes, *parts: bytes) -> bytes:
    """The answer to a challenge that only a holder of the key can give: a mesh router's to
    simbridge's probe (``what`` = router, parts: its name), simbridge's run info to a joining
    node (info, parts: the info). HMAC-SHA256 over ``jamfront-<what>/v1``, then the challenge and
    each part with its length before it (4 bytes, big-endian: no two inputs share a text),
    truncated like a seal's tag. ValueError for a challenge that is not CHALLENGE_BYTES long (an
    answerer proves only a challenge of the asker's size, never text an attacker chose)."""
    if len(challenge) != CHALLENGE_BYTES:
        raise ValueError(f"a challenge is {CHALLENGE_BYTES} bytes")
    fields = (challenge, *parts)
    data = b"".join((f"jamfront-{what}/v1".encode(), *(len(x).to_bytes(4, "big") + x for x in fields)))
    return hmac.digest(check_key(key), data, hashlib.sha256)[:TAG_BYTES]


def check_key(key: bytes) -> bytes:
    if not isinstance(key, bytes) or len(key) != KEY_BYTES:
        raise ValueError(f"a control key is {KEY_BYTES} bytes")
    return key


class HostSeal:
    """A host's end: seals what it sends up, opens what simbridge sends down to it."""

    def __init__(self, key: bytes, run: str, host: str, nonce: bytes) -> None:
        self.key = check_key(key)
        if len(nonce) != NONCE_BYTES:
            raise ValueError(f"a host nonce is {NONCE_BYTES} bytes")
        self.run, self.host, self.nonce = run, host, nonce
        self._up_seq = 0
        self._down_seq = -1  # the last taken

    def up(self, body: bytes) -> bytes:
        self._up_seq += 1
        return seal(self.key, "up", self.run, self.host, self.nonce, self._up_seq, body)

    def down(self, data: bytes) -> bytes:
        nonce, seq, body = unseal(self.key, "down", self.run, self.host, data)
        if nonce != self.nonce:
            # once this process took a message of its own (a later one cannot have yet), a right
            # seal to another nonce says a later process said Hello (zeros: sent before any Hello)
            if self._down_seq >= 0 and nonce != bytes(NONCE_BYTES):
                raise SupersededError(f"a later process of host {self.host!r} said Hello: "
                                      "this one is not the host")
            raise SealError(f"a down control message for another process of host {self.host!r}")
        if seq <= self._down_seq:
            raise SealError(f"a down control message played again (seq {seq}, last {self._down_seq})")
        self._down_seq = seq
        return body


@dataclass(slots=True)
class _Peer:
    nonce: bytes = b""
    up_seq: int = -1
    down_seq: int = 0
    nonces: set[bytes] = field(default_factory=set)  # every process of this host id seen in the run


class BridgeSeal:
    """simbridge's end: opens what each host sends up, seals what it sends down to a host, each with
    that host's key (``member_key`` of the run's key ``key``)."""

    def __init__(self, key: bytes, run: str) -> None:
        self.key = check_key(key)
        self.run = run
        self._peers: dict[str, _Peer] = {}
        self._keys: dict[str, bytes] = {}

    def host_key(self, host: str) -> bytes:
        key = self._keys.get(host)
        if key is None:
            if len(self._keys) >= MAX_HOST_KEYS:  # (host ids come from outside: keep a bound)
                self._keys.clear()
            key = self._keys[host] = member_key(self.key, "host", host)
        return key

    def open(self, host: str, data: bytes) -> tuple[bytes, int, bytes]:
        """``(nonce, seq, body)`` of a host's message whose tag is right (``take`` it once decoded)."""
        return unseal(self.host_key(host), "up", self.run, host, data)

    def take(self, host: str, nonce: bytes, seq: int, *, hello: bool) -> None:
        """Accept an opened message, or SealError. Only a Hello (``hello``) may come from a new
        process of a host id (a nonce not seen before in this run); the rest must be newer than
        the last message taken from that process."""
        peer = self._peers.setdefault(host, _Peer())
        if nonce != peer.nonce:
            if not hello or nonce in peer.nonces:
                raise SealError(f"an up control message of host {host!r} from a process that did not say "
                                "Hello (or a Hello played again)")
            peer.nonce, peer.up_seq = nonce, -1
            peer.nonces.add(nonce)
        if seq <= peer.up_seq:
            raise SealError(f"an up control message of host {host!r} played again "
                            f"(seq {seq}, last {peer.up_seq})")
        peer.up_seq = seq

    def down(self, host: str, body: bytes) -> bytes:
        """``body`` sealed to the last process of ``host`` that said Hello (a host that never did
        gets a nonce of zeros, which no host has: it cannot open it)."""
        peer = self._peers.setdefault(host, _Peer())
        peer.down_seq += 1
        return seal(self.host_key(host), "down", self.run, host, peer.nonce or bytes(NONCE_BYTES),
                    peer.down_seq, body)


__all__ = ["CHALLENGE_BYTES", "KEY_BYTES", "MEMBER_ROLES", "NONCE_BYTES", "BridgeSeal", "HostSeal",
           "SealError", "SupersededError", "member_key", "member_name_ok", "proof", "seal", "tag_of",
           "unseal"]
