"""In-process mode: the OBU cores of all equipped vehicles driven in one process by the traffic engine.

The same objects and the same order as the process mode (docs/DESIGN.md), without processes, CAN
buses or zenoh:

- an OBU (``ObuCore(station_id=vid, config, seed)``) is created when an equipped vehicle enters
  and removed when it leaves; its events go to ``events/obu-<vid>.jsonl``;
- per step at time t, in ascending vid: the vehicle's frames are made as in every mode and read by
  the OBU's ``VehicleInputDecoder`` as on the CAN bus (``simbridge.vehinputs``, where the traffic
  is stepped: also in its child process, ahead of the cores), and the decoded sample goes to the
  core (``apply_sample``); so positions and speeds are quantised as in the process mode;
- then, for every OBU whose cycle is due, ``on_cycle(t)`` (ascending vid) collects the packets;
- then the cycle's packets, published on the in-memory air (``InProcessRadio``), are handed to the
  OBUs by the rule of every run mode (``obu.io.reception.route``: decoded once, own station
  skipped, range prefilter) in ascending sender id; the core applies the exact range rule.
  The core counters ``packets_rx``/``out_of_range`` count what the prefilter lets through, so
  they differ between run modes; the event logs do not.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from obu.core.config import ObuConfig
from obu.core.events import Event
from obu.core.obu_core import ObuCore
from obu.io.gcpolicy import collecting_less
from obu.io.reception import PREFILTER_MARGIN_M, Heard, Reception, route
from obu.io.seclog import refusals
from obu.wire.canframes import VehicleSample
from obu.wire.ivc import wire_of
from simbridge.vehinputs import VehicleInput

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    """What a run mode returns: where it wrote, what it counted, how long it took."""

    out_dir: Path
    paths: dict[str, Path] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    sim_s: float = 0.0
    mode: str = "inprocess"

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf


def apply_sample(core: ObuCore, sample: VehicleSample | None) -> list[Event]:
    """Hand one decoded CAN sample to the core, as the OBU process loop does.

    A stale input is reported to the core (no detection, no prediction) and, if a position is
    known, the sample still moves the vehicle; a sample without any valid position is dropped.
    """
    if sample is None:
        return []
    events = core.set_stale(sample.t_s, sample.stale)
    if math.isnan(sample.x_m) or math.isnan(sample.v_mps):
        return events
    events.extend(core.on_sample(sample.t_s, sample.v_mps, sample.x_m, sample.carriageway))
    return events


class InProcessAir(Reception):
    """What the in-process OBUs broadcast in a cycle: a ``Reception`` that every ``InProcessRadio``
    publishes into (nothing is ever in flight, so ``wait_for`` returns at once)."""

    def poll(self) -> list[bytes]:
        return [p for _, _, p in self.take()]

    def close(self) -> None:
        pass


class InProcessRadio:
    """One OBU's radio on the in-process air (a ``obu.io.radio.Radio``)."""

    __slots__ = ("_air", "station")

    def __init__(self, air: InProcessAir, station: int) -> None:
        self._air = air
        self.station = station

    def publish(self, payload: bytes, t_s: float, x_m: float, carriageway: int) -> None:
        self._air.hear_from(self.station, payload, round(t_s * 1000.0))

    def poll(self) -> list[bytes]:
        return self._air.poll()

    def wait_for(self, senders: set[int], timeout_s: float, abort: Any = None,
                 cycle_ms: int | None = None) -> set[int]:
        return self._air.wait_for(senders, timeout_s, abort, cycle_ms)

    def take(self, cycle_ms: int | None = None) -> list[Heard]:
        return self._air.take(cycle_ms)

    @property
    def bad_keys(self) -> int:
        return self._air.bad_keys

    @property
    def late(self) -> int:
        return self._air.late

    def close(self) -> None:
        pass


class _Obu:
    __slots__ = ("can_rejected", "core", "events", "radio")

    def __init__(self, vid: int, config: ObuConfig, seed: int, air: InProcessAir,
                 security: Any = None) -> None:
        self.core = ObuCore(vid, config, seed, None if security is None else security(vid))
        self.radio = InProcessRadio(air, vid)
        self.events: list[str] = []
        self.can_rejected = 0  # its decoder's refused frames and fixes, as of the last step


