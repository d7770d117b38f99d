"""The propagation grid (simbridge/grid.py) in a small version: R in {150, 400} m, r_u in {900,
1000} m (both analysed on one run per R), one alpha, the strict rule, two runs at once; table rows
checked against each point's own summary.json, and a second call that reuses every point."""

from __future__ import annotations

import csv
import json
import math

import pytest

from simbridge.__main__ import main as simbridge_main
from simbridge.grid import relay_shortening

SETS = ["road.length_m=6000", "obu.detector.dummy_at_x_m=3000", "experiment.alphas=[0.1]",
        "experiment.min_messages=25", "experiment.warmup_s=250", 'experiment.kind="propagation-grid"',
        "experiment.grid_range_m=[150.0, 400.0]", "experiment.grid_r_u_m=[900.0, 1000.0]",
        'experiment.relay_rules=["strict"]', "experiment.workers=2"]


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    assert simbridge_main(_args(out, SETS)) == 0
    return out


def _args(out, sets, figures=True):
    args = ["run", "config/scenarios/propagation.toml", "--out", str(out), "--mode", "inprocess",
            "--no-progress", *([] if figures else ["--no-figures"])]
    for s in sets:
        args += ["--set", s]
    return args


def test_grid_table(grid):
    s = json.loads((grid / "summary.json").read_text())
    rows = s["points"]
    assert [(r["range_m"], r["r_u_m"], r["alpha"], r["rule"]) for r in rows] == [
        (150.0, 900.0, 0.1, "strict"), (150.0, 1000.0, 0.1, "strict"),
        (400.0, 900.0, 0.1, "strict"), (400.0, 1000.0, 0.1, "strict")]
    with (grid / "grid.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4
    for r, t in zip(rows, table, strict=True):
        point = json.loads((grid / r["folder"] / "summary.json").read_text())
        assert point["range_m"] == r["range_m"] and point["relay"] is False and point["r_u_m"] == r["r_u_m"]
        tr = point["transmitter_holders"]
        assert r["n"] == point["n"] >= 25
        assert (r["ks_paper"], r["p_paper"], r["ks_extended"], r["p_extended"]) == (
            tr["ks_paper"], tr["p_paper"], tr["ks_extended"], tr["p_extended"])
        assert r["paper_rejected"] == (r["p_paper"] < 0.005)
        assert r["extended_rejected"] == (r["p_extended"] < 0.005)
        assert float(t["ks_extended"]) == pytest.approx(r["ks_extended"])
        assert r["mismatches"] == 0 and r["fraction_faster_than_direct"] == 0.0
    by = {(r["range_m"], r["r_u_m"]): r for r in rows}
    for range_m in (150.0, 400.0):
        near = json.loads((grid / by[(range_m, 900.0)]["folder"] / "summary.json").read_text())
        far = by[(range_m, 1000.0)]
        # one run per R: the shorter r_u is measured on the longer one's run, whose traffic is the same
        assert near["run_folder"].endswith(far["folder"]) and near["duration_s"] == pytest.approx(
            json.loads((grid / far["folder"] / "summary.json").read_text())["duration_s"])
        # eq. 9: tau_0.95 = (r_u - 2R + E_0.95) / v_tr, so 100 m less user distance is 100 m / v_tr less
        v_mps = far["v_tr_kmh"] / 3.6
        assert far["tau95_paper_s"] - by[(range_m, 900.0)]["tau95_paper_s"] == pytest.approx(
            100.0 / v_mps, rel=0.05)
    # a larger range: the law's tau_min (r_u - 2R) / v is shorter, so is tau_0.95
    assert by[(400.0, 1000.0)]["tau95_paper_s"] < by[(150.0, 1000.0)]["tau95_paper_s"]
    md = (grid / "grid.md").read_text().splitlines()
    assert len(md) == 2 + 4 and "| 150 | 900 | 10 % | strict |" in md[2]
    for name in ("fig_grid_ks.png", "fig4_tau95_grid.png"):
        assert (grid / name).stat().st_size > 10_000


def test_grid_reuses_finished_points(grid):
    before = (grid / "grid.csv").read_text()
    stamp = {p: p.stat().st_mtime_ns for p in grid.glob("R*/alpha-*/events/*.jsonl")}
    # a run would write its event logs afresh; a reused point keeps them, and the table is the same
    assert simbridge_main(_args(grid, [*SETS, "experiment.reuse=true"], figures=False)) == 0
    assert (grid / "grid.csv").read_text() == before
    assert stamp and all(p.stat().st_mtime_ns == t for p, t in stamp.items())


def test_relay_shortening_by_hand():
    rows = [{"range_m": 150.0, "r_u_m": 1000.0, "alpha": 0.08, "rule": "strict", "tau95_measured_s": 80.0},
            {"range_m": 150.0, "r_u_m": 1000.0, "alpha": 0.08, "rule": "relay", "tau95_measured_s": 60.0},
            {"range_m": 150.0, "r_u_m": 1000.0, "alpha": 0.12, "rule": "strict", "tau95_measured_s": 50.0}]
    out = relay_shortening(rows)
    assert len(out) == 1 and out[0]["alpha"] == 0.08 and out[0]["ratio"] == pytest.approx(0.75)
    assert not any(math.isnan(o["ratio"]) for o in out)


def test_relay_estimate_limits():
    from simbridge.analysis.paper_law import analytic_quantile
    from simbridge.grid import relay_tau95_estimate

    # gaps <= 2R almost never (2 R lambda = 0.002): no run ahead, eq. 9 itself (Monte-Carlo error)
    sparse = {"r_u_m": 1000.0, "range_m": 10.0, "lambda_tr_per_m": 1e-4, "v_tr_mps": 25.0}
    assert relay_tau95_estimate(**sparse) == pytest.approx(analytic_quantile(0.95, **sparse), rel=0.02)
    # dense transmitters (2 R lambda = 10): the run ahead reaches the target, tau = 0 mostly
    dense = {"r_u_m": 1000.0, "range_m": 250.0, "lambda_tr_per_m": 0.02, "v_tr_mps": 25.0}
    assert relay_tau95_estimate(**dense) == 0.0
    # 2 R lambda = 1: the tail (first transmitter 3 / lambda = 1500 m away, so the gap to the one
    # ahead > 2R) is eq. 9; the median (often E + E' <= 2R) is shortened
    base = {"r_u_m": 1000.0, "range_m": 250.0, "v_tr_mps": 25.0, "lambda_tr_per_m": 0.002}
    assert relay_tau95_estimate(**base) == pytest.approx(analytic_quantile(0.95, **base), rel=0.02)
    assert relay_tau95_estimate(q=0.5, **base) < 0.98 * analytic_quantile(0.5, **base)
