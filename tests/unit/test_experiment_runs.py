"""Short in-process runs of each experiment; the numbers behind the figures are re-derived from the
raw event lines and trajectories, not only the files' existence."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from obu.core.model import direction_sign
from simbridge.__main__ import main as simbridge_main
from simbridge.analysis.runfolder import read_trajectories

PAPER_SHORT = ["traffic.duration_s=600", "equipment.alpha=0.1"]


def _raw_events(run: Path) -> dict[int, list[dict]]:
    out = {}
    for p in sorted((run / "events").glob("obu-*.jsonl")):
        out[int(p.stem.split("-")[1])] = [json.loads(line) for line in p.read_text().splitlines()]
    return out


def _x_at(traj, vid: int, t: float) -> float:
    sel = traj["vid"] == vid
    return float(np.interp(t, traj["t_s"][sel], traj["x_m"][sel]))


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    args = ["run", "config/scenarios/paper.toml", "--out", str(out), "--mode", "inprocess", "--no-progress"]
    for s in PAPER_SHORT:
        args += ["--set", s]
    assert simbridge_main(args) == 0
    return out


def test_paper_summary_counts_match_the_event_lines(paper_run):
    s = json.loads((paper_run / "summary.json").read_text())
    ev = _raw_events(paper_run)
    lines = [e for evs in ev.values() for e in evs]
    m = s["messages"]
    assert m["generated_total"] == sum(1 for e in lines if e["kind"] == "detection" and e["front"] in (1, 2))
    assert m["generated_total"] > 0
    assert m["packets_sent"] == sum(1 for e in lines if e["kind"] == "sent")
    assert m["packets_received"] == sum(1 for e in lines if e["kind"] == "received")
    assert m["messages_stored_from_others"] == sum(e["n_new"] for e in lines if e["kind"] == "received")
    assert m["holdings_reconstruction_mismatches"] == 0
    for f in s["figures"]:
        assert (paper_run / f).stat().st_size > 10_000


def test_fig6_errors_recomputed_from_raw_lines(paper_run):
    ev = _raw_events(paper_run)
    traj = read_trajectories(paper_run)
    with (paper_run / "fig6_prediction_errors.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows, "no realised prediction in the short run"
    for row in rows[:: max(1, len(rows) // 15)]:
        vid, front, t_pr = int(row["vid"]), int(row["front"]), float(row["t_pr_s"])
        mine = [e for e in ev[vid] if e.get("front") == front]
        pred = next(e for e in mine if e["kind"] == "prediction" and e["t_s"] == t_pr)
        det = min((e for e in mine if e["kind"] == "detection" and e["t_s"] > t_pr), key=lambda e: e["t_s"])
        sign = direction_sign(pred["carriageway"])
        x_pred = pred["x_ref_m"] + pred["c_mps"] * (det["t_s"] - pred["t_ref_s"])
        assert float(row["t_fr_s"]) == det["t_s"]
        assert float(row["e_m"]) == pytest.approx(sign * (det["x_m"] - x_pred), abs=1e-6)
        assert float(row["d_m"]) == pytest.approx(sign * (det["x_m"] - pred["x_m"]), abs=1e-6)
        assert float(row["t_remaining_s"]) == pytest.approx(det["t_s"] - t_pr)
        # D is the distance driven: it agrees with the trajectory to the CAN quantum
        d_traj = sign * (_x_at(traj, vid, det["t_s"]) - _x_at(traj, vid, t_pr))
        assert float(row["d_m"]) == pytest.approx(d_traj, abs=2.0)


def test_fig3_receptions_are_within_range_and_first_warning_distances(paper_run):
    s = json.loads((paper_run / "summary.json").read_text())
    traj = read_trajectories(paper_run)
    cv = s["considered_vid"]
    assert cv is not None
    with (paper_run / "fig3_messages.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["t_received_s"]]
    assert rows, "the considered vehicle received no jam message"
    for r in rows:
        t, sender = float(r["t_received_s"]), int(r["sender_id"])
        assert t >= float(r["t_gen_s"])
        gap = abs(_x_at(traj, sender, t) - _x_at(traj, cv, t))
        # the radio range, up to the CAN position quantum (1 mm, rounded) of both vehicles; the
        # receptions are at even seconds, where the trajectory has a sample (no interpolation)
        assert gap <= 250.0 + 2 * 0.0005 + 1e-9
    fw = s["first_warning"]
    assert fw["n_warned"] == len(fw["per_vehicle"]) > 0
    for w in fw["per_vehicle"]:
        sel = traj["vid"] == w["vid"]
        sign = direction_sign(int(traj["carriageway"][sel][0]))
        d = sign * (_x_at(traj, w["vid"], w["t_meet_s"]) - _x_at(traj, w["vid"], w["t_first_s"]))
        assert w["distance_m"] == pytest.approx(d, abs=2.0)
        assert w["t_first_s"] <= w["t_meet_s"]


def test_propagation_short_run(propagation_short_run):
    out = propagation_short_run
    s = json.loads((out / "summary.json").read_text())
    a = s["alphas"]["0.1"]
    assert a["n"] >= 25 and a["holdings_reconstruction_mismatches"] == 0
    with (out / "alpha-0.1" / "tau_samples.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == a["n"]
    taus = np.array([float(r["tau_direct_s"]) for r in rows])
    taus_any = np.array([float(r["tau_any_s"]) for r in rows])
    assert (taus_any <= taus + 1e-9).all()  # relays can only make a message available earlier
    # every message observed was generated after the warm-up and before the horizon
    t_gen = np.array([float(r["t_gen_s"]) for r in rows])
    assert t_gen.min() >= 250.0 and t_gen.max() <= a["duration_s"] - a["horizon_s"]
    # KS from the samples and the analytic law with the reported measured parameters
    from simbridge.analysis import propagation as pr

    assert len(a["transmitters"]) == 2
    mix = [(np.mean([int(r["carriageway"]) == 1 - int(k) for r in rows]),
            {"r_u_m": 1000.0, "range_m": 250.0, "v_tr_mps": t["v_tr_mps"],
             "lambda_tr_per_m": 0.1 * t["rho_tr_per_km"] / 1000.0}) for k, t in a["transmitters"].items()]
    ks = pr.ks_distance(taus, pr.mixture_cdf([m for m in mix if m[0] > 0]), horizon_s=a["horizon_s"])
    assert a["ks"] == pytest.approx(ks, abs=1e-9)
    # eq. 7 gives no direct transmitter earlier than (r_u - 2R) / v_fastest
    v_max = float(read_trajectories(out / "alpha-0.1")["v_mps"].max())
    fin = taus[np.isfinite(taus)]
    assert fin.min() >= (1000.0 - 2 * 250.0) / v_max - 0.5
    assert math.isfinite(a["tau95_predicted_s"]) and a["tau95_predicted_s"] > a["tau_min_predicted_s"]
    assert (out / "fig4_tau_cdf.png").stat().st_size > 10_000


@pytest.mark.parametrize("bad", [["experiment.kind=bogus"], ["experiment.no_such_key=1"],
                                 ["experiment.final_t_s=-1"], ["experiment.kind=propagation"],
                                 # a value of the wrong type is refused before the run, never a TypeError
                                 ["experiment.horizon_q=[1]"], ['experiment.horizon_q="x"'],
                                 ["experiment.relay_rules=[[1]]"], ["experiment.considered_vid=[1]"],
                                 ['experiment.considered_vid="abc"'], ["experiment.min_messages=[1]"],
                                 ["experiment.p_reject=[1]"], ["experiment.p_reject=0"],
                                 ['experiment.auto_duration="x"'],
                                 # the [cosim] section is checked in every mode
                                 ['cosim.mode="zzz"'], ["cosim.no_such_key=1"],
                                 # the OBUs' CAN layout before the run starts
                                 ['obu.can.dbc="/nonexistent.dbc"']])
def test_bad_experiment_settings_are_clear_errors(tmp_path, bad, caplog):
    args = ["run", "config/scenarios/paper.toml", "--out", str(tmp_path / "x"), "--mode", "inprocess",
            "--no-progress"]
    for b in bad:
        args += ["--set", b]
    assert simbridge_main(args) == 2
    assert not (tmp_path / "x" / "events").exists()  # nothing ran


def test_a_refused_run_leaves_an_earlier_run_folder_as_it_was(paper_run):
    # the folder of a run, given again with a DBC that does not exist: refused before it is touched
    before = {p: p.read_bytes() for p in sorted(paper_run.rglob("*")) if p.is_file()}
    args = ["run", "config/scenarios/paper.toml", "--out", str(paper_run), "--mode", "inprocess",
            "--no-progress", "--set", 'obu.can.dbc="/nonexistent.dbc"']
    assert simbridge_main(args) == 2
    assert {p: p.read_bytes() for p in sorted(paper_run.rglob("*")) if p.is_file()} == before
    assert any(p.parent.name == "events" for p in before)


def test_broken_event_lines_are_counted_not_fatal(paper_run, tmp_path):
    import shutil

    from simbridge.runner import evaluate_paper, experiment_settings
    from simbridge.scenario import load_scenario

    run = tmp_path / "copy"
    shutil.copytree(paper_run, run)
    log = sorted((run / "events").glob("obu-*.jsonl"))[0]
    with log.open("a") as f:
        f.write('{"kind": "detection", "t_s": \n')  # a line cut off by a crash
        f.write("garbage\n")
    sc = load_scenario("config/scenarios/paper.toml", PAPER_SHORT)
    before = json.loads((paper_run / "summary.json").read_text())
    after = evaluate_paper(run, sc, experiment_settings(sc), figures=False)
    assert after["unreadable_event_lines"] == 2
    assert after["messages"]["generated_total"] == before["messages"]["generated_total"]


def test_considered_vehicle_can_be_chosen_and_is_checked(paper_run, tmp_path):
    import shutil

    from simbridge.runner import evaluate_paper, experiment_settings
    from simbridge.scenario import load_scenario

    run = tmp_path / "copy"
    shutil.copytree(paper_run, run)
    auto = json.loads((paper_run / "summary.json").read_text())["considered_vid"]
    other = next(int(p.stem.split("-")[1]) for p in sorted((run / "events").glob("obu-*.jsonl"))
                 if int(p.stem.split("-")[1]) != auto)
    sc = load_scenario("config/scenarios/paper.toml", [*PAPER_SHORT, f"experiment.considered_vid={other}"])
    assert evaluate_paper(run, sc, experiment_settings(sc), figures=False)["considered_vid"] == other
    sc = load_scenario("config/scenarios/paper.toml", [*PAPER_SHORT, "experiment.considered_vid=99999999"])
    with pytest.raises(ValueError, match="considered_vid"):
        evaluate_paper(run, sc, experiment_settings(sc), figures=False)


def test_fig5_snapshots_are_predictions_of_the_considered_vehicle(paper_run):
    s = json.loads((paper_run / "summary.json").read_text())
    cv = s["considered_vid"]
    ev = _raw_events(paper_run)
    gen_t = {(e["origin_id"], e["seq"]): e["t_s"] for evs in ev.values() for e in evs
             if e["kind"] == "detection"}
    with (paper_run / "fig6_prediction_errors.csv").open() as f:
        e_csv = {(int(r["vid"]), int(r["front"]), float(r["t_pr_s"])): float(r["e_m"])
                 for r in csv.DictReader(f)}
    snaps = s["snapshots"]["upstream"]
    assert 1 <= len(snaps) <= 2
    assert [x["t_pr_s"] for x in snaps] == sorted(x["t_pr_s"] for x in snaps)
    for snap in snaps:
        pred = next(e for e in ev[cv] if e["kind"] == "prediction" and e["front"] == 1
                    and e["t_s"] == snap["t_pr_s"])
        assert pred["n"] == snap["n_messages"] == len(snap["keys"])
        assert sorted(map(tuple, pred["keys"])) == sorted(map(tuple, snap["keys"]))
        assert all(gen_t[tuple(k)] <= snap["t_pr_s"] for k in snap["keys"])  # large symbols: known then
        if snap["e_m"] is not None:
            assert snap["e_m"] == pytest.approx(e_csv[(cv, 1, snap["t_pr_s"])])


def test_paper_run_has_the_space_time_field_and_the_ground_truth_fronts(paper_run):
    s = json.loads((paper_run / "summary.json").read_text())
    assert "spacetime.png" in s["figures"]
    jammed = s["ground_truth_fronts"][0]
    assert jammed["carriageway"] == 0 and jammed["upstream_front"] is not None
    # the blockage's cluster travels upstream (towards -x on carriageway 0)
    assert jammed["upstream_front"]["c_kmh"] < -5.0
    assert s["ground_truth_fronts"][1]["upstream_front"] is None  # the other direction stays free
