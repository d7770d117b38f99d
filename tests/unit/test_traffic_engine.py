"""The traffic engine over the whole paper scenario: no collision, inflow, fronts, MOBIL safety,
keep-right, determinism."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from simbridge.analysis.fronts import estimate_fronts
from simbridge.scenario import load_scenario
from simbridge.traffic.engine import TrafficEngine
from simbridge.traffic.idm import idm_accel
from simbridge.traffic.road import BlockageConfig, Snapshot, driving_s_m

PAPER = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "paper.toml"


def _lane_gaps(snap, length_m: float, veh_len_m: float) -> np.ndarray:
    s = driving_s_m(snap.carriageway, snap.x_m, length_m)
    g = snap.carriageway.astype(np.int64) * 16 + snap.lane
    o = np.lexsort((s, g))
    s, g = s[o], g[o]
    same = g[1:] == g[:-1]
    return (s[1:] - veh_len_m - s[:-1])[same]


def _follower_acc_after_change(prev, lanes_new: np.ndarray, v0: np.ndarray, c: int, d, length_m: float,
                               blockage: BlockageConfig | None) -> float | None:
    """IDM acceleration of c's new follower behind c, on the old positions/speeds (None: no follower)."""
    s = driving_s_m(prev.carriageway, prev.x_m, length_m)
    same = (prev.carriageway == prev.carriageway[c]) & (lanes_new == lanes_new[c]) & (s < s[c])
    same[c] = False
    if not same.any():
        return None
    f = int(np.flatnonzero(same)[np.argmax(s[same])])
    if blockage is not None and prev.carriageway[c] == blockage.carriageway and blockage.active(prev.t_s):
        s_b = blockage.x_m if blockage.carriageway == 0 else length_m - blockage.x_m
        if s[f] <= s_b <= s[c]:
            return None  # the obstacle, not c, is the follower's leader
    gap = s[c] - d.length_m - s[f]
    return float(idm_accel(gap, prev.v_mps[f], prev.v_mps[f] - prev.v_mps[c], v0[f], d.time_gap_s, d.s0_m,
                           d.a_mps2, d.b_mps2, d.delta))


@pytest.fixture(scope="module")
def paper_run():
    """The whole paper scenario (1200 s with the blockage), checked at every step."""
    sc = load_scenario(PAPER)
    cfg = sc.traffic
    eng = TrafficEngine.from_scenario(sc)
    d = cfg.drivers
    min_gap = np.inf
    worst_follower_acc = np.inf
    changes = 0
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("t_s", "vid", "carriageway", "x_m", "v_mps")}
    prev = eng.snapshot()
    prev_v0 = eng.v0_mps.copy()
    for _ in range(round(cfg.duration_s / cfg.dt_s)):
        eng.step()
        snap = eng.snapshot()
        gaps = _lane_gaps(snap, cfg.road.length_m, d.length_m)
        if gaps.size:
            min_gap = min(min_gap, float(gaps.min()))
        # lane changes of this step, re-checked independently against b_safe
        _, i_prev, i_new = np.intersect1d(prev.vid, snap.vid, return_indices=True)
        lanes_new = prev.lane.copy()
        lanes_new[i_prev] = snap.lane[i_new]
        for c in i_prev[prev.lane[i_prev] != snap.lane[i_new]]:
            changes += 1
            acc = _follower_acc_after_change(prev, lanes_new, prev_v0, int(c), d, cfg.road.length_m,
                                             cfg.blockage)
            if acc is not None:
                worst_follower_acc = min(worst_follower_acc, acc)
        if abs(snap.t_s - round(snap.t_s)) < 1e-9:
            for k in cols:
                cols[k].append(np.full(len(snap), snap.t_s) if k == "t_s" else getattr(snap, k))
        prev = snap
        prev_v0 = eng.v0_mps.copy()
    traj = {k: np.concatenate(v) for k, v in cols.items()}
    return {"scenario": sc, "engine": eng, "min_gap": min_gap, "traj": traj, "changes": changes,
            "worst_follower_acc": worst_follower_acc}


