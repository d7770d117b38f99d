"""One OBU inside a lockstep host (shell): its ``ObuNode`` (CAN bus, decoder, core, event log) and
its zenoh radio, driven in the phases of a lockstep step (``obu/cosim/protocol.py``)."""

from __future__ import annotations

import contextlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import zenoh

from obu.core.config import ObuConfig
from obu.core.obu_core import ObuCore
from obu.cosim import protocol as cp
from obu.io import canio
from obu.io.configfile import DEFAULT_OBU_CONFIG_PATH
from obu.io.node import ObuNode
from obu.io.radio import ZenohRadio
from obu.io.seclog import refusals
from obu.wire.ivc import wire_of
from obu.wire.packet import PacketView


@dataclass(slots=True)
class HostOptions:
    endpoint: str
    run: str
    host_id: str
    road: str = "road"
    capacity: int = 1
    fleet: bool = False
    margin_m: float = 100.0
    close_timeout_s: float = 10.0
    idle_timeout_s: float = 60.0
    parent_pid: int = 0
    # beyond one machine (obu/cosim/mesh.py): a host that joined a running co-simulation watches
    # simbridge's liveliness token; ``router``: the host runs its machine's router itself
    joined: bool = False
    allow_remote: bool = False
    tls_dir: str = ""
    tls_name: str = ""
    router: bool = False
    listen: tuple[str, ...] = ()
    # a joined host's X25519 key (obu.cosim.credbox.HostKey): the credentials of its assignments
    # come sealed to it in the Assign
    box_key: Any = None
    # this host's own key (obu/cosim/control_seal.py): its control messages are sealed with it
    control_key: bytes = b""


log = logging.getLogger(__name__)
_HOST_VERDICTS: Any = None  # the message-verdict cache every station of this host shares


def _gate(assign: cp.Assign, config: ObuConfig, opts: HostOptions) -> Any:
    """The core's security gate from the credentials of the assignment: sealed to this host's key
    (a joined host; opened in memory) or in a file (read once, unlinked). A signed config without
    credentials is an error, never a silently unsigned OBU."""
    global _HOST_VERDICTS
    if not config.secured:
        return None
    if assign.credentials_box:
        if opts.box_key is None:
            raise ValueError("the assignment carries sealed credentials, but this host has no key")
        data = opts.box_key.open(assign.credentials_box, opts.run, assign.station, opts.host_id)
    elif assign.credentials_path:
        data = take_credentials(assign.credentials_path)
    else:
        raise ValueError("[ivc] security = on, but the assignment carries no credentials")
    from obu.core.verify import VerdictCache
    from obu.wire.secsigner import Credentials
    if _HOST_VERDICTS is None:
        # kept while a DENM may be sent; a host of one station shares no sender frame with another
        _HOST_VERDICTS = VerdictCache(retain_us=round(config.max_age_s * 1e6),
                                      sender_memo=opts.fleet or opts.capacity > 1)
    return Credentials.from_bytes(data).gate(config, _HOST_VERDICTS)


def take_credentials(path: str) -> bytes:
    """Read a credentials file once and unlink it (simbridge/cosim/keys.py writes it)."""
    p = Path(path)
    try:
        return p.read_bytes()
    finally:
        p.unlink(missing_ok=True)


EXITS_FILE = "obu_exits.jsonl"  # beside events/: one line per closed station (its own count of lines)


