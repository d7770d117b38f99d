"""The soak (issue 12, "Load and endurance"): hours of simulated time, memory sampled, no event lost.

Runs ``config/scenarios/soak.toml`` (the paper scenario for 6 simulated hours at 3 %, a new
blockage every 20 minutes) in process mode by default: one OBU process per equipped vehicle,
recycled (``[cosim] recycle_hosts``: a process whose vehicle left takes the next one) and forked
from the zygote, which is the mode where a leak in the OBU would pile up in one long-lived process
per slot and in simbridge's bookkeeping of them. ``--mode fleet`` runs the same with fleet hosts.

Every ``--sample-s`` simulated seconds after ``--warmup-s`` it reads /proc/PID/status of:
``simbridge`` (this process: the bridge, the traffic engine and the zenoh router, which runs inside
simbridge's process), the zygote (``zygote``) and every OBU host process (``h1``, ``h2``, ...). Per
process it fits a least-squares line to memory over simulated time and reports the slope in MB per
simulated hour (goal: < 1), over the samples of that process (a host from ``--host-warmup-s``
after its first station on, by default as long as the run's warm-up: a host that started late has fewer;
slopes of processes with less than ``--min-span-h`` of samples are listed but not judged), for
three measures: ``rss`` (VmRSS), ``private`` (RssAnon, the process's own heap) and ``shmem``
(RssShmem). VmRSS also counts the shared-memory segments a process has mapped: zenoh 1.x sends
payloads above a threshold (a few kB: the broadcasts of full stores) through a 16 MB pool per
session in /dev/shm that each receiver maps, so a long-lived receiver's VmRSS grows by up to
16 MB per sender process it ever heard, while the memory is one pool per sender
(``dev_shm_zenoh_mb``). ``ok`` judges the private measure.

Events: at exit each OBU writes how many event lines it wrote (``obu_exits.jsonl``, obu/cosim/
station.py); every ``events/obu-<vid>.jsonl`` must have exactly that many lines, and every OBU that
started must have reported. The LAST line printed is one JSON object; ``ok`` is true when every
judged slope is below the goal, no event is lost and the run had no fault. ``kill -USR1 PID`` ends
a run early (a loaded machine) and still reports what was sampled (``stopped``; ``ok`` false).

``--tracemalloc DIR`` (debug; slows the run): simbridge and every OBU host write, every
``--tracemalloc-every-s`` simulated seconds after the warm-up, the memory tracemalloc sees and the
allocation sites that grew most (obu/io/memtrace.py; ``OBU_TRACEMALLOC_FRAMES=N`` for call stacks).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import random
import signal
import sys
import tempfile
import time
from array import array
from collections import defaultdict
from pathlib import Path
from typing import IO, Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from obu.io import memtrace
from simbridge.cosim import Bridge
from simbridge.cosim.hosts import CosimError
from simbridge.scenario import SCENARIO_DIR, load_scenario

SLOPE_GOAL_MB_PER_H = 1.0
EXITS_FILE = "obu_exits.jsonl"  # obu/cosim/station.py


def memory_mb(pid: int) -> dict[str, float] | None:
    """VmRSS and its parts RssAnon (private heap), RssFile, RssShmem of ``pid`` in MB (from
    /proc/PID/status), None if it is gone."""
    out: dict[str, float] = {}
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                key = line.split(":", 1)[0]
                if key in ("VmRSS", "RssAnon", "RssFile", "RssShmem"):
                    out[key] = int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return out if "VmRSS" in out else None


def zenoh_shm_mb() -> float:
    """The bytes of zenoh's shared-memory segments in /dev/shm (all of this machine's), in MB."""
    total = 0
    for p in Path("/dev/shm").glob("*.zenoh"):
        with contextlib.suppress(OSError):
            total += p.stat().st_blocks * 512
    return total / 1024.0 / 1024.0


class RssSampler:
    """A run observer (the hooks ``Bridge`` calls: open, step, frames, close) that samples RSS
    on the simulated-time grid ``k * sample_s`` from ``warmup_s`` on, in the bridge's thread."""

    def __init__(self, sample_s: float, warmup_s: float, path: Path) -> None:
        self.sample_s = sample_s
        self.warmup_s = warmup_s
        self.first_station_t_s: dict[str, float] = {}  # host -> the tick at which it had had a station
        self.bridge: Bridge | None = None
        # every sample goes to a file at once (``samples`` reads it back): kept in memory, the
        # samples of hours grew the very process whose slope is measured, simbridge's (docs/cosim.md)
        self.path = path
        self._file: IO[str] | None = None  # opened with the run (``open``), in the folder the bridge made
        self.pids: dict[str, set[int]] = defaultdict(set)
        self._next_t_s = 0.0  # ticks from the start (first stations); samples from warmup_s on
        self.memtrace: memtrace.MemTrace | None = None

    @property
    def samples(self) -> dict[str, dict[str, array]]:
        """kind (VmRSS, RssAnon, RssShmem, and ``shm`` for /dev/shm) -> name -> flat (t_s, MB, ...)."""
        if self._file is not None and not self._file.closed:
            self._file.flush()
        out: dict[str, dict[str, array]] = defaultdict(lambda: defaultdict(lambda: array("d")))
        if not self.path.exists():
            return out
        with self.path.open(encoding="ascii") as f:
            for line in f:
                kind, name, t_s, mb = line.split()
                out[kind][name].extend((float(t_s), float(mb)))
        return out

    def open(self, mode: str, counters: Any, **_: Any) -> None:
        self._file = self.path.open("a", encoding="ascii")

    def frames(self, *_: Any, **__: Any) -> None:
        pass

    def close(self, info: dict[str, Any]) -> None:
        if self._file is not None:
            self._file.close()

    def step(self, t_s: float, snap: Any) -> None:
        if self.memtrace is not None:
            self.memtrace.tick(t_s)
        if t_s + 1e-9 < self._next_t_s:
            return
        self._next_t_s += self.sample_s
        hosts = sorted(self.bridge.hosts.items()) if self.bridge is not None else []
        for hid, host in hosts:
            if host.assigned and hid not in self.first_station_t_s:
                self.first_station_t_s[hid] = t_s
        if t_s + 1e-9 < self.warmup_s:
            return
        procs: list[tuple[str, int]] = [("simbridge", os.getpid())]
        pool = self.bridge.pool if self.bridge is not None else None
        zyg = getattr(pool, "_zygote", None)
        if zyg is not None:
            procs.append(("zygote", zyg.pid))
        for hid, host in hosts:
            procs.append((hid, host.proc.pid))
        lines = []
        for name, pid in procs:
            mem = memory_mb(pid)
            if mem is None:
                continue
            lines.extend(f"{kind} {name} {t_s!r} {mb!r}\n" for kind, mb in mem.items())
            self.pids[name].add(pid)
        lines.append(f"shm dev_shm {t_s!r} {zenoh_shm_mb()!r}\n")
        assert self._file is not None, "the bridge opens a run (observer.open) before its first step"
        self._file.write("".join(lines))


