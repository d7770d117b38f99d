"""The zenoh radio on loopback: endpoint policy, cell subscriptions, waiting, ordering."""

from __future__ import annotations

import json
import random
import time

import pytest
import zenoh

from obu.io import radio
from obu.wire import keyspace as ks


@pytest.mark.parametrize("ep", ["tcp/0.0.0.0:7447", "udp/127.0.0.1:7447", "tcp/[::]:7447",
                                "tcp/10.0.0.1:7447", "tcp/127.0.0.1:0", "tcp/127.0.0.1:99999", "",
                                "tcp/127.0.0.1:7447#iface=eth0"])
def test_only_loopback_tcp_endpoints(ep):
    with pytest.raises(radio.RadioError):
        radio.check_endpoint(ep)


def test_config_has_scouting_off():
    c = radio.zenoh_config("client", connect=["tcp/127.0.0.1:7447"])
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("scouting/gossip/enabled")) is False
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(c.get_json("listen/endpoints")) == []


def wait_subscribed(session, key: str, timeout_s: float = 5.0) -> None:
    """Return once ``session``'s router knows a subscriber of ``key``: a put before the
    subscription has propagated is dropped (which made these tests flaky)."""
    pub = session.declare_publisher(key)
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber of {key} known after {timeout_s} s"
        time.sleep(0.01)
    pub.undeclare()


def put_when_subscribed(session, key: str, payload: bytes) -> None:
    wait_subscribed(session, key)
    session.put(key, payload)


@pytest.fixture(scope="module")
def router():
    r = radio.Router(port=random.randint(20000, 40000))
    # as simbridge's (simbridge/cosim/control.py): a router-side subscriber of every ivc key, so that
    # a client sends each packet to the router, which routes it by its own, up-to-date tables
    sink = r.session.declare_subscriber("ivc/**", zenoh.handlers.RingChannel(1))
    yield r
    sink.undeclare()
    r.close()


@pytest.fixture
def sessions(router):
    opened = [radio.open_client(router.endpoint) for _ in range(3)]
    yield opened
    for s in opened:
        s.close()


def test_packets_reach_receivers_whose_cells_hold_the_sender(router, sessions):
    a = radio.ZenohRadio(sessions[0], "r", 1, range_m=250.0, margin_m=50.0)
    b = radio.ZenohRadio(sessions[1], "r", 2, range_m=250.0, margin_m=50.0)
    c = radio.ZenohRadio(sessions[2], "r", 3, range_m=250.0, margin_m=50.0)
    b.move(1200.0)  # cells 3..5
    c.move(3000.0)  # cells 10..13
    # in lockstep causality orders a subscription before the put; here: the router knows b's
    # subscription before a's put, and a's (declared on a's link before its put) before b answers
    wait_subscribed(router.session, "ivc/r/0/4/1")
    a.move(1000.0)  # cells of [650, 1350] -> 2..5
    a.publish(b"from-a", 0.0, 1000.0, 0)
    assert a.take_key() == "ivc/r/0/4/1" and a.take_key() == ""
    assert b.wait_for({1}, timeout_s=5.0) == set()
    assert c.wait_for({1}, timeout_s=0.3) == {1}  # far away: never delivered
    b.publish(b"from-b", 0.0, 1200.0, 1)
    assert a.wait_for({2}, timeout_s=5.0) == set()
    assert b.take() == [(1, 4, b"from-a")]
    assert a.take() == [(2, 4, b"from-b")]
    assert a.received == 1 and a.published == 1
    for x in (a, b, c):
        x.close()


def test_station_does_not_hear_itself_and_bad_keys_are_counted(sessions):
    a = radio.ZenohRadio(sessions[0], "r", 1, range_m=250.0, margin_m=50.0)
    a.move(100.0)
    a.publish(b"self", 0.0, 100.0, 0)
    put_when_subscribed(sessions[1], "ivc/r/0/0/x", b"bad key")
    put_when_subscribed(sessions[1], "ivc/r/0/0/7", b"\x00garbage payload")  # the core rejects it
    assert a.wait_for({7}, timeout_s=5.0) == set()
    assert a.take() == [(7, 0, b"\x00garbage payload")]
    assert a.bad_keys == 1
    a.close()


def test_take_orders_by_sender_id(sessions):
    rx = radio.ZenohRadio(sessions[0], "r", 50, range_m=250.0, margin_m=50.0)
    rx.move(500.0)
    tx1 = radio.ZenohRadio(sessions[1], "r", 9, range_m=250.0, margin_m=50.0)
    tx2 = radio.ZenohRadio(sessions[2], "r", 4, range_m=250.0, margin_m=50.0)
    wait_subscribed(sessions[1], tx1.key_for(400.0, 0))
    wait_subscribed(sessions[2], tx2.key_for(600.0, 1))
    tx1.publish(b"nine", 0.0, 400.0, 0)
    tx2.publish(b"four", 0.0, 600.0, 1)
    assert rx.wait_for({4, 9}, timeout_s=5.0) == set()
    assert [s for s, _, _ in rx.take()] == [4, 9]
    for x in (rx, tx1, tx2):
        x.close()


def test_moving_resubscribes(sessions):
    rx = radio.ZenohRadio(sessions[0], "r", 1, range_m=250.0, margin_m=50.0)
    tx = radio.ZenohRadio(sessions[1], "r", 2, range_m=250.0, margin_m=50.0)
    rx.move(0.0)
    assert ks.ivc_cell(2000.0, 250.0) not in rx.cells
    rx.move(2000.0)
    assert 8 in rx.cells and 0 not in rx.cells
    assert 0 in rx._subs  # dropped one move later: this step's packets from cell 0 may still come
    rx.move(2001.0)
    assert 0 not in rx._subs and 8 in rx._subs
    wait_subscribed(sessions[1], tx.key_for(2100.0, 0))
    tx.publish(b"p", 0.0, 2100.0, 0)
    assert rx.wait_for({2}, timeout_s=5.0) == set()
    tx.publish(b"old cell", 0.0, 10.0, 0)  # cell 0 was dropped
    assert rx.wait_for({99}, timeout_s=0.3) == {99}
    assert [p for _, _, p in rx.take()] == [b"p"]
    rx.close()
    tx.close()


def test_wait_for_can_be_aborted(sessions):
    rx = radio.ZenohRadio(sessions[0], "r", 1, range_m=250.0, margin_m=50.0)
    assert rx.wait_for({5}, timeout_s=30.0, abort=lambda: True) == {5}
    rx.close()


def test_free_running_poll_follows_position(sessions):
    pos = {"x": 0.0}
    rx = radio.ZenohRadio(sessions[0], "r", 1, range_m=250.0, margin_m=50.0, position=lambda: pos["x"])
    tx = radio.ZenohRadio(sessions[1], "r", 2, range_m=250.0, margin_m=50.0, subscribe=False)
    assert rx.poll() == [] and 0 in rx.cells
    pos["x"] = 5000.0
    assert rx.poll() == [] and 20 in rx.cells
    wait_subscribed(sessions[1], tx.key_for(5100.0, 1))  # (declarations reach the other session late)
    tx.publish(b"near", 0.0, 5100.0, 1)
    assert rx.wait_for({2}, timeout_s=5.0) == set()
    assert rx.poll() == [b"near"]
    tx.move(5100.0)
    assert tx.cells and not tx._subs  # publish-only radio: plans cells, declares no subscriber
    rx.publish(b"mine", 42.5, 5000.0, 1)  # its own publish is a free-running radio's clock
    assert rx._buffer._now_ms == 42_500 and len(rx._buffer.keys) == 1
    rx.close()
    tx.close()
