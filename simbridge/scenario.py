"""Scenario files (``config/scenarios/*.toml``): schema, ``--set`` overrides, validation.

A scenario has typed traffic parts (``Scenario.traffic``: road, drivers, MOBIL, blockage, dt,
duration, inflow, equipment rate alpha), a seed and a record interval, and keeps the resolved raw
tree (``Scenario.raw``) so that other modules parse their own sections:

- ``[obu]``: nested overrides of ``config/obu.toml`` (e.g. ``[obu.ivc] cycle_s = 0.5``), merged
  by ``Scenario.obu_tree()``/``obu_config()`` and validated at load time; its ``[obu.map]`` comes
  from ``[road]``: the road on the earth (``geometry`` straight | arc | points, WGS84), so that
  simbridge's GNSS frames and the OBUs' map matching use one polyline;
- ``[cosim]``, ``[experiment]``, ``[attack]``: owned by other modules, not validated here;
- ``[sumo]``: with ``[traffic] backend = "sumo"``, the SUMO configuration and the edges of the
  road (``simbridge/sumo/settings.py``); ``[road]`` is then derived from the SUMO network, and
  ``[drivers]``, ``[mobil]``, ``[blockage]`` and the inflow are the SUMO files' business.

Any other top-level section, an unknown key in a traffic section or a bad value is a ConfigError.
Speeds are km/h in the file and m/s in the typed parts.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from obu.core.config import ConfigError, ObuConfig, apply_overrides, is_finite_number, number_in
from obu.core.geo import (
    DEFAULT_CARRIAGEWAY_OFFSET_M,
    MAX_ABS_LAT_DEG,
    GeoError,
    arc_points,
    polyline_length_m,
    straight_points,
)
from obu.core.model import kmh_to_mps
from obu.io.configfile import DEFAULT_OBU_CONFIG_PATH, default_obu_tree, read_toml
from simbridge.sumo.settings import KEYS as SUMO_KEYS
from simbridge.sumo.settings import SumoSettings, sumo_settings
from simbridge.traffic.backend import BACKENDS
from simbridge.traffic.prefill import INITIAL_STATES, check_demand
from simbridge.traffic.road import BlockageConfig, DriverConfig, MobilConfig, RoadConfig, TrafficConfig

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "config" / "scenarios"

_KNOWN: dict[str, set[str]] = {
    "run": {"name", "seed"},
    "road": {"length_m", "lanes", "carriageways", "geometry", "origin_deg", "azimuth_deg", "radius_m",
             "points_deg", "carriageway_offset_m"},
    "traffic": {"backend", "dt_s", "duration_s", "inflow_veh_h_lane", "initial", "jam_every_m",
                "jam_length_m"},
    "drivers": {"v0_mean_kmh", "v0_sd_kmh", "v0_min_kmh", "v0_max_kmh", "time_gap_s", "s0_m", "a_mps2",
                "b_mps2", "delta", "length_m"},
    "mobil": {"enabled", "politeness", "threshold_mps2", "b_safe_mps2", "bias_right_mps2"},
    "blockage": {"enabled", "carriageway", "x_m", "lanes", "start_s", "duration_s", "period_s"},
    "equipment": {"alpha"},
    "record": {"interval_s", "pcap", "can"},
    "sumo": SUMO_KEYS,
}
_FOREIGN = {"obu", "cosim", "experiment", "security", "attack"}  # parsed by their owners
ROAD_GEOMETRIES = ("straight", "arc", "points")
DEFAULT_ORIGIN_DEG = (48.137, 11.575)  # config/obu.toml's [map] origin (Munich)
DEFAULT_AZIMUTH_DEG = 90.0  # eastwards
# [obu.map] keys that place the road: a scenario sets them through [road], never directly
MAP_PLACE_KEYS = ("origin_deg", "azimuth_deg", "length_m", "polyline_deg", "carriageway_offset_m")


@dataclass(frozen=True)
class Scenario:
    name: str
    seed: int
    traffic: TrafficConfig
    record_interval_s: float
    raw: dict[str, Any]  # the resolved tree (file + overrides)
    path: str | None = None
    sumo: SumoSettings | None = None  # [traffic] backend = "sumo" only
    record_pcap: bool = False  # [record] pcap: every broadcast's GN frames into DIR/ivc.pcap
    record_can: bool = False   # [record] can: every vehicle bus into DIR/can/obu-<vid>.log

    @property
    def road(self) -> RoadConfig:
        return self.traffic.road

    @property
    def drivers(self) -> DriverConfig:
        return self.traffic.drivers

    @property
    def mobil(self) -> MobilConfig:
        return self.traffic.mobil

    @property
    def blockage(self) -> BlockageConfig | None:
        return self.traffic.blockage

    @property
    def alpha(self) -> float:
        return self.traffic.alpha

    def section(self, name: str) -> dict[str, Any]:
        """A raw top-level section (deep copy), ``{}`` when absent."""
        value = self.raw.get(name, {})
        return copy.deepcopy(value) if isinstance(value, dict) else {}

    def obu_tree(self) -> dict[str, Any]:
        """The OBU config tree of this scenario: ``config/obu.toml`` merged with ``[obu]``, its
        ``[map]`` the road's place from ``[road]`` (what every OBU of every run mode gets)."""
        return obu_tree_of(self.raw)

    def obu_config(self) -> ObuConfig:
        """``obu_tree()`` validated."""
        return obu_config_from_tree(self.obu_tree(), merged=True)


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def obu_config_from_tree(obu_section: Any, *, merged: bool = False) -> ObuConfig:
    """An ``[obu]`` section (merged with config/obu.toml here unless ``merged``), validated."""
    if not isinstance(obu_section, dict):
        raise ConfigError("[obu] must be a table of obu.toml sections")
    try:
        return ObuConfig.from_tree(obu_section if merged else _deep_merge(default_obu_tree(), obu_section),
                                   base_dir=DEFAULT_OBU_CONFIG_PATH.parent)
    except ConfigError as exc:
        raise ConfigError(f"[obu] {exc}") from exc


