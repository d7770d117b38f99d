"""DBC loading and E2E-protected CAN frames (pure: cantools, no bus, no clock).

The bit layout lives only in ``config/vehicle.dbc``; this module reads it with cantools.

End-to-end protection, in the style of AUTOSAR E2E Profile 1: a message that has a signal named
``CRC`` (8 bits at bit 0, i.e. byte 0) carries a CRC-8 SAE J1850 (polynomial 0x1D, start value 0xFF,
final XOR 0xFF) computed over the data id (= the arbitration id, low byte then high byte) followed
by payload bytes 1..n-1; a message that has a 4-bit signal named ``Counter`` carries an alive counter
that the sender increments by one (mod 16) per frame. A message without these signals (a real car's
speed message, for instance) is checked for length and signal range only.

``FrameSender`` encodes one message at a time with its counter and CRC; ``FrameChecker`` checks a
received frame (length, CRC, car checksum, counter continuity, signal range) and counts every
rejection by reason. The vehicle-level messages are in ``obu/wire/canframes.py``.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
from cantools.database import Database, Message

from obu.wire.can_layout import CompiledLayout

DEFAULT_DBC_PATH = Path(__file__).resolve().parents[2] / "config" / "vehicle.dbc"

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "Counter"
COUNTER_MODULUS = 16

VEHICLE_SPEED = "VehicleSpeed"
ROAD_POSITION = "RoadPosition"  # the road-coordinate input (the earlier GnssPosition frame)
GNSS_TIME = "GnssTime"
GNSS_LAT_HEADING = "GnssLatHeading"
GNSS_LON_SPEED = "GnssLonSpeed"
JAM_WARNING = "JamWarning"
OBU_STATUS = "ObuStatus"
OWN_MESSAGES = frozenset((VEHICLE_SPEED, ROAD_POSITION, GNSS_TIME, GNSS_LAT_HEADING, GNSS_LON_SPEED,
                          JAM_WARNING, OBU_STATUS))

# rejection reasons, the keys of ``.rejected``
R_LENGTH = "length"
R_CRC = "crc"
R_COUNTER_REPEAT = "counter_repeat"
R_COUNTER_JUMP = "counter_jump"
R_RANGE = "range"
R_DECODE = "decode"
R_TIME_NOT_INCREASING = "time_not_increasing"
R_FRAME_KIND = "frame_kind"  # remote, error or extended-id frame carrying a known id


class CanLayoutError(ValueError):
    """The DBC is missing, unreadable, or lacks a message/signal the OBU needs."""


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def crc8_sae_j1850(data: bytes | bytearray, start: int = 0xFF, xor_out: int = 0xFF) -> int:
    """CRC-8 SAE J1850: polynomial 0x1D, not reflected; check value of b"123456789" is 0x4B."""
    crc = start
    for b in data:
        crc = _CRC8_TABLE[crc ^ b]
    return crc ^ xor_out


_CRC_AFTER_ID: dict[int, int] = {}  # data id -> CRC state after its two bytes (computed once)


def _crc_after_id(data_id: int) -> int:
    """The CRC state after the data id's two bytes (low, high), computed once per id."""
    crc = _CRC_AFTER_ID.get(data_id)
    if crc is None:
        crc = _CRC_AFTER_ID[data_id] = crc8_sae_j1850(
            bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)), xor_out=0)
    return crc


def e2e_crc(data_id: int, data: bytes | bytearray) -> int:
    """The frame CRC: over the data id (low, high byte) and every payload byte but byte 0
    (= ``crc8_sae_j1850(id_lo, id_hi, data[1:])``; the state after the id bytes is cached)."""
    crc = _crc_after_id(data_id)
    table = _CRC8_TABLE
    for b in data[1:]:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def toyota_checksum_ok(arbitration_id: int, data: bytes | bytearray) -> bool:
    """Toyota's own frame checksum (as in opendbc): last byte = (length + id bytes + other bytes) & 0xFF."""
    if not data:
        return False
    s = len(data)
    a = arbitration_id
    while a:
        s += a & 0xFF
        a >>= 8
    return (s + sum(data[:-1])) & 0xFF == data[-1]


