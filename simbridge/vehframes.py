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

__all__ = ["StepFramePlan", "StepReader", "VehicleStepEncoder"]

FRAMES = (VEHICLE_SPEED, GNSS_LAT_HEADING, GNSS_LON_SPEED, GNSS_TIME)  # the order on the bus
SIGNALS = ({VEHICLE_SPEED}, {"FixType", "HeadingValid", "Latitude", "Heading"},
           {"Longitude", "SpeedOverGround"}, {GNSS_TIME})  # what the step sets, per frame


class StepFramePlan:
    """What the four frames of a vehicle step need, made once per run (``of``)."""

    def __init__(self, parts: list[tuple[int, Any, list[tuple[str, float, float]]]],
                 geometry: RoadGeometry, limits: list[dict[str, tuple[float, float]]]) -> None:
        self._parts = parts  # per frame: (frame id, compiled layout, [(signal, lo, hi)] it checks)
        self._geometry = geometry
        self.limits = limits  # per frame: signal -> its (lo, hi), as a checker of the frame has them

    @property
    def parts(self) -> list[tuple[int, Any, list[tuple[str, float, float]]]]:
        """Per frame: (frame id, compiled layout, [(signal, lo, hi)] it checks)."""
        return self._parts

    @staticmethod
    def of(db: Database, geometry: RoadGeometry) -> StepFramePlan | None:
        parts, limits = [], []
        for name, names in zip(FRAMES, SIGNALS, strict=True):
            msg = message_of(db, name)
            limits.append({sig.name: _limits(sig) for sig in msg.signals})
            prot, layout = Protection.of(msg), CompiledLayout.compile(msg)
            ranges = [(sig.name, *_limits(sig)) for sig in msg.signals
                      if sig.name not in (CRC_SIGNAL, COUNTER_SIGNAL)]
            crc_lo, crc_hi = _limits(msg.get_signal_by_name(CRC_SIGNAL)) if prot.has_crc else (0, 0)
            if (layout is None or not (prot.has_crc and prot.has_counter) or msg.is_extended_frame
                    or {r[0] for r in ranges} != names or not crc_lo <= 0 < 255 <= crc_hi):
                return None
            parts.append((msg.frame_id, layout, ranges))
        return StepFramePlan(parts, geometry, limits)

    def encoder(self) -> VehicleStepEncoder:
        """A new vehicle's encoder (its alive counters at 0)."""
        return VehicleStepEncoder(self)

    def encode(self, counters: list[int], t_s: float, v_mps: float, x_m: float,
               carriageway: int) -> list[tuple[int, bytes]]:
        """One vehicle's frames as (id, data), GnssTime last; ``counters`` (its four alive
        counters, from [0, 0, 0, 0]) are advanced. ValueError for a value CAN cannot carry."""
        return self._frames(counters, t_s, v_mps, x_m, carriageway, False)

    def values(self, counters: list[int], t_s: float, v_mps: float, x_m: float,
               carriageway: int) -> list[tuple[int, dict[str, Any]]]:
        """``encode`` as what a receiver decodes from those frames, (id, signal values) (the
        DBC's quantisation, the alive counters), without making the bytes: every signal as
        ``CompiledLayout.decode`` reads it, but the CRC, 0 (it is not computed; the plan exists
        only where the checker's CRC range admits every byte). Same counters, same ValueError."""
        return self._frames(counters, t_s, v_mps, x_m, carriageway, True)

    def _frames(self, counters: list[int], t_s: float, v_mps: float, x_m: float, carriageway: int,
                as_values: bool) -> list[tuple[int, Any]]:
        if not (math.isfinite(t_s) and math.isfinite(v_mps) and math.isfinite(x_m)):
            raise ValueError(f"non-finite vehicle state t_s={t_s} v_mps={v_mps} x_m={x_m}")
        if carriageway not in (0, 1):
            raise ValueError(f"carriageway {carriageway!r} is not 0 or 1")
        v_kmh, lat, heading, lon, sog, t_ms = step_signals(self._geometry, t_s, v_mps, x_m, carriageway)
        out = [self._frame(0, counters, {VEHICLE_SPEED: v_kmh}, as_values)]
        out.append(self._frame(1, counters, {"FixType": FIX_3D, "HeadingValid": 1, "Latitude": lat,
                                             "Heading": heading}, as_values))
        out.append(self._frame(2, counters, {"Longitude": lon, "SpeedOverGround": sog}, as_values))
        out.append(self._frame(3, counters, {GNSS_TIME: t_ms}, as_values))
        return out

    def _frame(self, i: int, counters: list[int], values: dict[str, Any], as_values: bool) -> tuple[int, Any]:
        """Frame i as (id, bytes) or, ``as_values``, (id, what decoding its bytes gives)."""
        frame_id, layout, ranges = self._parts[i]
        values[COUNTER_SIGNAL] = counters[i]
        counters[i] = (counters[i] + 1) % COUNTER_MODULUS
        values[CRC_SIGNAL] = 0
        for sig, lo, hi in ranges:
            v = values[sig]
            if not lo <= v <= hi:  # also false for NaN
                raise ValueError(f"cannot encode {FRAMES[i]}: {sig} = {v!r} outside [{lo:g}, {hi:g}]")
        try:
            if as_values:
                return frame_id, layout.roundtrip(values)
            data = layout.encode(values)
        except Exception as exc:  # a raw value beyond its bits
            raise ValueError(f"cannot encode {FRAMES[i]}: {exc}") from exc
        return frame_id, bytes((e2e_crc(frame_id, data),)) + data[1:]


