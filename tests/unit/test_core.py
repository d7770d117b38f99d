"""ObuCore: cycle grid, radio range, loss, direction, stale, prediction cadence, determinism."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from obu.core.config import ObuConfig
from obu.core.events import (
    Detection,
    Dropped,
    EventFormatError,
    Fault,
    Prediction,
    Received,
    Rejected,
    Sent,
    event_from_json,
)
from obu.core.model import FrontType, JamFrontMessage, kmh_to_mps
from obu.core.obu_core import ObuCore, loss_uniform
from obu.wire.packet import VERSION, Packet, decode_packet, decode_packet_view, encode_packet

CFG = ObuConfig(wire="jf1")  # these tests speak jf1 packets; the denm format: test_ivc.py


def packet(sender: int, cw: int, x: float, t: float, msgs: tuple[JamFrontMessage, ...] = ()) -> bytes:
    return encode_packet(Packet(VERSION, sender, cw, x, t, msgs))


def msg(origin: int, seq: int, x: float, t: float, cw: int = 0, front: FrontType = FrontType.UPSTREAM):
    return JamFrontMessage(origin, seq, front, cw, x, t)


def started(station: int = 1, x: float = 1000.0, cw: int = 0, t: float = 0.0, v: float = 30.0,
            config: ObuConfig = CFG, seed: int = 0) -> ObuCore:
    core = ObuCore(station, config, seed=seed)
    core.on_sample(t, v, x, cw)
    return core


# ---------------------------------------------------------------- cycle grid
def test_cycle_grid_first_cycle_at_or_after_first_sample() -> None:
    core = ObuCore(1, CFG)
    assert not core.cycle_due(0.0) and not core.cycle_due(100.0)  # no sample yet
    assert core.on_cycle(0.0) == (b"", [])
    core = ObuCore(1, CFG)
    core.on_sample(0.3, 30.0, 0.0, 0)
    assert core.next_cycle_t_s == 2.0
    assert not core.cycle_due(1.999) and core.cycle_due(2.0)
    core.on_sample(2.0, 30.0, 60.0, 0)
    payload, events = core.on_cycle(2.0)
    assert isinstance(events[-1], Sent) and events[-1].n_bytes == len(payload) == 26
    assert core.next_cycle_t_s == 4.0 and not core.cycle_due(3.5) and core.cycle_due(4.0)
    core.on_cycle(7.0)  # a missed grid point is skipped, never repeated
    assert core.next_cycle_t_s == 8.0
    on_grid = ObuCore(2, CFG)
    on_grid.on_sample(4.0, 30.0, 0.0, 0)
    assert on_grid.cycle_due(4.0)


def test_cycle_grid_has_no_float_drift() -> None:
    core = ObuCore(1, replace(CFG, cycle_s=0.5))
    due = []
    t = 0.0
    for _ in range(2000):  # 0.1 s steps summed in floats drift; the core works in integer ms
        core.on_sample(t, 30.0, 0.0, 0)
        if core.cycle_due(t):
            core.on_cycle(t)
            due.append(round(t * 1000))
        t += 0.1
    assert due == list(range(0, 200_000, 500))


def test_on_cycle_packet_contains_stored_messages_and_sender() -> None:
    core = started(station=3, x=500.0, cw=1)
    core.on_packet(0.0, packet(9, 0, 600.0, 0.0, (msg(9, 0, 100.0, 0.0, cw=0),)))
    payload, _ = core.on_cycle(2.0)
    p = decode_packet(payload)
    assert (p.sender_id, p.sender_carriageway, p.sender_x_m, p.sender_t_s) == (3, 1, 500.0, 2.0)
    assert p.messages == (msg(9, 0, 100.0, 0.0, cw=0),)
    # cached message block re-used, header updated
    core.on_sample(2.5, 30.0, 485.0, 1)
    p2 = decode_packet(core.on_cycle(4.0)[0])
    assert p2.sender_x_m == 485.0 and p2.sender_t_s == 4.0 and p2.messages == p.messages


# ---------------------------------------------------------------- receiving rules
@pytest.mark.parametrize("dx, accepted", [(250.0, True), (-250.0, True), (250.001, False), (-251.0, False)])
def test_radio_range_rule(dx: float, accepted: bool) -> None:
    assert CFG.range_m == 250.0
    core = started(x=1000.0, cw=0)
    events = core.on_packet(0.0, packet(2, 1, 1000.0 + dx, 0.0, (msg(7, 0, 5000.0, 0.0),)))
    assert (core.stored_count == 1) == accepted
    assert core.counters["out_of_range"] == int(not accepted)
    assert events == ([Received(0.0, 2, 1000.0 + dx, 1, 1)] if accepted else [])


def test_direction_rule_same_carriageway_discarded() -> None:
    core = started(x=1000.0, cw=0)
    same = packet(2, 0, 1100.0, 0.0, (msg(7, 0, 5000.0, 0.0), msg(7, 1, 5000.0, 0.0)))
    assert core.on_packet(0.0, same) == []
    assert core.stored_count == 0
    assert core.counters["wrong_direction_packets"] == 1 and core.counters["store_wrong_direction"] == 2


def test_own_packet_and_no_position_ignored() -> None:
    core = started(station=4)
    own = packet(4, 1, 1000.0, 0.0, (msg(7, 0, 5000.0, 0.0),))
    assert core.on_packet(0.0, own) == [] and core.counters["own_packets"] == 1
    fresh = ObuCore(5, CFG)
    assert fresh.on_packet(0.0, own) == [] and fresh.counters["no_position"] == 1


def test_malformed_packet_is_rejected_and_store_kept() -> None:
    core = started(x=1000.0, cw=0)
    good = packet(2, 1, 1000.0, 0.0, (msg(7, 0, 5000.0, 0.0),))
    core.on_packet(0.0, good)
    for bad in (b"", b"garbage", good[:-3], good + b"x", b"JF\x02" + good[3:]):
        events = core.on_packet(0.5, bad)
        assert len(events) == 1 and isinstance(events[0], Rejected) and events[0].reason.startswith("packet:")
    assert core.counters["rejected"] == 5 and core.stored_count == 1
    # a bad receive time is a rejection, not a crash
    assert isinstance(core.on_packet(math.nan, good)[0], Rejected)


def test_on_packet_decoded_equals_on_packet() -> None:
    data = packet(2, 1, 1100.0, 2.0, (msg(7, 0, 5000.0, 0.0), msg(8, 3, 1500.0, 1.0, cw=1)))
    a, b = started(), started()
    assert a.on_packet(2.0, data) == b.on_packet_decoded(2.0, decode_packet(data))
    assert a.messages() == b.messages()
    assert a.counters == b.counters


def test_on_packet_decoded_validates_plain_packets() -> None:
    core = started()
    bad = Packet(VERSION, 2, 1, 1000.0, 0.0, (msg(7, 0, math.nan, 0.0),))
    events = core.on_packet_decoded(0.0, bad)
    assert isinstance(events[0], Rejected) and "x_m" in events[0].reason
    assert isinstance(core.on_packet_decoded(0.0, "not a packet")[0], Rejected)  # type: ignore[arg-type]
    assert core.stored_count == 0 and core.counters["rejected"] == 2


def test_loss_is_deterministic_and_has_the_configured_rate() -> None:
    assert loss_uniform(0, 1, 2, 2000) == loss_uniform(0, 1, 2, 2000)
    assert loss_uniform(0, 1, 2, 2000) != loss_uniform(0, 2, 1, 2000)
    assert loss_uniform(1, 1, 2, 2000) != loss_uniform(0, 1, 2, 2000)
    us = [loss_uniform(7, r, s, c) for r in range(10) for s in range(10) for c in range(0, 100_000, 2000)]
    # the hash spans [0, 1): with 5000 uniform draws, P(min >= 0.01) = 0.99**5000 ~ 1e-22
    assert min(us) < 0.01 and max(us) > 0.99
    assert abs(sum(us) / len(us) - 0.5) < 0.02  # 5000 draws: 3 sigma is about 0.012
    cfg = replace(CFG, loss_probability=0.3)
    lost = []
    for sender in range(200):
        core = started(station=1, config=cfg, seed=5)
        core.on_packet(0.0, packet(1000 + sender, 1, 1000.0, 2.0))
        lost.append(core.counters["lost"])
        expected = loss_uniform(5, 1, 1000 + sender, 2000) < 0.3
        assert core.counters["lost"] == int(expected)
    assert 0.2 < sum(lost) / 200 < 0.4
    all_lost = started(config=replace(CFG, loss_probability=1.0))
    all_lost.on_packet(0.0, packet(2, 1, 1000.0, 2.0, (msg(7, 0, 5000.0, 0.0),)))
    assert all_lost.stored_count == 0 and all_lost.counters["lost"] == 1


# ---------------------------------------------------------------- detection, prediction
def test_detection_creates_own_message_with_counting_seq() -> None:
    core = ObuCore(11, CFG)
    events = []
    for k in range(200):
        t = k * 0.5
        v = kmh_to_mps(120 if t <= 10 else 60 if t <= 60 else 120)
        events += core.on_sample(t, v, 100.0 * t, 0)
    dets = [e for e in events if isinstance(e, Detection)]
    assert [(d.seq, d.front, d.t_s) for d in dets] == [(0, FrontType.UPSTREAM, 10.5),
                                                        (1, FrontType.DOWNSTREAM, 60.5)]
    assert [mm.key for mm in core.messages()] == [(11, 0), (11, 1)]
    assert core.messages()[0] == msg(11, 0, 1050.0, 10.5)


def test_prediction_only_with_new_own_carriageway_messages() -> None:
    core = started(x=1000.0, cw=0, v=25.0)
    core.on_packet(0.0, packet(2, 1, 1100.0, 0.0, (msg(7, 0, 3000.0, 0.0, cw=1),)))  # other carriageway
    _, events = core.on_cycle(2.0)
    assert not any(isinstance(e, Prediction) for e in events) and core.predictions == {}
    core.on_packet(2.0, packet(2, 1, 1100.0, 2.0, (msg(8, 0, 3000.0, 0.0), msg(8, 1, 2900.0, 20.0))))
    _, events = core.on_cycle(4.0)
    preds = [e for e in events if isinstance(e, Prediction)]
    assert len(preds) == 1 and preds[0].front == FrontType.UPSTREAM and preds[0].n == 2
    assert preds[0].c_mps == pytest.approx(-5.0) and preds[0].keys == ((8, 0), (8, 1))
    # the content it used, per key: the (t_s, x_m) of the two messages sent above
    assert preds[0].used == ((0.0, 3000.0), (20.0, 2900.0))
    # front at t=4: 3000 - 5*4 = 2980, vehicle at 1000: gap 1980, closing 30 -> T = 66 s
    assert preds[0].gap_m == pytest.approx(1980.0) and preds[0].t_hat_s == pytest.approx(66.0)
    assert core.predictions[FrontType.UPSTREAM] == preds[0]
    _, events = core.on_cycle(6.0)  # nothing new: no new prediction, the latest stays
    assert not any(isinstance(e, Prediction) for e in events)
    assert core.predictions[FrontType.UPSTREAM] == preds[0]
    core.on_packet(6.0, packet(2, 1, 1100.0, 6.0, (msg(8, 0, 3000.0, 0.0),)))  # duplicate only
    assert not any(isinstance(e, Prediction) for e in core.on_cycle(8.0)[1])


def test_own_detections_are_sent_but_not_predicted_from() -> None:
    core = ObuCore(1, CFG)
    core.on_sample(0.0, kmh_to_mps(120), 0.0, 0)
    assert any(isinstance(e, Detection) for e in core.on_sample(0.5, kmh_to_mps(60), 10.0, 0))
    payload, events = core.on_cycle(2.0)
    assert not any(isinstance(e, Prediction) for e in events)
    assert [mm.key for mm in decode_packet(payload).messages] == [(1, 0)]


def test_stale_blocks_detection_and_prediction_and_restarts_ema() -> None:
    core = ObuCore(1, CFG)
    core.on_sample(0.0, kmh_to_mps(120), 0.0, 0)
    assert core.set_stale(0.7, True) == [Fault(0.7, True)]
    assert core.set_stale(0.8, True) == []  # no change, no event
    assert not any(isinstance(e, Detection) for e in core.on_sample(1.0, kmh_to_mps(60), 30.0, 0))
    core.on_packet(1.0, packet(2, 1, 100.0, 0.0, (msg(8, 0, 3000.0, 0.0),)))
    assert not any(isinstance(e, Prediction) for e in core.on_cycle(2.0)[1])
    assert core.counters["predictions_skipped_stale"] == 1
    assert core.set_stale(2.2, False) == [Fault(2.2, False)]
    # EMA restarts at the first sample after resuming: 60 km/h is its start, no step, no event
    assert core.on_sample(2.5, kmh_to_mps(60), 60.0, 0) == []
    assert core.on_sample(3.0, kmh_to_mps(60), 70.0, 0) == []
    # the message that arrived while stale is predicted from after resuming
    assert any(isinstance(e, Prediction) for e in core.on_cycle(4.0)[1])


def test_passed_received_message_dropped_at_cycle() -> None:
    core = started(x=1000.0, cw=0)
    core.on_packet(0.0, packet(2, 1, 1100.0, 0.0, (msg(8, 0, 1040.0, 0.0),)))
    assert core.stored_count == 1
    core.on_sample(2.0, 30.0, 1060.0, 0)
    _, events = core.on_cycle(2.0)
    assert Dropped(2.0, "passed", 8, 0) in events and core.stored_count == 0


# ---------------------------------------------------------------- bad samples
@pytest.mark.parametrize("sample", [
    (math.nan, 1.0, 0.0, 0), (1.0, math.nan, 0.0, 0), (1.0, 1.0, math.inf, 0), (1.0, -1.0, 0.0, 0),
    (1.0, 1.0, 0.0, 2), (-1.0, 1.0, 0.0, 0), (1.0, "fast", 0.0, 0), (1.0, 1.0, 0.0, True),
])
def test_bad_samples_are_rejected_not_crashing(sample) -> None:
    core = started(t=0.5)
    events = core.on_sample(*sample)
    assert len(events) == 1 and isinstance(events[0], Rejected) and events[0].reason.startswith("sample:")
    assert core.counters["bad_samples"] == 1 and core.x_m == 1000.0


def test_time_must_advance() -> None:
    core = started(t=1.0)
    assert isinstance(core.on_sample(1.0, 30.0, 0.0, 0)[0], Rejected)
    assert isinstance(core.on_sample(0.9994, 30.0, 0.0, 0)[0], Rejected)  # 1.000 s after rounding to ms
    assert core.on_sample(1.001, 30.0, 0.0, 0) == []


def test_constructor_validates() -> None:
    with pytest.raises(ValueError):
        ObuCore(-1, CFG)
    with pytest.raises(ValueError):
        ObuCore(1, replace(CFG, cycle_s=0.0001))
    with pytest.raises(ValueError):
        started().on_cycle(math.inf)


# ---------------------------------------------------------------- end to end, determinism
def _three_vehicles() -> list[list[str]]:
    """A (cw 0) brakes into a jam at 2000 m; B (cw 1) passes A; C (cw 0) follows behind A."""
    cores = {1: ObuCore(1, CFG), 2: ObuCore(2, CFG), 3: ObuCore(3, CFG)}
    logs: dict[int, list[str]] = {k: [] for k in cores}
    state = {1: (1500.0, kmh_to_mps(100), 0), 2: (2600.0, kmh_to_mps(100), 1), 3: (800.0, kmh_to_mps(100), 0)}
    for k in range(0, 241):
        t = k * 0.5
        payloads = {}
        for sid in sorted(cores):
            x, v, cw = state[sid]
            if sid == 1 and x >= 2000.0:
                v = kmh_to_mps(20)
            x = x + (1 if cw == 0 else -1) * v * 0.5
            state[sid] = (x, v, cw)
            logs[sid] += [e.to_json() for e in cores[sid].on_sample(t, v, x, cw)]
            if cores[sid].cycle_due(t):
                payload, events = cores[sid].on_cycle(t)
                payloads[sid] = payload
                logs[sid] += [e.to_json() for e in events]
        for sid in sorted(cores):
            for sender in sorted(payloads):
                logs[sid] += [e.to_json() for e in cores[sid].on_packet(t, payloads[sender])]
    return [logs[k] for k in sorted(logs)]


def test_transversal_hopping_end_to_end_and_deterministic_logs() -> None:
    first = _three_vehicles()
    assert first == _three_vehicles()  # identical lines for identical inputs
    a, _b, c = ([event_from_json(line) for line in log] for log in first)
    assert [e.front for e in a if isinstance(e, Detection)] == [FrontType.UPSTREAM]
    # C learns of A's upstream detection via B (the opposite carriageway) and predicts it ahead
    preds = [e for e in c if isinstance(e, Prediction)]
    assert preds and preds[0].keys == ((1, 0),) and preds[0].gap_m > 0
    assert all(line == event_from_json(line).to_json() for log in first for line in log)


# ---------------------------------------------------------------- events
ALL_EVENTS = [
    Detection(10.5, 3, 0, 1, 0, 1050.0, 16.666666666666668, 17.48),
    Detection(1.0, 3, 1, 3, 1, 5000.0, 20.0, None),
    Sent(2.0, 4, 130),
    Received(2.0, 7, 1234.5, 4, 1),
    Rejected(0.0, "packet: bad magic b'XX'"),
    Dropped(600.5, "expired", 3, 0),
    Prediction(4.0, 1, 2980.0, 10.0, -5.0, 2, ((8, 0), (8, 1)), 1000.0, 25.0, 0, 1980.0, 1650.0, 66.0,
               2650.0),
    Prediction(4.0, 2, 100.0, 1.0, 0.0, 1, ((8, 2),), 1000.0, 25.0, 1, -900.0, None, None, None),
    Prediction(4.0, 1, 2980.0, 10.0, -5.0, 2, ((8, 0), (8, 1)), 1000.0, 25.0, 0, 1980.0, 1650.0, 66.0,
               2650.0, used=((0.0, 3000.0), (20.0, 2900.0))),
    Fault(3.0, True),
]


@pytest.mark.parametrize("event", ALL_EVENTS, ids=lambda e: e.kind)
def test_event_json_roundtrip_one_sorted_line(event) -> None:
    line = event.to_json()
    assert "\n" not in line and line.startswith('{"') and f'"kind":"{event.kind}"' in line
    keys = [part.split('":')[0].lstrip('{"') for part in line[1:-1].split(',"')]
    assert keys == sorted(keys)
    assert event_from_json(line) == event


def test_event_json_floats_are_repr_exact() -> None:
    e = Received(0.1 + 0.2, 1, 1 / 3, 0, 0)
    line = e.to_json()
    assert '"t_s":0.30000000000000004' in line and f'"sender_x_m":{1 / 3!r}' in line
    assert event_from_json(line).sender_x_m == 1 / 3


@pytest.mark.parametrize("line", ["", "{}", '{"kind":"nope","t_s":1.0}', '{"kind":"sent","t_s":1.0}', "[1]",
                                  '{"kind":"prediction","keys":5}'])
def test_event_from_json_bad_lines(line: str) -> None:
    with pytest.raises(EventFormatError):
        event_from_json(line)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=120))
def test_property_core_survives_any_payload(data: bytes) -> None:
    core = started(x=1000.0, cw=0)
    core.on_packet(0.0, packet(2, 1, 1000.0, 0.0, (msg(7, 0, 5000.0, 0.0),)))
    before = core.messages()
    events = core.on_packet(0.5, data)
    assert all(isinstance(e, Rejected | Received | Dropped) for e in events)
    # a stored message disappears only with a "dropped" event that names it
    gone = {(m.origin_id, m.seq) for m in set(before) - set(core.messages())}
    assert gone <= {(e.origin_id, e.seq) for e in events if isinstance(e, Dropped)}


_msgs_strategy = st.lists(
    st.builds(JamFrontMessage, st.integers(1, 6), st.integers(0, 8), st.sampled_from(list(FrontType)),
              st.integers(0, 1), st.floats(0.0, 3000.0), st.floats(0.0, 40.0)),
    max_size=40, unique_by=lambda m: m.key)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.integers(2, 5), st.integers(0, 1), st.floats(700.0, 1300.0), _msgs_strategy),
                min_size=1, max_size=8),
       st.integers(1, 40))
def test_property_bytes_view_and_packet_paths_agree(packets, capacity: int) -> None:
    # the three ways in (process mode: bytes; fleet: a shared view; a decoded Packet) must give
    # identical event lines, stores and counters, including the set-based all-known fast path
    cfg = replace(CFG, capacity=capacity)
    cores = [started(station=1, x=1000.0, cw=0, config=cfg) for _ in range(3)]
    logs: list[list[str]] = [[], [], []]
    for k, (sender, cw, x, msgs) in enumerate(packets):
        t = 1.0 + k * 2.0
        for core in cores:
            core.on_sample(t, 20.0, 1000.0 + k, 0)
        data = packet(sender, cw, x, t, tuple(msgs))
        for rep in range(2):  # the same packet again: everything known
            view = decode_packet_view(data)
            logs[0] += [e.to_json() for e in cores[0].on_packet(t + rep * 0.1, data)]
            logs[1] += [e.to_json() for e in cores[1].on_packet_decoded(t + rep * 0.1, view)]
            logs[2] += [e.to_json() for e in cores[2].on_packet_decoded(t + rep * 0.1, decode_packet(data))]
        for i, core in enumerate(cores):
            logs[i] += [e.to_json() for e in core.on_cycle(t)[1]]
    assert logs[0] == logs[1] == logs[2]
    assert cores[0].messages() == cores[1].messages() == cores[2].messages()
    assert cores[0].counters == cores[1].counters == cores[2].counters
    assert cores[0].stored_count <= capacity


@settings(max_examples=400, deadline=None)
@given(t=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)),
       x=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)),
       a=st.one_of(st.integers(-2**40, 2**40), st.booleans()), b=st.integers(0, 300),
       reason=st.sampled_from(["capacity", "expired", "passed", 'we"ird\\', "é"]))
def test_event_lines_written_directly_equal_json_dumps(t, x, a, b, reason):
    """Received, Sent and Dropped lines are formatted by hand: byte for byte json.dumps (sorted keys,
    compact, repr floats), and a value json.dumps refuses (NaN, inf) is refused the same way."""
    import json

    from obu.core.events import Dropped, Received, Sent, event_to_dict, to_json

    for e in (Received(t, a, x, b, b // 2), Dropped(t, reason, a, b), Sent(t, b, a), Sent(x, a, b)):
        try:
            ref = json.dumps(event_to_dict(e), sort_keys=True, separators=(",", ":"), allow_nan=False)
        except ValueError:
            with pytest.raises(ValueError):
                to_json(e)
            continue
        assert to_json(e) == ref


def test_prediction_line_equals_json_dumps_of_its_dict() -> None:
    """A Prediction's keys go to json.dumps as tuples (arrays in JSON), the same bytes as lists."""
    import json

    from obu.core.events import Prediction, event_from_json, event_to_dict, to_json

    p = Prediction(12.5, 1, 1000.25, 10.0, -4.1, 3, ((1, 0), (2, 7), (4294967295, 3)), 900.0, 30.0, 0,
                   100.0, None, 1.5, None)
    ref = json.dumps(event_to_dict(p), sort_keys=True, separators=(",", ":"), allow_nan=False)
    assert to_json(p) == ref and '"keys":[[1,0],[2,7],[4294967295,3]]' in ref
    assert event_from_json(ref) == p
