"""The zenoh radio (shell): sessions on loopback only, geo-keyed IVC publish/subscribe, the router.

Network safety: every session this module opens has explicit ``tcp/127.0.0.1:PORT`` endpoints,
multicast and gossip scouting off; any other endpoint is refused. The key space and the
lockstep protocol are in ``obu/cosim_protocol.py``.
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable

import zenoh

from obu import cosim_protocol as cp

log = logging.getLogger(__name__)

_LOOPBACK_ENDPOINT = re.compile(r"^tcp/127\.0\.0\.1:(\d{1,5})$")


class RadioError(RuntimeError):
    """The radio cannot be set up as asked (bad endpoint, no router, ...)."""


def check_endpoint(endpoint: str) -> str:
    """Accept only ``tcp/127.0.0.1:PORT``: nothing this prototype sends may leave the machine."""
    m = _LOOPBACK_ENDPOINT.match(endpoint or "")
    if not m or not 0 < int(m.group(1)) < 65536:
        raise RadioError(f"zenoh endpoint {endpoint!r} refused: only tcp/127.0.0.1:PORT is allowed")
    return endpoint


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the router binds it right after)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def zenoh_config(mode: str, *, listen: Iterable[str] = (), connect: Iterable[str] = ()) -> zenoh.Config:
    """A zenoh config with explicit loopback endpoints and every kind of scouting off."""
    if mode not in ("router", "client", "peer"):
        raise RadioError(f"zenoh mode {mode!r}: use router, client or peer")
    listen = [check_endpoint(e) for e in listen]
    connect = [check_endpoint(e) for e in connect]
    c = zenoh.Config()
    c.insert_json5("mode", f'"{mode}"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", "[" + ",".join(f'"{e}"' for e in listen) + "]")
    c.insert_json5("connect/endpoints", "[" + ",".join(f'"{e}"' for e in connect) + "]")
    if mode == "client":
        # fail fast if the router is not there instead of retrying for ever
        c.insert_json5("connect/timeout_ms", "5000")
        c.insert_json5("connect/exit_on_failure", "true")
    return c


class Router:
    """A zenoh session in router mode listening on one loopback port (simbridge's hub)."""

    def __init__(self, port: int = 0) -> None:
        self.port = port or free_loopback_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        try:
            self.session = zenoh.open(zenoh_config("router", listen=[self.endpoint]))
        except zenoh.ZError as exc:
            raise RadioError(f"cannot open the zenoh router on {self.endpoint}: {exc}") from exc
        log.info("zenoh router listening on %s", self.endpoint)

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def open_client(endpoint: str) -> zenoh.Session:
    """A client session connected to the router at ``endpoint``."""
    try:
        return zenoh.open(zenoh_config("client", connect=[endpoint]))
    except zenoh.ZError as exc:
        raise RadioError(f"cannot connect to the zenoh router at {endpoint}: {exc}") from exc


class ZenohRadio:
    """One station's radio: publishes its packet on its cell key, listens to the cells in range.

    Received samples are buffered in a ``CycleCollector``; ``wait_for`` blocks (with a timeout)
    until the packets of the given senders are in, ``take`` releases them in ascending sender id.
    The radio never decodes or filters a payload: the core applies the range rule.
    """

    def __init__(self, session: zenoh.Session, road: str, station: int, range_m: float,
                 margin_m: float) -> None:
        self.session = session
        self.road = road
        self.station = int(station)
        self.planner = cp.CellPlanner(range_m=range_m, margin_m=margin_m)
        self._subs: dict[int, zenoh.Subscriber] = {}
        self._collector = cp.CycleCollector()
        self._cond = threading.Condition()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self.published = 0
        self.received = 0

    # zenoh thread
    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            own = cp.parse_ivc_key(key).station == self.station
        except cp.ProtocolError:
            own = False
        if own:
            return  # a station does not hear itself
        with self._cond:
            if self._collector.add(key, sample.payload.to_bytes()):
                self.received += 1
            self._cond.notify_all()

    @property
    def cells(self) -> frozenset[int]:
        return self.planner.cells

    @property
    def bad_keys(self) -> int:
        with self._cond:
            return self._collector.bad_keys

    def move(self, x_m: float) -> None:
        """Follow the own position: subscribe to new cells first, then drop the old ones."""
        add, drop = self.planner.update(x_m)
        for cell in sorted(add):
            self._subs[cell] = self.session.declare_subscriber(
                cp.ivc_cell_selector(self.road, cell), self._on_sample)
        for cell in sorted(drop):
            sub = self._subs.pop(cell, None)
            if sub is not None:
                sub.undeclare()

    def publish(self, carriageway: int, x_m: float, payload: bytes) -> str:
        """Broadcast one packet from position ``x_m``; returns the key used."""
        key = cp.ivc_key(self.road, carriageway, cp.ivc_cell(x_m, self.planner.cell_m), self.station)
        pub = self._publishers.get(key)
        if pub is None:
            if len(self._publishers) > 8:  # keys change as the vehicle moves; keep a few
                for old in list(self._publishers.values()):
                    old.undeclare()
                self._publishers.clear()
            pub = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(payload)
        self.published += 1
        return key

    def wait_for(self, senders: set[int], timeout_s: float,
                 abort: Callable[[], bool] | None = None) -> set[int]:
        """Block until packets of all ``senders`` are buffered; return the ones still missing."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                missing = self._collector.missing(senders)
                remaining = deadline - time.monotonic()
                if not missing or remaining <= 0 or (abort is not None and abort()):
                    return missing
                self._cond.wait(min(remaining, 0.25))

    def take(self) -> list[tuple[int, str, bytes]]:
        with self._cond:
            return self._collector.take()

    def close(self) -> None:
        for sub in self._subs.values():
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        self._subs.clear()
        self._publishers.clear()