def step_signals(geometry: RoadGeometry, t_s: float, v_mps: float, x_m: float,
                 carriageway: int) -> tuple[float, float, float, float, float, int]:
    """The step's signal values before quantisation: VehicleSpeed (km/h), Latitude, Heading,
    Longitude, SpeedOverGround, GnssTime (ms), of a finite state on carriageway 0 or 1."""
    v_kmh = mps_to_kmh(max(v_mps, 0.0) if v_mps > -1e-9 else v_mps)  # -0.0 and float dust -> 0
    lat, lon, heading = geometry.fix_deg(x_m, carriageway)
    heading = round(heading * 100.0) % 36000 / 100.0  # 359.996 is 0.00, not 360.00
    return v_kmh, lat, heading, lon, max(v_kmh, 0.0), round(t_s * 1000.0)


class VehicleStepEncoder:
    """One vehicle's encoder: ``VehicleFrameEncoder.encode_step`` (with a fix) on a shared plan."""

    __slots__ = ("_counters", "_plan", "direct")

    def __init__(self, plan: StepFramePlan) -> None:
        self._plan = plan
        self._counters = [0] * len(FRAMES)
        self.direct = True  # every step so far read by StepReader.read's direct way

    def encode_step(self, t_s: float, v_mps: float, x_m: float, carriageway: int) -> list[tuple[int, bytes]]:
        return self._plan.encode(self._counters, t_s, v_mps, x_m, carriageway)

    def values_step(self, t_s: float, v_mps: float, x_m: float,
                    carriageway: int) -> list[tuple[int, dict[str, Any]]]:
        """``encode_step`` as the frames' decoded values (``StepFramePlan.values``)."""
        return self._plan.values(self._counters, t_s, v_mps, x_m, carriageway)


