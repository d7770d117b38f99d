"""``simbridge run SCENARIO.toml --out DIR``: run a scenario in one mode, then evaluate the run folder.

The scenario's ``[experiment]`` section says what to evaluate (``kind``):

- ``"paper"`` (default): the jam-front scenario of paper section 4: ``summary.json`` (first warning
  distance, final prediction errors, message counts) and the figures ``fig3_spacetime_messages.png``,
  ``fig5_prediction_snapshots_{upstream,downstream}.png``, ``fig6_prediction_errors.png``;
- ``"propagation"``: the message propagation of paper section 3, one run per equipment rate in
  ``alphas`` (sub-folders ``alpha-<a>/``), each long enough for ``min_messages`` observable dummy
  messages when ``auto_duration`` is true; ``summary.json`` with KS distance, tau_0.95 and mean tau
  per alpha, figures ``fig4_tau_cdf.png`` and ``fig4_tau95_sensitivity.png``;
- ``"propagation-grid"``: the propagation point for every R in ``grid_range_m``, r_u in
  ``grid_r_u_m``, alpha in ``alphas`` and relay rule in ``relay_rules`` (``simbridge/grid.py``);
- ``"none"``: only the run folder.

Modes: ``inprocess`` (``simbridge/inprocess.py``), ``process`` and ``fleet`` (``simbridge/cosim/``).
The default is ``[experiment] mode``, else ``process`` when the co-simulation is available.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from pathlib import Path
from typing import Any

from obu.cli import port_number
from obu.core.config import ConfigError
from simbridge.modes import MODES, result_info, run_mode
from simbridge.propagation_run import RELAY_RULES, propagation_point, rule_entry, run_propagation

log = logging.getLogger(__name__)

KINDS = ("paper", "propagation", "propagation-grid", "none")

# [experiment] keys and their defaults
EXPERIMENT_DEFAULTS: dict[str, Any] = {
    "kind": "paper",
    "mode": None,
    # paper
    "considered_vid": None,
    "final_t_s": 30.0,
    "max_t_s": 600.0,
    # propagation
    "r_u_m": 1000.0,
    "alphas": None,  # None: the scenario's [equipment] alpha only
    "min_messages": 300,
    "auto_duration": True,
    "warmup_s": 600.0,
    "horizon_q": 0.995,
    "v_tr_estimate_kmh": 85.0,  # only to size the run; the law uses the measured v_tr
    "ks_target": 0.08,
    # one run per relay rule and alpha: "strict" ([obu.ivc] relay = false), "relay" (true)
    "relay_rules": ["strict", "relay"],
    "speed_kind": "passage",  # the extended law's speed sample (extended_law.SPEED_KINDS)
    # propagation-grid (simbridge/grid.py): every R x r_u x alpha x relay rule
    "grid_range_m": [150.0, 400.0],
    "grid_r_u_m": [1000.0, 2000.0],
    "p_reject": 0.005,
    "workers": 1,  # points run at once (processes); the grid's points are independent
    "reuse": False,  # a grid point whose folder has a summary of the same settings is not run again
}


def experiment_settings(scenario: Any) -> dict[str, Any]:
    """``[experiment]`` merged over the defaults; unknown keys and bad values are ConfigErrors."""
    raw = scenario.section("experiment")
    unknown = sorted(set(raw) - set(EXPERIMENT_DEFAULTS))
    if unknown:
        raise ConfigError(f"[experiment] unknown keys {unknown}; known: {sorted(EXPERIMENT_DEFAULTS)}")
    exp = dict(EXPERIMENT_DEFAULTS, **raw)
    if exp["kind"] not in KINDS:
        raise ConfigError(f"[experiment] kind = {exp['kind']!r}: use one of {', '.join(KINDS)}")
    if exp["mode"] is not None and exp["mode"] not in MODES:
        raise ConfigError(f"[experiment] mode = {exp['mode']!r}: use one of {', '.join(MODES)}")
    for key in ("final_t_s", "max_t_s", "r_u_m", "warmup_s", "v_tr_estimate_kmh", "ks_target"):
        v = exp[key]
        if not _is_number(v) or v < 0:
            raise ConfigError(f"[experiment] {key} = {v!r} is not a non-negative number")
    if not _is_number(exp["horizon_q"]) or not 0.5 < exp["horizon_q"] < 1.0:
        raise ConfigError(f"[experiment] horizon_q = {exp['horizon_q']!r} is not a number in (0.5, 1)")
    if not _is_number(exp["p_reject"]) or not 0.0 < exp["p_reject"] < 1.0:
        raise ConfigError(f"[experiment] p_reject = {exp['p_reject']!r} is not a number in (0, 1)")
    if not _is_int(exp["min_messages"], lo=1):
        raise ConfigError(f"[experiment] min_messages = {exp['min_messages']!r} is not an integer >= 1")
    if exp["considered_vid"] is not None and not _is_int(exp["considered_vid"], lo=0):
        raise ConfigError(f"[experiment] considered_vid = {exp['considered_vid']!r} is not a vehicle id")
    rules = exp["relay_rules"]
    if (not isinstance(rules, list) or not rules or not all(isinstance(r, str) for r in rules)
            or len(set(rules)) != len(rules) or any(r not in RELAY_RULES for r in rules)):
        raise ConfigError(f"[experiment] relay_rules = {rules!r}: a list of distinct {sorted(RELAY_RULES)}")
    w = exp["workers"]
    if isinstance(w, bool) or not isinstance(w, int) or not 1 <= w <= 64:
        raise ConfigError(f"[experiment] workers = {w!r} is not an integer in [1, 64]")
    for key in ("reuse", "auto_duration"):
        if not isinstance(exp[key], bool):
            raise ConfigError(f"[experiment] {key} = {exp[key]!r} is not true or false")
    if exp["speed_kind"] not in ("passage", "instant"):
        raise ConfigError(f"[experiment] speed_kind = {exp['speed_kind']!r}: use passage or instant")
    if exp["alphas"] is not None:
        a = exp["alphas"]
        if not isinstance(a, list) or not a or any(
                isinstance(x, bool) or not isinstance(x, int | float) or not 0 < x <= 1 for x in a):
            raise ConfigError(f"[experiment] alphas = {a!r} is not a list of numbers in (0, 1]")
    return exp


def check_run_inputs(scenario: Any) -> None:
    """What a run reads besides the scenario, checked before it touches its folder (a folder of an
    earlier run keeps its files when this fails): the OBUs' config and CAN layout (the DBC files,
    the speed message) and the ``[cosim]`` section, which the in-process mode does not use."""
    from obu.wire.canframes import ObuOutputEncoder, VehicleInputDecoder, load_dbc
    from simbridge.cosim.settings import CosimSettings

    config = scenario.obu_config()
    db = load_dbc(config.dbc_path)
    VehicleInputDecoder.from_config(config, db)
    ObuOutputEncoder(db)
    cosim = CosimSettings.from_tree(scenario.section("cosim"))
    if cosim.control_key_file and Path(cosim.control_key_file).exists():
        from obu.io.control_key import ControlKeyError, read_key

        try:
            if read_key(cosim.control_key_file).role:  # (a node's or router's: ensure_key's words)
                raise ControlKeyError(f"{cosim.control_key_file}: holds a member's key, not the run's")
        except ControlKeyError as exc:
            raise ConfigError(f"[cosim] control_key_file: {exc}") from exc


def _is_number(v: Any) -> bool:
    """A finite TOML number (a bool is none)."""
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def _is_int(v: Any, *, lo: int) -> bool:
    return not isinstance(v, bool) and isinstance(v, int) and v >= lo


def default_mode() -> str:
    try:
        from simbridge import cosim
    except ImportError:
        return "inprocess"
    return "process" if hasattr(cosim, "run_process") else "inprocess"


# --- paper scenario ---------------------------------------------------------------------------


def evaluate_paper(out_dir: Path, scenario: Any, exp: dict[str, Any], core_counters: dict | None = None,
                   *, figures: bool = True) -> dict[str, Any]:
    """summary.json and figures of a jam-front run folder."""
    from simbridge.analysis.paper import analyse_paper
    from simbridge.analysis.predictor_eval import prediction_error_summary
    from simbridge.analysis.runfolder import load_run, write_json

    run = load_run(out_dir)
    cfg = scenario.obu_config()
    res = analyse_paper(run.traj, run.logs, max_age_s=cfg.max_age_s, considered_vid=exp["considered_vid"],
                        final_t_s=float(exp["final_t_s"]), max_t_s=float(exp["max_t_s"]),
                        core_counters=core_counters or run.run_info.get("counters"), relay=cfg.relay)
    summary = dict(res.summary)
    summary["prediction_error"] = prediction_error_summary(res.errors, cfg.method)
    summary["unreadable_event_lines"] = sum(run.bad_lines.values())
    summary["tables"] = [p.name for p in write_paper_tables(out_dir, res)]
    summary["snapshots"] = snapshot_data(res)
    from simbridge.analysis.channel_load import load_of_run
    from simbridge.traffic_run import ground_truth_fronts, spacetime_figure

    summary["ground_truth_fronts"], lines = ground_truth_fronts(run.traj, scenario.road.carriageways)
    summary["channel_load"] = load_of_run(run, scenario)
    from simbridge.security import security_counts  # the gates' counters, the same in every mode

    summary["security_counters"] = security_counts(out_dir, core_counters or run.run_info.get("counters"))
    if scenario.section("attack"):  # the attacker scenario (docs/v2x.md): injections, phantom predictions
        from simbridge.analysis.attack import attack_summary_of
        summary["attack"] = attack_summary_of(out_dir, run.logs)
    if figures:
        from simbridge.analysis import figures as fg
        from simbridge.analysis.paper import FRONT_NAMES

        paths = [spacetime_figure(run.traj, scenario, out_dir / "spacetime.png", lines),
                 fg.spacetime_messages(res, out_dir / "fig3_spacetime_messages.png")]
        for front in (1, 2):
            paths.append(fg.prediction_snapshots(
                res, out_dir / f"fig5_prediction_snapshots_{FRONT_NAMES[front]}.png", front))
        paths.append(fg.error_panels(res, out_dir / "fig6_prediction_errors.png"))
        summary["figures"] = [p.name for p in paths]
    write_json(out_dir / "summary.json", summary)
    return summary


def snapshot_data(res: Any) -> dict[str, list[dict[str, Any]]]:
    """The numbers behind Fig. 5: the two predictions shown per front type."""
    from simbridge.analysis.figures import pick_snapshots
    from simbridge.analysis.paper import FRONT_NAMES

    out: dict[str, list[dict[str, Any]]] = {}
    for front in (1, 2):
        errs = {e.t_pr_s: e for e in res.errors if e.vid == res.considered_vid and e.front == front}
        rows = []
        for p in pick_snapshots(res, front):
            e = errs.get(p.t_s)
            rows.append({"t_pr_s": p.t_s, "n_messages": p.n_messages, "keys": [list(k) for k in p.keys],
                         "x_ref_m": p.x_ref_m, "t_ref_s": p.t_ref_s, "c_mps": p.c_mps,
                         "e_m": None if e is None else e.e_m,
                         "t_remaining_s": None if e is None else e.t_remaining_s})
        out[FRONT_NAMES[front]] = rows
    return out


def write_paper_tables(out_dir: Path, res: Any) -> list[Path]:
    """The numbers behind Fig. 3 and Fig. 6 as CSV files."""
    import csv

    p6 = out_dir / "fig6_prediction_errors.csv"
    with p6.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["vid", "front", "t_pr_s", "t_fr_s", "e_m", "d_m", "t_remaining_s", "n_messages"])
        for e in res.errors:
            w.writerow([e.vid, e.front, e.t_pr_s, e.t_fr_s, e.e_m, e.d_m, e.t_remaining_s, e.n_messages])
    p3 = out_dir / "fig3_messages.csv"
    rx = {h.key: h for h in res.holdings.holds if h.vid == res.considered_vid and h.sender is not None}
    jam = sorted((k for k, m in res.holdings.messages.items() if m.front in (1, 2)),
                 key=lambda k: (res.holdings.messages[k].t_s, k))
    with p3.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["number", "origin_id", "seq", "front", "carriageway", "t_gen_s", "x_gen_m",
                    "considered_vid", "t_received_s", "sender_id"])
        for i, k in enumerate(jam, start=1):
            m, h = res.holdings.messages[k], rx.get(k)
            w.writerow([i, k[0], k[1], m.front, m.carriageway, m.t_s, m.x_m, res.considered_vid,
                        "" if h is None else h.t_s, "" if h is None else h.sender])
    return [p3, p6]


# --- propagation ------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (config/scenarios/*.toml)")
    p.add_argument("--out", required=True, type=Path, help="run folder to write")
    p.add_argument("--mode", choices=MODES, help="run mode (default: [experiment] mode, else process)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario override, e.g. --set obu.ivc.range_m=300 --set experiment.r_u_m=1500")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="summary.json only")
    p.add_argument("--view", action="store_true",
                   help="serve a live web view of the run on 127.0.0.1 (the URL is printed)")
    p.add_argument("--view-port", type=port_number, default=0, help="the view's port (default: a free one)")
    p.add_argument("--view-keep", type=float, default=0.0, metavar="S",
                   help="keep serving the view S seconds after the run (-1: until Ctrl-C)")


def _start_view(args: argparse.Namespace, scenario: Any, out: Path) -> Any:
    if not getattr(args, "view", False):
        return None
    from simbridge.view import LiveView

    try:
        view = LiveView(scenario, out, port=args.view_port)
    except OSError as exc:  # the port is taken, or not ours to bind
        raise ConfigError(f"--view: cannot listen on 127.0.0.1:{args.view_port}: {exc}") from exc
    print(f"live view: {view.start()}", flush=True)
    return view


def _stop_view(view: Any, keep_s: float) -> None:
    if view is None:
        return
    from simbridge.view import hold

    if keep_s:
        log.info("the run is done; the view stays up %s", "until Ctrl-C" if keep_s < 0 else f"{keep_s:g} s")
        hold(None if keep_s < 0 else keep_s)
    view.stop()


def main_run(args: argparse.Namespace) -> int:
    from simbridge.cosim.hosts import CosimError
    from simbridge.scenario import load_scenario

    t0 = time.perf_counter()
    try:
        scenario = load_scenario(args.scenario, args.set)
        exp = experiment_settings(scenario)
        mode = args.mode or exp["mode"] or default_mode()
        check_run_inputs(scenario)
        from simbridge.analysis.runfolder import make_run_folder

        out = make_run_folder(args.out)
        progress = not args.no_progress
        if exp["kind"] in ("propagation", "propagation-grid") and getattr(args, "view", False):
            log.warning("--view: not for propagation experiments (several runs); no view")
        if exp["kind"] == "propagation-grid":
            from simbridge.grid import run_grid

            summary = run_grid(args.scenario, args.set, out, mode, exp, point=propagation_point,
                               entry=rule_entry, progress=progress, figures=not args.no_figures)
        elif exp["kind"] == "propagation":
            summary = run_propagation(args.scenario, args.set, out, mode, exp, progress=progress,
                                      figures=not args.no_figures)
            for a, s in summary["alphas"].items():
                log.info("alpha %s: n = %d, KS = %.3f, tau95 measured %.1f s / predicted %.1f s", a, s["n"],
                         s["ks"], s["tau95_measured_s"], s["tau95_predicted_s"])
                for rule in summary["relay_rules"]:
                    e = s[rule]
                    log.info("  %s: n = %d, KS paper %.3f (p %.2g), KS extended %.3f (p %.2g), tau95 %.1f s",
                             rule, e["n"], e["ks_paper"], e["p_paper"], e["ks_extended"], e["p_extended"],
                             e["tau95_measured_s"])
        else:
            view = _start_view(args, scenario, out)
            try:
                result = run_mode(mode, scenario, out, progress=progress,
                                  observer=view.observer if view is not None else None)
            except BaseException:
                _stop_view(view, 0.0)
                raise
            if exp["kind"] == "paper":
                summary = evaluate_paper(out, scenario, exp, getattr(result, "counters", None),
                                         figures=not args.no_figures)
                summary["run"] = result_info(result, mode)
                from simbridge.analysis.runfolder import write_json

                write_json(out / "summary.json", summary)
                fw = summary["first_warning"]["distance_m"]
                log.info("first warning distance: median %s m over %d vehicles", fw.get("median"), fw["n"])
            _stop_view(view, args.view_keep)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        log.error("%s", exc)
        return 2
    except CosimError as exc:  # the co-simulation ended early (its faults are in cosim.json)
        log.error("%s", exc)
        return 1
    log.info("done in %.1f s: %s", time.perf_counter() - t0, args.out)
    return 0
