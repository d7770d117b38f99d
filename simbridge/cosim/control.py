"""The bridge's control channel over zenoh (shell): router session, up subscriber, down publishers.

simbridge opens a zenoh session in router mode listening on one loopback port (there is no zenohd
to install); every OBU host is a client of it. The hosts' messages come in on one up subscriber
(``ks.up_selector(run_id)``), pulled from a FIFO channel in the bridge's thread: no Python callback
in a zenoh thread, no GIL hand-off per ack. Each host has its down publisher. Every message is
sealed with its host's key, derived from the run's control key (obu/cosim/control_seal.py); one
without a valid seal is
dropped and counted (``control_refused``), as is one that does not decode (``bad_messages``).
"""

from __future__ import annotations

import contextlib
import hmac
import json
import logging
import secrets
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from obu.cosim import mesh
from obu.cosim import protocol as cp
from obu.cosim.control_seal import CHALLENGE_BYTES, KEY_BYTES, BridgeSeal, SealError, member_key, proof
from obu.io import control_key
from obu.io.logpace import worth_logging
from obu.io.radio import Router
from obu.wire import keyspace as ks

log = logging.getLogger(__name__)

PROBE_EVERY_S = 1.0    # every router of the mesh is asked this often whether it is there
PROBE_TIMEOUT_S = 1.0  # ... and lost when it does not answer within this
WAKE_HOST = "_wake"  # host id of the waker's samples on the up key space (hosts are h1, h2, ...)


def run_control_key(settings: Any, out: Path) -> bytes:
    """The run's control key, from ``settings.control_key_path(out)`` (made there if absent);
    ConfigError for a file that holds none or cannot be made."""
    from obu.core.config import ConfigError

    path = settings.control_key_path(out)
    try:
        return control_key.ensure_key(path)
    except control_key.ControlKeyError as exc:
        raise ConfigError(f"[cosim] control_key_file: {exc}") from exc


class Waker:
    """Ends a blocked ``recv`` on the up channel after its deadline by putting a sample on the
    bridge's own up key space (a local put reaches the local subscriber). A tick thread checks the
    deadline every ``tick_s``; between waits it costs one wake-up per tick, never one per ack."""

    def __init__(self, session: zenoh.Session, key: str, tick_s: float = 0.005) -> None:
        self._session = session
        self.key = key
        self._tick_s = tick_s
        self._deadline: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="cosim-waker", daemon=True)
        self._thread.start()

    def arm(self, deadline: float) -> None:
        self._deadline = deadline

    def disarm(self) -> None:
        self._deadline = None

    def is_wake(self, sample: zenoh.Sample) -> bool:
        return str(sample.key_expr) == self.key

    def _loop(self) -> None:
        while not self._stop.wait(self._tick_s):
            deadline = self._deadline
            if deadline is not None and time.monotonic() >= deadline:
                self._deadline = None
                with contextlib.suppress(Exception):
                    self._session.put(self.key, b"")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


