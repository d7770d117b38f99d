"""The zenoh key space and the co-simulation control messages (pure)."""

from __future__ import annotations

import contextlib

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from obu.cosim import protocol as cp
from obu.io.reception import CycleBuffer
from obu.wire import keyspace as ks


def test_ivc_key_and_cell():
    assert ks.ivc_cell(0.0, 250.0) == 0
    assert ks.ivc_cell(249.99, 250.0) == 0
    assert ks.ivc_cell(250.0, 250.0) == 1
    assert ks.ivc_cell(-0.1, 250.0) == -1
    assert ks.ivc_key("paper", 1, 3, 42) == "ivc/paper/1/3/42"
    assert ks.ivc_cell_selector("paper", 3) == "ivc/paper/*/3/*"
    assert ks.parse_ivc_key("ivc/paper/1/3/42") == ks.IvcKey("paper", 1, 3, 42)


@pytest.mark.parametrize("key", ["ivc/paper/1/3", "ivc/paper/2/3/4", "ivc/paper/x/3/4", "foo/a/0/1/2",
                                 "ivc/paper/0/1/-3", "", "ivc/paper/0/1/2/9"])
def test_bad_ivc_keys_are_errors(key):
    with pytest.raises(cp.ProtocolError):
        ks.parse_ivc_key(key)


@pytest.mark.parametrize("road", ["", "a/b", "a*", " a"])
def test_bad_road_names_refused(road):
    with pytest.raises(cp.ProtocolError):
        ks.ivc_key(road, 0, 0, 1)


def test_non_finite_position_refused():
    with pytest.raises(cp.ProtocolError):
        ks.ivc_cell(float("nan"), 250.0)


def test_planner_hand_computed():
    p = ks.CellPlanner(range_m=250.0, margin_m=100.0)
    assert p.cell_m == 250.0
    add, drop = p.update(1000.0)
    # subscribed [1000-250-200, 1000+250+200] = [550, 1450] -> cells 2..5
    assert add == {2, 3, 4, 5} and drop == set()
    # need [1000+90-350, 1090+350] = [740, 1440] -> cells 2..5: covered, no change
    assert p.update(1090.0) == (frozenset(), frozenset())
    # need [1160-350, 1160+350] = [810, 1510] -> cell 6 missing; want [710, 1610] -> 2..6
    add, drop = p.update(1160.0)
    assert add == {6} and drop == set()
    add, drop = p.update(1700.0)  # want [1250, 2150] -> 5..8
    assert add == {7, 8} and drop == {2, 3, 4}
    assert p.cells == {5, 6, 7, 8}


@given(x0=st.floats(0, 10_000), steps=st.lists(st.floats(-15.0, 15.0), min_size=1, max_size=60),
       range_m=st.floats(50.0, 500.0), sender_dx=st.floats(-1.0, 1.0))
def test_planner_covers_every_sender_in_range_one_step_ahead(x0, steps, range_m, sender_dx):
    """The subscription made at step k must cover a sender in range at step k+1 (moves <= margin)."""
    p = ks.CellPlanner(range_m=range_m, margin_m=20.0)
    x = x0
    p.update(x)
    for dx in steps:
        before = p.cells  # what the router knows when step k+1 is published
        x += dx
        sender_x = x + sender_dx * range_m
        assert ks.ivc_cell(sender_x, p.cell_m) in before
        p.update(x)


def _roundtrip(msg: cp.Message) -> cp.Message:
    return cp.decode(msg.encode())


def test_messages_roundtrip():
    # pure encode/decode: no bus is opened here (hop_limit=0 is obu.canio's, tested in tests/hil)
    msgs = [
        cp.Hello("h1", 123, 1),
        cp.Assign(7, "udp_multicast", "239.0.0.1", 30001, "239.78.0.1", 30001, "/tmp/x/obu-7.jsonl",
                  {"ivc": {"range_m": 250.0}}, 9, 1234.5),
        cp.Assign(8, "virtual", "v8", 0, "", 0, "/tmp/x/obu-8.jsonl", {}, 0, float("inf")),
        cp.Ready("h1", 7, True, ""),
        cp.Ready("h1", 7, True, "", bytes(range(16))),
        cp.Release(7),
        cp.Release(7, 1750),
        cp.Released("h1", 7, 1750),
        cp.Assign(9, "virtual", "v9", 0, "", 0, "/tmp/x/obu-9.jsonl", {}, 0, 5.0, "", b"", 250),
        cp.Assign(10, "zenoh", "can/r/10/in", 0, "can/r/10/out", 0, "/tmp/x/obu-10.jsonl", {}, 0, 5.0,
                  "", b"", 250, bytes(range(16))),
        cp.StepAck("h1", 2000, ((7, "ivc/paper/0/3/7"), (9, ""))),
        cp.CycleClose(2000, ((7, "ivc/paper/0/3/7"),)),
        cp.CloseAck("h1", 2000, ((9, 7),), 2),
        cp.Shutdown("done"),
        cp.Bye("h1", "shutdown"),
    ]
    for m in msgs:
        assert _roundtrip(m) == m


