"""``open_traffic(scenario)``: the traffic backend the scenario's ``[traffic] backend`` names.

The one place that knows the backends (``simbridge.traffic.backend``); the SUMO one is imported
only when asked for, so a run of the built-in engine never needs libsumo.
"""

from __future__ import annotations

from typing import Any

from obu.core.config import ConfigError
from simbridge.traffic.backend import BACKENDS, TrafficBackend


def check_traffic(scenario: Any) -> None:
    """A ConfigError for a backend that is unknown or not installed, without building the world
    (``open_traffic`` asks here first; so does a caller that opens it in another process)."""
    backend = getattr(scenario.traffic, "backend", "builtin")
    if backend == "sumo":
        from simbridge.sumo.backend import import_libsumo

        import_libsumo()
    elif backend != "builtin":
        raise ConfigError(f"[traffic] backend = {backend!r}: use one of {', '.join(BACKENDS)}")


def open_traffic(scenario: Any) -> TrafficBackend:
    """A fresh traffic world for ``scenario`` (call ``close()`` on it when done)."""
    check_traffic(scenario)
    if getattr(scenario.traffic, "backend", "builtin") == "sumo":
        from simbridge.sumo.backend import SumoTraffic

        return SumoTraffic.from_scenario(scenario)
    from simbridge.traffic.engine import TrafficEngine

    return TrafficEngine.from_scenario(scenario)
