"""The road on the earth: a WGS84 polyline, road coordinates <-> WGS84, map matching (pure).

The road is a polyline of WGS84 points joined by geodesics. Its road coordinate ``s_m`` is the
length along that polyline from its first point (geodesic lengths on the WGS84 ellipsoid, by
geographiclib). Carriageway 0 drives in the polyline's direction, carriageway 1 against it;
with right-hand traffic each lies ``carriageway_offset_m`` to its own right of the centre line,
so carriageway 0 to the right of the polyline direction and carriageway 1 to its left.

Each geodesic is cut into pieces of at most ``max_segment_m``; within a piece positions are
computed in the local plane at its middle (metres per degree from the ellipsoid's meridian and
prime-vertical radii), which is exact to far below a millimetre at 50 m. Beyond the ends the
first and last pieces extend straight, so ``s_m`` may be slightly negative or longer than the road.

Map matching takes a GNSS fix (lat, lon, optional heading) to the nearest point of the polyline:
its road coordinate, the signed lateral offset (positive to the right of the polyline direction,
measured square to the matched piece), and the carriageway: by heading when the fix has one (the
road direction within ``max_heading_error_deg``), else by the side of the centre line. A fix
farther than ``max_distance_m`` from the polyline, or heading across the road, is refused with a
reason, never matched to a wrong place.
"""

from __future__ import annotations

import bisect
import functools
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from geographiclib.geodesic import Geodesic

if TYPE_CHECKING:
    from obu.core.config import ObuConfig

WGS84 = Geodesic.WGS84
_E2 = WGS84.f * (2.0 - WGS84.f)
DEFAULT_MAX_SEGMENT_M = 50.0
DEFAULT_CARRIAGEWAY_OFFSET_M = 3.5
MAX_ABS_LAT_DEG = 85.0  # keeps the local planes well conditioned (no road runs over a pole)
_MIN_SEGMENT_M = 0.01
_MAX_WALK = 8  # local search: pieces walked from the last match before searching the whole road


class GeoError(ValueError):
    """A road cannot be built from the points given; the message says why."""


class Refusal(StrEnum):
    """Why a fix was not matched to the road (a counter name)."""

    INVALID_FIX = "invalid_fix"
    OFF_ROAD = "off_road"
    WRONG_HEADING = "wrong_heading"


@dataclass(frozen=True, slots=True)
class GeoPoint:
    lat_deg: float
    lon_deg: float
    heading_deg: float  # clockwise from north, [0, 360)


class MapMatch(NamedTuple):  # (a tuple: one per fix of every OBU)
    s_m: float  # road coordinate of the fix's foot point on the centre line
    carriageway: int  # 0 along the polyline direction, 1 against it
    offset_m: float  # lateral, + to the right of the polyline direction
    distance_m: float  # from the polyline (past an end: from the end point)
    heading_error_deg: float | None  # fix heading minus carriageway heading, in [-180, 180)


@dataclass(frozen=True, slots=True)
class MapRefusal:
    reason: Refusal
    distance_m: float  # NaN for an invalid fix
    detail: str


