"""GeoNetworking (EN 302 636-4-1 v1.4.1) and BTP-B (EN 302 636-5-1) frames of the IVC radio (pure).

One frame is one GN packet, as it rides one Ethernet / ITS-G5 frame (ethertype 0x8947), all
fields big-endian (network order)::

    basic header     4  version 1 (4 bits) | next header (4 bits: 1 common, 2 secured),
                        reserved 0, lifetime (multiplier 6 bits | base 2 bits), remaining hop limit
    common header    8  next header 2 = BTP-B (4 bits) | reserved, header type (0x40..0x42 GBC
                        circle / rectangle / ellipse, 0x50 SHB), traffic class, flags (0x80
                        mobile), payload length (BTP header + facility message), max hop limit, 0
    GBC extended    44  sequence number u16, reserved u16, source long position vector (24),
                        area centre latitude i32 and longitude i32 (1e-7 deg), distance a u16 m,
                        distance b u16 m, angle u16 deg (azimuth of the long side), reserved u16
    or SHB extended 28  source long position vector (24), media-dependent field u32 = 0
    BTP-B            4  destination port u16, destination port info u16
    payload       <= MAX_PAYLOAD_BYTES - 4 (the facility message: a DENM, or the sender summary)

    long position vector (24): GN address (manual 1 bit | station type 5 bits | reserved 10 bits,
        MID 6 bytes = 02:00 then the station id u32: a locally administered unicast MAC),
        timestamp u32 (TimestampIts ms modulo 2**32), latitude i32, longitude i32 (1e-7 deg),
        position accuracy 1 bit | speed 15 bits signed (0.01 m/s), heading u16 (0.1 deg)

A secured frame (issue 12) keeps the basic header with next header 2 and carries the common
header onwards inside an IEEE 1609.2 / TS 103 097 secured packet: ``encode_inner`` gives the bytes
to wrap, ``decode_inner`` reads them back once the security layer has unwrapped them, and
``SecuredFrame`` carries the opaque secured bytes. GN has no fragmentation: a payload larger than
itsGnMaxSduSize is refused. Decoding is strict (this project's profile: version 1, reserved
fields 0, a GN address derived from a station id); any malformed input raises ``GeoNetError``
and nothing else.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

GN_VERSION = 1  # EN 302 636-4-1 v1.3.1 onwards; Wireshark accepts 0 and 1
ETHERTYPE_GEONET = 0x8947
MAX_PAYLOAD_BYTES = 1398  # itsGnMaxSduSize: the GN SDU, i.e. BTP-B header + facility message
BTP_HEADER_BYTES = 4
MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES - BTP_HEADER_BYTES
MAX_FRAME_BYTES = 1500  # one GN packet per Ethernet / ITS-G5 MTU, secured frames included
BTP_PORT_DENM = 2002  # ETSI TS 103 248
# The per-broadcast sender summary (obu.wire.broadcast) is this project's own facility message;
# TS 103 248 assigns no port to it, so it takes one far above the assigned 2001.. range.
BTP_PORT_SENDER_SUMMARY = 61_697
STATION_TYPE_PASSENGER_CAR = 5  # TS 102 894-2 StationType
DEFAULT_HOP_LIMIT = 10  # itsGnDefaultHopLimit
# traffic class: store-carry-forward bit set (a DENM is kept for later neighbours), TC ID 0
TRAFFIC_CLASS_DENM = 0x80
TRAFFIC_CLASS_SHB = 0x00
FLAG_MOBILE = 0x80
MID_PREFIX = b"\x02\x00"

BASIC_HEADER_BYTES = 4
COMMON_HEADER_BYTES = 8
LPV_BYTES = 24
GBC_BYTES = 44
SHB_BYTES = 28

_BASIC = struct.Struct(">BBBB")
_COMMON = struct.Struct(">BBBBHBB")
_LPV = struct.Struct(">H2sIIiiHH")  # address bits, MID prefix, station id, TST, lat, lon, speed, hdg
_GBC_HEAD = struct.Struct(">HH")
_GBC_AREA = struct.Struct(">iiHHHH")
_SHB_TAIL = struct.Struct(">I")
_BTP_B = struct.Struct(">HH")

_LIFETIME_BASE_S = (0.05, 1.0, 10.0, 100.0)
_MAX_LAT_E7 = 900_000_000
_MAX_LON_E7 = 1_800_000_000
_MAX_SPEED_CM_S = 16_383  # 15-bit signed
_MAX_HEADING_DDEG = 3599


class GeoNetError(ValueError):
    """A GN frame cannot be encoded or decoded; the message says why."""


class BasicNextHeader(IntEnum):
    COMMON = 1
    SECURED = 2


class HeaderType(IntEnum):
    """Common header HT << 4 | HST: the header types this project sends."""

    GBC_CIRCLE = 0x40
    GBC_RECTANGLE = 0x41
    GBC_ELLIPSE = 0x42
    SHB = 0x50  # topologically-scoped broadcast, single hop

    @property
    def is_gbc(self) -> bool:
        return self is not HeaderType.SHB


_HEADER_TYPES = {int(h): h for h in HeaderType}
_BTP_B_NEXT = 2  # common header next header: BTP-B


@dataclass(frozen=True, slots=True)
class LongPositionVector:
    """Where and when the source of a GN packet was, in the wire's integer units."""

    station_id: int  # u32, becomes the MID of the GN address
    timestamp_ms: int  # TST: TimestampIts (ms since 2004-01-01 UTC) modulo 2**32
    lat_e7deg: int
    lon_e7deg: int
    speed_cm_s: int  # signed 15 bits
    heading_ddeg: int  # 0 .. 3599, clockwise from north
    accurate: bool = False  # position accuracy indicator
    station_type: int = STATION_TYPE_PASSENGER_CAR
    manual: bool = False