def slope_mb_per_h(points: list[tuple[float, float]]) -> float | None:
    """Least-squares slope of RSS (MB) over simulated time, per simulated hour."""
    if len(points) < 3:
        return None
    t = np.array([p[0] for p in points]) / 3600.0
    y = np.array([p[1] for p in points])
    if np.ptp(t) <= 0.0:
        return None
    return float(np.polyfit(t, y, 1)[0])


def memory_report(series: dict[str, array], pids: dict[str, set[int]], min_span_h: float,
                  from_t_s: dict[str, float] | None = None) -> dict[str, Any]:
    """Per process: samples, span, first / last / max MB and the least-squares slope; which
    slopes are judged (a span of at least ``min_span_h``), the largest of them. ``from_t_s``:
    per process, the samples before this simulated time left out (a host's own warm-up)."""
    per: dict[str, Any] = {}
    from_t_s = from_t_s or {}
    samples = {name: [p for p in zip(a[0::2], a[1::2], strict=True) if p[0] >= from_t_s.get(name, 0.0)]
               for name, a in series.items()}
    for name, pts in sorted(samples.items(), key=lambda kv: (kv[0] != "simbridge", kv[0])):
        if not pts:
            per[name] = {"n": 0, "judged": False, "pids": sorted(pids[name]), "slope_mb_per_h": None}
            continue
        span_h = (pts[-1][0] - pts[0][0]) / 3600.0 if pts else 0.0
        s = slope_mb_per_h(pts)
        per[name] = {"n": len(pts), "span_h": round(span_h, 3), "first_mb": round(pts[0][1], 1),
                     "last_mb": round(pts[-1][1], 1), "max_mb": round(max(p[1] for p in pts), 1),
                     "slope_mb_per_h": None if s is None else round(s, 3),
                     "judged": s is not None and span_h >= min_span_h, "pids": sorted(pids[name])}
    judged = {k: v["slope_mb_per_h"] for k, v in per.items() if v["judged"]}
    hosts = [v for k, v in judged.items() if k not in ("simbridge", "zygote")]
    return {"processes": per, "judged": len(judged),
            "max_slope_mb_per_h": max(judged.values()) if judged else None,
            "max_host_slope_mb_per_h": max(hosts) if hosts else None,
            "all_below_goal": bool(judged) and all(v < SLOPE_GOAL_MB_PER_H for v in judged.values())}