def obu_tree_of(raw: dict[str, Any]) -> dict[str, Any]:
    """config/obu.toml merged with a scenario tree's ``[obu]``, and ``[obu.map]`` set from
    ``[road]`` (``road_map``): one polyline for simbridge's GNSS frames and the OBUs' matching."""
    obu = raw.get("obu", {})
    if not isinstance(obu, dict):
        raise ConfigError("[obu] must be a table of obu.toml sections")
    own_map = obu.get("map", {})
    placed = sorted(set(own_map) & set(MAP_PLACE_KEYS)) if isinstance(own_map, dict) else []
    if placed:
        raise ConfigError(f"[obu.map] {', '.join(placed)}: the road's place on the earth is set in [road] "
                          "(geometry, origin_deg, azimuth_deg, radius_m, points_deg, carriageway_offset_m)")
    tree = _deep_merge(default_obu_tree(), obu)
    road = raw.get("road", {})
    length_m = _road(road if isinstance(road, dict) else {}).length_m
    section = tree.get("map") if isinstance(tree.get("map"), dict) else {}
    tree["map"] = {k: v for k, v in section.items() if k != "polyline_deg"} | road_map(road, length_m)
    return tree


def _sect(tree: dict[str, Any], name: str) -> dict[str, Any]:
    value = tree.get(name, {})
    if not isinstance(value, dict):
        raise ConfigError(f"[{name}] must be a table")
    return value


_num = number_in  # the project's one number rule (obu/core/config.py)


def _int(sect: dict[str, Any], section: str, key: str, default: int, *, lo: int, hi: int) -> int:
    v = _num(sect, section, key, float(default), lo=lo, hi=hi)
    if v != int(v):
        raise ConfigError(f"[{section}] {key} = {sect.get(key)!r} is not a whole number")
    return int(v)


def _bool(sect: dict[str, Any], section: str, key: str, default: bool) -> bool:
    value = sect.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"[{section}] {key} = {value!r} is not true/false")
    return value


def _multiple(a: float, b: float) -> bool:
    """Is a an integer multiple of b (to 1e-9)?"""
    k = round(a / b)
    return k >= 1 and abs(k * b - a) < 1e-9 * max(1.0, a)


