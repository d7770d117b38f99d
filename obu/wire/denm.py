"""Jam-front messages as ETSI DENMs (pure).

EN 302 637-3 V1.3.1 with the ITS-Container of TS 102 894-2 V1.3.1 (ASN.1 modules DENM-PDU-
Descriptions version 2 and ITS-Container version 2), UPER-encoded by pycrate's compiled module
for exactly that version, ``pycrate_asn1dir.ITS_DENM_3`` (pycrate's ``ITS_r1318`` holds the
older version 1 modules). No ASN.1 is written by hand here: this module only maps a
:class:`JamFrontDenm` to the value tree of the standard's types and back.

The mapping (front type -> cause code, times, positions, trace) is documented in docs/v2x.md.
``decode_denm`` raises :class:`DenmError` and nothing else on any input; a well-formed DENM that
is not one of ours (another cause, no heading, ...) raises its subclass :class:`UnsupportedDenmError`
so that a receiver can count the two apart.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from typing import Any

from pycrate_asn1dir import ITS_DENM_3
from pycrate_core.charpy import Charpy

from obu.core.model import FrontType

PROTOCOL_VERSION = 2  # ItsPduHeader.protocolVersion of EN 302 637-3 V1.3.1 (Wireshark: "denm")
MESSAGE_ID_DENM = 1
# itsGnMaxSduSize (EN 302 636-4-1) is 1398 bytes; the BTP-B header takes 4 of them
MAX_DENM_BYTES = 1398 - 4
CAUSE_BY_FRONT: dict[FrontType, tuple[int, int]] = {
    FrontType.UPSTREAM: (27, 0),  # dangerousEndOfQueue, unavailable
    FrontType.DOWNSTREAM: (1, 7),  # trafficCondition, trafficJamDecreasing
    FrontType.DUMMY: (1, 0),  # trafficCondition, unavailable (the propagation experiment)
}
FRONT_BY_CAUSE: dict[tuple[int, int], FrontType] = {c: f for f, c in CAUSE_BY_FRONT.items()}
DEFAULT_VALIDITY_S = 600  # defaultValidity of the DENM module; the paper's 10 min
RELEVANCE_DISTANCES = ("lessThan50m", "lessThan100m", "lessThan200m", "lessThan500m",
                       "lessThan1000m", "lessThan5km", "lessThan10km", "over10km")
LESS_THAN_5KM = 5
RELEVANCE_TRAFFIC_DIRECTION = "upstreamTraffic"
STATION_TYPE_PASSENGER_CAR = 5
MAX_PATH_POINTS = 40  # PathHistory ::= SEQUENCE (SIZE(0..40)) OF PathPoint
MAX_LAT_E7 = 900_000_000  # Latitude, 0.1 microdegree; 900000001 = unavailable is refused
MAX_LON_E7 = 1_800_000_000
MAX_DELTA_E7 = 131_071  # DeltaLatitude/DeltaLongitude; 131072 = unavailable is refused
MAX_PATH_DELTA_TIME_10MS = 65_535
MAX_TIMESTAMP_ITS_MS = 2**42 - 1
MAX_VALIDITY_S = 86_400
HEADING_CONFIDENCE = 1  # equalOrWithinZeroPointOneDegree: the map's bearing, rounded to 0.1 deg
_UNAVAILABLE_ELLIPSE = {"semiMajorConfidence": 4095, "semiMinorConfidence": 4095,
                        "semiMajorOrientation": 3601}
_UNAVAILABLE_ALTITUDE = {"altitudeValue": 800_001, "altitudeConfidence": "unavailable"}
_DELTA_ALTITUDE_UNAVAILABLE = 12_800

_DENM = ITS_DENM_3.DENM_PDU_Descriptions.DENM
# pycrate logs every canonical-PER removal of a DEFAULT value (validityDuration 600 s) at INFO:
# one line per DENM encoded, noise in every run log
logging.getLogger("pycrate.asn1rt").setLevel(logging.WARNING)
_LOCK = threading.Lock()  # pycrate's type objects hold the value being coded


class DenmError(ValueError):
    """Bytes that are no valid DENM, or a JamFrontDenm that cannot be encoded; says why."""


class UnsupportedDenmError(DenmError):
    """A well-formed DENM that carries no jam-front message of this project (counted apart)."""


class Termination(IntEnum):
    IS_CANCELLATION = 0
    IS_NEGATION = 1


_TERMINATION_NAMES = ("isCancellation", "isNegation")


@dataclass(frozen=True, slots=True)
class PathPoint:
    """One point of the detecting vehicle's path history (TS 102 894-2 PathPoint).

    The first point is the offset from the event position, each further one the offset from
    the point before it, going back in time; ``dt_10ms`` is the travel time between them.
    """

    dlat_e7: int  # DeltaLatitude, 0.1 microdegree
    dlon_e7: int  # DeltaLongitude, 0.1 microdegree
    dt_10ms: int | None = None  # PathDeltaTime, 10 ms (optional in the standard)


@dataclass(frozen=True, slots=True)
class JamFrontDenm:
    """The fields of one jam-front DENM that this project carries.

    actionID = (origin_station_id, sequence_number). Positions in 0.1 microdegree (WGS84), times
    as TimestampIts (obu/wire/timebase.py). ``heading_ddeg``: driving direction of the front's
    carriageway at the event position, 0.1 degree clockwise from north (0..3599).
    ``station_id``: the ItsPduHeader's station if it is not the originator (None: the originator).
    """

    origin_station_id: int
    sequence_number: int
    front: FrontType
    detection_time_its_ms: int
    reference_time_its_ms: int
    latitude_e7: int
    longitude_e7: int
    heading_ddeg: int
    trace: tuple[PathPoint, ...] = ()
    validity_duration_s: int = DEFAULT_VALIDITY_S
    relevance_distance: int | None = LESS_THAN_5KM
    station_type: int = STATION_TYPE_PASSENGER_CAR
    information_quality: int = 0
    termination: Termination | None = None
    station_id: int | None = None

    @property
    def key(self) -> tuple[int, int]:
        return (self.origin_station_id, self.sequence_number)

    @property
    def expiry_its_ms(self) -> int:
        """detectionTime + validityDuration (EN 302 637-3): the DENM is dropped from then on."""
        return self.detection_time_its_ms + 1000 * self.validity_duration_s


def _int(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise DenmError(f"{name} = {value!r} is not an integer in [{lo}, {hi}]")
    return value


def _validate(d: JamFrontDenm) -> None:
    if not isinstance(d, JamFrontDenm):
        raise DenmError(f"not a JamFrontDenm: {d!r}")
    _int("origin_station_id", d.origin_station_id, 0, 2**32 - 1)
    _int("sequence_number", d.sequence_number, 0, 65_535)
    if d.front not in CAUSE_BY_FRONT:
        raise DenmError(f"front = {d.front!r} is not a FrontType")
    _int("detection_time_its_ms", d.detection_time_its_ms, 0, MAX_TIMESTAMP_ITS_MS)
    _int("reference_time_its_ms", d.reference_time_its_ms, 0, MAX_TIMESTAMP_ITS_MS)
    _int("latitude_e7", d.latitude_e7, -MAX_LAT_E7, MAX_LAT_E7)
    _int("longitude_e7", d.longitude_e7, -MAX_LON_E7, MAX_LON_E7)
    _int("heading_ddeg", d.heading_ddeg, 0, 3599)
    _int("validity_duration_s", d.validity_duration_s, 0, MAX_VALIDITY_S)
    if d.relevance_distance is not None:
        _int("relevance_distance", d.relevance_distance, 0, len(RELEVANCE_DISTANCES) - 1)
    _int("station_type", d.station_type, 0, 255)
    _int("information_quality", d.information_quality, 0, 7)
    if d.termination is not None and d.termination not in (0, 1):
        raise DenmError(f"termination = {d.termination!r} is not a Termination")
    if d.station_id is not None:
        _int("station_id", d.station_id, 0, 2**32 - 1)
    if not isinstance(d.trace, tuple) or len(d.trace) > MAX_PATH_POINTS:
        raise DenmError(f"trace must be a tuple of at most {MAX_PATH_POINTS} PathPoints")
    for i, p in enumerate(d.trace):
        if not isinstance(p, PathPoint):
            raise DenmError(f"trace[{i}] is not a PathPoint: {p!r}")
        _int(f"trace[{i}].dlat_e7", p.dlat_e7, -MAX_DELTA_E7, MAX_DELTA_E7)
        _int(f"trace[{i}].dlon_e7", p.dlon_e7, -MAX_DELTA_E7, MAX_DELTA_E7)
        if p.dt_10ms is not None:
            _int(f"trace[{i}].dt_10ms", p.dt_10ms, 1, MAX_PATH_DELTA_TIME_10MS)


def _path_point_value(p: PathPoint) -> dict[str, Any]:
    v: dict[str, Any] = {"pathPosition": {"deltaLatitude": p.dlat_e7, "deltaLongitude": p.dlon_e7,
                                          "deltaAltitude": _DELTA_ALTITUDE_UNAVAILABLE}}
    if p.dt_10ms is not None:
        v["pathDeltaTime"] = p.dt_10ms
    return v


def denm_value(d: JamFrontDenm) -> dict[str, Any]:
    """The value tree of ``d`` in the ASN.1 module's terms (pycrate's and asn1tools' notation)."""
    _validate(d)
    cause, sub_cause = CAUSE_BY_FRONT[d.front]
    management: dict[str, Any] = {
        "actionID": {"originatingStationID": d.origin_station_id,
                     "sequenceNumber": d.sequence_number},
        "detectionTime": d.detection_time_its_ms,
        "referenceTime": d.reference_time_its_ms,
        "eventPosition": {"latitude": d.latitude_e7, "longitude": d.longitude_e7,
                          "positionConfidenceEllipse": dict(_UNAVAILABLE_ELLIPSE),
                          "altitude": dict(_UNAVAILABLE_ALTITUDE)},
        "relevanceTrafficDirection": RELEVANCE_TRAFFIC_DIRECTION,
        "validityDuration": d.validity_duration_s,
        "stationType": d.station_type,
    }
    if d.termination is not None:
        management["termination"] = _TERMINATION_NAMES[d.termination]
    if d.relevance_distance is not None:
        management["relevanceDistance"] = RELEVANCE_DISTANCES[d.relevance_distance]
    station = d.origin_station_id if d.station_id is None else d.station_id
    return {
        "header": {"protocolVersion": PROTOCOL_VERSION, "messageID": MESSAGE_ID_DENM,
                   "stationID": station},
        "denm": {
            "management": management,
            "situation": {"informationQuality": d.information_quality,
                          "eventType": {"causeCode": cause, "subCauseCode": sub_cause}},
            "location": {
                "eventPositionHeading": {"headingValue": d.heading_ddeg,
                                         "headingConfidence": HEADING_CONFIDENCE},
                "traces": [[_path_point_value(p) for p in d.trace]],
            },
        },
    }