def memory_reports(sampler: RssSampler, min_span_h: float, host_warmup_s: float) -> dict[str, Any]:
    """``rss`` (VmRSS), ``private`` (RssAnon: the process's own heap) and ``shmem`` (RssShmem:
    shared segments it has mapped and touched, zenoh's shared-memory pools), and /dev/shm; a host
    from ``host_warmup_s`` after its first station on (a process that starts late warms up as the
    run did: its first station pages in the code it runs, its caches fill over a DENM's validity).
    ``private_from_run_warmup``: the private measure with every sample after the run's warm-up."""
    start = {h: t + host_warmup_s for h, t in sampler.first_station_t_s.items()}
    start.update({h: math.inf for h in sampler.pids if h.startswith("h") and h not in start})
    series = sampler.samples
    out = {name: memory_report(series[kind], sampler.pids, min_span_h, start)
           for name, kind in (("rss", "VmRSS"), ("private", "RssAnon"), ("shmem", "RssShmem"))}
    out["private_from_run_warmup"] = memory_report(series["RssAnon"], sampler.pids, min_span_h)
    for name, t in sampler.first_station_t_s.items():
        out["private"]["processes"].get(name, {})["first_station_t_s"] = t
    a = series["shm"]["dev_shm"]
    shm = list(zip(a[0::2], a[1::2], strict=True))
    out["dev_shm_zenoh_mb"] = {"first": round(shm[0][1], 1) if shm else None,
                               "last": round(shm[-1][1], 1) if shm else None,
                               "slope_mb_per_h": slope_mb_per_h(shm)}
    return out


def event_report(out: Path) -> dict[str, Any]:
    """Lines in every OBU's log against the count it reported at exit (summed per vid: a restarted
    OBU appends to the same log)."""
    reported: dict[int, int] = defaultdict(int)
    bad_report_lines = 0
    exits = out / EXITS_FILE
    for line in (exits.read_text(encoding="utf-8").splitlines() if exits.exists() else []):
        try:
            d = json.loads(line)
            reported[int(d["vid"])] += int(d["event_lines"])
        except (ValueError, KeyError, TypeError):
            bad_report_lines += 1
    in_logs: dict[int, int] = {}
    for p in (out / "events").glob("obu-*.jsonl"):
        with p.open("rb") as f:
            in_logs[int(p.stem.split("-", 1)[1])] = sum(1 for _ in f)
    vids = sorted(set(reported) | set(in_logs))
    mismatched = [{"vid": v, "in_log": in_logs.get(v), "reported": reported.get(v)} for v in vids
                  if in_logs.get(v, 0) != reported.get(v, -1)]
    return {"obus": len(vids), "events_in_logs": sum(in_logs.values()),
            "events_reported": sum(reported.values()),
            "obus_without_report": sum(1 for v in vids if v not in reported),
            "mismatched": mismatched[:20], "n_mismatched": len(mismatched),
            "bad_report_lines": bad_report_lines,
            "none_lost": not mismatched and bad_report_lines == 0 and bool(vids)}


