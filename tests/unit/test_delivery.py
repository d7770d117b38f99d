"""A cycle's packets sorted for all receivers at once (obu/core/delivery.py, ``route_split``,
``ObuCore.on_split``) against the per-packet path it replaces (``route`` and ``on_packet_decoded``
of every handed packet in turn): the same events, counters and next broadcast, receiver by receiver."""

from __future__ import annotations

import math
import random
from dataclasses import replace
from types import SimpleNamespace

import pytest

from obu.core.config import ObuConfig
from obu.core.delivery import Handed, Listener, split
from obu.core.model import FrontType, JamFrontMessage
from obu.core.obu_core import ObuCore
from obu.io.reception import PREFILTER_MARGIN_M, route, route_split
from obu.wire.packet import VERSION, Packet, PacketView, decode_packet_view, encode_packet

# jf1; a byte budget small enough that how many senders a core heard changes its next broadcast
CFG = ObuConfig(wire="jf1", channel_share_bps=2000.0)
REACH_M = CFG.range_m + PREFILTER_MARGIN_M
T_S = 10.0


def _packet(sender: int, cw: int, x_m: float, n_msgs: int, rng: random.Random) -> bytes:
    msgs = tuple(JamFrontMessage(rng.randrange(1, 60), rng.randrange(50), rng.choice(list(FrontType)),
                                 rng.randrange(2), rng.uniform(0.0, 5000.0), T_S - rng.uniform(0.0, 5.0))
                 for _ in range(n_msgs))
    return encode_packet(Packet(VERSION, sender, cw, x_m, T_S - 0.5, msgs))


def _cores(places: list[tuple[int, float | None, int]], config: ObuConfig) -> dict[int, ObuCore]:
    cores = {}
    for sid, x_m, cw in places:
        core = ObuCore(sid, config)
        if x_m is not None:
            core.on_sample(T_S - 0.25, 30.0, x_m, cw)
        cores[sid] = core
    return cores


def _scene(seed: int) -> tuple[list[tuple[int, float | None, int]], list[tuple[int, None, bytes]]]:
    """Receivers (some without a position, some at the same place) and packets sent at the
    receivers' range and reach edges, exactly, and anywhere near (ascending sender id)."""
    rng = random.Random(seed)
    places: list[tuple[int, float | None, int]] = []
    for sid in range(1, 16):
        x = None if rng.random() < 0.1 else round(rng.uniform(0.0, 3000.0), 3)
        places.append((sid, x, rng.randrange(2)))
    places.append((16, places[2][1], 1 - places[2][2]))  # the same place as station 3
    placed = [x for _, x, _ in places if x is not None]
    heard = []
    for sender in sorted(rng.sample(range(1, 40), 30)):
        x0 = rng.choice(placed)
        edge = rng.choice([CFG.range_m, -CFG.range_m, REACH_M, -REACH_M, 0.0, rng.uniform(-400.0, 400.0)])
        x = x0 + edge + rng.choice([0.0, 0.0, 1e-9, -1e-9])
        heard.append((sender, None, _packet(sender, rng.randrange(2), x, rng.randrange(5), rng)))
    return places, heard


def _old(places, heard, config: ObuConfig, t_s: float = T_S) -> dict[int, tuple]:
    cores = _cores(places, config)
    out = {}
    handed = route(heard, [(sid, cores[sid].x_m) for sid, _, _ in places], REACH_M)
    for sid, _, _ in places:
        core, events = cores[sid], []
        for p in handed[sid]:
            events += core.on_packet(t_s, p) if isinstance(p, bytes) else core.on_packet_decoded(t_s, p)
        out[sid] = (len(handed[sid]), events, core)
    return out


def _new(places, heard, config: ObuConfig, t_s: float = T_S) -> dict[int, tuple]:
    cores = _cores(places, config)
    out = {}
    handed = route_split(heard, [(sid, cores[sid].x_m, cores[sid].listener()) for sid, _, _ in places],
                         REACH_M)
    for sid, _, _ in places:
        core, got, events = cores[sid], handed[sid], []
        if isinstance(got, Handed):
            events = core.on_split(t_s, got)
        else:
            for p in got:
                events += core.on_packet(t_s, p) if isinstance(p, bytes) else core.on_packet_decoded(t_s, p)
        out[sid] = (len(got), events, core)
    return out


