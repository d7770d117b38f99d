"""The attacker's decisions (simbridge/attack_plan.py) and the phantom rule (simbridge/analysis/attack.py).

Expected values come from the scenario's own numbers (offsets, shifts, the road) and from decoding
the attacker's bytes with the OBU's decoder, never from the plan's internals.
"""

from __future__ import annotations

import pytest

from obu.core.config import ConfigError
from obu.core.events import Detection, Prediction, Rejected
from obu.core.model import FrontType, JamFrontMessage
from obu.wire.ivc import OwnState, wire_of
from obu.wire.packet import PacketError
from simbridge.analysis.attack import attack_summary, honest_generations, is_phantom
from simbridge.attack_plan import KINDS, AttackPlan, AttackSettings, Heard, refuse_inprocess
from simbridge.pki import TEST_SALT, build_pki
from simbridge.scenario import SCENARIO_DIR, load_scenario

SCENARIO = load_scenario(SCENARIO_DIR / "attack.toml")
CFG = SCENARIO.obu_config()
WIRE = wire_of(CFG)
ROAD_M = SCENARIO.road.length_m  # 5000 m


def settings(**kw) -> AttackSettings:
    base = {"start_s": 0.0, "stop_s": 1000.0, "rates": dict.fromkeys(KINDS, 0.0)}
    rates = kw.pop("rates", {})
    base["rates"].update(rates)
    return AttackSettings.from_tree({**base, **kw})


