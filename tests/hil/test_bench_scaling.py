"""bench/scaling.py's smallest point end to end: 100 OBUs on a prefilled road, a 2 s window."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

BENCH = Path(__file__).resolve().parents[2] / "bench" / "scaling.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_scaling", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_smallest_point(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bench = _bench()
    bench.main(["--points", "100", "--warmup-s", "2", "--window-s", "2", "--tmp", str(tmp_path)])
    lines = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    point, final = lines[0], lines[-1]
    assert final["points"] == [point] and final["stopped"] is None
    # 100 % equipped at 22.5 veh/km/lane on 4 lanes: 100 OBUs on 100 / 90 km = 1111 m
    assert 1105.0 < point["road_length_m"] < 1117.0
    assert 90 <= point["obus"] <= 110 and point["steps"] == 8  # 2 s of 0.25 s steps
    assert point["faults"] == 0
    assert len(point["stations_per_host"]) == 2 and min(point["stations_per_host"]) >= 30  # both hosts used
    assert point["wall_per_sim_s"] > 0.0 and point["rtf"] > 0.0
    assert 0.0 < point["cpu_s_per_obu_step_simbridge"] < point["cpu_s_per_obu_step"] < 0.1
    assert point["cpu_s_per_obu_step_hosts"] > 0.0
    assert 0.0 < point["peak_rss_per_obu_mb"] < 100.0 and point["simbridge_peak_rss_mb"] > 10.0
    # one cycle (t = 4 s) in the window: every OBU broadcasts once, of at least the 55 byte header
    assert point["packets_per_sim_s"] == point["packets_published_per_sim_s"]
    assert 0.4 * point["obus"] <= point["packets_per_sim_s"] <= 0.6 * point["obus"]
    assert point["bytes_per_sim_s"] >= 55 * point["packets_per_sim_s"]
    big = final["real_time_50km"]
    assert 4450 <= big["obus"] <= 4550  # 50 km x 4 lanes x 22.5 veh/km
    assert big["machines"] >= 1 and big["cores"] >= 1


def test_smallest_point_with_jams(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bench = _bench()
    bench.main(["--points", "100", "--jam", "--warmup-s", "10", "--window-s", "2", "--tmp", str(tmp_path)])
    point = json.loads(capsys.readouterr().out.strip().splitlines()[0])
    assert point["jam"] and (point["jam_every_m"], point["jam_length_m"]) == (1000.0, 150.0)
    # the shortest road with 100 vehicles: one jam per carriageway, its head at 500 m (a shorter road
    # has none: 46 vehicles at 22.5 veh/km/lane); at 500 m per carriageway in lane 0 fronts at 0, 44.4,
    # ..., 177.8 m (below 500 - 150 - 5 - 159 m) and floor(150 / 7) = 21 standing, lane 1 4 + 21: 102
    assert 499.9 <= point["road_length_m"] <= 500.1
    # OBUs on the road, mean over the window: the 102 and the vehicles that entered since
    assert 100 <= point["obus"] <= 140 and point["faults"] == 0
    # standing jams from t = 0: by t = 10 s the OBUs have detected fronts and carry messages
    assert point["detections_per_sim_s"] > 0.0 and point["frames_per_broadcast"] >= 1.0
    assert point["frames_per_broadcast"] <= point["messages_per_store"] <= point["store_max"] <= 256
    assert point["received_per_sim_s"] > point["packets_per_sim_s"]  # each broadcast has many receivers