# the car's own checksum schemes a mapped speed message may use (``speed_checksum``)
CAR_CHECKSUMS: dict[str, Callable[[int, bytes | bytearray], bool]] = {"toyota": toyota_checksum_ok}
R_CAR_CHECKSUM = "car_checksum"


_DBC_CACHE: dict[tuple[tuple[str, int, int], ...], Database] = {}


def load_dbc(*paths: str | Path) -> Database:
    """Load one or more DBC files into one database (e.g. vehicle.dbc plus a car's speed message).

    Parsed once per process and set of files (keyed by path, size and modification time, so an
    edited file is read again): an OBU host opens one station per vehicle, and a process forked by
    ``obu zygote`` finds the default DBC parsed already. The database is only read, never changed.
    """
    key: list[tuple[str, int, int]] = []
    for p in paths or (DEFAULT_DBC_PATH,):
        try:
            st = os.stat(p)
        except OSError:
            key = []
            break  # not there: let the loader below raise its clear error
        key.append((os.path.abspath(p), st.st_size, st.st_mtime_ns))
    if key and tuple(key) in _DBC_CACHE:
        return _DBC_CACHE[tuple(key)]
    db = cantools.database.Database()
    for p in paths or (DEFAULT_DBC_PATH,):
        try:
            db.add_dbc_file(str(p))
        except FileNotFoundError as exc:
            raise CanLayoutError(f"{p}: no such DBC file") from exc
        except Exception as exc:  # cantools raises its own ParseError and others
            raise CanLayoutError(f"{p}: not a valid DBC file: {exc}") from exc
    if key:
        _DBC_CACHE[tuple(key)] = db
    return db


def message_of(db: Database, name: str) -> Message:
    try:
        return db.get_message_by_name(name)
    except KeyError as exc:
        raise CanLayoutError(f"DBC has no message {name!r}") from exc


def require_signal(msg: Message, name: str) -> None:
    if not any(s.name == name for s in msg.signals):
        raise CanLayoutError(f"DBC message {msg.name!r} has no signal {name!r}")


def _limits(sig: Any) -> tuple[float, float]:
    """The DBC range of a signal, widened by a hair: raw * scale is float (2047 * 0.1 > 204.7)."""
    tol = abs(sig.scale) * 1e-3
    return (-math.inf if sig.minimum is None else sig.minimum - tol,
            math.inf if sig.maximum is None else sig.maximum + tol)


@dataclass(frozen=True, slots=True)
class Protection:
    """How one message is protected, read from its DBC signals."""

    has_crc: bool
    has_counter: bool

    @staticmethod
    def of(msg: Message) -> Protection:
        """Our own messages must have the E2E layout exactly; a car's message whose ``CRC`` or
        ``Counter`` signal has another layout is simply not E2E-checked (it is not our scheme)."""
        own = msg.name in OWN_MESSAGES
        names = {s.name: s for s in msg.signals}
        crc = names.get(CRC_SIGNAL)
        crc_ok = crc is not None and crc.start == 0 and crc.length == 8 and crc.byte_order == "little_endian"
        if own and crc is not None and not crc_ok:
            raise CanLayoutError(f"{msg.name}.{CRC_SIGNAL} must be 8 bits in byte 0 (E2E Profile 1 style)")
        counter = names.get(COUNTER_SIGNAL)
        counter_ok = counter is not None and counter.length == 4
        if own and counter is not None and not counter_ok:
            raise CanLayoutError(f"{msg.name}.{COUNTER_SIGNAL} must be a 4-bit alive counter")
        return Protection(has_crc=crc_ok, has_counter=counter_ok)


_MEMO_LIMIT = 256  # frames ``FrameSender.encode_memo`` keeps


