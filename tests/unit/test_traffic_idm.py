"""IDM and ballistic update: hand-computed values and closed-form equilibria."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from simbridge.traffic.engine import TrafficEngine, ballistic_update
from simbridge.traffic.idm import (
    equilibrium_gap_m,
    equilibrium_speed_mps,
    idm_accel,
    idm_accel_free,
    idm_free_term,
)
from simbridge.traffic.road import DriverConfig, MobilConfig, RoadConfig, TrafficConfig


def test_idm_accel_hand_computed() -> None:
    # s* = 2 + 20*1.5 = 32; 1 - (20/30)^4 = 0.8024691; (32/20)^2 = 2.56
    a = idm_accel(20.0, 20.0, 0.0, 30.0, 1.5, 2.0, 1.0, 2.0, 4.0)
    assert float(a) == pytest.approx(0.8024691358 - 2.56, abs=1e-9)
    # closing in at dv = 5: s* = 2 + 30 + 20*5/(2*sqrt(2)) = 32 + 35.3553391 = 67.3553391
    a = idm_accel(20.0, 20.0, 5.0, 30.0, 1.5, 2.0, 1.0, 2.0, 4.0)
    assert float(a) == pytest.approx(0.8024691358 - (67.3553391 / 20.0) ** 2, abs=1e-6)
    # free road: only the free term
    assert float(idm_accel(np.inf, 15.0, 0.0, 30.0, 1.5, 2.0, 1.0, 2.0)) == pytest.approx(1.0 - 1.0 / 16.0)


_gap = st.one_of(st.floats(-10.0, 500.0), st.just(np.inf))


@given(st.lists(st.tuples(_gap, st.floats(0.0, 50.0), st.floats(-30.0, 30.0), st.floats(15.0, 50.0)),
                min_size=1, max_size=30), st.sampled_from([4.0, 3.0]))
def test_array_fast_paths_equal_the_scalar_formula_bit_for_bit(rows, delta: float) -> None:
    # the engine's in-place paths (arrays, precomputed free term) must not change a single bit
    s, v, dv, v0 = (np.array(col, dtype=float) for col in zip(*rows, strict=True))
    p = (1.5, 2.0, 1.0, 2.0)
    scalar = np.array([float(idm_accel(float(a), float(b), float(c), float(e), *p, delta))
                       for a, b, c, e in rows])
    assert np.array_equal(idm_accel(s, v, dv, v0, *p, delta), scalar)
    free = idm_free_term(v, v0, delta)
    assert np.array_equal(idm_accel_free(s, v, dv, free, *p), scalar)
    assert np.array_equal(free, idm_free_term(v, v0, delta))  # not overwritten without inplace
    assert np.array_equal(idm_accel_free(s, v, dv, free.copy(), *p, inplace=True), scalar)


@given(st.floats(0.5, 45.0), st.floats(0.3, 3.0), st.floats(0.5, 5.0))
def test_equilibrium_gap_gives_zero_acceleration(v0: float, time_gap_s: float, s0: float) -> None:
    v = np.linspace(0.0, 0.98 * v0, 20)
    s_e = equilibrium_gap_m(v, v0, time_gap_s, s0)
    acc = idm_accel(s_e, v, 0.0, v0, time_gap_s, s0, 1.0, 2.0)
    assert np.max(np.abs(acc)) < 1e-9
    np.testing.assert_allclose(equilibrium_speed_mps(s_e, v0, time_gap_s, s0), v, atol=1e-6 * v0 + 1e-9)


def test_ballistic_update_stops_without_negative_speed() -> None:
    s, v = ballistic_update(np.array([0.0, 0.0]), np.array([10.0, 1.0]), np.array([1.0, -4.0]), 0.5)
    assert s[0] == pytest.approx(5.0 + 0.125)
    assert v[0] == pytest.approx(10.5)
    # 1 m/s at -4 m/s^2 stops after 0.25 s, having travelled 1/(2*4) = 0.125 m
    assert s[1] == pytest.approx(0.125)
    assert v[1] == 0.0


def test_homogeneous_platoon_relaxes_to_the_closed_form_equilibrium() -> None:
    """One lane, identical drivers, 1200 veh/h: far downstream gap and speed obey s = s_e(v), q = v/(s+l)."""
    d = DriverConfig(v0_sd_mps=0.0)
    q_veh_s = 1200.0 / 3600.0
    cfg = TrafficConfig(road=RoadConfig(length_m=6000.0, lanes=1, carriageways=1), drivers=d,
                        mobil=MobilConfig(enabled=False), blockage=None, dt_s=0.25, duration_s=600.0,
                        inflow_veh_h_lane=(1200.0,), alpha=0.0)
    eng = TrafficEngine(cfg, seed=3)
    for _ in range(round(600.0 / 0.25)):
        eng.step()
    snap = eng.snapshot()
    order = np.argsort(snap.x_m)
    x, v = snap.x_m[order], snap.v_mps[order]
    gaps = np.diff(x) - d.length_m
    mid = (x[:-1] > 2500.0) & (x[:-1] < 4500.0)
    assert mid.sum() > 10
    v_mean, gap_mean = float(v[:-1][mid].mean()), float(gaps[mid].mean())
    # closed form: the equilibrium speed v* with v*/(s_e(v*) + l) = q, by bisection
    lo, hi = 0.0, d.v0_mean_mps * 0.999
    for _ in range(100):
        mid_v = 0.5 * (lo + hi)
        flow = mid_v / (float(equilibrium_gap_m(mid_v, d.v0_mean_mps, d.time_gap_s, d.s0_m)) + d.length_m)
        lo, hi = (mid_v, hi) if flow > q_veh_s else (lo, mid_v)
    v_star = 0.5 * (lo + hi)
    assert v_mean == pytest.approx(v_star, rel=0.01)
    assert gap_mean == pytest.approx(float(equilibrium_gap_m(v_star, d.v0_mean_mps, d.time_gap_s, d.s0_m)),
                                     rel=0.03)
    assert float(np.std(v[:-1][mid])) < 0.05 * v_star
    assert math.isfinite(gap_mean)
