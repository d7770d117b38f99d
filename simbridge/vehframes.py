"""The vehicle frames of one step, for every vehicle of a run (pure: no bus, no clock).

``obu.wire.canframes.VehicleFrameEncoder`` is the codec's general encoder (one ``FrameSender``
per vehicle: a dict copy, a loop over every signal's range and a bytearray per frame). simbridge
encodes four fixed frames per vehicle and step, so ``StepFramePlan`` takes what does not change
out of the step once per run (frame ids, compiled layouts, the ranges of the signals the step
sets) and keeps per vehicle only its four alive counters. The bytes, the counters and which
value is refused (ValueError, after the counters a ``FrameSender`` would have advanced) are
``VehicleFrameEncoder``'s; tests/unit/test_vehframes.py checks them against it and cantools.
A DBC whose layouts it does not know gives no plan (``of`` returns None).
"""

from __future__ import annotations

import math
from typing import Any

from cantools.database import Database

from obu.core.geo import RoadGeometry
from obu.core.model import mps_to_kmh
from obu.wire.can_e2e import (
    COUNTER_MODULUS,
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    GNSS_LAT_HEADING,
    GNSS_LON_SPEED,
    GNSS_TIME,
    VEHICLE_SPEED,
    Protection,
    _limits,
    e2e_crc,
    message_of,
)
from obu.wire.can_layout import CompiledLayout
from obu.wire.canframes import FIX_3D

__all__ = ["StepFramePlan", "VehicleStepEncoder"]

FRAMES = (VEHICLE_SPEED, GNSS_LAT_HEADING, GNSS_LON_SPEED, GNSS_TIME)  # the order on the bus
SIGNALS = ({VEHICLE_SPEED}, {"FixType", "HeadingValid", "Latitude", "Heading"},
           {"Longitude", "SpeedOverGround"}, {GNSS_TIME})  # what the step sets, per frame


class StepFramePlan:
    """What the four frames of a vehicle step need, made once per run (``of``)."""

    def __init__(self, parts: list[tuple[int, Any, list[tuple[str, float, float]]]],
                 geometry: RoadGeometry) -> None:
        self._parts = parts  # per frame: (frame id, compiled encode, [(signal, lo, hi)] it checks)
        self._geometry = geometry

    @staticmethod
    def of(db: Database, geometry: RoadGeometry) -> StepFramePlan | None:
        parts = []
        for name, names in zip(FRAMES, SIGNALS, strict=True):
            msg = message_of(db, name)
            prot, layout = Protection.of(msg), CompiledLayout.compile(msg)
            ranges = [(sig.name, *_limits(sig)) for sig in msg.signals
                      if sig.name not in (CRC_SIGNAL, COUNTER_SIGNAL)]
            if (layout is None or not (prot.has_crc and prot.has_counter) or msg.is_extended_frame
                    or {r[0] for r in ranges} != names):
                return None
            parts.append((msg.frame_id, layout.encode, ranges))
        return StepFramePlan(parts, geometry)

    def encoder(self) -> VehicleStepEncoder:
        """A new vehicle's encoder (its alive counters at 0)."""
        return VehicleStepEncoder(self)

    def encode(self, counters: list[int], t_s: float, v_mps: float, x_m: float,
               carriageway: int) -> list[tuple[int, bytes]]:
        """One vehicle's frames as (id, data), GnssTime last; ``counters`` (its four alive
        counters, from [0, 0, 0, 0]) are advanced. ValueError for a value CAN cannot carry."""
        if not (math.isfinite(t_s) and math.isfinite(v_mps) and math.isfinite(x_m)):
            raise ValueError(f"non-finite vehicle state t_s={t_s} v_mps={v_mps} x_m={x_m}")
        if carriageway not in (0, 1):
            raise ValueError(f"carriageway {carriageway!r} is not 0 or 1")
        v_kmh = mps_to_kmh(max(v_mps, 0.0) if v_mps > -1e-9 else v_mps)  # -0.0 and float dust -> 0
        out = [self._frame(0, counters, {VEHICLE_SPEED: v_kmh})]
        lat, lon, heading = self._geometry.fix_deg(x_m, carriageway)
        heading = round(heading * 100.0) % 36000 / 100.0  # 359.996 is 0.00, not 360.00
        out.append(self._frame(1, counters, {"FixType": FIX_3D, "HeadingValid": 1, "Latitude": lat,
                                             "Heading": heading}))
        out.append(self._frame(2, counters, {"Longitude": lon, "SpeedOverGround": max(v_kmh, 0.0)}))
        out.append(self._frame(3, counters, {GNSS_TIME: round(t_s * 1000.0)}))
        return out

    def _frame(self, i: int, counters: list[int], values: dict[str, Any]) -> tuple[int, bytes]:
        frame_id, encode, ranges = self._parts[i]
        values[COUNTER_SIGNAL] = counters[i]
        counters[i] = (counters[i] + 1) % COUNTER_MODULUS
        values[CRC_SIGNAL] = 0
        for sig, lo, hi in ranges:
            v = values[sig]
            if not lo <= v <= hi:  # also false for NaN
                raise ValueError(f"cannot encode {FRAMES[i]}: {sig} = {v!r} outside [{lo:g}, {hi:g}]")
        try:
            data = encode(values)
        except Exception as exc:  # a raw value beyond its bits
            raise ValueError(f"cannot encode {FRAMES[i]}: {exc}") from exc
        return frame_id, bytes((e2e_crc(frame_id, data),)) + data[1:]


class VehicleStepEncoder:
    """One vehicle's encoder: ``VehicleFrameEncoder.encode_step`` (with a fix) on a shared plan."""

    __slots__ = ("_counters", "_plan")

    def __init__(self, plan: StepFramePlan) -> None:
        self._plan = plan
        self._counters = [0] * len(FRAMES)

    def encode_step(self, t_s: float, v_mps: float, x_m: float, carriageway: int) -> list[tuple[int, bytes]]:
        return self._plan.encode(self._counters, t_s, v_mps, x_m, carriageway)
