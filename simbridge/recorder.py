"""Trajectory recorder: all vehicles at a configured interval into ``trajectories.parquet``.

Record format (the contract, one row per vehicle and sample time):

    t_s float64, vid int64, carriageway int8, lane int8, x_m float64, v_mps float64,
    a_mps2 float32, equipped bool

Crash safety: rows are buffered and every ``rows_per_chunk`` rows written as one complete
Parquet file ``trajectories.parts/part-NNNNN.parquet`` (written to a temporary name, then renamed).
The same rows go, part by part, to ``trajectories.parquet`` (each part one row group; under a
temporary name until ``close()``, which then removes the parts). If a run aborts before
``close()``, everything flushed so far stays readable: ``read_trajectories`` falls back to the
parts. ``run.json`` beside holds the scenario tree, the
seed and the versions.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from simbridge import __version__
from simbridge.traffic.road import Snapshot

log = logging.getLogger(__name__)

TRAJECTORIES = "trajectories.parquet"
PARTS_DIR = "trajectories.parts"
SCHEMA = pa.schema([
    ("t_s", pa.float64()),
    ("vid", pa.int64()),
    ("carriageway", pa.int8()),
    ("lane", pa.int8()),
    ("x_m", pa.float64()),
    ("v_mps", pa.float64()),
    ("a_mps2", pa.float32()),
    ("equipped", pa.bool_()),
])
# dictionary encoding only where values repeat: pyarrow's default tries it on the float columns
# too, which costs more than half of a part's write time for nothing (bench: 76 -> 28 ms per
# 250,000 rows, and a smaller file)
_WRITE_OPTIONS = {"use_dictionary": ["t_s", "vid", "carriageway", "lane", "equipped"]}
_NP_TYPES = {"t_s": np.float64, "vid": np.int64, "carriageway": np.int8, "lane": np.int8,
             "x_m": np.float64, "v_mps": np.float64, "a_mps2": np.float32, "equipped": np.bool_}


class TrajectoryRecorder:
    """Collects snapshots and writes them crash-safely; use as a context manager.

    ``maybe_record(snap)`` records only at times on the grid ``k * interval_s`` (to within a
    millionth of a step), so it can be called after every engine step.
    """

    # 50,000 rows (about 2 MB of buffered arrays): a run holds a few minutes of rows, not more than
    # an hour of them at the soak's 10 s interval (what a memory slope would see)
    def __init__(self, run_dir: str | Path, interval_s: float = 1.0, rows_per_chunk: int = 50_000) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.interval_s = float(interval_s)
        self.rows_per_chunk = int(rows_per_chunk)
        self.path = self.run_dir / TRAJECTORIES
        self._parts = self.run_dir / PARTS_DIR
        if self._parts.exists():
            shutil.rmtree(self._parts)  # leftovers of an earlier aborted run in this folder
        self._parts.mkdir()
        if self.path.exists():
            log.info("%s exists: replaced by this run", self.path)
            self.path.unlink()
        # trajectories.parquet as it grows, under a temporary name until close (the parts are
        # what a crashed run leaves readable; this file has the same row groups)
        self._merged = self.path.with_suffix(".parquet.tmp")
        self._writer: pq.ParquetWriter | None = None
        self._buf: list[dict[str, np.ndarray]] = []
        self._buf_rows = 0
        self._n_parts = 0
        self.rows_written = 0
        self.closed = False

    def __enter__(self) -> TrajectoryRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def due(self, t_s: float) -> bool:
        k = round(t_s / self.interval_s)
        return abs(k * self.interval_s - t_s) < 1e-6

    def maybe_record(self, snap: Snapshot) -> bool:
        if self.due(snap.t_s):
            self.record(snap)
            return True
        return False

    def record(self, snap: Snapshot) -> None:
        if self.closed:
            raise RuntimeError("recorder is closed")
        n = len(snap)
        if n == 0:
            return
        self._buf.append({
            "t_s": np.full(n, snap.t_s), "vid": snap.vid, "carriageway": snap.carriageway,
            "lane": snap.lane, "x_m": snap.x_m, "v_mps": snap.v_mps, "a_mps2": snap.a_mps2,
            "equipped": snap.equipped,
        })
        self._buf_rows += n
        if self._buf_rows >= self.rows_per_chunk:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows as one complete part file (atomic rename)."""
        if not self._buf:
            return
        cols = {name: np.concatenate([b[name] for b in self._buf]).astype(_NP_TYPES[name], copy=False)
                for name in SCHEMA.names}
        table = pa.Table.from_pydict(cols, schema=SCHEMA)
        final = self._parts / f"part-{self._n_parts:05d}.parquet"
        tmp = final.with_suffix(".tmp")
        pq.write_table(table, tmp, **_WRITE_OPTIONS)
        os.replace(tmp, final)
        if self._writer is None:
            self._writer = pq.ParquetWriter(self._merged, SCHEMA, **_WRITE_OPTIONS)
        self._writer.write_table(table)  # the merged file, row group by row group (no read-back)
        self._n_parts += 1
        self.rows_written += table.num_rows
        self._buf = []
        self._buf_rows = 0

    def close(self) -> Path:
        """Flush, merge the parts into ``trajectories.parquet``, remove the parts."""
        if self.closed:
            return self.path
        self.flush()
        if self._writer is None:  # no rows: the schema alone
            self._writer = pq.ParquetWriter(self._merged, SCHEMA, **_WRITE_OPTIONS)
        self._writer.close()
        os.replace(self._merged, self.path)
        shutil.rmtree(self._parts)
        self.closed = True
        log.info("wrote %d trajectory rows to %s", self.rows_written, self.path)
        return self.path


