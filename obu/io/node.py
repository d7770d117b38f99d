"""The OBU process loop (shell): CAN frames in -> core -> JamWarning/ObuStatus out, radio packets.

``ObuNode`` holds no decisions of its own beyond sequencing; the core decides. One step per
GnssTime frame, in the order of docs/DESIGN.md:

    sample -> core.set_stale (on a change) -> core.on_sample
    if core.cycle_due(t): core.on_cycle(t) -> radio.publish(packet); JamWarning per front type
    radio.poll() -> core.on_packet(t, p) for each packet
    ObuStatus every status_period_s (GNSS time); event lines appended and flushed

The step is split into public phases (``ingest``, ``run_cycle``, ``deliver``, ``finish``) so a
lockstep driver can put its barrier between the cycle and the delivery of that cycle's packets.

JamWarning: every cycle one frame per front type in ``core.warnings()`` order (upstream, then
downstream), whatever its state (none / active / cleared, obu/core/warning.py); while the input
is stale none at all (the ACC sees the ObuStatus flags and the JamWarning timeout; the core's
lifecycle keeps running, so the frames after the outage carry the state of that cycle).

Staleness: the decoder flags speed/position older than ``stale_timeout_s`` in GNSS time; when no
GnssTime frame arrives at all the loop notices it on the wall clock (monotonic), reports
``TimeStale`` in the status frame and stops detection until good frames return.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import IO, Any

from obu.core.config import ObuConfig
from obu.core.model import direction_sign, mps_to_kmh
from obu.core.predictor import meeting_point
from obu.core.warning import WarningState
from obu.io.radio import Radio
from obu.io.seclog import RefusalLog
from obu.wire.canframes import (
    ObuOutputEncoder,
    VehicleInputDecoder,
    VehicleSample,
    load_dbc,
)

log = logging.getLogger(__name__)


def warning_values(pred: Any, t_s: float, x_m: float, v_mps: float, carriageway: int
                   ) -> tuple[float, float, float]:
    """(distance_m, time_to_front_s, front_speed_kmh) of a prediction, seen from the vehicle now.

    Distance: what the vehicle drives until it meets the predicted front, or the present gap if it
    will not meet it; time: until the meeting, inf if never; front speed in the driving direction.
    """
    gap, d_hat, t_hat, _ = meeting_point(pred.x_ref_m, pred.t_ref_s, pred.c_mps, t_s, x_m, v_mps,
                                         carriageway)
    distance = gap if d_hat is None else d_hat
    time_s = math.inf if t_hat is None else t_hat
    return distance, time_s, mps_to_kmh(direction_sign(carriageway) * pred.c_mps)


class ObuNode:
    """One OBU on one CAN bus. ``bus`` may be None (replay, tests): frames go to ``outbox``.
    ``out_bus`` (optional, a HIL rig's separate output bus): where the OBU writes its frames;
    it reads only from ``bus``."""

    def __init__(self, core: Any, bus: Any, radio: Radio, config: ObuConfig, *,
                 decoder: VehicleInputDecoder | None = None, out_encoder: ObuOutputEncoder | None = None,
                 events: IO[str] | None = None, can_log: Any = None, out_bus: Any = None,
                 wall_stale_timeout_s: float | None = None,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        db = None
        if decoder is None or out_encoder is None:
            db = load_dbc(config.dbc_path)
        self.core = core
        self.bus = bus
        self.out_bus = out_bus
        self.radio = radio
        self.config = config
        self.decoder = decoder if decoder is not None else VehicleInputDecoder.from_config(config, db)
        self.out = out_encoder if out_encoder is not None else ObuOutputEncoder(db)
        self.events = events
        self.can_log = can_log
        self.wall_stale_timeout_s = (config.stale_timeout_s if wall_stale_timeout_s is None
                                     else wall_stale_timeout_s)  # 0 disables the wall-clock check
        self._monotonic = monotonic
        self._status_period_ms = round(config.status_period_s * 1000.0)
        self._next_status_ms: int | None = None
        self._last_frame_mono = monotonic()
        self._last_status_mono = self._last_frame_mono
        self.stale = False
        self.time_stale = False
        self.last_sample: VehicleSample | None = None
        self.outbox: list[tuple[int, bytes]] = []  # every frame written, when bus is None
        self.frames_in = 0
        self.echoes = 0
        self.frames_out = 0
        self.send_errors = 0
        self.steps = 0
        self.event_lines = 0
        self._pending: list[Any] = []
        self._refusals = RefusalLog()

    # ------------------------------------------------------------------ frames in
    def handle_frame(self, msg: Any) -> VehicleSample | None:
        """One received python-can Message; runs a whole step when it completes a sample."""
        if msg.arbitration_id in self.out.ids and not msg.is_extended_id:
            self.echoes += 1  # our own frame back from the bus (udp_multicast loops it)
            return None
        self.frames_in += 1
        if self.can_log is not None:
            self.can_log.on_message_received(msg)
        sample = self.decoder.feed(msg.arbitration_id, msg.data, msg.is_extended_id,
                                   is_remote=msg.is_remote_frame, is_error=msg.is_error_frame)
        if sample is not None:
            self._last_frame_mono = self._monotonic()
            self.step(sample)
        return sample

    def step(self, sample: VehicleSample) -> None:
        """All phases of one step, for a free-running node (no lockstep barrier)."""
        cycle = self.ingest(sample)
        if cycle:
            self.run_cycle(sample.t_s)
        self.deliver(sample.t_s, self.radio.poll())
        self.finish(sample.t_s)

    # ------------------------------------------------------------------ phases
    def ingest(self, sample: VehicleSample) -> bool:
        """Stale transitions and the sample into the core; returns whether a cycle is due."""
        self.last_sample = sample
        self.steps += 1
        t = sample.t_s
        if self.time_stale:
            self.time_stale = False
            log.info("GNSS time frames are back at t=%.3f s", t)
        self._set_stale(t, sample.stale)
        if math.isfinite(sample.v_mps) and math.isfinite(sample.x_m):
            self._pending.extend(self.core.on_sample(t, sample.v_mps, sample.x_m, sample.carriageway))
        return bool(self.core.cycle_due(t))

    def run_cycle(self, t_s: float) -> bytes:
        """Communication cycle: predict and build the packet, publish it, write the warnings."""
        packet, events = self.core.on_cycle(t_s)
        self._pending.extend(events)
        s = self.last_sample
        if packet and s is not None and math.isfinite(s.x_m):
            self.radio.publish(packet, t_s, s.x_m, s.carriageway)
        if not self.stale and s is not None and math.isfinite(s.x_m) and math.isfinite(s.v_mps):
            self.send_warnings(t_s, s)
        return packet

    def send_warnings(self, t_s: float, s: VehicleSample) -> None:
        """One JamWarning per front type with its state and front id; the values only if active."""
        for w in self.core.warnings():
            pred = w.prediction
            if w.state != WarningState.ACTIVE or pred is None:
                self._send(self.out.jam_warning(w.front, w.state, w.front_id), t_s)
                continue
            distance, time_s, front_kmh = warning_values(pred, t_s, s.x_m, s.v_mps, s.carriageway)
            sd = getattr(pred, "position_sd_m", None)  # a tracking predictor's uncertainty, if any
            frame = self.out.jam_warning(w.front, w.state, w.front_id, distance, time_s, front_kmh, sd)
            self._send(frame, t_s)

    def deliver(self, t_s: float, payloads: list[Any]) -> None:
        """Packets received for this step, in the order given (lockstep: ascending sender id).
        A packet already decoded (``obu.io.reception.route`` decodes each once) goes to
        ``on_packet_decoded``, bytes to ``on_packet``."""
        for p in payloads:
            if isinstance(p, bytes | bytearray | memoryview):
                self._pending.extend(self.core.on_packet(t_s, p))
            else:
                self._pending.extend(self.core.on_packet_decoded(t_s, p))

    def finish(self, t_s: float) -> None:
        """Status frame when due (GNSS time) and the step's event lines."""
        t_ms = round(t_s * 1000.0)
        self._refusals.check(getattr(self.core, "station_id", -1), t_s, getattr(self.core, "security", None))
        if self._next_status_ms is None or t_ms >= self._next_status_ms:
            self.send_status(t_s)
            self._next_status_ms = (t_ms // self._status_period_ms + 1) * self._status_period_ms
        self.flush_events()

    # ------------------------------------------------------------------ wall clock
    def check_wall_clock(self) -> None:
        """Called by the loop after each receive timeout: no GnssTime for too long -> time stale."""
        now = self._monotonic()
        if self.wall_stale_timeout_s <= 0:
            return
        if not self.time_stale and now - self._last_frame_mono > self.wall_stale_timeout_s:
            self.time_stale = True
            t = self.last_sample.t_s if self.last_sample is not None else 0.0
            log.warning("no GNSS time frame for %.2f s (wall clock): input stale",
                        now - self._last_frame_mono)
            self._set_stale(t, True)
            self.send_status(t)
            self.flush_events()
        elif self.time_stale and now - self._last_status_mono >= self.config.status_period_s:
            self.send_status(self.last_sample.t_s if self.last_sample is not None else 0.0)

    # ------------------------------------------------------------------ helpers
    def _set_stale(self, t_s: float, stale: bool) -> None:
        stale = stale or self.time_stale
        if stale != self.stale:
            self.stale = stale
            s = self.last_sample
            if stale:
                log.warning("input stale at t=%.3f s (speed stale %s, position stale %s, time stale %s)", t_s,
                            s.speed_stale if s else None, s.position_stale if s else None, self.time_stale)
            else:
                log.info("input valid again at t=%.3f s", t_s)
            self._pending.extend(self.core.set_stale(t_s, stale))

    def send_status(self, t_s: float) -> None:
        s = self.last_sample
        rejected = self.decoder.rejected_total
        frame = self.out.obu_status(
            speed_stale=True if s is None else s.speed_stale,
            position_stale=True if s is None else s.position_stale,
            time_stale=self.time_stale, input_errors=rejected > 0,
            stored_messages=int(self.core.stored_count), rejected_frames=rejected)
        self._last_status_mono = self._monotonic()
        self._send(frame, t_s)

    def _send(self, frame: tuple[int, bytes], t_s: float) -> None:
        self.frames_out += 1
        bus = self.out_bus if self.out_bus is not None else self.bus
        if bus is None:
            self.outbox.append(frame)
            return
        from obu.io.canio import make_message, send_frame  # the shell import stays out of replay-only use

        msg = make_message(frame[0], frame[1], time.time()) if self.can_log is not None else None
        try:
            if msg is None:  # (no Message to record: the bytes of one, without building it)
                send_frame(bus, frame[0], frame[1], time.time())
            else:
                bus.send(msg)
        except Exception as exc:  # a full socket buffer must not kill the unit; count it
            self.send_errors += 1
            log.warning("could not send frame 0x%X at t=%.3f s: %s", frame[0], t_s, exc)
            return
        if msg is not None and self.can_log is not None:
            self.can_log.on_message_received(msg)

    def flush_events(self) -> None:
        if not self._pending:
            return
        if self.events is not None:
            self.events.write("".join(e.to_json() + "\n" for e in self._pending))
            self.events.flush()
        self.event_lines += len(self._pending)
        self._pending.clear()

    # ------------------------------------------------------------------ loop
    def run(self, should_stop: Callable[[], bool], poll_timeout_s: float = 0.05) -> None:
        """Receive until ``should_stop()``; the wall-clock stale check runs between frames."""
        from can import CanOperationError

        while not should_stop():
            try:
                msg = self.bus.recv(timeout=poll_timeout_s)
            except CanOperationError as exc:  # an unreadable datagram: counted, not fatal
                self.decoder.rejected["unreadable"] += 1
                log.warning("unreadable frame: %s", exc)
                continue
            if msg is not None:
                self.handle_frame(msg)
            self.check_wall_clock()
        self.flush_events()
