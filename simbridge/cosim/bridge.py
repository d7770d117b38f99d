"""The co-simulation run loop (shell): the traffic engine against real OBU host processes.

Per step (the lockstep protocol of ``obu/cosim/protocol.py``, bridge side):

    engine.step -> leave: Release -> enter: Assign + wait Ready -> CAN frames
    -> (barrier step) wait StepAck of every station -> (cycle) CycleClose -> wait CloseAck
    -> (barrier step) wait Released of the stations released since the last one, close their
       buses -> drain OBU frames
    -> (real time) sleep until the step's wall-clock deadline, report the lag

Only barrier steps (``LockstepBarrier.is_barrier``: the cycle steps and the step before each) are
acked and waited for; between them the OBUs work through their frames in their own time (in
lockstep those frames are held back and sent with the barrier step's: ``held.HeldFrames``).

The pieces are objects of their own: the hosts (``hosts.HostPool``), the control channel
(``control.ControlChannel``), what a wait still waits for (``barrier.LockstepBarrier``, pure), the
buses (``simbridge.canbus.VehicleBusBank``) and the pacing (``pacing.RateKeeper``). This module
only owns the deadlines and what a fault means: every wait has a timeout, a fault is logged,
counted and listed in ``cosim.json``, a host that dies is noticed within a poll interval (its
stations are dropped, or restarted with ``restart_killed``). A signed run's keys go out through
``simbridge.cosim.keys.CredentialDrop``; ``[record] pcap`` is ``simbridge.ivcpcap.BridgeCapture``.
"""

from __future__ import annotations

import json
import logging
import signal
import time
import uuid
from pathlib import Path
from typing import Any

from obu.core.config import ObuConfig
from obu.core.geo import geometry_of
from obu.cosim import protocol as cp
from obu.io.configfile import DEFAULT_OBU_CONFIG_PATH
from obu.io.tls import ensure_issued
from simbridge.attack import AttackDriver
from simbridge.canbus import VehicleBusBank
from simbridge.cosim.barrier import LockstepBarrier, publishers
from simbridge.cosim.control import ControlChannel, run_control_key
from simbridge.cosim.held import HeldFrames, holds_frames
from simbridge.cosim.hosts import CosimError, Host, HostPool
from simbridge.cosim.pacing import RateKeeper
from simbridge.cosim.report import write_report
from simbridge.cosim.settings import CosimSettings, endpoints, full_obu_tree, router_hosts
from simbridge.cosim.signals import stop_on_signals
from simbridge.cosim.turnover import StationTurnover
from simbridge.inprocess import RunResult, StepBar
from simbridge.recorder import open_recording

log = logging.getLogger(__name__)

__all__ = ["Bridge", "CosimError"]

REAP_INTERVAL_S = 0.2  # a barrier wait that keeps receiving still looks for dead hosts this often


