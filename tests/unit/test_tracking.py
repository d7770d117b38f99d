"""Multi-front tracking predictor on constructed message sets (hand values, an independent
batch posterior, and the paper's failure mode of two fronts of one type)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from obu.core import predictor as paper
from obu.core import tracking as tk
from obu.core.config import ObuConfig
from obu.core.model import FrontType, JamFrontMessage

UP, DOWN = FrontType.UPSTREAM, FrontType.DOWNSTREAM
W = ObuConfig().window_s  # 120 s
C0 = -15.0 / 3.6  # the prior front speed on carriageway 0 (upstream = towards smaller x)


def m(origin: int, x: float, t: float, front: FrontType = UP, cw: int = 0, seq: int = 0) -> JamFrontMessage:
    return JamFrontMessage(origin, seq, front, cw, x, t)


def line(x0: float, t0: float, c: float, times, first_origin: int = 1, noise=None, cw: int = 0,
         front: FrontType = UP) -> list[JamFrontMessage]:
    noise = noise or [0.0] * len(times)
    return [m(first_origin + i, x0 + c * (t - t0) + e, t, front, cw)
            for i, (t, e) in enumerate(zip(times, noise, strict=True))]


def test_single_message_uses_the_prior_speed_by_hand():
    # front at 5000 m at t = 100 moving at -15 km/h; at t = 130 it is at 5000 - 125 = 4875 m,
    # 875 m ahead of a vehicle at 4000 m closing at 25 + 4.1667 m/s: meets it after 30 s at 4750 m
    tp = tk.predict_tracked([m(1, 5000.0, 100.0)], UP, 130.0, 4000.0, 25.0, 0, W)
    p = tp.prediction
    assert (p.x_ref_m, p.t_ref_s, p.n, p.keys) == (5000.0, 100.0, 1, ((1, 0),))
    assert p.c_mps == pytest.approx(C0, rel=1e-12)
    assert p.gap_m == pytest.approx(875.0, rel=1e-12)
    assert p.t_hat_s == pytest.approx(30.0, rel=1e-12)
    assert p.x_meet_m == pytest.approx(4750.0, rel=1e-12)
    # sd at the meeting time (t = 160, 60 s after the message): sqrt(P_xx + g^2 P_cc + noise),
    # the speed's uncertainty relaxing: g = tau (1 - exp(-dt / tau)) = 300 (1 - e^-0.2) = 54.38 s
    prm = tk.DEFAULT_PARAMS
    assert (prm.speed_relaxation_s, prm.position_sd_m) == (300.0, 20.0)
    g = 300.0 * (1.0 - math.exp(-0.2))
    var = (prm.position_sd_m ** 2 + g ** 2 * (prm.front_speed_sd_kmh / 3.6) ** 2
           + prm.position_noise_m2_per_s * 60.0 + prm.speed_noise_m2_per_s3 * 60.0 ** 3 / 3.0)
    assert tp.position_sd_m == pytest.approx(math.sqrt(var), rel=1e-12)
    # carriageway 1 drives towards -x: its fronts move towards +x
    p1 = tk.predict([m(1, 1000.0, 100.0, cw=1)], UP, 130.0, 2000.0, 25.0, 1, W)
    assert p1.c_mps == pytest.approx(-C0, rel=1e-12) and p1.gap_m == pytest.approx(875.0, rel=1e-12)
    # a downstream front: constant speed, its own detection sd (30 m): sqrt(30^2 + 60^2 P_cc + noise)
    td = tk.predict_tracked([m(1, 5000.0, 100.0, front=DOWN)], DOWN, 130.0, 4000.0, 25.0, 0, W)
    assert prm.downstream_speed_relaxation_s == math.inf and prm.downstream_position_sd_m == 30.0
    var_d = (30.0 ** 2 + 60.0 ** 2 * (prm.front_speed_sd_kmh / 3.6) ** 2
             + prm.position_noise_m2_per_s * 60.0 + prm.speed_noise_m2_per_s3 * 60.0 ** 3 / 3.0)
    assert td.position_sd_m == pytest.approx(math.sqrt(var_d), rel=1e-12)
    assert td.prediction.t_hat_s == pytest.approx(30.0, rel=1e-12)


def _batch_posterior(msgs, t_ref, prm: tk.TrackerParams):
    """Independent: Bayesian linear regression of x = x_ref + c (t - t_ref), flat prior on x_ref,
    N(c0, sd_c^2) on c, measurement sd r (the Kalman filter without process noise)."""
    h = np.array([[1.0, mm.t_s - t_ref] for mm in msgs])
    y = np.array([mm.x_m for mm in msgs])
    r2 = prm.position_sd_m ** 2
    sd_c = prm.front_speed_sd_kmh / 3.6
    prec = h.T @ h / r2 + np.diag([0.0, 1.0 / sd_c ** 2])
    rhs = h.T @ y / r2 + np.array([0.0, C0 / sd_c ** 2])
    return np.linalg.solve(prec, rhs), np.linalg.inv(prec)


def test_one_front_is_the_batch_posterior_and_close_to_the_regression():
    prm = tk.TrackerParams(position_noise_m2_per_s=0.0, speed_noise_m2_per_s3=0.0,
                           speed_relaxation_s=math.inf)
    times = [0.0, 15.0, 40.0, 52.0, 80.0, 95.0, 110.0]
    noise = [30.0, -45.0, 10.0, 60.0, -20.0, -35.0, 15.0]
    msgs = line(4000.0, 0.0, -12.0 / 3.6, times, noise=noise)
    (f,) = tk.track_fronts(msgs, UP, 0, W, params=prm)
    (x_ref, c), cov = _batch_posterior(msgs, 110.0, prm)
    assert f.t_ref_s == 110.0 and f.n == 7
    assert f.x_m == pytest.approx(x_ref, rel=1e-12) and f.c_mps == pytest.approx(c, rel=1e-10)
    assert (f.p_xx, f.p_xc, f.p_cc) == pytest.approx((cov[0, 0], cov[0, 1], cov[1, 1]), rel=1e-9)
    # and with the default process noise, the predicted line stays within a few metres of the
    # paper's least-squares line over the next two minutes (the prior pulls c a little)
    x_r, t_r, c_r = paper.fit_line(msgs)
    const = tk.TrackerParams(speed_relaxation_s=math.inf)
    g = tk.track_fronts(msgs, UP, 0, W, params=const)[0]
    for t in (110.0, 170.0, 230.0):
        assert g.x_at(t, const) == pytest.approx(x_r + c_r * (t - t_r), abs=25.0)


def test_relaxing_front_is_the_batch_posterior_of_its_path():
    """Independent: with no process noise the speed relaxes deterministically, so every message
    is x_i = x_ref + c_char (t_i - t_ref) + g_i u with u = c(t_ref) - c_char and g_i = tau (1 -
    exp(-(t_i - t_ref) / tau)) (< 0 before t_ref); the prior N(0, sd_c^2) on u at the first
    message becomes N(0, (phi sd_c)^2) at t_ref, phi = exp(-(t_ref - t_0) / tau)."""
    tau = 300.0
    prm = tk.TrackerParams(position_noise_m2_per_s=0.0, speed_noise_m2_per_s3=0.0, speed_relaxation_s=tau)
    times = [0.0, 15.0, 40.0, 52.0, 80.0, 95.0, 110.0]
    noise = [30.0, -45.0, 10.0, 60.0, -20.0, -35.0, 15.0]
    msgs = line(4000.0, 0.0, -10.0 / 3.6, times, noise=noise)
    (f,) = tk.track_fronts(msgs, UP, 0, W, params=prm)
    t_ref, r2, sd_c = 110.0, prm.position_sd_m ** 2, prm.front_speed_sd_kmh / 3.6
    g = np.array([tau * (1.0 - math.exp(-(mm.t_s - t_ref) / tau)) for mm in msgs])
    h = np.column_stack([np.ones(len(msgs)), g])
    y = np.array([mm.x_m - C0 * (mm.t_s - t_ref) for mm in msgs])
    phi0 = math.exp(-(t_ref - times[0]) / tau)
    prec = h.T @ h / r2 + np.diag([0.0, 1.0 / (phi0 * sd_c) ** 2])
    x_ref, u = np.linalg.solve(prec, h.T @ y / r2)
    cov = np.linalg.inv(prec)
    assert f.x_m == pytest.approx(x_ref, rel=1e-12) and f.c_mps == pytest.approx(C0 + u, rel=1e-10)
    assert (f.p_xx, f.p_xc, f.p_cc) == pytest.approx((cov[0, 0], cov[0, 1], cov[1, 1]), rel=1e-9)
    # the path ahead: the speed halfway back to c_char after tau ln 2
    assert f.c_at(t_ref + tau * math.log(2.0), prm) == pytest.approx(C0 + u / 2.0, rel=1e-12)


def _bisect(fn, lo: float, hi: float) -> float:
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fn(lo) * fn(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def test_prediction_line_meets_the_relaxing_path_where_the_vehicle_does():
    # a standing front (c = 0) at 5000 m at t = 100, relaxing to -15 km/h with tau = 600 s:
    # X(t) = 5000 + c0 (dt - 600 (1 - exp(-dt / 600))); a vehicle at 4000 m at t = 100 at 25 m/s
    prm = tk.TrackerParams(speed_relaxation_s=600.0)
    f = tk.TrackedFront((1, 0), 100.0, 5000.0, 0.0, 2500.0, 0.0, 1.0, [(1, 0)], 0)

    def path(dt):
        return 5000.0 + C0 * (dt - 600.0 * (1.0 - math.exp(-dt / 600.0)))

    dt_meet = _bisect(lambda dt: path(dt) - (4000.0 + 25.0 * dt), 0.0, 100.0)
    assert 38.0 < dt_meet < 40.0  # 1000 m at 25 m/s plus a front that has barely started (~0.4 m/s)
    c = tk.line_speed(f, 100.0, 4000.0, 25.0, 0, prm)
    assert c == pytest.approx((path(dt_meet) - 5000.0) / dt_meet, rel=1e-9)
    tp = tk._predict_from([f], UP, 100.0, 4000.0, 25.0, 0, prm)
    assert tp.prediction.t_hat_s == pytest.approx(dt_meet, rel=1e-9)
    assert tp.prediction.x_meet_m == pytest.approx(path(dt_meet), rel=1e-12)
    # a front the vehicle has passed: the line goes through where the front is now (t = 200)
    c_behind = tk.line_speed(f, 200.0, 6000.0, 25.0, 0, prm)
    assert 5000.0 + c_behind * 100.0 == pytest.approx(path(100.0), rel=1e-12)
    # the constant-speed model: the state's own speed
    assert tk.line_speed(f, 100.0, 4000.0, 25.0, 0, tk.TrackerParams(speed_relaxation_s=math.inf)) == 0.0


def _two_fronts():
    """A wave dissolving at about 3 km (messages until t = 150 s) and a new one forming 2 km
    upstream (messages from t = 100 s on), both moving at -15 km/h."""
    old = line(3000.0, 0.0, C0, [0.0, 30.0, 60.0, 90.0, 120.0, 150.0], first_origin=1,
               noise=[10.0, -10.0, 5.0, -5.0, 0.0, 8.0])
    new = line(1000.0, 100.0, C0, [100.0, 130.0, 160.0, 190.0, 220.0], first_origin=20,
               noise=[-8.0, 6.0, 0.0, -4.0, 9.0])
    return old, new


def test_two_fronts_2_km_apart_the_tracker_picks_the_one_ahead():
    old, new = _two_fronts()
    msgs = old + new
    t, x_veh, v = 230.0, -2500.0, 30.0  # approaching from upstream, both fronts ahead
    fronts = tk.track_fronts(msgs, UP, 0, W)
    # history: messages up to history_s (180 s) older than the newest (220 s): not t = 0, 30
    assert tk.DEFAULT_PARAMS.history_s == 180.0
    assert sorted(f.n for f in fronts) == [4, 5]
    tp = tk.predict_tracked(msgs, UP, t, x_veh, v, 0, W)
    assert tp.n_fronts == 2 and tp.front_key == (20, 0) and tp.prediction.n == 5
    # the vehicle meets the new front where -2500 + 30 (t - 230) = 1000 + c0 (t - 100)
    t_meet = (1000.0 - 100.0 * C0 + 2500.0 + 30.0 * 230.0) / (30.0 - C0)
    x_true = 1000.0 + C0 * (t_meet - 100.0)
    assert abs(tp.prediction.front_x_m(t_meet) - x_true) < 30.0
    assert tp.prediction.x_meet_m == pytest.approx(x_true, abs=30.0)
    # the paper's regression over the 120 s window mixes both: a line between them and too steep
    p = paper.predict(msgs, UP, t, x_veh, v, 0, W)
    assert p.n == 7
    assert 1000.0 + C0 * 50.0 < p.front_x_m(150.0) < 3000.0 + C0 * 150.0
    assert abs(p.front_x_m(t_meet) - x_true) > 300.0


def test_stale_front_is_dropped_at_the_window():
    old, new = _two_fronts()
    # the newest message is at 220 s; the old front's last at 150 s: 70 s, still live
    assert len(tk.track_fronts(old + new, UP, 0, W)) == 2
    later = line(1000.0, 100.0, C0, [150.0 + W - 1e-6, 150.0 + W + 1e-6], first_origin=40)
    assert len(tk.track_fronts(old + new + later[:1], UP, 0, W)) == 2  # 150 + W - newest < W
    fronts = tk.track_fronts(old + new + later, UP, 0, W)
    assert [f.key for f in fronts] == [(20, 0)]  # the old front has had no message for > W


def test_outlier_forms_its_own_unconfirmed_front_and_is_not_chosen():
    msgs = line(3000.0, 0.0, C0, [0.0, 20.0, 40.0, 60.0, 80.0], noise=[5.0, -5.0, 0.0, 3.0, -3.0])
    outlier = m(99, 1200.0, 70.0)  # a false detection 1.5 km upstream, nearer to the vehicle
    clean = tk.predict(msgs, UP, 90.0, 0.0, 30.0, 0, W)
    tp = tk.predict_tracked([*msgs, outlier], UP, 90.0, 0.0, 30.0, 0, W)
    assert tp.n_fronts == 2 and tp.prediction.keys == clean.keys
    assert (tp.prediction.x_ref_m, tp.prediction.c_mps) == (clean.x_ref_m, clean.c_mps)
    p = paper.predict([*msgs, outlier], UP, 90.0, 0.0, 30.0, 0, W)
    assert abs(p.front_x_m(90.0) - clean.front_x_m(90.0)) > 200.0  # the regression is pulled
    # alone, the single message is a prediction (like the paper's)
    assert tk.predict([outlier], UP, 90.0, 0.0, 30.0, 0, W).keys == ((99, 0),)


def test_no_front_ahead_gives_the_nearest_behind():
    msgs = line(3000.0, 0.0, C0, [0.0, 20.0, 40.0])
    p = tk.predict(msgs, UP, 50.0, 3500.0, 30.0, 0, W)  # the vehicle has passed the front
    assert p.gap_m < 0 and p.t_hat_s is None and p.d_hat_m is None


def test_selection_own_station_other_carriageway_other_type():
    msgs = [m(1, 3000.0, 0.0, cw=1), m(2, 3000.0, 0.0, front=DOWN), m(9, 3000.0, 0.0), m(4, 2000.0, 0.0),
            m(5, 2000.0, 1.0, front=FrontType.DUMMY)]
    assert tk.predict(msgs, UP, 10.0, 0.0, 30.0, 0, W, own_id=9).keys == ((4, 0),)
    assert tk.predict(msgs, DOWN, 10.0, 0.0, 30.0, 0, W).keys == ((2, 0),)
    assert tk.predict([], UP, 10.0, 0.0, 30.0, 0, W) is None
    assert tk.predict([m(1, math.nan, 0.0)], UP, 10.0, 0.0, 30.0, 0, W) is None  # ignored, no crash


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_result_does_not_depend_on_message_order(seed):
    old, new = _two_fronts()
    msgs = old + new + [m(99, 1200.0, 70.0)]
    ref = tk.predict(msgs, UP, 230.0, -500.0, 30.0, 0, W)
    random.Random(seed).shuffle(msgs)
    assert tk.predict(msgs, UP, 230.0, -500.0, 30.0, 0, W) == ref


def test_front_ids_persist_between_cycles():
    old, new = _two_fronts()
    tr = tk.FrontTracker()
    a = tr.update(old + new, UP, 230.0, -500.0, 30.0, 0, W)
    # later: the first messages of the new front left the history, more arrived; the id stays
    more = line(1000.0, 100.0, C0, [250.0, 280.0, 310.0, 340.0], first_origin=60)
    b = tr.update(new[2:] + more, UP, 345.0, 400.0, 30.0, 0, W)
    assert b.front_key != a.front_key and b.front_id == a.front_id
    # a front sharing no message with the previous cycle's gets a new id
    far = line(-2000.0, 400.0, C0, [400.0, 420.0], first_origin=80)
    c = tr.update(far, UP, 425.0, -4000.0, 30.0, 0, W)
    assert c.front_id not in (a.front_id,)


def test_pooled_speed_is_the_inverse_variance_update_by_hand():
    """pool_speeds: the partner's speed is a measurement of the front's speed (H = [0, 1])."""
    params = tk.TrackerParams(pool_width_m=1500.0, pool_min_support=1)
    f = tk.TrackedFront((1, 0), 100.0, 2000.0, -4.0, 400.0, 20.0, 1.0, [(1, 0)])
    # the downstream partner 600 m ahead (carriageway 0: larger x), speed -5 m/s, variance 0.25,
    # at the same reference time (no propagation)
    g = tk.TrackedFront((2, 0), 100.0, 2600.0, -5.0, 100.0, 0.0, 0.25, [(2, 0)])
    far = tk.TrackedFront((3, 0), 100.0, 4000.0, 0.0, 100.0, 0.0, 0.01, [(3, 0)])  # beyond the width
    behind = tk.TrackedFront((4, 0), 100.0, 1500.0, 0.0, 100.0, 0.0, 0.01, [(4, 0)])  # wrong side
    tk.pool_speeds([f], [far, behind, g], FrontType.UPSTREAM, 0, params)
    s = 1.0 + 0.25
    assert f.c_mps == pytest.approx(-4.0 + (1.0 / s) * (-1.0))  # -4.8
    assert f.x_m == pytest.approx(2000.0 + (20.0 / s) * (-1.0))  # correlated position: -16 m
    assert f.p_cc == pytest.approx(1.0 - 1.0 / s)  # 0.2 = (1 * 0.25) / 1.25
    assert f.p_xx == pytest.approx(400.0 - 20.0 * 20.0 / s)
    assert f.p_xc == pytest.approx(20.0 - 20.0 * 1.0 / s)
    lone = tk.TrackedFront((1, 0), 100.0, 2000.0, -4.0, 400.0, 20.0, 1.0, [(1, 0)])
    tk.pool_speeds([lone], [far, behind], FrontType.UPSTREAM, 0, params)  # no partner: unchanged
    assert (lone.c_mps, lone.x_m, lone.p_cc) == (-4.0, 2000.0, 1.0)


def test_pooling_off_by_default_gives_the_unpooled_fronts():
    up, down = FrontType.UPSTREAM, FrontType.DOWNSTREAM
    msgs = [JamFrontMessage(10 + i, 0, up, 0, 3000.0 - 4.2 * 20 * i, 20.0 * i) for i in range(4)]
    msgs += [JamFrontMessage(30 + i, 0, down, 0, 3500.0 - 6.0 * 20 * i, 20.0 * i) for i in range(4)]
    plain = tk.track_fronts(msgs, FrontType.UPSTREAM, 0, 120.0)
    pooled = tk.track_fronts(msgs, FrontType.UPSTREAM, 0, 120.0, params=tk.TrackerParams(pool_width_m=1000.0))
    assert len(plain) == len(pooled) == 1
    assert pooled[0].c_mps < plain[0].c_mps  # pulled towards the faster downstream front (-6 m/s)
    assert plain[0].c_mps == tk.track_fronts(msgs[:4], FrontType.UPSTREAM, 0, 120.0)[0].c_mps