def _check_sections(tree: dict[str, Any]) -> None:
    for section, value in tree.items():
        if section in _FOREIGN:
            if not isinstance(value, dict):
                raise ConfigError(f"[{section}] must be a table")
            continue
        if section not in _KNOWN:
            known = ", ".join(sorted(set(_KNOWN) | _FOREIGN))
            raise ConfigError(f"unknown section [{section}] (known: {known})")
        if not isinstance(value, dict):
            raise ConfigError(f"[{section}] must be a table")
        for key in value:
            if key not in _KNOWN[section]:
                raise ConfigError(f"[{section}] unknown key {key!r}")


def _road_geometry(r: dict[str, Any], length_m: float) -> tuple[str, list[tuple[float, float]], float]:
    """``[road]`` geometry: its kind, its WGS84 polyline and the carriageway offset, validated."""
    kind = r.get("geometry", "straight")
    if kind not in ROAD_GEOMETRIES:
        raise ConfigError(f"[road] geometry = {kind!r}: use {', '.join(ROAD_GEOMETRIES)}")
    # (origin_deg and azimuth_deg are not used by "points", whose first point is the origin, but
    # allowed: a scenario file that states them can still be switched to points by --set)
    unused = {"straight": ("radius_m", "points_deg"), "arc": ("points_deg",), "points": ("radius_m",)}[kind]
    for key in unused:
        if key in r:
            raise ConfigError(f"[road] {key} has no meaning for geometry = {kind!r}")
    offset = _num(r, "road", "carriageway_offset_m", DEFAULT_CARRIAGEWAY_OFFSET_M, lo=0.0, hi=99.0)
    try:
        if kind == "points":
            points = [_lat_lon(v, f"points_deg[{i}]") for i, v in enumerate(_list(r.get("points_deg")))]
            if len(points) < 2:
                raise ConfigError("[road] points_deg needs at least two points [lat_deg, lon_deg]")
            polyline_m = polyline_length_m(points)
            if polyline_m < length_m - 0.5:
                raise ConfigError(f"[road] points_deg is {polyline_m:.1f} m long, shorter than length_m = "
                                  f"{length_m}")
            return kind, points, offset
        lat, lon = _lat_lon(r.get("origin_deg", list(DEFAULT_ORIGIN_DEG)), "origin_deg")
        azimuth = _num(r, "road", "azimuth_deg", DEFAULT_AZIMUTH_DEG, lo=-360.0, hi=360.0)
        if kind == "straight":
            return kind, straight_points(lat, lon, azimuth, length_m), offset
        radius = _num(r, "road", "radius_m", None, lo=-1e7, hi=1e7)
        if abs(radius) < 100.0 or length_m > math.pi * abs(radius):
            raise ConfigError(f"[road] radius_m = {radius}: |radius| >= 100 m and at most a half circle "
                              f"(|radius| >= length_m / pi = {length_m / math.pi:.0f} m)")
        return kind, arc_points(lat, lon, azimuth, length_m, radius), offset
    except GeoError as exc:
        raise ConfigError(f"[road] {exc}") from exc


def _list(value: Any) -> list[Any]:
    if not isinstance(value, list):
        raise ConfigError(f"[road] points_deg = {value!r} is not a list of [lat_deg, lon_deg]")
    return value


def _lat_lon(value: Any, key: str) -> tuple[float, float]:
    ok = isinstance(value, list | tuple) and len(value) == 2 and all(is_finite_number(v) for v in value)
    if not ok or not (-MAX_ABS_LAT_DEG <= value[0] <= MAX_ABS_LAT_DEG and -180.0 <= value[1] <= 180.0):
        raise ConfigError(f"[road] {key} = {value!r} is not a point [lat_deg, lon_deg] "
                          f"(|lat| <= {MAX_ABS_LAT_DEG})")
    return float(value[0]), float(value[1])


