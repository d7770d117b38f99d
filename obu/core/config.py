"""OBU configuration: the schema, dotted command-line overrides and validation (pure).

Everything here works on dicts; reading the TOML files is ``obu/io/configfile.py``.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from obu.core.channel import ChannelConfig

# the repository's config/vehicle.dbc (a path computed from this file's, nothing is read here)
DEFAULT_DBC_PATH = str(Path(__file__).parents[2] / "config" / "vehicle.dbc")


class ConfigError(ValueError):
    """A configuration file or override is broken; the message says where and why."""


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``section.key=value``; the value is read as a TOML value, else kept as a string."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} is not of the form section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override {text!r} has an empty key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def apply_overrides(tree: dict[str, Any], overrides: list[str] | None) -> dict[str, Any]:
    """Return a deep copy of ``tree`` with each ``a.b.c=value`` override set."""
    out = copy.deepcopy(tree)
    for text in overrides or []:
        key, value = parse_override(text)
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {text!r}: {part!r} is a value, not a section")
            node = child
        node[parts[-1]] = value
    return out


def is_finite_number(value: Any) -> bool:
    """A finite int or float (not a bool); False, not OverflowError, for an int beyond any float
    (TOML integers are unbounded)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def number_in(sect: dict[str, Any], section: str, key: str, default: float | None, *, lo: float,
              hi: float, lo_open: bool = False) -> float:
    """``sect[key]`` as a finite float in [lo, hi] (or (lo, hi]); ``default`` if absent (None: required).

    Every config reader of the project validates numbers with this one rule and message.
    """
    if key not in sect:
        if default is None:
            raise ConfigError(f"[{section}] {key} is missing")
        return default
    value = sect[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"[{section}] {key} = {value!r} is not a number")
    v = float(value) if is_finite_number(value) else math.inf
    if not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo):
        bound = "(" if lo_open else "["
        raise ConfigError(f"[{section}] {key} = {value!r} is outside {bound}{lo}, {hi}]")
    return v


def _number(tree: dict[str, Any], section: str, key: str, *, lo: float, hi: float,
            lo_open: bool = False) -> float:
    sect = tree.get(section)
    if not isinstance(sect, dict):
        raise ConfigError(f"[{section}] {key} is missing")
    return number_in(sect, section, key, None, lo=lo, hi=hi, lo_open=lo_open)


def _string(tree: dict[str, Any], section: str, key: str) -> str:
    sect = tree.get(section)
    if not isinstance(sect, dict) or key not in sect:
        raise ConfigError(f"[{section}] {key} is missing")
    value = sect[key]
    if not isinstance(value, str) or not value:
        raise ConfigError(f"[{section}] {key} = {value!r} is not a non-empty string")
    return value


WIRE_FORMATS = ("jf1", "denm")
SECURITY_MODES = ("on", "off")
PREDICTOR_METHODS = ("paper", "tracking")


def _lat_lon(value: Any, key: str) -> tuple[float, float]:
    """A WGS84 point [lat, lon] in degrees."""
    ok = isinstance(value, list | tuple) and len(value) == 2 and all(is_finite_number(v) for v in value)
    if not ok or not (-90.0 <= value[0] <= 90.0 and -180.0 <= value[1] <= 180.0):
        raise ConfigError(f"[map] {key} = {value!r} is not a point [lat_deg, lon_deg]")
    return float(value[0]), float(value[1])


def _polyline(value: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list) or len(value) < 2:
        raise ConfigError(f"[map] polyline_deg = {value!r} needs at least two points [lat_deg, lon_deg]")
    return tuple(_lat_lon(v, f"polyline_deg[{i}]") for i, v in enumerate(value))


def _utc(text: str) -> str:
    """An ISO 8601 UTC instant such as 2026-12-16T08:00:00Z, to whole milliseconds, from the ITS
    epoch (2004) on: checked here field by field (no clock or calendar module in the pure core),
    so that the time base (``obu.wire.timebase``) can always parse what passes."""
    m = re.fullmatch(r"([0-9]{4})-([0-9]{2})-([0-9]{2})T([0-9]{2}):([0-9]{2}):([0-9]{2})(\.[0-9]{1,3})?Z",
                     text)
    if m is not None:
        year, month, day, hour, minute, second = (int(g) for g in m.groups()[:6])
        leap = year % 4 == 0 and (year % 100 != 0 or year % 400 == 0)
        days = (31, 29 if leap else 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31)
        if 2004 <= year <= 2100 and 1 <= month <= 12 and 1 <= day <= days[month - 1] and hour < 24 \
                and minute < 60 and second < 60:
            return text
    raise ConfigError(f"[time] start_utc = {text!r} is not a UTC time like 2026-12-16T08:00:00Z "
                      "(whole milliseconds, years 2004 to 2100)")


