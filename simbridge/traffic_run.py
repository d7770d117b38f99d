"""``simbridge traffic SCENARIO.toml --out DIR [--set k=v ...]``: the traffic alone, recorded.

Writes ``DIR/trajectories.parquet``, ``DIR/run.json``, ``DIR/spacetime.png`` and
``DIR/summary.json`` (delivered inflow per carriageway against the demand, measured front speeds).
``run_traffic(scenario, out_dir)`` does the same for callers in Python.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from obu.core.config import ConfigError
from simbridge.analysis.fronts import FrontLine, estimate_fronts
from simbridge.analysis.runfolder import make_run_folder
from simbridge.analysis.spacetime import plot_spacetime
from simbridge.recorder import TrajectoryRecorder, read_trajectories, trajectory_arrays, write_run_json
from simbridge.scenario import Scenario, load_scenario
from simbridge.traffic.backend import TrafficBackend
from simbridge.trafficsource import open_traffic

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrafficRunResult:
    out_dir: Path
    trajectories: Path
    run_json: Path
    figure: Path
    summary_path: Path
    summary: dict[str, Any]


def _line_summary(line: FrontLine | None) -> dict[str, Any] | None:
    if line is None:
        return None
    return {"c_kmh": round(line.c_kmh, 3), "c_driving_kmh": round(line.c_driving_mps * 3.6, 3),
            "n_points": line.n_points, "rms_m": round(line.rms_m, 2),
            "t_s": [round(float(line.t_s.min()), 2), round(float(line.t_s.max()), 2)]}


def ground_truth_fronts(traj: dict[str, np.ndarray], carriageways: int
                       ) -> tuple[list[dict[str, Any]], list[FrontLine]]:
    """The estimator's front lines per carriageway: (summaries for summary.json, the lines)."""
    summaries: list[dict[str, Any]] = []
    lines: list[FrontLine] = []
    for cw in range(carriageways):
        fr = estimate_fronts(traj, cw)
        lines.extend(ln for ln in (fr.upstream, fr.downstream) if ln is not None)
        summaries.append({"carriageway": cw, "upstream_front": _line_summary(fr.upstream),
                          "downstream_front": _line_summary(fr.downstream)})
    return summaries, lines


def spacetime_figure(traj: dict[str, np.ndarray], scenario: Scenario, path: str | Path,
                     lines: list[FrontLine]) -> Path:
    """The speed field of all vehicles with equipped trajectories and the ground-truth fronts."""
    return plot_spacetime(traj, path, length_m=scenario.road.length_m, front_lines=lines,
                          title=f"{scenario.name}: speed of all vehicles, equipped trajectories in black")


def engine_totals(engine: TrafficBackend) -> dict[str, Any]:
    """What the summary needs from the traffic, read before it is closed."""
    return {"t_end_s": engine.t_s, "vehicles_entered": engine.vehicles_entered,
            "inflow": engine.delivered_inflow(), "stats": engine.stats()}


def summarize(scenario: Scenario, totals: dict[str, Any], traj: dict[str, np.ndarray]
              ) -> tuple[dict[str, Any], list[FrontLine]]:
    """Delivered inflow vs demand and front speeds per carriageway (``totals``: ``engine_totals``)."""
    cfg = scenario.traffic
    hours = totals["t_end_s"] / 3600.0
    inflow = totals["inflow"]
    lanes = cfg.road.lanes
    out: dict[str, Any] = {"scenario": scenario.name, "seed": scenario.seed, "backend": cfg.backend,
                           "t_end_s": totals["t_end_s"], "vehicles_entered": totals["vehicles_entered"],
                           **totals["stats"], "carriageways": []}
    fronts, lines = ground_truth_fronts(traj, cfg.road.carriageways)
    for cw in range(cfg.road.carriageways):
        m = traj["carriageway"] == cw
        entered = inflow["entered"][cw]
        demand = inflow["demand"][cw]
        out["carriageways"].append({
            "carriageway": cw,
            "demand_veh_h_lane": round(demand / hours / lanes, 2) if hours > 0 else 0.0,
            "delivered_veh_h_lane": round(entered / hours / lanes, 2) if hours > 0 else 0.0,
            "delivered_fraction": round(entered / demand, 4) if demand > 0 else None,
            "mean_speed_kmh": round(float(traj["v_mps"][m].mean() * 3.6), 2) if m.any() else None,
            "upstream_front": fronts[cw]["upstream_front"],
            "downstream_front": fronts[cw]["downstream_front"],
        })
    return out, lines


def run_traffic(scenario: Scenario, out_dir: str | Path, *, progress: bool = True) -> TrafficRunResult:
    """Run the traffic of ``scenario`` for its duration, record it and write figure and summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run_json = write_run_json(out, scenario, {"mode": "traffic"})
    engine = open_traffic(scenario)
    n_steps = round(scenario.traffic.duration_s / engine.dt_s)
    try:
        with TrajectoryRecorder(out, scenario.record_interval_s) as rec, Progress(
                TextColumn("traffic {task.fields[t]:>7.1f} s"), BarColumn(),
                TextColumn("{task.fields[n]} veh"), TimeRemainingColumn(), disable=not progress) as bar:
            task = bar.add_task("traffic", total=n_steps, t=0.0, n=0)
            rec.maybe_record(engine.snapshot())
            for i in range(n_steps):
                engine.step()
                rec.maybe_record(engine.snapshot())
                if i % 200 == 199 or i == n_steps - 1:
                    bar.update(task, completed=i + 1, t=engine.t_s, n=engine.n_vehicles)
        totals = engine_totals(engine)
    finally:
        engine.close()
    traj = trajectory_arrays(read_trajectories(out))
    summary, lines = summarize(scenario, totals, traj)
    fig = spacetime_figure(traj, scenario, out / "spacetime.png", lines)
    summary_path = out / "summary.json"
    summary_path.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    log.info("traffic run written to %s", out)
    return TrafficRunResult(out_dir=out, trajectories=rec.path, run_json=run_json, figure=fig,
                            summary_path=summary_path, summary=summary)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario TOML file (or a name in config/scenarios/)")
    parser.add_argument("--out", required=True, help="run folder to write")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a scenario value (repeatable), e.g. --set traffic.duration_s=600")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main_traffic(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario, args.overrides)
        make_run_folder(args.out)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    result = run_traffic(scenario, args.out, progress=not args.no_progress)
    for cw in result.summary["carriageways"]:
        up, down = cw["upstream_front"], cw["downstream_front"]
        log.info("carriageway %d: delivered %.0f of %.0f veh/h/lane; fronts up %s, down %s km/h",
                 cw["carriageway"], cw["delivered_veh_h_lane"], cw["demand_veh_h_lane"],
                 up and up["c_kmh"], down and down["c_kmh"])
    return 0