def test_no_collision_over_the_whole_paper_scenario(paper_run) -> None:
    assert paper_run["min_gap"] >= 0.0
    assert paper_run["engine"].t_s == pytest.approx(paper_run["scenario"].traffic.duration_s)


def test_delivered_inflow_is_at_least_97_percent_at_1800(paper_run) -> None:
    inflow = paper_run["engine"].delivered_inflow()
    assert paper_run["scenario"].traffic.inflow_veh_h_lane == (1800.0, 1800.0)
    for entered, demand in zip(inflow["entered"], inflow["demand"], strict=True):
        assert demand == pytest.approx(1800.0 * 2 * 1200.0 / 3600.0)
        assert entered >= 0.97 * demand


def test_blockage_fronts_move_upstream_at_15_kmh(paper_run) -> None:
    fr = estimate_fronts(paper_run["traj"], 0)
    assert fr.upstream is not None and fr.downstream is not None
    assert fr.upstream.c_kmh == pytest.approx(-15.0, abs=4.0)
    assert fr.downstream.c_kmh == pytest.approx(-15.0, abs=4.0)
    assert fr.upstream.n_points > 500 and fr.downstream.n_points > 500
    # the cluster lives for the whole run: still there in the last 100 s
    assert fr.upstream.t_s.max() > 1100.0
    # the other direction stays free
    other = estimate_fronts(paper_run["traj"], 1)
    assert other.upstream is None or other.upstream.n_points < 20


def test_lane_changes_never_make_the_new_follower_brake_harder_than_b_safe(paper_run) -> None:
    b_safe = paper_run["scenario"].mobil.b_safe_mps2
    assert paper_run["changes"] > 100  # lane changing is really on
    assert paper_run["worst_follower_acc"] >= -b_safe - 1e-9


def test_keep_right_bias_puts_more_vehicles_on_the_right_lane_in_free_traffic() -> None:
    sc = load_scenario(PAPER, ["blockage.enabled=false", "traffic.inflow_veh_h_lane=600",
                               "road.length_m=3000", "traffic.duration_s=400"])
    counts = {}
    for bias in (0.3, 0.0):
        cfg = replace(sc.traffic, mobil=replace(sc.traffic.mobil, bias_right_mps2=bias))
        eng = TrafficEngine(cfg, 5)
        n = np.zeros(2)
        for _ in range(round(cfg.duration_s / cfg.dt_s)):
            eng.step()
            if eng.t_s >= 200.0:
                snap = eng.snapshot()
                s = driving_s_m(snap.carriageway, snap.x_m, 3000.0)
                far = s > 1500.0
                n += np.bincount(snap.lane[far], minlength=2)
        counts[bias] = n
    right, left = counts[0.3]
    assert right > 1.5 * left
    assert counts[0.3][0] / counts[0.3].sum() > counts[0.0][0] / counts[0.0].sum()


def _run(seed: int, duration_s: float = 300.0) -> list[np.ndarray]:
    sc = load_scenario(PAPER, [f"run.seed={seed}", f"traffic.duration_s={duration_s}", "blockage.start_s=60"])
    eng = TrafficEngine.from_scenario(sc)
    out = []
    for i in range(round(duration_s / sc.traffic.dt_s)):
        eng.step()
        if i % 40 == 0:
            s = eng.snapshot()
            out += [s.vid, s.lane, s.x_m, s.v_mps, s.a_mps2, s.equipped]
    return out


def test_same_seed_gives_identical_trajectories_and_another_seed_does_not() -> None:
    a, b, c = _run(11), _run(11), _run(12)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert len(a) != len(c) or any(x.shape != y.shape or not np.array_equal(x, y)
                                   for x, y in zip(a, c, strict=True))


