"""The propagation experiment of paper section 3 (``[experiment] kind = "propagation"``): one run
per equipment rate and relay rule, each analysed against the paper's law and the extended law
(``simbridge/analysis/propagation.py``); ``propagation_point`` is also the grid's point
(``simbridge/grid.py``)."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

from obu.core.config import ConfigError
from simbridge.modes import result_info, run_mode

log = logging.getLogger(__name__)

# one run per relay rule and alpha: "strict" ([obu.ivc] relay = false), "relay" (true)
RELAY_RULES = {"strict": False, "relay": True}


def propagation_duration_s(scenario: Any, alpha: float, exp: dict[str, Any]) -> float:
    """Run length for ``min_messages`` observable dummy messages at ``alpha`` (x 1.25 for the
    Poisson spread), plus the warm-up and the analytic horizon at the estimated traffic."""
    from simbridge.analysis.propagation import analytic_quantile

    t = scenario.traffic
    lanes = t.road.lanes
    inflow = list(t.inflow_veh_h_lane)[: t.road.carriageways]
    rate_per_s = sum(q * lanes for q in inflow) * alpha / 3600.0
    if rate_per_s <= 0:
        raise ConfigError("propagation: no inflow, no messages")
    v = float(exp["v_tr_estimate_kmh"]) / 3.6
    rho = min(inflow) * lanes / 3600.0 / v
    cfg = scenario.obu_config()
    horizon = analytic_quantile(float(exp["horizon_q"]), r_u_m=float(exp["r_u_m"]), range_m=cfg.range_m,
                                v_tr_mps=v, lambda_tr_per_m=alpha * rho)
    d = float(exp["warmup_s"]) + 1.25 * int(exp["min_messages"]) / rate_per_s + 1.2 * horizon
    step = scenario.record_interval_s * max(1, round(10.0 / scenario.record_interval_s))
    return math.ceil(d / step) * step


def run_propagation(scenario_path: str, overrides: list[str], out_dir: Path, mode: str, exp: dict[str, Any],
                    *, progress: bool = True, figures: bool = True) -> dict[str, Any]:
    """One run per alpha and relay rule (``alpha-<a>/`` for relay = true, ``alpha-<a>-strict/``
    for false). Per alpha the summary keeps today's keys (``ks``, ``any_holder``, ...) from the
    relay run (the only rule's run if one), and adds per rule (``strict``, ``relay``) the laws'
    KS tests of the transmitter holders (``rule_entry``)."""
    from simbridge.analysis.runfolder import write_json
    from simbridge.scenario import load_scenario

    base = load_scenario(scenario_path, overrides)
    cfg = base.obu_config()
    if cfg.dummy_at_x_m is None:
        raise ConfigError("propagation experiment needs [obu.detector] dummy_at_x_m")
    alphas = exp["alphas"] or [base.alpha]
    rules = list(exp["relay_rules"])
    main_rule = "relay" if "relay" in rules else rules[0]
    results = []
    per_alpha: dict[str, Any] = {}
    for a in alphas:
        by_rule = {rule: propagation_point(scenario_path, overrides, out_dir, mode, exp, float(a), rule,
                                           base=base, progress=progress) for rule in rules}
        results.append(by_rule[main_rule])
        entry = dict(by_rule[main_rule]["summary"])
        entry["relay_rule_of_these_keys"] = main_rule
        for rule, r in by_rule.items():
            entry[rule] = rule_entry(r)
        per_alpha[f"{a:g}"] = entry
    summary = {
        "experiment": "propagation", "r_u_m": float(exp["r_u_m"]), "range_m": cfg.range_m,
        "cycle_s": cfg.cycle_s, "dummy_at_x_m": cfg.dummy_at_x_m, "ks_target": float(exp["ks_target"]),
        "all_ks_within_target": all(s["ks_within_target"] for s in per_alpha.values()),
        "min_messages": int(exp["min_messages"]),
        "all_n_at_least_min_messages": all(s["n"] >= int(exp["min_messages"]) for s in per_alpha.values()),
        "relay_rules": rules,
        "alphas": per_alpha,
        "rule": ("tau = first time t >= t_store at which a vehicle that stored the message is within R of "
                 "the point r_u upstream (origin carriageway) of the generation point, minus the generation "
                 "time; positions from the trajectories (linear interpolation). Only messages generated "
                 "after warmup_s and at least horizon_s (analytic horizon_q quantile) before the end are "
                 "used; those not available within horizon_s count as tau > horizon_s. Per relay rule "
                 "(strict, relay) the holders are the origin and every opposite-carriageway holder."),
    }
    if figures:
        from simbridge.analysis import figures as fg

        summary["figures"] = [fg.propagation_cdfs(results, out_dir / "fig4_tau_cdf.png").name,
                              fg.tau95_sensitivity(out_dir / "fig4_tau95_sensitivity.png").name]
    write_json(out_dir / "summary.json", summary)
    return summary


def point_sets(base: Any, overrides: list[str], exp: dict[str, Any], alpha: float, rule: str) -> list[str]:
    """The scenario overrides of one point's run: the caller's, then alpha, the rule and the length."""
    extra = [f"equipment.alpha={alpha}", f"obu.ivc.relay={'true' if RELAY_RULES[rule] else 'false'}"]
    if exp["auto_duration"]:
        extra.append(f"traffic.duration_s={propagation_duration_s(base, alpha, exp)}")
    return [*overrides, *extra]


def run_sets(sets: list[str]) -> list[str]:
    """The overrides that can change a run (``experiment.*`` only says what to run and measure)."""
    return [s for s in sets if not s.strip().startswith("experiment.")]


def propagation_point(scenario_path: str, overrides: list[str], out_dir: Path, mode: str, exp: dict[str, Any],
                      alpha: float, rule: str, *, base: Any = None, progress: bool = False,
                      also_r_u: dict[float, Path] | None = None) -> dict[str, Any]:
    """Run and analyse one (alpha, relay rule) in ``out_dir/alpha-<a>[-strict]/``.

    ``also_r_u``: further user distances, each analysed on the same run (r_u does not change the
    run, only what is measured on it; ``exp["r_u_m"]`` must be the largest, since it sets the run's
    length) into ``<dir>/alpha-<a>[-strict]/``; their results in ``r["also"]`` by r_u."""
    from simbridge.analysis.runfolder import load_run
    from simbridge.scenario import load_scenario

    base = base if base is not None else load_scenario(scenario_path, overrides)
    sets = point_sets(base, overrides, exp, alpha, rule)
    sc = load_scenario(scenario_path, sets)
    name = f"alpha-{alpha:g}" + ("" if rule == "relay" else f"-{rule}")
    sub = out_dir / name
    log.info("propagation: alpha = %g, relay rule %s, %.0f s simulated, mode %s -> %s", alpha, rule,
             sc.traffic.duration_s, mode, sub)
    info = result_info(run_mode(mode, sc, sub, progress=progress), mode)
    run = load_run(sub)
    r = _analyse_point(run, sub, sc, exp, alpha, info, sets)
    r["also"] = {}
    for r_u_m, d in (also_r_u or {}).items():
        if r_u_m > float(exp["r_u_m"]):
            raise ConfigError(f"propagation: r_u = {r_u_m} longer than the run's {exp['r_u_m']}")
        r["also"][r_u_m] = _analyse_point(run, d / name, sc, dict(exp, r_u_m=r_u_m), alpha, info, sets,
                                          run_folder=str(sub))
    return r


def _analyse_point(run: Any, sub: Path, sc: Any, exp: dict[str, Any], alpha: float, info: dict[str, Any],
                   sets: list[str], run_folder: str | None = None) -> dict[str, Any]:
    from simbridge.analysis.channel_load import load_of_run
    from simbridge.analysis.propagation import analyse_propagation

    cfg = sc.obu_config()
    r = analyse_propagation(run.traj, run.logs, r_u_m=float(exp["r_u_m"]), range_m=cfg.range_m,
                            alpha=alpha, road_length_m=sc.road.length_m,
                            warmup_s=float(exp["warmup_s"]), max_age_s=cfg.max_age_s,
                            horizon_q=float(exp["horizon_q"]), compare_laws=True,
                            speed_kind=str(exp["speed_kind"]), relay=cfg.relay)
    r["summary"].update(run=info, duration_s=sc.traffic.duration_s, relay=cfg.relay, scenario_sets=sets,
                        channel_load=load_of_run(run, sc))
    if run_folder is not None:  # analysed on another point's run
        r["summary"]["run_folder"] = run_folder
    r["summary"]["ks_within_target"] = r["summary"]["ks"] <= float(exp["ks_target"])
    r["folder"] = sub.name
    write_json_summary(sub, r)
    return r


def write_json_summary(sub: Path, r: dict[str, Any]) -> None:
    """A point's ``summary.json`` and ``tau_samples.csv``."""
    from simbridge.analysis.runfolder import write_json

    sub.mkdir(parents=True, exist_ok=True)
    write_json(sub / "summary.json", r["summary"])
    _write_taus(sub / "tau_samples.csv", r)


def rule_entry(r: dict[str, Any]) -> dict[str, Any]:
    """One relay rule's numbers: tau of the transmitter holders (origin and every
    opposite-carriageway holder) against the paper's law and the extended law."""
    s = r["summary"]
    t = s["transmitter_holders"]
    return {"folder": r["folder"], "relay": s["relay"], "holders": t["rule"], "n": s["n"],
            **{k: t[k] for k in ("ks_paper", "p_paper", "ks_extended", "p_extended", "tau95_measured_s",
                                 "tau_mean_measured_s", "n_censored_at_horizon",
                                 "fraction_faster_than_direct")},
            "tau95_paper_s": s["tau95_predicted_s"], "tau95_extended_s": s["tau95_extended_s"],
            "holdings_reconstruction_mismatches": s["holdings_reconstruction_mismatches"]}


def _write_taus(path: Path, r: dict[str, Any]) -> Path:
    """The numbers behind Fig. 4 left: one row per observable message (inf: not within the horizon)."""
    import csv

    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["origin_id", "seq", "carriageway", "t_gen_s", "x_gen_m", "tau_direct_s", "tau_any_s",
                    "tau_transmitters_s"])
        for g, t1, t2, t3 in zip(r["kept"], r["taus_s"], r["taus_any_s"], r["taus_tr_s"], strict=True):
            w.writerow([g.key[0], g.key[1], g.carriageway, g.t_s, g.x_m, t1, t2, t3])
    return path


# --- command line -----------------------------------------------------------------------------
