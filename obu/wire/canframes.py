"""CAN codec of the vehicle bus (pure: cantools, no bus, no clock): the vehicle's messages in, the
OBU's messages out.

The vehicle sends ``VehicleSpeed``, the GNSS fix (``GnssLatHeading``, ``GnssLonSpeed``) and, last
in every step, ``GnssTime``. ``VehicleInputDecoder`` assembles one ``VehicleSample`` per accepted
GnssTime frame from the latest valid speed and the map-matched position (``obu.core.geo``; the
older road-coordinate ``RoadPosition`` frame is read too); staleness is judged on GNSS time, never
on a clock. The OBU writes
``JamWarning`` and ``ObuStatus`` (``ObuOutputEncoder``; ``ObuOutputDecoder`` is the ACC ECU's side).
DBC loading and the E2E protection (CRC, alive counter) are in ``obu/wire/can_e2e.py``; the names
tests and tools need from there are re-exported here.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, NamedTuple

from cantools.database import Database

from obu.core.config import ObuConfig
from obu.core.geo import MapMatch, MapMatcher, RoadGeometry, geometry_of
from obu.core.model import kmh_to_mps, mps_to_kmh
from obu.wire.can_e2e import (
    CAR_CHECKSUMS,
    CRC_SIGNAL,
    DEFAULT_DBC_PATH,
    GNSS_LAT_HEADING,
    GNSS_LON_SPEED,
    GNSS_TIME,
    JAM_WARNING,
    OBU_STATUS,
    OWN_MESSAGES,
    R_CAR_CHECKSUM,
    R_COUNTER_JUMP,
    R_COUNTER_REPEAT,
    R_CRC,
    R_DECODE,
    R_FRAME_KIND,
    R_LENGTH,
    R_RANGE,
    R_TIME_NOT_INCREASING,
    ROAD_POSITION,
    VEHICLE_SPEED,
    CanLayoutError,
    FrameChecker,
    FrameSender,
    crc8_sae_j1850,
    e2e_crc,
    load_dbc,
    message_of,
    require_signal,
    toyota_checksum_ok,
)

__all__ = ["CRC_SIGNAL", "DEFAULT_DBC_PATH", "R_CAR_CHECKSUM", "R_COUNTER_JUMP", "R_COUNTER_REPEAT",
           "R_CRC", "R_DECODE", "R_FRAME_KIND", "R_LENGTH", "R_RANGE", "R_TIME_NOT_INCREASING",
           "SIGMA_NOT_AVAILABLE_M", "TIME_NOT_REACHABLE_S",
           "CanLayoutError", "GnssLayout", "JamWarningFrame", "ObuOutputDecoder", "ObuOutputEncoder",
           "ObuStatusFrame",
           "VehicleFrameEncoder", "VehicleInputDecoder", "VehicleSample", "crc8_sae_j1850", "e2e_crc",
           "load_dbc", "toyota_checksum_ok"]


class VehicleSample(NamedTuple):
    """One own-vehicle sample, assembled at a GnssTime frame (a tuple: made every step of every
    OBU, and in-process sent over a pipe).

    ``v_mps``/``x_m`` are the latest valid values (NaN if none ever arrived); ``x_m`` and
    ``carriageway`` come from the map-matched GNSS fix (or a RoadPosition frame). The stale flags
    say they are older than ``stale_timeout_s`` in GNSS time.
    """

    t_s: float
    v_mps: float
    x_m: float
    carriageway: int
    speed_stale: bool
    position_stale: bool

    @property
    def stale(self) -> bool:
        return self.speed_stale or self.position_stale


# GnssLatHeading FixType values with a position (u-blox NAV-PVT fixType: 0 no fix, 5 time only)
FIX_NONE = 0
FIX_3D = 3
USABLE_FIX_TYPES = frozenset((1, 2, 3, 4))


class VehicleFrameEncoder:
    """simbridge side: the frames of one vehicle for one traffic step, GnssTime last.

    The position goes out as a GNSS fix on ``geometry`` (the road's WGS84 polyline: the OBU's
    ``[map]``), or, with ``road_position``, as the older road-coordinate RoadPosition frame.
    """

    def __init__(self, db: Database | None = None, geometry: RoadGeometry | None = None, *,
                 road_position: bool = False) -> None:
        self._road_position = road_position
        self._geometry = geometry if geometry is not None else geometry_of(ObuConfig())
        position = [ROAD_POSITION] if road_position else [GNSS_LAT_HEADING, GNSS_LON_SPEED]
        self._sender = FrameSender(db if db is not None else load_dbc(),
                                    [VEHICLE_SPEED, *position, GNSS_TIME])

    def encode_step(self, t_s: float, v_mps: float, x_m: float, carriageway: int, *,
                    fix_valid: bool = True) -> list[tuple[int, bytes]]:
        """Return [(arbitration_id, data)] for VehicleSpeed, GnssLatHeading, GnssLonSpeed, GnssTime
        (VehicleSpeed, RoadPosition, GnssTime with ``road_position``).

        Raises ValueError for a value the DBC cannot carry (negative time, speed beyond range...).
        """
        if not (math.isfinite(t_s) and math.isfinite(v_mps) and math.isfinite(x_m)):
            raise ValueError(f"non-finite vehicle state t_s={t_s} v_mps={v_mps} x_m={x_m}")
        if carriageway not in (0, 1):
            raise ValueError(f"carriageway {carriageway!r} is not 0 or 1")
        v_kmh = mps_to_kmh(max(v_mps, 0.0) if v_mps > -1e-9 else v_mps)  # -0.0 and float dust -> 0
        enc = self._sender.encode
        frames = [enc(VEHICLE_SPEED, {VEHICLE_SPEED: v_kmh})]
        if self._road_position:
            frames.append(enc(ROAD_POSITION, {"PositionX": x_m, "Carriageway": int(carriageway),
                                              "FixValid": int(bool(fix_valid))}))
        else:
            lat, lon, heading = self._geometry.fix_deg(x_m, carriageway)
            heading = round(heading * 100.0) % 36000 / 100.0  # 359.996 is 0.00, not 360.00
            frames.append(enc(GNSS_LAT_HEADING, {"FixType": FIX_3D if fix_valid else FIX_NONE,
                                                 "HeadingValid": 1, "Latitude": lat, "Heading": heading}))
            frames.append(enc(GNSS_LON_SPEED, {"Longitude": lon, "SpeedOverGround": max(v_kmh, 0.0)}))
        frames.append(enc(GNSS_TIME, {GNSS_TIME: round(t_s * 1000.0)}))
        return frames


@dataclass(frozen=True, slots=True)
class GnssLayout:
    """Where the fix is on the bus: (message, signal, scale to degrees) of latitude, longitude and
    heading, by default this DBC's GnssLatHeading/GnssLonSpeed; a car's own layout is mapped by
    config (``[can] latitude_message`` ...). An empty heading message: the fix has no heading."""

    latitude: tuple[str, str, float] = (GNSS_LAT_HEADING, "Latitude", 1.0)
    longitude: tuple[str, str, float] = (GNSS_LON_SPEED, "Longitude", 1.0)
    heading: tuple[str, str, float] = (GNSS_LAT_HEADING, "Heading", 1.0)

    def roles(self) -> dict[str, list[tuple[int, str, float]]]:
        """message -> [(role 0 lat / 1 lon / 2 heading, signal, scale)]"""
        out: dict[str, list[tuple[int, str, float]]] = {}
        for role, (msg, sig, scale) in enumerate((self.latitude, self.longitude, self.heading)):
            if msg:
                out.setdefault(msg, []).append((role, sig, scale))
        return out


class VehicleInputDecoder:
    """OBU side: feed every received frame; returns a VehicleSample when a GnssTime completes one.

    The GNSS fix of a step (latitude and longitude both received in it, a usable fix type) is
    map-matched onto the road by ``matcher`` (``obu.core.geo.MapMatcher``; default: the default
    config's road) to the road coordinate and carriageway; a fix the matcher refuses is counted by
    its reason (``off_road``, ``wrong_heading``, ``invalid_fix``) in ``rejected`` and leaves the
    position as it was (stale after ``stale_timeout_s``). A RoadPosition frame gives the road
    coordinate directly (a GNSS fix of the same step wins). Never raises on bad frames: each
    failure is counted by reason in ``rejected`` and dropped. Frames of other ids are counted in
    ``ignored``.
    """

    def __init__(self, db: Database | None = None, *, stale_timeout_s: float = 1.0,
                 speed_message: str = VEHICLE_SPEED, speed_signal: str = VEHICLE_SPEED,
                 speed_scale_to_kmh: float = 1.0, max_delta_counter: int = 1,
                 speed_checksum: str | None = None, matcher: MapMatcher | None = None,
                 gnss: GnssLayout | None = None) -> None:
        """``speed_checksum``: the car's own checksum scheme of a mapped speed message (``toyota``)."""
        db = db if db is not None else load_dbc()
        if speed_checksum is not None and speed_checksum not in CAR_CHECKSUMS:
            raise CanLayoutError(f"speed checksum {speed_checksum!r}: use one of {', '.join(CAR_CHECKSUMS)}")
        gnss = gnss if gnss is not None else GnssLayout()
        self._roles = gnss.roles()
        needed = [(speed_message, speed_signal), (ROAD_POSITION, "PositionX"), (ROAD_POSITION, "Carriageway"),
                  (ROAD_POSITION, "FixValid"), (GNSS_TIME, GNSS_TIME), (GNSS_LAT_HEADING, "FixType"),
                  (GNSS_LAT_HEADING, "HeadingValid")]
        needed += [(m, sig) for m, roles in self._roles.items() for _, sig, _ in roles]
        for name, sig in needed:
            require_signal(message_of(db, name), sig)
        names = list(dict.fromkeys([speed_message, ROAD_POSITION, GNSS_LAT_HEADING, *self._roles, GNSS_TIME]))
        # a foreign message: range-check only the mapped signals (car DBCs are loose elsewhere)
        ranges: dict[str, set[str] | None] = {}
        for name in names:
            if name not in OWN_MESSAGES:
                mapped = {sig for _, sig, _ in self._roles.get(name, [])}
                ranges[name] = mapped | ({speed_signal} if name == speed_message else set())
        checksums = {speed_message: CAR_CHECKSUMS[speed_checksum]} if speed_checksum else None
        self._checker = FrameChecker(db, names, max_delta_counter=max_delta_counter, range_signals=ranges,
                                      checksums=checksums)
        self.matcher = matcher if matcher is not None else MapMatcher(geometry_of(ObuConfig()))
        self._heading_own = gnss.heading[0] == GNSS_LAT_HEADING
        self._speed_message = speed_message
        self._speed_signal = speed_signal
        self._speed_scale = speed_scale_to_kmh
        self._timeout_ms = round(stale_timeout_s * 1000.0)
        # speed and fix in this DBC's own frames, a counter step of one passes (``feed_own_step``)
        self.own_layout = (speed_message == speed_signal == VEHICLE_SPEED and not checksums
                           and self._roles == GnssLayout().roles() and max_delta_counter >= 1)
        self._v_mps = math.nan
        self._x_m = math.nan
        self._carriageway = 0
        self._speed_pending = False
        self._road_pending: tuple[float, int] | None = None  # a RoadPosition of this step
        self._fix: list[float | None] = [None, None, None]  # lat, lon, heading of this step
        self._fix_usable = True  # GnssLatHeading's fix type (a car's layout without one: usable)
        self._heading_valid = True
        self._speed_t_ms: int | None = None
        self._position_t_ms: int | None = None
        self.last_t_ms: int | None = None
        self.samples = 0
        self.fixes_refused = 0

    @classmethod
    def from_config(cls, config: ObuConfig, db: Database | None = None, *,
                    speed_checksum: str | None = None) -> VehicleInputDecoder:
        """The decoder of an OBU config: its DBC mapping, and a matcher on its ``[map]`` road."""
        return cls(db if db is not None else load_dbc(config.dbc_path),
                   stale_timeout_s=config.stale_timeout_s, speed_message=config.speed_message,
                   speed_signal=config.speed_signal, speed_scale_to_kmh=config.speed_scale_to_kmh,
                   speed_checksum=speed_checksum,
                   matcher=MapMatcher(geometry_of(config), max_distance_m=config.map_max_offset_m),
                   gnss=GnssLayout(config.latitude_source, config.longitude_source, config.heading_source))

    @property
    def rejected(self) -> Counter[str]:
        return self._checker.rejected

    @property
    def rejected_total(self) -> int:
        """Rejected frames and refused fixes (what ObuStatus reports)."""
        return sum(self._checker.rejected.values())

    @property
    def accepted(self) -> int:
        return self._checker.accepted

    @property
    def ignored(self) -> int:
        return self._checker.ignored

    def feed(self, arbitration_id: int, data: bytes | bytearray, is_extended: bool = False, *,
             is_remote: bool = False, is_error: bool = False) -> VehicleSample | None:
        checked = self._checker.check(arbitration_id, data, is_extended, is_remote, is_error)
        return None if checked is None else self._take(*checked)

    def feed_frame(self, msg: Any) -> VehicleSample | None:
        """``feed`` of a received frame object (a ``can.Message``, or anything with its
        ``arbitration_id``, ``data``, ``is_extended_id``, ``is_remote_frame``, ``is_error_frame``)."""
        checked = self._checker.check(msg.arbitration_id, msg.data, msg.is_extended_id, msg.is_remote_frame,
                                      msg.is_error_frame)
        return None if checked is None else self._take(*checked)

    def feed_values(self, arbitration_id: int, values: dict[str, Any]) -> VehicleSample | None:
        """``feed`` of a frame made in this process, given as its values (what decoding its bytes
        gives; ``simbridge.vehframes.StepFramePlan.values``): the same checks but CRC and decoding."""
        checked = self._checker.accept(arbitration_id, values)
        return None if checked is None else self._take(*checked)

    def feed_own_step(self, frame_ids: tuple[int, ...], counters: list[int], speed_kmh: float, lat_deg: float,
                      heading_deg: float, lon_deg: float, t_ms: int) -> VehicleSample | None:
        """``feed`` of a step's VehicleSpeed, GnssLatHeading (3D fix, valid heading), GnssLonSpeed
        and GnssTime frames known to pass every check (their ids and alive counters), given as
        their decoded signals; only with ``own_layout``."""
        self._checker.passed(frame_ids, counters)
        self._v_mps = kmh_to_mps(float(speed_kmh) * self._speed_scale)
        self._speed_pending = True
        self._fix = [float(lat_deg), float(lon_deg), float(heading_deg)]
        self._fix_usable = self._heading_valid = True
        return self._complete(int(t_ms))

    def _take(self, name: str, values: dict[str, Any]) -> VehicleSample | None:
        if name == GNSS_TIME:
            return self._complete(int(values[GNSS_TIME]))
        if name == self._speed_message:
            self._v_mps = kmh_to_mps(float(values[self._speed_signal]) * self._speed_scale)
            self._speed_pending = True
        roles = self._roles.get(name)
        if roles is not None:
            for role, sig, scale in roles:
                self._fix[role] = float(values[sig]) * scale
        if name == GNSS_LAT_HEADING:
            self._fix_usable = int(values["FixType"]) in USABLE_FIX_TYPES
            if self._heading_own:
                self._heading_valid = bool(values["HeadingValid"])
        elif name == ROAD_POSITION and int(values["FixValid"]):
            self._road_pending = (float(values["PositionX"]), int(values["Carriageway"]))
        return None

    def _position_of_step(self) -> bool:
        """The step's position: its GNSS fix map-matched, else its RoadPosition; True if one."""
        lat, lon, heading = self._fix
        self._fix = [None, None, None]
        road, self._road_pending = self._road_pending, None
        if lat is not None and lon is not None and self._fix_usable:
            m = self.matcher.match(lat, lon, heading if self._heading_valid else None)
            if isinstance(m, MapMatch):
                self._x_m, self._carriageway = m.s_m, m.carriageway
                return True
            self._checker.rejected[str(m.reason)] += 1
            self.fixes_refused += 1
        if road is not None:
            self._x_m, self._carriageway = road
            return True
        return False

    def _complete(self, t_ms: int) -> VehicleSample | None:
        """GnssTime: the clock; one sample per accepted frame."""
        if self.last_t_ms is not None and t_ms <= self.last_t_ms:
            self._checker.rejected[R_TIME_NOT_INCREASING] += 1
            self._checker.accepted -= 1
            return None  # what arrived stays pending for the next GnssTime, as the speed does
        self.last_t_ms = t_ms
        # frames of this step arrived before their GnssTime, so they carry this step's time
        if self._speed_pending:
            self._speed_t_ms, self._speed_pending = t_ms, False
        if self._position_of_step():
            self._position_t_ms = t_ms
        self.samples += 1
        return VehicleSample(
            t_s=t_ms / 1000.0, v_mps=self._v_mps, x_m=self._x_m, carriageway=self._carriageway,
            speed_stale=self._speed_t_ms is None or t_ms - self._speed_t_ms > self._timeout_ms,
            position_stale=self._position_t_ms is None or t_ms - self._position_t_ms > self._timeout_ms,
        )


# --- frames from the OBU -----------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class JamWarningFrame:
    """Decoded JamWarning (values as quantised on CAN; config/vehicle.dbc documents each signal)."""

    front: int  # FrontType value
    state: int  # WarningState value: 0 none, 1 active, 2 cleared
    front_id: int  # 0 with state none
    distance_m: float
    time_to_front_s: float  # TIME_NOT_REACHABLE_S: not reachable
    front_speed_kmh: float
    position_sd_m: float | None  # None: not available


TIME_NOT_REACHABLE_S = 1023.5  # TimeToFront's maximum (raw 2047)
SIGMA_NOT_AVAILABLE_M = 510.0  # PositionSigma raw 255
_SIGMA_MAX_M = 508.0  # the largest sigma that is a value


@dataclass(frozen=True, slots=True)
class ObuStatusFrame:
    speed_stale: bool
    position_stale: bool
    time_stale: bool
    input_errors: bool
    stored_messages: int
    rejected_frames: int

    @property
    def stale(self) -> bool:
        return self.speed_stale or self.position_stale or self.time_stale


def _clip(value: float, lo: float, hi: float) -> float:
    """Clip to the signal's DBC range [lo, hi]; NaN and +inf go to the maximum (the 'not
    reachable' value)."""
    if math.isnan(value):
        return hi
    return min(max(value, lo), hi)


_WARNING_SIGNALS = ("FrontType", "State", "FrontId", "DistanceToFront", "TimeToFront", "FrontSpeed",
                    "PositionSigma")
_STATUS_SIGNALS = ("SpeedStale", "PositionStale", "TimeStale", "InputErrors", "StoredMessages",
                   "RejectedFrames")


class ObuOutputEncoder:
    """OBU side: JamWarning and ObuStatus frames with their own counters (pure, stateful)."""

    def __init__(self, db: Database | None = None) -> None:
        db = db if db is not None else load_dbc()
        self._sender = FrameSender(db, [JAM_WARNING, OBU_STATUS])
        self._warning = message_of(db, JAM_WARNING)
        self._status = message_of(db, OBU_STATUS)
        self.ids = frozenset((self._warning.frame_id, self._status.frame_id))
        # the DBC range of each signal the frames saturate to (looked up once, not per frame)
        self._range = {(m.name, sig.name): (float(sig.minimum), float(sig.maximum))
                       for m in (self._warning, self._status) for sig in m.signals
                       if sig.minimum is not None and sig.maximum is not None}

    def jam_warning(self, front: int, state: int, front_id: int, distance_m: float = 0.0,
                    time_to_front_s: float = math.inf, front_speed_kmh: float = 0.0,
                    position_sd_m: float | None = None) -> tuple[int, bytes]:
        """One JamWarning; values beyond the DBC range saturate, ``time_to_front_s`` inf or NaN
        is 'not reachable', ``position_sd_m`` None or NaN 'not available'. ValueError for a
        state or front id the frame cannot carry."""
        r = self._range
        if position_sd_m is None or math.isnan(position_sd_m):
            sigma = SIGMA_NOT_AVAILABLE_M
        else:
            sigma = min(max(position_sd_m, 0.0), _SIGMA_MAX_M)
        values = (int(front) & 0x3, int(state), int(front_id),
                  round(_clip(distance_m, *r[JAM_WARNING, "DistanceToFront"])),
                  _clip(time_to_front_s, *r[JAM_WARNING, "TimeToFront"]),
                  _clip(front_speed_kmh, *r[JAM_WARNING, "FrontSpeed"]), sigma)
        return self._sender.encode_memo(JAM_WARNING, values, _WARNING_SIGNALS)

    def obu_status(self, *, speed_stale: bool, position_stale: bool, time_stale: bool,
                   input_errors: bool, stored_messages: int, rejected_frames: int) -> tuple[int, bytes]:
        r = self._range
        values = (int(speed_stale), int(position_stale), int(time_stale), int(input_errors),
                  int(_clip(stored_messages, *r[OBU_STATUS, "StoredMessages"])),
                  int(_clip(rejected_frames, *r[OBU_STATUS, "RejectedFrames"])))
        return self._sender.encode_memo(OBU_STATUS, values, _STATUS_SIGNALS)


class ObuOutputDecoder:
    """simbridge/test side: checks and decodes the OBU's frames; never raises on bad frames: each is
    counted by reason in ``rejected`` and dropped."""

    def __init__(self, db: Database | None = None, *, max_delta_counter: int = 1) -> None:
        db = db if db is not None else load_dbc()
        self._checker = FrameChecker(db, [JAM_WARNING, OBU_STATUS], max_delta_counter=max_delta_counter)
        self.ids = frozenset((message_of(db, JAM_WARNING).frame_id, message_of(db, OBU_STATUS).frame_id))

    @property
    def rejected(self) -> Counter[str]:
        return self._checker.rejected

    def feed(self, arbitration_id: int, data: bytes | bytearray, is_extended: bool = False
             ) -> JamWarningFrame | ObuStatusFrame | None:
        checked = self._checker.check(arbitration_id, data, is_extended)
        if checked is None:
            return None
        name, v = checked
        if name == JAM_WARNING:
            sigma = float(v["PositionSigma"])
            return JamWarningFrame(front=int(v["FrontType"]), state=int(v["State"]),
                                   front_id=int(v["FrontId"]), distance_m=float(v["DistanceToFront"]),
                                   time_to_front_s=float(v["TimeToFront"]),
                                   front_speed_kmh=float(v["FrontSpeed"]),
                                   position_sd_m=None if sigma >= SIGMA_NOT_AVAILABLE_M else sigma)
        return ObuStatusFrame(speed_stale=bool(v["SpeedStale"]), position_stale=bool(v["PositionStale"]),
                              time_stale=bool(v["TimeStale"]), input_errors=bool(v["InputErrors"]),
                              stored_messages=int(v["StoredMessages"]),
                              rejected_frames=int(v["RejectedFrames"]))
