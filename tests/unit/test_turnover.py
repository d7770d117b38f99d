"""Station starts when a host dies before its Ready: the death decides (killed, maybe restarted),
not a second failure of the start (which put the vehicle among those without an OBU for good)."""

from __future__ import annotations

from types import SimpleNamespace

from obu.cosim import protocol as cp
from simbridge.cosim.barrier import LockstepBarrier
from simbridge.cosim.turnover import StationTurnover


class Turnover(StationTurnover):
    def __init__(self) -> None:
        self.barrier = LockstepBarrier()
        self.settings = SimpleNamespace(ready_timeout_s=5.0)
        self.counters = {"ready_failures": 0}
        self.pool = SimpleNamespace(station_host={}, hosts={"h1": SimpleNamespace(stations={7, 8})})
        self.no_obu: set[int] = set()
        self.restart: set[int] = set()
        self.fleet = True
        self.faults: list[tuple[str, dict]] = []

    def _fault_now(self, kind: str, **info: object) -> None:
        self.faults.append((kind, info))

    def _wait(self, timeout_s: float) -> None:
        raise AssertionError("nothing is left to wait for")


def test_a_start_whose_host_died_is_left_to_the_death_and_a_refused_one_fails():
    t = Turnover()
    t.barrier.expect_ready(7, "h1")
    t.barrier.expect_ready(8, "h1")
    t.barrier.feed(cp.Ready("h1", 8, False, "bad config"))  # refused by the host itself
    t.barrier.host_died("h1", [7])  # (the bridge's _reap counted 7 killed and chose its restart)
    t._wait_ready()
    assert t.counters["ready_failures"] == 1 and t.no_obu == {8}
    assert t.faults == [("station_failed", {"vid": 8, "host": "h1", "error": "bad config"})]
    assert t.pool.station_host == {}