def _radii_m_per_deg(lat_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Metres per degree of latitude (meridian radius) and of longitude (parallel) at lat_deg."""
    phi = np.radians(lat_deg)
    w = 1.0 - _E2 * np.sin(phi) ** 2
    m_r = WGS84.a * (1.0 - _E2) / w ** 1.5
    n_r = WGS84.a / np.sqrt(w)
    return m_r * math.pi / 180.0, n_r * np.cos(phi) * math.pi / 180.0


def _wrap180(deg: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def _check_points(points_deg: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    try:
        pts = [(float(lat), float(lon)) for lat, lon in points_deg]
    except (TypeError, ValueError) as exc:
        raise GeoError(f"points must be (lat_deg, lon_deg) pairs: {exc}") from exc
    if len(pts) < 2:
        raise GeoError("a road needs at least two points")
    for lat, lon in pts:
        if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > MAX_ABS_LAT_DEG \
                or abs(lon) > 180.0:
            raise GeoError(f"point ({lat}, {lon}) is not a WGS84 point within +-{MAX_ABS_LAT_DEG} deg")
    return pts


def polyline_length_m(points_deg: Sequence[tuple[float, float]]) -> float:
    """The geodesic length of a road polyline as ``RoadGeometry`` measures it, without densifying
    it (a validation's cost then grows with the points, not with the length); GeoError as there."""
    total = 0.0
    for (lat1, lon1), (lat2, lon2) in itertools.pairwise(_check_points(points_deg)):
        s_m = WGS84.InverseLine(lat1, lon1, lat2, lon2).s13
        if s_m < _MIN_SEGMENT_M:
            raise GeoError(f"points ({lat1}, {lon1}) and ({lat2}, {lon2}) coincide")
        total += s_m
    return total


class RoadGeometry:
    """A road polyline on WGS84 with its road coordinate; immutable after construction."""

    def __init__(self, points_deg: Sequence[tuple[float, float]],
                 carriageway_offset_m: float = DEFAULT_CARRIAGEWAY_OFFSET_M,
                 max_segment_m: float = DEFAULT_MAX_SEGMENT_M) -> None:
        if not (0.0 <= carriageway_offset_m < 100.0 and 1.0 <= max_segment_m <= 1000.0):
            raise GeoError("carriageway_offset_m must be in [0, 100) and max_segment_m in [1, 1000]")
        self.carriageway_offset_m = float(carriageway_offset_m)
        pts = _check_points(points_deg)
        lats, lons, lengths = [], [], []
        for (lat1, lon1), (lat2, lon2) in itertools.pairwise(pts):
            line = WGS84.InverseLine(lat1, lon1, lat2, lon2)
            if line.s13 < _MIN_SEGMENT_M:
                raise GeoError(f"points ({lat1}, {lon1}) and ({lat2}, {lon2}) coincide")
            n = max(1, math.ceil(line.s13 / max_segment_m))
            for i in range(n):
                pos = line.Position(line.s13 * i / n)
                lats.append(pos["lat2"])
                lons.append(pos["lon2"])
                lengths.append(line.s13 / n)
        lats.append(pts[-1][0])
        lons.append(pts[-1][1])
        self._lat0 = np.array(lats[:-1])
        self._lon0 = np.array(lons[:-1])
        lat1 = np.array(lats[1:])
        lon1 = np.array(lons[1:])
        self._kn, self._ke = _radii_m_per_deg((self._lat0 + lat1) / 2.0)
        de = _wrap180(lon1 - self._lon0) * self._ke
        dn = (lat1 - self._lat0) * self._kn
        self._plen = np.hypot(de, dn)
        self._ue = de / self._plen
        self._un = dn / self._plen
        self._ratio = np.array(lengths) / self._plen  # geodesic m per planar m (1 within 1e-9)
        self._s0 = np.concatenate(([0.0], np.cumsum(lengths)[:-1]))
        self._azimuth = np.degrees(np.arctan2(de, dn)) % 360.0
        self.length_m = float(np.sum(lengths))
        self.n_segments = len(lengths)
        # the same numbers as Python floats: scalar code on lists is several times faster than on
        # numpy scalars, with the same IEEE arithmetic (every vehicle step converts one position)
        self._s0_list: list[float] = self._s0.tolist()
        self._pieces: list[tuple[float, ...]] = list(zip(
            self._lat0.tolist(), self._lon0.tolist(), self._kn.tolist(), self._ke.tolist(), self._ue.tolist(),
            self._un.tolist(), self._plen.tolist(), self._ratio.tolist(), self._s0_list,
            self._azimuth.tolist(), strict=True))
        # the same as rows of one array (fix_deg_many: one lookup per vehicle for all of them)
        self._piece_rows = np.stack((self._lat0, self._lon0, self._kn, self._ke, self._ue, self._un,
                                     self._ratio, self._s0, self._azimuth), axis=1)
        self._cw_offset_m = np.array((self.carriageway_offset_m, -self.carriageway_offset_m))

    def _segment(self, s_m: float) -> int:
        k = bisect.bisect_right(self._s0_list, s_m) - 1
        return min(max(k, 0), self.n_segments - 1)

    def point(self, s_m: float, offset_m: float = 0.0) -> tuple[float, float]:
        """(lat_deg, lon_deg) at road coordinate s_m, offset_m to the right of the polyline."""
        lat0, lon0, kn, ke, ue, un, _, ratio, s0, _ = self._pieces[self._segment(s_m)]
        t = (s_m - s0) / ratio
        e = t * ue + offset_m * un
        n = t * un - offset_m * ue
        return lat0 + n / kn, (lon0 + e / ke + 180.0) % 360.0 - 180.0

    def road_azimuth_deg(self, s_m: float) -> float:
        """Azimuth of the polyline direction at s_m (clockwise from north)."""
        return self._pieces[self._segment(s_m)][9]

    def position(self, s_m: float, carriageway: int) -> GeoPoint:
        """Where a vehicle at road coordinate s_m on a carriageway is, and its heading."""
        return GeoPoint(*self.fix_deg(s_m, carriageway))

    def fix_deg(self, s_m: float, carriageway: int) -> tuple[float, float, float]:
        """``position`` as a plain (lat_deg, lon_deg, heading_deg) (every vehicle step asks)."""
        if carriageway not in (0, 1):
            raise GeoError(f"carriageway {carriageway!r} is not 0 or 1")
        offset_m = self.carriageway_offset_m if carriageway == 0 else -self.carriageway_offset_m
        lat0, lon0, kn, ke, ue, un, _, ratio, s0, azimuth = self._pieces[self._segment(s_m)]
        t = (s_m - s0) / ratio
        e = t * ue + offset_m * un
        n = t * un - offset_m * ue
        return lat0 + n / kn, (lon0 + e / ke + 180.0) % 360.0 - 180.0, (azimuth + 180.0 * carriageway) % 360.0

    def fix_deg_many(self, s_m: np.ndarray, carriageway: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``fix_deg`` of many vehicles at once: (lat_deg, lon_deg, heading_deg) arrays, the same
        IEEE operations elementwise, so the same numbers (the batch CAN encoder of a step). A
        carriageway other than 0 or 1 is a GeoError; a non-finite s_m gives a row of no meaning."""
        s = np.asarray(s_m, dtype=np.float64)
        cw = np.asarray(carriageway)
        if cw.dtype.kind not in "iub" or (cw.size and (cw.min() < 0 or cw.max() > 1)):
            raise GeoError("a carriageway is not 0 or 1")
        k = np.searchsorted(self._s0, s, side="right") - 1
        np.minimum(np.maximum(k, 0, out=k), self.n_segments - 1, out=k)
        lat0, lon0, kn, ke, ue, un, ratio, s0, azimuth = self._piece_rows[k].T
        offset_m = self._cw_offset_m[cw.astype(np.intp)]
        with np.errstate(invalid="ignore", over="ignore"):
            t = (s - s0) / ratio
            e = t * ue + offset_m * un
            n = t * un - offset_m * ue
            lat = lat0 + n / kn
            lon = (lon0 + e / ke + 180.0) % 360.0 - 180.0
            heading = (azimuth + 180.0 * cw) % 360.0
        return lat, lon, heading

    def match(self, lat_deg: float, lon_deg: float, heading_deg: float | None = None, *,
              max_distance_m: float = 25.0,
              max_heading_error_deg: float = 60.0) -> MapMatch | MapRefusal:
        """Map-match a GNSS fix onto the road (see the module doc)."""
        return self.match_near(lat_deg, lon_deg, heading_deg, None, max_distance_m=max_distance_m,
                               max_heading_error_deg=max_heading_error_deg)[0]

    def match_near(self, lat_deg: float, lon_deg: float, heading_deg: float | None, near: int | None, *,
                   max_distance_m: float = 25.0, max_heading_error_deg: float = 60.0
                   ) -> tuple[MapMatch | MapRefusal, int | None]:
        """``match``, searching first near piece ``near`` (the last match's, see ``MapMatcher``);
        returns the result and the matched piece (None when refused)."""
        try:
            lat, lon = float(lat_deg), float(lon_deg)
            hdg = None if heading_deg is None else float(heading_deg)
        except (TypeError, ValueError):
            return MapRefusal(Refusal.INVALID_FIX, math.nan,
                              f"fix ({lat_deg!r}, {lon_deg!r}) is not numeric"), None
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0) \
                or (hdg is not None and not math.isfinite(hdg)):
            return MapRefusal(Refusal.INVALID_FIX, math.nan,
                              f"fix ({lat}, {lon}, {hdg}) is not a WGS84 fix"), None
        found = None if near is None else self._nearest_walk(lat, lon, near)
        if found is None or not found[3] <= max_distance_m:  # a refusal is always the whole road's
            found = self._nearest(lat, lon)
        k, t, offset, dist = found
        if not dist <= max_distance_m:
            return MapRefusal(Refusal.OFF_ROAD, dist,
                              f"{dist:.1f} m from the road (limit {max_distance_m} m)"), None
        piece = self._pieces[k]
        s = piece[8] + t * piece[7]
        az = piece[9]
        if hdg is None:
            return MapMatch(s, 0 if offset >= 0.0 else 1, offset, dist, None), k
        errors = [(hdg - az + 180.0) % 360.0 - 180.0, (hdg - az - 180.0 + 180.0) % 360.0 - 180.0]
        cw = 0 if abs(errors[0]) <= abs(errors[1]) else 1
        if abs(errors[cw]) > max_heading_error_deg:
            return MapRefusal(Refusal.WRONG_HEADING, dist,
                              f"heading {hdg:.1f} deg is {abs(errors[cw]):.1f} deg off the road's"), None
        return MapMatch(s, cw, offset, dist, errors[cw]), k

    def _nearest(self, lat: float, lon: float) -> tuple[int, float, float, float]:
        """Nearest piece k, planar parameter t along it, lateral offset and distance (m)."""
        pe = _wrap180(lon - self._lon0) * self._ke
        pn = (lat - self._lat0) * self._kn
        t = pe * self._ue + pn * self._un
        tc = np.clip(t, 0.0, self._plen)
        dist = np.hypot(pe - tc * self._ue, pn - tc * self._un)
        k = int(np.argmin(dist))
        tk = float(t[k])
        # past the first or last point the road extends straight: keep t unclamped there
        if not ((k == 0 and tk < 0.0) or (k == self.n_segments - 1 and tk > self._plen[k])):
            tk = float(tc[k])
        return k, tk, float(pe[k] * self._un[k] - pn[k] * self._ue[k]), float(dist[k])

    def _nearest_walk(self, lat: float, lon: float, k: int) -> tuple[int, float, float, float] | None:
        """``_nearest`` by walking from piece k to the nearest piece along the road (at most
        ``_MAX_WALK`` pieces; None beyond): a vehicle moves a piece or two per step, so this is
        3 or 4 pieces instead of all. Ties go to the lower piece, as ``np.argmin`` does. It finds
        the nearest piece wherever the road does not come back to within the matching distance of
        itself (no hairpins), which a motorway stretch does not."""
        pieces = self._pieces
        n = self.n_segments
        k = min(max(k, 0), n - 1)
        d = _dist2(pieces[k], lat, lon)
        walked = 0
        while k > 0 and walked <= _MAX_WALK:  # backwards while not farther (ties: lower piece)
            dk = _dist2(pieces[k - 1], lat, lon)
            if dk > d:
                break
            k, d, walked = k - 1, dk, walked + 1
        while k < n - 1 and walked <= _MAX_WALK:  # forwards while nearer
            dk = _dist2(pieces[k + 1], lat, lon)
            if not dk < d:
                break
            k, d, walked = k + 1, dk, walked + 1
        if walked > _MAX_WALK:
            return None
        lat0, lon0, kn, ke, ue, un, plen = pieces[k][:7]
        pe = ((lon - lon0 + 180.0) % 360.0 - 180.0) * ke
        pn = (lat - lat0) * kn
        t = pe * ue + pn * un
        tc = 0.0 if t < 0.0 else (plen if t > plen else t)
        dist = math.hypot(pe - tc * ue, pn - tc * un)
        if not ((k == 0 and t < 0.0) or (k == n - 1 and t > plen)):
            t = tc
        return k, t, pe * un - pn * ue, dist


def _dist2(piece: tuple[float, ...], lat: float, lon: float) -> float:
    """Squared distance of a fix from one piece (the arithmetic of ``RoadGeometry._nearest``)."""
    lat0, lon0, kn, ke, ue, un, plen = piece[:7]
    pe = ((lon - lon0 + 180.0) % 360.0 - 180.0) * ke
    pn = (lat - lat0) * kn
    t = pe * ue + pn * un
    tc = 0.0 if t < 0.0 else (plen if t > plen else t)
    de, dn = pe - tc * ue, pn - tc * un
    return de * de + dn * dn


class MapMatcher:
    """One vehicle's map matching: each fix is first searched for from the piece of the last match
    (``RoadGeometry.match_near``), over the whole road only for the first fix, after a jump, and
    for every refusal (so a refusal never depends on the history)."""

    __slots__ = ("_near", "max_distance_m", "max_heading_error_deg", "road")

    def __init__(self, road: RoadGeometry, max_distance_m: float = 25.0,
                 max_heading_error_deg: float = 60.0) -> None:
        self.road = road
        self.max_distance_m = max_distance_m
        self.max_heading_error_deg = max_heading_error_deg
        self._near: int | None = None

    def match(self, lat_deg: float, lon_deg: float, heading_deg: float | None = None
              ) -> MapMatch | MapRefusal:
        result, k = self.road.match_near(lat_deg, lon_deg, heading_deg, self._near,
                                         max_distance_m=self.max_distance_m,
                                         max_heading_error_deg=self.max_heading_error_deg)
        self._near = k
        return result


def straight_points(lat_deg: float, lon_deg: float, azimuth_deg: float,
                    length_m: float) -> list[tuple[float, float]]:
    """A straight road: one geodesic from a start point along an azimuth."""
    end = WGS84.Direct(lat_deg, lon_deg, azimuth_deg, length_m)
    return [(lat_deg, lon_deg), (end["lat2"], end["lon2"])]


def arc_points(lat_deg: float, lon_deg: float, azimuth_deg: float, length_m: float,
               radius_m: float, chord_m: float = 10.0) -> list[tuple[float, float]]:
    """A circular arc of a given polyline length: equal geodesic chords, each turning by
    chord/radius (to the right for a positive radius, to the left for a negative one)."""
    if radius_m == 0.0 or not chord_m > 0.0 or not length_m > 0.0:
        raise GeoError("arc needs a non-zero radius and positive chord and length")
    n = max(1, math.ceil(length_m / chord_m))
    chord = length_m / n
    turn_deg = math.degrees(chord / radius_m)
    pts = [(lat_deg, lon_deg)]
    lat, lon, az = lat_deg, lon_deg, azimuth_deg + turn_deg / 2.0
    for _ in range(n):
        step = WGS84.Direct(lat, lon, az, chord)
        lat, lon = step["lat2"], step["lon2"]
        pts.append((lat, lon))
        az = step["azi2"] + turn_deg
    return pts


@functools.lru_cache(maxsize=32)
def cached_geometry(points_deg: tuple[tuple[float, float], ...], carriageway_offset_m: float) -> RoadGeometry:
    """One RoadGeometry per polyline and offset per process (every OBU of a host shares it)."""
    return RoadGeometry(points_deg, carriageway_offset_m)


def geometry_of(config: ObuConfig) -> RoadGeometry:
    """The road of an OBU config's ``[map]``: its polyline, or a straight road from its origin."""
    points = config.map_polyline_deg
    if points is None:
        lat, lon = config.map_origin_deg
        points = tuple(straight_points(lat, lon, config.map_azimuth_deg, config.map_length_m))
    return cached_geometry(tuple(points), config.carriageway_offset_m)