class Station:
    """One OBU inside a host: an ``ObuNode`` (CAN bus, decoder, core, event log) and its radio.

    The node's phases are driven with the lockstep barrier in between: ``ingest`` and
    ``run_cycle`` at the GnssTime frame, ``deliver`` and ``finish`` after the cycle close.
    """

    def __init__(self, assign: cp.Assign, x_hint_m: float | None, session: zenoh.Session,
                 opts: HostOptions) -> None:
        self.station = assign.station
        self.config = ObuConfig.from_tree(assign.obu_tree, base_dir=DEFAULT_OBU_CONFIG_PATH.parent)
        core = ObuCore(assign.station, self.config, assign.seed, _gate(assign, self.config, opts))
        # fleet: publish-only radio (the host has one subscription); otherwise its own cells
        self.radio = ZenohRadio(session, opts.road, assign.station, self.config.range_m, opts.margin_m,
                                subscribe=not opts.fleet)
        path = Path(assign.events_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._exits = path.parent.parent / EXITS_FILE
        self._log: IO[str] = path.open("a", encoding="utf-8")
        self.out_bus = None
        try:
            # zenoh CAN (a host on another machine): the buses are keys on the host's session
            # (authenticated with this host's key: obu/io/zenoh_can.py)
            self.bus = canio.open_bus(assign.can_interface, assign.can_channel, port=assign.can_port,
                                      session=session, mac_key=opts.control_key,
                                      writer=assign.can_in_writer)
            if assign.can_out_channel:  # a separate output bus (simbridge reads the OBU's frames there)
                try:
                    self.out_bus = canio.open_out_bus(assign.can_interface, assign.can_out_channel,
                                                      port=assign.can_out_port, session=session,
                                                      mac_key=opts.control_key)
                except Exception:
                    self.bus.shutdown()
                    raise
                # the output group shares the input's port: without this the input socket would
                # take (and the host read and ignore) every frame this OBU writes
                canio.hear_only_own_group(self.bus)
        except Exception:
            self._log.close()
            self.radio.close()
            raise
        # the wall-clock stale check is off: in lockstep simulated time waits for the barrier
        self.node = ObuNode(core, self.bus, self.radio, self.config, events=self._log,
                            out_bus=self.out_bus, wall_stale_timeout_s=0.0)
        self.core = core
        # the packet decoder of this OBU's [ivc] wire, [map] and [time] (the stations of a host share them)
        self.decode = wire_of(self.config).decode
        self.open_t_s: float | None = None  # a step waiting for its cycle close
        self.last_t_ms = -1  # the last step read (its GnssTime)
        # which steps are acked (protocol.ack_due): the lockstep's step and this OBU's cycle
        self._step_ms = assign.step_ms
        self._cycle_ms = round(self.config.cycle_s * 1000.0)
        # the cells subscribed before the current step: only their packets are surely routed here
        self.cells_before_step: frozenset[int] = frozenset()
        if x_hint_m is not None:
            # subscribe before Ready, so that a packet of this very first step cannot be missed
            self.radio.move(x_hint_m)
            self.cells_before_step = self.radio.cells

    def ack_due(self, t_ms: int, key: str) -> bool:
        """Whether step ``t_ms`` is acked: a barrier step, or (never at a step in the grid) one the
        station published at, so that simbridge counts it rather than never hearing of it."""
        return bool(key) or cp.ack_due(t_ms, self._step_ms, self._cycle_ms)

    def on_frame(self, msg: Any) -> tuple[int, str] | None:
        """One CAN frame; at a GnssTime returns (t_ms, key published on or "")."""
        node = self.node
        node.frames_in += 1
        sample = node.decoder.feed_frame(msg)
        if sample is None:
            return None
        t_s = sample.t_s
        if self.open_t_s is not None:  # the close of the last cycle never came: finish it empty
            self.finish_cycle([])
        key = ""
        self.cells_before_step = self.radio.cells
        if node.ingest(sample):
            node.run_cycle(t_s)
            key = self.radio.take_key()
        if self.core.x_m is not None:
            self.radio.move(self.core.x_m)  # before the ack: see cosim_protocol
        if key:
            self.open_t_s = t_s
        else:
            node.deliver(t_s, [])
            node.finish(t_s)
        self.last_t_ms = round(t_s * 1000.0)
        return self.last_t_ms, key

    def finish_cycle(self, packets: list[PacketView | bytes]) -> None:
        """After the close: the cycle's packets in ascending sender id (``reception.route``: decoded
        views, or the bytes of a packet that does not decode), then the end of the step."""
        node = self.node
        t_s = self.open_t_s if self.open_t_s is not None else (
            node.last_sample.t_s if node.last_sample is not None else 0.0)
        node.deliver(t_s, packets)
        if self.open_t_s is not None:
            node.finish(t_s)
            self.open_t_s = None
        else:
            node.flush_events()

    def revoke(self, crl: bytes) -> None:
        """A signed revocation list from the control channel: the gate checks it before it is
        applied (a refused one is counted ``sec_crl_<reason>``)."""
        gate = self.core.security
        if gate is not None:
            gate.apply_crl(crl)

    def close(self) -> None:
        if self.open_t_s is not None:
            self.finish_cycle([])
        gate = self.core.security
        if gate is not None:  # the exit counts of the security gate (refusals only if any)
            c = gate.counters
            log.info("OBU %d security: sender_ok %d, message_ok %d, refused %s", self.station,
                     c["sec_sender_ok"], c["sec_message_ok"], refusals(gate) or "none")
        self.node.flush_events()
        self._report_exit()
        self.radio.close()
        with contextlib.suppress(Exception):
            self.bus.shutdown()
        if self.out_bus is not None:
            with contextlib.suppress(Exception):
                self.out_bus.shutdown()
        self._log.close()

    def _report_exit(self) -> None:
        """One line ``{"vid", "pid", "event_lines"}`` in the run folder's ``obu_exits.jsonl``: what
        this OBU says it wrote, to check against its log, and with security its gate's counters
        (``"security"``; simbridge sums them into summary.json, ``simbridge.security.security_counts``).
        A single O_APPEND write per line, so the lines of many processes do not interleave."""
        rec: dict[str, Any] = {"vid": self.station, "pid": os.getpid(), "event_lines": self.node.event_lines}
        if self.core.security is not None:
            rec["security"] = self.core.security.counters
        line = json.dumps(rec, sort_keys=True) + "\n"
        with contextlib.suppress(OSError):  # a report that cannot be written is no reason to crash
            fd = os.open(self._exits, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, line.encode())
            finally:
                os.close(fd)
