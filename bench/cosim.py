"""Co-simulation speed: real-time factor (simulated s per wall s) of the paper scenario per mode.

Runs the paper scenario shortened to ``--duration-s`` (default 300 s; the full road, demand and
blockage) in process mode, fleet mode and in-process mode at 3 % equipment, and in fleet mode
at 100 % equipment (``fleet_full``, about 500 OBUs on the road once it has filled). Each run
goes to a temporary folder. The LAST line printed is one JSON object:

    {"rtf": {"process": .., "fleet": .., "inprocess": .., "fleet_full": ..}, "peak_rss_mb": ..,
     "duration_s": .., "obus": {...}, "faults": {...}}

``peak_rss_mb`` is the largest resident set of simbridge or of any one OBU host process.
Targets (issue 5): process >= 50, inprocess >= 5 x process, fleet_full >= 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--duration-s", type=float, default=300.0)
    p.add_argument("--fleet-hosts", type=int, default=2, help="obu fleet processes for fleet_full")
    p.add_argument("--modes", default="process,fleet,inprocess,fleet_full",
                   help="comma-separated subset of the four runs (default all)")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    rtf: dict[str, float] = {}
    info: dict[str, dict] = {}
    for key, mode, alpha, extra in (
        ("process", "process", 0.03, []),
        ("fleet", "fleet", 0.03, []),
        ("inprocess", "inprocess", 0.03, []),
        ("fleet_full", "fleet", 1.0, [f"cosim.fleet_hosts={args.fleet_hosts}"]),
    ):
        if key not in args.modes.split(","):
            continue
        r, i = _run(mode, alpha, args.duration_s, extra)
        rtf[key] = round(r, 2)
        info[key] = i
        print(f"{key:11s} rtf {r:8.2f}  {i}", flush=True)
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    print(json.dumps({"rtf": rtf, "peak_rss_mb": round(max(own, kids), 1), "duration_s": args.duration_s,
                      "runs": info}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
