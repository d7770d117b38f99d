"""MOBIL lane-change decisions (Kesting, Treiber, Helbing 2007), vectorised, on a snapshot (pure).

All inputs describe the OLD state, sorted by ``key = group * key_stride + s`` where ``group =
carriageway * lanes + lane`` and ``s`` is the driving-direction front position; nothing is mutated.
Entries may be obstacles (``is_vehicle`` False): they never change lane, and their
"acceleration" is 0 so they add nothing to the politeness term.

Decision of vehicle c for a target lane (one lane to the left, ``+1``, or right, ``-1``):

- safety: the net gaps to the new leader and to the new follower n are positive, and the new
  follower's IDM acceleration behind c is ``>= -b_safe`` (so is c's own behind its new leader);
- incentive: ``a_c' - a_c + p (a_n' - a_n + a_o' - a_o) > a_th - bias`` for a change to the right
  and ``a_c' - a_c + p (a_n' - a_n) > a_th + bias`` to the left (o is c's old follower, n the new
  one; primes are after the change). Leaving the old follower's gain out of the left-change rule
  keeps slow cars from pulling out to the left to let a faster follower pass on the right, which
  the symmetric rule does with simultaneous decisions (leader and follower then both move left).

If both directions qualify, the larger incentive wins. The engine re-checks safety on the
configuration after all simultaneous changes (two vehicles may pick the same gap).
"""

from __future__ import annotations

import numpy as np

from simbridge.traffic.idm import idm_accel
from simbridge.traffic.road import DriverConfig, MobilConfig


def mobil_targets(key: np.ndarray, group: np.ndarray, lane: np.ndarray, s_m: np.ndarray,
                  v_mps: np.ndarray, v0_mps: np.ndarray, acc_mps2: np.ndarray, is_vehicle: np.ndarray,
                  lead: np.ndarray, follow: np.ndarray, lanes: int, key_stride: float,
                  drivers: DriverConfig, mobil: MobilConfig) -> np.ndarray:
    """Return the new lane of every sorted entry (equal to ``lane`` where no change is made).

    ``lead``/``follow``: index of the leader/follower in the sorted arrays, -1 if none.
    ``acc_mps2``: the current IDM accelerations (0 for obstacles).
    """
    d = drivers
    length = d.length_m
    n = key.size
    best_gain = np.full(n, -np.inf)
    new_lane = lane.copy()
    if n == 0 or lanes < 2:
        return new_lane

    idx = np.arange(n)
    # old follower o and the gain it has when c leaves: it then follows c's old leader
    has_o = (follow >= 0)
    o = np.where(has_o, follow, 0)
    o_vehicle = has_o & is_vehicle[o]
    has_lead = lead >= 0
    ld = np.where(has_lead, lead, 0)
    gap_o_new = np.where(has_lead, s_m[ld] - length - s_m[o], np.inf)
    dv_o_new = np.where(has_lead, v_mps[o] - v_mps[ld], 0.0)
    a_o_new = idm_accel(gap_o_new, v_mps[o], dv_o_new, v0_mps[o], d.time_gap_s, d.s0_m, d.a_mps2, d.b_mps2,
                        d.delta)
    gain_o = np.where(o_vehicle, a_o_new - acc_mps2[o], 0.0)

    for step_lane, bias in ((-1, mobil.bias_right_mps2), (+1, -mobil.bias_right_mps2)):
        tgt = lane + step_lane
        ok = is_vehicle & (tgt >= 0) & (tgt < lanes)
        if not ok.any():
            continue
        tgroup = group + step_lane
        j = np.searchsorted(key, tgroup * key_stride + s_m, side="left")
        jl = np.minimum(j, n - 1)
        has_nl = ok & (j < n) & (group[jl] == tgroup)
        jf = np.maximum(j - 1, 0)
        has_nf = ok & (j > 0) & (group[jf] == tgroup)
        # never pick oneself (possible only for degenerate keys)
        has_nl &= jl != idx
        has_nf &= jf != idx

        gap_nl = np.where(has_nl, s_m[jl] - length - s_m, np.inf)
        dv_nl = np.where(has_nl, v_mps - v_mps[jl], 0.0)
        a_c_new = idm_accel(gap_nl, v_mps, dv_nl, v0_mps, d.time_gap_s, d.s0_m, d.a_mps2, d.b_mps2, d.delta)

        nf_vehicle = has_nf & is_vehicle[jf]
        gap_nf = np.where(has_nf, s_m - length - s_m[jf], np.inf)
        a_n_new = idm_accel(gap_nf, v_mps[jf], v_mps[jf] - v_mps, v0_mps[jf], d.time_gap_s, d.s0_m, d.a_mps2,
                            d.b_mps2, d.delta)
        gain_n = np.where(nf_vehicle, a_n_new - acc_mps2[jf], 0.0)

        safe = (gap_nl > 0.0) & (gap_nf > 0.0) & (a_c_new >= -mobil.b_safe_mps2)
        safe &= ~nf_vehicle | (a_n_new >= -mobil.b_safe_mps2)
        # a change to the left is never made for the old follower's sake (overtaking is on the
        # left: a slow car must not pull out to let a faster follower pass on the right)
        polite = gain_n + gain_o if step_lane < 0 else gain_n
        score = a_c_new - acc_mps2 + mobil.politeness * polite + bias
        want = ok & safe & (score > mobil.threshold_mps2) & (score > best_gain)
        best_gain = np.where(want, score, best_gain)
        new_lane = np.where(want, tgt, new_lane)
    return new_lane
