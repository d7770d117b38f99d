"""Radios (shell): the interface every radio offers, the null radio, and the zenoh radio with its
sessions on loopback only, geo-keyed IVC publish/subscribe and the router.

Network safety: every session this module opens has explicit endpoints, multicast and gossip
scouting off. By default only ``tcp/127.0.0.1:PORT`` and ``tls/127.0.0.1:PORT`` are accepted; an
endpoint on another address needs ``allow_remote`` (``[cosim] allow_remote``, ``--allow-remote``),
is logged once as a WARNING, and must be ``tls/``: then every endpoint of the session is ``tls/``
with the run's certificates (``obu/io/tls.py``, mutual authentication). The key space is in
``obu/wire/keyspace.py``, the lockstep control messages in ``obu/cosim/protocol.py``.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import socket
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Protocol

import zenoh

from obu.io.reception import Heard, Reception
from obu.wire import keyspace as ks

if TYPE_CHECKING:
    from obu.io.tls import TlsFiles

log = logging.getLogger(__name__)

# proto/host:port with nothing after it (no #iface=..., no ?metadata): an IPv4 address, a DNS name
# or a bracketed IPv6 address
_ENDPOINT = re.compile(r"^(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")
LOOPBACK_HOST = "127.0.0.1"
_remote_warned = False


class RadioError(RuntimeError):
    """The radio cannot be set up as asked (bad endpoint, no router, ...)."""


class Radio(Protocol):
    """Everything a node or a lockstep host calls on a radio.

    ``publish`` broadcasts one packet; ``poll`` (free-running) returns what arrived since the
    last call. A lockstep cycle: ``wait_for`` the packets of the given senders (of cycle
    ``cycle_ms``), then ``take`` them in ascending sender id as ``(sender, cell, payload)``;
    ``bad_keys`` and ``late`` count samples on malformed keys and packets of a closed cycle.
    Implemented by ``NullRadio``, ``ZenohRadio``, the fleet host's road subscription
    (``obu/cosim/host.py``) and the in-process air (``simbridge/inprocess.py``); the waiting and
    buffering is ``obu.io.reception.Reception`` in each.
    """

    def publish(self, payload: bytes, t_s: float, x_m: float, carriageway: int) -> None: ...

    def poll(self) -> list[bytes]: ...

    def wait_for(self, senders: set[int], timeout_s: float, abort: Callable[[], bool] | None = None,
                 cycle_ms: int | None = None) -> set[int]: ...

    def take(self, cycle_ms: int | None = None) -> list[Heard]: ...

    @property
    def bad_keys(self) -> int: ...

    @property
    def late(self) -> int: ...

    def close(self) -> None: ...


class NullRadio:
    """No radio: packets go nowhere, nothing is received (``--radio none``, replay)."""

    bad_keys = 0
    late = 0

    def __init__(self) -> None:
        self.published = 0

    def publish(self, payload: bytes, t_s: float, x_m: float, carriageway: int) -> None:
        self.published += 1

    def poll(self) -> list[bytes]:
        return []

    def wait_for(self, senders: set[int], timeout_s: float, abort: Callable[[], bool] | None = None,
                 cycle_ms: int | None = None) -> set[int]:
        return set(senders)  # nothing ever arrives

    def take(self, cycle_ms: int | None = None) -> list[Heard]:
        return []

    def close(self) -> None:
        pass


def check_endpoint(endpoint: str, *, allow_remote: bool = False) -> str:
    """Accept ``tcp/127.0.0.1:PORT`` or ``tls/127.0.0.1:PORT``; with ``allow_remote`` also
    ``tls/HOST:PORT`` for any other host (never plain tcp off the machine)."""
    m = _ENDPOINT.match(endpoint or "")
    if not m or not 0 < int(m.group(3)) < 65536:
        raise RadioError(f"zenoh endpoint {endpoint!r} refused: use tcp/127.0.0.1:PORT "
                         "(or tls/HOST:PORT with allow_remote)")
    proto, host = m.group(1), m.group(2)
    if host == LOOPBACK_HOST:
        return endpoint
    if not allow_remote:
        raise RadioError(f"zenoh endpoint {endpoint!r} refused: only 127.0.0.1 unless remote endpoints "
                         "are allowed ([cosim] allow_remote = true, --allow-remote)")
    if proto != "tls":
        raise RadioError(f"zenoh endpoint {endpoint!r} refused: a link off this machine must be tls/")
    warn_remote()
    return endpoint


def warn_remote() -> None:
    """The one loud line of a process whose zenoh links may leave the machine."""
    global _remote_warned
    if not _remote_warned:
        _remote_warned = True
        log.warning("remote zenoh endpoints allowed: links may leave this machine (TLS with the run's "
                    "certificates, mutual authentication)")


def is_loopback_endpoint(endpoint: str) -> bool:
    m = _ENDPOINT.match(endpoint or "")
    if not m:
        return False
    host = m.group(2).strip("[]")
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the router binds it right after)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def zenoh_config(mode: str, *, listen: Iterable[str] = (), connect: Iterable[str] = (),
                 tls: TlsFiles | None = None, allow_remote: bool = False) -> zenoh.Config:
    """A zenoh config with explicit endpoints (``check_endpoint``) and every kind of scouting off.

    ``tls``: the session's certificates; needed by any ``tls/`` endpoint. With ``allow_remote``
    every endpoint must be ``tls/`` (the links of such a run are all encrypted and authenticated).
    """
    if mode not in ("router", "client", "peer"):
        raise RadioError(f"zenoh mode {mode!r}: use router, client or peer")
    listen = [check_endpoint(e, allow_remote=allow_remote) for e in listen]
    connect = [check_endpoint(e, allow_remote=allow_remote) for e in connect]
    uses_tls = any(e.startswith("tls/") for e in (*listen, *connect))
    if uses_tls and tls is None:
        raise RadioError("tls/ endpoints need the run's certificates (a TLS directory)")
    if allow_remote:
        warn_remote()
        plain = [e for e in (*listen, *connect) if not e.startswith("tls/")]
        if plain:
            raise RadioError(f"remote endpoints allowed, so every link is tls/: {plain} refused")
    c = zenoh.Config()
    c.insert_json5("mode", f'"{mode}"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    # no shared memory: zenoh 1.x would send every payload above 3 kB (a full store's broadcast)
    # through a 16 MB pool per session in /dev/shm that every receiver maps, so a long-lived
    # process's resident memory grows by its pool and ~2 MB of its own per sender ever heard
    # (bench/soak.py); without it such payloads are copied through the TCP link instead
    c.insert_json5("transport/shared_memory/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    if uses_tls and tls is not None:
        c.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": str(tls.ca), "enable_mtls": True, "verify_name_on_connect": True,
            "listen_certificate": str(tls.cert), "listen_private_key": str(tls.key),
            "connect_certificate": str(tls.cert), "connect_private_key": str(tls.key)}))
    if mode == "client":
        # fail fast if the router is not there instead of retrying for ever
        c.insert_json5("connect/timeout_ms", "5000")
        c.insert_json5("connect/exit_on_failure", "true")
    elif connect:
        # a router of a mesh may start before the one it connects to: wait half a second, then go on
        # and keep trying in the background (timeout 0 would mean: never retry)
        c.insert_json5("connect/exit_on_failure", "false")
        c.insert_json5("connect/timeout_ms", "500")
        c.insert_json5("connect/retry",
                       '{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}')
    return c


class Router:
    """A zenoh session in router mode: simbridge's hub, or one router of a mesh (``obu router``).

    It listens on ``listen`` (default one port on 127.0.0.1: ``tcp/``, or ``tls/`` with ``tls``)
    and connects to the routers in ``connect``; ``endpoint`` is where the clients of this machine
    connect (its first loopback listen endpoint)."""

    def __init__(self, port: int = 0, *, listen: Iterable[str] = (), connect: Iterable[str] = (),
                 tls: TlsFiles | None = None, allow_remote: bool = False) -> None:
        listen = list(listen)
        if not listen:
            self.port = port or free_loopback_port()
            listen = [f"{'tls' if tls is not None else 'tcp'}/{LOOPBACK_HOST}:{self.port}"]
        for e in listen:  # before the port is read from it: a malformed endpoint is a RadioError
            check_endpoint(e, allow_remote=allow_remote)
        local = [e for e in listen if is_loopback_endpoint(e)]
        self.endpoint = local[0] if local else listen[0]
        self.port = int(self.endpoint.rsplit(":", 1)[1])
        self.listen = listen
        self.connect = list(connect)
        self.tls = tls
        try:
            self.session = zenoh.open(zenoh_config("router", listen=listen, connect=self.connect, tls=tls,
                                                   allow_remote=allow_remote))
        except zenoh.ZError as exc:
            raise RadioError(f"cannot open the zenoh router on {listen}: {exc}") from exc
        log.info("zenoh router listening on %s%s", ", ".join(listen),
                 f", connecting to {', '.join(self.connect)}" if self.connect else "")

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def open_client(endpoint: str, *, tls: TlsFiles | None = None, allow_remote: bool = False) -> zenoh.Session:
    """A client session connected to the router at ``endpoint`` (``tls/``: with ``tls``)."""
    try:
        return zenoh.open(zenoh_config("client", connect=[endpoint], tls=tls, allow_remote=allow_remote))
    except zenoh.ZError as exc:
        raise RadioError(f"cannot connect to the zenoh router at {endpoint}: {exc}") from exc


class ZenohRadio(Reception):
    """One station's radio (a ``Radio``): publishes its packet on its cell key, listens to the cells
    in range. Its subscribers do not receive the puts of their own session: a station does not hear
    itself (one station per session). The radio never decodes or filters a payload: that is
    ``obu.io.reception.route`` and the core.

    ``subscribe=False`` makes a publish-only radio (a fleet host has one subscription for all
    its stations); the cell planner still follows the position. ``position`` (free-running use):
    a callable giving the own position, followed on every ``poll``.
    """

    def __init__(self, session: zenoh.Session, road: str, station: int, range_m: float,
                 margin_m: float, *, subscribe: bool = True,
                 position: Callable[[], float | None] | None = None, follow_publish: bool = False,
                 owns_session: bool = False) -> None:
        super().__init__()
        self.session = session
        self.road = road
        self.station = int(station)
        self.planner = ks.CellPlanner(range_m=range_m, margin_m=margin_m)
        self._subscribe = subscribe
        self._position = position
        self._follow_publish = follow_publish
        self._owns_session = owns_session
        self._subs: dict[int, zenoh.Subscriber] = {}
        self._drop_later: set[int] = set()
        self._key_exprs: dict[str, zenoh.KeyExpr] = {}
        self.last_key = ""  # the key of the last publish ("" after take_key)
        self.published = 0

    # zenoh thread
    def _on_sample(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        self.hear(str(sample.key_expr), sample.payload.to_bytes(),
                  ks.parse_cycle_tag(att.to_bytes() if att is not None else None))

    @property
    def received(self) -> int:
        """Samples buffered (a good key): counted under the buffer's lock, as several of zenoh's
        threads may call ``_on_sample`` at once."""
        return self.heard

    @property
    def cells(self) -> frozenset[int]:
        return self.planner.cells

    def move(self, x_m: float) -> None:
        """Follow the own position: subscribe to new cells now, drop old ones one move later.

        The drop waits because a lockstep host still waits for this step's packets from the
        cells it had before the step (``cosim_protocol``); by the next move that cycle is closed.
        """
        add, drop = self.planner.update(x_m)
        if not self._subscribe or not (add or drop or self._drop_later):  # (most steps: no change)
            return
        for cell in sorted(self._drop_later - self.planner.cells):
            sub = self._subs.pop(cell, None)
            if sub is not None:
                sub.undeclare()
        self._drop_later = set(drop)
        for cell in sorted(add):
            if cell not in self._subs:
                self._subs[cell] = self.session.declare_subscriber(
                    ks.ivc_cell_selector(self.road, cell), self._on_sample,
                    allowed_origin=zenoh.Locality.REMOTE)

    def key_for(self, x_m: float, carriageway: int) -> str:
        return ks.ivc_key(self.road, carriageway, ks.ivc_cell(x_m, self.planner.cell_m), self.station)

    def publish(self, payload: bytes, t_s: float, x_m: float, carriageway: int) -> None:
        """Broadcast one packet from position ``x_m`` (``last_key`` says on which key)."""
        if self._follow_publish:
            self.move(x_m)
        key = self.key_for(x_m, carriageway)
        expr = self._key_exprs.get(key)
        if expr is None:
            if len(self._key_exprs) >= 4:  # keys change as the vehicle moves; keep a few
                self._key_exprs.clear()
            expr = self._key_exprs[key] = zenoh.KeyExpr(key)
        # a plain put, not a declared publisher: the key changes every few cycles, and declaring
        # and undeclaring a publisher each time would cost more than a declared one saves
        t_ms = round(t_s * 1000.0)
        self.session.put(expr, payload, attachment=ks.cycle_tag(t_ms),
                         congestion_control=zenoh.CongestionControl.BLOCK)
        self.advance(t_ms)  # free-running, the key memo's only clock (a lockstep take moves it too)
        self.last_key = key
        self.published += 1

    def take_key(self) -> str:
        """The key published on since the last call ("" if none)."""
        key, self.last_key = self.last_key, ""
        return key

    def poll(self) -> list[bytes]:
        """Free-running use: follow the position, return what arrived (ascending sender id)."""
        if self._position is not None:
            x = self._position()
            if x is not None:
                self.move(x)
        return [p for _, _, p in self.take()]

    def close(self) -> None:
        for sub in self._subs.values():
            sub.undeclare()
        self._subs.clear()
        self._key_exprs.clear()
        if self._owns_session and not self.session.is_closed():
            self.session.close()


# free-running: the position is followed only at each publish (once a cycle), so the margin
# must exceed a cycle's travel (2 s at 60 m/s = 120 m)
FREE_RUNNING_MARGIN_M = 150.0


def open_free_running_radio(endpoint: str | None, road: str, station: int | None,
                            range_m: float, *, tls: TlsFiles | None = None,
                            allow_remote: bool = False) -> ZenohRadio:
    """The radio of a free-running ``obu run --radio zenoh`` (no lockstep): its own client session,
    subscriptions following the own position, ``poll`` returns what arrived since the last step."""
    if not endpoint:
        raise RadioError("needs --zenoh-endpoint tcp/127.0.0.1:PORT")
    if station is None:
        raise RadioError("needs --station-id")
    session = open_client(check_endpoint(endpoint, allow_remote=allow_remote), tls=tls,
                          allow_remote=allow_remote)
    return ZenohRadio(session, road, station, range_m, FREE_RUNNING_MARGIN_M, follow_publish=True,
                      owns_session=True)