@dataclass(frozen=True, slots=True)
class Area:
    """A GBC destination area: centre, distances a and b (m), azimuth of the long side (deg)."""

    lat_e7deg: int
    lon_e7deg: int
    a_m: int
    b_m: int = 0
    angle_deg: int = 0


@dataclass(frozen=True, slots=True)
class GnFrame:
    """One unsecured GN packet carrying one BTP-B facility message."""

    header_type: HeaderType
    source: LongPositionVector
    btp_port: int
    payload: bytes
    area: Area | None = None  # GBC only
    sequence_number: int = 0  # GBC only (SHB has none)
    btp_port_info: int = 0
    lifetime_code: int = 0  # see lifetime_code() / lifetime_s()
    remaining_hop_limit: int = 1
    max_hop_limit: int = 1
    traffic_class: int = TRAFFIC_CLASS_SHB
    flags: int = FLAG_MOBILE


@dataclass(frozen=True, slots=True)
class SecuredFrame:
    """A GN packet whose common header onwards is inside a secured packet (opaque here)."""

    secured: bytes
    lifetime_code: int = 0
    remaining_hop_limit: int = 1


def lifetime_code(seconds: float) -> int:
    """The basic header's lifetime byte for ``seconds``: the finest base whose multiplier fits 6 bits."""
    if not 0.0 <= seconds <= 63 * 100.0:
        raise GeoNetError(f"lifetime {seconds!r} s is outside [0, 6300] s")
    for base in (0, 1, 2, 3):
        mult = round(seconds / _LIFETIME_BASE_S[base])
        if mult <= 63:
            return mult << 2 | base
    raise GeoNetError(f"lifetime {seconds!r} s cannot be coded")  # unreachable by the bound above


def lifetime_s(code: int) -> float:
    """Seconds of a lifetime byte (multiplier x base)."""
    return (code >> 2) * _LIFETIME_BASE_S[code & 3]


def tst_ms(timestamp_its_ms: int) -> int:
    """The GN timestamp TST of a TimestampIts (ms since 2004-01-01 UTC)."""
    return timestamp_its_ms % (1 << 32)


def position_vector(station_id: int, timestamp_its_ms: int, lat_deg: float, lon_deg: float,
                    speed_mps: float, heading_deg: float, accurate: bool = False) -> LongPositionVector:
    """A long position vector from a GNSS fix, each value rounded to the nearest wire unit
    (1e-7 deg, 0.01 m/s, 0.1 deg with 360.0 -> 0); out-of-range values raise GeoNetError."""
    try:
        lpv = LongPositionVector(station_id, tst_ms(timestamp_its_ms), round(lat_deg * 1e7),
                                 round(lon_deg * 1e7), round(speed_mps * 100.0),
                                 round(heading_deg % 360.0 * 10.0) % 3600, accurate)
    except (TypeError, ValueError, OverflowError) as exc:
        raise GeoNetError(f"fix cannot be coded: {exc}") from exc
    _check_lpv(lpv)
    return lpv


def circle_area(lat_deg: float, lon_deg: float, radius_m: float) -> Area:
    """A GBC circle (distance b 0, angle 0) around a point, e.g. a DENM's relevance area."""
    try:
        area = Area(round(lat_deg * 1e7), round(lon_deg * 1e7), round(radius_m))
    except (TypeError, ValueError, OverflowError) as exc:
        raise GeoNetError(f"area cannot be coded: {exc}") from exc
    _check_area(HeaderType.GBC_CIRCLE, area)
    return area


