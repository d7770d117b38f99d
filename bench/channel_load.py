"""Channel load at an equipment rate: the paper scenario's broadcasts on the simulated channel.

Runs the paper scenario (``--alpha``, default 1.0: every vehicle equipped; ``--duration-s``) in
in-process mode (its event logs are byte-identical to the process and fleet modes', and the
figures come from the logs, so they are the same as fleet_full's) and prints the channel load of
simbridge/analysis/channel_load.py as one JSON object on the LAST line, with the estimate for
security on (``--sec-broadcast-bytes`` per broadcast for the signed sender frame with its
certificate, ``--sec-message-bytes`` per carried DENM for its signature and certificate; 0 to
skip) when the run is unsigned (``--set obu.ivc.security=\"off\"``; a signed run, the default, logs
the signed sizes, so ``load`` is then the measured load with security and no estimate is added),
and the comparison with what an 802.11p channel delivers (``--channel-bps``, about half of 6 Mbit/s).
``--set`` passes scenario overrides (``--set obu.ivc.channel_share_bps=0`` for no budget).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from simbridge.analysis.channel_load import channel_load
from simbridge.analysis.runfolder import load_run
from simbridge.inprocess import run_inprocess
from simbridge.scenario import SCENARIO_DIR, load_scenario

PRACTICAL_BPS = 3_000_000  # about half of the 6 Mbit/s 802.11p default rate (docs/v2x.md)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--alpha", type=float, default=1.0)
    p.add_argument("--duration-s", type=float, default=600.0)
    # measured on the security branch (s1-secwire, 733f41a) at 100 %: a broadcast of n DENMs is
    # 326 + 384 n bytes signed against 55 + 144 n unsigned (its sender frame carries the full
    # certificate at a 2 s cycle: at least once a second)
    p.add_argument("--sec-broadcast-bytes", type=int, default=271)
    p.add_argument("--sec-message-bytes", type=int, default=240)
    p.add_argument("--channel-bps", type=float, default=PRACTICAL_BPS)
    p.add_argument("--out", type=Path, help="keep the run folder here (default: a temporary one)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--from-run", type=Path, help="no run: the figures of this run folder (made with the same "
                   "--alpha and --set; a run ended early: --duration-s its end, broadcasts after it dropped)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    sc = load_scenario(SCENARIO_DIR / "paper.toml", [f"equipment.alpha={args.alpha}",
                                                     f"traffic.duration_s={args.duration_s}", *args.set])
    cfg = sc.obu_config()
    with tempfile.TemporaryDirectory(prefix="bench-load-") as tmp:
        out = args.out or Path(tmp)
        t0 = time.perf_counter()
        if args.from_run is not None:
            out = args.from_run
            rj = out / "run.json"  # (absent if the run was interrupted)
            counters = json.loads(rj.read_text()).get("counters", {}) if rj.exists() else {}
        else:
            counters = run_inprocess(sc, out, progress=False).counters
        wall = time.perf_counter() - t0
        run = load_run(out)
        run.logs = {vid: [e for e in evs if e.t_s <= args.duration_s] for vid, evs in run.logs.items()}
        kw = {"cycle_s": cfg.cycle_s, "range_m": cfg.range_m, "duration_s": args.duration_s,
              "frame_per_message": cfg.wire != "jf1"}
        load = channel_load(run.logs, run.traj, **kw)
        report = {"alpha": args.alpha, "duration_s": args.duration_s, "wire": cfg.wire, "mode": "inprocess",
                  "overrides": args.set, "wall_s": round(wall, 1), "channel_bps": args.channel_bps,
                  "load": load, "load_over_channel": _over(load, args.channel_bps),
                  "core": {k: v for k, v in counters.items() if k.startswith("core_budget")
                           or k in ("core_packets_sent", "core_store_capacity", "obus_started")}}
        report["security"] = "on" if cfg.secured else "off"
        # with security on the logged broadcast sizes are the signed packets': nothing to add
        if not cfg.secured and (args.sec_broadcast_bytes or args.sec_message_bytes):
            sec = channel_load(run.logs, run.traj, extra_bytes_per_broadcast=args.sec_broadcast_bytes,
                               extra_bytes_per_message=args.sec_message_bytes, **kw)
            report["security_estimate"] = sec
            report["security_estimate_over_channel"] = _over(sec, args.channel_bps)
    print(json.dumps(report, sort_keys=True))
    return 0


def _over(load: dict, channel_bps: float) -> dict[str, float | None]:
    """The offered load within range as a fraction of the channel (mean and max over (receiver, cycle))."""
    i = load["in_range_bps"]
    return {k: None if i[k] is None else round(i[k] / channel_bps, 3) for k in ("mean", "p95", "max")}



if __name__ == "__main__":
    sys.exit(main())