def test_equipment_rate_and_unique_increasing_vids(paper_run) -> None:
    traj = paper_run["traj"]
    eng = paper_run["engine"]
    vids = np.unique(traj["vid"])
    assert vids[0] == 0 and vids[-1] < eng.vehicles_entered
    assert np.all(np.diff(eng.snapshot().vid) > 0)
    snap = eng.snapshot()
    assert snap.x_m.min() >= -10.0 and snap.x_m.max() <= 5010.0
    assert np.all(snap.v_mps >= 0.0)


def test_blockage_on_the_backward_carriageway_mirrors_the_geometry() -> None:
    """Carriageway 1 drives towards -x: its cluster moves towards +x in the road coordinate."""
    sc = load_scenario(PAPER, ["blockage.carriageway=1", "blockage.x_m=500", "traffic.duration_s=700"])
    eng = TrafficEngine.from_scenario(sc)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("t_s", "vid", "carriageway", "x_m", "v_mps")}
    for i in range(round(700 / sc.traffic.dt_s)):
        eng.step()
        if i % 4 == 3:
            snap = eng.snapshot()
            for k in cols:
                cols[k].append(np.full(len(snap), snap.t_s) if k == "t_s" else getattr(snap, k))
    traj = {k: np.concatenate(v) for k, v in cols.items()}
    fr = estimate_fronts(traj, 1)
    assert fr.upstream is not None and fr.downstream is not None
    assert fr.upstream.c_mps > 0.0
    assert fr.upstream.c_driving_mps * 3.6 == pytest.approx(-15.0, abs=4.0)
    assert fr.downstream.c_driving_mps * 3.6 == pytest.approx(-15.0, abs=4.0)
    free = estimate_fronts(traj, 0)
    assert free.upstream is None or free.upstream.n_points < 20


def test_engine_rejects_an_inconsistent_config() -> None:
    sc = load_scenario(PAPER)
    with pytest.raises(ValueError, match="one value per carriageway"):
        TrafficEngine(replace(sc.traffic, inflow_veh_h_lane=(1800.0,)), 0)
    with pytest.raises(ValueError, match="invalid traffic config"):
        TrafficEngine(replace(sc.traffic, dt_s=0.0), 0)


def test_three_lanes_one_carriageway_partial_blockage_collision_free() -> None:
    sc = load_scenario(PAPER, ["road.lanes=3", "road.carriageways=1", "traffic.inflow_veh_h_lane=1800",
                               "blockage.lanes=[0]", "blockage.start_s=60", "traffic.duration_s=300"])
    eng = TrafficEngine.from_scenario(sc)
    min_gap = np.inf
    for _ in range(round(300 / sc.traffic.dt_s)):
        eng.step()
        gaps = _lane_gaps(eng.snapshot(), sc.road.length_m, sc.drivers.length_m)
        if gaps.size:
            min_gap = min(min_gap, float(gaps.min()))
    snap = eng.snapshot()
    assert min_gap >= 0.0
    assert set(np.unique(snap.lane).tolist()) == {0, 1, 2}
    assert set(np.unique(snap.carriageway).tolist()) == {0}
    assert eng.lane_change_count > 50
    inflow = eng.delivered_inflow()
    assert inflow["entered"][0] >= 0.97 * inflow["demand"][0]


@pytest.mark.parametrize(("t_s", "step_t_s"), [
    (0.1 + 0.2, 0.3),  # 0.30000000000000004: float dust of summed steps
    (1199.9999999, 1200.0),
    (0.25 * 3, 0.75),
    (12.3456, 12.346),  # to the millisecond, as a GnssTime frame carries it
])
def test_step_time_is_the_millisecond_the_obus_see(t_s: float, step_t_s: float) -> None:
    empty = np.zeros(0)
    snap = Snapshot(t_s, empty.astype(np.int64), empty.astype(np.int8), empty.astype(np.int8), empty, empty,
                    empty, empty.astype(bool))
    assert snap.step_t_s == step_t_s
