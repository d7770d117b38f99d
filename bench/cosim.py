"""Co-simulation speed: real-time factor (simulated s per wall s) of the paper scenario per mode.

Runs the paper scenario shortened to ``--duration-s`` (default 300 s; the full road, demand and
blockage) in process mode, fleet mode and in-process mode at 3 % equipment, and in fleet mode
at 100 % equipment (``fleet_full``, about 500 OBUs on the road once it has filled). Each run
goes to a temporary folder. The LAST line printed is one JSON object:

    {"rtf": {"process": .., "fleet": .., "inprocess": .., "fleet_full": ..}, "peak_rss_mb": ..,
     "duration_s": .., "obus": {...}, "faults": {...}}

``peak_rss_mb`` is the largest resident set of simbridge or of any one OBU host process.
Targets (issue 5): process >= 50, inprocess >= 5 x process, fleet_full >= 2.

Each run is made in a fresh Python process (``--one MODE``), as a user would start it: a run
made after a co-simulation in the same interpreter shares it with that run's leftovers (zenoh's
runtime threads, a larger heap for the garbage collector), which cost the in-process run ~5 %.
The modules every mode imports on its first run (pyarrow's recorder, the traffic engine) are
imported before the clock starts, in every mode alike.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import simbridge.recorder  # (imported before the clock starts, see above)
import simbridge.traffic.engine  # noqa: F401
from simbridge import cosim
from simbridge.inprocess import run_inprocess
from simbridge.scenario import SCENARIO_DIR, load_scenario


def _run(mode: str, alpha: float, duration_s: float, extra: list[str]) -> tuple[float, dict]:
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
    return result.sim_s / wall, {"obus": result.counters.get("obus_started", 0), "faults": faults,
                                 "wall_s": round(wall, 2)}


RUNS = (  # key, run mode, equipment rate
    ("process", "process", 0.03),
    ("fleet", "fleet", 0.03),
    ("inprocess", "inprocess", 0.03),
    ("fleet_full", "fleet", 1.0),
)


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
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.one:
        _key, mode, alpha = next(r for r in RUNS if r[0] == args.one)
        extra = [f"cosim.fleet_hosts={args.fleet_hosts}"] if args.one == "fleet_full" else []
        r, i = _run(mode, alpha, args.duration_s, extra)
        print(json.dumps({"rtf": r, "info": i, "peak_rss_mb": _peak_rss_mb()}))
        return 0
    rtf: dict[str, float] = {}
    info: dict[str, dict] = {}
    peak = 0.0
    for key, _mode, _alpha in RUNS:
        if key not in args.modes.split(","):
            continue
        cmd = [sys.executable, __file__, "--one", key, "--duration-s", str(args.duration_s),
               "--fleet-hosts", str(args.fleet_hosts)]
        out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout  # stderr shows
        one = json.loads(out.strip().splitlines()[-1])
        rtf[key] = round(one["rtf"], 2)
        info[key] = one["info"]
        peak = max(peak, one["peak_rss_mb"])
        print(f"{key:11s} rtf {one['rtf']:8.2f}  {one['info']}", flush=True)
    if "process" in rtf and "inprocess" in rtf:
        info["inprocess_over_process"] = round(rtf["inprocess"] / rtf["process"], 2)
    print(json.dumps({"rtf": rtf, "peak_rss_mb": peak, "duration_s": args.duration_s, "runs": info},
                     sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
