"""Hosts that join a run (fleet mode): the pool's rule, their liveliness, the new [cosim] keys."""

from __future__ import annotations

from pathlib import Path

import pytest

from obu.core.config import ConfigError
from simbridge.cosim import CosimSettings
from simbridge.cosim.hosts import HostPool
from simbridge.cosim.settings import router_hosts


class FakeControl:
    run_id = "run1"
    endpoint = "tcp/127.0.0.1:7447"

    def __init__(self) -> None:
        self.added: list[str] = []
        self.gone: set[str] = set()

    def add_host(self, host_id: str) -> None:
        self.added.append(host_id)

    def liveliness(self) -> tuple[set[str], set[str]]:
        gone, self.gone = self.gone, set()
        return gone, set()


def _pool(fleet: bool = True) -> tuple[HostPool, FakeControl]:
    control = FakeControl()
    pool = HostPool(CosimSettings(), control, Path("/nonexistent"), fleet=fleet, counters={},  # type: ignore[arg-type]
                    fault=lambda *a, **k: None, wait=lambda t: None)
    return pool, control


def test_joined_hosts_take_stations_by_their_share_of_capacity():
    pool, control = _pool()
    pool.hello("jA", 11, 2)   # joined first, room for 2
    pool.hello("jB", 12, 6)   # room for 6
    assert control.added == ["jA", "jB"] and pool.joined_count == 2
    assert pool.hosts["jA"].joined and pool.hosts["jA"].capacity == 2
    got = []
    for station in range(8):
        host = pool.acquire()
        host.stations.add(station)
        got.append(host.host_id)
    # by hand: share in use (A of 2, B of 6), earliest on a tie:
    # 0/2=0/6 -> A; 1/2 > 0/6 -> B; 1/2 > 1/6 -> B; 1/2 > 2/6 -> B; 1/2 = 3/6 -> A (earlier);
    # A full (2/2) -> B, B, B until B is full
    assert got == ["jA", "jB", "jB", "jB", "jA", "jB", "jB", "jB"]
    assert pool._candidate()[0] is None  # both full: no host for a ninth station


def test_a_joined_host_whose_token_goes_is_reaped_with_its_stations():
    pool, _control = _pool()
    pool.hello("jA", 11, 10)
    pool.hosts["jA"].stations.update({5, 7})
    pool.station_host.update({5: "jA", 7: "jA"})
    assert pool.reap() == []
    pool.lost({"jA", "h-unknown"})
    died = pool.reap()
    assert [(h.host_id, s) for h, s in died] == [("jA", [5, 7])] and pool.station_host == {}
    assert pool.hosts["jA"].proc.poll() == -1


def test_a_joined_host_that_comes_back_takes_its_place_after_its_stations_are_reaped():
    pool, control = _pool()
    pool.hello("jA", 11, 10, b"old key")
    pool.hosts["jA"].stations.add(5)
    pool.station_host[5] = "jA"
    pool.hello("jA", 12, 4, b"new key")  # its new process (before its token went)
    assert pool.hosts["jA"].box_key == b"old key"  # the old one's station is not yet reaped
    died = pool.reap()
    assert [(h.host_id, s) for h, s in died] == [("jA", [5])] and pool.station_host == {}
    new = pool.hosts["jA"]
    assert (new.box_key, new.capacity, new.dead, new.stations, pool.joined_count) == (b"new key", 4, False,
                                                                                    set(), 1)
    assert pool.acquire() is new and control.added == ["jA", "jA"]
    pool.lost({"jA"})  # and again after it was reaped: at once
    pool.reap()
    pool.hello("jA", 13, 2, b"third key")
    assert pool.hosts["jA"].box_key == b"third key" and not pool.hosts["jA"].dead


def test_process_mode_ignores_a_hello_it_did_not_ask_for():
    pool, control = _pool(fleet=False)
    pool.hello("jA", 11, 10)
    assert pool.hosts == {} and control.added == []


def test_remote_settings():
    s = CosimSettings.from_tree({"allow_remote": True, "router_listen": "tls/10.0.0.1:7447, tls/node-a:7447",
                                 "joined_hosts": 2, "fleet_hosts": 0, "can_transport": "zenoh"})
    assert s.joined_hosts == 2 and s.fleet_hosts == 0 and s.can_transport == "zenoh"
    assert router_hosts(s.router_listen) == ["127.0.0.1", "10.0.0.1", "node-a"]


@pytest.mark.parametrize("tree", [
    {"router_listen": "tls/10.0.0.1:7447"},                          # remote, not allowed
    {"allow_remote": True, "router_listen": "tcp/10.0.0.1:7447"},    # remote, not TLS
    {"router_connect": "tcp/127.0.0.1:80000"}, {"can_transport": "socketcan"},
    {"joined_hosts": -1}, {"fleet_hosts": 0}, {"join_timeout_s": 0}, {"allow_remote": "yes"},
])
def test_bad_remote_settings(tree):
    with pytest.raises(ConfigError):
        CosimSettings.from_tree(tree)
