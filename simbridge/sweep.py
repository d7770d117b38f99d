"""``simbridge sweep SCENARIO.toml --grid KEY=V1,V2 [--grid ...] --out DIR``: threshold tuning.

Every combination of the grid values is one run (``DIR/c<NNN>/``, a process pool of ``--jobs``
workers, default 2: both cores). Per combination, over all equipped vehicles:

- detections matched to the ground-truth fronts of ``simbridge/analysis/fronts.py`` (fitted over
  all vehicles of the carriageway, over the time span of its points): hits, false alarms per
  vehicle-hour, missed fronts, mean detection offset in time and space (``analysis/matching.py``);
- the prediction error e for remaining time T in the bands of ``summary.json``'s
  ``prediction_error`` ([0, 30), [30, 60), [60, 120), [120, 300] s; ``errors.T_BANDS_S``):
  mean, median and p95 of |e| and n, both front types pooled.

Writes ``DIR/sweep.csv`` (also printed as a rich table) and ``DIR/sweep.png``.

``--scheduler tcp://HOST:PORT`` submits the runs to a Dask distributed cluster instead
(``Client.get_executor()``, the same ``concurrent.futures`` interface as the local pool; the
optional extra ``dask``). Each run then executes on a worker, which needs the scenario file at
the same path and writes the run's folder ``DIR/c<NNN>/`` on its own machine; its summary row
comes back to the caller, who writes ``sweep.csv`` and ``sweep.png`` (docs/deployment.md). A
scheduler off 127.0.0.1 needs ``--allow-remote`` and ``tls://`` with the run's certificates
(``--tls-dir``, ``obu tls``), as the zenoh links do.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import logging
import math
import multiprocessing
from concurrent.futures import Executor, ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from obu.cli import positive_int
from obu.core.config import ConfigError, parse_override
from obu.core.model import FrontType
from simbridge.analysis.errors import T_BANDS_S

log = logging.getLogger(__name__)

T_BINS_S = T_BANDS_S
BIN_COLUMNS = tuple(f"e_abs_{lo:g}_{hi:g}_m" for lo, hi in T_BINS_S)
MATCH_TOL_S = 30.0


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``key=v1,v2`` (values read as TOML) -> {key: [v1, v2]}; a key twice is an error."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--grid {item!r} is not KEY=V1,V2,...")
        key, raw = item.split("=", 1)
        key = key.strip()
        if key in grid:
            raise ConfigError(f"--grid {key} given twice")
        values = [parse_override(f"{key}={v}")[1] for v in raw.split(",") if v.strip()]
        if not values:
            raise ConfigError(f"--grid {key} has no values")
        grid[key] = values
    if not grid:
        raise ConfigError("no --grid given")
    return grid


def combinations(grid: dict[str, list[Any]]) -> list[dict[str, Any]]:
    keys = list(grid)
    return [dict(zip(keys, vals, strict=True)) for vals in itertools.product(*(grid[k] for k in keys))]


def evaluate_detection(traj: dict[str, np.ndarray], logs: dict[int, list], *, max_age_s: float,
                       tol_s: float = MATCH_TOL_S) -> dict[str, Any]:
    """Matching and binned prediction errors of one run (pure)."""
    from simbridge.analysis import fronts as fr
    from simbridge.analysis.errors import binned_errors, prediction_errors
    from simbridge.analysis.matching import FrontLine, crossings, match, vehicle_hours
    from simbridge.analysis.paper import detections_of, predictions_of
    from simbridge.analysis.propagation import tracks_from_columns

    eq = traj["equipped"]
    tracks = tracks_from_columns(traj["t_s"][eq], traj["vid"][eq], traj["x_m"][eq], traj["carriageway"][eq])
    lines: list[FrontLine] = []
    for cw in sorted(set(np.unique(traj["carriageway"]).tolist())):
        try:
            est = fr.estimate_fronts(traj, int(cw))
        except ValueError as exc:  # too few points on this carriageway: no front there
            log.debug("carriageway %d: no ground-truth fronts (%s)", cw, exc)
            continue
        for line in (est.upstream, est.downstream):
            if line is None or line.n_points < 2:
                continue
            t = np.array([float(line.t_s.min()), float(line.t_s.max())])
            lines.append(FrontLine(int(line.front), int(cw), t, np.asarray(line.x_at(t), dtype=float),
                                   front_id=len(lines)))
    cross = [c for vid, tr in tracks.items() for line in lines for c in crossings(tr, line, vid)]
    dets = detections_of(logs)
    m = match(cross, dets, tol_s=tol_s)
    row = m.summary(vehicle_hours(tracks))
    errs = prediction_errors(predictions_of(logs), dets, max_t_s=max(b[1] for b in T_BINS_S))
    bins = binned_errors(errs, T_BINS_S)
    for col, b in zip(BIN_COLUMNS, bins.values(), strict=True):
        row[col] = b.get("mean_abs_m")
        row[col.replace("e_abs", "e_medabs")] = b.get("median_abs_m")
        row[col.replace("e_abs", "e_p95abs")] = b.get("p95_abs_m")
        row[col.replace("e_abs", "n")] = b["n"]
    row["ground_truth_fronts"] = len(lines)
    row["crossings"] = len(cross)
    row["detections"] = len(dets)
    row["detections_upstream"] = sum(1 for d in dets if d.front == FrontType.UPSTREAM)
    row["detections_downstream"] = sum(1 for d in dets if d.front == FrontType.DOWNSTREAM)
    return row


def run_combination(job: tuple[int, str, list[str], dict[str, Any], str, str]) -> dict[str, Any]:
    """One grid point: run and evaluate (a worker of the process pool)."""
    idx, scenario_path, base_overrides, combo, mode, out = job
    from simbridge.analysis.runfolder import load_run, write_json
    from simbridge.modes import run_mode
    from simbridge.scenario import load_scenario

    overrides = [*base_overrides, *(f"{k}={_toml_value(v)}" for k, v in combo.items())]
    sc = load_scenario(scenario_path, overrides)
    sub = Path(out) / f"c{idx:03d}"
    result = run_mode(mode, sc, sub, progress=False)
    run = load_run(sub)
    row = {"combination": idx, **combo, **evaluate_detection(run.traj, run.logs,
                                                             max_age_s=sc.obu_config().max_age_s)}
    row["wall_s"] = float(getattr(result, "wall_s", math.nan))
    write_json(sub / "summary.json", row)
    return row


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


def write_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v)
                        for k, v in r.items()})
    return path


def print_table(rows: list[dict[str, Any]], keys: list[str]) -> None:
    from rich.console import Console
    from rich.table import Table

    cols = [*keys, "hits", "missed", "false_alarms_per_vehicle_hour", "mean_offset_t_s", "mean_offset_x_m",
            *BIN_COLUMNS]
    t = Table(title="threshold sweep (dt in s, dx and e = mean |e| in m, for T in the bin)")
    short = {"false_alarms_per_vehicle_hour": "FA/veh h", "mean_offset_t_s": "dt", "mean_offset_x_m": "dx",
             **{c: "e " + c[6:-2].replace("_", "-") + " s" for c in BIN_COLUMNS}}
    for c in cols:
        t.add_column(short.get(c, c.split(".")[-1]), justify="right")
    for r in rows:
        t.add_row(*(_fmt(r.get(c)) for c in cols))
    console = Console()
    if not console.is_terminal:
        console = Console(width=160)  # piped: do not squeeze the table to 80 columns
    console.print(t)


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def dask_client(address: str, *, allow_remote: bool = False, tls_dir: str = "",
                tls_name: str = "client") -> Any:
    """A Dask client of the scheduler at ``address`` (``tcp://127.0.0.1:PORT``; off the machine only
    with ``allow_remote`` and ``tls://``, authenticated with the run's CA in ``tls_dir``)."""
    import ipaddress

    from distributed import Client
    from distributed.security import Security

    proto, _, rest = address.partition("://")
    host = rest.rsplit(":", 1)[0].strip("[]")
    if proto not in ("tcp", "tls") or not rest or ":" not in rest:
        raise ValueError(f"--scheduler {address!r}: use tcp://127.0.0.1:PORT or tls://HOST:PORT")
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        if not allow_remote or proto != "tls":
            raise ValueError(f"--scheduler {address!r}: off this machine only with --allow-remote and tls://")
        log.warning("remote Dask scheduler %s: runs execute on other machines", address)
    security = None
    if proto == "tls":
        from obu.io.tls import TlsError, TlsFiles

        try:
            files = TlsFiles.in_dir(tls_dir, tls_name)
        except TlsError as exc:
            raise ValueError(f"--scheduler {address}: {exc}") from exc
        security = Security(tls_ca_file=str(files.ca), tls_client_cert=str(files.cert),
                            tls_client_key=str(files.key), require_encryption=True)
    return Client(address, security=security, timeout=30)


def sweep(scenario_path: str, grid: dict[str, list[Any]], out: Path, *, mode: str = "inprocess",
          overrides: list[str] | None = None, jobs: int = 2, progress: bool = True,
          figure: bool = True, executor: Executor | None = None) -> list[dict[str, Any]]:
    """Every combination of ``grid``, on ``jobs`` local processes or on ``executor`` (a Dask
    cluster's ``Client.get_executor()``); the rows in combination order."""
    from simbridge.scenario import load_scenario

    combos = combinations(grid)
    for combo in combos:  # fail fast on a bad key or value, before any run starts
        load_scenario(scenario_path, [*(overrides or []),
                                      *(f"{k}={_toml_value(v)}" for k, v in combo.items())])
    out.mkdir(parents=True, exist_ok=True)
    job_list = [(i, scenario_path, list(overrides or []), c, mode, str(out)) for i, c in enumerate(combos)]
    rows: list[dict[str, Any]] = []
    if executor is not None:
        rows = list(_track(executor.map(run_combination, job_list), progress, total=len(job_list)))
    elif jobs <= 1:
        rows = [run_combination(j) for j in _track(job_list, progress)]
    else:
        with local_pool(jobs) as pool:
            rows = list(_track(pool.map(run_combination, job_list), progress, total=len(job_list)))
    rows.sort(key=lambda r: r["combination"])
    write_csv(out / "sweep.csv", rows)
    if figure:
        from simbridge.analysis.figures import sweep_figure

        sweep_figure(rows, list(grid), out / "sweep.png")
    return rows


def local_pool(workers: int) -> ProcessPoolExecutor:
    """The local process pool of sweeps and grids. Its workers are forked from a fresh forkserver,
    never from the caller: a caller with threads (zenoh's runtime after a co-simulation, a test
    runner's) would hand a forked child locks held by threads it does not have, and it hangs."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("forkserver"))


def _track(it, progress: bool, total: int | None = None):
    if not progress:
        yield from it
        return
    from rich.progress import track

    yield from track(it, description="sweep", total=total)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2",
                   help="scenario key and values, e.g. --grid obu.detector.dv_up_kmh=10,15,20 (repeatable)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--mode", default="inprocess", choices=("inprocess", "process", "fleet"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="fixed scenario override")
    p.add_argument("--jobs", type=positive_int, default=2, help="parallel runs (default 2: both cores)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on this Dask distributed scheduler instead of --jobs local processes")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a scheduler off 127.0.0.1 (tls:// only)")
    p.add_argument("--tls-dir", default="", help="tls:// scheduler: the run's certificates (obu tls)")
    p.add_argument("--tls-name", default="client", help="tls:// scheduler: this client's certificate name")


def main_sweep(args: argparse.Namespace) -> int:
    client = None
    try:
        grid = parse_grid(args.grid)
        if args.scheduler:
            client = dask_client(args.scheduler, allow_remote=args.allow_remote, tls_dir=args.tls_dir,
                                 tls_name=args.tls_name)
        rows = sweep(args.scenario, grid, args.out, mode=args.mode, overrides=args.set, jobs=args.jobs,
                     progress=not args.no_progress,
                     executor=client.get_executor() if client is not None else None)
    except ImportError as exc:
        log.error("--scheduler needs the optional extra dask (pip install -e '.[dask]'): %s", exc)
        return 2
    except (ConfigError, ValueError, FileNotFoundError, OSError) as exc:
        log.error("%s", exc)
        return 2
    finally:
        if client is not None:
            client.close()
    print_table(rows, list(grid))
    log.info("wrote %s and %s", args.out / "sweep.csv", args.out / "sweep.png")
    return 0
