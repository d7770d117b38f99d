"""Recorder (crash safety), front estimator on synthetic fronts, space-time figure, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from obu.core.model import FrontType
from simbridge.__main__ import main
from simbridge.analysis.fronts import estimate_fronts, fit_front_line, front_points
from simbridge.analysis.spacetime import plot_spacetime
from simbridge.recorder import TrajectoryRecorder, read_trajectories, trajectory_arrays, write_run_json
from simbridge.scenario import SCENARIO_DIR, load_scenario
from simbridge.traffic.road import Snapshot

PAPER = SCENARIO_DIR / "paper.toml"


def _snap(t: float, n: int, x0: float = 0.0) -> Snapshot:
    return Snapshot(t_s=t, vid=np.arange(n, dtype=np.int64), carriageway=(np.arange(n) % 2).astype(np.int8),
                    lane=np.zeros(n, np.int8), x_m=x0 + np.arange(n) * 10.0, v_mps=np.full(n, 20.0),
                    a_mps2=np.zeros(n), equipped=np.arange(n) % 3 == 0)


def test_recorder_round_trip_and_interval(tmp_path: Path) -> None:
    with TrajectoryRecorder(tmp_path, interval_s=1.0, rows_per_chunk=7) as rec:
        for k in range(9):
            rec.maybe_record(_snap(k * 0.5, 4, x0=k))  # only t = 0, 1, 2, 3, 4 are on the grid
    table = read_trajectories(tmp_path)
    cols = trajectory_arrays(table)
    assert table.num_rows == 5 * 4
    np.testing.assert_array_equal(np.unique(cols["t_s"]), [0.0, 1.0, 2.0, 3.0, 4.0])
    assert cols["x_m"][4] == pytest.approx(2.0)  # t = 1 is k = 2, x0 = 2
    assert cols["equipped"].dtype == bool and cols["lane"].dtype == np.int8
    assert not (tmp_path / "trajectories.parts").exists()


def test_aborted_run_keeps_the_flushed_rows(tmp_path: Path) -> None:
    rec = TrajectoryRecorder(tmp_path, interval_s=1.0, rows_per_chunk=10)
    for k in range(5):
        rec.record(_snap(float(k), 4))  # 20 rows: flushed at 12 (3 snapshots), 8 buffered
    # the process dies here: no close()
    table = read_trajectories(tmp_path)
    assert table.num_rows == 12
    assert set(trajectory_arrays(table)["t_s"]) == {0.0, 1.0, 2.0}


def test_trajectories_are_the_parts_merged(tmp_path: Path) -> None:
    """The file written as the parts are flushed is, byte for byte, the parts read back and
    written one row group each (pyarrow's own writer over pyarrow's reading of the parts)."""
    import shutil

    import pyarrow.parquet as pq

    from simbridge.recorder import _WRITE_OPTIONS, SCHEMA

    rec = TrajectoryRecorder(tmp_path / "run", interval_s=1.0, rows_per_chunk=10)
    for k in range(9):
        rec.record(_snap(float(k), 4 + k % 3, x0=0.5 * k))
    rec.flush()
    shutil.copytree(tmp_path / "run" / "trajectories.parts", tmp_path / "parts")
    rec.close()
    with pq.ParquetWriter(tmp_path / "expected.parquet", SCHEMA, **_WRITE_OPTIONS) as writer:
        for part in sorted((tmp_path / "parts").glob("part-*.parquet")):
            writer.write_table(pq.read_table(part, schema=SCHEMA))
    merged = tmp_path / "run" / "trajectories.parquet"
    assert merged.read_bytes() == (tmp_path / "expected.parquet").read_bytes()
    assert pq.ParquetFile(merged).num_row_groups == len(list((tmp_path / "parts").glob("*.parquet"))) == 3
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["trajectories.parquet"]


def test_a_run_without_rows_writes_the_schema(tmp_path: Path) -> None:
    with TrajectoryRecorder(tmp_path, interval_s=1.0):
        pass
    table = read_trajectories(tmp_path)
    assert table.num_rows == 0 and table.column_names[0] == "t_s"


def test_run_json(tmp_path: Path) -> None:
    sc = load_scenario(PAPER)
    info = json.loads(write_run_json(tmp_path, sc, {"mode": "traffic"}).read_text())
    assert info["seed"] == sc.seed and info["scenario"]["road"]["length_m"] == 5000.0
    assert info["mode"] == "traffic" and "simbridge" in info["versions"]


def _synthetic_jam(c_mps: float = -4.0, width_m: float = 200.0, v_free: float = 25.0):
    """Point vehicles at 25 m/s that stop between two straight fronts x_u(t) and x_u(t) + width."""
    rows: dict[str, list] = {k: [] for k in ("t_s", "vid", "carriageway", "x_m", "v_mps")}
    dt = 1.0
    for vid in range(40):
        x, t0 = 0.0, vid * 6.0
        for k in range(700):
            t = t0 + k * dt
            xu = 3000.0 + c_mps * t
            inside = xu <= x <= xu + width_m
            v = 0.0 if inside else v_free
            rows["t_s"].append(t)
            rows["vid"].append(vid)
            rows["carriageway"].append(0)
            rows["x_m"].append(x)
            rows["v_mps"].append(v)
            x_next = x + v * dt
            if not inside and x < xu <= x_next:
                x_next = xu  # stops at the upstream front
            x = x_next
            if x > 5000.0:
                break
    return {k: np.array(v) for k, v in rows.items()}


def test_front_estimator_recovers_the_speed_of_synthetic_fronts() -> None:
    traj = _synthetic_jam()
    fr = estimate_fronts(traj, 0)
    assert fr.upstream is not None and fr.downstream is not None
    assert fr.upstream.c_mps == pytest.approx(-4.0, abs=0.1)
    assert fr.downstream.c_mps == pytest.approx(-4.0, abs=0.1)
    assert fr.upstream.c_driving_mps == pytest.approx(fr.upstream.c_mps)
    # the downstream line lies ~200 m downstream of the upstream one
    t = 300.0
    assert fr.downstream.x_at(t) - fr.upstream.x_at(t) == pytest.approx(200.0, abs=30.0)
    pts = front_points(traj, 0)
    assert pts.t_s[FrontType.UPSTREAM].size == pts.t_s[FrontType.DOWNSTREAM].size > 20
    assert estimate_fronts(traj, 1).upstream is None  # nothing on the other carriageway


def test_robust_fit_ignores_an_outlier() -> None:
    t = np.arange(20.0)
    x = 1000.0 - 4.0 * t
    x[5] += 900.0
    line = fit_front_line(t, x)
    assert line is not None
    assert line.c_mps == pytest.approx(-4.0, abs=0.01)
    assert line.weights[5] < 0.01
    assert fit_front_line(t[:2], x[:2]) is None


def test_spacetime_figure_and_overlay(tmp_path: Path) -> None:
    traj = _synthetic_jam()
    traj["equipped"] = traj["vid"] % 10 == 0
    seen = {}

    def overlay(fig, axes) -> None:
        seen.update(axes)

    fr = estimate_fronts(traj, 0)
    path = plot_spacetime(traj, tmp_path / "st.png", length_m=5000.0, overlay=overlay,
                          front_lines=[fr.upstream])
    assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(seen) == {0}


def test_traffic_cli_writes_run_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = main(["traffic", str(PAPER), "--out", str(out), "--no-progress", "--set", "traffic.duration_s=120",
               "--set", "road.length_m=1500", "--set", "blockage.enabled=false"])
    assert rc == 0
    for name in ("trajectories.parquet", "run.json", "spacetime.png", "summary.json"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    assert [c["carriageway"] for c in summary["carriageways"]] == [0, 1]
    assert summary["carriageways"][0]["delivered_fraction"] >= 0.97
    assert json.loads((out / "run.json").read_text())["scenario"]["road"]["length_m"] == 1500.0


def test_traffic_cli_reports_a_broken_scenario(tmp_path: Path) -> None:
    rc = main(["traffic", str(PAPER), "--out", str(tmp_path / "x"), "--set", "road.lanes=zero"])
    assert rc == 2
    assert not (tmp_path / "x").exists()
