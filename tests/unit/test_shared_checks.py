"""The checks the cores of one host share (obu/core/shared_checks.py) give every core what it gets
judging each broadcast alone: the same events, the same counters, the same learned tickets.

Two worlds run the same random road: cores on both carriageways broadcasting signed denm
packets, some braking (fronts to relay), an insider signing implausible or unsigned frames, some
receivers revoking a signer mid-run, and a certificate period (digest signers, requests). Each
cycle's broadcasts are decoded once and the same views go to every core, as in a fleet host; in
one world the cores share a verdict cache with the memos, in the other a verdict cache whose
memos are switched off (the frame-by-frame path of every check)."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from obu.core.config import ObuConfig
from obu.core.events import to_json
from obu.core.model import FrontType, JamFrontMessage
from obu.core.obu_core import ObuCore
from obu.core.shared_checks import BlockMemo, PacketMemo, SenderMemo
from obu.core.verify import VerdictCache
from obu.wire.ivc_base import OwnState
from obu.wire.ivc_denm import denm_wire_of
from obu.wire.timebase import TimeBase
from simbridge.pki import TEST_SALT, build_pki

CFG = ObuConfig(cycle_s=0.5)
TB = TimeBase.from_utc(CFG.start_utc)
INSIDER = 9


class _Unshared(VerdictCache):
    """A shared verdict cache without the memos: each core judges each frame itself."""

    def __init__(self) -> None:
        super().__init__()
        self.senders = None  # type: ignore[assignment]
        self.packets = None  # type: ignore[assignment]
        self.blocks = None  # type: ignore[assignment]


def _insider_packet(wire, signer, t_s: float, x_m: float, kind: int, seq: int) -> bytes:
    """A broadcast of the insider (carriageway 0 at x_m): an honest front, one 2 km away, one
    detected 2 s ahead, or an unsigned frame, with a signed sender frame."""
    here = OwnState(t_s, x_m, 20.0, 0)
    msgs = [JamFrontMessage(INSIDER, seq, FrontType.UPSTREAM, 0, x_m, t_s)]
    if kind == 1:
        msgs.append(JamFrontMessage(INSIDER, seq + 1, FrontType.UPSTREAM, 0, x_m + 2000.0, t_s))
    elif kind == 2:
        msgs.append(JamFrontMessage(INSIDER, seq + 1, FrontType.UPSTREAM, 0, x_m, t_s + 2.0))
    recs = [wire.own_record(INSIDER, m, here, [], signer=signer)[0] for m in msgs]
    if kind == 3:
        plain = JamFrontMessage(INSIDER, seq + 1, FrontType.UPSTREAM, 0, x_m, t_s)
        recs.append(wire.own_record(INSIDER, plain, here, [])[0])
    return wire.broadcast(INSIDER, here, wire.block(recs), len(recs), signer, wire.frames_digest(recs), True)


def _run(plan: dict, shared: bool) -> list:
    pki = build_pki(5, TEST_SALT, [], TB.start_its_ms // 1000)
    cache = VerdictCache() if shared else _Unshared()
    n = plan["n"]
    cores = [ObuCore(s, CFG, 0, pki.credentials(s, certificate_period_ms=plan["period_ms"]).gate(CFG, cache))
             for s in range(1, n + 1)]
    wire = denm_wire_of(CFG)
    insider = pki.credentials(INSIDER).signer()
    logs: dict[int, list[str]] = {c.station_id: [] for c in cores}
    crl = None
    for k in range(round(plan["until_s"] * 10) + 1):
        t = round(k * 0.1, 3)
        for c in cores:
            s = c.station_id
            brake = plan["brake_s"].get(s)
            v = 2.0 if brake is not None and t >= brake else 28.0
            x = 1000.0 + 20.0 * s + 28.0 * t if s % 2 else 1300.0 - 20.0 * s + 28.0 * t
            logs[s] += [to_json(e) for e in c.on_sample(t, v, x, s % 2)]
        if t == plan["revoke_s"]:
            pki.revoke(plan["revoked"], TB.time64_us(t))
            crl = pki.issue_crl(TB.time64_us(t))
            for c in cores:
                if c.station_id in plan["revokers"]:
                    c.security.apply_crl(crl)
        if not cores[0].cycle_due(t):
            continue
        payloads = []
        for c in cores:
            p, evs = c.on_cycle(t)
            logs[c.station_id] += [to_json(e) for e in evs]
            payloads.append((c.station_id, p))
        kind = plan["insider"].get(round(t * 2))
        if kind is not None:
            payloads.append((INSIDER, _insider_packet(wire, insider, t, 1000.0 + 28.0 * t, kind, 2 * k)))
        views = [(s, wire.decode(p)) for s, p in sorted(payloads)]  # decoded once, as route does
        for c in cores:
            for s, view in views:
                if s != c.station_id:
                    logs[c.station_id] += [to_json(e) for e in c.on_packet_decoded(t, view)]
    return [(logs[c.station_id], c.counters, sorted(c.security.verify.trust._tickets)) for c in cores]


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(3, 5), period_ms=st.sampled_from([0, 1000]),
       brake=st.dictionaries(st.integers(1, 5), st.sampled_from([4.0, 6.5, 8.0]), max_size=3),
       insider=st.dictionaries(st.integers(0, 26), st.integers(0, 3), max_size=8),
       revoke_s=st.sampled_from([3.0, 7.5, 99.0]), revoked=st.sampled_from([1, 2, INSIDER]),
       revokers=st.sets(st.integers(1, 5), max_size=3))
def test_shared_checks_give_each_core_its_own_result(n, period_ms, brake, insider, revoke_s, revoked,
                                                     revokers):
    plan = {"n": n, "period_ms": period_ms, "brake_s": brake, "insider": insider, "revoke_s": revoke_s,
            "revoked": revoked, "revokers": revokers, "until_s": 13.0}
    alone = _run(plan, shared=False)
    together = _run(plan, shared=True)
    for (log_a, counters_a, tickets_a), (log_b, counters_b, tickets_b) in zip(alone, together, strict=True):
        assert log_b == log_a
        assert counters_b == counters_a
        assert tickets_b == tickets_a


def test_the_memos_keep_one_receive_time_and_refuse_an_earlier_one():
    memo = PacketMemo()
    view, other = object(), object()
    memo.put(view, 1000, "p", "checks")  # type: ignore[arg-type]
    assert memo.get(view, 1000, "p") == "checks"
    assert memo.get(other, 1000, "p") is None and memo.get(view, 1000, "q") is None
    memo.put(other, 500, "p", "late")  # type: ignore[arg-type]
    assert memo.get(view, 1000, "p") == "checks" and memo.get(other, 500, "p") is None
    memo.put(other, 1500, "p", "next")  # type: ignore[arg-type]
    assert memo.get(view, 1000, "p") is None and memo.get(other, 1500, "p") == "next"
    senders = SenderMemo()
    assert senders.get(b"x", 0) is None and len(senders) == 0


def _gate_counts(gate) -> dict:
    return {"verify": dict(gate.verify.counters), "gate": dict(gate._counters),
            "plaus": dict(gate.plausibility.counters)}


def test_a_block_judged_once_holds_later_but_a_future_detection_is_judged_again():
    """A sender's block repeated in the next cycles is judged at its first time and replayed: the
    same frames kept and the same counts as judging alone at each time; a block with a frame
    detected in the future (refused then) is judged again later, when that frame passes."""
    pki = build_pki(2, TEST_SALT, [], TB.start_its_ms // 1000)
    signer = pki.credentials(2).signer()
    wire = denm_wire_of(CFG)
    here = OwnState(10.0, 1000.0, 20.0, 0)
    honest = JamFrontMessage(2, 1, FrontType.UPSTREAM, 0, 1000.0, 9.0)
    ahead = JamFrontMessage(2, 2, FrontType.UPSTREAM, 0, 1000.0, 12.0)  # 2 s after the first broadcast
    for msgs, kept_by_time, judged_ms in (([honest], {10.0: 1, 11.0: 1, 12.5: 1}, 10_000),
                                          ([honest, ahead], {10.0: 1, 11.0: 1, 12.5: 2}, 12_500)):
        recs = [wire.own_record(2, m, here, [], signer=signer)[0] for m in msgs]
        block = wire.block(recs)
        cache = VerdictCache()
        shared, alone = pki.credentials(1).gate(CFG, cache), pki.credentials(1).gate(CFG, _Unshared())
        for t_s, kept in kept_by_time.items():
            state = OwnState(t_s, 1000.0 + 20.0 * (t_s - 10.0), 20.0, 0)
            data = wire.broadcast(2, state, block, len(recs), signer, wire.frames_digest(recs), True)
            view = wire.decode(data)
            t_ms = round(t_s * 1000)
            got, want = shared.check_messages(view, t_ms), alone.check_messages(view, t_ms)
            assert len(got.ids) == len(want.ids) == kept
            assert got.ids == want.ids
            assert _gate_counts(shared) == _gate_counts(alone)
        held = cache.blocks.get(view.block_key(), 13_000, shared._profile)
        assert held is not None and held.t_ms == judged_ms  # kept from the first time all may pass


def test_the_block_memo_refuses_another_profile_and_an_earlier_time():
    from obu.core.shared_checks import BlockChecks

    memo = BlockMemo()
    judged = BlockChecks(None, 0, (("verify", "message_ok", 2),), (), 4000)
    memo.put(("k",), "p", judged)
    assert memo.get(("k",), 4000, "p") is judged and memo.get(("k",), 6000, "p") is judged
    assert memo.get(("k",), 3999, "p") is None  # judged later than asked: not replayed backwards
    assert memo.get(("k",), 6000, "q") is None and memo.get(("other",), 6000, "p") is None
    memo.put(("later",), "p", BlockChecks(None, 0, (), (), 60_000))
    assert memo.get(("k",), 60_000, "p") is None  # unused for longer than a few cycles: gone
