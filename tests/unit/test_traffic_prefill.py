"""A road prefilled at the equilibrium of its demand ([traffic] initial = "equilibrium")."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from obu.core.config import ConfigError
from simbridge.scenario import load_scenario
from simbridge.traffic.engine import TrafficEngine
from simbridge.traffic.prefill import equilibrium_fill, equilibrium_speed_of_flow
from simbridge.traffic.road import DriverConfig, RoadConfig, TrafficConfig, driving_s_m

# one kind of driver: v0 = 30 m/s exactly, T = 1 s, s0 = 2 m, delta = 4, 5 m cars
DRIVERS = DriverConfig(v0_mean_mps=30.0, v0_sd_mps=0.0, v0_min_mps=10.0, v0_max_mps=50.0, time_gap_s=1.0,
                       s0_m=2.0, a_mps2=1.0, b_mps2=2.0, delta=4.0, length_m=5.0)
# by hand at v = 20 m/s: s_e = (2 + 20 * 1) / sqrt(1 - (20/30)^4) = 22 / sqrt(65/81) = 198 / sqrt(65)
# = 24.5588 m; front-to-front spacing 5 + 24.5588 = 29.5588 m; density 1 / 29.5588 m = 33.83 veh/km
# per lane; flow = density * v = 20 / 29.5588 = 0.676618 veh/s = 2435.8 veh/h per lane
GAP_20_M = 198.0 / math.sqrt(65.0)
SPACING_20_M = 5.0 + GAP_20_M
Q_20_VEH_H = 3600.0 * 20.0 / SPACING_20_M


def _config(length_m: float = 1000.0, q_veh_h: float = Q_20_VEH_H, alpha: float = 0.5) -> TrafficConfig:
    return TrafficConfig(road=RoadConfig(length_m=length_m, lanes=2, carriageways=2), drivers=DRIVERS,
                         inflow_veh_h_lane=(q_veh_h, q_veh_h), alpha=alpha, initial="equilibrium")


def test_hand_values() -> None:
    assert abs(GAP_20_M - 24.5588) < 1e-4
    assert abs(Q_20_VEH_H - 2435.8) < 0.1
    # the free-flow solution (20 m/s), not the congested one of the same flow (q(14) = 14 / (5 +
    # 16 / sqrt(1 - (14/30)^4)) = 14 / 21.39 = 0.655 < q(20) and q(18) = 18 / (5 + 20 / sqrt(1 -
    # 0.1296)) = 18 / 26.44 = 0.681 > q(20): the congested solution lies between 14 and 18 m/s)
    assert equilibrium_speed_of_flow(Q_20_VEH_H / 3600.0, DRIVERS) == pytest.approx(20.0, abs=1e-6)


def test_fill_spacing_density_flow_and_stagger() -> None:
    cw, lane, x, v, v0, eq = equilibrium_fill(_config(), np.random.default_rng(3))
    assert np.allclose(v, 20.0, atol=1e-6) and np.all(v0 == 30.0)
    s = driving_s_m(cw, x, 1000.0)
    for c in (0, 1):
        for ln in (0, 1):
            sl = np.sort(s[(cw == c) & (lane == ln)])
            first = SPACING_20_M * ln / 2.0  # lane 1 half a spacing downstream of lane 0
            assert sl[0] == pytest.approx(first, abs=1e-6)
            assert np.allclose(np.diff(sl), SPACING_20_M, atol=1e-6)
            # every front in [0, 1000): ceil((1000 - first) / spacing) vehicles: 34 in both lanes
            assert sl.size == 34 and sl[-1] < 1000.0
            density_per_km = sl.size / (sl[-1] - sl[0] + SPACING_20_M) * 1000.0
            assert density_per_km == pytest.approx(33.83, abs=0.01)
            assert density_per_km * 20.0 * 3.6 == pytest.approx(Q_20_VEH_H, rel=1e-4)  # flow = k v
    assert 0 < eq.sum() < eq.size  # alpha = 0.5


def test_fill_deterministic_from_seed_and_vid_order() -> None:
    cfg = TrafficConfig(road=RoadConfig(length_m=3000.0), alpha=0.3, initial="equilibrium")
    a = equilibrium_fill(cfg, np.random.default_rng(7))
    b = equilibrium_fill(cfg, np.random.default_rng(7))
    c = equilibrium_fill(cfg, np.random.default_rng(8))
    assert all(np.array_equal(p, q) for p, q in zip(a, b, strict=True))
    assert not np.array_equal(a[4], c[4])  # other desired speeds
    cw, x = a[0], a[2]
    assert np.all(np.diff(cw) >= 0)  # carriageway 0 first, then downstream first on each
    assert np.all(np.diff(x[cw == 0]) <= 0) and np.all(np.diff(x[cw == 1]) >= 0)


def test_above_capacity_is_refused() -> None:
    # an independent maximum of q(v) = v / (s_e(v) + l) on a fine grid of the hand formula
    v = np.linspace(0.0, 29.999, 300_000)
    q_max_h = 3600.0 * np.max(v / ((2.0 + v) / np.sqrt(1.0 - (v / 30.0) ** 4) + 5.0))
    assert equilibrium_speed_of_flow(0.999 * q_max_h / 3600.0, DRIVERS) > 0.0
    with pytest.raises(ValueError, match="above the IDM capacity"):
        equilibrium_speed_of_flow(1.001 * q_max_h / 3600.0, DRIVERS)


def test_scenario_setting_is_validated() -> None:
    sc = load_scenario("paper", ["traffic.initial='equilibrium'"])
    assert sc.traffic.initial == "equilibrium"
    assert load_scenario("paper").traffic.initial == "empty"
    with pytest.raises(ConfigError, match="initial"):
        load_scenario("paper", ["traffic.initial='full'"])
    with pytest.raises(ConfigError, match="initial"):
        load_scenario("paper", ["traffic.initial=1"])
    with pytest.raises(ConfigError, match="capacity"):  # the paper's drivers: about 1836 veh/h/lane
        load_scenario("paper", ["traffic.initial='equilibrium'", "traffic.inflow_veh_h_lane=2000"])
    load_scenario("paper", ["traffic.inflow_veh_h_lane=2000"])  # an empty road may be over-demanded


def test_prefilled_vehicles_enter_in_the_first_step() -> None:
    sc = load_scenario("paper", ["traffic.initial='equilibrium'"])
    eng = TrafficEngine.from_scenario(sc)
    n0 = eng.n_vehicles
    assert n0 == 450  # 1800 veh/h/lane at 80.0 km/h: 22.5 veh/km/lane, 4 lanes of 5 km
    res = eng.step()
    assert np.array_equal(res.entered[:n0], np.arange(n0))
    assert eng.step().entered.size < 5  # later steps: the inflow only


def _crossings(snaps: list, x_det_m: float, cw: int) -> np.ndarray:
    """Times at which a vehicle of carriageway ``cw`` passes ``x_det_m`` (driving direction)."""
    times = []
    for prev, cur in itertools.pairwise(snaps):
        xp = dict(zip(prev.vid.tolist(), prev.x_m.tolist(), strict=True))
        m = cur.carriageway == cw
        for vid, x in zip(cur.vid[m].tolist(), cur.x_m[m].tolist(), strict=True):
            if vid in xp:
                a, b = (xp[vid], x) if cw == 0 else (-xp[vid], -x)
                d = x_det_m if cw == 0 else -x_det_m
                if a < d <= b:
                    times.append(cur.t_s)
    return np.array(times)


@pytest.mark.parametrize("initial", ["equilibrium", "empty"])
def test_prefilled_flow_is_stable_from_the_start(initial: str) -> None:
    sc = load_scenario("paper", [f"traffic.initial='{initial}'", "blockage.enabled=false"])
    eng = TrafficEngine.from_scenario(sc)
    snaps = [eng.snapshot()]
    for _ in range(round(120.0 / eng.dt_s)):
        eng.step()
        snaps.append(eng.snapshot())
    rates = []  # veh/h/lane in 30 s windows at a detector near each end of both carriageways
    for cw, x_det in ((0, 500.0), (0, 4500.0), (1, 4500.0), (1, 500.0)):
        t = _crossings(snaps, x_det, cw)
        rates += [np.sum((t > w) & (t <= w + 30.0)) / 30.0 * 3600.0 / 2 for w in (0.0, 30.0, 60.0, 90.0)]
    ok = np.abs(np.array(rates) - 1800.0) <= 0.1 * 1800.0
    assert ok.all() if initial == "equilibrium" else not ok.all()  # the empty road needs ~4 min


def test_prefilled_obus_start_in_the_first_step(tmp_path: Path) -> None:
    from simbridge.inprocess import run_inprocess

    sc = load_scenario("paper", ["traffic.initial='equilibrium'", "road.length_m=1500",
                                 "traffic.duration_s=2.0", "equipment.alpha=0.1", "blockage.enabled=false"])
    snap = TrafficEngine.from_scenario(sc).snapshot()
    s = driving_s_m(snap.carriageway, snap.x_m, 1500.0)
    staying = snap.equipped & (s < 1500.0 - 100.0)  # (at 80 km/h: on the road until t = 2 s)
    equipped = snap.vid[staying].tolist()
    assert len(equipped) >= 5
    result = run_inprocess(sc, tmp_path, progress=False)
    assert result.counters["obus_started"] >= len(equipped)
    for vid in equipped:  # each one's OBU ran from the start: it broadcasts in the first cycle, t = 2 s
        lines = (tmp_path / "events" / f"obu-{vid}.jsonl").read_text().splitlines()
        assert ("sent", 2.0) in [(e["kind"], e["t_s"]) for e in map(json.loads, lines)]


def _jams_config(length_m: float = 2000.0) -> TrafficConfig:
    return TrafficConfig(road=RoadConfig(length_m=length_m, lanes=2, carriageways=2), drivers=DRIVERS,
                         inflow_veh_h_lane=(Q_20_VEH_H, Q_20_VEH_H), alpha=1.0, initial="jams",
                         jam_every_m=1000.0, jam_length_m=72.0)


def test_jams_fill_by_hand() -> None:
    # heads at (k + 1/2) * 1000 m: 500 and 1500 m; jam spacing s0 + l = 7 m, floor(72 / 7) = 10 per lane;
    # clear stretch 20 * 1 + 20^2 / (2 * 2) + 2 = 122 m: equilibrium fronts (k * 29.5588 m in lane 0)
    # in [500 - 72 - 5 - 122, 505) = [301, 505) are out: k = 11..17 (325.1 .. 502.5 m), 7 of them; in
    # [1301, 1505): k = 45..50, 6 of them; 68 fronts in [0, 2000) before: 68 - 13 + 20 = 75 in lane 0
    cw, lane, x, v, _v0, eq = equilibrium_fill(_jams_config(), np.random.default_rng(3))
    s = driving_s_m(cw, x, 2000.0)
    for c in (0, 1):
        for ln in (0, 1):
            m = (cw == c) & (lane == ln)
            sl, vl = s[m], v[m]
            jam = np.sort(sl[vl == 0.0])
            want = np.sort(np.concatenate([h - 7.0 * (np.arange(10) + 1.0 - ln / 2.0)
                                           for h in (500.0, 1500.0)]))
            assert np.allclose(jam, want)  # lane 0: 430, 437, ..., 493 m; lane 1: 433.5 .. 496.5 m
            free = np.sort(sl[vl > 0.0])
            assert np.allclose(vl[vl > 0.0], 20.0, atol=1e-6)
            first = SPACING_20_M * ln / 2.0
            k = np.round((free - first) / SPACING_20_M)
            assert np.allclose(free, first + k * SPACING_20_M, atol=1e-6)  # on the equilibrium grid
            assert not np.any(((free >= 301.0) & (free < 505.0)) | ((free >= 1301.0) & (free < 1505.0)))
            if ln == 0:
                assert sl.size == 75
            both = np.sort(sl)
            assert np.all(np.diff(both) >= 7.0 / 2.0 - 1e-9)  # no overlap: at least half a jam spacing
            # the first vehicle upstream of the jam at 500 m: its front 122 m or more behind the rear
            # of the jam's last one (lane 0: 295.59 m, the rear at 430 - 5 = 425 m: 129.4 m)
            behind = free[free < 430.0].max()
            assert (jam[0] - 5.0) - behind >= 122.0
    assert eq.all()


def test_jams_scenario_keys() -> None:
    sc = load_scenario("paper", ["traffic.initial='jams'", "blockage.enabled=false", "road.length_m=3000",
                                 "traffic.jam_every_m=1500", "traffic.jam_length_m=100"])
    t = sc.traffic
    assert (t.initial, t.jam_every_m, t.jam_length_m) == ("jams", 1500.0, 100.0)
    snap = TrafficEngine.from_scenario(sc).snapshot()  # two jams per carriageway: 750 and 2250 m
    stopped = snap.v_mps == 0.0
    assert stopped.sum() == 2 * 2 * 2 * math.floor(100.0 / 7.0)  # carriageways x jams x lanes x 14
    with pytest.raises(ConfigError):
        load_scenario("paper", ["traffic.initial='jams'", "traffic.jam_every_m=100",
                                "traffic.jam_length_m=150"])
    with pytest.raises(ConfigError):
        load_scenario("paper", ["traffic.initial='jams'", "traffic.jam_length_m=0"])