class InProcessFleet:
    """All OBU cores of a run and the in-memory radio; driven one traffic step at a time (no I/O).

    ``step(t_s, inputs)`` takes the equipped vehicles' inputs after the traffic step
    (``simbridge.vehinputs.VehicleInputs.read``: ascending vid). Vehicles absent from one step to
    the next have left: their OBU's lines are handed to ``on_close(vid, lines)``.
    """

    def __init__(self, config: ObuConfig, seed: int, on_close=None, *, prefilter: bool = True,
                 security: Any = None, capture: Any = None) -> None:
        self.config = config
        self.seed = seed
        # security: station id -> the core's SecurityGate (credentials handed directly in this mode)
        self._security = security
        self._obus: dict[int, _Obu] = {}
        self._air = InProcessAir()
        self._on_close = on_close
        self._decode = wire_of(config).decode  # the run's one wire format (a lookup per cycle otherwise)
        # prefilter False: every packet to every OBU (the core's exact rule alone; for tests)
        self._reach_m = config.range_m + PREFILTER_MARGIN_M if prefilter else math.inf
        self.counters: dict[str, int] = {"obus_started": 0, "obus_stopped": 0, "encode_errors": 0,
                                         "packets_built": 0, "packets_delivered": 0, "events": 0}
        self.live: Any = None  # a deque that gets (vid, event lines) as they happen (the live view)
        self.capture = capture  # a simbridge.ivcpcap.BroadcastCapture ([record] pcap), or None

    @property
    def active(self) -> list[int]:
        return sorted(self._obus)

    def _close(self, vid: int) -> None:
        obu = self._obus.pop(vid)
        if obu.core.security is not None and refusals(obu.core.security):
            log.warning("OBU %d security refusals: %s", vid, refusals(obu.core.security))
        self.counters["obus_stopped"] += 1
        for k, v in obu.core.counters.items():
            self.counters[f"core_{k}"] = self.counters.get(f"core_{k}", 0) + v
        self.counters["can_rejected"] = self.counters.get("can_rejected", 0) + obu.can_rejected
        if self._on_close is not None:
            self._on_close(vid, obu.events)

    def revoke(self, crl: bytes) -> None:
        """Hand a signed revocation list to every running OBU (each gate checks it first)."""
        for obu in self._obus.values():
            gate = obu.core.security
            if gate is not None:
                gate.apply_crl(crl)

    def close_all(self) -> None:
        for vid in list(self._obus):
            self._close(vid)

    def step(self, t_s: float, inputs: list[VehicleInput]) -> None:
        """Each vehicle's sample to its core (an OBU made for a new vehicle), then the cycle."""
        present = {i.vid for i in inputs}
        for vid in [v for v in self._obus if v not in present]:
            self._close(vid)
        obus = self._obus
        for vid, sample, error, can_rejected in inputs:
            obu = obus.get(vid)
            if obu is None:
                obu = obus[vid] = _Obu(vid, self.config, self.seed, self._air, self._security)
                self.counters["obus_started"] += 1
            obu.can_rejected = can_rejected
            if error:  # a value CAN cannot carry: the bus saw no frame
                self.counters["encode_errors"] += 1
                log.warning("vehicle %d at t=%.3f: %s", vid, t_s, error)
                continue
            self._log(obu, apply_sample(obu.core, sample))
        self._cycle(t_s)

    def _cycle(self, t_s: float) -> None:
        """Communication cycle: every due OBU builds and publishes its packet, then the cycle's
        packets are handed to the OBUs (``route``)."""
        obus = self._obus
        built = 0
        for vid in sorted(obus):
            obu = obus[vid]
            core = obu.core
            if core.cycle_due(t_s):
                payload, evs = core.on_cycle(t_s)
                self._log(obu, evs)
                if payload:
                    obu.radio.publish(payload, t_s, core.x_m, core.carriageway)
                    built += 1
        if not built:
            return
        self.counters["packets_built"] += built
        heard = self._air.take(round(t_s * 1000.0))
        if self.capture is not None:
            self.capture.write_cycle(round(t_s * 1000.0), heard)
        order = sorted(obus)
        handed = route(heard, [(vid, obus[vid].core.x_m) for vid in order], self._reach_m,
                       decode=self._decode)
        for rvid in order:
            items = handed[rvid]
            if not items:
                continue
            obu = obus[rvid]
            core = obu.core
            self.counters["packets_delivered"] += len(items)
            for p in items:
                evs = core.on_packet(t_s, p) if isinstance(p, bytes) else core.on_packet_decoded(t_s, p)
                if evs:
                    self._log(obu, evs)

    def _log(self, obu: _Obu, events: list[Event]) -> None:
        if events:
            lines = [e.to_json() for e in events]
            obu.events.extend(lines)
            self.counters["events"] += len(events)
            if self.live is not None:
                self.live.append((obu.core.station_id, lines))


def write_event_log(events_dir: Path, vid: int, lines: list[str]) -> Path:
    """Append one OBU's event lines to ``events/obu-<vid>.jsonl`` (one event per line)."""
    path = events_dir / f"obu-{vid}.jsonl"
    with path.open("a", encoding="utf-8") as f:
        for line in lines:
            f.write(line)
            f.write("\n")
    lines.clear()
    return path