def road_map(road: Any, length_m: float) -> dict[str, Any]:
    """The OBU ``[map]`` keys that place a scenario's road (``[road]`` geometry): a straight road
    as its origin, azimuth and length, any other as its polyline."""
    r = road if isinstance(road, dict) else {}
    kind, points, offset = _road_geometry(r, length_m)
    if kind == "straight":
        lat, lon = points[0]
        return {"origin_deg": [lat, lon], "length_m": length_m, "carriageway_offset_m": offset,
                "azimuth_deg": _num(r, "road", "azimuth_deg", DEFAULT_AZIMUTH_DEG, lo=-360.0, hi=360.0)}
    return {"origin_deg": list(points[0]), "length_m": length_m, "carriageway_offset_m": offset,
            "polyline_deg": [list(p) for p in points]}


def _road(r: dict[str, Any]) -> RoadConfig:
    return RoadConfig(
        length_m=_num(r, "road", "length_m", 5000.0, lo=100.0, hi=1e6),
        lanes=_int(r, "road", "lanes", 2, lo=1, hi=8),
        carriageways=_int(r, "road", "carriageways", 2, lo=1, hi=2),
    )


def _inflow(tr: dict[str, Any], road: RoadConfig) -> tuple[float, ...]:
    inflow_raw = tr.get("inflow_veh_h_lane", 1800.0)
    values = inflow_raw if isinstance(inflow_raw, list) else [inflow_raw] * road.carriageways
    if len(values) != road.carriageways:
        raise ConfigError(f"[traffic] inflow_veh_h_lane = {inflow_raw!r}: give one value or one per "
                          f"carriageway ({road.carriageways})")
    key = "inflow_veh_h_lane"
    return tuple(_num({key: v}, "traffic", key, None, lo=0.0, hi=5000.0) for v in values)


def _drivers(d: dict[str, Any]) -> DriverConfig:
    v0_min = _num(d, "drivers", "v0_min_kmh", 70.0, lo=1.0, hi=400.0)
    v0_max = _num(d, "drivers", "v0_max_kmh", 170.0, lo=1.0, hi=400.0)
    if v0_min > v0_max:
        raise ConfigError(f"[drivers] v0_min_kmh = {v0_min} is above v0_max_kmh = {v0_max}")
    return DriverConfig(
        v0_mean_mps=kmh_to_mps(_num(d, "drivers", "v0_mean_kmh", 120.0, lo=1.0, hi=400.0)),
        v0_sd_mps=kmh_to_mps(_num(d, "drivers", "v0_sd_kmh", 18.0, lo=0.0, hi=200.0)),
        v0_min_mps=kmh_to_mps(v0_min),
        v0_max_mps=kmh_to_mps(v0_max),
        time_gap_s=_num(d, "drivers", "time_gap_s", 1.5, lo=0.0, hi=10.0, lo_open=True),
        s0_m=_num(d, "drivers", "s0_m", 2.0, lo=0.0, hi=50.0),
        a_mps2=_num(d, "drivers", "a_mps2", 1.0, lo=0.0, hi=10.0, lo_open=True),
        b_mps2=_num(d, "drivers", "b_mps2", 2.0, lo=0.0, hi=10.0, lo_open=True),
        delta=_num(d, "drivers", "delta", 4.0, lo=0.0, hi=20.0, lo_open=True),
        length_m=_num(d, "drivers", "length_m", 5.0, lo=0.0, hi=30.0, lo_open=True),
    )


def _mobil(m: dict[str, Any]) -> MobilConfig:
    return MobilConfig(
        enabled=_bool(m, "mobil", "enabled", True),
        politeness=_num(m, "mobil", "politeness", 0.2, lo=0.0, hi=2.0),
        threshold_mps2=_num(m, "mobil", "threshold_mps2", 0.1, lo=0.0, hi=5.0),
        b_safe_mps2=_num(m, "mobil", "b_safe_mps2", 4.0, lo=0.0, hi=20.0, lo_open=True),
        bias_right_mps2=_num(m, "mobil", "bias_right_mps2", 0.3, lo=-5.0, hi=5.0),
    )


