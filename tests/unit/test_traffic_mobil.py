"""MOBIL decisions on a snapshot: hand-made situations and a safety property."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from simbridge.traffic.idm import idm_accel
from simbridge.traffic.mobil import mobil_targets
from simbridge.traffic.road import DriverConfig, MobilConfig

D = DriverConfig()
M = MobilConfig()
STRIDE = 1e5


def _decide(lanes: list[int], s: list[float], v: list[float], v0: list[float], mobil: MobilConfig = M
            ) -> np.ndarray:
    """New lane per vehicle (input order) for one carriageway with two lanes."""
    lane = np.array(lanes, dtype=np.int64)
    s_a, v_a, v0_a = np.array(s, float), np.array(v, float), np.array(v0, float)
    key = lane * STRIDE + s_a
    o = np.argsort(key)
    key, lane_s, s_s, v_s, v0_s = key[o], lane[o], s_a[o], v_a[o], v0_a[o]
    n = o.size
    same = np.zeros(n, bool)
    same[:-1] = lane_s[1:] == lane_s[:-1]
    lead = np.where(same, np.arange(1, n + 1), -1)
    follow = np.full(n, -1)
    follow[1:] = np.where(same[:-1], np.arange(n - 1), -1)
    ld = np.maximum(lead, 0)
    gap = np.where(lead >= 0, s_s[ld] - D.length_m - s_s, np.inf)
    acc = idm_accel(gap, v_s, np.where(lead >= 0, v_s - v_s[ld], 0.0), v0_s, D.time_gap_s, D.s0_m, D.a_mps2,
                    D.b_mps2, D.delta)
    tgt = mobil_targets(key, lane_s, lane_s, s_s, v_s, v0_s, acc, np.ones(n, bool), lead, follow, 2, STRIDE,
                        D, mobil)
    out = np.empty(n, dtype=np.int64)
    out[o] = tgt
    return out


def test_overtakes_a_slow_leader_when_the_left_lane_is_free() -> None:
    # C (30 m/s) closes in on a 20 m/s leader 25 m ahead; the left lane is empty
    new = _decide([0, 0], [100.0, 70.0], [20.0, 30.0], [20.0, 33.0])
    assert list(new) == [0, 1]


def test_no_change_that_forces_the_new_follower_to_brake_harder_than_b_safe() -> None:
    # same, but a 35 m/s car 5 m behind C's position in the left lane: it would need to brake hard
    s_f = 60.0
    new = _decide([0, 0, 1], [100.0, 70.0, s_f], [20.0, 30.0, 35.0], [20.0, 33.0, 40.0])
    a_f = float(idm_accel(70.0 - D.length_m - s_f, 35.0, 5.0, 40.0, D.time_gap_s, D.s0_m, D.a_mps2, D.b_mps2))
    assert a_f < -M.b_safe_mps2  # the premise: the change would be unsafe
    assert new[1] == 0
    # with the same car far behind, the change is made
    new = _decide([0, 0, 1], [100.0, 70.0, -300.0], [20.0, 30.0, 35.0], [20.0, 33.0, 40.0])
    assert new[1] == 1


def test_keep_right_alone_on_the_left_lane_goes_right_but_not_left() -> None:
    new = _decide([1], [100.0], [30.0], [33.0])
    assert new[0] == 0
    new = _decide([0], [100.0], [30.0], [33.0])
    assert new[0] == 0
    # without the bias and without any advantage, nobody moves
    no_bias = MobilConfig(bias_right_mps2=0.0)
    assert _decide([1], [100.0], [30.0], [33.0], no_bias)[0] == 1


def test_no_change_into_an_overlapping_gap() -> None:
    # a vehicle right beside C in the target lane (gap < 0) blocks the change
    new = _decide([0, 0, 1], [100.0, 70.0, 72.0], [20.0, 30.0, 30.0], [20.0, 33.0, 33.0])
    assert new[1] == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 1), st.floats(0.0, 2000.0), st.floats(0.0, 40.0),
                          st.floats(15.0, 45.0)), min_size=1, max_size=25))
def test_every_change_respects_b_safe_and_positive_gaps(vehicles) -> None:
    lanes = [t[0] for t in vehicles]
    s = [round(t[1] / 8.0) * 8.0 + 0.37 * i for i, t in enumerate(vehicles)]  # distinct positions
    # drop overlaps in the same lane, as a real state has none
    keep: list[int] = []
    for i in np.argsort(s):
        if all(lanes[j] != lanes[i] or abs(s[j] - s[i]) > D.length_m for j in keep):
            keep.append(int(i))
    lanes = [lanes[i] for i in keep]
    s = [s[i] for i in keep]
    v = [vehicles[i][2] for i in keep]
    v0 = [vehicles[i][3] for i in keep]
    new = _decide(lanes, s, v, v0)
    for c in np.flatnonzero(new != np.array(lanes)):
        tl = new[c]
        others = [j for j in range(len(s)) if j != c and lanes[j] == tl]
        behind = [j for j in others if s[j] < s[c]]
        ahead = [j for j in others if s[j] >= s[c]]
        if ahead:
            j = min(ahead, key=lambda k: s[k])
            assert s[j] - D.length_m - s[c] > 0.0
        if behind:
            f = max(behind, key=lambda k: s[k])
            gap = s[c] - D.length_m - s[f]
            assert gap > 0.0
            a_f = float(idm_accel(gap, v[f], v[f] - v[c], v0[f], D.time_gap_s, D.s0_m, D.a_mps2, D.b_mps2))
            assert a_f >= -M.b_safe_mps2
