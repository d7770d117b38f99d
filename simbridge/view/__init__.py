"""A live web view of a co-simulation (``simbridge run ... --view``) or of a finished run folder
(``simbridge view RUN_DIR``), served on 127.0.0.1 only.

``model`` (pure: what is shown), ``sources`` (the run loop's observer, the event-log tail, the
replay of a run folder), ``server`` (aiohttp: page, websocket, Host/Origin checks), ``static/``
(the page: plain canvas, no library fetched from anywhere). Needs the ``view`` extra (aiohttp).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

from obu.cli import port_number, positive_float
from obu.core.config import ConfigError

log = logging.getLogger(__name__)

MISSING = "the live view needs aiohttp: pip install 'jamfront-obu[view]'"


def road_info(scenario: Any = None, run_json: dict[str, Any] | None = None) -> dict[str, Any]:
    """The road the page draws: length, carriageways, lanes (from a scenario or a run.json)."""
    if scenario is not None:
        road = scenario.traffic.road
        return {"length_m": float(road.length_m), "carriageways": int(road.carriageways),
                "lanes": int(road.lanes), "duration_s": float(scenario.traffic.duration_s),
                "name": str(getattr(scenario, "name", ""))}
    tree = (run_json or {}).get("scenario", {})
    road = tree.get("road", {})
    return {"length_m": float(road.get("length_m", 5000.0)), "carriageways": int(road.get("carriageways", 2)),
            "lanes": int(road.get("lanes", 2)),
            "duration_s": float(tree.get("traffic", {}).get("duration_s", 0.0)),
            "name": str((run_json or {}).get("scenario_name") or "")}


class LiveView:
    """The view of one run: ``observer`` goes to the run loop; ``start()`` prints nothing, returns the URL."""

    def __init__(self, scenario: Any, out_dir: Path, *, port: int = 0, rate_hz: float = 4.0,
                 spacetime_dt_s: float = 2.0) -> None:
        try:
            from simbridge.view.server import ViewServer
        except ImportError as exc:
            raise ConfigError(f"{MISSING} ({exc})") from exc
        from simbridge.view.model import ViewModel
        from simbridge.view.sources import LiveObserver, LiveSource

        self.observer = LiveObserver(spacetime_dt_s)
        self.model = ViewModel(road_info(scenario))
        source = LiveSource(self.observer, Path(out_dir))
        self.server = ViewServer(self.model, source, port=port, rate_hz=rate_hz)

    def start(self) -> str:
        return self.server.start()

    def stop(self) -> None:
        self.server.stop()


def hold(seconds: float | None) -> None:
    """Keep serving: ``seconds`` (None: until Ctrl-C)."""
    try:
        if seconds is None:
            while True:
                time.sleep(3600)
        elif seconds > 0:
            time.sleep(seconds)
    except KeyboardInterrupt:
        pass


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", type=Path, help="a run folder written by `simbridge run`")
    p.add_argument("--port", type=port_number, default=0,
                   help="port on 127.0.0.1 (default: a free one, printed)")
    p.add_argument("--speed", type=positive_float, default=20.0, help="replay speed: simulated s per wall s")
    p.add_argument("--seconds", type=float, default=None,
                   help="serve this long, then exit (default: until Ctrl-C)")


def main_view(args: argparse.Namespace) -> int:
    import json

    try:
        from simbridge.view.model import ViewModel
        from simbridge.view.server import ViewServer
        from simbridge.view.sources import ReplaySource
    except ImportError as exc:
        log.error("%s (%s)", MISSING, exc)
        return 2
    run_dir = Path(args.run_dir)
    rj = run_dir / "run.json"
    if not rj.exists():
        log.error("%s: no run.json: not a run folder", run_dir)
        return 2
    try:
        source = ReplaySource(run_dir, speed=args.speed)
        model = ViewModel(road_info(run_json=json.loads(rj.read_text())))
        server = ViewServer(model, source, port=args.port)
    except (OSError, ValueError) as exc:
        log.error("%s: %s", run_dir, exc)
        return 2
    url = server.start()
    print(f"live view of {run_dir}: {url}", flush=True)
    try:
        hold(args.seconds)
    finally:
        server.stop()
    return 0
