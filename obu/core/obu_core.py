"""The OBU core: detector, message store, predictor and packet building in one pure object.

Time is passed in (the GNSS time, integer milliseconds on CAN); every time is normalised to
``round(t_s * 1000) / 1000`` and cycle arithmetic runs in integer ms, so no float drift and
identical logs in every run mode. Communication cycles sit on the global grid
``t_ms % cycle_ms == 0``; the first is the first grid point at or after the first sample.

Order inside one lockstep step at time t (docs/DESIGN.md): ``on_sample(t)``; if ``cycle_due(t)``:
``on_cycle(t)`` (prune, predict, warnings, packet) and publish; then ``on_packet(t, p)`` for every
packet of that cycle in ascending sender id.

Receiving a packet, in this order (all but decoding errors are counted silently, so a radio
that delivers a superset of the packets in range gives the same event log):
own packet ignored -> no own position yet -> radio range |x_sender - x_own| <= range_m ->
optional loss (deterministic hash of seed, receiver, sender and the sender's cycle time; with burst
loss, duplication or delay in ``[ivc]`` the channel step of obu/core/channel_step.py instead: a
duplicate goes on twice, a delayed copy is held and handled after the packets of its due cycle) ->
(the sender counts as heard: the next broadcast's byte budget, obu/core/budget.py) ->
direction rule (opposite carriageway only) -> security gate (``security``) -> relay rule (``[ivc]
relay = false``: messages about the sender's carriageway only from their origin, obu/core/relay.py)
-> store (dedup, expiry, passed, capacity).

Prediction (``[predictor] method``): ``paper`` (obu/core/predictor.py) or ``tracking`` (a ``FrontTracker``
per core, obu/core/tracking.py), at the same cycles (new own-carriageway messages of the type).

``counters``: the core's own (``CORE_COUNTER_NAMES``; with channel faults beyond i.i.d. loss also
``duplicated``, ``delayed``, ``delayed_pending``; with security the gate's ``sec_*`` / ``plaus_*``)
plus the store's per-reason counters prefixed ``store_`` (obu/core/store.py; DEN semantics in
docs/v2x.md). The packet format is the one of ``[ivc] wire`` (``obu/wire/ivc.py``: denm or jf1).
``seed`` only feeds the channel's hashes; nothing else in the core is random. ``security``: a
``SecurityGate`` (obu/core/security_gate.py) built by the shells when ``config.secured``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from obu.core.budget import BudgetedRecords, budget_bytes
from obu.core.channel import uniform
from obu.core.channel_step import ChannelStep, channel_config_of, iid_only
from obu.core.config import ObuConfig
from obu.core.detector import Detector
from obu.core.events import (
    Detection,
    Dropped,
    Event,
    Fault,
    Prediction,
    Received,
    Rejected,
    Sent,
    WarningChange,
)
from obu.core.model import FrontType, JamFrontMessage
from obu.core.predictor import PREDICTED_FRONTS, predict
from obu.core.relay import strict_subset
from obu.core.sample_check import sample_refusal
from obu.core.store import MessageStore, Receiver
from obu.core.tracking import FrontTracker
from obu.core.warning import Warning, WarningLifecycle
from obu.wire.ivc import HISTORY_POINTS, HISTORY_SPACING_M, OwnState, wire_of
from obu.wire.packet import (
    MAX_MESSAGES,
    MAX_T_S,
    MAX_U32,
    PacketError,
    decode_packet_view,
    encode_packet,
)

CORE_COUNTER_NAMES = ("samples", "bad_samples", "stale_samples", "detections", "cycles",
                      "cycles_without_position", "packets_sent", "packets_rx", "packets_accepted",
                      "rejected", "own_packets", "no_position", "out_of_range", "lost",
                      "wrong_direction_packets", "relay_refused", "predictions", "predictions_skipped_stale",
                      "unsupported_messages", "encode_errors", "budget_limited", "budget_left_out")


def loss_uniform(seed: int, receiver_id: int, sender_id: int, cycle_ms: int) -> float:
    """A uniform number in [0, 1) determined by its arguments alone (same in every run mode)."""
    return uniform(seed, receiver_id, sender_id, cycle_ms)


def _t_ms(t_s: float) -> int:
    return round(t_s * 1000.0)


def _valid_t(t_s: object) -> bool:
    if isinstance(t_s, float):  # also numpy floats; NaN fails the comparison, inf the bound
        return 0.0 <= t_s <= MAX_T_S
    return isinstance(t_s, int) and not isinstance(t_s, bool) and 0 <= t_s <= MAX_T_S


def _event_t(t_s: object) -> float:
    """Normalised time for an event about bad input (0.0 if the time itself is bad)."""
    return _t_ms(t_s) / 1000.0 if _valid_t(t_s) else 0.0  # type: ignore[arg-type]


class ObuCore:
    """One OBU's decisions. Not thread-safe; one caller drives it in the documented order."""

    def __init__(self, station_id: int, config: ObuConfig, seed: int = 0, security: Any = None) -> None:
        if isinstance(station_id, bool) or not isinstance(station_id, int) or not 0 <= station_id <= MAX_U32:
            raise ValueError(f"station_id {station_id!r} must be an integer in [0, {MAX_U32}]")
        cycle_ms = round(config.cycle_s * 1000.0)
        if cycle_ms < 1:
            raise ValueError(f"cycle_s {config.cycle_s} is shorter than 1 ms")
        self.station_id = station_id
        self.config = config
        self.seed = int(seed)
        self._cycle_ms = cycle_ms
        self._detector = Detector(config)
        self._store = MessageStore(station_id, config.capacity, config.max_age_s)
        self._seq = 0
        self._next_cycle_ms: int | None = None
        self._last_t_ms: int | None = None
        self.x_m: float | None = None
        self.v_mps: float | None = None
        self.carriageway: int | None = None
        self._here: Receiver | None = None  # (x_m, carriageway) for the store, built once per sample
        self.stale = False
        self._new_fronts: set[FrontType] = set()  # fronts with new own-carriageway messages
        self._predictions: dict[FrontType, Prediction] = {}  # the active ones (obu/core/warning.py)
        self._warnings = WarningLifecycle(tuple(int(f) for f in PREDICTED_FRONTS))
        self._tracker = FrontTracker() if config.method == "tracking" else None
        self._gate = security if config.secured else None
        self._wire = wire_of(config)  # the packet format of [ivc] wire (obu/wire/ivc.py)
        # the records a broadcast carries under its budget; their block ((version, k), block, n, digest)
        self._budgeted = BudgetedRecords(len(self._wire.block([b"\0"])) - 1)
        self._block: tuple[tuple[int, int], bytes, int, bytes] = ((-1, -1), b"", 0, b"")
        self._heard: set[int] = set()  # senders heard within range since the last cycle
        self._history: list[tuple[int, float, int]] = []  # (t_ms, x_m, carriageway): path history
        self._counters: dict[str, int] = dict.fromkeys(CORE_COUNTER_NAMES, 0)
        channel = channel_config_of(config)  # beyond i.i.d. loss: obu/core/channel_step.py
        self._channel = None if iid_only(channel) else ChannelStep(self.seed, station_id, channel, cycle_ms)

    # ------------------------------------------------------------------ read-only state
    @property
    def predictions(self) -> dict[FrontType, Prediction]:
        """The latest prediction per front type while its warning is active (a newer prediction
        replaces it; it ends when the warning is cleared: front passed or no stored support)."""
        return dict(self._predictions)

    def warnings(self) -> list[Warning]:
        """This cycle's JamWarning per predicted front type (none / active / cleared, front id)."""
        return self._warnings.warnings()

    @property
    def counters(self) -> dict[str, int]:
        out = dict(self._counters)
        out.update({f"store_{k}": v for k, v in self._store.counters.items()})
        if self._channel is not None:  # only with channel faults beyond i.i.d. loss
            ch = self._channel.counters
            out.update(lost=out["lost"] + ch["lost"], duplicated=ch["duplicated"], delayed=ch["delayed"],
                       delayed_pending=self._channel.held)
        if self._gate is not None:
            out.update(self._gate.counters)
        return out

    @property
    def security(self) -> Any:
        """The security gate (None: unsigned)."""
        return self._gate

    @property
    def stored_count(self) -> int:
        return len(self._store)

    def messages(self) -> list[JamFrontMessage]:
        """The stored messages in packet order."""
        return self._store.messages()

    @property
    def next_cycle_t_s(self) -> float | None:
        return None if self._next_cycle_ms is None else self._next_cycle_ms / 1000.0

    # ------------------------------------------------------------------ own vehicle
    def on_sample(self, t_s: float, v_mps: float, x_m: float, carriageway: int) -> list[Event]:
        """One own-vehicle sample (speed, position, carriageway at GNSS time t_s)."""
        reason = sample_refusal(t_s, v_mps, x_m, carriageway, self._last_t_ms)
        if reason is not None:
            self._counters["bad_samples"] += 1
            return [Rejected(_event_t(t_s), f"sample: {reason}")]
        t_ms = _t_ms(t_s)
        t = t_ms / 1000.0
        events: list[Event] = self._release(t_ms)  # delayed packets of earlier cycles come first
        self._last_t_ms = t_ms
        if self._next_cycle_ms is None:
            self._next_cycle_ms = -(-t_ms // self._cycle_ms) * self._cycle_ms
        v_mps = float(v_mps)
        x_m = float(x_m)
        cw = int(carriageway)
        self.x_m, self.v_mps, self.carriageway = x_m, v_mps, cw
        self._counters["samples"] += 1
        if self.stale:
            self._counters["stale_samples"] += 1
            triggers = self._detector.track_position(t, v_mps, x_m, cw)
        else:
            triggers = self._detector.update(t, v_mps, x_m, cw)
        for trig in triggers:
            msg = JamFrontMessage(self.station_id, self._seq % self._wire.seq_modulus, trig.front, cw,
                                  trig.x_m, t)
            self._seq += 1
            self._counters["detections"] += 1
            events.append(Detection(t, msg.origin_id, msg.seq, int(msg.front), cw, msg.x_m, v_mps,
                                    trig.v_ema_mps))
            try:
                state = OwnState(t, x_m, v_mps, cw)
                if self._gate is None:
                    record, stored = self._wire.own_record(self.station_id, msg, state, self._history)
                else:
                    record, stored = self._wire.own_record(self.station_id, msg, state, self._history,
                                                           signer=self._gate.signer)
            except ValueError as exc:  # a position the format cannot carry (off the map's earth)
                self._counters["encode_errors"] += 1
                events.append(Rejected(t, f"message: {exc}"))
                continue
            events.extend(self._store.add_own(t, stored, record))  # own messages are not predicted from
        self._track_history(t_ms, x_m, cw)
        return events

    def _track_history(self, t_ms: int, x_m: float, cw: int) -> None:
        """Path history for DENM traces: a point each HISTORY_SPACING_M of travel, the last
        HISTORY_POINTS of them (about the last 200 m); a step back or a carriageway change
        starts it again."""
        h = self._history
        if h:
            d = x_m - h[-1][1] if cw == 0 else h[-1][1] - x_m
            if h[-1][2] != cw or d < 0.0:
                h.clear()
            elif d < HISTORY_SPACING_M:
                return
        h.append((t_ms, x_m, cw))
        if len(h) > HISTORY_POINTS:
            del h[0]

    def set_stale(self, t_s: float, stale: bool) -> list[Event]:
        """Input validity: while stale no detection and no prediction; the EMA restarts after."""
        stale = bool(stale)
        if stale == self.stale:
            return []
        self.stale = stale
        self._detector.reset()
        return [Fault(_event_t(t_s), stale)]

    # ------------------------------------------------------------------ communication cycle
    def cycle_due(self, t_s: float) -> bool:
        """True when t_s has reached the next grid point of the communication cycle."""
        return self._next_cycle_ms is not None and _valid_t(t_s) and _t_ms(t_s) >= self._next_cycle_ms

    def on_cycle(self, t_s: float) -> tuple[bytes, list[Event]]:
        """Prune, predict (fronts with new own-carriageway messages), update the warnings
        (``WarningChange`` events; obu/core/warning.py), build the packet.

        Returns ``(b"", [])`` if there is no own position yet (nothing can be sent).
        Raises ValueError for a time that is not a finite number in [0, MAX_T_S].
        """
        if not _valid_t(t_s):
            raise ValueError(f"on_cycle: t_s = {t_s!r} is not a valid time")
        t_ms = _t_ms(t_s)
        t = t_ms / 1000.0
        released = self._release(t_ms)
        self._next_cycle_ms = (t_ms // self._cycle_ms + 1) * self._cycle_ms
        self._counters["cycles"] += 1
        heard = len(self._heard)  # the stations this one shares the channel with (last cycle)
        self._heard.clear()
        if self.x_m is None or self.carriageway is None or self.v_mps is None:
            self._counters["cycles_without_position"] += 1
            return b"", released
        events: list[Event] = released
        events.extend(self._store.prune(t, self.x_m, self.carriageway))
        if self.stale:
            self._counters["predictions_skipped_stale"] += bool(self._new_fronts)
        else:
            msgs = self._store.messages() if self._new_fronts else []
            held: dict[tuple[int, int], JamFrontMessage] = {}  # what a prediction used, for the log
            for front in PREDICTED_FRONTS:
                if front not in self._new_fronts:
                    continue
                if self._tracker is None:
                    p = predict(msgs, front, t, self.x_m, self.v_mps, self.carriageway, self.config.window_s,
                                self.station_id)
                else:
                    tp = self._tracker.update(msgs, front, t, self.x_m, self.v_mps, self.carriageway,
                                              self.config.window_s, self.station_id)
                    p = None if tp is None else tp.prediction
                if p is not None:
                    held = held or {(m.origin_id, m.seq): m for m in msgs}
                    p = replace(p, used=tuple((held[k].t_s, held[k].x_m) for k in p.keys))
                    self._predictions[front] = p
                    self._counters["predictions"] += 1
                    events.append(p)
            self._new_fronts.clear()
        events.extend(self._update_warnings(t, self.x_m, self.carriageway))
        try:
            payload = self._encode(t, heard)
        except ValueError as exc:  # an own position the format cannot carry: nothing is sent
            self._counters["encode_errors"] += 1
            events.append(Rejected(t, f"packet: {exc}"))
            return b"", events
        self._counters["packets_sent"] += 1
        events.append(Sent(t, self._block[2], len(payload)))
        return payload, events

    def _update_warnings(self, t: float, x_m: float, carriageway: int) -> list[WarningChange]:
        """The lifecycle after this cycle's predictions; only active predictions are held."""
        changes = self._warnings.update(t, self._predictions, x_m, carriageway, self._store.__contains__)
        active = self._warnings.active()
        if len(active) != len(self._predictions):
            self._predictions = {f: p for f, p in self._predictions.items() if int(f) in active}
        return changes

    def _encode(self, t: float, heard: int) -> bytes:
        version = self._store.version
        budget = budget_bytes(self.config.channel_share_bps, self.config.cycle_s, heard)
        k, left_out = self._budgeted.select(version, lambda: self._store.records(MAX_MESSAGES),
                                            self._store.messages, budget)  # limit: capacity > MAX_MESSAGES
        if k >= 0:
            self._counters["budget_limited"] += 1
            self._counters["budget_left_out"] += left_out
        if self._block[0] != (version, k):
            chosen = self._budgeted.chosen(k)
            digest = b"" if self._gate is None else self._wire.frames_digest(chosen)
            self._block = ((version, k), self._wire.block(chosen), len(chosen), digest)
        assert self.x_m is not None and self.v_mps is not None and self.carriageway is not None
        state = OwnState(t, self.x_m, self.v_mps, self.carriageway)
        if self._gate is None:
            return self._wire.broadcast(self.station_id, state, self._block[1], self._block[2])
        full, requests = self._gate.sender_signer_args(_t_ms(t))
        return self._wire.broadcast(self.station_id, state, self._block[1], self._block[2], self._gate.signer,
                                    self._block[3], full, requests)

    # ------------------------------------------------------------------ receiving
    def on_packet(self, t_s: float, payload: bytes) -> list[Event]:
        """Decode strictly (a PacketError is counted and logged as 'rejected'), then receive."""
        self._counters["packets_rx"] += 1
        try:
            view = self._wire.decode(payload)
        except PacketError as exc:
            self._counters["rejected"] += 1
            return [Rejected(_event_t(t_s), f"packet: {exc}")]
        return self._receive(t_s, view)

    def on_packet_decoded(self, t_s: float, packet: Any) -> list[Event]:
        """The same rules for an already decoded packet (a radio decodes each packet once).

        A view of this core's format (``wire_of(config).decode``) is valid by construction and
        shared as is; with jf1, a Packet built by other code is validated first; anything else
        becomes 'rejected'.
        """
        self._counters["packets_rx"] += 1
        if not isinstance(packet, self._wire.view_types):
            try:
                if self._wire.name != "jf1":
                    raise PacketError(f"a {type(packet).__name__} is no decoded {self._wire.name} broadcast")
                packet = decode_packet_view(encode_packet(packet))
            except (PacketError, AttributeError, TypeError) as exc:
                self._counters["rejected"] += 1
                return [Rejected(_event_t(t_s), f"packet: {exc}")]
        return self._receive(t_s, packet)

    def _receive(self, t_s: float, p: Any) -> list[Event]:
        c = self._counters
        if not _valid_t(t_s):
            c["rejected"] += 1
            return [Rejected(0.0, f"packet: receive time t_s = {t_s!r} is not valid")]
        t_ms = _t_ms(t_s)
        events = self._release(t_ms) if self._channel is not None else []
        if p.sender_id == self.station_id:
            c["own_packets"] += 1
            return events
        own_x, own_cw = self.x_m, self.carriageway
        if own_x is None or own_cw is None:
            c["no_position"] += 1
            return events
        if abs(p.sender_x_m - own_x) > self.config.range_m:
            c["out_of_range"] += 1
            return events
        if self._channel is not None:  # burst loss, duplicates, delay (obu/core/channel_step.py)
            for _ in range(self._channel.arrive(t_ms, p, p.sender_id, _t_ms(p.sender_t_s))):
                events.extend(self._accept(t_ms / 1000.0, p))
            return events
        prob = self.config.loss_probability
        if prob > 0.0 and loss_uniform(self.seed, self.station_id, p.sender_id,
                                       _t_ms(p.sender_t_s)) < prob:
            c["lost"] += 1
            return []
        return self._accept(t_ms / 1000.0, p)

    def _release(self, t_ms: int) -> list[Event]:
        """The held (delayed) copies due before ``t_ms``, handled now at their due time."""
        if self._channel is None or not self._channel.held:
            return []
        events: list[Event] = []
        for due_ms, p in self._channel.release(t_ms):
            events.extend(self._accept(due_ms / 1000.0, p))
        return events

    def _accept(self, t: float, p: Any) -> list[Event]:
        """Direction rule, relay rule, store: the rules after the channel."""
        c = self._counters
        own_x, own_cw = self.x_m, self.carriageway
        assert own_x is not None and own_cw is not None
        self._heard.add(p.sender_id)  # on the channel, whichever direction it drives
        if p.sender_carriageway == own_cw:  # transversal hopping: opposite direction only
            c["wrong_direction_packets"] += 1
            self._store.counters["wrong_direction"] += len(p.ids)
            return []
        t_ms = _t_ms(t)
        gate = self._gate
        if gate is not None:
            if gate.check_sender(p, t_ms) is not None:
                return []  # counted by the gate (sec_*, plaus_*)
            p = gate.check_messages(p, t_ms)
        c["packets_accepted"] += 1
        c["unsupported_messages"] += getattr(p, "unsupported", 0)  # DENMs not ours (denm format)
        here = self._here
        if here is None or here.x_m != own_x or here.carriageway != own_cw:
            here = self._here = Receiver(own_x, own_cw)
        allowed = p if self.config.relay else strict_subset(p, p.sender_id, own_cw)
        if allowed is not p:
            c["relay_refused"] += len(p.ids) - len(allowed.ids)
        added, dropped = self._store.receive(t, allowed, here)
        for m in added:
            if m.carriageway == own_cw and m.front != FrontType.DUMMY:
                self._new_fronts.add(m.front)
        events: list[Event] = [Received(t, p.sender_id, p.sender_x_m, len(p.ids), len(added))]
        events.extend(dropped)
        return events


__all__ = ["Dropped", "ObuCore", "loss_uniform"]
