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
        hosts = {"h1": SimpleNamespace(stations={7, 8}, dead=False),
                 "h2": SimpleNamespace(stations={9}, dead=True)}
        self.pool = SimpleNamespace(station_host={}, hosts=hosts)
        self.bank = SimpleNamespace(take_only=lambda vid, writer: self.bound.append((vid, writer)))
        self.bound: list[tuple[int, bytes]] = []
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


def test_a_ready_from_a_host_that_died_meanwhile_is_left_to_the_death_and_a_live_one_binds():
    t = Turnover()
    t.barrier.expect_ready(9, "h2")
    t.barrier.expect_ready(7, "h1")
    t.barrier.feed(cp.Ready("h2", 9, True, "", bytes(16)))  # fed, then h2 was reaped in the same wait
    t.barrier.feed(cp.Ready("h1", 7, True, "", bytes(range(16))))
    t._wait_ready()
    assert t.pool.station_host == {7: "h1"} and t.bound == [(7, bytes(range(16)))]
    assert t.faults == [] and t.no_obu == set()
