"""[ivc] relay on reconstructed holdings (simbridge/analysis/holdings.py), short in-process runs.

With relay = false the opposite-carriageway holders of every message are exactly the origin's
direct receivers: the vehicles of the other carriageway with a reception from the origin after
the generation (within max_age), read from the raw `received` events, not from the replay.
With relay = true some are not (relays), so the check can fail.
"""

from __future__ import annotations

import json

from simbridge.analysis.holdings import reconstruct
from simbridge.analysis.propagation import position_clamped, tracks_from_columns
from simbridge.analysis.runfolder import load_run

MAX_AGE_S = 600.0


def _holdings(run, relay: bool):
    traj = run.traj
    eq = traj["equipped"]
    tracks = tracks_from_columns(traj["t_s"][eq], traj["vid"][eq], traj["x_m"][eq], traj["carriageway"][eq])
    cw_of = {v: tr.carriageway for v, tr in tracks.items()}
    hold = reconstruct(run.logs, cw_of, max_age_s=MAX_AGE_S, relay=relay,
                       x_of=lambda v, t: position_clamped(tracks.get(v), t))
    return hold, cw_of


def _opposite_holders_vs_direct_receivers(run, hold, cw_of):
    """Per message: (opposite-carriageway holders, the origin's direct receivers from the logs)."""
    rx_from: dict[int, list[tuple[float, int]]] = {}  # sender -> (t, receiver) of every reception
    for vid, evs in run.logs.items():
        for e in evs:
            if e.kind == "received":
                rx_from.setdefault(int(e.sender_id), []).append((float(e.t_s), vid))
    holders: dict[tuple[int, int], set[int]] = {}
    for h in hold.holds:
        m = hold.messages[h.key]
        if cw_of[h.vid] != m.carriageway:
            holders.setdefault(h.key, set()).add(h.vid)
    out = {}
    for key, m in hold.messages.items():
        direct = {v for t, v in rx_from.get(m.origin_id, [])
                  if m.t_s <= t <= m.t_s + MAX_AGE_S and cw_of[v] != m.carriageway}
        out[key] = (holders.get(key, set()), direct)
    return out


def test_strict_rule_opposite_holders_are_the_origins_direct_receivers(propagation_short_run):
    run = load_run(propagation_short_run / "alpha-0.1-strict")
    hold, cw_of = _holdings(run, relay=False)
    assert hold.mismatches == 0 and hold.receptions > 100
    pairs = _opposite_holders_vs_direct_receivers(run, hold, cw_of)
    assert sum(1 for h, _ in pairs.values() if h) > 20  # many messages reached the other side
    for key, (h, direct) in pairs.items():
        assert h == direct, key
    # replayed under the other rule, the strict run's logged counts do not fit
    assert _holdings(run, relay=True)[0].mismatches > 0
    s = json.loads((propagation_short_run / "summary.json").read_text())["alphas"]["0.1"]
    assert s["strict"]["holdings_reconstruction_mismatches"] == 0
    assert s["strict"]["fraction_faster_than_direct"] == 0.0  # no relay can be faster


def test_relay_rule_has_relayed_opposite_holders(propagation_short_run):
    run = load_run(propagation_short_run / "alpha-0.1")
    hold, cw_of = _holdings(run, relay=True)
    assert hold.mismatches == 0
    pairs = _opposite_holders_vs_direct_receivers(run, hold, cw_of)
    assert any(not h <= direct for h, direct in pairs.values())
    s = json.loads((propagation_short_run / "summary.json").read_text())["alphas"]["0.1"]
    assert s["relay"]["holdings_reconstruction_mismatches"] == 0
    assert s["relay"]["fraction_faster_than_direct"] > 0.0
    for rule in ("strict", "relay"):
        e = s[rule]
        assert e["n"] >= 25 and 0.0 <= e["p_paper"] <= 1.0 and 0.0 <= e["p_extended"] <= 1.0