class FrameSender:
    """Encodes frames of the given messages with their alive counters and CRCs (pure, stateful)."""

    def __init__(self, db: Database, names: list[str]) -> None:
        self._msgs = {n: message_of(db, n) for n in names}
        self._prot = {n: Protection.of(m) for n, m in self._msgs.items()}
        self._counters = dict.fromkeys(names, 0)
        self._layouts = {n: CompiledLayout.compile(m) for n, m in self._msgs.items()}
        # (signal, lo, hi) per message: our own range check is far cheaper than cantools' strict mode
        self._ranges = {n: [(sig.name, *_limits(sig)) for sig in m.signals] for n, m in self._msgs.items()}
        self._in_range = {n: _range_check(r) for n, r in self._ranges.items()}  # (the same, written out)
        self._frame_ids = {n: m.frame_id for n, m in self._msgs.items()}  # (a cantools property)
        self._memo: dict[tuple[str, int, tuple[Any, ...]], tuple[int, bytes]] = {}  # ``encode_memo``

    def encode(self, name: str, values: dict[str, Any]) -> tuple[int, bytes]:
        msg, prot = self._msgs[name], self._prot[name]
        values = dict(values)
        if prot.has_counter:
            values[COUNTER_SIGNAL] = self._counters[name]
            self._counters[name] = (self._counters[name] + 1) % COUNTER_MODULUS
        if prot.has_crc:
            values[CRC_SIGNAL] = 0
        try:
            in_range = self._in_range[name](values)
        except (KeyError, TypeError):  # a signal missing or not a number: the loop names it
            in_range = False
        if not in_range:
            self._refuse(name, values)
        layout = self._layouts[name]
        try:
            data = bytearray(layout.encode(values) if layout is not None
                             else msg.encode(values, strict=False, padding=False))
        except Exception as exc:  # cantools EncodeError, or a raw value beyond its bits
            raise ValueError(f"cannot encode {name}: {exc}") from exc
        frame_id = self._frame_ids[name]
        if prot.has_crc:
            data[0] = e2e_crc(frame_id, data)
        return frame_id, bytes(data)

    def encode_memo(self, name: str, values: tuple[Any, ...], signals: tuple[str, ...]) -> tuple[int, bytes]:
        """``encode(name, dict(zip(signals, values)))``, the frame of the same values and counter
        taken from a memo when made before (an OBU's status and its warnings without a prediction
        repeat for many cycles); the counter advances as ``encode`` advances it. Only frames
        made are kept (an error is raised again each time)."""
        key = (name, self._counters[name], values)
        hit = self._memo.get(key)
        if hit is None:
            hit = self.encode(name, dict(zip(signals, values, strict=True)))
            if len(self._memo) >= _MEMO_LIMIT:  # (values that change every frame: start again)
                self._memo.clear()
            self._memo[key] = hit
        elif self._prot[name].has_counter:
            self._counters[name] = (self._counters[name] + 1) % COUNTER_MODULUS
        return hit

    def _refuse(self, name: str, values: dict[str, Any]) -> None:
        """The ValueError of the first signal missing or out of its range (a value that does not
        compare raises as the comparison does)."""
        for sig, lo, hi in self._ranges[name]:
            v = values.get(sig)
            if v is None:
                raise ValueError(f"cannot encode {name}: signal {sig} missing")
            if not lo <= v <= hi:  # also false for NaN
                raise ValueError(f"cannot encode {name}: {sig} = {v!r} outside [{lo:g}, {hi:g}]")