def run_inprocess(scenario: Any, out_dir: str | Path, *, progress: bool = True,
                  observer: Any = None, traffic_ahead: bool | None = None) -> RunResult:
    """Run the scenario with all OBU cores in this process; write the run folder (DESIGN.md).
    ``traffic_ahead``: the traffic in a child process on the other core (None: where it helps,
    ``simbridge.inprocess_traffic.ahead_wanted``; never with an ``observer``, which reads whole
    snapshots); the same run folder either way."""
    from simbridge import recorder as rec
    from simbridge.attack_plan import refuse_inprocess
    from simbridge.inprocess_traffic import ahead_wanted, open_traffic_steps

    refuse_inprocess(scenario)  # an [attack] needs zenoh
    out = Path(out_dir)
    events_dir = out / "events"
    events_dir.mkdir(parents=True, exist_ok=True)
    for old in events_dir.glob("obu-*.jsonl"):
        old.unlink()  # a fresh run: never append to a previous run's logs
    wall0 = time.perf_counter()
    config = scenario.obu_config()
    ahead = ahead_wanted(scenario, observer, traffic_ahead)
    with collecting_less(), open_traffic_steps(scenario, out, ahead) as traffic:  # obu/io/gcpolicy.py
        capture = None
        if scenario.record_can or scenario.record_pcap:
            rec.write_obu_config(out, scenario)  # what `obu replay --config` needs
        if scenario.record_pcap:
            from simbridge.ivcpcap import IVC_PCAP, BroadcastCapture

            capture = BroadcastCapture(out / IVC_PCAP, config.start_utc)
        security, revocations = _security(scenario, config, out if scenario.record_can else None)
        fleet = InProcessFleet(config, int(scenario.seed), security=security, capture=capture,
                               on_close=lambda vid, lines: write_event_log(events_dir, vid, lines))
        if observer is not None:  # e.g. simbridge.view's LiveObserver
            fleet.live = observer.lines
            observer.open("inprocess", lambda: dict(fleet.counters), tail_logs=False)
        _drive(fleet, traffic, revocations, observer, progress, capture)
    counters = dict(fleet.counters)
    wall = time.perf_counter() - wall0
    run_json = rec.write_run_json(out, scenario, {"mode": "inprocess", "counters": counters})
    if observer is not None:
        observer.close({"counters": counters, "rtf": traffic.t_s / wall if wall > 0 else None})
    paths = {"trajectories": out / rec.TRAJECTORIES, "run_json": run_json}
    result = RunResult(out_dir=out, paths=paths, counters=counters, wall_s=wall,
                       sim_s=traffic.t_s, mode="inprocess")
    result.paths.setdefault("events", events_dir)
    if capture is not None:
        result.paths["pcap"] = capture.path
    return result


def _drive(fleet: InProcessFleet, traffic: Any, revocations: Any, observer: Any, progress: bool,
           capture: Any) -> None:
    """Every traffic step through the fleet; every OBU's log flushed and the capture closed, also
    after an error (also one of the traffic's start, which a child process says only now)."""
    bar: StepBar | None = None
    try:
        n_steps = traffic.n_steps
        bar = _progress(progress, n_steps)
        for k, (t_s, inputs, snap) in enumerate(traffic.steps()):
            if revocations is not None:
                crl = revocations.due(t_s)
                if crl is not None:
                    fleet.revoke(crl)
            fleet.step(t_s, inputs)
            if observer is not None:
                observer.step(t_s, snap)
            if bar is not None and (k % 200 == 0 or k == n_steps - 1):
                bar.update(k + 1)
    finally:
        fleet.close_all()
        if capture is not None:
            capture.close()
            fleet.counters.update(capture.counters())
        if bar is not None:
            bar.close()


def _security(scenario: Any, config: ObuConfig, record_dir: Path | None = None) -> tuple[Any, Any]:
    """(station -> SecurityGate, RevocationSchedule) of a signed run; (None, None) unsigned.
    ``record_dir``: keep each vehicle's credentials there (``simbridge.security.record_credentials``)."""
    if not config.secured:
        return None, None
    from obu.core.verify import VerdictCache
    from obu.wire.timebase import TimeBase
    from simbridge.security import RevocationSchedule, record_credentials, run_pki, security_settings

    settings = security_settings(scenario)
    pki = run_pki(scenario, settings)
    # one process: every core shares the message verdicts, each kept while its DENM may be sent
    cache = VerdictCache(retain_us=round(config.max_age_s * 1e6))
    period_ms = round(settings.certificate_period_s * 1000.0)
    schedule = RevocationSchedule(pki, settings, TimeBase.from_utc(config.start_utc))

    def gate(vid: int) -> Any:
        cred = pki.credentials(vid, certificate_period_ms=period_ms)
        if record_dir is not None:
            record_credentials(record_dir, vid, cred.to_bytes())
        return cred.gate(config, cache)
    return gate, schedule


class StepBar:
    """A rich progress bar over steps."""

    def __init__(self, total: int, label: str) -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self._p = Progress(TextColumn(f"[bold]{label}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                           TimeRemainingColumn())
        self._task = self._p.add_task(label, total=total)
        self._p.start()

    def update(self, done: int) -> None:
        self._p.update(self._task, completed=done)

    def close(self) -> None:
        self._p.stop()


def _progress(enabled: bool, total: int, label: str = "in-process run") -> StepBar | None:
    return StepBar(total, label) if enabled else None