# [ivc] channel faults beyond loss_probability (obu/core/channel.py); optional, default a perfect channel
CHANNEL_KEYS = ("burst_p_good_to_bad", "burst_p_bad_to_good", "burst_loss_good", "burst_loss_bad",
                "duplicate_probability", "delay_probability", "max_delay_cycles")


def _channel(tree: dict[str, Any]) -> dict[str, Any]:
    """The channel fields of ``[ivc]`` (absent keys: ObuConfig's defaults), checked together."""
    ivc = tree.get("ivc", {})
    out: dict[str, Any] = {}
    for key in CHANNEL_KEYS:
        if key in ivc:
            hi = 1000.0 if key == "max_delay_cycles" else 1.0
            out[key] = number_in(ivc, "ivc", key, None, lo=0.0, hi=hi)
    if "max_delay_cycles" in out:
        if out["max_delay_cycles"] != int(out["max_delay_cycles"]):
            raise ConfigError(f"[ivc] max_delay_cycles = {ivc['max_delay_cycles']!r} is not a whole number")
        out["max_delay_cycles"] = int(out["max_delay_cycles"])
    try:
        ChannelConfig(**out)
    except ValueError as exc:
        raise ConfigError(f"[ivc] {exc}") from None
    return out


DEFAULT_CHANNEL_SHARE_BPS = 1_500_000.0  # half of what 802.11p delivers in practice (docs/v2x.md)
_GNSS_ROLES = ("latitude", "longitude", "heading")  # the fix's signals, mapped as the speed is

_KNOWN = {
    "detector": {"tau_s", "dv_up_kmh", "dv_down_kmh", "dummy_at_x_m"},
    "ivc": {"cycle_s", "range_m", "max_age_s", "capacity", "loss_probability", "wire", "relay", "security",
            "freshness_s", "channel_share_bps", *CHANNEL_KEYS},
    "map": {"origin_deg", "azimuth_deg", "length_m", "polyline_deg", "carriageway_offset_m", "max_offset_m"},
    "time": {"start_utc"},
    "predictor": {"window_s", "method"},
    "can": {"interface", "dbc", "stale_timeout_s", "status_period_s", "speed_message",
            "speed_signal", "speed_scale_to_kmh", *(f"{role}_{what}" for role in _GNSS_ROLES
                                                    for what in ("message", "signal", "scale_to_deg"))},
}


def _gnss_source(tree: dict[str, Any], role: str) -> tuple[str, str, float]:
    """``[can] <role>_message/_signal/_scale_to_deg``; the heading may be switched off with an
    empty message (a car's GNSS layout without a heading of motion)."""
    can = tree.get("can", {})
    if role == "heading" and can.get("heading_message") == "":
        return "", "", 1.0
    scale = _number(tree, "can", f"{role}_scale_to_deg", lo=-1e6, hi=1e6)
    if scale == 0.0:
        raise ConfigError(f"[can] {role}_scale_to_deg must not be 0")
    return _string(tree, "can", f"{role}_message"), _string(tree, "can", f"{role}_signal"), scale


