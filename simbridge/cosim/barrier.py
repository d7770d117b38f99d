"""The lockstep barrier (pure): what a step still waits for, given the control messages received.

Four waits make one lockstep step (``obu/cosim/protocol.py``):

- station start: after ``Assign``, the station's ``Ready`` from the host it was assigned to;
- station end: after ``Release``, the station's ``Released`` from its host (it read its frames);
- step, at a barrier step only (``protocol.ack_due`` of the barrier's ``step_ms`` and
  ``cycle_ms``: the cycle steps and the step before each): a ``StepAck`` for this step's ``t_ms``
  from every station that was sent the step's frames; at any other step nothing is waited for;
- cycle close: after ``CycleClose``, a ``CloseAck`` for this ``t_ms`` from every host that was sent it
  (each host acks once it has fed the cycle's packets, or timed out on them, see CloseAck.missing).

The barrier is fed what came in (``feed``: StepAck, CloseAck, Ready, Released; ``host_died``) and
asked what is still missing (``step_waiting``, ``close_waiting``, ``ready_waiting``,
``released_waiting``). It holds no clock, socket or zenoh object: the bridge owns the deadlines
and decides what a timeout means. A message that does not answer an open wait (late: for an
earlier step; a duplicate; from a station or host that was not asked or was released) changes
nothing and is counted in ``ignored`` by reason. A station or host that dies is no longer waited
for; the acks it already gave are kept (its packets were published and are part of the cycle).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping

from obu.cosim import protocol as cp

HOST_DIED = "host died"  # the error of a station start whose host died before its Ready


class LockstepBarrier:
    """The open waits of one bridge: at most one step, one cycle close and any station starts."""

    def __init__(self, step_ms: int = 0, cycle_ms: int = 0) -> None:
        self.step_ms = step_ms    # the lockstep's step and the OBUs' cycle: which steps are barriers
        self.cycle_ms = cycle_ms  # (0: every step is one)
        self.step_t_ms: int | None = None
        self._step_hosts: dict[int, str] = {}      # expected station -> its host
        self._step_waiting: set[int] = set()
        self._step_acks: dict[int, str] = {}       # station -> ivc key published ("" if none)
        self.close_t_ms: int | None = None
        self._close_waiting: set[str] = set()
        self._ready_pending: dict[int, str] = {}   # station -> host it was assigned to
        self._ready_done: dict[int, tuple[str, bool, str]] = {}  # station -> (host, ok, error)
        self._release_pending: dict[int, str] = {}  # station -> host told to release it
        self.out_writers: dict[int, bytes] = {}  # station -> its OBU's zenoh output bus (Ready), until taken
        self.ignored: Counter[str] = Counter()

    # ------------------------------------------------------------------ what came in
    def feed(self, msg: cp.Message) -> bool:
        """Take one control message; True if it answered an open wait."""
        if isinstance(msg, cp.StepAck):
            return self._step_ack(msg)
        if isinstance(msg, cp.CloseAck):
            return self._close_ack(msg)
        if isinstance(msg, cp.Ready):
            return self._ready(msg)
        if isinstance(msg, cp.Released):
            if self._release_pending.get(msg.station) != msg.host:
                self.ignored["released_unexpected"] += 1
                return False
            del self._release_pending[msg.station]
            return True
        return False

    def _step_ack(self, msg: cp.StepAck) -> bool:
        if msg.t_ms != self.step_t_ms:
            self.ignored["step_ack_late"] += 1
            return False
        answered = False
        for station, key in msg.stations:
            if self._step_hosts.get(station) != msg.host:
                self.ignored["step_ack_unknown_station"] += 1
            elif station not in self._step_waiting:
                self.ignored["step_ack_duplicate"] += 1
            else:
                self._step_waiting.discard(station)
                self._step_acks[station] = key
                answered = True
        return answered

    def _close_ack(self, msg: cp.CloseAck) -> bool:
        if msg.t_ms != self.close_t_ms:
            self.ignored["close_ack_late"] += 1
            return False
        if msg.host not in self._close_waiting:
            self.ignored["close_ack_unknown_or_duplicate"] += 1
            return False
        self._close_waiting.discard(msg.host)
        return True

    def _ready(self, msg: cp.Ready) -> bool:
        if self._ready_pending.get(msg.station) != msg.host:
            self.ignored["ready_unexpected"] += 1
            return False
        del self._ready_pending[msg.station]
        self._ready_done[msg.station] = (msg.host, msg.ok, msg.error)
        if msg.ok and msg.can_out_writer:
            self.out_writers[msg.station] = msg.can_out_writer
        return True

    def station_gone(self, station: int) -> None:
        """A station closed by its host unasked: no step waits for it any more."""
        self._step_waiting.discard(station)
        self._step_hosts.pop(station, None)

    def host_died(self, host: str, stations: Iterable[int]) -> None:
        """A host is gone: its stations and its close ack are no longer waited for, and its
        stations' pending starts fail with ``HOST_DIED``."""
        for station in stations:
            self._step_waiting.discard(station)
        self._step_waiting -= {s for s, h in self._step_hosts.items() if h == host}
        self._close_waiting.discard(host)
        self._release_pending = {s: h for s, h in self._release_pending.items() if h != host}
        for station, h in list(self._ready_pending.items()):
            if h == host:
                del self._ready_pending[station]
                self._ready_done[station] = (host, False, HOST_DIED)

    # ------------------------------------------------------------------ station starts
    def expect_ready(self, station: int, host: str) -> None:
        self._ready_done.pop(station, None)
        self.out_writers.pop(station, None)
        self._ready_pending[station] = host

    def ready_waiting(self) -> dict[int, str]:
        """Stations assigned whose Ready has not come: station -> host."""
        return dict(self._ready_pending)

    def take_ready(self) -> list[tuple[int, str, bool, str]]:
        """The starts answered since the last call: (station, host, ok, error), ascending station."""
        done = sorted((s, *r) for s, r in self._ready_done.items())
        self._ready_done.clear()
        return done

    def give_up_ready(self) -> dict[int, str]:
        """Stop waiting for every pending start (a timeout); the ones given up: station -> host."""
        pending, self._ready_pending = self._ready_pending, {}
        return pending

    # ------------------------------------------------------------------ station ends
    def expect_released(self, station: int, host: str) -> None:
        self._release_pending[station] = host

    def released_waiting(self) -> dict[int, str]:
        """Stations released whose Released has not come: station -> host."""
        return dict(self._release_pending)

    def give_up_released(self) -> dict[int, str]:
        """Stop waiting for every pending release (a timeout); the ones given up: station -> host."""
        pending, self._release_pending = self._release_pending, {}
        return pending

    # ------------------------------------------------------------------ steps
    def is_barrier(self, t_ms: int) -> bool:
        """Whether step ``t_ms`` is acked and waited for (``protocol.ack_due``)."""
        return cp.ack_due(t_ms, self.step_ms, self.cycle_ms)

    def open_step(self, t_ms: int, stations: Mapping[int, str]) -> bool:
        """Step ``t_ms`` waits for the ack of every station in ``stations`` (station -> host) if it
        is a barrier step, else for nothing; open it before the first frame is sent (an ack may
        come back at once). Returns whether it is a barrier step."""
        barrier = self.is_barrier(t_ms)
        self.step_t_ms = t_ms
        self._step_hosts = dict(stations) if barrier else {}
        self._step_waiting = set(self._step_hosts)
        self._step_acks = {}
        return barrier

    def step_waiting(self) -> frozenset[int]:
        return frozenset(self._step_waiting)

    def end_step(self) -> dict[int, str]:
        """Close the step: the acks received (station -> key), ascending station."""
        acks = dict(sorted(self._step_acks.items()))
        self.step_t_ms = None
        self._step_hosts, self._step_waiting, self._step_acks = {}, set(), {}
        return acks

    # ------------------------------------------------------------------ cycle close
    def open_close(self, t_ms: int, hosts: Iterable[str]) -> None:
        self.close_t_ms = t_ms
        self._close_waiting = set(hosts)

    def close_waiting(self) -> frozenset[str]:
        return frozenset(self._close_waiting)

    def end_close(self) -> None:
        self.close_t_ms = None
        self._close_waiting = set()


def publishers(acks: Mapping[int, str]) -> list[tuple[int, str]]:
    """The (station, ivc key) pairs of a step's acks that published a packet, ascending station."""
    return sorted((station, key) for station, key in acks.items() if key)
