"""Where an OBU process's CPU goes inside a co-simulation run, per function (``obu/io/parttimes.py``).

Runs ``bench/cosim.py --one MODE`` (each run a fresh process, as there) with ``OBU_PART_TIMES`` set,
so that every OBU process wraps the functions of ``obu.io.parttimes.PARTS`` with a thread CPU
clock and reports them at its end; sums the reports of all OBU processes of the run (the
zygote's own is left out). ``--security on,off`` (or ``--wire jf1,denm``) compares variants, the
runs interleaved (A B, B A, ...) ``--repeat`` times. The LAST line printed is one JSON object:

    {"mode": .., "duration_s": .., "variants": {V: {"rtf": [..], "main_thread_user_s": [..],
     "process_user_s": [..], "parts": {PART: {"calls": median, "cpu_s": median, "us_per_call": ..}}}},
     "difference": {PART: cpu_s of the first variant minus the second (medians)}}

``us_per_call`` is the in-run cost of one call, to set beside a warm microbenchmark
(``bench/secured_cost.py``): a run's OBU processes take turns on the cores and run cold. The
wrappers add about a microsecond per call, so rtf here is a little below ``bench/cosim.py``'s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from obu.io.parttimes import PARTS_ENV  # noqa: E402


def _one(mode: str, duration_s: float, flag: str, variant: str) -> dict:
    """One run: its rtf and the sums over its OBU processes' reports."""
    with tempfile.TemporaryDirectory(prefix="bench-parts-") as out:
        cmd = [sys.executable, str(ROOT / "bench" / "cosim.py"), "--one", mode,
               "--duration-s", str(duration_s)]
        if variant:
            cmd += [flag, variant]
        env = {**os.environ, PARTS_ENV: out}
        line = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True, env=env).stdout
        rtf = json.loads(line.strip().splitlines()[-1])["rtf"]
        reports = [json.loads(p.read_text()) for p in sorted(Path(out).glob("parts-*.json"))]
    obus = [r for r in reports if r["command"] in ("run", "fleet")]
    parts: dict[str, dict[str, float]] = {}
    for r in obus:
        for name, got in r["parts"].items():
            acc = parts.setdefault(name, {"calls": 0, "cpu_s": 0.0})
            acc["calls"] += got["calls"]
            acc["cpu_s"] += got["cpu_s"]
    return {"rtf": round(rtf, 2), "processes": len(obus),
            "main_thread_user_s": round(sum(r["main_thread"]["user_s"] for r in obus), 2),
            "process_user_s": round(sum(r["process"]["user_s"] for r in obus), 2), "parts": parts}


def _median_parts(runs: list[dict]) -> dict[str, dict[str, float]]:
    names = sorted({n for r in runs for n in r["parts"]})
    out = {}
    for n in names:
        calls = statistics.median(r["parts"].get(n, {}).get("calls", 0) for r in runs)
        cpu = statistics.median(r["parts"].get(n, {}).get("cpu_s", 0.0) for r in runs)
        out[n] = {"calls": calls, "cpu_s": round(cpu, 3),
                  "us_per_call": round(1e6 * cpu / calls, 1) if calls else None}
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", default="process", choices=("process", "fleet", "fleet_full"))
    p.add_argument("--duration-s", type=float, default=1200.0)
    p.add_argument("--security", default="", help="comma-separated obu.ivc.security values to compare")
    p.add_argument("--wire", default="", help="comma-separated wire formats to compare")
    p.add_argument("--repeat", type=int, default=1)
    args = p.parse_args()
    if args.security and args.wire:
        p.error("compare either wire formats or security settings, not both")
    flag = "--security" if args.security else "--wire"
    variants = [v for v in (args.security or args.wire).split(",") if v] or [""]
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    for rep in range(max(1, args.repeat)):
        for v in variants if rep % 2 == 0 else variants[::-1]:
            one = _one(args.mode, args.duration_s, flag, v)
            runs[v].append(one)
            print(f"{v or '-':5s} rtf {one['rtf']:7.2f}  main-thread user {one['main_thread_user_s']:6.2f} s"
                  f"  processes {one['processes']}", flush=True)
    result: dict = {"mode": args.mode, "duration_s": args.duration_s, "variants": {}}
    for v, rs in runs.items():
        result["variants"][v or "default"] = {
            "rtf": [r["rtf"] for r in rs], "main_thread_user_s": [r["main_thread_user_s"] for r in rs],
            "process_user_s": [r["process_user_s"] for r in rs], "parts": _median_parts(rs)}
    if len(variants) == 2:
        a, b = (result["variants"][v]["parts"] for v in variants)
        result["difference"] = {n: round(a.get(n, {}).get("cpu_s", 0.0) - b.get(n, {}).get("cpu_s", 0.0), 3)
                                for n in sorted(set(a) | set(b))}
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
