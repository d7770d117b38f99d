"""The road on WGS84: hand-computed points on the equator and a meridian, geographiclib geodesics as
the independent reference elsewhere, a curved road against a straight one, map matching refusals."""

from __future__ import annotations

import math

import pytest
from geographiclib.geodesic import Geodesic
from hypothesis import given, settings
from hypothesis import strategies as st

from obu.core.geo import (
    GeoError,
    MapMatch,
    MapRefusal,
    Refusal,
    RoadGeometry,
    arc_points,
    straight_points,
)

A_M = 6378137.0  # WGS84 semi-major axis
F = 1 / 298.257223563
E2 = F * (2 - F)
EQ_M_PER_DEG_LON = A_M * math.pi / 180  # 111319.4908 m per degree along the equator
EQ_M_PER_DEG_LAT = A_M * (1 - E2) * math.pi / 180  # meridian radius at the equator: 110574.2727 m
OFF = 3.5  # carriageway offset


def _gap_m(p: tuple[float, float], q: tuple[float, float]) -> float:
    return Geodesic.WGS84.Inverse(p[0], p[1], q[0], q[1])["s12"]


def test_equator_east_west_by_hand() -> None:
    road = RoadGeometry([(0.0, 0.0), (0.0, 0.05)], carriageway_offset_m=OFF)
    assert road.length_m == pytest.approx(0.05 * EQ_M_PER_DEG_LON, abs=1e-6)
    lat, lon = road.point(1000.0)
    assert (lat, lon) == pytest.approx((0.0, 1000.0 / EQ_M_PER_DEG_LON), abs=1e-11)
    east = road.position(1000.0, 0)  # drives east, its right is south
    assert (east.lat_deg, east.lon_deg, east.heading_deg) == pytest.approx(
        (-OFF / EQ_M_PER_DEG_LAT, 1000.0 / EQ_M_PER_DEG_LON, 90.0), abs=1e-10)
    west = road.position(1000.0, 1)
    assert (west.lat_deg, west.heading_deg) == pytest.approx((OFF / EQ_M_PER_DEG_LAT, 270.0), abs=1e-10)


def test_meridian_north_south_by_hand() -> None:
    road = RoadGeometry([(0.0, 11.0), (0.05, 11.0)], carriageway_offset_m=OFF)
    # the meridian radius is stationary at the equator: 0.05 deg of arc to ~1e-5 m
    assert road.length_m == pytest.approx(0.05 * EQ_M_PER_DEG_LAT, abs=1e-3)
    north = road.position(2000.0, 0)  # drives north, its right is east
    assert (north.lat_deg, north.lon_deg, north.heading_deg) == pytest.approx(
        (2000.0 / EQ_M_PER_DEG_LAT, 11.0 + OFF / EQ_M_PER_DEG_LON, 0.0), abs=1e-9)
    south = road.position(2000.0, 1)
    assert (south.lon_deg, south.heading_deg) == pytest.approx((11.0 - OFF / EQ_M_PER_DEG_LON, 180.0))


def test_matching_on_the_meridian_by_hand() -> None:
    road = RoadGeometry([(0.0, 11.0), (0.05, 11.0)], carriageway_offset_m=OFF)
    lat = 2000.0 / EQ_M_PER_DEG_LAT
    lon_10m_east = 11.0 + 10.0 / EQ_M_PER_DEG_LON
    m = road.match(lat, lon_10m_east, 2.0)
    assert isinstance(m, MapMatch)
    assert (m.s_m, m.carriageway, m.offset_m, m.distance_m, m.heading_error_deg) == pytest.approx(
        (2000.0, 0, 10.0, 10.0, 2.0), abs=1e-6)
    m = road.match(lat, lon_10m_east, 175.0)  # heading south on the east side: carriageway 1
    assert isinstance(m, MapMatch) and (m.carriageway, m.heading_error_deg) == (1, pytest.approx(-5.0))
    m = road.match(lat, 11.0 - 2.0 / EQ_M_PER_DEG_LON)  # no heading: by side (west = left)
    assert isinstance(m, MapMatch) and (m.carriageway, m.offset_m) == (1, pytest.approx(-2.0))
    # 5 m before the first point: the road extends straight, s is negative
    m = road.match(-5.0 / EQ_M_PER_DEG_LAT, 11.0, 0.0)
    assert isinstance(m, MapMatch) and (m.s_m, m.distance_m) == pytest.approx((-5.0, 5.0), abs=1e-6)


