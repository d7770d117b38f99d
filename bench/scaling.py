"""Cost curve of fleet mode: 100 to 10,000 OBUs on the road at a time (issue 14).

Each point is a fleet-mode run of the paper scenario's road and drivers (2 x 2 lanes, 1800
veh/h/lane), made long enough for the point's number of OBUs at ``--alpha`` (default 1.0, every
vehicle equipped) and started full at the equilibrium of the demand (``[traffic] initial =
"equilibrium"``: 80.0 km/h, 22.5 veh/km/lane), with no blockage: free traffic, so the OBUs'
stores hold few messages (``--set`` adds a blockage, e.g. ``--set blockage.enabled=true --set
blockage.x_m=... --set blockage.start_s=0 --set blockage.duration_s=...``). ``--jam`` starts
the road with standing jams instead (``[traffic] initial = "jams"``: a 150 m queue in every km of
each carriageway, ``--set traffic.jam_every_m=... --set traffic.jam_length_m=...``; the road is
made long enough for the point at that fill's density, 146 vehicles per km at the defaults): the
OBUs detect fronts from the first seconds, so the stores fill and the broadcasts carry as many
message frames as the byte budget lets them (``[ivc] channel_share_bps``), the load that grows
with deployment; give it a warm-up of 20 s or more (the frames per broadcast level off after
about 12 s; the stores keep filling). The clock runs over a
window of ``--window-s`` simulated seconds after ``--warmup-s`` (the first step starts every OBU
at once; the warm-up also holds a communication cycle). Per point one JSON line:

- ``wall_per_sim_s``: wall seconds per simulated second in the window (1 / real-time factor);
- ``cpu_s_per_obu_step``: CPU seconds (user + system) of all processes, simbridge (with its zenoh
  router) and the fleet hosts, per OBU and step, in the window; also split (``_simbridge``,
  ``_hosts``), ``simbridge_cpu_s_per_sim_s`` and ``simbridge_main_thread_cpu_s_per_sim_s``
  (simbridge's Python thread: the lockstep's serial part, which more machines do not divide);
- ``peak_rss_per_obu_mb``: the fleet hosts' peak resident sets (VmHWM, summed) per OBU;
  ``simbridge_peak_rss_mb`` beside it;
- ``packets_per_sim_s``, ``bytes_per_sim_s``: broadcasts on the IVC channel in the window (the
  ``sent`` events of the OBU logs: one zenoh sample per broadcast, its payload bytes);
- the load it was measured at, from the same logs (``window_load``): ``frames_per_broadcast``
  (message frames per broadcast, mean), ``messages_per_store`` (the messages a store held at a
  broadcast, mean; ``store_max`` the fullest), ``detections_per_sim_s``, ``received_per_sim_s``
  (packets accepted by the receivers' range and direction rules).

The last line is one JSON object: every point, the growth (a least-squares line of CPU and wall
per simulated second against the OBUs, and the log-log slope), and the machines a 50 km road at
100 % needs in real time from the largest point's cost. A point whose memory, estimated from the
previous point's RSS per OBU, would pass ``--max-memory-gb`` (default 16) is not run, and the curve
stops there (``stopped`` says why), as it does at a point that fails. Each point runs in a fresh
Python process (``--one``), which raises RLIMIT_NOFILE for the sockets before the hosts start
(simbridge holds one socket per vehicle on udp_multicast, its output bus, the input buses
sharing one; a host 2 per station and its event log); a point that needs more than the limit
allows is refused with that reason (``--set cosim.can_transport='zenoh'`` needs no socket per bus).

Example: ``python bench/scaling.py`` (all five points); ``python bench/scaling.py --points 100
--window-s 2 --warmup-s 2`` (the smallest, quickly).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import random
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np
import psutil

from simbridge.scenario import SCENARIO_DIR, load_scenario
from simbridge.traffic.prefill import equilibrium_fill, equilibrium_speed_of_flow

POINTS = (100, 300, 1000, 3000, 10000)
LANES_TOTAL = 4  # the paper road: 2 carriageways of 2 lanes
ROAD_50KM_M = 50_000.0
JAM_SETS = ("traffic.initial='jams'", "blockage.enabled=false")
GROWTH_KEYS = ("cpu_s_per_sim_s", "wall_per_sim_s", "simbridge_cpu_s_per_sim_s",
               "simbridge_main_thread_cpu_s_per_sim_s")


def obus_per_m(alpha: float) -> float:
    """Equipped vehicles per metre of the paper road at the equilibrium of 1800 veh/h/lane."""
    sc = load_scenario(SCENARIO_DIR / "paper.toml")
    q = sc.traffic.inflow_veh_h_lane[0] / 3600.0
    return alpha * LANES_TOTAL * q / equilibrium_speed_of_flow(q, sc.drivers)


def road_length_m(n_obus: int, alpha: float, jam: bool = False, sets: tuple[str, ...] = ()) -> float:
    """The road for ``n_obus`` at ``alpha``: at the equilibrium density; with ``jam``, the length
    whose ``initial = "jams"`` fill (with the scenario overrides ``sets``) holds ``n_obus / alpha``
    vehicles (bisection on the fill's count: a short road holds a whole jam or none)."""
    if not jam:
        return round(n_obus / obus_per_m(alpha), 1)
    base = load_scenario(SCENARIO_DIR / "paper.toml", [*sets, *JAM_SETS]).traffic

    def vehicles(length_m: float) -> int:
        road = dataclasses.replace(base.road, length_m=length_m)
        return equilibrium_fill(dataclasses.replace(base, road=road), np.random.default_rng(0))[0].size

    lo, hi = 1.0, 2.0 * n_obus / obus_per_m(alpha)  # the jams only add vehicles
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if alpha * vehicles(mid) < n_obus else (lo, mid)
    return round(hi, 1)


def raise_fd_limit(need: int) -> int:
    """RLIMIT_NOFILE to at least ``need`` (the hard limit too, if this process may); the new soft."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = max(soft, need)
    try:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, max(hard, want)))
    except (ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def fds_needed(n_obus: int, fleet_hosts: int, can_over_udp: bool) -> int:
    """File descriptors of the busiest process (simbridge: one socket per vehicle on udp_multicast,
    its output bus, the input buses sharing one; a host 2 per station and its open event log;
    about 100 besides)."""
    per_host = math.ceil(n_obus / max(fleet_hosts, 1)) * (3 if can_over_udp else 1)
    return 100 + max(n_obus if can_over_udp else 0, per_host)


def _cpu(proc: psutil.Process) -> float:
    try:
        t = proc.cpu_times()
        return t.user + t.system
    except psutil.Error:
        return math.nan


def _main_thread_cpu(proc: psutil.Process) -> float:
    """CPU seconds of a process's main thread (Linux: the thread whose id is the pid)."""
    try:
        return next(t.user_time + t.system_time for t in proc.threads() if t.id == proc.pid)
    except (psutil.Error, StopIteration):
        return math.nan


def _hwm_mb(proc: psutil.Process) -> float:
    """Peak resident set (VmHWM) of a process [MB]."""
    try:
        for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _fds(proc: psutil.Process) -> int:
    try:
        return proc.num_fds()
    except psutil.Error:
        return -1


class WindowObserver:
    """A run observer (the Bridge's ``observer``) that samples the clocks at the window's ends."""

    def __init__(self, t0_s: float, t1_s: float) -> None:
        self.t0_s, self.t1_s = t0_s, t1_s
        self.me = psutil.Process()
        self.start: dict[str, Any] | None = None
        self.end: dict[str, Any] | None = None
        self.obus_sum = 0  # OBUs present, summed over the window's steps
        self.steps = 0
        self._counters: Any = None
        self.wall_open = time.perf_counter()

    def open(self, mode: str, counters: Any = None, **_kw: Any) -> None:
        self._counters = counters

    def frames(self, outputs: list) -> None:
        pass

    def _sample(self) -> dict[str, Any]:
        hosts = self.me.children(recursive=True)
        return {"wall": time.perf_counter(), "cpu_me": _cpu(self.me), "cpu_main": _main_thread_cpu(self.me),
                "cpu_hosts": {p.pid: _cpu(p) for p in hosts}, "hosts": hosts,
                "counters": dict(self._counters()) if self._counters else {}}

    def step(self, t_s: float, snap: Any, outputs: list | None = None) -> None:
        if self.start is None and t_s >= self.t0_s - 1e-9:
            self.start = self._sample()
            return
        if self.start is not None and self.end is None:
            self.obus_sum += int(snap.equipped.sum())
            self.steps += 1
            if t_s >= self.t1_s - 1e-9:
                self.end = self._sample()
                self.end["hwm_hosts_mb"] = [_hwm_mb(p) for p in self.end["hosts"]]
                self.end["hwm_me_mb"] = _hwm_mb(self.me)
                self.end["fds"] = [_fds(q) for q in (self.me, *self.end["hosts"])]

    def close(self, info: dict[str, Any]) -> None:
        pass


LOAD_KEYS = ("broadcasts", "bytes", "frames", "store_sum", "store_max", "detections", "received")
_LOAD_KINDS = (b'{"kind":"sent"', b'{"kind":"received"', b'{"kind":"dropped"')  # a line's start
_DETECTION = b'"kind":"detection"'  # (its keys sorted: after "carriageway" and "front")


def obu_load(lines: Iterable[bytes], t0_s: float, t1_s: float) -> dict[str, int]:
    """What one OBU's event log says about the window t0 < t_s <= t1: its broadcasts (``sent``),
    their bytes and message frames, the messages its store held at each of them (summed, and the
    most), its detections and the packets it received. The store is counted from the log: own
    detections plus received messages stored (``n_new``) minus removals (``dropped``), in log order,
    so at a ``sent`` it is what that broadcast was made from (an honest OBU never updates a DENM
    in place, which ``n_new`` would count as new)."""
    out = dict.fromkeys(LOAD_KEYS, 0)
    store = 0
    for line in lines:
        if not (line.startswith(_LOAD_KINDS) or _DETECTION in line):
            continue
        e = json.loads(line)
        kind, inside = e["kind"], t0_s < e["t_s"] <= t1_s + 1e-9
        if kind == "detection":
            store += 1
            out["detections"] += inside
        elif kind == "received":
            store += int(e["n_new"])
            out["received"] += inside
        elif kind == "dropped":
            store -= 1
        elif inside:  # sent
            out["broadcasts"] += 1
            out["bytes"] += int(e["n_bytes"])
            out["frames"] += int(e["n_messages"])
            out["store_sum"] += store
            out["store_max"] = max(out["store_max"], store)
    return out


def window_load(per_obu: Iterable[dict[str, int]], window_s: float) -> dict[str, float]:
    """The window's load over all OBUs: packets and bytes per simulated second, mean message
    frames per broadcast, mean messages per store at a broadcast (and the fullest store),
    detections and packets received per simulated second."""
    tot = dict.fromkeys(LOAD_KEYS, 0)
    for o in per_obu:
        for k in LOAD_KEYS:
            tot[k] = max(tot[k], o[k]) if k == "store_max" else tot[k] + o[k]
    n = max(tot["broadcasts"], 1)
    return {"packets_per_sim_s": round(tot["broadcasts"] / window_s, 2),
            "bytes_per_sim_s": round(tot["bytes"] / window_s, 1),
            "frames_per_broadcast": round(tot["frames"] / n, 2),
            "messages_per_store": round(tot["store_sum"] / n, 2), "store_max": tot["store_max"],
            "detections_per_sim_s": round(tot["detections"] / window_s, 2),
            "received_per_sim_s": round(tot["received"] / window_s, 1)}


def load_in_window(events_dir: Path, t0_s: float, t1_s: float) -> dict[str, float]:
    """``window_load`` of every OBU log of a run."""
    def each() -> Iterator[dict[str, int]]:
        for path in sorted(events_dir.glob("obu-*.jsonl")):
            with path.open("rb") as fh:
                yield obu_load(fh, t0_s, t1_s)
    return window_load(each(), t1_s - t0_s)


def run_point(n_obus: int, args: argparse.Namespace) -> dict[str, Any]:
    """One point, in this process: a fleet run, measured over the window."""
    from simbridge import cosim

    length_m = road_length_m(n_obus, args.alpha, args.jam, tuple(args.set))
    over_udp = not any(s.replace(" ", "").startswith("cosim.can_transport=") and "zenoh" in s
                       for s in args.set)
    need = fds_needed(n_obus, args.fleet_hosts, over_udp)
    nofile = raise_fd_limit(2 * need)
    if need > nofile:
        raise SystemExit(f"{n_obus} OBUs need about {need} file descriptors in one process (RLIMIT_NOFILE "
                         f"{nofile}, not raised further here): more --fleet-hosts, or --set "
                         f"cosim.can_transport='zenoh' (no socket per vehicle bus)")
    duration_s = args.warmup_s + args.window_s
    initial = JAM_SETS if args.jam else ("traffic.initial='equilibrium'", "blockage.enabled=false")
    overrides = [f"road.length_m={length_m}", *initial,
                 f"traffic.duration_s={duration_s}", f"equipment.alpha={args.alpha}",
                 f"cosim.fleet_hosts={args.fleet_hosts}", f"cosim.router_port={random.randint(20000, 29999)}",
                 "cosim.step_timeout_s=300", "cosim.close_timeout_s=300", "cosim.ready_timeout_s=600",
                 *args.set]
    sc = load_scenario(SCENARIO_DIR / "paper.toml", overrides)
    obs = WindowObserver(args.warmup_s, duration_s)
    shutdown_error = None
    with tempfile.TemporaryDirectory(prefix=f"bench-scaling-{n_obus}-", dir=args.tmp,
                                     ignore_cleanup_errors=True) as out:
        t0 = time.perf_counter()
        try:
            cosim.run_fleet(sc, out, progress=False, observer=obs)
        except Exception as exc:  # after the window (e.g. a host slow to exit): the figures stand
            if obs.end is None:
                raise
            shutdown_error = f"{type(exc).__name__}: {exc}"[:400]
            psutil.wait_procs(obs.end["hosts"], timeout=600)
        wall = time.perf_counter() - t0
        cj = Path(out) / "cosim.json"
        report = json.loads(cj.read_text()) if cj.exists() else None
        faults = len(report["faults"]) if report else obs.end["counters"].get("faults", -1)
        assigned = sorted(h["assigned"] for h in report["hosts"].values()) if report else None
        load = load_in_window(Path(out) / "events", args.warmup_s, duration_s)
    a, b = obs.start, obs.end
    if a is None or b is None:
        raise RuntimeError(f"the run ended before its window ended ({duration_s} s)")
    window_s = args.window_s
    wall_w = b["wall"] - a["wall"]
    cpu_me = b["cpu_me"] - a["cpu_me"]
    cpu_main = b["cpu_main"] - a["cpu_main"]
    cpu_hosts = sum(b["cpu_hosts"][pid] - a["cpu_hosts"].get(pid, 0.0) for pid in b["cpu_hosts"])
    obu_steps = max(obs.obus_sum, 1)
    obus = obs.obus_sum / max(obs.steps, 1)
    hosts_hwm = sum(b["hwm_hosts_mb"])
    return {
        "point": n_obus, "obus": round(obus, 1), "road_length_m": length_m, "alpha": args.alpha,
        "fleet_hosts": args.fleet_hosts, "warmup_s": args.warmup_s, "window_s": window_s,
        "jam": args.jam, **({"jam_every_m": sc.traffic.jam_every_m, "jam_length_m": sc.traffic.jam_length_m}
                            if args.jam else {}),
        "steps": obs.steps, "wall_per_sim_s": round(wall_w / window_s, 4), "rtf": round(window_s / wall_w, 3),
        "cpu_s_per_obu_step": round((cpu_me + cpu_hosts) / obu_steps, 7),
        "cpu_s_per_obu_step_simbridge": round(cpu_me / obu_steps, 7),
        "cpu_s_per_obu_step_hosts": round(cpu_hosts / obu_steps, 7),
        "cpu_s_per_sim_s": round((cpu_me + cpu_hosts) / window_s, 3),
        "simbridge_cpu_s_per_sim_s": round(cpu_me / window_s, 3),
        "simbridge_main_thread_cpu_s_per_sim_s": round(cpu_main / window_s, 3),
        "peak_rss_per_obu_mb": round(hosts_hwm / max(obus, 1.0), 3),
        "hosts_peak_rss_mb": round(hosts_hwm, 1), "simbridge_peak_rss_mb": round(b["hwm_me_mb"], 1),
        **load,
        "packets_published_per_sim_s": round((b["counters"].get("packets_published", 0)
                                              - a["counters"].get("packets_published", 0)) / window_s, 2),
        "setup_wall_s": round(a["wall"] - obs.wall_open, 2), "total_wall_s": round(wall, 2),
        "faults": faults, "stations_per_host": assigned, "shutdown_error": shutdown_error,
        "rlimit_nofile": nofile,
        "fds_simbridge": b["fds"][0], "fds_hosts_max": max(b["fds"][1:], default=0),
        "load_avg_1m": round(psutil.getloadavg()[0], 2),
    }


def _fit(points: list[dict[str, Any]], key: str) -> dict[str, float] | None:
    """Least-squares line key = a + b * obus, and the log-log slope (1: linear growth)."""
    if len(points) < 2:
        return None
    xs = [p["obus"] for p in points]
    ys = [p[key] for p in points]
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx
    lx = [math.log(x) for x in xs]
    ly = [math.log(y) for y in ys]
    mlx, mly = sum(lx) / n, sum(ly) / n
    ll = sum((x - mlx) * (y - mly) for x, y in zip(lx, ly, strict=True)) / sum((x - mlx) ** 2 for x in lx)
    return {"intercept": round(my - slope * mx, 5), "per_obu": round(slope, 7), "loglog_slope": round(ll, 3)}


def machines_50km(points: list[dict[str, Any]], alpha: float, cores: int) -> dict[str, Any] | None:
    """Real time for a 50 km road at ``alpha``, from the largest point's CPU per OBU-step."""
    if not points:
        return None
    p = max(points, key=lambda q: q["obus"])
    obus = ROAD_50KM_M * obus_per_m(alpha)
    steps_per_s = p["steps"] / p["window_s"]
    cpu_per_s = p["cpu_s_per_obu_step"] * obus * steps_per_s
    simbridge_per_s = p["cpu_s_per_obu_step_simbridge"] * obus * steps_per_s
    main_per_s = p["simbridge_main_thread_cpu_s_per_sim_s"] * obus / p["obus"]
    return {"obus": round(obus), "from_point": p["point"], "cpu_s_per_sim_s": round(cpu_per_s, 2),
            "cores": math.ceil(cpu_per_s), "machines": math.ceil(cpu_per_s / cores),
            "cores_per_machine": cores,
            "simbridge_cpu_s_per_sim_s": round(simbridge_per_s, 2),
            "simbridge_main_thread_cpu_s_per_sim_s": round(main_per_s, 2),
            "simbridge_main_thread_fits_real_time": main_per_s < 1.0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--points", default=",".join(map(str, POINTS)),
                   help="OBUs on the road at a time, per point")
    p.add_argument("--alpha", type=float, default=1.0, help="equipment rate (the road is made long enough)")
    p.add_argument("--warmup-s", type=float, default=4.0)
    p.add_argument("--window-s", type=float, default=10.0)
    p.add_argument("--fleet-hosts", type=int, default=2)
    p.add_argument("--jam", action="store_true",
                   help="start with standing jams ([traffic] initial = 'jams'): detections and full stores")
    p.add_argument("--max-memory-gb", type=float, default=16.0)
    p.add_argument("--tmp", default=None, help="where the run folders go (default: the temporary directory)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario overrides")
    p.add_argument("--add-points", type=Path, action="append", default=[], metavar="JSONL",
                   help="points measured before (this bench's JSON lines): added to the final object's curve")
    p.add_argument("--one", type=int, help="run only this point, here, and print its JSON line (internal)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.one:
        print(json.dumps(run_point(args.one, args)), flush=True)
        return 0
    lines = [line for f in args.add_points for line in f.read_text().splitlines()]
    points: list[dict[str, Any]] = [json.loads(x) for x in lines
                                    if x.startswith('{"point"') and '"failed"' not in x]
    stopped = None
    for n in (int(x) for x in args.points.split(",") if x):
        if points:
            last = points[-1]
            per_obu_mb = last["peak_rss_per_obu_mb"] + last["simbridge_peak_rss_mb"] / last["obus"]
            est_gb = per_obu_mb * n / 1024.0
            if est_gb > args.max_memory_gb:
                stopped = f"{n} OBUs would need about {est_gb:.1f} GB (> {args.max_memory_gb} GB)"
                break
        point = _one(n, args)
        print(json.dumps(point), flush=True)
        if "failed" in point:
            stopped = f"{n} OBUs: {point['failed']}"
            break
        points.append(point)
    cores = psutil.cpu_count() or 1
    points.sort(key=lambda q: q["obus"])
    final = {"points": points, "stopped": stopped, "cores": cores,
             "growth": {k: _fit(points, k) for k in GROWTH_KEYS},
             "real_time_50km": machines_50km(points, args.alpha, cores)}
    print(json.dumps(final), flush=True)
    return 0


def _one(n: int, args: argparse.Namespace) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--one", str(n), "--alpha", str(args.alpha),
           "--warmup-s", str(args.warmup_s), "--window-s", str(args.window_s),
           "--fleet-hosts", str(args.fleet_hosts), *(["--jam"] if args.jam else [])]
    cmd += ["--tmp", args.tmp] if args.tmp else []
    for s in args.set:
        cmd += ["--set", s]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
    sys.stderr.write(proc.stderr[-20000:])
    if proc.returncode != 0:
        return {"point": n, "failed": (proc.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    sys.exit(main())
