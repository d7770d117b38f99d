"""analyse_propagation(compare_laws=True) on a short in-process run: the new keys re-derived from
the tau samples, the trajectories and scipy, and today's keys unchanged by the option."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from simbridge.analysis import extended_law as ex
from simbridge.analysis import propagation as pr
from simbridge.analysis.runfolder import load_run

KW = {"r_u_m": 1000.0, "range_m": 250.0, "alpha": 0.1, "road_length_m": 6000.0, "warmup_s": 250.0,
      "max_age_s": 600.0}


@pytest.fixture(scope="module")
def short_run(propagation_short_run):
    return load_run(propagation_short_run / "alpha-0.1")


def test_compare_laws_keys_rederived(short_run):
    run = short_run
    plain = pr.analyse_propagation(run.traj, run.logs, **KW)
    r = pr.analyse_propagation(run.traj, run.logs, **KW, compare_laws=True, speed_kind="instant")
    s = r["summary"]
    # the option only adds keys
    for k, v in plain["summary"].items():
        if k not in ("any_holder", "transmitter_holders"):
            assert s[k] == v
    for rule in ("any_holder", "transmitter_holders"):
        assert {k: s[rule][k] for k in plain["summary"][rule]} == plain["summary"][rule]
    n = s["n"]
    assert s["ks_paper"] == s["ks"] and s["any_holder"]["ks_paper"] == s["any_holder"]["ks"]
    assert s["p_paper"] == pytest.approx(stats.kstwo.sf(s["ks"], n), rel=1e-12)
    # the extended law from the raw trajectory columns: every recorded speed of the opposite
    # carriageway in the window, lambda = alpha rho
    t, cw, x, v = (np.asarray(run.traj[c]) for c in ("t_s", "carriageway", "x_m", "v_mps"))
    parts = []
    for origin_cw, tt in ((int(k) ^ 1, tt) for k, tt in s["transmitters"].items()):
        x_gen = float(np.median([e.x_m for evs in run.logs.values() for e in evs  # every generation
                                 if e.kind == "detection" and e.front == 3 and e.carriageway == origin_cw]))
        sign = 1 if origin_cw == 0 else -1
        lo, hi = sorted((x_gen + sign * 250.0, x_gen - sign * 1250.0))
        sel = (cw == 1 - origin_cw) & (x >= max(lo, 0)) & (x <= min(hi, 6000)) & (t >= t.min() + 250.0)
        law = ex.speed_law(r_u_m=1000.0, range_m=250.0, lambda_tr_per_m=0.1 * tt["rho_tr_per_km"] / 1000.0,
                           speeds_mps=v[sel])
        share = np.mean([g.carriageway == origin_cw for g in r["kept"]])
        if share > 0:
            parts.append((share, lambda q, law=law: ex.extended_cdf(law, q)))
    cdf = ex.mixture(parts)
    assert s["ks_extended"] == pytest.approx(pr.ks_distance(r["taus_s"], cdf, horizon_s=r["horizon_s"]),
                                             abs=1e-9)
    assert s["p_extended"] == pytest.approx(stats.kstwo.sf(s["ks_extended"], n), rel=1e-6)
    assert 0.0 <= s["any_holder"]["p_extended"] <= 1.0
    for side in s["speed_sample"].values():
        assert side["kind"] == "instant" and side["n"] > 100 and 60.0 < side["mean_kmh"] < 140.0