def test_far_wrong_and_invalid_fixes_are_refused_with_a_reason() -> None:
    road = RoadGeometry([(0.0, 11.0), (0.05, 11.0)])
    lat = 2000.0 / EQ_M_PER_DEG_LAT
    far = road.match(lat, 11.0 + 30.0 / EQ_M_PER_DEG_LON, 0.0, max_distance_m=25.0)
    assert isinstance(far, MapRefusal) and far.reason is Refusal.OFF_ROAD
    assert far.distance_m == pytest.approx(30.0, abs=1e-5)  # cos(0.018 deg) = 1 - 5e-8 by hand
    ok = road.match(lat, 11.0 + 24.9 / EQ_M_PER_DEG_LON, 0.0, max_distance_m=25.0)
    assert isinstance(ok, MapMatch)
    end = road.match(0.05 + 30.0 / EQ_M_PER_DEG_LAT, 11.0, 0.0)  # 30 m past the end
    assert isinstance(end, MapRefusal) and end.reason is Refusal.OFF_ROAD
    across = road.match(lat, 11.0, 90.0, max_heading_error_deg=60.0)
    assert isinstance(across, MapRefusal) and across.reason is Refusal.WRONG_HEADING
    for fix in ((math.nan, 11.0, None), (lat, 11.0, math.inf), (95.0, 11.0, None), ("x", 11.0, None)):
        bad = road.match(*fix)  # type: ignore[arg-type]
        assert isinstance(bad, MapRefusal) and bad.reason is Refusal.INVALID_FIX


def test_straight_road_follows_the_geodesic() -> None:
    start = (48.137, 11.575)
    road = RoadGeometry(straight_points(*start, 30.0, 5000.0))
    assert road.length_m == pytest.approx(5000.0, abs=1e-6)
    for s in (0.0, 1234.5, 3333.3, 5000.0):
        ref = Geodesic.WGS84.Direct(*start, 30.0, s)
        assert _gap_m(road.point(s), (ref["lat2"], ref["lon2"])) < 1e-3
        assert road.road_azimuth_deg(s) == pytest.approx(ref["azi2"], abs=1e-3)
        side = Geodesic.WGS84.Direct(ref["lat2"], ref["lon2"], ref["azi2"] + 90.0, OFF)
        p = road.position(s, 0)
        assert _gap_m((p.lat_deg, p.lon_deg), (side["lat2"], side["lon2"])) < 1e-3


_STRAIGHT = RoadGeometry(straight_points(48.137, 11.575, 30.0, 5000.0), carriageway_offset_m=OFF)
_ARC = RoadGeometry(arc_points(48.137, 11.575, 30.0, 5000.0, 2000.0), carriageway_offset_m=OFF)
# a point beside a kink of the polyline can match the next piece: s off by up to offset x turn
_KINK_BOUND_M = 20.0 * 10.0 / 2000.0 + 1e-3  # offset x turn per vertex, + 1 mm for the planar pieces


def test_curved_and_straight_roads_of_the_same_length_give_the_same_road_coordinates() -> None:
    assert _ARC.length_m == pytest.approx(_STRAIGHT.length_m, abs=1e-6)
    turn = (_ARC.road_azimuth_deg(5000.0) - _ARC.road_azimuth_deg(0.0)) % 360.0
    assert turn == pytest.approx(math.degrees(5000.0 / 2000.0), abs=0.5)  # it really curves
    for road in (_STRAIGHT, _ARC):
        for s in (0.0, 0.5, 999.0, 2500.0, 4321.0, 5000.0):
            for cw in (0, 1):
                p = road.position(s, cw)
                m = road.match(p.lat_deg, p.lon_deg, p.heading_deg)
                assert isinstance(m, MapMatch)
                assert m.carriageway == cw and abs(m.s_m - s) < 0.02
                assert m.offset_m == pytest.approx(OFF if cw == 0 else -OFF, abs=0.02)


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 5000.0), st.floats(-20.0, 20.0), st.sampled_from([_STRAIGHT, _ARC]))
def test_roundtrip_anywhere_along_and_beside_the_road(s: float, offset: float, road: RoadGeometry) -> None:
    lat, lon = road.point(s, offset)
    m = road.match(lat, lon)
    assert isinstance(m, MapMatch)
    assert abs(m.s_m - s) <= _KINK_BOUND_M and abs(m.offset_m - offset) <= _KINK_BOUND_M


@pytest.mark.parametrize("points", [[(48.0, 11.0)], [(48.0, 11.0), (48.0, 11.0)],
                                    [(89.0, 11.0), (89.01, 11.0)], [(48.0, 11.0), (math.nan, 11.0)],
                                    [(48.0, "x")]])
def test_bad_roads_are_refused(points: list) -> None:
    with pytest.raises(GeoError):
        RoadGeometry(points)


def test_position_refuses_a_third_carriageway() -> None:
    with pytest.raises(GeoError):
        _STRAIGHT.position(10.0, 2)


def test_fix_deg_many_is_fix_deg_for_every_row() -> None:
    """The batch form (the step's CAN encoder) gives the scalar path's numbers exactly, on a curved
    road, before its start, past its end and at the pieces' joints."""
    import numpy as np

    rng = np.random.default_rng(7)
    joints = [5000.0 * i / _ARC.n_segments for i in range(_ARC.n_segments + 1)]
    s = np.concatenate((rng.uniform(-50.0, _ARC.length_m + 50.0, 500), joints))
    cw = rng.integers(0, 2, len(s))
    lat, lon, heading = _ARC.fix_deg_many(s, cw)
    for i in range(len(s)):
        assert (lat[i], lon[i], heading[i]) == _ARC.fix_deg(float(s[i]), int(cw[i]))
    with pytest.raises(GeoError):
        _ARC.fix_deg_many(np.array([1.0, 2.0]), np.array([0, 2]))
