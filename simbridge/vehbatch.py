"""The vehicle frames of one step for all equipped vehicles at once, as arrays (pure: numpy).

``StepFramePlan`` (``simbridge.vehframes``) encodes one vehicle's four frames of a step with
Python numbers; at a co-simulation step that is the same arithmetic for every vehicle, so
``BatchFramePlan`` does it over the step's columns of vehicles, in a fixed, small number of
array operations whatever the number of vehicles: the step's signal values
(``vehframes.step_signals`` with ``RoadGeometry.fix_deg_many``), each signal's
raw value by its DBC conversion (cantools' ``round((value - offset) / scale)``: the same IEEE
operations elementwise), the bits of each little-endian 8-byte frame as one uint64 word, the
alive counters and the E2E CRC (``can_e2e.e2e_crc``, table lookups per byte column).

A row whose state any check of the plan would refuse (non-finite, carriageway not 0 or 1, a
value outside its DBC range, a raw value beyond its bits) is marked not ``ok`` and left for the
caller to encode with ``StepFramePlan.encode``, which raises the ValueError and advances the
counters as it always did; so the bytes and the counters are the plan's for every row
(tests/unit/test_vehbatch.py checks them against the plan and against cantools). ``of``
returns None where the DBC's layouts or the road's pieces are not of the shape this assumes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from cantools.database.conversion import IdentityConversion, LinearConversion

from obu.core.geo import RoadGeometry
from obu.core.model import KMH_PER_MPS
from obu.wire.can_e2e import (
    _CRC8_TABLE,
    COUNTER_MODULUS,
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    GNSS_TIME,
    VEHICLE_SPEED,
    crc8_sae_j1850,
)
from obu.wire.canframes import FIX_3D
from simbridge.vehframes import FRAMES, StepFramePlan

__all__ = ["FRAME_BYTES", "BatchFramePlan", "CounterTable"]

FRAME_BYTES = 8
# the signals that differ per vehicle, in the order of the value columns; the others are one
# value per step
COLUMNS = (VEHICLE_SPEED, "Latitude", "Heading", "Longitude", "SpeedOverGround")
_CRC1 = np.array(_CRC8_TABLE, dtype=np.uint8)
_CRC2 = _CRC1[_CRC1[:, None] ^ np.arange(256, dtype=np.uint8)[None, :]]  # [u, w]: two bytes, u = state ^ b1


class BatchFramePlan:
    """``StepFramePlan.encode`` over the columns of a step's vehicles (``of``; ``encode``)."""

    def __init__(self, plan: StepFramePlan, geometry: RoadGeometry, frames: list[dict[str, Any]],
                 columns: dict[str, Any]) -> None:
        self.plan = plan
        self._geometry = geometry
        self._frames = frames      # per frame: id, CRC state after the id, counter shift, step signals
        self._col = columns        # per value column: frame, shift, mask, raw and value bounds, scale
        self.frame_ids = tuple(f["id"] for f in frames)
        self._crc0 = np.array([f["crc0"] for f in frames], dtype=np.uint8)
        self._counter_shift = np.array([f["counter_shift"] for f in frames], dtype=np.uint64)

    @staticmethod
    def of(plan: StepFramePlan | None, geometry: RoadGeometry) -> BatchFramePlan | None:
        if plan is None or len(plan.parts) != len(FRAMES) or not isinstance(geometry, RoadGeometry):
            return None
        frames: list[dict[str, Any]] = []
        keys = ("frame", "shift", "mask", "raw_lo", "raw_hi", "lo", "hi", "offset", "scale")
        cols: dict[str, list[Any]] = {k: [] for k in keys}
        seen = []
        for i, (fid, layout, ranges) in enumerate(plan.parts):
            fields = {f[0]: f for f in layout.fields}
            crc, counter = fields.get(CRC_SIGNAL), fields.get(COUNTER_SIGNAL)
            if (layout.length != FRAME_BYTES or crc is None or crc[1:3] != (0, 8) or counter is None
                    or counter[3] < COUNTER_MODULUS - 1 or type(counter[5]) is not IdentityConversion):
                return None
            step = []
            for name, lo, hi in ranges:
                _, start, n_bits, mask, signed, conv = fields[name]
                raw_lo, raw_hi = (-(1 << (n_bits - 1)), (1 << (n_bits - 1)) - 1) if signed else (0, mask)
                if name not in COLUMNS:
                    step.append((name, start, mask, raw_lo, raw_hi, lo, hi, conv))
                    continue
                if type(conv) not in (IdentityConversion, LinearConversion) or conv.is_float or n_bits > 53:
                    return None
                linear = type(conv) is LinearConversion
                seen.append(name)
                scale, offset = (conv.scale, conv.offset) if linear else (1, 0)
                column = (i, start, mask, raw_lo, raw_hi, lo, hi, offset, scale)
                for key, value in zip(keys, column, strict=True):
                    cols[key].append(value)
            frames.append({"id": fid, "counter_shift": counter[1], "step": step,
                           "crc0": crc8_sae_j1850(bytes((fid & 0xFF, (fid >> 8) & 0xFF)), xor_out=0)})
        if tuple(seen) != COLUMNS:
            return None
        columns = {"frame": cols["frame"], "shift": np.array(cols["shift"], dtype=np.uint64),
                   "mask": np.array(cols["mask"], dtype=np.uint64)}
        for key in ("raw_lo", "raw_hi", "lo", "hi", "offset", "scale"):
            columns[key] = np.array(cols[key], dtype=np.float64)
        return BatchFramePlan(plan, geometry, frames, columns)

    def _step_words(self, t_s: float) -> list[int] | None:
        """Per frame the bits of the signals that are one value for the step (None: refused)."""
        values = {"FixType": FIX_3D, "HeadingValid": 1, GNSS_TIME: round(t_s * 1000.0)}
        words = []
        for f in self._frames:
            word = 0
            for name, start, mask, raw_lo, raw_hi, lo, hi, conv in f["step"]:
                v = values[name]
                if not lo <= v <= hi:
                    return None
                raw = _raw(conv, v)
                if not raw_lo <= raw <= raw_hi:
                    return None
                word |= (raw & mask) << start
            words.append(word)
        return words

    def encode(self, t_s: float, counters: np.ndarray, v_mps: np.ndarray, x_m: np.ndarray,
               carriageway: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(data, ok): data (n, 4, 8) uint8, the four frames of every row, GnssTime last; ok (n,)
        where the row's frames are the plan's (its four counters in ``counters`` (n, 4) advanced);
        a row not ok is untouched, its data undefined."""
        n = len(counters)
        words = self._step_words(t_s) if math.isfinite(t_s) else None
        if words is None or n == 0:
            return np.zeros((n, len(self._frames), FRAME_BYTES), dtype=np.uint8), np.zeros(n, dtype=bool)
        v = np.asarray(v_mps, dtype=np.float64)
        x = np.asarray(x_m, dtype=np.float64)
        cw = np.asarray(carriageway)
        if cw.dtype.kind not in "iub":  # the plan's own check for anything else
            return np.zeros((n, len(self._frames), FRAME_BYTES), dtype=np.uint8), np.zeros(n, dtype=bool)
        cw = cw.astype(np.int64, copy=False)
        c = self._col
        with np.errstate(invalid="ignore", over="ignore"):
            cw1 = cw & 1
            lat, lon, heading = self._geometry.fix_deg_many(x, cw1)
            values = np.empty((n, len(COLUMNS)))
            v_kmh = values[:, 0]
            np.multiply(np.where(v > -1e-9, np.maximum(v, 0.0), v), KMH_PER_MPS, out=v_kmh)  # -0.0, dust -> 0
            values[:, 1] = lat
            values[:, 2] = np.rint(heading * 100.0) % 36000.0 / 100.0  # as step_signals: 359.996 is 0.00
            values[:, 3] = lon
            np.maximum(v_kmh, 0.0, out=values[:, 4])
            raw = np.rint((values - c["offset"]) / c["scale"])
            fits = (c["lo"] <= values) & (values <= c["hi"]) & (c["raw_lo"] <= raw) & (raw <= c["raw_hi"])
            ok = fits.all(axis=1) & np.isfinite(x) & (cw == cw1)  # (a NaN fails every comparison)
            raw[~ok] = 0.0
            bits = (raw.astype(np.int64).view(np.uint64) & c["mask"]) << c["shift"]
        word = (counters.astype(np.uint64) << self._counter_shift) | np.array(words, dtype=np.uint64)
        for j, frame in enumerate(c["frame"]):
            word[:, frame] |= bits[:, j]
        data = word.astype("<u8").view(np.uint8).reshape(n, len(self._frames), FRAME_BYTES)
        crc = _CRC2[self._crc0 ^ data[:, :, 1], data[:, :, 2]]
        crc = _CRC2[crc ^ data[:, :, 3], data[:, :, 4]]
        crc = _CRC2[crc ^ data[:, :, 5], data[:, :, 6]]
        data[:, :, 0] = _CRC1[crc ^ data[:, :, 7]] ^ 0xFF
        counters += ok[:, None]
        counters %= COUNTER_MODULUS
        return data, ok


class CounterTable:
    """The alive counters of every vehicle, a row each (``table``: (rows, frames) int64), for
    ``BatchFramePlan.encode`` to take and put back by fancy indexing; rows are reused after
    ``free``, starting again from 0."""

    def __init__(self, n_frames: int) -> None:
        self.table = np.zeros((64, n_frames), dtype=np.int64)
        self._row: dict[int, int] = {}
        self._free: list[int] = []

    def row(self, vid: int) -> int:
        row = self._row.get(vid)
        if row is None:
            if not self._free:
                old = len(self.table)
                self.table = np.concatenate((self.table, np.zeros_like(self.table)))
                self._free = list(range(len(self.table) - 1, old - 1, -1))
            row = self._row[vid] = self._free.pop()
            self.table[row] = 0
        return row

    def rows(self, vids: list[int]) -> np.ndarray:
        get = self._row.get
        rows = [get(vid) for vid in vids]
        if None in rows:
            rows = [self.row(vid) if r is None else r for vid, r in zip(vids, rows, strict=True)]
        return np.array(rows, dtype=np.intp)

    def free(self, vid: int) -> None:
        row = self._row.pop(vid, None)
        if row is not None:
            self._free.append(row)


def _raw(conv: Any, value: Any) -> int:
    """The raw value ``CompiledLayout.encode`` computes for one signal value."""
    kind = type(conv)
    if kind is IdentityConversion and not conv.is_float:
        return round(value)
    if kind is LinearConversion and not conv.is_float:
        return round((value - conv.offset) / conv.scale)
    return conv.numeric_scaled_to_raw(value)
