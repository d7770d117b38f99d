"""The frames OBUs write on their output buses, as simbridge logs them (``obu_frames.jsonl``)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from obu.wire.canframes import JamWarningFrame, ObuStatusFrame

_WARNING_COUNTER = ("jam_warnings_none", "jam_warnings", "jam_warnings_cleared")  # by JamWarning State
_json_line = json.JSONEncoder(sort_keys=True).encode  # json.dumps(.., sort_keys=True), one encoder


@dataclass(frozen=True, slots=True)
class ObuOutput:
    """One decoded frame the OBU of vehicle ``vid`` wrote, drained at simulated time ``t_s``."""

    vid: int
    t_s: float
    frame: JamWarningFrame | ObuStatusFrame


def count_and_format(outputs: list[ObuOutput], counters: dict[str, int]) -> list[str]:
    """Each output's line of ``obu_frames.jsonl`` (sorted keys), counted in ``counters`` (the bank's)."""
    c = counters
    lines = []
    for o in outputs:
        frame = o.frame
        rec: dict[str, Any] = {"t_s": o.t_s, "vid": o.vid}
        for name in frame.__slots__:  # not dataclasses.asdict: its deep copy is slow
            rec[name] = getattr(frame, name)
        if isinstance(frame, JamWarningFrame):
            c["jam_warning_frames"] += 1
            c[_WARNING_COUNTER[frame.state]] += 1  # the decoder range-checks State (0..2)
            rec["frame"] = "JamWarning"
        else:
            c["obu_status"] += 1
            rec["frame"] = "ObuStatus"
            c["obu_status_speed_stale"] += frame.speed_stale
            c["obu_status_position_stale"] += frame.position_stale
            c["obu_status_time_stale"] += frame.time_stale
        lines.append(_json_line(rec) + "\n")
    return lines
