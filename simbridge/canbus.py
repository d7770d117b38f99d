"""simbridge side of the vehicle buses (shell): the one vehicle-bus bank every run mode uses.

Every mode encodes each equipped vehicle's frames of a step (VehicleSpeed, the GNSS fix as
GnssLatHeading and GnssLonSpeed, GnssTime last) with the bank's per-vehicle encoder (``encode``):
the engine's (x, carriageway) become WGS84 positions on the scenario's road (``RoadGeometry``).
The in-process mode hands them straight to its OBU cores; the co-simulation modes send them on
the vehicle's buses, two per vehicle as on a HIL rig:

- the input bus simbridge writes (``canio.udp_endpoint``: group 239.77.x.y, one port per vehicle;
  written through one send-only socket for all vehicles, ``udpframes.SharedInputSocket``);
- the output bus the OBU writes its JamWarning and ObuStatus frames on (``canio.udp_out_endpoint``:
  group 239.78.x.y on the input bus's port), which simbridge drains after the step's barrier
  (one poll of all output buses finds those with frames), decodes, checks and logs to
  ``obu_frames.jsonl``.

Encoding is split from sending (``encode_step`` / ``send``): the bridge encodes step k+1, down to
the udp_multicast datagrams (``simbridge.udpframes``), while the OBUs still process step k; a send
is then one burst of ``sendto``. With ``record_dir`` every vehicle's two buses are recorded to one
candump ``.log`` (``DIR/can/obu-<vid>.log``), timestamped with simulated time. ``virtual`` buses
(one process, no sockets) serve the unit tests.

udp_multicast ports: two runs must not share one, so a run reserves its ports in blocks
(``simbridge.canports.PortBlocks``, flock'ed lock files, held for the life of the bank).
"""

from __future__ import annotations

import contextlib
import logging
import selectors
from pathlib import Path
from typing import IO, Any

import can
import numpy as np

from obu.core.config import ObuConfig
from obu.core.geo import RoadGeometry, geometry_of
from obu.io.canio import (
    BusOpenError,
    hear_only_own_group,
    make_message,
    open_bus,
    recv_nowait,
    udp_endpoint,
    udp_out_endpoint,
)
from obu.io.canlog import open_recorder
from obu.wire.canframes import (
    ObuOutputDecoder,
    VehicleFrameEncoder,
    load_dbc,
)
from simbridge.canchannel import Endpoint, VehicleChannel
from simbridge.canports import PortBlocks, PortsInUseError
from simbridge.obuoutput import ObuOutput, count_and_format
from simbridge.udpframes import SharedInputSocket, StepFrames, Templates, datagram_socket, send_datagrams
from simbridge.vehbatch import FRAME_BYTES, BatchFramePlan, CounterTable
from simbridge.vehframes import FRAMES, StepFramePlan

log = logging.getLogger(__name__)

__all__ = ["INTERFACES", "ZENOH", "Endpoint", "ObuOutput", "PortBlocks", "PortsInUseError", "VehicleBusBank"]

INTERFACES = ("udp_multicast", "virtual")
ZENOH = "zenoh"  # a vehicle whose host may be on another machine: CAN frames over zenoh
BATCH_MIN = 8  # encode_steps: fewer vehicles go one by one (cheaper than the arrays' fixed cost)


def _items(column: Any) -> list[Any]:
    return column.tolist() if isinstance(column, np.ndarray) else list(column)


