"""The freshness window of sender frames (issue 12): ``[ivc] freshness_s``, by default
min(1 s, cycle_s / 2), so that an honest broadcast replayed one cycle later to a receiver that did
not hear the original is stale, at the paper's 2 s cycle and at the propagation scenario's 0.5 s."""

from __future__ import annotations

import pytest

from obu.core.config import ConfigError, ObuConfig
from obu.core.obu_core import ObuCore
from obu.io.configfile import load_obu_config
from obu.wire.timebase import TimeBase
from simbridge.pki import TEST_SALT, build_pki


def _cores(cfg: ObuConfig):
    pki = build_pki(4, TEST_SALT, [], TimeBase.from_utc(cfg.start_utc).start_its_ms // 1000)
    return [ObuCore(s, cfg, 0, pki.credentials(s).gate(cfg)) for s in (1, 2, 3)]


@pytest.mark.parametrize("cycle_s", [2.0, 0.5])
def test_a_replay_one_cycle_late_is_stale_for_a_receiver_that_missed_the_original(cycle_s):
    cfg = ObuConfig(cycle_s=cycle_s)
    assert cfg.freshness_window_s == min(1.0, cycle_s / 2)  # 1 s at 2 s, 0.25 s at 0.5 s
    a, b, c = _cores(cfg)
    t = 10.0
    a.on_sample(t, 28.0, 1000.0, 0)
    b.on_sample(t, 28.0, 1100.0, 1)
    honest, _ = a.on_cycle(t)
    b.on_packet(t, honest)  # b hears it at once (age 0): accepted
    assert b.counters["sec_sender_ok"] == 1
    # c was out of range at t; one cycle later it is near, and the attacker plays the frame again
    late = t + cycle_s
    c.on_sample(late, 28.0, 1000.0 + 28.0 * cycle_s + 50.0, 1)
    c.on_packet(late, honest)
    assert c.counters["sec_stale"] == 1 and c.counters["sec_sender_ok"] == 0
    # ... and at the edge of the window: age == window is fresh, a millisecond more is stale
    d, e = _cores(cfg)[1:]
    edge = t + cfg.freshness_window_s
    d.on_sample(edge, 28.0, 1100.0, 1)
    d.on_packet(edge, honest)
    e.on_sample(edge + 0.001, 28.0, 1100.0, 1)
    e.on_packet(edge + 0.001, honest)
    assert (d.counters["sec_sender_ok"], d.counters["sec_stale"]) == (1, 0)
    assert (e.counters["sec_sender_ok"], e.counters["sec_stale"]) == (0, 1)


def test_freshness_setting_is_validated_and_overridable():
    base = load_obu_config()
    assert base.freshness_s is None and base.freshness_window_s == 1.0  # "auto" at the 2 s cycle
    assert load_obu_config(overrides=["ivc.cycle_s=0.5"]).freshness_window_s == 0.25
    assert load_obu_config(overrides=["ivc.freshness_s=0.3"]).freshness_window_s == 0.3
    for bad in ("0", "-1", "601", '"soon"', "true"):
        with pytest.raises(ConfigError, match="freshness_s"):
            load_obu_config(overrides=[f"ivc.freshness_s={bad}"])


def test_an_explicit_window_reaches_the_verify_service():
    cfg = ObuConfig(cycle_s=2.0, freshness_s=3.0)
    a, b, _ = _cores(cfg)
    assert b.security.verify.freshness_us == 3_000_000
    a.on_sample(10.0, 28.0, 1000.0, 0)
    honest, _ = a.on_cycle(10.0)
    b.on_sample(12.0, 28.0, 1100.0, 1)
    b.on_packet(12.0, honest)  # a window longer than the cycle admits the one-cycle-late replay
    assert b.counters["sec_sender_ok"] == 1


class _DelayAll:
    """A channel that delays every copy by ``d`` cycles (obu.core.channel's deliveries, by hand)."""

    def __init__(self, d: int) -> None:
        self.d = d

    def deliveries(self, receiver: int, sender: int, cycle_ms: int, k: int) -> tuple[int, ...]:
        return (self.d,)


@pytest.mark.parametrize(("freshness_s", "stale"), [(None, 1), (4.0, 0)])
def test_a_broadcast_delayed_by_the_channel_one_cycle_is_stale_with_the_default_window(freshness_s, stale):
    cfg = ObuConfig(cycle_s=2.0, delay_probability=0.5, max_delay_cycles=2, freshness_s=freshness_s)
    a, b, _ = _cores(cfg)
    b._channel._channel = _DelayAll(1)  # type: ignore[union-attr]
    a.on_sample(10.0, 28.0, 1000.0, 0)
    b.on_sample(10.0, 28.0, 1100.0, 1)
    honest, _ = a.on_cycle(10.0)
    b.on_packet(10.0, honest)
    assert b.counters["delayed"] == 1 and b.counters["sec_sender_ok"] == 0
    b.on_sample(12.0, 28.0, 1156.0, 1)
    b.on_sample(12.1, 28.0, 1158.8, 1)  # the first call after the due cycle hands the copy over
    assert b.counters["sec_stale"] == stale and b.counters["sec_sender_ok"] == 1 - stale
