"""The propagation grid, ``[experiment] kind = "propagation-grid"`` (issue 13).

One propagation point (``propagation_run.propagation_point``: a run, the tau samples, both laws' KS test)
for every range R in ``grid_range_m``, user distance r_u in ``grid_r_u_m``, equipment rate in
``alphas`` and relay rule in ``relay_rules``; each in ``R<R>-ru<r_u>/alpha-<a>[-strict]/``.
Writes ``grid.csv`` and ``grid.md`` (one row per point), ``summary.json``,
``fig_grid_ks.png`` (KS distance and p-value per law and point) and ``fig4_tau95_grid.png``
(Fig. 4 right: eq. 9 against alpha with the paper's defaults, the grid's parameters, and the
measured tau_0.95 of every point). A rejection is p < ``p_reject`` (0.005).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from obu.core.config import ConfigError
from simbridge.analysis import paper_law as pl

log = logging.getLogger(__name__)

COLUMNS = ("range_m", "r_u_m", "alpha", "rule", "n", "ks_paper", "p_paper", "ks_extended", "p_extended",
           "paper_rejected", "extended_rejected", "tau95_measured_s", "tau95_paper_s", "tau95_extended_s",
           "v_tr_kmh", "speed_sd_kmh", "rho_tr_per_km", "fraction_faster_than_direct", "mismatches")


def grid_points(exp: dict[str, Any]) -> list[tuple[float, float]]:
    """(R, r_u) pairs of the grid, validated."""
    out = []
    for key in ("grid_range_m", "grid_r_u_m"):
        v = exp[key]
        if (not isinstance(v, list) or not v
                or any(isinstance(x, bool) or not isinstance(x, int | float) or not x > 0 for x in v)):
            raise ConfigError(f"[experiment] {key} = {v!r} is not a list of positive numbers")
    for r in exp["grid_range_m"]:
        for ru in exp["grid_r_u_m"]:
            out.append((float(r), float(ru)))
    return out


def point_row(r: dict[str, Any], e: dict[str, Any], range_m: float, r_u_m: float, rule: str,
              p_reject: float) -> dict[str, Any]:
    """One table row from a point's result ``r``, its ``propagation_run.rule_entry`` ``e`` and its
    measured traffic."""
    s = r["summary"]
    tr = list(s["transmitters"].values())
    sp = list(s["speed_sample"].values())
    return {"range_m": range_m, "r_u_m": r_u_m, "alpha": s["alpha"], "rule": rule, "n": e["n"],
            "ks_paper": e["ks_paper"], "p_paper": e["p_paper"],
            "ks_extended": e["ks_extended"], "p_extended": e["p_extended"],
            "paper_rejected": e["p_paper"] < p_reject, "extended_rejected": e["p_extended"] < p_reject,
            "tau95_measured_s": e["tau95_measured_s"], "tau95_paper_s": e["tau95_paper_s"],
            "tau95_extended_s": e["tau95_extended_s"],
            "v_tr_kmh": sum(t["v_tr_kmh"] for t in tr) / len(tr),
            "speed_sd_kmh": sum(x["sd_kmh"] for x in sp) / len(sp),
            "rho_tr_per_km": sum(t["rho_tr_per_km"] for t in tr) / len(tr),
            "fraction_faster_than_direct": e["fraction_faster_than_direct"],
            "mismatches": e["holdings_reconstruction_mismatches"], "folder": e["folder"]}


def run_grid(scenario_path: str, overrides: list[str], out_dir: Path, mode: str, exp: dict[str, Any], *,
             point: Callable[..., dict[str, Any]], entry: Callable[[dict[str, Any]], dict[str, Any]],
             progress: bool = True, figures: bool = True) -> dict[str, Any]:
    """``point``/``entry``: ``propagation_run.propagation_point`` and ``propagation_run.rule_entry``
    (passed in, so that a test can hand in its own)."""
    from simbridge.analysis.runfolder import write_json
    from simbridge.scenario import load_scenario

    points = grid_points(exp)
    p_reject = float(exp["p_reject"])
    alphas = exp["alphas"] or [load_scenario(scenario_path, overrides).alpha]
    ranges, r_us = sorted({r for r, _ in points}), sorted({ru for _, ru in points})
    jobs = []  # rule by rule, so that a grid stopped early has whole tables of its first rule
    for rule in exp["relay_rules"]:
        for range_m in ranges:
            sets = [*overrides, f"obu.ivc.range_m={range_m}"]
            base = load_scenario(scenario_path, sets)
            jobs.extend((range_m, float(a), rule, sets, base) for a in alphas)
    rows = []
    for job, by_r_u in zip(jobs, _run_jobs(scenario_path, out_dir, mode, exp, jobs, r_us, point, progress),
                           strict=True):
        rows.extend(_point_row(job, r_u_m, by_r_u[r_u_m], entry, p_reject) for r_u_m in r_us)
    order = {rule: i for i, rule in enumerate(exp["relay_rules"])}
    rows.sort(key=lambda r: (order[r["rule"]], r["range_m"], r["r_u_m"], r["alpha"]))
    write_tables(out_dir, rows)
    summary = {"experiment": "propagation-grid", "p_reject": p_reject, "points": rows,
               "relay_shortening": relay_shortening(rows),
               "extended_rejected_strict": [r["folder"] for r in rows
                                            if r["rule"] == "strict" and r["extended_rejected"]],
               "paper_rejected_strict": [r["folder"] for r in rows
                                         if r["rule"] == "strict" and r["paper_rejected"]],
               "min_n": min(r["n"] for r in rows)}
    if figures:
        from simbridge.analysis import grid_figures as gf

        summary["figures"] = [gf.grid_ks(rows, out_dir / "fig_grid_ks.png", p_reject).name,
                              gf.tau95_grid(rows, out_dir / "fig4_tau95_grid.png").name]
    write_json(out_dir / "summary.json", summary)
    return summary


def _run_jobs(scenario_path: str, out_dir: Path, mode: str, exp: dict[str, Any], jobs: list[tuple],
              r_us: list[float], point: Callable[..., dict[str, Any]],
              progress: bool) -> Iterator[dict[float, dict[str, Any]]]:
    """Each job's results by r_u, in job order. A job is one run per (R, alpha, rule), long enough
    for the largest r_u; every r_u is analysed on it (r_u does not change the run). ``exp["workers"]``
    > 1 runs that many jobs at once in processes (each is a whole run with its own folder and seed)."""
    def call(job: tuple, show: bool) -> tuple[tuple, dict[str, Any]]:
        range_m, a, rule, sets, base = job
        also = {ru: out_dir / f"R{range_m:g}-ru{ru:g}" for ru in r_us[:-1]}
        return ((r_us[-1], point, scenario_path, sets, out_dir / f"R{range_m:g}-ru{r_us[-1]:g}", mode,
                 dict(exp, r_u_m=r_us[-1]), a, rule), {"base": base, "progress": show, "also_r_u": also})

    reused = ((i, _reusable(out_dir, j, r_us, dict(exp, r_u_m=r_us[-1])) if exp["reuse"] else None)
              for i, j in enumerate(jobs))
    done = {i: r for i, r in reused if r is not None}
    todo = [j for i, j in enumerate(jobs) if i not in done]
    log.info("grid: %d runs (x %d r_u), %d to run, %d reused", len(jobs), len(r_us), len(todo), len(done))
    workers = min(int(exp["workers"]), len(todo))
    if workers <= 1:
        results = (_slim(*args, **kw) for args, kw in (call(j, progress) for j in todo))
        yield from _merge(len(jobs), done, results)
        return
    from simbridge.sweep import local_pool

    with local_pool(workers) as pool:
        futures = [pool.submit(_slim, *args, **kw) for args, kw in (call(j, False) for j in todo)]
        yield from _merge(len(jobs), done, (f.result() for f in futures))


def _merge(n: int, done: dict[int, Any], results: Iterator[Any]) -> Iterator[Any]:
    for i in range(n):
        yield done[i] if i in done else next(results)


def _reusable(out_dir: Path, job: tuple, r_us: list[float],
              exp: dict[str, Any]) -> dict[float, dict[str, Any]] | None:
    """The job's earlier results if every r_u folder has a complete summary of a run of the same
    settings (``exp``: the one the run was made with)."""
    import json

    from simbridge.propagation_run import point_sets, run_sets

    range_m, a, rule, sets, base = job
    want = run_sets(point_sets(base, sets, exp, a, rule))
    folder = f"alpha-{a:g}" + ("" if rule == "relay" else f"-{rule}")
    out = {}
    for r_u_m in r_us:
        try:
            path = out_dir / f"R{range_m:g}-ru{r_u_m:g}" / folder / "summary.json"
            s = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if (not isinstance(s, dict) or run_sets(s.get("scenario_sets", [])) != want or s.get("alpha") != a
                or s.get("relay") != (rule == "relay") or s.get("r_u_m") != r_u_m
                or "transmitter_holders" not in s):
            return None
        out[r_u_m] = {"summary": s, "folder": folder}
    return out


def _slim(r_u_m: float, point: Callable[..., dict[str, Any]], *args: Any,
          **kw: Any) -> dict[float, dict[str, Any]]:
    """A job's results by r_u without their samples (all the table needs; they stay in the folders):
    ``point(*args, **kw)`` measures at ``r_u_m`` and at the r_u of its ``also_r_u``."""
    r = point(*args, **kw)
    out = {float(ru): {"summary": x["summary"], "folder": x["folder"]} for ru, x in r["also"].items()}
    out[float(r_u_m)] = {"summary": r["summary"], "folder": r["folder"]}
    return out


def _point_row(job: tuple, r_u_m: float, r: dict[str, Any],
               entry: Callable[[dict[str, Any]], dict[str, Any]], p_reject: float) -> dict[str, Any]:
    range_m, a, rule, _sets, _base = job
    row = point_row(r, entry(r), range_m, r_u_m, rule, p_reject)
    row["folder"] = f"R{range_m:g}-ru{r_u_m:g}/{row['folder']}"
    log.info("grid R = %g m, r_u = %g m, alpha = %g, %s: n = %d, KS paper %.3f (p %.2g), "
             "extended %.3f (p %.2g)", range_m, r_u_m, a, rule, row["n"], row["ks_paper"],
             row["p_paper"], row["ks_extended"], row["p_extended"])
    return row


def relay_tau95_estimate(*, r_u_m: float, range_m: float, lambda_tr_per_m: float, v_tr_mps: float,
                         q: float = 0.95, n: int = 200_000, seed: int = 0) -> float:
    """tau_q with relays in an idealised model (semi-analytic: a Monte-Carlo of a closed model).

    Eq. 7 is tau = (r_u - 2R + E) / v_tr with E ~ Exp(lambda_tr) (the first transmitter's
    distance). With relays, the first carrier hands the message on, through a vehicle of the
    origin's carriageway within R of both, to the transmitter ahead of it if their gap is at most
    2R, and so on: assuming every such bridge is made in time (the bridging vehicles pass at the
    relative speed 2 v_tr), the message jumps to the front of the run of transmitters ahead
    whose gaps are all <= 2R, a run of length L. The first gap is E + E' (E' ~ Exp(lambda_tr):
    the transmitter ahead passed the origin's range before the generation), the others are
    Exp(lambda_tr). So tau = max(0, r_u - 2R + E - L) / v_tr: a lower bound for tau.
    """
    rng = np.random.default_rng(seed)
    e = rng.exponential(1.0 / lambda_tr_per_m, n)
    first = e + rng.exponential(1.0 / lambda_tr_per_m, n)  # carrier to the transmitter ahead
    open_ = first <= 2.0 * range_m
    run = np.where(open_, first, 0.0)
    need = r_u_m - 2.0 * range_m + e  # the distance still to carry without relays
    open_ &= run < need
    while open_.any():  # add gaps until the first one longer than 2R, or until the target is reached
        g = rng.exponential(1.0 / lambda_tr_per_m, int(open_.sum()))
        short = g <= 2.0 * range_m
        idx = np.flatnonzero(open_)
        run[idx[short]] += g[short]
        open_[idx[~short]] = False
        open_ &= run < need
    tau = np.maximum(0.0, need - run) / v_tr_mps
    return float(np.quantile(tau, q))


def relay_shortening(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (R, r_u, alpha) with both rules: tau_0.95 with relays over tau_0.95 without, and the
    idealised estimate of the same ratio (``relay_tau95_estimate`` over eq. 9 at the measured
    traffic of the strict run)."""
    by = {(r["range_m"], r["r_u_m"], r["alpha"], r["rule"]): r for r in rows}
    out = []
    for (rng, ru, a, rule), r in sorted(by.items()):
        other = by.get((rng, ru, a, "relay"))
        if rule != "strict" or other is None:
            continue
        ts, tr = r["tau95_measured_s"], other["tau95_measured_s"]
        est = {}
        if "rho_tr_per_km" in r:
            law = {"r_u_m": ru, "range_m": rng, "lambda_tr_per_m": a * r["rho_tr_per_km"] / 1000.0,
                   "v_tr_mps": r["v_tr_kmh"] / 3.6}
            est = {"tau95_relay_estimate_s": relay_tau95_estimate(**law),
                   "tau95_eq9_s": pl.analytic_quantile(0.95, **law)}
            est["ratio_estimate"] = est["tau95_relay_estimate_s"] / est["tau95_eq9_s"]
        out.append({"range_m": rng, "r_u_m": ru, "alpha": a, "tau95_strict_s": ts, "tau95_relay_s": tr,
                    "ratio": tr / ts if ts and math.isfinite(ts) and math.isfinite(tr) else math.nan, **est})
    return out


def write_tables(out_dir: Path, rows: list[dict[str, Any]]) -> list[Path]:
    import csv

    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "grid.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=[*COLUMNS, "folder"])
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in (*COLUMNS, "folder")})
    lines = ["| R [m] | r_u [m] | alpha | rule | n | KS paper | p paper | KS extended | p extended "
             "| tau_0.95 meas. / eq. 9 / (7') [s] |", "|" + " --- |" * 10]
    for r in rows:
        lines.append(f"| {r['range_m']:g} | {r['r_u_m']:g} | {100 * r['alpha']:g} % | {r['rule']} | {r['n']} "
                     f"| {r['ks_paper']:.3f} | {_p(r['p_paper'])} | {r['ks_extended']:.3f} "
                     f"| {_p(r['p_extended'])} | {r['tau95_measured_s']:.0f} / {r['tau95_paper_s']:.0f} / "
                     f"{r['tau95_extended_s']:.0f} |")
    md = out_dir / "grid.md"
    md.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return [csv_path, md]


def _p(p: float) -> str:
    return "< 1e-4" if p < 1e-4 else f"{p:.3g}"