class ControlChannel:
    """The router, the up subscriber and one down publisher per host of run ``run_id``."""

    def __init__(self, run_id: str, router_port: int = 0, *, listen: tuple[str, ...] = (),
                 connect: tuple[str, ...] = (), tls: Any = None, allow_remote: bool = False,
                 info: dict[str, Any] | None = None, key: bytes = b"") -> None:
        self.run_id = run_id
        self.key = key or secrets.token_bytes(KEY_BYTES)  # (the hosts get it from HostPool)
        self._seal = BridgeSeal(self.key, run_id)
        self.refused = 0  # messages without a valid seal
        if listen or tls is not None:  # the local endpoint first: it is where our own hosts connect
            from obu.io.radio import LOOPBACK_HOST, free_loopback_port

            proto = "tls" if tls is not None else "tcp"
            local = f"{proto}/{LOOPBACK_HOST}:{router_port or free_loopback_port()}"
            listen = (local, *listen)
        self.router = Router(router_port, listen=listen, connect=connect, tls=tls, allow_remote=allow_remote)
        self.session = self.router.session
        self.bad_messages = 0
        self._pubs: dict[str, Any] = {}
        self._up = self.session.declare_subscriber(ks.up_selector(run_id),
                                                   zenoh.handlers.FifoChannel(1 << 16))
        self._waker = Waker(self.session, ks.up_key(run_id, WAKE_HOST))
        # A client session filters its writes by the subscribers it knows of, and learns of a new
        # one only when the router pushes the declaration to it, which may come after our next
        # step's CAN frames. With this router-side subscriber on every ivc key, a client's packet
        # always goes to the router, which routes by its own tables: those already hold a
        # receiver's subscription, since the receiver declared it before its ack/Ready on the
        # same link. A ring of one keeps the cost off Python.
        self._sink = self.session.declare_subscriber(f"{ks.IVC_PREFIX}/**", zenoh.handlers.RingChannel(1))
        # who is there (obu/cosim/mesh.py): our token, the hosts' and the mesh routers' tokens
        # (pulled in the bridge's thread), and the run's info for nodes that join
        live = self.session.liveliness()
        self._token = live.declare_token(mesh.bridge_key(run_id))
        self._alive = live.declare_subscriber(mesh.alive_selector(run_id),
                                              zenoh.handlers.FifoChannel(1 << 12), history=True)
        self._routers = live.declare_subscriber(mesh.ROUTERS_SELECTOR, zenoh.handlers.FifoChannel(1 << 10),
                                                history=True)
        self.routers_seen: set[str] = set()  # routers that answered with the key's proof
        self.routers_lost: set[str] = set()
        self._routers_asked: set[str] = set()  # tokens whose router has not proved itself yet
        # router -> (its replies, asked at, the proofs that count)
        self._probes: dict[str, tuple[Any, float, tuple[bytes, ...]]] = {}
        self._last_probe = time.monotonic()
        info_bytes = json.dumps({"run": run_id, **(info or {})}, sort_keys=True).encode()
        self._info = self.session.declare_queryable(mesh.info_key(run_id),
                                                    mesh.info_answer(info_bytes, self.key))

    def liveliness(self) -> tuple[set[str], set[str]]:
        """What went since the last call: (hosts whose token went, routers that did not answer).

        A host's token going is its end. A router is asked (``cosim/_routers/<name>``, a query
        with a fresh challenge) every ``PROBE_EVERY_S`` and at once when its token goes; it counts
        as there once it answered with the ``proof`` of its own key (mesh.Presence), and
        is lost when, after that, it does not answer within ``PROBE_TIMEOUT_S``: a token of a
        client without the key is asked, never counted, and cannot end the run. Tokens alone are
        not enough: after a cut link zenoh 1.x may announce the token of a router behind it again,
        and may drop one for a moment while links are set up."""
        now = time.monotonic()
        hosts: set[str] = set()
        while (sample := self._alive.try_recv()) is not None:
            if sample.kind == zenoh.SampleKind.DELETE:
                hosts.add(str(sample.key_expr).rsplit("/", 1)[1])
        while (sample := self._routers.try_recv()) is not None:
            name = str(sample.key_expr).rsplit("/", 1)[1]
            if sample.kind == zenoh.SampleKind.PUT and name not in self.routers_seen:
                self._routers_asked.add(name)
            self._probe(name, now)
        if now - self._last_probe >= PROBE_EVERY_S:
            self._last_probe = now
            for name in sorted((self.routers_seen | self._routers_asked) - self.routers_lost):
                self._probe(name, now)
        return hosts, self._probe_results(now)

    def _probe_results(self, now: float) -> set[str]:
        lost: set[str] = set()
        for name, (replies, t0, expected) in list(self._probes.items()):
            answered = done = False
            try:
                while (reply := replies.try_recv()) is not None:
                    ok = reply.ok
                    if ok is not None:
                        got = ok.payload.to_bytes()
                        answered = answered or any(hmac.compare_digest(got, p) for p in expected)
            except zenoh.ZError:  # the query is over (its channel closed): no more replies
                done = True
            if answered:
                del self._probes[name]
                self._routers_asked.discard(name)
                self.routers_seen.add(name)
            elif done or now - t0 > PROBE_TIMEOUT_S + 0.5:
                del self._probes[name]
                if name in self.routers_seen:
                    self.routers_lost.add(name)
                    lost.add(name)
        return lost

    def _probe(self, name: str, now: float) -> None:
        if name not in self._probes and name not in self.routers_lost:
            try:
                key = mesh.router_token_key(name)
            except cp.ProtocolError:  # a token no router of ours can have (obu router checks names)
                self._routers_asked.discard(name)  # never counted, never asked: no fault
                return
            challenge = secrets.token_bytes(CHALLENGE_BYTES)
            # every reply (no consolidation: another queryable's must not hide the router's)
            replies = self.session.get(key, zenoh.handlers.FifoChannel(4), payload=challenge,
                                       timeout=PROBE_TIMEOUT_S, consolidation=zenoh.ConsolidationMode.NONE)
            # a router proves with its own key: router name's, or host name's (obu fleet --router)
            proofs = tuple(proof(member_key(self.key, role, name), "router", challenge, name.encode())
                           for role in ("router", "host"))
            self._probes[name] = (replies, now, proofs)

    @property
    def endpoint(self) -> str:
        return self.router.endpoint

    def add_host(self, host_id: str) -> None:
        if host_id in self._pubs:  # a joined host's new process: the same key
            return
        self._pubs[host_id] = self.session.declare_publisher(
            ks.down_key(self.run_id, host_id), congestion_control=zenoh.CongestionControl.BLOCK)

    def host_key(self, host_id: str) -> bytes:
        """The host's own key (its seal, and the tags of its vehicles' CAN frames over zenoh)."""
        return self._seal.host_key(host_id)

    def send(self, host_id: str, msg: cp.Message) -> None:
        self._pubs[host_id].put(self._seal.down(host_id, msg.encode()))

    def recv(self, timeout_s: float) -> cp.Message | None:
        """One message from the hosts, waiting up to ``timeout_s``; None if none came (or it was
        bad). ``recv`` of the FIFO has no timeout: a blocked wait is ended by the waker."""
        sub, waker = self._up, self._waker
        sample = sub.try_recv()
        if sample is None:
            start = time.monotonic()
            while True:
                waker.arm(start + timeout_s)
                sample = sub.recv()
                waker.disarm()
                if not waker.is_wake(sample):
                    break
                if time.monotonic() - start >= timeout_s:
                    return None
        elif waker.is_wake(sample):
            return None
        return self.decode(sample)

    def decode(self, sample: zenoh.Sample) -> cp.Message | None:
        key = str(sample.key_expr)
        host = key.rsplit("/", 1)[1]
        try:
            nonce, seq, body = self._seal.open(host, sample.payload.to_bytes())
            msg = cp.decode(body)
            self._seal.take(host, nonce, seq, hello=isinstance(msg, cp.Hello))
        except SealError as exc:
            self.refused += 1
            if worth_logging(self.refused):
                log.warning("refused a control message on %s (%d so far): %s", key, self.refused, exc)
            return None
        except cp.ProtocolError as exc:
            self.bad_messages += 1
            log.warning("dropped a bad message on %s: %s", key, exc)
            return None
        if getattr(msg, "host", host) != host:  # (a host's messages name the host of their key)
            self.refused += 1
            log.warning("refused a control message on %s: it names host %r", key, msg.host)
            return None
        return msg

    def close(self) -> None:
        for pub in self._pubs.values():
            with contextlib.suppress(Exception):
                pub.undeclare()
        self._waker.close()
        for ent in (self._info, self._routers, self._alive, self._token, self._up, self._sink):
            with contextlib.suppress(Exception):
                ent.undeclare()
        self.router.close()
