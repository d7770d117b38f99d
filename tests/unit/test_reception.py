"""The one delivery rule (obu.io.reception.route) and the shared wait/take of a cycle."""

from __future__ import annotations

import pytest

from obu.core.model import FrontType, JamFrontMessage
from obu.io.reception import (
    MAX_AHEAD_MS,
    MAX_BUFFERED,
    MAX_KEPT_AHEAD,
    PREFILTER_MARGIN_M,
    CycleBuffer,
    Reception,
    route,
)
from obu.wire.keyspace import IvcKey, IvcKeyMemo, ProtocolError
from obu.wire.packet import VERSION, Packet, PacketView, encode_packet


def _packet(sender: int, x_m: float) -> bytes:
    msg = JamFrontMessage(sender, 0, FrontType.UPSTREAM, 0, 5000.0, 1.0)
    return encode_packet(Packet(VERSION, sender, 1, x_m, 2.0, (msg,)))


def test_route_by_reach_own_station_and_position() -> None:
    reach = 250.0 + PREFILTER_MARGIN_M  # 300 m
    heard = [(1, "k1", _packet(1, 1000.0)), (2, "k2", _packet(2, 1300.0))]
    receivers = [(1, 1000.0), (2, 1300.0), (3, 1300.5), (4, 699.9), (5, None)]
    got = route(heard, receivers, reach)
    senders = {sid: [p.sender_id for p in items] for sid, items in got.items()}
    # 1: not its own packet; 2 is 300 m away (on the edge: in); 3: 1 at 300.5 m (out), 2 in;
    # 4: 1 at 300.1 m (out); 5 has no position: everything but its own (it has none here)
    assert senders == {1: [2], 2: [1], 3: [2], 4: [], 5: [1, 2]}
    # decoded once: every receiver holds the same view object
    assert got[2][0] is got[5][0] and isinstance(got[2][0], PacketView)


def test_route_hands_undecodable_bytes_to_everyone_but_the_sender() -> None:
    got = route([(7, None, b"\x00garbage")], [(7, 0.0), (8, 1e6), (9, None)], 300.0)
    assert got == {7: [], 8: [b"\x00garbage"], 9: [b"\x00garbage"]}


def test_reception_wait_and_take_in_sender_order() -> None:
    r = Reception()
    assert r.hear("ivc/r/0/1/9", b"a", 2000)
    r.hear_from(3, b"b", 2000)
    assert not r.hear("ivc/r/0/1/x", b"bad", 2000)
    assert r.wait_for({3, 9, 11}, timeout_s=0.0, cycle_ms=2000) == {11}
    assert r.take(2000) == [(3, None, b"b"), (9, 1, b"a")]
    assert r.bad_keys == 1 and r.late == 0
    assert r.heard == 1  # what ``hear`` buffered (a zenoh radio's ``received``), not the bad key
    r.hear_from(4, b"old", 2000)
    assert r.take(4000) == [] and r.late == 1


def test_cycle_buffer_parses_each_key_once_into_the_sender() -> None:
    c = CycleBuffer()
    assert c.add("ivc/road/1/-3/42", b"p")
    assert c.packets[0][0] == 42 and c.take() == [(42, -3, b"p")]


def test_route_on_a_road_wide_radio_hands_undecodable_bytes_by_cell() -> None:
    # a fleet host hears the whole road: garbage goes only to the receivers listening to its cell,
    # as their own radios would have heard it
    heard = [(5, 3, b"garbage"), (6, None, b"junk")]
    out = route(heard, [(1, 0.0), (2, 900.0), (5, None)], 300.0,
                cells={1: frozenset({2, 3}), 2: frozenset({4}), 5: frozenset({3})})
    assert out == {1: [b"garbage", b"junk"], 2: [b"junk"], 5: [b"junk"]}


def test_key_memo_keeps_accepted_keys_while_used_and_drops_them_after() -> None:
    memo = IvcKeyMemo(retain_ms=20_000, max_entries=3)
    assert memo.parse("ivc/r/0/5/7", 0) == IvcKey("r", 0, 5, 7)
    with pytest.raises(ProtocolError):
        memo.parse("ivc/r/0/05/7", 0)  # a leading zero: refused, and a refusal is not kept
    assert len(memo) == 1
    memo.parse("ivc/r/1/6/8", 10_000)
    memo.parse("ivc/r/0/5/7", 15_000)  # used again: its age starts over
    memo.parse("ivc/r/1/9/9", 30_000)  # 8's key was last used 20,000 ms before: kept
    assert len(memo) == 3
    memo.parse("ivc/r/1/2/2", 35_001)  # a new key prunes: 8's (10,000) and 7's (15,000) are too old
    assert len(memo) == 2
    for cell in range(5):  # the hard bound: the key used longest ago goes first
        memo.parse(f"ivc/r/0/{cell}/1", 35_001)
    assert len(memo) == 3 and memo.parse("ivc/r/0/4/1", 35_001) == IvcKey("r", 0, 4, 1)


def test_cycle_buffer_forgets_keys_nobody_sends_any_more() -> None:
    # a receiver of hours meets every key of the road: its memo holds what was heard lately, on
    # the clock of the closes it took (not on a sender's cycle tag)
    c = CycleBuffer()
    for station in range(100):
        assert c.add(f"ivc/r/0/3/{station}", b"p", 2000)
    assert c.add("ivc/r/0/3/5", b"p", 10**9)  # a forged tag far ahead does not age the memo
    c.take(2000)
    assert len(c.keys) == 100
    c.take(30_000)  # the clock moves at a take; the memo only grows at a new key, and prunes then
    assert c.add("ivc/r/0/4/5", b"p", 32_000)
    assert len(c.keys) == 1  # the 100 keys were last used 30 s before


def test_free_running_reception_ages_its_keys_on_its_own_publishes() -> None:
    # free-running, takes carry no cycle: the radio moves the clock at each of its publishes
    r = Reception()
    for station in range(10):
        assert r.hear(f"ivc/r/1/2/{station}", b"p", None)
    r.take()
    r.advance(25_000)
    assert r.hear("ivc/r/1/3/1", b"p", None)
    assert len(r._buffer.keys) == 1


def test_packets_tagged_far_ahead_are_dropped_and_counted() -> None:
    # a sender's cycle tag must not make a receiver keep its packets for ever (a tag of 1e15 ms)
    r = Reception()
    r.hear_from(5, b"next", 4000)
    r.hear_from(6, b"far", 10**15)
    r.hear_from(7, b"edge", 2000 + MAX_AHEAD_MS)
    assert r.take(2000) == []
    assert r.take(4000) == [(5, None, b"next")]
    assert r.take(2000 + MAX_AHEAD_MS) == [(7, None, b"edge")]
    assert r.counts_since_last() == (0, 1)  # the far one; nothing was late
    assert r.counts_since_last() == (0, 0)  # since the last call
    r.hear_from(8, b"old", 2000)
    assert not r.hear("ivc/r/0/1/x", b"bad key", 20_000)
    assert r.take(20_000) == [] and r.counts_since_last() == (1, 1)


def test_at_most_so_many_packets_ahead_and_buffered() -> None:
    c = CycleBuffer()
    for i in range(MAX_KEPT_AHEAD + 3):
        c.add_from(i, b"x", 4000)
    assert c.take(2000) == [] and c.early == 3 and len(c.packets) == MAX_KEPT_AHEAD
    c = CycleBuffer()
    for i in range(MAX_BUFFERED + 2):
        c.add_from(i % 7, b"", 2000)
    assert c.overflow == 2 and len(c.take(2000)) == MAX_BUFFERED
