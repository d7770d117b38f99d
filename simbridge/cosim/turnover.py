"""Stations entering and leaving a co-simulation run (shell; a part of ``bridge.Bridge``).

Entering: ``Assign`` to a host with room, then wait for every ``Ready`` (the station has
subscribed at its entry position). Leaving: ``Release(station, last step)``; at the next barrier
step simbridge waits for every ``Released`` (the OBU read its frames up to its last step, which
need not have been a barrier step), then closes the buses and reads what it wrote.
"""

from __future__ import annotations

import time
from typing import Any

from obu.cosim import protocol as cp
from simbridge.cosim.barrier import HOST_DIED


class StationTurnover:
    """The bridge's station starts and ends (mixed into ``Bridge``, whose state it uses)."""

    # the bridge's (set in Bridge.__init__ / _open)
    pool: Any
    bank: Any
    barrier: Any
    control: Any
    keys: Any
    settings: Any
    counters: dict[str, int]
    fleet: bool
    out: Any
    obu_tree: dict[str, Any]
    seed: int
    t_s: float
    no_obu: set[int]
    restart: set[int]
    _last_sent: dict[int, int]
    held: Any  # held.HeldFrames
    _releasing: list[int]  # vids released since the last barrier step, in release order
    _shutting: list[Any]   # their hosts to shut down once released (no recycling)

    def _assign(self, vid: int, x_m: float) -> None:
        host = self.pool.acquire()
        # a host that joined may be on another machine: its vehicles' buses go over zenoh
        zenoh_can = host.joined or self.settings.can_transport == "zenoh"
        # (its frames tagged with the host's own key: another host cannot write them)
        ep = (self.bank.open(vid, "zenoh", self.control.host_key(host.host_id), self.t_s) if zenoh_can
              else self.bank.open(vid, t_s=self.t_s))
        events = self.out / "events" / f"obu-{vid}.jsonl"
        path, box = "", b""
        if self.keys is not None:  # a joined host: sealed to its key; a local one: a 0600 file
            if host.joined:
                box = self.keys.sealed_credentials(vid, host.box_key, self.control.run_id, host.host_id)
            else:
                path = self.keys.credentials_file(vid)
        self.control.send(host.host_id, cp.Assign(
            vid, ep.interface, ep.channel, int(ep.port or 0), ep.out_channel, int(ep.out_port or 0),
            str(events), self.obu_tree, self.seed, float(x_m), path, box, self.barrier.step_ms,
            self.bank.in_writer(vid)))
        self.barrier.expect_ready(vid, host.host_id)
        host.stations.add(vid)
        host.assigned += 1

    def _station_failed(self, vid: int, hid: str, kind: str, **info: Any) -> None:
        self._fault_now(kind, vid=vid, host=hid, **info)
        self.pool.hosts[hid].stations.discard(vid)
        self.no_obu.add(vid)

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.settings.ready_timeout_s
        while True:
            for vid, hid, ok, error in self.barrier.take_ready():
                if ok and self.pool.hosts[hid].dead:  # it died meanwhile: the death decided (_reap)
                    continue
                if ok:
                    self.pool.station_host[vid] = hid
                    self.bank.take_only(vid, self.barrier.out_writers.pop(vid, b""))
                elif error == HOST_DIED:  # the host's death took it: killed, maybe restarted (_reap)
                    continue
                else:
                    self.counters["ready_failures"] += 1
                    self._station_failed(vid, hid, "station_failed", error=error)
            if not self.barrier.ready_waiting():
                return
            if time.monotonic() > deadline:
                for vid, hid in sorted(self.barrier.give_up_ready().items()):
                    self._station_failed(vid, hid, "ready_timeout")
                    if not self.fleet:  # an OBU process that did not answer gets no new station
                        self.pool.hosts[hid].leaving = True
                return
            self._wait(0.05)

    def _release(self, vids: list[int], count: bool = True) -> None:
        """Vehicles that left: each OBU is sent ``Release`` with its last step (it reads its frames
        up to that step, closes and answers ``Released``); the wait for the answers and the close
        of the buses come at the next barrier step (``_finish_releases``), so that a departure does
        not make a barrier of its step."""
        shut = not (self.fleet or self.settings.recycle_hosts)  # one process per vehicle: it exits
        for vid in vids:
            host = self.pool.release(vid)
            self._releasing.append(vid)
            if host is None:
                continue
            self.counters["obus_stopped"] += count
            self.held.send(vid)  # what was held for it first: it reads up to its last step sent
            self.control.send(host.host_id, cp.Release(vid, self._last_sent.get(vid, -1)))
            self.barrier.expect_released(vid, host.host_id)
            if shut:
                host.leaving = True  # no new station for it; Shutdown once released
                self._shutting.append(host)

    def _finish_releases(self) -> None:
        """At a barrier step: wait for the ``Released`` of every station released since the last
        one, then close their buses (what each OBU wrote is read at this step)."""
        if not self._releasing:
            return
        s = self.settings
        deadline = time.monotonic() + s.step_timeout_s + s.close_timeout_s
        if not self._until(self.barrier.released_waiting, deadline):
            for vid, hid in sorted(self.barrier.give_up_released().items()):
                self._fault_now("release_timeout", vid=vid, host=hid)
        for vid in self._releasing:
            self._last_sent.pop(vid, None)
            self.bank.forget(vid, self.t_s)
            if self.keys is not None:
                self.keys.forget(vid)
        for host in self._shutting:
            if not host.dead:
                self.control.send(host.host_id, cp.Shutdown("vehicle left"))
        self._releasing, self._shutting = [], []

    def _stations_enter_and_leave(self, frames: dict[int, Any]) -> None:
        # vehicles that left: their OBUs stop (before this step's frames)
        left = [v for v in sorted(set(self.station_host) | self.no_obu | self.restart) if v not in frames]
        if left:
            self._release(left)
            self.no_obu.difference_update(left)
            self.restart.difference_update(left)
        # vehicles that entered (and killed OBUs to restart): assign, then wait until all are ready
        entering = [v for v in frames if v not in self.station_host and v not in self.no_obu]
        for vid in entering:
            if vid in self.restart:
                self.restart.discard(vid)
                self.counters["obus_restarted"] += 1
            else:
                self.counters["obus_started"] += 1
            self._assign(vid, float(frames[vid][0]))
        if entering:
            self._wait_ready()
            self.pool.top_up()
