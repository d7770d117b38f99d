"""Reading a run folder (shell: file I/O only): trajectories, event logs, run.json.

Broken event lines are counted per file and skipped, never fatal: an analysis of a partly written
run still uses everything that was recorded.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from obu.core.config import ConfigError
from obu.core.events import EventFormatError, event_from_json

log = logging.getLogger(__name__)

_OBU_LOG = re.compile(r"obu-(\d+)\.jsonl$")
TRAJ_COLUMNS = ("t_s", "vid", "carriageway", "lane", "x_m", "v_mps", "a_mps2", "equipped")


@dataclass
class RunData:
    out_dir: Path
    traj: dict[str, np.ndarray]
    logs: dict[int, list] = field(default_factory=dict)
    bad_lines: dict[int, int] = field(default_factory=dict)
    run_info: dict[str, Any] = field(default_factory=dict)

    @property
    def equipped_vids(self) -> list[int]:
        return sorted(set(self.traj["vid"][self.traj["equipped"]].tolist()))

    @property
    def t_end_s(self) -> float:
        return float(self.traj["t_s"].max()) if self.traj["t_s"].size else 0.0

    @property
    def t_start_s(self) -> float:
        return float(self.traj["t_s"].min()) if self.traj["t_s"].size else 0.0


def read_trajectories(out_dir: str | Path) -> dict[str, np.ndarray]:
    """Trajectory columns of a run folder (also the flushed parts of an aborted run)."""
    from simbridge.recorder import read_trajectories as read_table
    from simbridge.recorder import trajectory_arrays

    out = trajectory_arrays(read_table(out_dir))
    missing = [c for c in TRAJ_COLUMNS if c not in out]
    if missing:
        raise ValueError(f"{out_dir}: trajectory columns missing: {missing}")
    out["equipped"] = out["equipped"].astype(bool)
    return out


def read_event_logs(events_dir: str | Path) -> tuple[dict[int, list], dict[int, int]]:
    logs: dict[int, list] = {}
    bad: dict[int, int] = {}
    d = Path(events_dir)
    if not d.is_dir():
        return logs, bad
    for p in sorted(d.iterdir()):
        m = _OBU_LOG.search(p.name)
        if not m:
            continue
        vid = int(m.group(1))
        evs = []
        with p.open(encoding="utf-8", errors="replace") as f:
            for line in f:
                line = line.strip()
                if not line:
                    continue
                try:
                    evs.append(event_from_json(line))
                except EventFormatError:
                    bad[vid] = bad.get(vid, 0) + 1
        logs[vid] = evs
    if bad:
        log.warning("skipped %d unreadable event lines in %s", sum(bad.values()), d)
    return logs, bad


def load_run(out_dir: str | Path) -> RunData:
    out = Path(out_dir)
    traj = read_trajectories(out)
    logs, bad = read_event_logs(out / "events")
    info: dict[str, Any] = {}
    rj = out / "run.json"
    if rj.exists():
        try:
            info = json.loads(rj.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            log.warning("%s unreadable: %s", rj, exc)
    return RunData(out, traj, logs, bad, info)


def make_run_folder(path: str | Path) -> Path:
    """The run folder ``path``, made if absent; a ConfigError, before anything runs, if it cannot be
    (a file in the way, no permission, a name the run's JSON files cannot carry)."""
    out = Path(path)
    try:
        str(out).encode("utf-8")
    except UnicodeEncodeError:
        raise ConfigError(f"--out {str(out)!r}: the folder name is not valid UTF-8") from None
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot make the folder ({exc.strerror or exc})") from None
    return out


def write_json(path: str | Path, obj: Any) -> Path:
    """Write JSON with NaN/inf turned into null (valid JSON for every reader)."""
    p = Path(path)
    p.write_text(json.dumps(_clean(obj), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return p


def _clean(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    if isinstance(o, float | np.floating):
        f = float(o)
        return f if np.isfinite(f) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    return o