def denm_frame(source: LongPositionVector, sequence_number: int, area: Area, denm: bytes,
               lifetime_seconds: float = 600.0, hop_limit: int = DEFAULT_HOP_LIMIT,
               header_type: HeaderType = HeaderType.GBC_CIRCLE) -> GnFrame:
    """The originator's GBC frame of one DENM (BTP-B port 2002); forwarders send it unchanged."""
    if header_type not in _HEADER_TYPES or not _HEADER_TYPES[header_type].is_gbc:
        raise GeoNetError(f"a DENM frame is a GBC, not {header_type!r}")
    return GnFrame(header_type, source, BTP_PORT_DENM, denm, area, sequence_number, 0,
                   lifetime_code(lifetime_seconds), hop_limit, hop_limit, TRAFFIC_CLASS_DENM)


def sender_frame(source: LongPositionVector, summary: bytes) -> GnFrame:
    """The sender's single-hop frame that opens each broadcast (see obu.wire.broadcast)."""
    return GnFrame(HeaderType.SHB, source, BTP_PORT_SENDER_SUMMARY, summary,
                   lifetime_code=lifetime_code(1.0))


def _uint(name: str, value: object, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= hi:
        raise GeoNetError(f"{name} = {value!r} is not an integer in [0, {hi}]")
    return value


def _sint(name: str, value: object, bound: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not -bound <= value <= bound:
        raise GeoNetError(f"{name} = {value!r} is not an integer in [-{bound}, {bound}]")
    return value


def _check_lpv(p: LongPositionVector) -> None:
    if not isinstance(p, LongPositionVector):
        raise GeoNetError(f"source {p!r} is not a LongPositionVector")
    _uint("station_id", p.station_id, 0xFFFF_FFFF)
    _uint("timestamp_ms", p.timestamp_ms, 0xFFFF_FFFF)
    _sint("lat_e7deg", p.lat_e7deg, _MAX_LAT_E7)
    _sint("lon_e7deg", p.lon_e7deg, _MAX_LON_E7)
    _sint("speed_cm_s", p.speed_cm_s, _MAX_SPEED_CM_S)
    _uint("heading_ddeg", p.heading_ddeg, _MAX_HEADING_DDEG)
    _uint("station_type", p.station_type, 31)
    if not isinstance(p.accurate, bool) or not isinstance(p.manual, bool):
        raise GeoNetError("accurate and manual are booleans")


def _check_area(header_type: HeaderType, area: Area | None) -> None:
    if not isinstance(area, Area):
        raise GeoNetError(f"a {header_type.name} frame needs an Area, not {area!r}")
    _sint("area lat_e7deg", area.lat_e7deg, _MAX_LAT_E7)
    _sint("area lon_e7deg", area.lon_e7deg, _MAX_LON_E7)
    _uint("area a_m", area.a_m, 0xFFFF)
    _uint("area b_m", area.b_m, 0xFFFF)
    _uint("area angle_deg", area.angle_deg, 359)


def _check_frame(f: GnFrame) -> None:
    if not isinstance(f, GnFrame):
        raise GeoNetError(f"{f!r} is not a GnFrame")
    if f.header_type not in _HEADER_TYPES or isinstance(f.header_type, bool):
        raise GeoNetError(f"header type {f.header_type!r} is not one this project sends")
    _check_lpv(f.source)
    if HeaderType(f.header_type).is_gbc:
        _check_area(f.header_type, f.area)
        _uint("sequence_number", f.sequence_number, 0xFFFF)
    elif f.area is not None or f.sequence_number != 0:
        raise GeoNetError("an SHB frame has neither area nor sequence number")
    _uint("btp_port", f.btp_port, 0xFFFF)
    _uint("btp_port_info", f.btp_port_info, 0xFFFF)
    if not isinstance(f.payload, bytes):
        raise GeoNetError("payload must be bytes")
    if len(f.payload) > MAX_MESSAGE_BYTES:
        raise GeoNetError(f"payload of {len(f.payload)} bytes exceeds itsGnMaxSduSize "
                          f"({MAX_PAYLOAD_BYTES} with the BTP header); GN does not fragment")
    _uint("lifetime_code", f.lifetime_code, 0xFF)
    _uint("remaining_hop_limit", f.remaining_hop_limit, 0xFF)
    _uint("max_hop_limit", f.max_hop_limit, 0xFF)
    _uint("traffic_class", f.traffic_class, 0xFF)
    if f.flags not in (0, FLAG_MOBILE) or isinstance(f.flags, bool):
        raise GeoNetError(f"flags {f.flags!r} is not 0 or 0x80")


def _pack_lpv(p: LongPositionVector) -> bytes:
    addr = (0x8000 if p.manual else 0) | p.station_type << 10
    speed = (0x8000 if p.accurate else 0) | (p.speed_cm_s & 0x7FFF)
    return _LPV.pack(addr, MID_PREFIX, p.station_id, p.timestamp_ms, p.lat_e7deg, p.lon_e7deg,
                     speed, p.heading_ddeg)


def _unpack_lpv(data: bytes, offset: int) -> LongPositionVector:
    addr, prefix, station, tst, lat, lon, speed, heading = _LPV.unpack_from(data, offset)
    if addr & 0x03FF:
        raise GeoNetError(f"GN address reserved bits are {addr & 0x03FF:#x}, not 0")
    if prefix != MID_PREFIX:
        raise GeoNetError(f"GN address MID {prefix.hex()}.. is not derived from a station id")
    raw = speed & 0x7FFF
    p = LongPositionVector(station, tst, lat, lon, raw - 0x8000 if raw & 0x4000 else raw,
                           heading, bool(speed & 0x8000), (addr >> 10) & 0x1F, bool(addr & 0x8000))
    # ``_check_lpv`` on unpacked fields: only these can fail (the rest fit by their struct widths);
    # the same checks in the same order, so the same error for the same bytes
    _sint("lat_e7deg", p.lat_e7deg, _MAX_LAT_E7)
    _sint("lon_e7deg", p.lon_e7deg, _MAX_LON_E7)
    _sint("speed_cm_s", p.speed_cm_s, _MAX_SPEED_CM_S)
    _uint("heading_ddeg", p.heading_ddeg, _MAX_HEADING_DDEG)
    return p


def _check_decoded(f: GnFrame) -> None:
    """``_check_frame`` of a frame ``_decode_inner`` built: its source was checked when unpacked,
    and only these fields can fail (the others fit by their struct widths), in the same order."""
    if f.area is not None:
        _sint("area lat_e7deg", f.area.lat_e7deg, _MAX_LAT_E7)
        _sint("area lon_e7deg", f.area.lon_e7deg, _MAX_LON_E7)
        _uint("area angle_deg", f.area.angle_deg, 359)
    if len(f.payload) > MAX_MESSAGE_BYTES:
        raise GeoNetError(f"payload of {len(f.payload)} bytes exceeds itsGnMaxSduSize "
                          f"({MAX_PAYLOAD_BYTES} with the BTP header); GN does not fragment")
    _uint("lifetime_code", f.lifetime_code, 0xFF)  # given by the caller
    _uint("remaining_hop_limit", f.remaining_hop_limit, 0xFF)
    if f.flags not in (0, FLAG_MOBILE):
        raise GeoNetError(f"flags {f.flags!r} is not 0 or 0x80")


def encode_inner(f: GnFrame) -> bytes:
    """Common header, extended header, BTP-B header and payload: what a secured packet wraps."""
    _check_frame(f)
    ht = HeaderType(f.header_type)
    common = _COMMON.pack(_BTP_B_NEXT << 4, int(ht), f.traffic_class, f.flags,
                          BTP_HEADER_BYTES + len(f.payload), f.max_hop_limit, 0)
    if ht.is_gbc:
        a = f.area
        assert a is not None  # checked above
        ext = (_GBC_HEAD.pack(f.sequence_number, 0) + _pack_lpv(f.source)
               + _GBC_AREA.pack(a.lat_e7deg, a.lon_e7deg, a.a_m, a.b_m, a.angle_deg, 0))
    else:
        ext = _pack_lpv(f.source) + _SHB_TAIL.pack(0)
    return common + ext + _BTP_B.pack(f.btp_port, f.btp_port_info) + f.payload


def encode_frame(f: GnFrame | SecuredFrame) -> bytes:
    """Bytes of one GN packet (basic header first); raises GeoNetError when out of range."""
    if isinstance(f, SecuredFrame):
        return encode_secured(f)
    inner = encode_inner(f)
    return _BASIC.pack(GN_VERSION << 4 | BasicNextHeader.COMMON, 0, f.lifetime_code,
                       f.remaining_hop_limit) + inner


def encode_secured(f: SecuredFrame) -> bytes:
    """Basic header with next header 'secured packet', then the secured bytes as given."""
    if not isinstance(f, SecuredFrame) or not isinstance(f.secured, bytes):
        raise GeoNetError(f"{f!r} is not a SecuredFrame of bytes")
    _uint("lifetime_code", f.lifetime_code, 0xFF)
    _uint("remaining_hop_limit", f.remaining_hop_limit, 0xFF)
    if not f.secured or BASIC_HEADER_BYTES + len(f.secured) > MAX_FRAME_BYTES:
        raise GeoNetError(f"secured packet of {len(f.secured)} bytes: empty or over the "
                          f"{MAX_FRAME_BYTES}-byte frame limit")
    return _BASIC.pack(GN_VERSION << 4 | BasicNextHeader.SECURED, 0, f.lifetime_code,
                       f.remaining_hop_limit) + f.secured


def decode_frame(data: bytes) -> GnFrame | SecuredFrame:
    """One GN packet from its bytes (strict: see the module doc); raises only GeoNetError."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise GeoNetError(f"frame is {type(data).__name__}, not bytes")
    data = bytes(data)
    if len(data) > MAX_FRAME_BYTES:
        raise GeoNetError(f"frame of {len(data)} bytes exceeds {MAX_FRAME_BYTES}")
    if len(data) < BASIC_HEADER_BYTES:
        raise GeoNetError(f"frame of {len(data)} bytes is shorter than the basic header")
    vnh, reserved, lifetime, rhl = _BASIC.unpack_from(data, 0)
    if vnh >> 4 != GN_VERSION:
        raise GeoNetError(f"GN version {vnh >> 4} is not {GN_VERSION}")
    if reserved:
        raise GeoNetError(f"basic header reserved byte is {reserved:#x}, not 0")
    nh = vnh & 0x0F
    if nh == BasicNextHeader.SECURED:
        if len(data) == BASIC_HEADER_BYTES:
            raise GeoNetError("secured frame without a secured packet")
        return SecuredFrame(data[BASIC_HEADER_BYTES:], lifetime, rhl)
    if nh != BasicNextHeader.COMMON:
        raise GeoNetError(f"basic header next header {nh} is neither common (1) nor secured (2)")
    return decode_inner(data[BASIC_HEADER_BYTES:], lifetime, rhl)


def decode_inner(data: bytes, lifetime: int = 0, remaining_hop_limit: int = 1) -> GnFrame:
    """A frame from its common header onwards (the unwrapped content of a secured packet);
    raises only GeoNetError."""
    try:
        return _decode_inner(bytes(data), lifetime, remaining_hop_limit)
    except GeoNetError:
        raise
    except struct.error as exc:
        raise GeoNetError(f"frame truncated: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise GeoNetError(f"frame cannot be decoded: {exc}") from exc


def _decode_inner(data: bytes, lifetime: int, rhl: int) -> GnFrame:
    nh, ht_raw, tc, flags, plen, mhl, reserved = _COMMON.unpack_from(data, 0)
    if nh >> 4 != _BTP_B_NEXT or nh & 0x0F or reserved:
        raise GeoNetError(f"common header next header {nh >> 4} is not BTP-B, or reserved bits set")
    ht = _HEADER_TYPES.get(ht_raw)
    if ht is None:
        raise GeoNetError(f"header type {ht_raw:#04x} is neither GBC nor SHB")
    offset = COMMON_HEADER_BYTES
    area = None
    sn = 0
    if ht.is_gbc:
        sn, res = _GBC_HEAD.unpack_from(data, offset)
        source = _unpack_lpv(data, offset + 4)
        lat, lon, a, b, angle, res2 = _GBC_AREA.unpack_from(data, offset + 4 + LPV_BYTES)
        if res or res2:
            raise GeoNetError("GBC reserved fields are not 0")
        area = Area(lat, lon, a, b, angle)
        offset += GBC_BYTES
    else:
        source = _unpack_lpv(data, offset)
        (media,) = _SHB_TAIL.unpack_from(data, offset + LPV_BYTES)
        if media:
            raise GeoNetError(f"SHB media-dependent field is {media:#x}, not 0")
        offset += SHB_BYTES
    if plen != len(data) - offset:
        raise GeoNetError(f"payload length {plen} != {len(data) - offset} bytes present")
    if plen < BTP_HEADER_BYTES:
        raise GeoNetError(f"payload of {plen} bytes has no BTP-B header")
    port, info = _BTP_B.unpack_from(data, offset)
    frame = GnFrame(ht, source, port, data[offset + BTP_HEADER_BYTES:], area, sn, info, lifetime,
                    rhl, mhl, tc, flags)
    _check_decoded(frame)
    return frame