@dataclass(frozen=True, slots=True)
class ObuConfig:
    # detector
    tau_s: float = 10.0
    dv_up_kmh: float = 15.0
    dv_down_kmh: float = 10.0
    # propagation experiment: emit one DUMMY message on crossing this road position (None: off)
    dummy_at_x_m: float | None = None
    # ivc
    cycle_s: float = 2.0
    range_m: float = 250.0
    max_age_s: float = 600.0
    capacity: int = 256
    loss_probability: float = 0.0
    wire: str = "denm"  # denm: ETSI DENMs in GeoNetworking frames; jf1: the compact format
    # True: a message is taken from any opposite-carriageway sender (relays); False: the strict
    # reading of the paper (a vehicle opposite to the message's front takes it only from its origin)
    relay: bool = True
    # IEEE 1609.2 signing and verification (docs/v2x.md, "Security"); the jf1 format has no
    # security layer, so with wire = "jf1" the OBU runs unsigned whatever this says (``secured``)
    security: str = "on"
    # a sender frame older than this is stale (None, "auto": min(1 s, cycle_s / 2); ``freshness_window_s``)
    freshness_s: float | None = None
    # channel faults (obu/core/channel.py): Gilbert-Elliott burst loss (p_gb 0: off), duplication, delay
    burst_p_good_to_bad: float = 0.0
    burst_p_bad_to_good: float = 1.0
    burst_loss_good: float = 0.0
    burst_loss_bad: float = 1.0
    duplicate_probability: float = 0.0
    delay_probability: float = 0.0
    max_delay_cycles: int = 0
    # the bit rate the broadcasts within one range may offer together; a broadcast's message
    # bytes are cut to its share (obu/core/budget.py; docs/v2x.md "Channel load"); 0: no budget
    channel_share_bps: float = DEFAULT_CHANNEL_SHARE_BPS
    # map: the road on the earth (WGS84); the road coordinate x is the distance along the polyline
    map_origin_deg: tuple[float, float] = (48.137, 11.575)
    map_azimuth_deg: float = 90.0
    map_length_m: float = 50_000.0
    map_polyline_deg: tuple[tuple[float, float], ...] | None = None  # None: straight from the origin
    carriageway_offset_m: float = 3.5
    map_max_offset_m: float = 25.0
    # time: GnssTime counts milliseconds from this UTC instant (docs/v2x.md, the time base)
    start_utc: str = "2026-12-16T08:00:00Z"
    # predictor
    window_s: float = 120.0
    method: str = "paper"  # paper: one regression line per type (section 4.2); tracking: obu/core/tracking.py
    # can
    can_interface: str = "udp_multicast"
    dbc_path: str = DEFAULT_DBC_PATH
    stale_timeout_s: float = 1.0
    status_period_s: float = 1.0
    speed_message: str = "VehicleSpeed"
    speed_signal: str = "VehicleSpeed"
    speed_scale_to_kmh: float = 1.0
    # the GNSS fix: (message, signal, scale to degrees) each; an empty heading message: no heading
    latitude_source: tuple[str, str, float] = ("GnssLatHeading", "Latitude", 1.0)
    longitude_source: tuple[str, str, float] = ("GnssLonSpeed", "Longitude", 1.0)
    heading_source: tuple[str, str, float] = ("GnssLatHeading", "Heading", 1.0)

    @property
    def secured(self) -> bool:
        """Whether this OBU signs and verifies: security on and a format with a security layer."""
        return self.security == "on" and self.wire == "denm"

    @property
    def freshness_window_s(self) -> float:
        """The freshness window of received sender frames: ``freshness_s``, by default
        min(1 s, cycle_s / 2), strictly shorter than a cycle, so that a broadcast replayed one
        cycle later (to a receiver that did not hear the original) is stale; the other half of the
        cycle is room for latency and clock offset (docs/v2x.md, "Freshness")."""
        return self.freshness_s if self.freshness_s is not None else min(1.0, self.cycle_s / 2.0)

    @staticmethod
    def from_tree(tree: dict[str, Any], base_dir: str | Path | None = None) -> ObuConfig:
        """Validate a parsed TOML tree; unknown sections or keys are errors (typos must not pass).
        Raises ConfigError and nothing else, whatever the tree holds."""
        for section, value in tree.items():
            if section not in _KNOWN:
                raise ConfigError(f"unknown section [{section}]")
            if not isinstance(value, dict):
                raise ConfigError(f"[{section}] must be a table")
            for key in value:
                if key not in _KNOWN[section]:
                    raise ConfigError(f"[{section}] unknown key {key!r}")
        capacity = _number(tree, "ivc", "capacity", lo=1, hi=1_000_000)
        if capacity != int(capacity):
            raise ConfigError(f"[ivc] capacity = {capacity!r} is not a whole number")
        interface = _string(tree, "can", "interface")
        if interface not in ("virtual", "udp_multicast", "socketcan"):
            raise ConfigError(f"[can] interface = {interface!r}: use virtual, udp_multicast or socketcan")
        dbc = Path(_string(tree, "can", "dbc"))
        if not dbc.is_absolute() and base_dir is not None:
            dbc = Path(base_dir) / dbc
        dummy = tree.get("detector", {}).get("dummy_at_x_m")
        dummy_at_x_m = (None if dummy is None else
                        _number(tree, "detector", "dummy_at_x_m", lo=-1e7, hi=1e7))
        wire = _string(tree, "ivc", "wire")
        if wire not in WIRE_FORMATS:
            raise ConfigError(f"[ivc] wire = {wire!r}: use {' or '.join(WIRE_FORMATS)}")
        method = tree.get("predictor", {}).get("method", "paper")
        if method not in PREDICTOR_METHODS:
            raise ConfigError(f"[predictor] method = {method!r}: use {' or '.join(PREDICTOR_METHODS)}")
        relay = tree.get("ivc", {}).get("relay", True)
        if not isinstance(relay, bool):
            raise ConfigError(f"[ivc] relay = {relay!r} is not true or false")
        security = tree.get("ivc", {}).get("security", "on")
        if security not in SECURITY_MODES:
            raise ConfigError(f"[ivc] security = {security!r}: use on or off")
        fresh = tree.get("ivc", {}).get("freshness_s", "auto")
        m = tree.get("map", {})
        polyline = m.get("polyline_deg")
        return ObuConfig(
            wire=wire,
            relay=relay,
            security=security,
            freshness_s=None if fresh == "auto" else number_in(tree["ivc"], "ivc", "freshness_s", None,
                                                               lo=0.0, hi=600.0, lo_open=True),
            method=method,
            map_origin_deg=_lat_lon(m.get("origin_deg"), "origin_deg"),
            map_azimuth_deg=_number(tree, "map", "azimuth_deg", lo=-360.0, hi=360.0),
            map_length_m=_number(tree, "map", "length_m", lo=1.0, hi=2e7),
            map_polyline_deg=None if polyline is None else _polyline(polyline),
            carriageway_offset_m=_number(tree, "map", "carriageway_offset_m", lo=0.0, hi=99.0),
            map_max_offset_m=_number(tree, "map", "max_offset_m", lo=0.0, hi=10_000.0, lo_open=True),
            start_utc=_utc(_string(tree, "time", "start_utc")),
            dummy_at_x_m=dummy_at_x_m,
            tau_s=_number(tree, "detector", "tau_s", lo=0.0, hi=3600.0, lo_open=True),
            dv_up_kmh=_number(tree, "detector", "dv_up_kmh", lo=0.0, hi=300.0, lo_open=True),
            dv_down_kmh=_number(tree, "detector", "dv_down_kmh", lo=0.0, hi=300.0, lo_open=True),
            cycle_s=_number(tree, "ivc", "cycle_s", lo=0.0, hi=3600.0, lo_open=True),
            range_m=_number(tree, "ivc", "range_m", lo=0.0, hi=100_000.0),
            max_age_s=_number(tree, "ivc", "max_age_s", lo=0.0, hi=86_400.0, lo_open=True),
            capacity=int(capacity),
            loss_probability=_number(tree, "ivc", "loss_probability", lo=0.0, hi=1.0),
            **_channel(tree),
            channel_share_bps=number_in(tree.get("ivc", {}), "ivc", "channel_share_bps",
                                        DEFAULT_CHANNEL_SHARE_BPS, lo=0.0, hi=1e10),
            window_s=_number(tree, "predictor", "window_s", lo=0.0, hi=86_400.0, lo_open=True),
            can_interface=interface,
            dbc_path=str(dbc),
            stale_timeout_s=_number(tree, "can", "stale_timeout_s", lo=0.0, hi=3600.0, lo_open=True),
            status_period_s=_number(tree, "can", "status_period_s", lo=0.0, hi=3600.0, lo_open=True),
            speed_message=_string(tree, "can", "speed_message"),
            speed_signal=_string(tree, "can", "speed_signal"),
            speed_scale_to_kmh=_number(tree, "can", "speed_scale_to_kmh", lo=0.0, hi=1e6,
                                       lo_open=True),
            latitude_source=_gnss_source(tree, "latitude"),
            longitude_source=_gnss_source(tree, "longitude"),
            heading_source=_gnss_source(tree, "heading"),
        )