def encode_denm(d: JamFrontDenm) -> bytes:
    """UPER bytes of ``d``; DenmError if a field is out of range."""
    value = denm_value(d)
    try:
        with _LOCK:
            _DENM.set_val(value)
            data = _DENM.to_uper()
    except Exception as exc:  # pycrate raises many types; the value was validated above
        raise DenmError(f"pycrate cannot encode the DENM: {exc}") from exc
    if len(data) > MAX_DENM_BYTES:
        raise DenmError(f"DENM of {len(data)} bytes exceeds MAX_DENM_BYTES = {MAX_DENM_BYTES}")
    return data


def decode_denm(data: bytes) -> JamFrontDenm:
    """Decode one DENM strictly; DenmError (or UnsupportedDenmError) and nothing else on any defect.

    The latest results are cached by their bytes (DENMs are re-broadcast unchanged, and the
    result is immutable); the receive path keeps its own cache of decoded frames, bounded by the
    DENMs' validity (``obu/wire/ivc_denm.py``), so this one holds only the most recent ones.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise DenmError(f"a DENM must be bytes, not {type(data).__name__}")
    if len(data) > MAX_DENM_BYTES:
        raise DenmError(f"{len(data)} bytes exceed MAX_DENM_BYTES = {MAX_DENM_BYTES}")
    if not data:
        raise DenmError("empty DENM")
    return _decode_cached(bytes(data))


@lru_cache(maxsize=1024)
def _decode_cached(data: bytes) -> JamFrontDenm:
    return _from_value(_uper_value(data))


def _uper_value(data: bytes) -> dict[str, Any]:
    try:
        with _LOCK:
            char = Charpy(data)
            _DENM.from_uper(char)
            rest_bits = char.len_bit()
            value = _DENM.get_val()
    except Exception as exc:  # pycrate raises many types on malformed input; all mean "not a DENM"
        raise DenmError(f"not a UPER DENM: {type(exc).__name__}: {exc}") from exc
    if rest_bits:
        raise DenmError(f"{rest_bits // 8} trailing bytes after the DENM")
    return value


def _from_value(v: dict[str, Any]) -> JamFrontDenm:
    try:
        return _map_value(v)
    except DenmError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise DenmError(f"unexpected DENM content: {type(exc).__name__}: {exc}") from exc


def _map_value(v: dict[str, Any]) -> JamFrontDenm:
    header = v["header"]
    if header["protocolVersion"] != PROTOCOL_VERSION:
        raise DenmError(f"protocolVersion {header['protocolVersion']} is not {PROTOCOL_VERSION}")
    if header["messageID"] != MESSAGE_ID_DENM:
        raise DenmError(f"messageID {header['messageID']} is not denm ({MESSAGE_ID_DENM})")
    body = v["denm"]
    m = body["management"]
    if "situation" not in body:
        raise UnsupportedDenmError("no situation container (no cause)")
    situation = body["situation"]
    cause = (situation["eventType"]["causeCode"], situation["eventType"]["subCauseCode"])
    front = FRONT_BY_CAUSE.get(cause)
    if front is None:
        raise UnsupportedDenmError(f"cause {cause[0]} sub-cause {cause[1]} is no jam-front message")
    location = body.get("location")
    if location is None or "eventPositionHeading" not in location:
        raise UnsupportedDenmError("no eventPositionHeading (the front's carriageway is unknown)")
    heading = location["eventPositionHeading"]["headingValue"]
    pos = m["eventPosition"]
    if not (-MAX_LAT_E7 <= pos["latitude"] <= MAX_LAT_E7
            and -MAX_LON_E7 <= pos["longitude"] <= MAX_LON_E7 and 0 <= heading <= 3599):
        raise UnsupportedDenmError("event position or heading unavailable")
    station = header["stationID"]
    origin = m["actionID"]["originatingStationID"]
    termination = m.get("termination")
    distance = m.get("relevanceDistance")
    d = JamFrontDenm(
        origin_station_id=origin,
        sequence_number=m["actionID"]["sequenceNumber"],
        front=front,
        detection_time_its_ms=m["detectionTime"],
        reference_time_its_ms=m["referenceTime"],
        latitude_e7=pos["latitude"],
        longitude_e7=pos["longitude"],
        heading_ddeg=heading,
        trace=_trace_from_value(location["traces"]),
        validity_duration_s=m.get("validityDuration", DEFAULT_VALIDITY_S),
        relevance_distance=None if distance is None else RELEVANCE_DISTANCES.index(distance),
        station_type=m["stationType"],
        information_quality=situation["informationQuality"],
        termination=None if termination is None else Termination(_TERMINATION_NAMES.index(termination)),
        station_id=None if station == origin else station,
    )
    _validate(d)  # pycrate checks constraints loosely (e.g. 12 bits for 0..3601): recheck ours
    return d


def _trace_from_value(traces: list[list[dict[str, Any]]]) -> tuple[PathPoint, ...]:
    """The first path history of ``traces`` (further ones, which we never send, are dropped)."""
    points = []
    for p in traces[0]:
        dlat = p["pathPosition"]["deltaLatitude"]
        dlon = p["pathPosition"]["deltaLongitude"]
        if abs(dlat) > MAX_DELTA_E7 or abs(dlon) > MAX_DELTA_E7:
            raise UnsupportedDenmError("path point with an unavailable delta position")
        points.append(PathPoint(dlat, dlon, p.get("pathDeltaTime")))
    return tuple(points)


def trace_from_history(event_lat_e7: int, event_lon_e7: int, event_its_ms: int,
                       history: Sequence[tuple[int, int, int]]) -> tuple[PathPoint, ...]:
    """Path points from absolute positions ``(lat_e7, lon_e7, its_ms)``, newest first.

    Deltas chain from the event position and detection time; times are rounded to 10 ms on the
    cumulative age (no drift). DenmError if a step does not fit a PathPoint (|delta| > 131071,
    time steps of 0 or > 655.35 s, more than 40 points).
    """
    if len(history) > MAX_PATH_POINTS:
        raise DenmError(f"{len(history)} path points exceed {MAX_PATH_POINTS}")
    points = []
    prev_lat, prev_lon, prev_age = event_lat_e7, event_lon_e7, 0
    for lat, lon, t_ms in history:
        age = (event_its_ms - t_ms + 5) // 10
        p = PathPoint(lat - prev_lat, lon - prev_lon, age - prev_age)
        if (abs(p.dlat_e7) > MAX_DELTA_E7 or abs(p.dlon_e7) > MAX_DELTA_E7
                or not 1 <= age - prev_age <= MAX_PATH_DELTA_TIME_10MS):
            raise DenmError(f"path step {p} does not fit a PathPoint")
        points.append(p)
        prev_lat, prev_lon, prev_age = lat, lon, age
    return tuple(points)


def history_from_trace(d: JamFrontDenm) -> tuple[tuple[int, int, int | None], ...]:
    """Absolute ``(lat_e7, lon_e7, its_ms)`` of the trace's points (its_ms None without times)."""
    out: list[tuple[int, int, int | None]] = []
    lat, lon, age = d.latitude_e7, d.longitude_e7, 0
    timed = True
    for p in d.trace:
        lat += p.dlat_e7
        lon += p.dlon_e7
        timed = timed and p.dt_10ms is not None
        if timed:
            age += p.dt_10ms  # type: ignore[operator]
        out.append((lat, lon, d.detection_time_its_ms - 10 * age if timed else None))
    return tuple(out)