class StepReader:
    """A vehicle's step straight into its OBU's ``VehicleInputDecoder``, in one process.

    ``read`` gives the decoder what ``values_step`` and ``feed_values`` would, frame by frame:
    the quantised signals (``CompiledLayout.quantiser``), the alive counters, the same checks,
    without a dict per frame. A step with any value either side would refuse (range, raw bits, a
    non-finite state), and every later step of that vehicle, goes frame by frame; so the direct
    way only ever sees frames the decoder's checker passes (a vehicle's counters on it run on by
    one from its first step). ``of`` returns None where the plan's DBC makes that unsure.
    """

    def __init__(self, plan: StepFramePlan, quantisers: list[tuple[Any, float, float]]) -> None:
        self._plan = plan
        self._geometry = plan._geometry
        self._ids = tuple(fid for fid, _, _ in plan.parts)
        # of VehicleSpeed, Latitude, Heading, Longitude, SpeedOverGround, GnssTime: the quantiser
        # and the range (the sender's check of the value, the receiver's of what it reads)
        self._q = tuple(q for q, _, _ in quantisers)
        self._lo = tuple(lo for _, lo, _ in quantisers)
        self._hi = tuple(hi for _, _, hi in quantisers)

    @staticmethod
    def of(plan: StepFramePlan | None) -> StepReader | None:
        if plan is None:
            return None
        quantisers: list[tuple[Any, float, float]] = []
        for i, sig in ((0, VEHICLE_SPEED), (1, "Latitude"), (1, "Heading"), (2, "Longitude"),
                       (2, "SpeedOverGround"), (3, GNSS_TIME)):
            _, layout, ranges = plan.parts[i]
            quantisers.append((layout.quantiser(sig), *next(r[1:] for r in ranges if r[0] == sig)))
        counters = [(i, COUNTER_SIGNAL, range(COUNTER_MODULUS)) for i in range(len(FRAMES))]
        for i, sig, values in ((1, "FixType", [FIX_3D]), (1, "HeadingValid", [1]), *counters):
            quantise = plan.parts[i][1].quantiser(sig)
            lo, hi = plan.limits[i][sig]
            try:  # the constants and every counter read back as themselves, in range
                if any(quantise(v) != v or not lo <= v <= hi for v in values):
                    return None
            except ValueError:
                return None
        return StepReader(plan, quantisers)

    def read(self, encoder: VehicleStepEncoder, decoder: Any, t_s: float, v_mps: float, x_m: float,
             carriageway: int) -> Any:
        """The sample ``decoder`` (a ``VehicleInputDecoder`` over the plan's DBC) makes of the
        vehicle's step (None if none); ValueError as ``values_step`` raises it (the step then
        reached the decoder not at all)."""
        if encoder.direct and decoder.own_layout:
            read = self._direct(encoder, decoder, t_s, v_mps, x_m, carriageway)
            if read is not None:
                return read[0]
        encoder.direct = False
        sample = None
        for fid, values in encoder.values_step(t_s, v_mps, x_m, carriageway):
            s = decoder.feed_values(fid, values)
            if s is not None:
                sample = s
        return sample

    def _direct(self, encoder: VehicleStepEncoder, decoder: Any, t_s: float, v_mps: float, x_m: float,
                carriageway: int) -> tuple[Any] | None:
        """(sample,) by the direct way, or None (nothing changed) where it does not apply."""
        if not (math.isfinite(t_s) and math.isfinite(v_mps) and math.isfinite(x_m)):
            return None
        if carriageway not in (0, 1):
            return None
        v_kmh, lat, heading, lon, sog, t_ms = step_signals(self._geometry, t_s, v_mps, x_m, carriageway)
        lo, hi, (q0, q1, q2, q3, q4, q5) = self._lo, self._hi, self._q
        if not (lo[0] <= v_kmh <= hi[0] and lo[1] <= lat <= hi[1] and lo[2] <= heading <= hi[2]
                and lo[3] <= lon <= hi[3] and lo[4] <= sog <= hi[4] and lo[5] <= t_ms <= hi[5]):
            return None  # the sender refuses a value
        try:
            r = (q0(v_kmh), q1(lat), q2(heading), q3(lon), q4(sog), q5(t_ms))
        except ValueError:  # a raw value beyond its bits
            return None
        if not (lo[0] <= r[0] <= hi[0] and lo[1] <= r[1] <= hi[1] and lo[2] <= r[2] <= hi[2]
                and lo[3] <= r[3] <= hi[3] and lo[4] <= r[4] <= hi[4] and lo[5] <= r[5] <= hi[5]):
            return None  # the receiver refuses what it reads
        counters = encoder._counters
        encoder._counters = [(c + 1) % COUNTER_MODULUS for c in counters]
        return (decoder.feed_own_step(self._ids, counters, r[0], r[1], r[2], r[3], r[5]),)
