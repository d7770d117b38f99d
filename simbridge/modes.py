"""The run modes: one scenario run in-process or as a co-simulation (``simbridge/cosim/``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from obu.core.config import ConfigError

MODES = ("inprocess", "process", "fleet")


def run_mode(mode: str, scenario: Any, out_dir: Path, *, progress: bool = True, observer: Any = None) -> Any:
    """Run one scenario in ``mode``; returns the mode's RunResult (``observer``: the live view's)."""
    if mode == "inprocess":
        from simbridge.inprocess import run_inprocess

        return run_inprocess(scenario, out_dir, progress=progress, observer=observer)
    if mode not in ("process", "fleet"):
        raise ConfigError(f"mode {mode!r}: use one of {', '.join(MODES)}")
    try:
        from simbridge import cosim
    except ImportError as exc:
        raise ConfigError(f"mode {mode!r} needs simbridge/cosim/, which is not available: {exc}") from exc
    func = getattr(cosim, f"run_{mode}", None)
    if func is None:
        raise ConfigError(f"simbridge.cosim has no run_{mode}()")
    return func(scenario, out_dir, progress=progress, observer=observer)


def result_info(result: Any, mode: str) -> dict[str, Any]:
    wall, sim = (float(getattr(result, k, math.nan)) for k in ("wall_s", "sim_s"))
    return {"mode": mode, "wall_s": wall, "sim_s": sim,
            "rtf": sim / wall if wall and math.isfinite(wall) and wall > 0 else None}