def read_trajectories(run_dir: str | Path) -> pa.Table:
    """The trajectory table of a run folder; recovers the flushed parts of an aborted run."""
    d = Path(run_dir)
    path = d / TRAJECTORIES
    if path.exists():
        return pq.read_table(path, schema=SCHEMA)
    parts = sorted((d / PARTS_DIR).glob("part-*.parquet"))
    if parts:
        log.warning("%s missing: reading %d flushed parts of an unfinished run", path, len(parts))
        return pa.concat_tables([pq.read_table(p, schema=SCHEMA) for p in parts])
    raise FileNotFoundError(f"{d}: no {TRAJECTORIES} (and no {PARTS_DIR}/)")


def trajectory_arrays(table: pa.Table) -> dict[str, np.ndarray]:
    """Columns of a trajectory table as numpy arrays."""
    return {name: table.column(name).to_numpy() for name in table.column_names}


def write_run_json(run_dir: str | Path, scenario: Any, extra: dict[str, Any] | None = None) -> Path:
    """``run.json``: resolved scenario tree, seed, versions (no wall-clock data: runs compare equal)."""
    info: dict[str, Any] = {
        "scenario": getattr(scenario, "raw", {}),
        "scenario_name": getattr(scenario, "name", None),
        "scenario_path": getattr(scenario, "path", None),
        "seed": getattr(scenario, "seed", None),
        "versions": {"simbridge": __version__, "numpy": np.__version__, "pyarrow": pa.__version__,
                     "python": platform.python_version()},
    }
    info.update(extra or {})
    p = Path(run_dir) / "run.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(info, indent=2, sort_keys=True, default=str) + "\n")
    return p


OBU_CONFIG = "obu-config.json"


def write_obu_config(run_dir: str | Path, scenario: Any) -> Path:
    """``obu-config.json``: the OBU configuration tree of the run (config/obu.toml with the
    scenario's ``[obu]`` and ``[road]``), its DBC path absolute, so that ``obu replay --config``
    replays a recorded vehicle with the settings it ran with."""
    from obu.io.configfile import DEFAULT_OBU_CONFIG_PATH
    from simbridge.scenario import obu_tree_of

    tree = obu_tree_of(getattr(scenario, "raw", {}))
    can = tree.setdefault("can", {})
    dbc = Path(can.get("dbc", "vehicle.dbc"))
    can["dbc"] = str(dbc if dbc.is_absolute() else (DEFAULT_OBU_CONFIG_PATH.parent / dbc).resolve())
    p = Path(run_dir) / OBU_CONFIG
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(tree, indent=2, sort_keys=True) + "\n")
    return p


def open_recording(scenario: Any, run_dir: Path, record_can: bool, session: Any, road: str, start_utc: str,
                   close_timeout_s: float) -> Any:
    """The recording of a co-simulated run: with ``[record] pcap`` the bridge's capture of the
    radio (``simbridge.ivcpcap.BridgeCapture``, else None); with pcap or CAN recorded also
    ``obu-config.json`` (what ``obu replay --config`` needs)."""
    capture = None
    if getattr(scenario, "record_pcap", False):
        from simbridge.ivcpcap import IVC_PCAP, BridgeCapture

        capture = BridgeCapture(session, road, run_dir / IVC_PCAP, start_utc, close_timeout_s)
    if record_can or capture is not None:
        write_obu_config(run_dir, scenario)
    return capture
