"""The denm wire format: ETSI DENMs in GeoNetworking frames on the OBU's road (pure).

The seam and the rules are in ``obu/wire/ivc.py`` and docs/v2x.md ("The wire format in the
OBU"); this module holds the format object (``DenmWire``) and its decoded view
(``DenmBroadcastView``). It imports numpy (map matching) and pycrate (the DENM codec), so
``obu.wire.ivc.wire_of`` imports it only for a config with ``wire = "denm"``.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from obu.core.agecache import AgeCache
from obu.core.config import ObuConfig
from obu.core.geo import MapRefusal, RoadGeometry, geometry_of
from obu.core.model import FrontType, JamFrontMessage
from obu.wire import broadcast as bc
from obu.wire import denm as dn
from obu.wire import geonet as gn
from obu.wire.denm_blocks import Block, BlockCache
from obu.wire.ivc_base import DENM_SEQ_MODULUS, HISTORY_MAX_AGE_S, BroadcastDecodeError, OwnState
from obu.wire.packet import PacketError, first_index, key_id
from obu.wire.secheader import payload_of  # (pure: no pycrate, no cryptography)
from obu.wire.secprofile import SecuredError
from obu.wire.timebase import GN_TST_MODULUS, TimeBase

_FRAME_CACHE_LIMIT = 16_384
# stations whose last road piece is kept: more than a fleet host hears on a long road (cleared
# when full, and then every match searches the whole road)
_SENDER_PIECES_LIMIT = 65_536
_LEN = struct.Struct(">H")
_GN_HEADER = struct.Struct(">2sBH")
_MAX_SPEED_CM_S = 16_383
_MAX_LIFETIME_S = 6300  # the GN lifetime field: 63 x 100 s


@dataclass(frozen=True, slots=True)
class _Decoded:
    """One message frame, decoded and map-matched (cached by the frame's bytes)."""

    ident: int
    message: JamFrontMessage
    reference_its_ms: int
    detection_its_ms: int
    validity_s: float
    event_e7: tuple[int, int] = (0, 0)  # the DENM's eventPosition (1e-7 degree)
    originator_e7: tuple[int, int] = (0, 0)  # the frame's source position vector
    cause: int = 0  # the DENM's cause code (for the DEN SSP check)
    secured: bool = False  # the frame is a secured packet (to be verified by the receiver)
    trace: tuple[tuple[int, int, int], ...] = ()  # the timed path history, absolute, newest first
    terminates: bool = False  # a termination (isCancellation / isNegation) of its actionID


@dataclass(frozen=True, slots=True)
class DenmBroadcastView:
    """A decoded denm broadcast, with the PacketView interface (see the module doc).

    ``den_semantics``: the store compares a known actionID's new record with the stored one by
    ``compare(i, stored_record)`` (newer / repeated / older referenceTime) instead of taking
    every known identity as a duplicate. ``validity_s(i)``: the DENM's own validityDuration.
    ``unsupported``: DENM frames skipped as not ours (other causes, events off the road).
    ``terminations``: the DENMs that terminate their actionID (EN 302 637-3 isCancellation /
    isNegation), kept apart from the messages: ``(identity, decoded)``, judged by
    ``termination_verdict`` (as ``compare``) and never stored (``obu/core/store.py``).
    """

    sender_id: int
    sender_carriageway: int
    sender_x_m: float
    sender_t_s: float
    ids: tuple[int, ...]
    _records: tuple[bytes, ...]
    _decoded: tuple[_Decoded, ...]
    _wire: DenmWire = field(compare=False, repr=False)
    unsupported: int = 0
    sender_frame: bytes = b""  # the secured sender frame's bytes (b"": the sender frame is unsigned)
    summary_digest: bytes = b""
    terminations: tuple[tuple[int, _Decoded], ...] = ()
    _idset: list[frozenset[int]] = field(default_factory=list, compare=False, repr=False)
    _index: list[dict[int, int]] = field(default_factory=list, compare=False, repr=False)
    _recset: list[frozenset[bytes]] = field(default_factory=list, compare=False, repr=False)
    # the GN frame inside the secured sender frame, as decoded here (the verify service checks it
    # against the signed header instead of decoding the same bytes again; None: unsigned)
    sender_inner: gn.GnFrame | None = field(default=None, compare=False, repr=False)

    den_semantics = True

    def __len__(self) -> int:
        return len(self.ids)

    def record(self, i: int) -> bytes:
        return self._records[i]

    def info(self, i: int) -> _Decoded:
        return self._decoded[i]

    def subset(self, keep: Sequence[int], *, terminations: bool = True) -> DenmBroadcastView:
        """The same broadcast with only the message frames at positions ``keep`` (and without its
        terminations when ``terminations`` is false)."""
        return DenmBroadcastView(self.sender_id, self.sender_carriageway, self.sender_x_m, self.sender_t_s,
                                 tuple(self.ids[i] for i in keep), tuple(self._records[i] for i in keep),
                                 tuple(self._decoded[i] for i in keep), self._wire, self.unsupported,
                                 self.sender_frame, self.summary_digest,
                                 self.terminations if terminations else (), sender_inner=self.sender_inner)

    def block_key(self) -> tuple[tuple[bytes, ...], int]:
        """What the gate's judgement of the message frames depends on besides the time and the
        trust anchors (``obu.core.shared_checks.BlockMemo``): the frames and the terminations' count."""
        return self._records, len(self.terminations)

    def message(self, i: int) -> JamFrontMessage:
        return self._decoded[i].message

    def validity_s(self, i: int) -> float:
        return self._decoded[i].validity_s

    def idset(self) -> frozenset[int]:
        if not self._idset:
            self._idset.append(frozenset(self.ids))
        return self._idset[0]

    def recset(self) -> frozenset[bytes]:
        if not self._recset:
            self._recset.append(frozenset(self._records))
        return self._recset[0]

    def index_of(self) -> dict[int, int]:
        if not self._index:
            self._index.append(first_index(self.ids))
        return self._index[0]

    def compare(self, i: int, stored_record: bytes) -> int:
        """+1 if DENM i is newer than the stored one of its actionID (EN 302 637-3: a later
        referenceTime, detectionTime not earlier), 0 if a repetition (same referenceTime and
        detectionTime), -1 if older (then it is ignored)."""
        return self._newer(self._decoded[i], stored_record)

    def termination_verdict(self, k: int, stored_record: bytes) -> int:
        """``compare`` for termination k against the stored DENM of its actionID."""
        return self._newer(self.terminations[k][1], stored_record)

    def _newer(self, new: _Decoded, stored_record: bytes) -> int:
        try:
            old = self._wire.frame_info(stored_record)
        except PacketError:
            return 1  # the stored record no longer decodes here: take the new one
        if new.reference_its_ms < old.reference_its_ms or new.detection_its_ms < old.detection_its_ms:
            return -1
        if new.reference_its_ms == old.reference_its_ms and new.detection_its_ms == old.detection_its_ms:
            return 0
        return 1


class DenmWire:
    """ETSI DENMs in GN frames on one road (``geometry``) and time base (``timebase``)."""

    name = "denm"
    seq_modulus = DENM_SEQ_MODULUS
    view_types: tuple[type, ...] = (DenmBroadcastView,)

    def __init__(self, geometry: RoadGeometry, timebase: TimeBase, max_offset_m: float = 25.0,
                 validity_s: int = dn.DEFAULT_VALIDITY_S) -> None:
        self.geometry = geometry
        self.timebase = timebase
        self.max_offset_m = max_offset_m
        self.validity_s = validity_s
        # frame bytes -> its decoding, or the error (class, text) it raises (a fresh one each time),
        # kept while heard within a DENM's validity (obu/core/agecache.py) on the clock of the
        # broadcasts decoded (their senders' GN timestamps, ms): an attacker's clock ahead of it
        # only delays the pruning (the count bound stays)
        self._frames: AgeCache[bytes, _Decoded | tuple[type[PacketError | dn.DenmError], str]] = AgeCache(
            max(validity_s, 1) * 1000, _FRAME_CACHE_LIMIT)
        self._now_ms = 0
        # sender station -> the road piece its last broadcast matched on: the next one is searched
        # from there (``RoadGeometry.match_near``, the same result as a search of the whole road);
        # cleared when full, since a station id is whatever a frame claims
        self._sender_piece: dict[int, int] = {}
        self._blocks = BlockCache()  # the message frames of a broadcast, once per distinct block

    # ------------------------------------------------------------------ sending
    def _lpv(self, station_id: int, state: OwnState) -> gn.LongPositionVector:
        p = self.geometry.position(state.x_m, state.carriageway)
        speed = min(state.v_mps, _MAX_SPEED_CM_S / 100.0)
        return gn.position_vector(station_id, self.timebase.its_ms(state.t_s), p.lat_deg, p.lon_deg,
                                  speed, p.heading_deg)

    def _e7(self, x_m: float, carriageway: int) -> tuple[int, int, int]:
        p = self.geometry.position(x_m, carriageway)
        return round(p.lat_deg * 1e7), round(p.lon_deg * 1e7), round(p.heading_deg * 10.0) % 3600

    def trace(self, t_s: float, lat_e7: int, lon_e7: int,
              history: Sequence[tuple[int, float, int]]) -> tuple[dn.PathPoint, ...]:
        """The path history before an event at ``t_s``: ``history`` is ``(t_ms, x_m, carriageway)``
        oldest first; points at least 10 ms and at most HISTORY_MAX_AGE_S before, newest first."""
        t_ms = round(t_s * 1000.0)
        its_ms = self.timebase.its_ms(t_s)
        pts = []
        for h_ms, x_m, cw in reversed(history):
            if not 10 <= t_ms - h_ms <= HISTORY_MAX_AGE_S * 1000.0:
                continue
            lat, lon, _ = self._e7(x_m, cw)
            pts.append((lat, lon, self.timebase.its_ms(h_ms / 1000.0)))
        try:
            return dn.trace_from_history(lat_e7, lon_e7, its_ms, pts)
        except dn.DenmError:
            return ()  # a history that does not fit a PathHistory (a jump): no trace

    def own_record(self, station_id: int, msg: JamFrontMessage, state: OwnState,
                   history: Sequence[tuple[int, float, int]],
                   signer: Any = None) -> tuple[bytes, JamFrontMessage]:
        """The originator's GBC frame of the DENM of ``msg``, and the message as every receiver
        will read it from those bytes (so the originator holds the same values as the others).
        With a ``signer`` (``obu.wire.secsigner.FrameSigner``) the frame is signed here, once."""
        lat, lon, heading = self._e7(msg.x_m, msg.carriageway)
        its_ms = self.timebase.its_ms(msg.t_s)
        d = dn.JamFrontDenm(station_id, msg.seq, FrontType(msg.front), its_ms, its_ms, lat, lon,
                            heading, self.trace(msg.t_s, lat, lon, history), self.validity_s)
        area = gn.Area(lat, lon, 5000)  # the relevance area: lessThan5km around the event
        gn_frame = gn.denm_frame(self._lpv(station_id, state), msg.seq, area, dn.encode_denm(d),
                                 lifetime_seconds=float(min(self.validity_s, _MAX_LIFETIME_S)))
        if signer is None:
            frame = gn.encode_frame(gn_frame)
        else:
            frame = signer.message(gn_frame, self.timebase.time64_us(msg.t_s))
        return frame, self.frame_info(frame).message

    def block(self, records: Sequence[bytes]) -> bytes:
        return b"".join(_LEN.pack(len(r)) + r for r in records)

    @staticmethod
    def frames_digest(records: Sequence[bytes]) -> bytes:
        """The sender summary's digest over these message frames (obu/wire/broadcast.py)."""
        return bc.summary_of(records, True).digest

    def broadcast(self, station_id: int, state: OwnState, block: bytes, n: int, signer: Any = None,
                  digest: bytes = b"", with_certificate: bool = True,
                  requests: Sequence[bytes] = ()) -> bytes:
        """The broadcast of ``block`` (``n`` frames); with a ``signer`` its sender frame carries
        ``digest`` (``frames_digest``) and is signed with the certificate or its digest as signer."""
        summary = bc.encode_summary(bc.SenderSummary(n, digest))
        sender_gn = gn.sender_frame(self._lpv(station_id, state), summary)
        if signer is None:
            sender = gn.encode_frame(sender_gn)
        else:
            sender = signer.sender(sender_gn, self.timebase.time64_us(state.t_s), with_certificate, requests)
        return _GN_HEADER.pack(bc.MAGIC, bc.VERSION, n + 1) + _LEN.pack(len(sender)) + sender + block

    # ------------------------------------------------------------------ receiving
    def frame_info(self, frame: bytes) -> _Decoded:
        """One message frame decoded and map-matched, once per distinct frame (cached);
        ``UnsupportedDenmError`` for a DENM that is not ours, else ``BroadcastDecodeError``."""
        hit = self._frames.get(frame, self._now_ms)
        if hit is None:
            hit = self._decode_frame(frame)
            self._frames.put(frame, hit, self._now_ms)
        if isinstance(hit, tuple):
            raise hit[0](hit[1])
        return hit

    def _decode_frame(self, frame: bytes) -> _Decoded | tuple[type[PacketError | dn.DenmError], str]:
        bad = BroadcastDecodeError
        try:
            f = gn.decode_frame(frame)
        except gn.GeoNetError as exc:
            return bad, f"message frame: {exc}"
        secured = isinstance(f, gn.SecuredFrame)
        if secured:
            try:
                f = _unwrap(f)
            except gn.GeoNetError as exc:
                return bad, f"secured message frame: {exc}"
        if not f.header_type.is_gbc or f.btp_port != gn.BTP_PORT_DENM:
            return bad, f"message frame is no GBC to BTP port {gn.BTP_PORT_DENM}"
        try:
            d = dn.decode_denm(f.payload)
        except dn.UnsupportedDenmError as exc:
            return dn.UnsupportedDenmError, str(exc)
        except dn.DenmError as exc:
            return bad, f"DENM: {exc}"
        m = self.geometry.match(d.latitude_e7 / 1e7, d.longitude_e7 / 1e7, d.heading_ddeg / 10.0,
                                max_distance_m=self.max_offset_m)
        if isinstance(m, MapRefusal):
            return dn.UnsupportedDenmError, f"event position not on the road: {m.reason}: {m.detail}"
        msg = JamFrontMessage(d.origin_station_id, d.sequence_number, d.front, m.carriageway, m.s_m,
                              self.timebase.t_s(d.detection_time_its_ms))
        return _Decoded(key_id(d.origin_station_id, d.sequence_number), msg, d.reference_time_its_ms,
                        d.detection_time_its_ms, float(d.validity_duration_s),
                        (d.latitude_e7, d.longitude_e7),
                        (f.source.lat_e7deg, f.source.lon_e7deg), dn.CAUSE_BY_FRONT[d.front][0], secured,
                        tuple(p for p in dn.history_from_trace(d) if p[2] is not None),  # type: ignore[misc]
                        d.termination is not None)

    def decode(self, data: bytes) -> DenmBroadcastView:
        """A broadcast (sender frame + message frames) as a view; raises BroadcastDecodeError (a
        PacketError) and nothing else on a defect (message frames that are no DENM of ours are
        skipped and counted in ``unsupported``). The message frames of a block seen before come
        from the block cache (``obu/wire/denm_blocks.py``), with the same result."""
        fast = self._blocks.split(data)
        key = block = None
        if fast is not None:
            key = self._blocks.key(fast[1])
            block = self._blocks.get(key, fast[2] - 1, self._now_ms)
        try:
            frames = (fast[0],) if block is not None else bc.split_frames(data)  # type: ignore[index]
            sender = gn.decode_frame(frames[0])
            sender_frame = b""
            if isinstance(sender, gn.SecuredFrame):
                sender, sender_frame = _unwrap(sender), frames[0]
        except gn.GeoNetError as exc:
            raise BroadcastDecodeError(f"broadcast: {exc}") from exc
        if not isinstance(sender, gn.GnFrame) or sender.header_type is not gn.HeaderType.SHB \
                or sender.btp_port != gn.BTP_PORT_SENDER_SUMMARY:
            raise BroadcastDecodeError("frame 0 is not an SHB sender frame")
        try:
            summary = bc.decode_summary(sender.payload)
        except gn.GeoNetError as exc:
            raise BroadcastDecodeError(f"sender summary: {exc}") from exc
        messages = block.frames if block is not None else frames[1:]
        if summary.n_messages != len(messages):
            raise BroadcastDecodeError(f"sender summary counts {summary.n_messages} message frames, "
                                       f"the broadcast has {len(messages)}")
        digest = block.digest if block is not None else None
        if summary.digest:
            if digest is None:
                digest = bc.summary_of(messages, True).digest
            if digest != summary.digest:
                raise BroadcastDecodeError("sender summary digest does not match the message frames")
        src = sender.source
        pieces = self._sender_piece
        m, piece = self.geometry.match_near(src.lat_e7deg / 1e7, src.lon_e7deg / 1e7, src.heading_ddeg / 10.0,
                                            pieces.get(src.station_id), max_distance_m=self.max_offset_m)
        if piece is not None:
            if len(pieces) >= _SENDER_PIECES_LIMIT and src.station_id not in pieces:
                pieces.clear()
            pieces[src.station_id] = piece
        if isinstance(m, MapRefusal):
            raise BroadcastDecodeError(f"sender position: {m.reason}: {m.detail}")
        t_ms = (src.timestamp_ms - self.timebase.start_its_ms) % GN_TST_MODULUS
        self._now_ms = t_ms
        if block is None:
            block = self._messages(messages, digest)
            if key is not None:
                self._blocks.put(key, block, t_ms)
        return DenmBroadcastView(src.station_id, m.carriageway, m.s_m, t_ms / 1000.0,
                                 tuple(d.ident for d in block.decoded), block.records, block.decoded, self,
                                 block.unsupported, sender_frame, summary.digest, block.terminations,
                                 sender_inner=sender if sender_frame else None)

    def _messages(self, messages: Sequence[bytes], digest: bytes | None) -> Block:
        """The message frames decoded (``frame_info``), their frames interned."""
        messages = tuple(map(self._blocks.intern, messages))
        records, decoded, terminations = [], [], []
        unsupported = 0
        for frame in messages:
            try:
                info = self.frame_info(frame)
            except dn.UnsupportedDenmError:
                unsupported += 1
                continue
            if info.terminates:
                terminations.append((info.ident, info))
                continue
            records.append(frame)
            decoded.append(info)
        if digest is None:
            digest = bc.summary_of(messages, True).digest
        return Block(messages, digest, tuple(records), tuple(decoded), tuple(terminations), unsupported)


def _unwrap(f: gn.SecuredFrame) -> gn.GnFrame:
    """The GN frame inside a secured one, read without verifying anything and without the ASN.1
    decoder (the receiver's verify service parses and checks it strictly, if the frame gets that
    far); GeoNetError when the secured packet is none of this profile."""
    try:
        payload = payload_of(f.secured)
    except SecuredError as exc:
        raise gn.GeoNetError(f"secured packet: {exc}") from exc
    return gn.decode_inner(payload, f.lifetime_code, f.remaining_hop_limit)


@functools.lru_cache(maxsize=16)
def _denm_wire(geometry: RoadGeometry, start_utc: str, max_offset_m: float, validity_s: int) -> DenmWire:
    return DenmWire(geometry, TimeBase.from_utc(start_utc), max_offset_m, validity_s)


def denm_wire_of(config: ObuConfig) -> DenmWire:
    """The denm format of a config: its road (``[map]``), time base (``[time] start_utc``),
    map-matching bound (``[map] max_offset_m``) and DENM validity (``[ivc] max_age_s``)."""
    validity = min(max(round(config.max_age_s), 0), dn.MAX_VALIDITY_S)
    return _denm_wire(geometry_of(config), config.start_utc, config.map_max_offset_m, validity)


__all__ = ["DENM_SEQ_MODULUS", "DenmBroadcastView", "DenmWire", "denm_wire_of"]
