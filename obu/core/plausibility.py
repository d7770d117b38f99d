"""Plausibility of what a verified frame claims (pure). A valid signature says who sent a claim,
not that it is true: a compromised vehicle signs invented fronts too. These checks catch claims
no vehicle on this road could make; each refusal is counted by its reason.

- ``sender_position``: the sender's position vector is off the road (``RoadGeometry.match``
  refuses it as off_road or across the carriageway).
- ``sender_speed``: two broadcasts of one signer imply a speed above ``max_speed_mps`` (straight
  line between the two positions, so never more than the true speed along the road).
- ``front_near_trace``: a front (DENM event position) farther than ``max_front_offset_m`` from
  the newest point of its detecting vehicle's trace, or from where the originator was when it
  generated the DENM (the DENM frame's source position vector), or a trace whose steps imply an
  impossible speed.
- ``detection_time``: a detection time later than the receiver's clock (plus ``max_skew_ms``).

Distances are local planar (equirectangular at the mean latitude): below 0.1 % error up to tens
of km, far finer than the thresholds.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from obu.core.geo import RoadGeometry

EARTH_RADIUS_M = 6_371_008.8  # mean radius (IUGG)
PLAUSIBILITY_REASONS = ("off_road", "too_fast", "front_far_from_trace", "front_far_from_originator",
                        "trace_too_fast", "detection_in_future")


def distance_m(lat1_e7: int, lon1_e7: int, lat2_e7: int, lon2_e7: int) -> float:
    """Approximate ground distance between two points given in 1e-7 degree."""
    lat1, lat2 = math.radians(lat1_e7 * 1e-7), math.radians(lat2_e7 * 1e-7)
    dlon = math.radians((lon2_e7 - lon1_e7) * 1e-7)
    x = dlon * math.cos((lat1 + lat2) / 2.0)
    return EARTH_RADIUS_M * math.hypot(x, lat2 - lat1)


@dataclass(frozen=True, slots=True)
class PlausibilityConfig:
    max_speed_mps: float = 70.0  # 252 km/h: above what traffic on the road drives
    max_front_offset_m: float = 200.0  # the detector reports a front where the vehicle is
    max_skew_ms: int = 100
    max_off_road_m: float = 25.0


class Plausibility:
    """One receiver's plausibility checks, with ``counters`` per reason. Each check returns True
    when the claim is plausible."""

    def __init__(self, config: PlausibilityConfig | None = None) -> None:
        self.config = config or PlausibilityConfig()
        self.counters: dict[str, int] = dict.fromkeys(PLAUSIBILITY_REASONS, 0)
        self._last: dict[bytes, tuple[int, int, int]] = {}  # signer -> (time us, lat, lon)

    def _refuse(self, reason: str) -> bool:
        self.counters[reason] += 1
        return False

    def sender_position(self, geometry: RoadGeometry, lat_e7: int, lon_e7: int,
                        heading_ddeg: int | None = None) -> bool:
        heading = None if heading_ddeg is None else heading_ddeg / 10.0
        m = geometry.match(lat_e7 * 1e-7, lon_e7 * 1e-7, heading,
                           max_distance_m=self.config.max_off_road_m)
        if hasattr(m, "reason"):  # a MapRefusal: off the road, across it, or no fix
            return self._refuse("off_road")
        return True

    def sender_speed(self, signer: bytes, time_us: int, lat_e7: int, lon_e7: int) -> bool:
        """Record this broadcast's position; refuse it if the signer could not have driven here."""
        last = self._last.get(signer)
        if last is not None and time_us > last[0]:
            v = distance_m(last[1], last[2], lat_e7, lon_e7) / ((time_us - last[0]) / 1e6)
            if v > self.config.max_speed_mps:
                return self._refuse("too_fast")  # the last plausible position stays the reference
        if last is None or time_us > last[0]:
            self._last[signer] = (time_us, lat_e7, lon_e7)
        return True

    def front_near_trace(self, event_e7: tuple[int, int], trace: Sequence[tuple[int, int, int]],
                         originator_e7: tuple[int, int] | None = None) -> bool:
        """``trace``: the detecting vehicle's absolute path history, newest first, as
        (lat_e7, lon_e7, its_ms) (``obu.wire.denm.history_from_trace``)."""
        reason = self.front_reason(event_e7, trace, originator_e7)
        return True if reason is None else self._refuse(reason)

    def front_reason(self, event_e7: tuple[int, int], trace: Sequence[tuple[int, int, int]],
                     originator_e7: tuple[int, int] | None = None) -> str | None:
        """The reason ``front_near_trace`` refuses these, or None; not counted. It depends on the
        message's content alone, so a caller may keep it by the message's bytes."""
        c = self.config
        if trace and distance_m(*event_e7, trace[0][0], trace[0][1]) > c.max_front_offset_m:
            return "front_far_from_trace"
        if originator_e7 is not None and distance_m(*event_e7, *originator_e7) > c.max_front_offset_m:
            return "front_far_from_originator"
        for (la1, lo1, t1), (la2, lo2, t2) in itertools.pairwise(trace):
            dt_s = (t1 - t2) / 1000.0
            if dt_s <= 0 or distance_m(la1, lo1, la2, lo2) / dt_s > c.max_speed_mps:
                return "trace_too_fast"
        return None

    def detection_time(self, detection_its_ms: int, now_its_ms: int) -> bool:
        if detection_its_ms > now_its_ms + self.config.max_skew_ms:
            return self._refuse("detection_in_future")
        return True


__all__ = ["PLAUSIBILITY_REASONS", "Plausibility", "PlausibilityConfig", "distance_m"]
