"""Co-simulation speed: real-time factor (simulated s per wall s) of the paper scenario per mode.

Runs the paper scenario shortened to ``--duration-s`` (default 300 s; the full road, demand and
blockage) in process mode, fleet mode and in-process mode at 3 % equipment, and in fleet mode
at 100 % equipment (``fleet_full``, about 500 OBUs on the road once it has filled). Each run
goes to a temporary folder. The LAST line printed is one JSON object:

    {"rtf": {"process": .., "fleet": .., "inprocess": .., "fleet_full": ..}, "peak_rss_mb": ..,
     "duration_s": .., "runs": {MODE: {"obus": .., "faults": .., "wall_s": .., "steps": ..,
     "cpu_s": .., "cpu_s_simbridge": .., "cpu_s_children": .., "cpu_ms_per_step": ..}}}

``peak_rss_mb`` is the largest resident set of simbridge or of any one OBU host process.
``cpu_s`` splits into simbridge's own process (with its zenoh router; in-process mode: the cores)
and the processes it started (OBU hosts and zygote; in-process mode: the traffic's child).
``cpu_ms_per_step`` is all of it per traffic step: on this 2-core machine a run can reach rtf R
only if it stays below 2 * dt_s / R (5 ms per 0.25 s step at rtf 100).
Targets: issue 5 set process >= 50, inprocess >= 5 x process, fleet_full >= 2; issue 14 raised
them to process >= 100, inprocess >= 250 and fleet_full >= 5, all over the full 1200 s.

``--wire jf1,denm`` runs every mode with each wire format (``obu.ivc.wire``), the formats
interleaved per mode (A/B on a shared machine), ``--repeat`` times; then ``rtf`` is keyed by
wire (the median of the repeats), and ``denm_over_jf1`` gives the ratio per mode (target of
issue 11: process >= 0.9).

``--security on,off`` does the same for ``obu.ivc.security`` (signed against unsigned frames, the
runs interleaved); then ``security_on_over_off`` gives the ratio per mode (target of issue 12:
process >= 0.9). A fixed ``security.salt`` keeps the runs comparable. With either comparison,
``pair_ratios`` gives the first variant's rtf over the second's, repeat by repeat (the two runs of
a repeat are neighbours in time, so a drift of the machine's speed moves both), and ``cpu_s``
the CPU seconds of every run (all processes).

Each run is made in a fresh Python process (``--one MODE``), as a user would start it: a run
made after a co-simulation in the same interpreter shares it with that run's leftovers (zenoh's
runtime threads, a larger heap for the garbage collector), which cost the in-process run ~5 %.
The modules every mode imports on its first run (pyarrow's recorder, the traffic engine, the
denm codec, the security layer) are imported before the clock starts, in every mode alike.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import obu.wire.ivc_denm  # (pycrate's DENM module, for wire = denm)
import obu.wire.secsigner  # noqa: F401  (pycrate's IEEE 1609.2 module and cryptography: security on)
import simbridge.recorder  # (imported before the clock starts, see above)
import simbridge.security  # (the run PKI: pycrate certificates)
import simbridge.traffic.engine  # noqa: F401
from simbridge import cosim
from simbridge.inprocess import run_inprocess
from simbridge.scenario import SCENARIO_DIR, load_scenario


def _run(mode: str, alpha: float, duration_s: float, extra: list[str]) -> tuple[float, dict]:
    from simbridge.canbus import PortsInUseError

    for attempt in range(4):  # another run on this machine may hold the random ports: draw again
        try:
            return _run_once(mode, alpha, duration_s, extra)
        except PortsInUseError:
            if attempt == 3:
                raise
    raise AssertionError("unreachable")


def _run_once(mode: str, alpha: float, duration_s: float, extra: list[str]) -> tuple[float, dict]:
    overrides = [f"traffic.duration_s={duration_s}", f"equipment.alpha={alpha}",
                 f"cosim.router_port={random.randint(20000, 29999)}",
                 f"cosim.can_base_port={random.randint(30000, 37000)}", *extra]
    sc = load_scenario(SCENARIO_DIR / "paper.toml", overrides)
    with tempfile.TemporaryDirectory(prefix=f"bench-cosim-{mode}-") as out:
        t0 = time.perf_counter()
        if mode == "inprocess":
            result = run_inprocess(sc, out, progress=False)
        else:
            result = getattr(cosim, f"run_{mode}")(sc, out, progress=False)
        wall = time.perf_counter() - t0
        faults = 0
        cj = Path(out) / "cosim.json"
        if cj.exists():
            faults = len(json.loads(cj.read_text())["faults"])
        for host_log in sorted((Path(out) / "logs").glob("host-*.log")) if faults else ():
            text = host_log.read_text(errors="replace")
            if "Traceback" in text:  # a host died: say why before its folder goes
                print(f"{host_log.name}:\n{text[text.index('Traceback'):][:3000]}", file=sys.stderr)
    return result.sim_s / wall, {"obus": result.counters.get("obus_started", 0), "faults": faults,
                                 "wall_s": round(wall, 2), "steps": round(result.sim_s / sc.traffic.dt_s)}


RUNS = (  # key, run mode, equipment rate
    ("process", "process", 0.03),
    ("fleet", "fleet", 0.03),
    ("inprocess", "inprocess", 0.03),
    ("fleet_full", "fleet", 1.0),
)


def _cpu_s() -> dict[str, float]:
    """CPU seconds of this run, user + system (less sensitive to a loaded machine than the wall
    clock): ``cpu_s`` in all, ``cpu_s_simbridge`` of this process (the bridge with its zenoh
    router's threads; in-process mode the cores) and ``cpu_s_children`` of every process it
    waited for (the OBU hosts and the zygote; in-process mode the traffic's child)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    own_s, kids_s = own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime
    return {"cpu_s": round(own_s + kids_s, 2), "cpu_s_simbridge": round(own_s, 2),
            "cpu_s_children": round(kids_s, 2)}


def _peak_rss_mb() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return round(max(own, kids), 1)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--duration-s", type=float, default=300.0)
    p.add_argument("--fleet-hosts", type=int, default=2, help="obu fleet processes for fleet_full")
    p.add_argument("--modes", default="process,fleet,inprocess,fleet_full",
                   help="comma-separated subset of the four runs (default all)")
    p.add_argument("--one", choices=[key for key, _, _ in RUNS],
                   help="make only this run, here, and print its JSON line (used by the bench itself)")
    p.add_argument("--wire", default="",
                   help="comma-separated wire formats to compare (jf1,denm); default: the config's")
    p.add_argument("--security", default="",
                   help="comma-separated obu.ivc.security values to compare (on,off)")
    p.add_argument("--repeat", type=int, default=1,
                   help="runs per mode and variant (with --wire / --security)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="with --one: a scenario override (TOML value), e.g. 'cosim.host_sched=\"normal\"'")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.one:
        _key, mode, alpha = next(r for r in RUNS if r[0] == args.one)
        extra = [f"cosim.fleet_hosts={args.fleet_hosts}"] if args.one == "fleet_full" else []
        if args.wire:
            extra.append(f'obu.ivc.wire="{args.wire}"')
        if args.security:
            extra += [f'obu.ivc.security="{args.security}"', 'security.salt="bench-cosim-fixed-salt"']
        r, i = _run(mode, alpha, args.duration_s, extra + args.set)
        cpu = _cpu_s()
        # what a step costs in all (2 cores at rtf R leave 2 * dt_s / R of CPU per step)
        cpu["cpu_ms_per_step"] = round(1000.0 * cpu["cpu_s"] / max(i["steps"], 1), 3)
        print(json.dumps({"rtf": r, "info": {**i, **cpu}, "peak_rss_mb": _peak_rss_mb()}))
        return 0
    if args.security and "," in args.wire:
        p.error("compare either wire formats or security settings, not both")
    # the variants compared: wire formats or security settings (each run is "--wire W" or "--security S")
    flag = "--security" if args.security else "--wire"
    wires = [w for w in (args.security or args.wire).split(",") if w] or [""]
    rtf: dict[str, dict[str, list[float]]] = {w: {} for w in wires}
    cpu: dict[str, dict[str, list[float]]] = {w: {} for w in wires}
    info: dict[str, dict] = {}
    peak = 0.0
    for key, _mode, _alpha in RUNS:
        if key not in args.modes.split(","):
            continue
        for rep in range(max(1, args.repeat)):
            for w in (wires if rep % 2 == 0 else wires[::-1]):  # A B, B A, ...: fair under load
                one = _one(key, args, w, flag)
                rtf[w].setdefault(key, []).append(one["rtf"])
                cpu[w].setdefault(key, []).append(one["info"].get("cpu_s", float("nan")))
                info[f"{key}/{w}" if w else key] = one["info"]
                peak = max(peak, one["peak_rss_mb"])
                print(f"{key:11s} {w or '-':5s} rtf {one['rtf']:8.2f}  {one['info']}", flush=True)
    med = {w: {k: round(statistics.median(v), 2) for k, v in by.items()} for w, by in rtf.items()}
    result: dict = {"peak_rss_mb": peak, "duration_s": args.duration_s, "runs": info}
    if len(wires) == 1:
        result["rtf"] = med[wires[0]]
        if wires[0]:
            result[flag.lstrip("-")] = wires[0]
        if flag == "--security" and args.wire:
            result["wire"] = args.wire
    else:
        result["rtf"] = med
        result["samples"] = {w: {k: [round(x, 2) for x in v] for k, v in by.items()} for w, by in rtf.items()}
        if "jf1" in med and "denm" in med:
            result["denm_over_jf1"] = {k: round(med["denm"][k] / med["jf1"][k], 3) for k in med["jf1"]}
        if "on" in med and "off" in med:
            result["security_on_over_off"] = {k: round(med["on"][k] / med["off"][k], 3) for k in med["off"]}
        a, b = wires[0], wires[1]  # the runs of a repeat are neighbours in time: their ratio, pair by pair
        result["pair_ratios"] = {k: [round(x / y, 3) for x, y in zip(rtf[a][k], rtf[b][k], strict=True)]
                                 for k in rtf[b]}
        result["cpu_s"] = {w: {k: [round(x, 2) for x in v] for k, v in by.items()} for w, by in cpu.items()}
    flat = med[wires[0]]
    if "process" in flat and "inprocess" in flat:
        info["inprocess_over_process"] = round(flat["inprocess"] / flat["process"], 2)
    print(json.dumps(result, sort_keys=True))
    return 0


def _one(key: str, args: argparse.Namespace, variant: str, flag: str = "--wire") -> dict:
    cmd = [sys.executable, __file__, "--one", key, "--duration-s", str(args.duration_s),
           "--fleet-hosts", str(args.fleet_hosts)] + ([flag, variant] if variant else [])
    if flag == "--security" and args.wire:
        cmd += ["--wire", args.wire]
    out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout  # stderr shows
    return json.loads(out.strip().splitlines()[-1])


if __name__ == "__main__":
    sys.exit(main())