PKI = build_pki(42, TEST_SALT, (), WIRE.timebase.start_its_ms // 1000)


def honest(station: int, x_m: float, cw: int, t_s: float, n_msgs: int = 1, signed: bool = False) -> Heard:
    """A broadcast as an honest OBU makes it, with ``n_msgs`` own upstream messages (``signed``:
    with the station's ticket of the scenario PKI, as with security on)."""
    signer = PKI.credentials(station).signer() if signed else None
    frames = []
    for i in range(n_msgs):
        m = JamFrontMessage(station, i, FrontType.UPSTREAM, cw, x_m, t_s - 10.0 * (i + 1))
        frames.append(WIRE.own_record(station, m, OwnState(m.t_s, x_m, 20.0, cw), (), signer=signer)[0])
    state = OwnState(t_s, x_m, 25.0, cw)
    if signer is None:
        payload = WIRE.broadcast(station, state, WIRE.block(frames), len(frames))
    else:
        payload = WIRE.broadcast(station, state, WIRE.block(frames), len(frames), signer,
                                 WIRE.frames_digest(frames), True)
    return Heard(station, cw, int(x_m // CFG.range_m), payload)


def plan(s: AttackSettings, seed: int = 42) -> AttackPlan:
    return AttackPlan(s, WIRE, seed, cell_m=CFG.range_m, cycle_s=CFG.cycle_s, road_length_m=ROAD_M)


def test_the_scenario_file_has_an_attack_and_bad_sections_are_refused():
    s = AttackSettings.from_tree(SCENARIO.section("attack"))
    assert s.enabled and s.start_s < s.stop_s and set(s.rates) == set(KINDS) and all(s.rates.values())
    with pytest.raises(ConfigError, match="unknown keys"):
        AttackSettings.from_tree({"rate": 1})
    with pytest.raises(ConfigError, match="rates"):
        AttackSettings.from_tree({"rates": {"nuke": 1.0}})
    with pytest.raises(ConfigError, match="before start_s"):
        AttackSettings.from_tree({"start_s": 10.0, "stop_s": 5.0})
    with pytest.raises(ConfigError, match="non-negative"):
        AttackSettings.from_tree({"alter_shift_m": -1.0})
    with pytest.raises(ConfigError, match="in-process"):
        refuse_inprocess(SCENARIO)
    refuse_inprocess(load_scenario(SCENARIO_DIR / "paper.toml"))  # no [attack]: nothing to refuse


def test_forged_broadcasts_claim_a_near_sender_and_fronts_2_km_ahead():
    p = plan(settings(rates={"forged": 1.0 / CFG.cycle_s}))  # one per cycle
    target = honest(17, 1000.0, 0, 300.0)
    out = p.cycle(300_000, [target])
    assert [i.kind for i in out] == ["forged"]
    view = WIRE.decode(out[0].payload)  # well-formed: the OBU's own decoder reads it
    assert view.sender_carriageway == 1 and 60.0 <= abs(view.sender_x_m - 1000.0) <= 140.0
    assert view.sender_id not in (17,) and out[0].carriageway == 1
    assert out[0].cell == int(view.sender_x_m // CFG.range_m)
    msgs = [view.message(i) for i in range(len(view))]
    assert len(msgs) == 3 and {m.front for m in msgs} == {FrontType.UPSTREAM}
    assert {m.carriageway for m in msgs} == {0}
    # 2 km (+-10 %) ahead of the target in its driving direction (+x on carriageway 0), last minute
    assert all(1700.0 <= m.x_m - 1000.0 <= 2500.0 for m in msgs)
    assert all(240.0 <= m.t_s < 300.0 for m in msgs)
    # the invented front moves upstream: the newer a message, the smaller x on carriageway 0
    by_t = sorted(msgs, key=lambda m: m.t_s)
    assert by_t[0].x_m > by_t[-1].x_m


def test_replays_are_byte_for_byte_and_late_ones_come_after_the_delay():
    p = plan(settings(rates={"replay_now": 1.0 / CFG.cycle_s, "replay_late": 1.0 / CFG.cycle_s},
                      replay_delay_s=10.0))
    seen: dict[bytes, int] = {}
    for k in range(8):
        h = honest(5, 2000.0 - 50.0 * k, 1, 2.0 * k)
        seen[h.payload] = 2000 * k
        out = p.cycle(2000 * k, [h])
        kinds = [i.kind for i in out]
        assert kinds.count("replay_late") == (1 if 2.0 * k >= 10.0 else 0)
        now = next(i for i in out if i.kind == "replay_now")
        assert now.payload == h.payload and now.claims["heard_t_ms"] == 2000 * k  # at once
        late = [i for i in out if i.kind == "replay_late"]
        for i in late:  # an earlier honest broadcast, at least the delay old
            assert seen[i.payload] == i.claims["heard_t_ms"] <= 2000 * k - 10_000


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_altered_broadcasts_move_one_denm_by_the_shift_with_a_later_reference_time(signed):
    p = plan(settings(rates={"altered": 1.0 / CFG.cycle_s}, alter_shift_m=1000.0))
    h = honest(9, 2500.0, 0, 100.0, n_msgs=2, signed=signed)
    out = p.cycle(100_000, [h])
    assert [i.kind for i in out] == ["altered"]
    before, after = WIRE.decode(h.payload), WIRE.decode(out[0].payload)
    assert len(out[0].payload) == len(h.payload)  # altered in place, signatures left as they were
    assert bool(after.sender_frame) == signed and all(after.info(i).secured == signed for i in range(2))
    assert before.ids == after.ids  # the same identities ...
    moved = [i for i in range(len(after)) if after.message(i) != before.message(i)]
    assert len(moved) == 1  # ... one of them with other content
    i = moved[0]
    assert abs(after.message(i).x_m - before.message(i).x_m) == pytest.approx(1000.0, abs=0.05)
    assert after.compare(i, before.record(i)) == 1  # DEN semantics: it supersedes the stored one


def test_signed_forgeries_carry_valid_looking_signatures_of_a_foreign_pki():
    p = plan(settings(rates={"forged_signed": 1.0 / CFG.cycle_s}))
    h = honest(17, 1000.0, 0, 300.0, signed=True)
    out = p.cycle(300_000, [h])
    assert [i.kind for i in out] == ["forged_signed"]
    view = WIRE.decode(out[0].payload)
    assert view.sender_frame and all(view.info(i).secured for i in range(len(view)))
    # the scenario PKI's trust store does not know the signer's root: refused by the verify service
    from obu.core.verify import VerifyService

    verify = VerifyService(PKI.trust_store())
    t_us = WIRE.timebase.time64_us(300.0)
    assert verify.verify_sender(WIRE.decode(h.payload).sender_frame, t_us).ok  # the honest one passes
    assert not verify.verify_sender(view.sender_frame, t_us).ok


def test_the_insider_follows_one_vehicle_and_signs_with_its_ticket():
    signer = PKI.credentials(999_999).signer()
    p = AttackPlan(settings(rates={"forged": 1.0 / CFG.cycle_s}), WIRE, 42, cell_m=CFG.range_m,
                   cycle_s=CFG.cycle_s, road_length_m=ROAD_M, insider=(999_999, signer))
    offsets = []
    for k in range(5):
        t_s = 300.0 + 2 * k
        heard = [honest(17, 1000.0 + 60.0 * k, 0, t_s), honest(18, 1500.0 - 60.0 * k, 1, t_s)]
        out = p.cycle(300_000 + 2000 * k, heard)
        view = WIRE.decode(out[0].payload)
        assert view.sender_id == 999_999
        assert {view.message(i).origin_id for i in range(len(view))} == {999_999}
        target = out[0].claims["target"]
        offsets.append((target, view.sender_x_m - (1000.0 + 60.0 * k if target == 17 else 1500.0 - 60.0 * k)))
    assert len({t for t, _ in offsets}) == 1  # one vehicle followed ...
    assert max(o for _, o in offsets) - min(o for _, o in offsets) < 1.0  # ... at one offset (mm rounding)


def test_random_bytes_and_bit_flips_are_published_near_heard_vehicles():
    p = plan(settings(rates={"random": 1.0 / CFG.cycle_s, "bitflip": 1.0 / CFG.cycle_s}))
    h = honest(3, 700.0, 0, 50.0)
    out = p.cycle(50_000, [h])
    assert sorted(i.kind for i in out) == ["bitflip", "random"]
    for i in out:
        assert (i.carriageway, i.cell) == (h.carriageway, h.cell) and i.payload != h.payload
    flipped = next(i for i in out if i.kind == "bitflip")
    diff = sum(bin(a ^ b).count("1") for a, b in zip(flipped.payload, h.payload, strict=True))
    assert 1 <= diff <= 4
    rnd = next(i for i in out if i.kind == "random")
    with pytest.raises(PacketError):
        WIRE.decode(rnd.payload)


def test_the_attack_follows_its_window_and_the_seed():
    s = settings(start_s=10.0, stop_s=20.0, rates=dict.fromkeys(KINDS, 1.0))
    runs = []
    for seed in (1, 1, 2):
        p = plan(s, seed)
        out = []
        for k in range(15):
            heard = [honest(4, 1000.0 + 60 * k, 0, 2.0 * k)]
            out.append([(i.kind, i.payload) for i in p.cycle(2000 * k, heard)])
        runs.append(out)
        assert sum(p.injected.values()) == sum(len(c) for c in out)
    assert runs[0] == runs[1] and runs[0] != runs[2]  # the same seed: the same bytes
    active = [k for k, c in enumerate(runs[0]) if c]
    assert active and min(active) >= 5 and max(active) <= 9  # t in [10 s, 20 s)
    # 1 packet/s per kind at a 2 s cycle: 2 credits per kind and cycle (replays need a past)
    assert len(runs[0][6]) >= 2 * 4


def _pred(keys, used, front=1, cw=0) -> Prediction:
    return Prediction(100.0, front, 3000.0, 90.0, -4.0, len(keys), tuple(keys), 1000.0, 25.0, cw, 2000.0,
                      None, None, None, used=tuple(used))


def test_phantom_rule_by_identity_and_content():
    det = {7: [Detection(50.0, 7, 0, 1, 0, 3000.004, 5.0, 20.0),
               Detection(60.0, 7, 1, 1, 0, 2950.0, 5.0, 20.0)]}

    gens = honest_generations(det)
    ok = _pred([(7, 0), (7, 1)], [(50.0, 3000.0), (60.0, 2950.2)])  # map-matching: within 0.5 m
    assert not is_phantom(ok, gens)
    assert is_phantom(_pred([(7, 0), (99, 0)], [(50.0, 3000.0), (60.0, 2950.0)]), gens)  # invented
    assert is_phantom(_pred([(7, 0)], [(50.0, 4000.0)]), gens)  # honest identity, moved 1 km
    assert is_phantom(_pred([(7, 0)], [(50.5, 3000.0)]), gens)  # another detection time
    assert is_phantom(_pred([(7, 0)], [(50.0, 3000.0)], front=2), gens)  # another front type
    assert is_phantom(_pred([(7, 0)], [(50.0, 3000.0)], cw=1), gens)  # another carriageway
    logs = {**det, 8: [ok, _pred([(99, 0)], [(1.0, 1.0)]), Rejected(3.0, "packet: broadcast: bad magic")]}
    s = attack_summary(logs, {"injected": {"forged": 1}, "total": 1})
    assert (s["phantom_predictions"], s["predictions"], s["obus_with_phantom"]) == (1, 2, 1)
    assert s["injected"] == {"forged": 1} and s["rejected_by_reason"] == {"packet: broadcast": 1}


def test_the_in_process_mode_refuses_an_attack(tmp_path):
    from simbridge.inprocess import run_inprocess

    with pytest.raises(ConfigError, match="process or fleet mode"):
        run_inprocess(SCENARIO, tmp_path)
    assert not (tmp_path / "events").exists()  # refused before anything was written


class _Sample:
    def __init__(self, key: str, t_ms: int, payload: bytes) -> None:
        from obu.wire import keyspace as ks

        self.key_expr, self._payload = key, payload
        self.attachment = _Bytes(ks.cycle_tag(t_ms))

    @property
    def payload(self) -> _Bytes:
        return _Bytes(self._payload)


class _Bytes:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sub:
    def __init__(self, samples: list[_Sample]) -> None:
        self._samples = samples

    def try_recv(self) -> _Sample | None:
        return self._samples.pop(0) if self._samples else None


def test_the_attackers_ear_keeps_only_the_next_cycles():
    from simbridge.attacker import RoadEar

    ear = RoadEar.__new__(RoadEar)  # (its zenoh subscriber replaced by a list)
    ear._base, ear.samples, ear.bad_keys, ear.early = 1000, [], 0, 0
    ear._sub = _Sub([_Sample("ivc/road/0/1/7", 2000, b"now"), _Sample("ivc/road/0/1/8", 4000, b"next"),
                     _Sample("ivc/road/0/1/9", 2000 + 10_001, b"far"),
                     _Sample("ivc/road/0/1/9", 10**12, b"x")])
    got = ear.wait({7}, 2000, 0.0)
    assert [(k.station, p) for k, p in got] == [(7, b"now")]
    assert [(k.station, c) for k, c, _ in ear.samples] == [(8, 4000)] and ear.early == 2
