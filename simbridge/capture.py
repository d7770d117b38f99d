"""``simbridge capture --connect tcp/127.0.0.1:PORT [--run RUN] --out FILE.pcap``: the radio of a
running co-simulation, written live as the pcap ``[record] pcap`` writes (simbridge/ivcpcap.py).

A command of simbridge, not of the OBU: it needs what only the run knows (its road in the key
space and its start instant, both from the run's info, ``obu/cosim/mesh.py``), and it listens to
every station's broadcasts, as a roadside sniffer would, not to the cells one OBU hears.

It subscribes to ``ivc/<road>/**`` of the run, makes sure simbridge's router knows the
subscription (one query round trip after the declaration), prints ``capturing ...``, and writes
each broadcast with its own cycle tag as time, never the wall clock. Broadcasts arrive out of
order across senders, so a cycle is written, in ascending sender id, once ``LAG_CYCLES`` newer
cycles have been heard; one that comes later still is written at once and counted (``late``).
The capture ends when simbridge's liveliness token goes (the run is over, or its router), on
SIGINT/SIGTERM, or after ``--duration-s`` of wall time, and then writes what it still holds.
Against ``[record] pcap`` of the same run: the same frames, the same bytes when nothing came late.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from obu.cosim import mesh
from obu.io.control_key import find_key
from obu.io.radio import RadioError, check_endpoint, open_client
from obu.io.reception import MAX_AHEAD_MS, MAX_BUFFERED, Heard
from obu.wire import keyspace as ks
from simbridge.ivcpcap import TAP_CHANNEL_SAMPLES, BroadcastCapture

log = logging.getLogger(__name__)

LAG_CYCLES = 2  # a lockstep cycle opens only after the previous one closed: one would do
DRAIN_S = 0.3   # after the end: keep reading this long for samples still in flight


@dataclass
class CycleSorter:
    """Broadcasts heard live, released by cycle once ``lag`` newer cycles are known (pure)."""

    lag: int = LAG_CYCLES
    pending: dict[int, list[tuple[int, int, bytes]]] = field(default_factory=dict)
    released_ms: int | None = None  # the newest cycle released
    late: int = 0
    untagged: int = 0
    early: int = 0  # tagged beyond MAX_AHEAD_MS after the newest cycle released: dropped
    overflow: int = 0  # heard while MAX_BUFFERED waited: dropped
    _n: int = 0
    _held: int = 0  # samples in ``pending``

    def add(self, t_ms: int | None, sender: int, sample: bytes) -> list[tuple[int, list[Heard]]]:
        """One broadcast; returns the cycles it makes ready (a late one: itself, at once)."""
        if t_ms is None:
            self.untagged += 1  # no cycle tag: no time to write it at
            return []
        self._n += 1
        if self.released_ms is not None and t_ms <= self.released_ms:
            self.late += 1
            return [(t_ms, [(sender, None, sample)])]
        if self.released_ms is not None and t_ms > self.released_ms + MAX_AHEAD_MS:
            self.early += 1  # (the receive buffer's bound, obu/io/reception.py)
            return []
        if self._held >= MAX_BUFFERED:
            self.overflow += 1
            return []
        self._held += 1
        self.pending.setdefault(t_ms, []).append((sender, self._n, sample))
        return self.ready()

    def ready(self) -> list[tuple[int, list[Heard]]]:
        cycles = sorted(self.pending)
        return self._release(cycles[:max(0, len(cycles) - self.lag)])

    def rest(self) -> list[tuple[int, list[Heard]]]:
        return self._release(sorted(self.pending))

    def _release(self, cycles: list[int]) -> list[tuple[int, list[Heard]]]:
        out = []
        for t_ms in cycles:
            items = sorted(self.pending.pop(t_ms), key=lambda p: (p[0], p[1]))
            self._held -= len(items)
            out.append((t_ms, [(s, None, b) for s, _, b in items]))
            self.released_ms = t_ms
        if self.released_ms is not None:  # what was kept before a cycle was known, far ahead of it
            for t_ms in [t for t in self.pending if t > self.released_ms + MAX_AHEAD_MS]:
                n = len(self.pending.pop(t_ms))
                self._held -= n
                self.early += n
        return out


def capture_run(session: zenoh.Session, out: str | Path, *, run: str | None = None,
                stop: Callable[[], bool] = lambda: False, wait_s: float = 30.0,
                on_ready: Callable[[str], None] | None = None, control_key: bytes = b"",
                member: str = "") -> dict[str, int]:
    """Capture the broadcasts of ``run`` (or the only run answering) into ``out`` until it ends;
    with a ``control_key`` (the run's, or ``member``'s, ``host/NAME``) its info is checked
    (``mesh.discover_run``), else taken as is."""
    info = mesh.discover_run(session, wait_s, run, control_key=control_key, member=member)
    run_id, road, start_utc = str(info["run"]), str(info["road"]), str(info["start_utc"])
    sub = session.declare_subscriber(ks.ivc_road_selector(road),
                                     zenoh.handlers.FifoChannel(TAP_CHANNEL_SAMPLES))
    gone = threading.Event()
    watch = session.liveliness().declare_subscriber(
        mesh.bridge_key(run_id), lambda s: gone.set() if s.kind == zenoh.SampleKind.DELETE else None)
    # the reply to a query sent after the declaration comes back over the same link: by then
    # simbridge's router has the subscription and routes every later broadcast here
    mesh.discover_run(session, wait_s, run_id, control_key=control_key, member=member)
    cap = BroadcastCapture(out, start_utc)
    sorter = CycleSorter()
    bad_keys = 0
    if on_ready is not None:
        on_ready(f"capturing run {run_id} (road {road!r}, start {start_utc}) into {cap.path}")
    try:
        end_at: float | None = None
        while end_at is None or time.monotonic() < end_at:
            if end_at is None and (gone.is_set() or stop()):
                end_at = time.monotonic() + DRAIN_S
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.002)
                continue
            try:
                sender = ks.parse_ivc_key(str(sample.key_expr)).station
            except ks.ProtocolError:
                bad_keys += 1
                continue
            att = sample.attachment
            tag = ks.parse_cycle_tag(att.to_bytes() if att is not None else None)
            for t_ms, heard in sorter.add(tag, sender, sample.payload.to_bytes()):
                cap.write_cycle(t_ms, heard)
        for t_ms, heard in sorter.rest():
            cap.write_cycle(t_ms, heard)
    finally:
        watch.undeclare()
        sub.undeclare()
        cap.close()
    return {**cap.counters(), "late": sorter.late, "untagged": sorter.untagged, "early": sorter.early,
            "overflow": sorter.overflow, "bad_keys": bad_keys}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", required=True, metavar="tcp/127.0.0.1:PORT",
                   help="simbridge's zenoh router (logged at the start of a process or fleet run)")
    p.add_argument("--run", help="the run id (default: the only run that answers)")
    p.add_argument("--out", required=True, type=Path, help="the pcap file to write")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: at the run's end)")
    p.add_argument("--wait-s", type=float, default=30.0, help="wait this long for the run to answer")
    p.add_argument("--control-key", default="", metavar="FILE",
                   help="the run's control key or a member's (obu tls writes NAME.key): the run's info is "
                        "then checked (default: taken as it comes)")


def main_capture(args: argparse.Namespace) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    t_end = time.monotonic() + args.duration_s if args.duration_s > 0 else None
    try:
        ck = find_key(args.control_key)
        session = open_client(check_endpoint(args.connect))
    except (RadioError, ValueError) as exc:  # (ControlKeyError)
        log.error("%s", exc)
        return 2
    try:
        counters = capture_run(session, args.out, run=args.run, wait_s=args.wait_s,
                               stop=lambda: stop.is_set() or (t_end is not None and time.monotonic() > t_end),
                               on_ready=lambda line: print(line, flush=True),
                               control_key=ck.key if ck is not None else b"",
                               member=f"{ck.role}/{ck.name}" if ck is not None and ck.role else "")
    except (RadioError, KeyError) as exc:
        log.error("capture: %s", exc)
        return 2
    finally:
        session.close()
    log.info("capture done: %s", counters)
    return 0
