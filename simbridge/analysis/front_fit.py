"""Front properties measured on the detections alone (never on prediction errors).

They set the tracking predictor's per-type detection sd (``position_sd_m``) and the upstream
front's speed relaxation time (``speed_relaxation_s``, obu/core/tracking.py):

- ``local_offsets``: each detection's offset from the least-squares line through the other
  detections of its type and carriageway within ``half_window_s`` of it and within ``band_m`` of
  the prior-speed line through it (the same front); ``scatter`` summarises them (rms of those
  within ``trim_m``, robust sd = 1.4826 MAD);
- ``main_front``: the detections of the first front of a type on one carriageway, followed from
  its first detection (a detection joins when within ``gate_m`` of the line at ``follow_kmh``
  from the last joined one) until ``t_max_s``;
- ``relaxation_fit``: those fronts fitted with x(t) = x0 + c_char dt + tau (1 - exp(-dt/tau)) u,
  dt from each front's first detection, u = c0 - c_char (the tracker's model without noise), per
  front x0 and u, one tau and c_char for all: the rms residual per tau (least squares, linear
  for a fixed tau) and the mean initial speed c0.

Command line (a script, not a test)::

    python -m simbridge.analysis.front_fit RUN_DIR [RUN_DIR ...] [--t-max-s 950]
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence

import numpy as np

from obu.core.model import FrontType, direction_sign, kmh_to_mps
from simbridge.analysis.errors import Detection


def local_offsets(dets: Sequence[Detection], front: int, *, half_window_s: float = 120.0,
                  band_m: float = 200.0, prior_kmh: float = 15.0, min_neighbours: int = 3) -> np.ndarray:
    """Offsets (m, road coordinate) of the detections of ``front`` from their local front line."""
    out: list[float] = []
    for cw in sorted({d.carriageway for d in dets}):
        c_prior = -direction_sign(cw) * kmh_to_mps(prior_kmh)
        pts = sorted((d.t_s, d.x_m) for d in dets if d.front == front and d.carriageway == cw)
        for i, (t, x) in enumerate(pts):
            nb = [(tt, xx) for j, (tt, xx) in enumerate(pts) if j != i and abs(tt - t) <= half_window_s
                  and abs(xx - (x + c_prior * (tt - t))) < band_m]
            if len(nb) < min_neighbours or len({tt for tt, _ in nb}) < 2:
                continue
            tt = np.array([a for a, _ in nb]) - t
            a = np.column_stack([np.ones_like(tt), tt])
            coef, *_ = np.linalg.lstsq(a, np.array([b for _, b in nb]), rcond=None)
            out.append(x - float(coef[0]))
    return np.array(out)


def scatter(offsets: np.ndarray, trim_m: float = 150.0) -> dict[str, float]:
    """n, rms of the offsets within ``trim_m`` (others are other fronts), robust sd (1.4826 MAD)."""
    a = np.asarray(offsets, dtype=float)
    if a.size == 0:
        return {"n": 0, "rms_m": math.nan, "robust_sd_m": math.nan}
    k = a[np.abs(a) < trim_m]
    return {"n": int(a.size), "rms_m": float(np.sqrt(np.mean(k ** 2))) if k.size else math.nan,
            "robust_sd_m": 1.4826 * float(np.median(np.abs(a - np.median(a))))}


def main_front(dets: Sequence[Detection], front: int, carriageway: int, *, t_max_s: float,
               follow_kmh: float = 14.0, gate_m: float = 150.0) -> np.ndarray:
    """(t_s, x_m) rows of the first front of the type, followed from its first detection."""
    c = -direction_sign(carriageway) * kmh_to_mps(follow_kmh)
    pts = sorted((d.t_s, d.x_m) for d in dets
                 if d.front == front and d.carriageway == carriageway and d.t_s < t_max_s)
    if not pts:
        return np.zeros((0, 2))
    keep = [pts[0]]
    for t, x in pts[1:]:
        t_l, x_l = keep[-1]
        if abs(x - (x_l + c * (t - t_l))) < gate_m:
            keep.append((t, x))
    return np.array(keep)


def relaxation_fit(fronts: Sequence[np.ndarray], tau_s: float, c_char_mps: float) -> dict[str, float]:
    """rms residual (m) and mean initial speed c0 (m/s) of the relaxing-path fit at one tau
    (``math.inf``: straight lines); fronts with fewer than 3 detections are left out."""
    fronts = [f for f in fronts if len(f) >= 3]
    if not fronts:
        return {"n": 0, "rms_m": math.nan, "c0_mps": math.nan}
    rows, ys = [], []
    for i, f in enumerate(fronts):
        dt = f[:, 0] - f[0, 0]
        g = dt if math.isinf(tau_s) else tau_s * (1.0 - np.exp(-dt / tau_s))
        for k in range(len(f)):
            r = np.zeros(2 * len(fronts))
            r[2 * i], r[2 * i + 1] = 1.0, g[k]
            rows.append(r)
            ys.append(f[k, 1] - c_char_mps * dt[k])
    a, y = np.array(rows), np.array(ys)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    res = y - a @ coef
    return {"n": int(y.size), "rms_m": float(np.sqrt(np.mean(res ** 2))),
            "c0_mps": c_char_mps + float(np.mean(coef[1::2]))}


def main(argv: Sequence[str] | None = None) -> int:
    from simbridge.analysis.paper import detections_of
    from simbridge.analysis.runfolder import load_run

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run folders of `simbridge run` (paper scenario)")
    ap.add_argument("--t-max-s", type=float, default=950.0,
                    help="follow the first front until then (the paper scenario's new waves form later)")
    ap.add_argument("--carriageway", type=int, default=0, help="the carriageway of the jam")
    ap.add_argument("--c-char-kmh", type=float, default=15.0, help="the characteristic speed (upstream)")
    args = ap.parse_args(argv)
    dets = {d: detections_of(load_run(d).logs) for d in args.runs}
    c_char = -direction_sign(args.carriageway) * kmh_to_mps(args.c_char_kmh)
    for front in (FrontType.UPSTREAM, FrontType.DOWNSTREAM):
        offs = np.concatenate([local_offsets(ds, int(front)) for ds in dets.values()])
        print(f"{front.name.lower()}: detection offsets from the local line {scatter(offs)}")
        fronts = [main_front(ds, int(front), args.carriageway, t_max_s=args.t_max_s) for ds in dets.values()]
        for tau in (100.0, 200.0, 300.0, 400.0, 600.0, 1200.0, math.inf):
            r = relaxation_fit(fronts, tau, c_char)
            print(f"  tau {tau:g} s: rms {r['rms_m']:.1f} m (n {r['n']}), c0 {3.6 * r['c0_mps']:.2f} km/h")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