def _blockage(b: dict[str, Any], road: RoadConfig) -> BlockageConfig | None:
    if not b or not _bool(b, "blockage", "enabled", True):
        return None
    lanes_raw = b.get("lanes", list(range(road.lanes)))
    if (not isinstance(lanes_raw, list) or not lanes_raw
            or any(isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < road.lanes
                   for x in lanes_raw)):
        raise ConfigError(f"[blockage] lanes = {lanes_raw!r}: a non-empty list of lane indices "
                          f"0..{road.lanes - 1}")
    period = _num(b, "blockage", "period_s", 0.0, lo=0.0, hi=1e6)
    if 0.0 < period <= _num(b, "blockage", "duration_s", None, lo=0.0, hi=1e6, lo_open=True):
        raise ConfigError(f"[blockage] period_s = {period} must be 0 (once) or longer than duration_s")
    return BlockageConfig(
        carriageway=_int(b, "blockage", "carriageway", 0, lo=0, hi=road.carriageways - 1),
        x_m=_num(b, "blockage", "x_m", None, lo=0.0, hi=road.length_m),
        lanes=tuple(sorted(set(lanes_raw))),
        start_s=_num(b, "blockage", "start_s", None, lo=0.0, hi=1e6),
        duration_s=_num(b, "blockage", "duration_s", None, lo=0.0, hi=1e6, lo_open=True),
        period_s=period,
    )


def _sumo(tree: dict[str, Any], path: str | None) -> SumoSettings:
    """``[sumo]``; the sections the SUMO files replace must be absent."""
    for section in ("drivers", "mobil"):
        if section in tree:
            raise ConfigError(f"[{section}] does not apply to [traffic] backend = 'sumo' (the vTypes of the "
                              f"SUMO route files say how vehicles drive)")
    if _bool(_sect(tree, "blockage"), "blockage", "enabled", False):
        raise ConfigError("[blockage] does not apply to [traffic] backend = 'sumo': put it into the SUMO "
                          "scenario (config/sumo/paper/ closes the lanes with a signal)")
    if "inflow_veh_h_lane" in _sect(tree, "traffic"):
        raise ConfigError("[traffic] inflow_veh_h_lane does not apply to backend = 'sumo' (the demand is "
                          "in the SUMO route files)")
    base = Path(path).resolve().parent if path else Path.cwd()
    return sumo_settings(_sect(tree, "sumo"), base)


def _sumo_road(r: dict[str, Any], sumo: SumoSettings) -> RoadConfig:
    """The road of a SUMO scenario, from its network; explicit [road] values must agree."""
    road = RoadConfig(length_m=sumo.length_m, lanes=sumo.lanes, carriageways=len(sumo.chains))
    given = _road(r)
    for key, tol in (("length_m", 1.0), ("lanes", 0), ("carriageways", 0)):
        if key in r and abs(getattr(given, key) - getattr(road, key)) > tol:
            raise ConfigError(f"[road] {key} = {r[key]!r} disagrees with the SUMO network's "
                              f"{getattr(road, key)!r} ([sumo] carriageways)")
    return road


