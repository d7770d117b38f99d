"""Multi-process co-simulation: the traffic engine against real OBU processes (docs/cosim.md).

``run_process``: one ``obu run --cosim-run`` process per equipped vehicle (a warm pool of
pre-started processes is assigned stations over the control channel). ``run_fleet``: ``obu fleet``
processes hosting many OBUs each. Both write the run folder of docs/DESIGN.md and, in lockstep,
the same event logs as ``run_inprocess`` for the same scenario and seed.

The package, one object per module: ``settings`` (the ``[cosim]`` section), ``pacing`` (the rate
keeper of real-time mode), ``barrier`` (what a lockstep step still waits for; pure), ``control``
(the control channel over zenoh), ``hosts`` (the OBU host processes) and ``bridge`` (the run loop).
The vehicle buses are ``simbridge/canbus.py``'s bank, shared with the in-process mode.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from obu.io.gcpolicy import collecting_less
from simbridge.cosim.bridge import Bridge
from simbridge.cosim.hosts import CosimError
from simbridge.cosim.pacing import RateKeeper
from simbridge.cosim.settings import CosimSettings, full_obu_tree
from simbridge.inprocess import RunResult

__all__ = ["Bridge", "CosimError", "CosimSettings", "RateKeeper", "full_obu_tree", "run_fleet", "run_process"]


def run_process(scenario: Any, out_dir: str | Path, *, progress: bool = True,
                observer: Any = None) -> RunResult:
    """One OBU process per equipped vehicle (warm pool), zenoh radio, lockstep or real time."""
    with collecting_less():
        return Bridge(scenario, out_dir, fleet=False, progress=progress, observer=observer).run()


def run_fleet(scenario: Any, out_dir: str | Path, *, progress: bool = True,
              observer: Any = None) -> RunResult:
    """``[cosim] fleet_hosts`` ``obu fleet`` processes host all OBUs (for high equipment rates)."""
    with collecting_less():
        return Bridge(scenario, out_dir, fleet=True, progress=progress, observer=observer).run()
