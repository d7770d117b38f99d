"""Lockstep OBU hosts (shell): ``obu fleet`` (many OBU cores in one process) and the single-station
host behind ``obu run --radio zenoh --cosim-run`` (command lines in ``obu/cosim/commands.py``).

A host connects to simbridge's zenoh router, says ``Hello`` and then follows the protocol of
``obu/cosim/protocol.py``: ``Assign`` opens a station (``obu/cosim/station.py``: its own CAN bus,
decoder, core and event log), CAN frames drive the core (GnssTime completes a sample), every
processed step is acked, every ``CycleClose`` delivers the cycle's packets.

Two radio set-ups, same event logs: per station (``obu run``), each station's ``ZenohRadio`` is
subscribed to the cells in range; in a fleet, ONE subscription to the whole road (``_FleetRadio``)
hears for every station, which publish on publish-only radios. Either way the packets heard go
to the cores by ``obu.io.reception.route`` (decoded once, own station skipped, range prefilter).

The host exits when told (``Shutdown``), when its parent (simbridge) dies or simbridge's liveliness
token goes, or when it runs stations and has heard nothing from simbridge for ``idle_timeout_s``
(a host without stations waits for an assignment as long as simbridge lives).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import queue
import secrets
import select
import signal
import socket
import threading
import time
from collections.abc import Iterator

import zenoh

from obu.cosim import mesh
from obu.cosim import protocol as cp
from obu.cosim.control_seal import NONCE_BYTES, HostSeal, SupersededError
from obu.cosim.station import HostOptions, Station
from obu.io import canio, memtrace
from obu.io.control_key import NO_KEY
from obu.io.gcpolicy import collecting_less
from obu.io.logpace import worth_logging
from obu.io.radio import RadioError
from obu.io.reception import PREFILTER_MARGIN_M, Reception, route
from obu.wire import keyspace as ks

log = logging.getLogger(__name__)


class _FleetRadio(Reception):
    """The fleet host's radio: one subscription to the whole road, buffered like a ZenohRadio.

    Samples wait in a zenoh FIFO channel and are pulled by the host's own thread when a cycle
    closes: at full equipment a host gets ~500 packets per cycle, and a Python callback would
    hand the GIL to a zenoh thread for each of them. The stations publish on their own
    publish-only radios, so ``publish`` is not offered here; ``poll`` is ``take``."""

    FIRST_PAUSE_S = 0.0001  # packets in flight come within a millisecond or so
    MAX_PAUSE_S = 0.005

    def __init__(self, session: zenoh.Session, road: str) -> None:
        super().__init__()
        self._sub = session.declare_subscriber(ks.ivc_road_selector(road),
                                               zenoh.handlers.FifoChannel(FLEET_CHANNEL_SAMPLES))

    def _pull(self) -> None:
        add = self._buffer.add
        try_recv = self._sub.try_recv
        while (sample := try_recv()) is not None:
            att = sample.attachment
            add(str(sample.key_expr), sample.payload.to_bytes(),
                ks.parse_cycle_tag(att.to_bytes() if att is not None else None))

    def poll(self) -> list[bytes]:
        return [p for _, _, p in self.take()]

    def close(self) -> None:
        self._sub.undeclare()


# room for the packets of several cycles at full equipment (a full channel would stall zenoh)
FLEET_CHANNEL_SAMPLES = 1 << 16


def wait_readable(fd: int, timeout_s: float) -> bool:
    """Whether ``fd`` has data within ``timeout_s``. poll, not select (python-can's ``recv``): a
    fleet host's bus sockets have descriptor numbers above select's limit of 1023."""
    p = select.poll()
    p.register(fd, select.POLLIN)
    return bool(p.poll(timeout_s * 1000.0))


def set_parent_death_signal() -> None:
    """Linux: get SIGTERM when the parent dies (belt and braces with the ppid check)."""
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class LockstepHost:
    """The host loop; see the module docstring."""

    def __init__(self, opts: HostOptions, session: zenoh.Session | None = None) -> None:
        self.opts = opts
        if not opts.control_key:
            raise cp.ProtocolError(NO_KEY)
        self._seal = HostSeal(opts.control_key, opts.run, opts.host_id, secrets.token_bytes(NONCE_BYTES))
        self._own_session = session is None
        self._router = self._presence = None
        if session is None:
            session, self._router, self._presence = mesh.open_host_session(opts)
        self.session = session
        self.stations: dict[int, Station] = {}
        self._inbox: queue.SimpleQueue[cp.Message] = queue.SimpleQueue()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        # epoll directly (not selectors: its wrapper costs as much as the poll, once per wake-up)
        self._epoll = select.epoll()
        self._by_fd: dict[int, Station | None] = {self._wake_r.fileno(): None}
        self._epoll.register(self._wake_r.fileno(), select.EPOLLIN)
        self.bad_messages = 0
        self._released = 0  # stations released so far
        self.faults = 0
        self._last_heard = time.monotonic()
        self._parent_checked = self._last_heard
        self._running = True
        self._fleet_radio = _FleetRadio(self.session, opts.road) if opts.fleet else None
        self._up = self.session.declare_publisher(ks.up_key(opts.run, opts.host_id),
                                                  congestion_control=zenoh.CongestionControl.BLOCK)
        self._down = self.session.declare_subscriber(ks.down_key(opts.run, opts.host_id), self._on_down)
        # who is there (obu/cosim/mesh.py): this host's token; a joined host watches simbridge's
        self._bridge_gone = False
        self._alive = self.session.liveliness().declare_token(mesh.alive_key(opts.run, opts.host_id))
        self._bridge_watch = self.session.liveliness().declare_subscriber(
            mesh.bridge_key(opts.run), self._on_bridge, history=True) if opts.joined else None
        self._keys = ks.IvcKeyMemo()  # the publishers' keys of the closes (the main thread's)
        self._memtrace = memtrace.from_env(opts.host_id)  # debug: OBU_TRACEMALLOC (obu/io/memtrace.py)

    # zenoh thread: simbridge's token went (it exited, or the mesh is cut)
    def _on_bridge(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._bridge_gone = True
            with contextlib.suppress(BlockingIOError):
                self._wake_w.send(b"\0")

    # zenoh thread: decode and hand over
    def _on_down(self, sample: zenoh.Sample) -> None:
        try:
            msg = cp.decode(self._seal.down(sample.payload.to_bytes()))
        except SupersededError as exc:  # its stations run on in the later process: end this one
            log.warning("host %s: %s", self.opts.host_id, exc)
            msg = cp.Shutdown("superseded by a later process of this host id")
        except cp.ProtocolError as exc:
            self.bad_messages += 1
            if worth_logging(self.bad_messages):
                log.warning("host %s: dropped a bad control message (%d so far): %s", self.opts.host_id,
                            self.bad_messages, exc)
            return
        self._inbox.put(msg)
        with contextlib.suppress(BlockingIOError):
            self._wake_w.send(b"\0")

    def send(self, msg: cp.Message) -> None:
        self._up.put(self._seal.up(msg.encode()))

    def _parent_gone(self) -> bool:
        return self._bridge_gone or (bool(self.opts.parent_pid) and os.getppid() != self.opts.parent_pid)

    # ------------------------------------------------------------------ control messages
    def _handle(self, msg: cp.Message) -> None:
        if isinstance(msg, cp.Assign):
            self._assign(msg)
        elif isinstance(msg, cp.Release):
            self._release(msg.station, msg.last_t_ms)
        elif isinstance(msg, cp.CycleClose):
            self._close(msg)
        elif isinstance(msg, cp.Revoke):
            for st in self.stations.values():
                st.revoke(msg.crl)
        elif isinstance(msg, cp.Shutdown):
            log.info("host %s: shutdown (%s)", self.opts.host_id, msg.reason)
            self._running = False
        else:
            self.bad_messages += 1
            log.warning("host %s: unexpected %s", self.opts.host_id, type(msg).__name__)

    def _assign(self, msg: cp.Assign) -> None:
        if msg.station in self.stations or len(self.stations) >= self.opts.capacity:
            self.send(cp.Ready(self.opts.host_id, msg.station, False, "host full or station taken"))
            return
        hint = msg.x_hint_m if math.isfinite(msg.x_hint_m) else None
        try:
            st = Station(msg, hint, self.session, self.opts)
        except Exception as exc:  # bad config, bus cannot open, log not writable: report, keep running
            log.error("host %s: cannot open station %d: %s", self.opts.host_id, msg.station, exc)
            self.send(cp.Ready(self.opts.host_id, msg.station, False, f"{type(exc).__name__}: {exc}"))
            return
        self.stations[msg.station] = st
        self._by_fd[st.bus.fileno()] = st
        self._epoll.register(st.bus.fileno(), select.EPOLLIN)
        self.send(cp.Ready(self.opts.host_id, msg.station, True, "", getattr(st.out_bus, "writer", b"")))

    def _release(self, station: int, last_t_ms: int = -1) -> None:
        st = self.stations.get(station)
        read = -1
        if st is not None:
            self._catch_up(st, last_t_ms)
            read = st.last_t_ms
            del self.stations[station]
            self._epoll.unregister(st.bus.fileno())
            self._by_fd.pop(st.bus.fileno(), None)
            st.close()
            self._released += 1
            # a cheap moment: a host between vehicles (process mode), or in a fleet every
            # GIVE_BACK_EVERY releases (a fleet host is never empty)
            if not self.stations or self._released % GIVE_BACK_EVERY == 0:
                memtrace.give_back_free_memory()
        self.send(cp.Released(self.opts.host_id, station, read))

    def _catch_up(self, st: Station, last_t_ms: int) -> None:
        """Read the station's frames up to step ``last_t_ms`` (queued ones: steps between barriers
        are not acked), for at most ``close_timeout_s``; a step that never comes is logged."""
        acks: list[tuple[int, int, str]] = []
        deadline = time.monotonic() + self.opts.close_timeout_s
        fd = st.bus.fileno()  # what the event loop polls for this station
        self._read_bus(st, acks)
        while st.last_t_ms < last_t_ms and time.monotonic() < deadline and not self._parent_gone():
            select.select([fd], [], [], 0.005)  # wait for a frame, then read as the event loop does
            self._read_bus(st, acks)
        if st.last_t_ms < last_t_ms:
            self.faults += 1
            log.warning("host %s: station %d released before its step %d ms came (read up to %d ms)",
                        self.opts.host_id, st.station, last_t_ms, st.last_t_ms)
        self._send_acks(acks)

    def _listeners(self) -> Iterator[tuple[Reception, list[Station], frozenset[int] | None, int | None]]:
        """Each radio that hears for stations of this host: (radio, its stations in ascending id,
        the cells it had subscribed before the step (None: the whole road), the station it
        belongs to (None: a fleet's, which hears its own stations too))."""
        if self._fleet_radio is not None:
            yield self._fleet_radio, [self.stations[s] for s in sorted(self.stations)], None, None
            return
        for sid in sorted(self.stations):
            st = self.stations[sid]
            yield st.radio, [st], st.cells_before_step, sid

    def _close(self, close: cp.CycleClose) -> None:
        """Wait for the cycle's packets each radio must hear, hand them to the stations (``route``),
        finish every open step, and ack the close with what did not arrive."""
        missing: list[tuple[int, int]] = []
        bad_keys = dropped = 0
        opts = self.opts
        for radio, stations, cells, own in self._listeners():
            expected = cp.expected_senders(close, opts.road, cells, own, self._keys)
            lost = radio.wait_for(expected, opts.close_timeout_s, self._parent_gone, close.t_ms)
            reach_m = max(st.config.range_m for st in stations) + PREFILTER_MARGIN_M
            # a packet that does not decode goes to the stations whose cells before the step hold its
            # key, in a fleet and on a station's radio alike (which may already hear a cell added
            # in this step): the same rejected lines in both modes (an attacker's bytes)
            heard_by = {st.station: st.cells_before_step for st in stations}
            # a host's stations share the scenario's [ivc] wire, [map] and [time]: one decoder
            handed = route(radio.take(close.t_ms), [(st.station, st.core.x_m) for st in stations], reach_m,
                           heard_by, stations[0].decode)
            for st in stations:
                items = handed[st.station]
                if st.open_t_s is not None or items:
                    st.finish_cycle(items)
            bad, gone = radio.counts_since_last()
            bad_keys, dropped = bad_keys + bad, dropped + gone
            missing.extend((st.station, s) for s in sorted(lost) for st in stations if st.station != s)
        if missing:
            self.faults += len(missing)
            log.warning("host %s: cycle %d ms: %d packets did not arrive in %.1f s: %s", opts.host_id,
                        close.t_ms, len(missing), opts.close_timeout_s, missing[:10])
        self.send(cp.CloseAck(opts.host_id, close.t_ms, tuple(missing), bad_keys, dropped))
        if self._memtrace is not None:
            self._memtrace.tick(close.t_ms / 1000.0)

    # ------------------------------------------------------------------ main loop
    def _read_bus(self, st: Station, acks: list[tuple[int, int, str]]) -> None:
        rejected = st.node.decoder.rejected  # an unreadable datagram is counted there
        frames = canio.drain_frames(st.bus, rejected=rejected)
        for _ in range(8):  # a step's frames come back to back: wait briefly for its GnssTime
            completed = False
            accepted = st.node.decoder.accepted
            for m in frames:
                done = st.on_frame(m)
                if done is not None:
                    if st.ack_due(*done):  # steps between barriers are not acked
                        acks.append((done[0], st.station, done[1]))
                    completed = True
            # only a started step is worth waiting for (not the echo of our own output frames)
            if completed or st.node.decoder.accepted == accepted:
                return
            if not wait_readable(st.bus.fileno(), 0.002):  # saves a trip through the event loop
                return
            frames = canio.drain_frames(st.bus, rejected=rejected)

    def serve(self) -> int:
        """Run until Shutdown / parent death / idle timeout; returns the exit code."""
        box_key = self.opts.box_key.public if self.opts.box_key is not None else b""
        self.send(cp.Hello(self.opts.host_id, os.getpid(), self.opts.capacity, box_key))
        reason = "shutdown"
        poll = self._epoll.poll
        by_fd = self._by_fd
        while self._running:
            ready = poll(0.25)
            now = time.monotonic()
            # also while frames still arrive (not only on a quiet poll), at most every PARENT_CHECK_S
            if now - self._parent_checked >= PARENT_CHECK_S or not ready:
                self._parent_checked = now
                if self._parent_gone():
                    reason = "simbridge gone" if self._bridge_gone else "parent gone"
                    break
            if not ready:
                # an idle host (a warm one waiting for a vehicle) waits as long as simbridge lives:
                # its parent pid and its liveliness token tell when it is gone
                if self.stations and now - self._last_heard > self.opts.idle_timeout_s:
                    reason = "idle timeout"
                    break
                continue
            self._last_heard = now
            acks: list[tuple[int, int, str]] = []
            control = False
            for fd, _ in ready:
                st = by_fd.get(fd)
                if st is None:
                    control = True
                elif st.station in self.stations:
                    self._read_bus(st, acks)
            self._send_acks(acks)
            if control:
                with contextlib.suppress(BlockingIOError):
                    self._wake_r.recv(4096)
                while self._running:
                    try:
                        msg = self._inbox.get_nowait()
                    except queue.Empty:
                        break
                    self._handle(msg)
        if reason != "shutdown":
            log.warning("host %s: exiting: %s", self.opts.host_id, reason)
            _exit_hard_after(HARD_EXIT_AFTER_S)  # nobody is left to wait for a slow close
        self.close(reason)
        return 0 if reason == "shutdown" else 3

    def _send_acks(self, acks: list[tuple[int, int, str]]) -> None:
        if not acks:
            return
        by_t: dict[int, list[tuple[int, str]]] = {}
        for t_ms, sid, key in acks:
            by_t.setdefault(t_ms, []).append((sid, key))
        for t_ms in sorted(by_t):
            self.send(cp.StepAck(self.opts.host_id, t_ms, tuple(by_t[t_ms])))

    def close(self, reason: str = "closed") -> None:
        for st in list(self.stations.values()):
            with contextlib.suppress(Exception):
                st.close()
        self.stations.clear()
        with contextlib.suppress(Exception):
            self.send(cp.Bye(self.opts.host_id, reason))
        if self._fleet_radio is not None:
            self._fleet_radio.close()
        self._down.undeclare()
        self._up.undeclare()
        for ent in (self._bridge_watch, self._alive, self._presence):
            if ent is not None:
                with contextlib.suppress(Exception):
                    ent.undeclare()
        if self._router is not None:
            self._router.close()
        elif self._own_session:
            self.session.close()
        self._epoll.close()
        self._wake_r.close()
        self._wake_w.close()


def run_host(opts: HostOptions) -> int:
    """Entry of a host process (``obu fleet`` or ``obu run`` in co-simulation)."""
    if opts.parent_pid:
        set_parent_death_signal()
        if os.getppid() != opts.parent_pid:
            log.error("parent %d already gone", opts.parent_pid)
            return 3
    # Until the host is up, SIGTERM (also the parent-death signal) keeps its default action: the
    # process may be inside zenoh's connect, where a Python handler would only run after it
    # returned, which with a dead router can take longer than the 5 s allowed.
    try:
        host = LockstepHost(opts)
    except (RadioError, cp.ProtocolError) as exc:
        log.error("%s", exc)
        return 2

    def on_term(*_: object) -> None:
        _exit_hard_after(HARD_EXIT_AFTER_S)
        raise SystemExit(3)

    signal.signal(signal.SIGTERM, on_term)
    try:
        # a fleet host's heap (obu/io/gcpolicy.py); a host of one OBU at a time collects seldom
        # anyway, and keeps CPython's thresholds
        with collecting_less() if opts.fleet else contextlib.nullcontext():
            return host.serve()
    except SystemExit:
        host.close("terminated")
        return 3


# A fleet host is never empty: without this its heap grows over hours with what waits for a full
# collection and with free pages the allocator keeps (figures: docs/cosim.md, "Soak"); every so
# many releases, not each one, since a full collection of a fleet host's heap is not cheap
GIVE_BACK_EVERY = 64
PARENT_CHECK_S = 0.1  # a busy host looks for its parent this often (an idle one at every poll)
HARD_EXIT_AFTER_S = 2.0  # a clean close (logs flushed, session closed) gets this long, then os._exit


def _exit_hard_after(delay_s: float) -> None:
    """Leave the process after ``delay_s`` even if a close blocks (zenoh with its router gone)."""
    timer = threading.Timer(delay_s, os._exit, args=(3,))
    timer.daemon = True
    timer.start()