def scenario_from_tree(tree: dict[str, Any], path: str | None = None) -> Scenario:
    """Validate a parsed (and overridden) scenario tree."""
    _check_sections(tree)
    run = _sect(tree, "run")
    name = run.get("name", Path(path).stem if path else "scenario")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"[run] name = {name!r} is not a non-empty string")
    seed = _int(run, "run", "seed", 0, lo=0, hi=2**63 - 1)
    tr = _sect(tree, "traffic")
    backend = tr.get("backend", "builtin")
    if backend not in BACKENDS:
        raise ConfigError(f"[traffic] backend = {backend!r}: use one of {', '.join(BACKENDS)}")
    sumo = _sumo(tree, path) if backend == "sumo" else None
    if sumo is None and "sumo" in tree:
        raise ConfigError("[sumo] applies only with [traffic] backend = 'sumo'")
    road = _road(_sect(tree, "road")) if sumo is None else _sumo_road(_sect(tree, "road"), sumo)
    _road_geometry(_sect(tree, "road"), road.length_m)

    dt_s = _num(tr, "traffic", "dt_s", 0.25, lo=0.0, hi=2.0, lo_open=True)
    duration_s = _num(tr, "traffic", "duration_s", 1200.0, lo=0.0, hi=1e6, lo_open=True)
    if not _multiple(duration_s, dt_s):
        raise ConfigError(f"[traffic] duration_s = {duration_s} is not a multiple of dt_s = {dt_s}")
    inflow = _inflow(tr, road) if sumo is None else ()  # SUMO: the demand is in its route files
    initial = tr.get("initial", "empty")
    if not isinstance(initial, str) or initial not in INITIAL_STATES:
        raise ConfigError(f"[traffic] initial = {initial!r}: use {', '.join(INITIAL_STATES)}")
    if initial != "empty" and sumo is not None:
        raise ConfigError(f"[traffic] initial = {initial!r} applies to backend = 'builtin' only")
    jam_length_m = _num(tr, "traffic", "jam_length_m", 150.0, lo=0.0, hi=1e5, lo_open=True)
    jam_every_m = _num(tr, "traffic", "jam_every_m", 1000.0, lo=jam_length_m, hi=1e6, lo_open=True)
    drivers = _drivers(_sect(tree, "drivers"))
    mobil = _mobil(_sect(tree, "mobil"))
    blockage = _blockage(_sect(tree, "blockage"), road)

    alpha = _num(_sect(tree, "equipment"), "equipment", "alpha", 0.03, lo=0.0, hi=1.0)
    interval = _num(_sect(tree, "record"), "record", "interval_s", 1.0, lo=0.0, hi=3600.0, lo_open=True)
    if not _multiple(interval, dt_s):
        raise ConfigError(f"[record] interval_s = {interval} is not a multiple of [traffic] dt_s = {dt_s}")

    record_pcap = _bool(_sect(tree, "record"), "record", "pcap", False)
    record_can = _bool(_sect(tree, "record"), "record", "can", False)

    scenario = Scenario(
        name=name, seed=seed, record_interval_s=interval, raw=copy.deepcopy(tree), path=path, sumo=sumo,
        record_pcap=record_pcap, record_can=record_can,
        traffic=TrafficConfig(road=road, drivers=drivers, mobil=mobil, blockage=blockage, dt_s=dt_s,
                              duration_s=duration_s, inflow_veh_h_lane=inflow, alpha=alpha, backend=backend,
                              initial=initial, jam_every_m=jam_every_m, jam_length_m=jam_length_m),
    )
    try:
        if initial != "empty":
            check_demand(scenario.traffic)  # a demand above capacity has no free-flow equilibrium
    except ValueError as exc:
        raise ConfigError(f"[traffic] initial = {initial!r}: {exc}") from exc
    # the OBU sees one sample per step, so its communication cycle must lie on the step grid
    obu = scenario.obu_config()
    if not _multiple(obu.cycle_s, dt_s):
        raise ConfigError(f"[obu.ivc] cycle_s = {obu.cycle_s} is not a multiple of [traffic] dt_s = {dt_s}")
    if record_pcap and obu.wire != "denm":  # jf1 broadcasts are no GN frames: nothing to capture
        raise ConfigError(f"[record] pcap = true needs obu.ivc.wire = \"denm\" (it is {obu.wire!r}: "
                          "its broadcasts are no GeoNetworking frames)")
    return scenario


def _anchor_dbc(tree: dict[str, Any], folder: Path) -> dict[str, Any]:
    """A scenario's own relative ``[obu.can] dbc`` is relative to the scenario's folder (as
    config/obu.toml's is to config/): made absolute before the trees are merged."""
    obu = tree.get("obu")
    can = obu.get("can") if isinstance(obu, dict) else None
    if isinstance(can, dict) and isinstance(can.get("dbc"), str) and not Path(can["dbc"]).is_absolute():
        can["dbc"] = str(folder.resolve() / can["dbc"])
    return tree


def load_scenario(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Read a scenario TOML file, apply dotted ``section.key=value`` overrides, validate.

    A bare name such as ``paper`` is looked up in ``config/scenarios/``. Raises ConfigError (only)
    for anything wrong with the file, the overrides or a value.
    """
    p = Path(path)
    if not p.exists() and p.suffix == "" and (SCENARIO_DIR / f"{p.name}.toml").exists():
        p = SCENARIO_DIR / f"{p.name}.toml"
    tree = apply_overrides(_anchor_dbc(read_toml(p), p.parent), overrides)
    try:
        return scenario_from_tree(tree, path=str(p))
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