class Bridge(StationTurnover):
    """One co-simulation run: ``Bridge(scenario, out_dir, fleet=...).run()``."""

    def __init__(self, scenario: Any, out_dir: str | Path, *, fleet: bool, progress: bool,
                 observer: Any = None) -> None:
        self.scenario = scenario
        self.observer = observer  # e.g. simbridge.view's LiveObserver: open(), step() per step, close()
        self.out = Path(out_dir)
        self.fleet = fleet
        self.progress = progress
        raw = getattr(scenario, "raw", None)
        self.settings = CosimSettings.from_tree(raw.get("cosim") if isinstance(raw, dict) else None)
        self.mode = "fleet" if fleet else "process"
        self.run_id = uuid.uuid4().hex[:12]
        self.obu_tree = full_obu_tree(scenario)
        self.seed = int(scenario.seed)
        self.t_s = 0.0
        self.barrier = LockstepBarrier()  # its step and cycle are set in run()
        self._barrier_step = True  # whether the current step is waited for
        self._last_sent: dict[int, int] = {}  # vid -> the last step (ms) its frames were sent at
        self._releasing: list[int] = []   # released since the last barrier step (turnover.py)
        self._shutting: list[Host] = []
        self.faults: list[dict[str, Any]] = []
        self.restart: set[int] = set()   # vids whose OBU died and is to be restarted
        self.no_obu: set[int] = set()    # vids whose OBU could not be (re)started
        self.counters: dict[str, int] = {
            "steps": 0, "obus_started": 0, "obus_stopped": 0, "obus_killed": 0, "obus_restarted": 0,
            "hosts_started": 0, "encode_errors": 0, "cycles": 0, "packets_published": 0,
            "step_ack_timeouts": 0, "close_ack_timeouts": 0, "packets_missing": 0, "bad_keys": 0,
            "packets_dropped": 0, "ready_failures": 0}
        self.python: str | None = None  # the hosts' interpreter (None: this one)
        self.step_ms = 0  # the traffic step (set in run())
        self.abort = ""  # why the run must end now (a router of the mesh went), "" = go on
        self.control: ControlChannel | None = None
        self.pool: HostPool | None = None
        self.bank: VehicleBusBank | None = None
        self.held: HeldFrames | None = None  # the frames between barrier steps (held.py)
        self.keys: Any = None
        self.capture: Any = None
        self.attack: AttackDriver | None = None

    # the run's state, for tests that watch a run from another thread
    @property
    def hosts(self) -> dict[str, Host]:
        return self.pool.hosts if self.pool is not None else {}

    @property
    def station_host(self) -> dict[int, str]:
        return self.pool.station_host if self.pool is not None else {}

    @property
    def router(self) -> Any:
        return self.control.router

    # ------------------------------------------------------------------ messages and faults
    def _fault(self, kind: str, **info: Any) -> None:
        entry = {"kind": kind, **info}
        self.faults.append(entry)
        log.warning("fault: %s", json.dumps(entry, sort_keys=True))

    def _stop(self, signum: int) -> None:
        """SIGTERM or a first SIGINT: the run ends after this step, with its report and run folder."""
        name = signal.Signals(signum).name
        log.warning("%s: the co-simulation ends after this step (again to end it at once)", name)
        self.abort = self.abort or f"stopped by {name}"

    def _fault_now(self, kind: str, **info: Any) -> None:
        self._fault(kind, **info, t_s=self.t_s)

    def _pump(self, timeout_s: float) -> bool:
        """Handle one message from the hosts; False if none (good) came within the timeout."""
        msg = self.control.recv(timeout_s)
        if msg is None:
            return False
        if self.attack is not None and self.attack.feed(msg):  # the attacker's own messages
            return True
        answered = self.barrier.feed(msg)
        if isinstance(msg, cp.StepAck | cp.Ready):
            pass  # the barrier's
        elif isinstance(msg, cp.Released):  # the barrier's; an OBU that missed its last steps is a fault
            if answered and msg.last_t_ms < self._last_sent.get(msg.station, -1):
                self._fault_now("release_short", vid=msg.station, host=msg.host, read_t_ms=msg.last_t_ms,
                                last_t_ms=self._last_sent[msg.station])
            elif not answered and self.station_host.get(msg.station) == msg.host:
                self._station_closed(msg.station, msg.host)
        elif isinstance(msg, cp.CloseAck):
            if msg.missing:
                self.counters["packets_missing"] += len(msg.missing)
                self._fault("packets_missing", t_ms=msg.t_ms, host=msg.host,
                            pairs=[list(p) for p in msg.missing[:20]], n=len(msg.missing))
            self.counters["bad_keys"] += msg.bad_keys  # (each host's since its last CloseAck)
            self.counters["packets_dropped"] += msg.dropped
        elif isinstance(msg, cp.Hello):
            self.pool.hello(msg.host, msg.pid, msg.capacity, msg.box_key)
        elif isinstance(msg, cp.Bye):
            self.pool.bye(msg.host)
        else:
            self.control.bad_messages += 1
        return True

    def _station_closed(self, station: int, host: str) -> None:
        """A Released nobody asked for (another client of the router can send a Release, or a
        Released): the station is given up; its host is told to release it all the same, so that
        a forged Released does not leave it running beside a fresh OBU."""
        self._fault_now("released_unasked", vid=station, host=host)
        self._give_up(station, hung=False)

    def _wait(self, timeout_s: float) -> None:
        self._pump(timeout_s)
        self._reap()

    def _reap(self) -> None:
        """Notice hosts that died (a joined one: its liveliness token went); their stations are
        killed (and maybe restarted). A router of the mesh that went ends the run."""
        hosts_gone, routers_gone = self.control.liveliness()
        self.pool.lost(hosts_gone)
        for name in sorted(routers_gone):
            self._fault_now("router_lost", router=name)
            self.abort = self.abort or f"router {name} of the mesh is gone (link cut or router ended)"
        for host, stations in self.pool.reap():
            self._fault_now("host_died", host=host.host_id, returncode=host.proc.returncode,
                            stations=stations)
            self.barrier.host_died(host.host_id, stations)
            for station in stations:
                self.held.drop(station)
                self.counters["obus_killed"] += 1
                (self.restart if self.settings.restart_killed else self.no_obu).add(station)

    def _until(self, waiting: Any, deadline: float) -> bool:
        """Handle messages until ``waiting()`` is empty (True) or the deadline passes (False)."""
        last_reap = time.monotonic()
        while waiting():
            if self.abort:  # the run ends after this step: waiting longer cannot help
                return True
            if time.monotonic() > deadline:
                return False
            if not self._pump(0.02) or time.monotonic() - last_reap > REAP_INTERVAL_S:
                self._reap()
                last_reap = time.monotonic()
        return True

    # ------------------------------------------------------------------ barriers
    def _wait_steps(self) -> dict[int, str]:
        t_ms = self.barrier.step_t_ms
        if not self._until(self.barrier.step_waiting, time.monotonic() + self.settings.step_timeout_s):
            self.counters["step_ack_timeouts"] += 1
            silent = sorted(self.barrier.step_waiting())
            self._fault("step_ack_timeout", t_ms=t_ms, stations=silent)
            for station in silent:
                self._give_up(station)
        return self.barrier.end_step()

    def _give_up(self, station: int, *, hung: bool = True) -> None:
        """Give a station up as if its host had died (``hung``: it missed a barrier's ack; else its
        host closed it unasked): its host is told to release it, no barrier waits for it again,
        ``restart_killed`` applies. A hung OBU process of process mode is killed (a fresh OBU must
        not share its bus and log); a fleet host keeps its other stations."""
        host = self.pool.release(station)
        if host is not None and not host.dead:
            self.control.send(host.host_id, cp.Release(station, self._last_sent.get(station, -1)))
            if hung and not self.fleet and not host.joined:
                host.leaving = True
                host.proc.kill()
        self.barrier.station_gone(station)
        self.held.drop(station)
        self.counters["obus_killed"] += 1
        (self.restart if self.settings.restart_killed else self.no_obu).add(station)

    def _close_cycle(self, t_ms: int, published: list[tuple[int, str]]) -> None:
        hosts = self.pool.busy_hosts()
        if not hosts:
            return
        self.barrier.open_close(t_ms, [h.host_id for h in hosts])
        close = cp.CycleClose(t_ms, tuple(published))
        for h in hosts:
            self.control.send(h.host_id, close)
        # the hosts wait up to close_timeout_s for packets themselves; allow for that
        s = self.settings
        deadline = time.monotonic() + s.step_timeout_s + s.close_timeout_s
        if not self._until(self.barrier.close_waiting, deadline):
            self.counters["close_ack_timeouts"] += 1
            order = {hid: h.order for hid, h in self.pool.hosts.items()}
            self._fault("close_ack_timeout", t_ms=t_ms, hosts=sorted(self.barrier.close_waiting(),
                                                                    key=lambda h: (order.get(h, 0), h)))
        self.barrier.end_close()

    # ------------------------------------------------------------------ one step
    def _advance(self, engine: Any, traj: Any) -> tuple[Any, dict[int, Any]]:
        """One traffic step and every equipped vehicle's frames for it (an encode error: None)."""
        engine.step()
        snap = engine.snapshot()
        traj.maybe_record(snap)
        t_s = snap.step_t_s
        eq = snap.equipped
        vids, x_m = snap.vid[eq].tolist(), snap.x_m[eq]
        steps = self.bank.encode_steps(t_s, vids, snap.v_mps[eq], x_m, snap.carriageway[eq])
        frames: dict[int, Any] = {}
        for vid, x, step in zip(vids, x_m.tolist(), steps, strict=True):
            if isinstance(step, ValueError):  # a value CAN cannot carry: the bus sees no frame this step
                frames[vid] = (x, None)
                self.counters["encode_errors"] += 1
                log.warning("vehicle %d at t=%.3f: %s", vid, t_s, step)
            else:
                frames[vid] = (x, step)
        return snap, frames

    def _begin_step(self, frames: dict[int, Any]) -> None:
        self._reap()
        self._stations_enter_and_leave(frames)
        # this step's frames, GnssTime last, to every OBU; the step opens before the first frame
        station_host = self.station_host
        sending = {vid: station_host[vid] for vid, (_x, msgs) in frames.items()
                   if msgs is not None and vid in station_host}
        revoke = self.keys.revocations_due(self.t_s) if self.keys is not None else None
        for host in list(self.pool.hosts.values()) if revoke is not None else ():
            self.control.send(host.host_id, revoke)  # before this step's cycle close: ordered
        t_ms = round(self.t_s * 1000.0)
        self._barrier_step = self.barrier.open_step(t_ms, sending)
        self.held.step(t_ms, {vid: frames[vid][1] for vid in sending}, self._barrier_step)
        self.counters["steps"] += 1

    def _end_step(self) -> None:
        if not self._barrier_step:  # not acked: the OBUs go on with the next step's frames
            self.barrier.end_step()
            return
        t_ms = self.barrier.step_t_ms
        published = publishers(self._wait_steps())
        if published:
            self.counters["cycles"] += 1
            self.counters["packets_published"] += len(published)
            if self.attack is not None:  # the attacker hears this cycle's packets, then adds its own
                published = published + self.attack.cycle(t_ms, published, self._until)
            self._close_cycle(t_ms, published)
            if self.capture is not None and self.capture.cycle(t_ms, published):
                self._fault("pcap_missing", t_ms=t_ms)
        self._finish_releases()  # the stations released since the last barrier step
        # what the OBUs wrote up to this step (before their acks): one poll, then only busy buses
        self.bank.drain(self.t_s)

    # ------------------------------------------------------------------ the run
    def _open(self, key: bytes) -> None:
        s = self.settings
        events_dir = self.out / "events"
        events_dir.mkdir(parents=True, exist_ok=True)
        for old in events_dir.glob("obu-*.jsonl"):
            old.unlink()  # a fresh run: never append to a previous run's logs
        frames_path = self.out / "obu_frames.jsonl"
        frames_path.unlink(missing_ok=True)  # a fresh run, as for the event logs
        (self.out / "obu_exits.jsonl").unlink(missing_ok=True)  # (obu/cosim/station.py EXITS_FILE)
        tls_dir = s.tls_path(self.out)  # with allow_remote (its CA made if absent)
        obu_config = ObuConfig.from_tree(self.obu_tree, base_dir=DEFAULT_OBU_CONFIG_PATH.parent)
        if s.acks == "barrier":  # the steps acked: the cycle steps of the OBUs' grid and the step before
            self.barrier = LockstepBarrier(self.step_ms, round(obu_config.cycle_s * 1000.0))
        if obu_config.secured:
            from simbridge.cosim.keys import CredentialDrop

            recording = s.record_can or getattr(self.scenario, "record_can", False)
            self.keys = CredentialDrop(self.scenario, obu_config, self.out if recording else None)
        self.control = ControlChannel(
            self.run_id, s.router_port, listen=tuple(endpoints(s.router_listen)),
            connect=tuple(endpoints(s.router_connect)), allow_remote=s.allow_remote,
            tls=ensure_issued(tls_dir, "router", router_hosts(s.router_listen)) if tls_dir else None,
            info={"road": s.road, "margin_m": s.margin_m, "close_timeout_s": s.close_timeout_s,
                  "idle_timeout_s": s.idle_timeout_s, "mode": self.mode, "start_utc": obu_config.start_utc},
            key=key)
        self.pool = HostPool(s, self.control, self.out, fleet=self.fleet, counters=self.counters,
                             fault=self._fault_now, wait=self._wait)
        self.pool.zygote_warm = self._zygote_warm()
        if tls_dir:
            ensure_issued(tls_dir, "client")
            self.pool.tls_dir = str(tls_dir)
        if self.python is not None:
            self.pool.python = self.python
        record_can = s.record_can or getattr(self.scenario, "record_can", False)
        self.bank = VehicleBusBank(base_port=s.can_base_port, frames_path=frames_path,
                                   record_dir=(self.out / "can") if record_can else None,
                                   geometry=geometry_of(obu_config),
                                   zenoh_session=self.control.session, zenoh_run=self.run_id)
        self.held = HeldFrames(self.bank, self._last_sent, holds_frames(s))
        self.capture = open_recording(self.scenario, self.out, record_can, self.control.session, s.road,
                                      obu_config.start_utc, s.close_timeout_s)
        self.attack = AttackDriver.of_bridge(self)  # None without [attack]
        if self.observer is not None:
            self.bank.on_outputs = self.observer.frames  # every decoded OBU frame, also those at close
            self.observer.open(self.mode, self.live_counters)

    def live_counters(self) -> dict[str, Any]:
        """The counters so far (read by an observer's thread: plain ints, copied)."""
        return {**self.counters, **self.bank.counters, "frames_sent": self.bank.frames_sent,
                "bad_messages": self.control.bad_messages, "control_refused": self.control.refused,
                "faults": len(self.faults)}

    def _zygote_warm(self) -> dict[str, Any]:
        """What a process-mode zygote builds before its forks: the run's OBU config and, signed,
        the PKI's public anchors (``obu.cosim.zygote.warm``)."""
        warm: dict[str, Any] = {"obu_tree": self.obu_tree}
        if self.keys is not None:
            pki = self.keys.pki
            warm.update(root=pki.root.encoded.hex(), aa=pki.aa.encoded.hex(), crl=pki.crl.hex())
        return warm


    def _close(self) -> None:
        if self.held is not None:  # an abort or an error: what was held goes before the Shutdown
            try:
                self.held.flush()
            except Exception as exc:  # (a bus already gone): the close goes on, said in the log
                log.warning("frames held for the OBUs not sent at the close: %s", exc)
        if self.pool is not None:
            self.pool.shutdown(lambda h: self.control.send(h.host_id, cp.Shutdown("run complete")))
        if self.bank is not None:
            self.bank.close_all(self.t_s)
        for part in (self.attack, self.capture, self.control, self.keys):
            if part is not None:
                part.close()

    def _loop(self, engine: Any, traj: Any, n_steps: int, keeper: RateKeeper | None) -> None:
        bar = StepBar(n_steps, f"{self.mode} run") if self.progress else None
        try:
            if self.fleet:
                self.pool.start_fleet()
                if self.settings.joined_hosts:
                    self.pool.wait_for_joined(self.settings.joined_hosts, self.settings.join_timeout_s,
                                              lambda: bool(self.abort))
            else:
                self.pool.top_up()
            nxt = self._advance(engine, traj) if n_steps and not self.abort else None
            for k in range(n_steps if nxt is not None else 0):
                snap, frames = nxt
                self.t_s = snap.step_t_s
                self._begin_step(frames)
                # the next traffic step and its frames while the OBUs work on this one
                nxt = self._advance(engine, traj) if k + 1 < n_steps else None
                self._end_step()
                if self.observer is not None:
                    self.observer.step(self.t_s, snap)
                if keeper is not None:
                    lag = keeper.keep()
                    if lag > engine.dt_s:
                        log.warning("real time: %.3f s behind at t=%.2f s", lag, self.t_s)
                if bar is not None and (k % 50 == 0 or k == n_steps - 1):
                    bar.update(k + 1)
                if self.abort:
                    log.error("co-simulation ends at t=%.2f s: %s", self.t_s, self.abort)
                    break
            if not self.abort:  # every OBU reads its last frames (maybe not a barrier step) and closes
                self._release(sorted(self.station_host), count=False)
                self._finish_releases()
        finally:
            if bar is not None:
                bar.close()

    def run(self) -> RunResult:
        from simbridge.recorder import TrajectoryRecorder, write_run_json
        from simbridge.trafficsource import open_traffic

        s = self.settings
        key = run_control_key(s, self.out)  # before the folder is touched: a bad key file is a ConfigError
        wall0 = time.perf_counter()
        engine = open_traffic(self.scenario)
        n_steps = round(float(self.scenario.traffic.duration_s) / engine.dt_s)
        keeper = RateKeeper(engine.dt_s / s.realtime_factor) if s.mode == "realtime" else None
        self.step_ms = round(engine.dt_s * 1000.0)
        traj = TrajectoryRecorder(self.out, self.scenario.record_interval_s)
        try:
            with stop_on_signals(self._stop):
                self._open(key)
                log.info("co-simulation %s (%s): run %s, router %s, %d steps", self.mode, s.mode,
                         self.run_id, self.control.endpoint, n_steps)
                self._loop(engine, traj, n_steps, keeper)
        finally:
            engine.close()
            self._close()
            traj_path = traj.close()
        wall = time.perf_counter() - wall0
        counters = write_report(self, engine, wall, keeper)
        if self.observer is not None:
            self.observer.close({"counters": self.live_counters(),
                                 "rtf": engine.t_s / wall if wall > 0 else None})
        run_json = write_run_json(self.out, self.scenario, extra={"mode": self.mode})
        if self.abort:
            raise CosimError(f"the run ended at t={self.t_s:.2f} s: {self.abort} "
                             f"(see {self.out / 'cosim.json'})")
        paths = {"run_json": run_json, "trajectories": traj_path, "events": self.out / "events",
                 "cosim": self.out / "cosim.json"}
        return RunResult(out_dir=self.out, paths=paths, counters=counters, wall_s=wall, sim_s=engine.t_s,
                         mode=self.mode)