class VehicleBusBank:
    """Per equipped vehicle: its frame encoder and, once ``open``ed, its two buses."""

    def __init__(self, interface: str = "udp_multicast", *, base_port: int = 0,
                 dbc_path: str | Path | None = None, record_dir: str | Path | None = None,
                 frames_path: str | Path | None = None, channel_prefix: str = "veh",
                 db: Any = None, geometry: RoadGeometry | None = None, zenoh_session: Any = None,
                 zenoh_run: str = "") -> None:
        """``geometry``: the road on the earth the GNSS fixes are placed on (the OBUs' ``[map]``,
        ``geo.geometry_of(scenario.obu_config())``); default: the default config's road."""
        if interface not in INTERFACES:
            raise BusOpenError(f"CAN interface {interface!r}: use {' or '.join(INTERFACES)}")
        self.interface = interface
        if db is None:
            db = load_dbc(dbc_path) if dbc_path is not None else load_dbc()
        self._db = db  # a cantools Database (``db``: one already loaded)
        self.geometry = geometry if geometry is not None else geometry_of(ObuConfig())
        self._record_dir = Path(record_dir) if record_dir is not None else None
        self._prefix = channel_prefix
        self._zenoh = zenoh_session  # ``open(vid, transport="zenoh")``: buses on this session
        self._zenoh_run = zenoh_run
        self._ports: PortBlocks | None = None
        self._base_port = base_port
        self._next_slot = 0
        self.plan = StepFramePlan.of(db, self.geometry)  # None: a DBC it cannot do (VehicleFrameEncoder)
        self._batch = BatchFramePlan.of(self.plan, self.geometry)  # every vehicle of a step at once
        self._counters = CounterTable(len(FRAMES))  # with a batch plan: each vehicle's alive counters
        self._encoders: dict[int, Any] = {}  # without: each vehicle's general encoder
        self._templates = Templates()
        self._inputs = SharedInputSocket()  # udp_multicast: the input buses' one socket
        self._open: dict[int, VehicleChannel] = {}
        self._sel: selectors.BaseSelector | None = None  # udp output buses: one poll finds those with frames
        self._unpolled: set[int] = set()         # virtual output buses: drained every time
        self._frames: IO[str] | None = None
        if frames_path is not None:
            self._frames = Path(frames_path).open("a", encoding="utf-8")  # noqa: SIM115 (closed by close_all)
        self.frames_sent = 0
        self.send_errors = 0
        self.counters: dict[str, int] = {
            "obu_frames_received": 0, "obu_status": 0, "obu_frames_rejected": 0,
            "obu_status_speed_stale": 0, "obu_status_position_stale": 0, "obu_status_time_stale": 0,
            # JamWarning frames: all of them, then by State ("jam_warnings": the active ones)
            "jam_warning_frames": 0, "jam_warnings": 0, "jam_warnings_cleared": 0, "jam_warnings_none": 0}
        self.rejected: dict[str, int] = {}
        self.on_outputs: Any = None  # called with every batch of decoded OBU frames (the live view)

    # ------------------------------------------------------------------ every mode
    def encode(self, vid: int, t_s: float, v_mps: float, x_m: float,
               carriageway: int) -> list[tuple[int, bytes]]:
        """The vehicle's frames of one step as (id, data), GnssTime last: its road coordinate and
        carriageway as a GNSS fix on ``geometry``; ValueError if CAN cannot carry a value."""
        if self._batch is None:
            enc = self._encoders.get(vid)
            if enc is None:
                p = self.plan
                enc = self._encoders[vid] = p.encoder() if p else VehicleFrameEncoder(self._db, self.geometry)
            return enc.encode_step(t_s, v_mps, x_m, carriageway)
        row = self._counters.row(vid)
        counters = self._counters.table[row].tolist()
        try:
            return self.plan.encode(counters, t_s, v_mps, x_m, carriageway)
        finally:  # (a refused value: the counters of the frames before it advanced)
            self._counters.table[row] = counters

    def encode_messages(self, vid: int, t_s: float, v_mps: float, x_m: float,
                        carriageway: int) -> list[can.Message]:
        """``encode`` as python-can messages stamped ``t_s``, ready for ``send``."""
        return [make_message(fid, data, t_s) for fid, data in self.encode(vid, t_s, v_mps, x_m, carriageway)]

    def encode_step(self, vid: int, t_s: float, v_mps: float, x_m: float, carriageway: int) -> StepFrames:
        """``encode`` and the frames' udp_multicast datagrams, ready for ``send``."""
        frames = self.encode(vid, t_s, v_mps, x_m, carriageway)
        return StepFrames(float(t_s), frames, self._templates.datagrams(float(t_s), frames))

    def encode_steps(self, t_s: float, vids: list[int], v_mps: Any, x_m: Any,
                     carriageway: Any) -> list[StepFrames | ValueError]:
        """``encode_step`` of every vehicle of a step (columns in the order of ``vids``): as arrays
        (``simbridge.vehbatch``) from ``BATCH_MIN`` vehicles on; a vehicle whose state CAN cannot
        carry gets the ValueError ``encode_step`` raises, in its place."""
        batch = self._batch
        if not vids:
            return []
        t_s = float(t_s)
        columns = zip(vids, _items(v_mps), _items(x_m), _items(carriageway), strict=True)
        if batch is None:
            return [self._encode_step_or_error(vid, t_s, float(v), float(x), int(cw))
                    for vid, v, x, cw in columns]
        rows = self._counters.rows(vids)
        if len(vids) < BATCH_MIN:
            return self._one_by_one(t_s, rows, columns)
        counters = self._counters.table[rows]
        data, ok = batch.encode(t_s, counters, v_mps, x_m, carriageway)
        self._counters.table[rows] = counters
        grams = self._templates.step_datagrams(t_s, batch.frame_ids, data)
        raw = data.tobytes()
        ids = batch.frame_ids
        n_frames, size = len(ids), len(ids) * FRAME_BYTES
        out: list[StepFrames | ValueError] = []
        for i, row_ok in enumerate(ok.tolist()):
            if not row_ok:  # the plan's own encoding: its ValueError, its counters
                out.append(self._encode_step_or_error(vids[i], t_s, float(v_mps[i]), float(x_m[i]),
                                                      int(carriageway[i])))
                continue
            at = range(i * size, (i + 1) * size, FRAME_BYTES)
            frames = [(fid, raw[k:k + FRAME_BYTES]) for fid, k in zip(ids, at, strict=True)]
            out.append(StepFrames(t_s, frames, grams and grams[i * n_frames:(i + 1) * n_frames]))
        return out

    def _one_by_one(self, t_s: float, rows: np.ndarray, columns: Any) -> list[StepFrames | ValueError]:
        """``encode_steps`` vehicle by vehicle with the plan (the counters taken and put back at once)."""
        table = self._counters.table
        counters = table[rows].tolist()
        encode, datagrams = self.plan.encode, self._templates.datagrams
        out: list[StepFrames | ValueError] = []
        for c, (_vid, v, x, cw) in zip(counters, columns, strict=True):
            try:
                frames = encode(c, t_s, float(v), float(x), int(cw))
            except ValueError as exc:  # (the counters of the frames before the refused one advanced)
                out.append(exc)
                continue
            out.append(StepFrames(t_s, frames, datagrams(t_s, frames)))
        table[rows] = counters
        return out

    def _encode_step_or_error(self, vid: int, *state: Any) -> StepFrames | ValueError:
        try:
            return self.encode_step(vid, *state)
        except ValueError as exc:
            return exc

    def forget(self, vid: int, t_s: float = 0.0) -> None:
        """The vehicle left: close its buses (draining them at ``t_s``) and drop its encoder."""
        self.close(vid, t_s)
        self._encoders.pop(vid, None)
        self._counters.free(vid)

    # ------------------------------------------------------------------ buses
    @property
    def port_blocks(self) -> list[int]:
        return self._ports.blocks if self._ports is not None else []

    def _endpoint(self, vid: int, slot: int) -> Endpoint:
        if self.interface == "virtual":
            return Endpoint("virtual", f"{self._prefix}-{vid}", None, f"{self._prefix}-{vid}-out", None)
        if self._ports is None:
            self._ports = PortBlocks(self._base_port)
        base = self._ports.port(slot) - slot  # the group is the slot's, the port the block's
        group, port = udp_endpoint(slot, base)
        out_group, out_port = udp_out_endpoint(slot, base)
        return Endpoint("udp_multicast", group, port, out_group, out_port)

    def _zenoh_endpoint(self, vid: int) -> Endpoint:
        from obu.io.zenoh_can import can_key

        if self._zenoh is None:
            raise BusOpenError("zenoh CAN needs the bank's zenoh session")
        run = self._zenoh_run
        return Endpoint(ZENOH, can_key(run, vid, "in"), None, can_key(run, vid, "out"), None)

    def open(self, vid: int, transport: str | None = None, mac_key: bytes = b"",
             t_s: float = 0.0) -> Endpoint:
        """The vehicle's endpoints, opening both buses the first time (slots are never reused in a
        bank: a late frame of a finished OBU cannot reach a new vehicle). ``transport="zenoh"``: keys,
        the frames tagged with ``mac_key`` (its host's key: obu/io/zenoh_can.py). A vehicle whose OBU
        comes to a host of another transport or key gets new buses (what its last OBU wrote is read
        first, at ``t_s``; its recording goes on)."""
        ch = self._open.get(vid)
        rec = None
        if ch is not None:
            if (ch.endpoint.interface == ZENOH) == (transport == ZENOH) and ch.mac_key == mac_key:
                if hasattr(ch.out_bus, "take_none"):  # a new OBU on the same buses: none till its Ready
                    ch.out_bus.take_none()
                return ch.endpoint
            self.close_buses(vid, ch, t_s)
            del self._open[vid]
            self._unpolled.discard(vid)
            rec = ch.recorder
        try:
            if transport == ZENOH:
                ep = self._zenoh_endpoint(vid)
            else:
                ep = self._endpoint(vid, self._next_slot)
                self._next_slot += 1
            session = self._zenoh if ep.interface == ZENOH else None
            zk = {"session": session, "mac_key": mac_key}
            bus = (self._inputs.bus_for(ep.channel, ep.port) if ep.interface == "udp_multicast"
                   else open_bus(ep.interface, ep.channel, port=ep.port, receive=False, **zk))
        except Exception:
            if rec is not None:  # (a vehicle moved: its recording ends here, whole)
                rec.stop()
            raise
        try:
            out_bus = open_bus(ep.interface, ep.out_channel, port=ep.out_port, **zk)
            if rec is None and self._record_dir is not None:
                rec = open_recorder(self._record_dir / f"obu-{vid}.log")
        except Exception:
            bus.shutdown()
            if rec is not None:
                rec.stop()
            raise
        self._open[vid] = VehicleChannel(ep, bus, out_bus, ObuOutputDecoder(self._db), rec,
                                         *datagram_socket(bus), mac_key=mac_key)
        if ep.interface in ("udp_multicast", ZENOH):
            if ep.interface == "udp_multicast":
                hear_only_own_group(out_bus)  # not the input group on the same port
            if self._sel is None:
                self._sel = selectors.DefaultSelector()
            self._sel.register(out_bus.fileno(), selectors.EVENT_READ, vid)
        else:
            self._unpolled.add(vid)
        return ep

    def in_writer(self, vid: int) -> bytes:
        """The open vehicle's zenoh input bus as its one writer (``ZenohCanBus.writer``; b"": udp)."""
        return getattr(self._open[vid].bus, "writer", b"")

    def take_only(self, vid: int, writer: bytes) -> None:
        """From now on the vehicle's zenoh output bus takes the frames of ``writer`` alone (its OBU's)."""
        ch = self._open.get(vid)
        if writer and ch is not None and hasattr(ch.out_bus, "take_only"):
            ch.out_bus.take_only(writer)

    def send(self, vid: int, msgs: list[can.Message] | StepFrames) -> int:
        """Send a step's messages on the vehicle's input bus, in order; the number sent (a frame
        the socket refuses is counted in ``send_errors`` and lost, as on a full CAN bus)."""
        ch = self._open[vid]
        if isinstance(msgs, StepFrames):
            if ch.sock is not None and msgs.datagrams is not None and ch.recorder is None:
                return self._send_datagrams(vid, ch, msgs)
            msgs = msgs.messages()
        bus, rec = ch.bus, ch.recorder
        sent = 0
        for m in msgs:
            try:
                bus.send(m)
            except can.CanError as exc:
                self.send_errors += 1
                log.warning("vehicle %d: frame 0x%X not sent: %s", vid, m.arbitration_id, exc)
                continue
            sent += 1
            if rec is not None:
                rec.on_message_received(m)
        self.frames_sent += sent
        return sent

    def _send_datagrams(self, vid: int, ch: VehicleChannel, step: StepFrames) -> int:  # python-can's bytes
        sent, refused = send_datagrams(ch.sock, ch.dest, step)
        for fid, reason in refused:
            self.send_errors += 1
            log.warning("vehicle %d: frame 0x%X not sent: %s", vid, fid, reason)
        self.frames_sent += sent
        return sent

    def drain(self, t_s: float) -> list[ObuOutput]:
        """What the OBUs wrote (non-blocking; one poll of all output buses), ascending vid."""
        sel = self._sel
        ready = {key.data for key, _ in sel.select(timeout=0)} if sel is not None and sel.get_map() else set()
        out: list[ObuOutput] = []
        for vid in sorted(ready | self._unpolled):
            out.extend(self.drain_vehicle(vid, t_s))
        return out

    def drain_vehicle(self, vid: int, t_s: float) -> list[ObuOutput]:
        """Decode, count and log every frame waiting on one vehicle's output bus."""
        ch = self._open.get(vid)
        if ch is None:
            return []
        out: list[ObuOutput] = []
        while True:
            try:
                msg = recv_nowait(ch.out_bus, plain=True)  # no select(): fds above 1023 at 100 % equipment
            except can.CanOperationError as exc:  # a datagram that does not unpack to a frame
                self._reject("unreadable")
                log.warning("vehicle %d: unreadable frame on the output bus: %s", vid, exc)
                continue
            if msg is None:
                break
            self.counters["obu_frames_received"] += 1
            if ch.recorder is not None:
                ch.recorder.on_message_received(can.Message(
                    arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=msg.is_extended_id,
                    timestamp=t_s, is_rx=True))
            frame = ch.decoder.feed(msg.arbitration_id, msg.data, msg.is_extended_id)
            if frame is not None:
                out.append(ObuOutput(vid, t_s, frame))
        rejected = ch.decoder.rejected
        for reason, k in rejected.items():
            if k:
                self._reject(reason, k)
        rejected.clear()
        if out:
            self._log(out)
        return out

    def _log(self, outputs: list[ObuOutput]) -> None:
        lines = count_and_format(outputs, self.counters)
        if self._frames is not None:
            self._frames.write("".join(lines))
        if self.on_outputs is not None:
            self.on_outputs(outputs)

    def _reject(self, reason: str, n: int = 1) -> None:
        self.counters["obu_frames_rejected"] += n
        self.rejected[reason] = self.rejected.get(reason, 0) + n

    def close(self, vid: int, t_s: float = 0.0) -> None:
        """Close the vehicle's buses; what its OBU wrote up to now is drained first."""
        if vid not in self._open:
            return
        ch = self._open[vid]
        self.close_buses(vid, ch, t_s)
        del self._open[vid]
        self._unpolled.discard(vid)
        if ch.recorder is not None:
            ch.recorder.stop()

    def close_buses(self, vid: int, ch: VehicleChannel, t_s: float = 0.0) -> None:
        """Drain the vehicle's output bus and shut both buses (zenoh: count the dropped samples)."""
        with contextlib.suppress(Exception):
            self.drain_vehicle(vid, t_s)
        take_bad = getattr(ch.out_bus, "take_bad_frames", None)  # zenoh: forged, replayed, overflowed
        for reason, n in (take_bad() if take_bad is not None else {}).items():
            self._reject(reason, n)
        if self._sel is not None:
            with contextlib.suppress(Exception):
                self._sel.unregister(ch.out_bus.fileno())
        for bus in (ch.bus, ch.out_bus):
            with contextlib.suppress(Exception):
                bus.shutdown()

    def close_all(self, t_s: float = 0.0) -> None:
        for vid in sorted(self._open):
            self.close(vid, t_s)
        if self._sel is not None:
            self._sel.close()
            self._sel = None
        if self._frames is not None:
            self._frames.close()
            self._frames = None
        self._inputs.close()
        if self._ports is not None:
            self._ports.close()

    def __enter__(self) -> VehicleBusBank:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close_all()

    def stats(self) -> dict[str, Any]:
        return {"open": len(self._open), "frames_sent": self.frames_sent, "send_errors": self.send_errors,
                **self.counters, "rejected": dict(sorted(self.rejected.items()))}