def _same(old: dict[int, tuple], new: dict[int, tuple]) -> None:
    assert old.keys() == new.keys()
    for sid in old:
        n_a, ev_a, a = old[sid]
        n_b, ev_b, b = new[sid]
        assert n_a == n_b, sid
        assert [e.to_json() for e in ev_a] == [e.to_json() for e in ev_b], sid
        assert a.counters == b.counters, sid
        assert a.on_cycle(T_S + 2.0) == b.on_cycle(T_S + 2.0), sid  # the heard senders set the budget


@pytest.mark.parametrize("seed", range(12))
def test_split_gives_what_each_packet_in_turn_gives(seed: int) -> None:
    places, heard = _scene(seed)
    new = _new(places, heard, CFG)
    assert sum(isinstance(c.listener(), Listener) for _, _, c in new.values()) >= 10  # the split was used
    _same(_old(places, heard, CFG), new)


def test_split_counts_by_hand() -> None:
    # receiver 1 at 1000 m on carriageway 0, range 250, reach 300
    views = [decode_packet_view(_packet(s, cw, x, n, random.Random(s)))
             for s, cw, x, n in [(2, 1, 1250.0, 1), (3, 0, 1250.0, 2), (4, 1, 1250.0 + 1e-9, 3),
                                 (5, 0, 700.0, 4), (6, 1, 699.999, 1), (1, 1, 1000.0, 1)]]
    li = Listener(1, 1000.0, 0, 250.0, (PacketView,))
    (h,) = split(views, [li], REACH_M)
    assert [v.sender_id for v in h.judged] == [2]  # 6 is beyond the reach, 1 is the own packet
    assert h.heard == [3] and h.heard_messages == 2
    assert h.out_of_range == 2 and len(h) == 4  # 4 (just beyond 250 m) and 5 (at 300 m)


def test_cores_with_a_channel_model_or_loss_get_every_packet() -> None:
    places, heard = _scene(3)
    lossy = replace(CFG, loss_probability=0.3)
    assert all(c.listener() is None for c in _cores(places, lossy).values())
    _same(_old(places, heard, lossy), _new(places, heard, lossy))


def test_a_packet_that_does_not_decode_or_a_nan_position_sends_everyone_the_old_way() -> None:
    places, heard = _scene(5)
    junk = [*heard[:5], (45, None, b"\x01garbage"), *heard[5:]]
    new = _new(places, junk, CFG)
    assert not any(isinstance(h, Handed) for h in route_split(
        junk, [(sid, x, Listener(sid, x, cw, 250.0, (PacketView,)) if x is not None else None)
               for sid, x, cw in places], REACH_M).values())
    _same(_old(places, junk, CFG), new)
    # no wire decodes a NaN position (jf1 and denm refuse it); a decoder that did gets route's lists
    views = {bytes([i]): SimpleNamespace(sender_id=i, sender_x_m=x, sender_carriageway=1, ids=())
             for i, x in [(2, 1000.0), (3, math.nan), (4, 1100.0)]}
    nan = [(v.sender_id, None, b) for b, v in views.items()]
    receivers = [(1, 1000.0, Listener(1, 1000.0, 0, 250.0, (SimpleNamespace,)))]
    got = route_split(nan, receivers, REACH_M, decode=views.__getitem__)
    assert got == route(nan, [(1, 1000.0)], REACH_M, decode=views.__getitem__)
    assert [v.sender_id for v in got[1]] == [2, 3, 4]  # bisect hands the NaN on; split would not


def test_a_receive_time_that_is_not_valid_gives_the_same_rejections() -> None:
    places, heard = _scene(7)
    for bad_t in (-1.0, math.inf, 2e10):
        old, new = _old(places, heard, CFG, bad_t), _new(places, heard, CFG, bad_t)
        assert any(ev for _, ev, _ in new.values())
        _same(old, new)