@pytest.mark.parametrize("data", [
    b"", b"\xc1", b"garbage", msgpack.packb([1]), msgpack.packb({"a": 1}),
    msgpack.packb([2, "hello", "h", 1, 1]),            # wrong version
    msgpack.packb([1, "nope", 1]),                      # unknown kind
    msgpack.packb([1, "hello", "h", 1]),                # missing field
    msgpack.packb([1, "hello", "h", True, 1]),          # bool is not int
    msgpack.packb([1, "close", 2000, [[1]]]),           # bad pair
    msgpack.packb([1, "close", 2000, [["a", "k"]]]),    # bad station
])
def test_bad_messages_are_protocol_errors(data):
    with pytest.raises(cp.ProtocolError):
        cp.decode(data)


def test_assign_output_bus_fields_roundtrip_and_are_strict():
    m = cp.Assign(7, "udp_multicast", "239.77.0.3", 30003, "239.78.0.3", 30003, "/r/obu-7.jsonl",
                  {}, 1, 10.0)
    back = _roundtrip(m)
    assert (back.can_out_channel, back.can_out_port) == ("239.78.0.3", 30003)
    fields = msgpack.unpackb(m.encode())
    assert fields[6:8] == ["239.78.0.3", 30003]
    # an Assign without the output bus (the old 8 fields) is not guessed at
    old = fields[:6] + fields[8:]
    with pytest.raises(cp.ProtocolError, match="fields"):
        cp.decode(msgpack.packb(old))
    for i, bad in ((6, 5), (6, None), (7, "30003"), (7, True)):
        f = list(fields)
        f[i] = bad
        with pytest.raises(cp.ProtocolError, match="can_out"):
            cp.decode(msgpack.packb(f))


@given(st.binary(max_size=64))
def test_decode_never_crashes_on_garbage(data):
    with contextlib.suppress(cp.ProtocolError):
        cp.decode(data)


def test_collector_orders_by_sender_and_counts_bad_keys():
    c = CycleBuffer()
    assert c.add("ivc/r/0/1/9", b"a")
    assert c.add("ivc/r/1/1/3", b"b")
    assert not c.add("ivc/r/1/1", b"junk")
    assert c.add("ivc/r/0/2/3", b"c")
    assert c.missing({3, 9, 11}) == {11}
    assert c.take() == [(3, 1, b"b"), (3, 2, b"c"), (9, 1, b"a")]
    assert c.take() == [] and c.bad_keys == 1


def test_expected_senders_respects_cells_and_self():
    close = cp.CycleClose(2000, ((1, "ivc/r/0/3/1"), (2, "ivc/r/1/4/2"), (5, "ivc/r/0/9/5"),
                                 (6, "ivc/other/0/3/6"), (7, "junk")))
    assert cp.expected_senders(close, "r", {3, 4}, self_station=2) == {1}
    assert cp.expected_senders(close, "r", None, self_station=None) == {1, 2, 5}


def test_ack_due_names_the_cycle_steps_and_the_step_before_each():
    # 0.25 s steps, the 2 s cycle grid: 1750 (before 2000), 2000, 3750, 4000, ... by hand
    due = [t for t in range(0, 6001, 250) if cp.ack_due(t, 250, 2000)]
    assert due == [0, 1750, 2000, 3750, 4000, 5750, 6000]
    # a step that does not divide the cycle: 0.3 s steps, 1 s cycle. The cores' cycles fire at the
    # first step at or after each grid point: 0, 1200 (>= 1000), 2100 (>= 2000), 3000; the steps
    # before those: 900, 1800, 2700
    due = [t for t in range(0, 3001, 300) if cp.ack_due(t, 300, 1000)]
    assert due == [0, 900, 1200, 1800, 2100, 2700, 3000]
    # no step or no cycle known: every step is acked (the protocol before barriers)
    assert all(cp.ack_due(t, 0, 2000) and cp.ack_due(t, 250, 0) for t in (0, 250, 1000))


def test_ack_due_matches_the_cores_cycle_grid():
    """An independent check: the steps at which ``ObuCore.cycle_due`` fires are barrier steps, and
    so is the step before each."""
    from obu.core.config import ObuConfig
    from obu.core.obu_core import ObuCore

    for step_ms, cycle_s in ((250, 2.0), (100, 1.0), (300, 1.0), (500, 2.0)):
        core = ObuCore(1, ObuConfig(cycle_s=cycle_s), seed=1)
        cycle_ms = round(cycle_s * 1000)
        fired = []
        for t_ms in range(0, 20_001, step_ms):
            core.on_sample(t_ms / 1000.0, 20.0, 100.0 + t_ms / 50.0, 0)
            if core.cycle_due(t_ms / 1000.0):
                core.on_cycle(t_ms / 1000.0)
                fired.append(t_ms)
        assert fired
        for t_ms in fired:
            assert cp.ack_due(t_ms, step_ms, cycle_ms)
            assert t_ms == 0 or cp.ack_due(t_ms - step_ms, step_ms, cycle_ms)
        # and nothing else: the barrier steps are exactly those and the steps before them
        # (the last step left out: the cycle after it is outside the run)
        due = {t for t in range(0, 20_001 - step_ms, step_ms) if cp.ack_due(t, step_ms, cycle_ms)}
        assert due == {t for t in set(fired) | {t - step_ms for t in fired if t > 0} if t < 20_001 - step_ms}
