"""What a co-simulation run reports (shell): its counters, and ``cosim.json`` in the run folder."""

from __future__ import annotations

import json
import logging
from dataclasses import asdict
from typing import Any

from simbridge.cosim.pacing import RateKeeper

log = logging.getLogger(__name__)


def write_report(bridge: Any, engine: Any, wall: float, keeper: RateKeeper | None) -> dict[str, int]:
    """The run's counters; ``cosim.json`` written (the run's settings, ports, hosts, faults, rtf)."""
    counters = {**bridge.counters, "bad_messages": bridge.control.bad_messages,
                "control_refused": bridge.control.refused,
                "frames_sent": bridge.bank.frames_sent, "frame_send_errors": bridge.bank.send_errors,
                **bridge.bank.counters}
    if bridge.capture is not None:
        counters.update(bridge.capture.counters())
    blocks = bridge.bank.port_blocks
    info = {"mode": bridge.mode, "settings": asdict(bridge.settings), "run_id": bridge.run_id,
            "can_base_port": bridge.settings.can_base_port or (blocks[0] if blocks else None),
            "can_port_blocks": blocks, "router_endpoint": bridge.control.endpoint,
            "counters": counters, "faults": bridge.faults, "ended_early": bridge.abort or None,
            "hosts": {h.host_id: {"joined": h.joined, "capacity": h.capacity, "assigned": h.assigned,
                                  "rejoins": h.rejoins} for h in bridge.pool.hosts.values()},
            "obu_frames_rejected_by_reason": dict(sorted(bridge.bank.rejected.items())),
            "acks_ignored": dict(sorted(bridge.barrier.ignored.items())),
            "wall_s": wall, "sim_s": engine.t_s, "rtf": engine.t_s / wall if wall > 0 else None,
            "realtime": keeper.summary() if keeper is not None else None,
            "attack": bridge.attack.report if bridge.attack is not None else None}
    (bridge.out / "cosim.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    if keeper is not None:
        log.info("real time x%g: %s", bridge.settings.realtime_factor, keeper.summary())
    return counters
