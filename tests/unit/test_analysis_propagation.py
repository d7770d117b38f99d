"""Analytic propagation law, KS distance and the tau rule against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simbridge.analysis import propagation as pr

LAW = {"r_u_m": 1000.0, "range_m": 250.0, "v_tr_mps": 25.0, "lambda_tr_per_m": 0.001}


def test_analytic_cdf_hand_values():
    # t_min = (1000 - 500)/25 = 20 s; at t = 60 s the exponent is 0.001 * (500 + 1500 - 1000) = 1
    f = pr.analytic_cdf(np.array([0.0, 10.0, 20.0, 60.0]), **LAW)
    assert f[0] == 0.0 and f[1] == 0.0 and f[2] == 0.0
    assert f[3] == pytest.approx(1.0 - math.exp(-1.0), rel=1e-12)
    assert pr.analytic_cdf(20.0 + 1e-6, **LAW) > 0.0


def test_quantile_and_mean_hand_values():
    # eq. 9: (r_u - 2R)/v + ln(20)/(lambda v) = 20 + 2995.732/25
    assert pr.analytic_quantile(0.95, **LAW) == pytest.approx(20.0 + math.log(20.0) / 0.025, rel=1e-12)
    assert pr.analytic_quantile(0.95, **LAW) == pytest.approx(139.829, abs=1e-3)
    assert pr.analytic_mean_s(**LAW) == pytest.approx(60.0)
    assert pr.tau95_s(r_u_m=1000, range_m=250, rho_per_m=0.03, v_tr_mps=25.0, alpha=0.05) == \
        pytest.approx(20.0 + math.log(20.0) / (0.0015 * 25.0))
    # the quantile inverts the CDF
    q = pr.analytic_quantile(0.7, **LAW)
    assert float(pr.analytic_cdf(q, **LAW)) == pytest.approx(0.7, abs=1e-12)


def test_quantile_when_range_covers_the_user_distance():
    # r_u < 2R: available at once with probability 1 - exp(-lambda (2R - r_u))
    law = dict(LAW, r_u_m=300.0)
    assert float(pr.analytic_cdf(0.0, **law)) == pytest.approx(1 - math.exp(-0.2), rel=1e-12)
    assert float(pr.analytic_cdf(-1.0, **law)) == 0.0
    assert pr.analytic_quantile(0.1, **law) == 0.0


def _uniform(t):
    return np.clip(np.asarray(t, dtype=float), 0.0, 1.0)


def test_ks_hand_values():
    # n=3: D+ = max(1/3-0.1, 2/3-0.4, 1-0.8) = 0.2667; D- = max(0.1, 0.0667, 0.1333)
    assert pr.ks_distance([0.8, 0.1, 0.4], _uniform) == pytest.approx(2 / 3 - 0.4, abs=1e-12)
    # one censored sample of two: below the horizon F_n <= 1/2
    assert pr.ks_distance([0.1, math.inf], _uniform, horizon_s=0.5) == pytest.approx(0.4)
    assert pr.ks_distance([0.1, math.inf], _uniform, horizon_s=1.0) == pytest.approx(0.5)
    assert pr.ks_distance([0.1, math.inf], _uniform) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        pr.ks_distance([], _uniform)
    with pytest.raises(ValueError):
        pr.ks_distance([0.1, math.nan], _uniform)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=50))
def test_ks_matches_scipy(xs):
    from scipy import stats

    assert pr.ks_distance(xs, _uniform) == pytest.approx(stats.kstest(xs, "uniform").statistic, abs=1e-12)


def test_ks_small_for_samples_of_the_law():
    rng = np.random.default_rng(1)
    # inverse transform: tau = t_min + Exp(lambda v)
    taus = 20.0 + rng.exponential(1.0 / 0.025, size=2000)
    assert pr.ks_distance(taus, lambda t: pr.analytic_cdf(t, **LAW)) < 0.04
    assert pr.empirical_quantile(taus, 0.95) == pytest.approx(pr.analytic_quantile(0.95, **LAW), rel=0.1)


def test_empirical_quantile():
    assert pr.empirical_quantile([3.0, 1.0, 2.0, 4.0], 0.5) == 2.0
    assert pr.empirical_quantile([1.0, 2.0, math.inf], 0.95) == math.inf


def test_first_time_within_interpolates_entry():
    tr = pr.Track(np.array([0.0, 10.0, 20.0]), np.array([0.0, 100.0, 200.0]), 0)
    assert pr.first_time_within(tr, 0.0, 150.0, 20.0) == pytest.approx(13.0)
    assert pr.first_time_within(tr, 15.0, 150.0, 20.0) == pytest.approx(15.0)
    assert pr.first_time_within(tr, 0.0, 150.0, 20.0, t_until_s=12.0) == math.inf
    back = pr.Track(np.array([0.0, 10.0]), np.array([200.0, 100.0]), 1)
    assert pr.first_time_within(back, 0.0, 120.0, 30.0) == pytest.approx(5.0)
    assert pr.first_time_within(back, 11.0, 120.0, 30.0) == math.inf


def test_first_availability_rule():
    # origin on carriageway 0 at x=5000, t=0 -> target 4000; R = 250 -> zone [3750, 4250]
    gen = pr.Generation((7, 0), 0, 5000.0, 0.0)
    t = np.arange(0.0, 101.0, 1.0)
    tracks = {
        1: pr.Track(t, 5200.0 - 25.0 * t, 1),  # stored at t=2, enters the zone at 950/25 = 38 s
        2: pr.Track(t, np.full_like(t, 4100.0), 0),  # already in the zone, stored at t=50
        3: pr.Track(t, 5000.0 + 30.0 * t, 0),  # the origin: drives away from the target
    }
    holds = [(3, 0.0), (1, 2.0), (2, 50.0)]
    assert pr.first_availability(gen, holds, tracks, r_u_m=1000, range_m=250) == pytest.approx(38.0)
    assert pr.first_availability(gen, [(3, 0.0), (2, 50.0)], tracks, r_u_m=1000, range_m=250) == 50.0
    assert pr.first_availability(gen, [(3, 0.0)], tracks, r_u_m=1000, range_m=250) == math.inf
    # a horizon of 30 s censors the 38 s case
    assert pr.first_availability(gen, holds[:2], tracks, r_u_m=1000, range_m=250, horizon_s=30) == math.inf
    # carriageway 1 origin: the target is at larger x
    gen1 = pr.Generation((8, 0), 1, 5000.0, 10.0)
    tr = {4: pr.Track(t, 5000.0 + 20.0 * t, 0)}  # zone [5750, 6250] entered at t = 37.5
    assert pr.first_availability(gen1, [(4, 12.0)], tr, r_u_m=1000, range_m=250) == pytest.approx(27.5)


def test_censor_keeps_only_observable_messages():
    gens = [pr.Generation((i, 0), 0, 5000.0, t) for i, t in enumerate([50.0, 200.0, 800.0, 950.0])]
    gens.append(pr.Generation((9, 0), 0, 500.0, 300.0))  # target at -500 m: off the road
    kept, dropped = pr.censor(gens, t_start_s=0.0, t_end_s=1000.0, warmup_s=100.0, horizon_s=200.0,
                              road_length_m=10_000.0, r_u_m=1000.0)
    assert [g.t_s for g in kept] == [200.0, 800.0]
    assert dropped == {"warmup": 1, "late": 1, "target_off_road": 1}


def test_measure_traffic_density_and_speed():
    # two snapshots, carriageway 1 has 2 then 4 vehicles in a 1000 m window -> rho = 3/1000
    t = np.array([0, 0, 0, 1, 1, 1, 1, 1], dtype=float)
    cw = np.array([1, 1, 0, 1, 1, 1, 1, 0])
    x = np.array([100, 900, 500, 100, 200, 300, 400, 500], dtype=float)
    v = np.array([20, 30, 99, 20, 20, 20, 30, 99], dtype=float)
    eq = np.array([1, 0, 1, 0, 0, 0, 0, 1], dtype=bool)
    m = pr.measure_traffic(t, cw, x, v, eq, on_carriageway=1, x_lo_m=0, x_hi_m=1000, t_lo_s=0, t_hi_s=1)
    assert m.rho_tr_per_m == pytest.approx(3 / 1000)
    assert m.v_tr_mps == pytest.approx(140 / 6)
    assert m.equipped_density_per_m == pytest.approx(0.5 / 1000)
    with pytest.raises(ValueError):
        pr.measure_traffic(t, cw, x, v, eq, on_carriageway=1, x_lo_m=2000, x_hi_m=3000, t_lo_s=0, t_hi_s=1)


def test_mixture_quantile_of_identical_components_is_the_component_quantile():
    comp = [(0.5, LAW), (0.5, LAW)]
    assert pr.mixture_quantile(comp, 0.95) == pytest.approx(pr.analytic_quantile(0.95, **LAW), abs=1e-6)


def test_position_clamped_extrapolates_a_little_beyond_the_records():
    tr = pr.Track(np.array([0.0, 1.0, 2.0]), np.array([0.0, 30.0, 60.0]), 0)
    assert pr.position_clamped(tr, 1.5) == pytest.approx(45.0)
    assert pr.position_clamped(tr, 2.5) == pytest.approx(75.0)  # the vehicle drove on after its last record
    assert pr.position_clamped(tr, 100.0) == pytest.approx(60.0 + 30.0 * 5.0)  # at most 5 s
    assert pr.position_clamped(tr, -1.0) == pytest.approx(-30.0)
    assert math.isnan(pr.position_clamped(None, 1.0))
    assert math.isnan(pr.position_at(tr, 2.5))  # the strict variant does not extrapolate


def test_sensitivity_curves_hand_values():
    from simbridge.analysis.figures import sensitivity_curves

    c = sensitivity_curves(np.array([0.05]))
    # defaults: (1000 - 500)/25 + ln 20 / (0.05 * 0.03 * 25) = 20 + 79.89 s
    assert c["defaults"][0] == pytest.approx(20.0 + math.log(20.0) / (0.05 * 0.03 * 25.0))
    assert c["R = 500 m"][0] == pytest.approx(0.0 + math.log(20.0) / (0.05 * 0.03 * 25.0))
    assert c["rho = 0.015 /m"][0] == pytest.approx(20.0 + math.log(20.0) / (0.05 * 0.015 * 25.0))
    v = 60.0 / 3.6
    assert c["v_tr = 60 km/h"][0] == pytest.approx(500.0 / v + math.log(20.0) / (0.05 * 0.03 * v))