def run(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    # CAN ports: free reserved blocks (can_base_port 0): a fixed base would need one block per
    # 256 slots, and hours of vehicles reach into blocks that other runs hold
    overrides = [f"cosim.router_port={random.randint(20000, 29999)}", "cosim.can_base_port=0", *args.set]
    if args.duration_s:
        overrides.append(f"traffic.duration_s={args.duration_s}")
    if args.mode == "fleet":
        overrides.append(f"cosim.fleet_hosts={args.fleet_hosts}")
    sc = load_scenario(args.scenario, overrides)
    sampler = RssSampler(args.sample_s, args.warmup_s, out / "memory_samples.txt")
    if args.tracemalloc is not None:  # this process and (by the environment) every OBU host
        os.environ[memtrace.ENV_DIR] = str(args.tracemalloc.resolve())
        os.environ[memtrace.ENV_EVERY_S] = str(args.tracemalloc_every_s)
        os.environ[memtrace.ENV_FROM_S] = str(args.warmup_s)
        sampler.memtrace = memtrace.from_env("simbridge")
    bridge = Bridge(sc, out, fleet=args.mode == "fleet", progress=False, observer=sampler)
    sampler.bridge = bridge

    def stop(*_: object) -> None:  # SIGUSR1: end after this step and report what was sampled
        bridge.abort = bridge.abort or "stopped by SIGUSR1 (bench/soak.py)"

    signal.signal(signal.SIGUSR1, stop)
    t0 = time.perf_counter()
    stopped = ""
    try:
        result = bridge.run()
        sim_s, c = result.sim_s, result.counters
    except CosimError as exc:
        if "SIGUSR1" not in str(exc):
            raise
        stopped, sim_s = str(exc), bridge.t_s
        c = json.loads((out / "cosim.json").read_text()).get("counters", {})
    wall = time.perf_counter() - t0
    cosim = json.loads((out / "cosim.json").read_text())
    host_warmup_s = args.warmup_s if args.host_warmup_s is None else args.host_warmup_s
    mem = memory_reports(sampler, args.min_span_h, host_warmup_s)
    ev = event_report(out)
    return {"scenario": str(args.scenario), "mode": args.mode, "sim_s": sim_s, "stopped": stopped,
            "wall_s": round(wall, 1), "rtf": round(sim_s / wall, 2) if wall > 0 else None,
            "warmup_s": args.warmup_s, "host_warmup_s": host_warmup_s, "sample_s": args.sample_s,
            "slope_goal_mb_per_h": SLOPE_GOAL_MB_PER_H,
            "memory": mem, "events": ev,
            "obus_started": c.get("obus_started"), "hosts_started": c.get("hosts_started"),
            "faults": len(cosim["faults"]), "fault_kinds": sorted({f["kind"] for f in cosim["faults"]}),
            "ok": bool(mem["private"]["all_below_goal"] and ev["none_lost"] and not cosim["faults"]
                       and not stopped)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", type=Path, default=SCENARIO_DIR / "soak.toml")
    p.add_argument("--duration-s", type=float, default=0.0, help="simulated s (default: the scenario's)")
    p.add_argument("--warmup-s", type=float, default=1800.0, help="no samples before this simulated time")
    p.add_argument("--host-warmup-s", type=float, default=None,
                   help="a host's samples from this long after its first station (default: --warmup-s)")
    p.add_argument("--sample-s", type=float, default=60.0, help="simulated seconds between samples")
    p.add_argument("--min-span-h", type=float, default=1.0, help="judge a slope only over this many hours")
    p.add_argument("--mode", choices=("process", "fleet"), default="process")
    p.add_argument("--fleet-hosts", type=int, default=2)
    p.add_argument("--tracemalloc", type=Path, metavar="DIR",
                   help="debug: tracemalloc reports (obu/io/memtrace.py) of simbridge and the hosts here")
    p.add_argument("--tracemalloc-every-s", type=float, default=600.0, help="simulated s between them")
    p.add_argument("--out", type=Path, help="keep the run folder here (default: a temporary one)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        report = run(args, args.out)
    else:
        with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp:
            report = run(args, Path(tmp))
    print(json.dumps(report, sort_keys=True))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