class FrameChecker:
    """Checks received frames of known messages: length, CRC, counter continuity, signal range.

    Every failure is counted by reason in ``rejected`` and the frame dropped; never raises.
    """

    def __init__(self, db: Database, names: list[str], *, max_delta_counter: int = 1,
                 range_signals: dict[str, set[str] | None] | None = None,
                 checksums: dict[str, Callable[[int, bytes | bytearray], bool]] | None = None) -> None:
        # what every frame of one id is checked with, looked up once per frame: (name, length,
        # CRC?, counter?, car checksum or None, compiled decode or None, message, range check)
        self._spec: dict[int, tuple[Any, ...]] = {}
        for n in names:
            m = message_of(db, n)
            prot = Protection.of(m)
            wanted = (range_signals or {}).get(n)
            # (signal, lo, hi) range-checked per message; range_signals names a subset (None: all)
            ranges = [(sig.name, *_limits(sig)) for sig in m.signals if wanted is None or sig.name in wanted]
            layout = CompiledLayout.compile(m)
            self._spec[m.frame_id] = (m.name, m.length, prot.has_crc, prot.has_counter,
                                      checksums.get(n) if checksums else None,
                                      layout.decode if layout is not None else None, m, _range_check(ranges),
                                      _crc_after_id(m.frame_id))
        self._last_counter: dict[int, int] = {}
        self._max_delta = max_delta_counter
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.ignored = 0

    def check(self, arbitration_id: int, data: bytes | bytearray, is_extended: bool = False,
              is_remote: bool = False, is_error: bool = False) -> tuple[str, dict[str, Any]] | None:
        spec = self._spec.get(arbitration_id)
        if spec is None:
            self.ignored += 1
            return None
        if is_extended or is_remote or is_error:
            self.rejected[R_FRAME_KIND] += 1
            return None
        _, length, has_crc, _, car_checksum, decode, msg, _, crc_after_id = spec
        if len(data) != length:
            self.rejected[R_LENGTH] += 1
            return None
        if has_crc:  # (e2e_crc, written out: the check of every frame)
            crc, table = crc_after_id, _CRC8_TABLE
            for b in data[1:]:
                crc = table[crc ^ b]
            if data[0] != crc ^ 0xFF:
                self.rejected[R_CRC] += 1
                return None
        if car_checksum is not None and not car_checksum(arbitration_id, data):
            self.rejected[R_CAR_CHECKSUM] += 1
            return None
        try:
            values = (decode(data) if decode is not None
                      else msg.decode(bytes(data), decode_choices=False, scaling=True))
        except Exception:
            self.rejected[R_DECODE] += 1
            return None
        return self._judge(arbitration_id, spec, values)

    def passed(self, frame_ids: tuple[int, ...], counters: list[int]) -> None:
        """Count frames ``accept`` would pass, given as their ids and alive counters in order (made
        by a sender in this process that knows they pass: ``simbridge.vehframes.StepReader``)."""
        self._last_counter.update(zip(frame_ids, counters, strict=True))
        self.accepted += len(frame_ids)

    def accept(self, arbitration_id: int, values: dict[str, Any]) -> tuple[str, dict[str, Any]] | None:
        """The checks ``check`` makes after decoding (counter continuity, signal range), on the
        values of a well-formed frame of standard id (length and CRC right, no car checksum: as a
        sender in this process made it, ``simbridge.vehframes.StepFramePlan.values``); counted as
        ``check`` counts them."""
        spec = self._spec.get(arbitration_id)
        if spec is None:
            self.ignored += 1
            return None
        return self._judge(arbitration_id, spec, values)

    def _judge(self, arbitration_id: int, spec: tuple[Any, ...], values: dict[str, Any]
               ) -> tuple[str, dict[str, Any]] | None:
        if spec[3]:  # an alive counter
            counter = int(values[COUNTER_SIGNAL])
            last = self._last_counter.get(arbitration_id)
            self._last_counter[arbitration_id] = counter  # resynchronise on any counter seen
            if last is not None:
                delta = (counter - last) % COUNTER_MODULUS
                if delta == 0:
                    self.rejected[R_COUNTER_REPEAT] += 1
                    return None
                if delta > self._max_delta:
                    self.rejected[R_COUNTER_JUMP] += 1
                    return None
        if not spec[7](values):
            self.rejected[R_RANGE] += 1
            return None
        self.accepted += 1
        return spec[0], values


def _range_check(ranges: list[tuple[str, float, float]]) -> Callable[[dict[str, Any]], bool]:
    """``all(lo <= values[name] <= hi ...)`` of one message, written out once (no loop per frame);
    false for NaN, KeyError for a missing signal, as the loop. Made once per process and ranges
    (every station of a host checks the same messages; a zygote's fork finds them made)."""
    key = tuple(ranges)
    hit = _RANGE_CHECKS.get(key)
    if hit is None:
        hit = _RANGE_CHECKS[key] = _write_range_check(ranges)
    return hit


_RANGE_CHECKS: dict[tuple[tuple[str, float, float], ...], Callable[[dict[str, Any]], bool]] = {}


def _write_range_check(ranges: list[tuple[str, float, float]]) -> Callable[[dict[str, Any]], bool]:
    namespace: dict[str, Any] = {}
    terms = []
    for i, (name, lo, hi) in enumerate(ranges):  # bounds by reference, never by repr
        namespace[f"lo_{i}"], namespace[f"hi_{i}"] = lo, hi
        terms.append(f"lo_{i} <= values[{name!r}] <= hi_{i}")
    source = "def in_range(values):\n    return " + (" and ".join(f"({t})" for t in terms) or "True")
    exec(compile(source, "<CAN range check>", "exec"), namespace)
    return namespace["in_range"]
