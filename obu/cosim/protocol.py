"""The zenoh key space and the co-simulation protocol (pure; both ``obu`` and ``simbridge`` import it).

Key space
---------
``ivc/<road>/<carriageway>/<cell>/<station>``
    One IVC broadcast packet (payload: ``obu/wire/packet.py`` bytes) of ``station``, published once per
    communication cycle on the cell of the sender's own GNSS position,
    ``cell = floor(x_m / cell_m)`` with ``cell_m`` = the broadcast range. A receiver subscribes to
    ``ivc/<road>/*/<cell>/*`` for every cell that can hold a sender within range (plus a margin, see
    ``CellPlanner``). The radio only delivers; the OBU core applies the range rule.
``cosim/<run>/up/<host>``
    Everything a host (an ``obu run`` process or an ``obu fleet`` process) tells simbridge:
    ``Hello``, ``Ready``, ``StepAck``, ``CloseAck``, ``Bye``. One key per host, so zenoh's
    per-publisher ordering keeps them in the order they were sent.
``cosim/<run>/down/<host>``
    Everything simbridge tells one host: ``Assign``, ``Release``, ``CycleClose``, ``Shutdown``.

Lockstep, one step at simulated time t (integer ms on the GNSS time CAN frame)
---------------------------------------------------------------------------------
1. simbridge writes the step's CAN frames to every equipped vehicle's bus, GnssTime last.
2. A host, on GnssTime of a station: ``core.on_sample(t)``; if ``core.cycle_due(t)``:
   ``core.on_cycle(t)`` and publish the packet on its ``ivc`` key (zenoh attachment: the cycle
   time, ``cycle_tag``). It updates its ``ivc``
   subscriptions for its new position *before* it acks (so the router knows them before any later
   packet is published), then, **at a barrier step only** (``ack_due``: the cycle steps and the
   step before each), sends ``StepAck(t, [(station, key or "")...])``. Other steps are not acked:
   simbridge sends the next step's frames at once and the hosts work through them in their own
   time (the frames carry simulated time; nothing an OBU computes depends on wall time).
3. At a barrier step simbridge waits for the acks of every station sent the step's frames. If t
   is a cycle step, it sends every host a ``CycleClose(t, [(station, key)...])`` listing who
   published and on which key.
4. A host waits until it holds the packet of every listed publisher whose key lies in a cell it
   had subscribed to *before* step t (only those are surely routed to it; a cell added while
   processing step t may or may not have been in place when the sender published; by the
   ``CellPlanner`` margin it cannot hold a sender in range). The ack of the step before t (a
   barrier step) is what makes those subscriptions known to the router before anyone publishes.
   zenoh orders per publisher, not globally, so simbridge having A's ack says nothing about B
   having A's packet. Then it hands
   the cycle's packets (tag t, or untagged) to the cores in ascending sender id
   (``obu.io.reception.route``, then ``core.on_packet_decoded``) and sends
   ``CloseAck(t, missing)``; packets of an earlier cycle that arrive late are dropped and
   counted, never delivered a cycle late.
5. Only when all close acks are in does simbridge start the next step.
A station whose vehicle left gets ``Release(station, last_t_ms)``: its host first reads the
station's frames up to the step ``last_t_ms`` (they may still be queued: that step may not have
been a barrier), closes it and answers ``Released``; simbridge reads the OBU's output bus after
that. Every wait has a timeout; a timeout is a logged, counted fault (``missing`` lists what did not
arrive), never a hang.

Process lifetime
----------------
A host starts, connects to the router (a zenoh session in router mode inside simbridge) and sends
``Hello``. simbridge keeps a few warm hosts; when an equipped vehicle enters it sends ``Assign``
(station, CAN channel, the output CAN channel the OBU writes on, event-log path, OBU config tree,
seed, the step) and waits for ``Ready``; when the vehicle leaves it sends ``Release`` and waits
for ``Released`` (the host closes the station's buses and log and is free for the next vehicle),
then, without ``recycle_hosts``, ``Shutdown`` (the host exits).

All messages are msgpack arrays ``[PROTOCOL_VERSION, kind, *fields]``; ``decode`` validates the
shape and types and raises ``ProtocolError`` on anything else. On the control keys each one
travels sealed with its host's own key (``obu/cosim/control_seal.py``: nonce, seq, body, tag).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar

import msgpack

from obu.wire.keyspace import IvcKeyMemo, ProtocolError, parse_ivc_key

# 2: CloseAck.dropped; 3: every message sealed (obu/cosim/control_seal.py); 4: Assign.can_in_writer;
# 5: Ready.can_out_writer
PROTOCOL_VERSION = 5

# ---------------------------------------------------------------------------------------------
# control messages


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


_CHECKS: dict[str, Any] = {
    "int": _is_int,
    "str": lambda v: isinstance(v, str),
    "bool": lambda v: isinstance(v, bool),
    "float": lambda v: isinstance(v, float | int) and not isinstance(v, bool),
    "dict": lambda v: isinstance(v, dict),
    "bytes": lambda v: isinstance(v, bytes),
    "pairs": lambda v: isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 2 and _is_int(p[0]) and isinstance(p[1], str) for p in v),
    "ints": lambda v: isinstance(v, list) and all(_is_int(i) for i in v),
    "int_pairs": lambda v: isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 2 and _is_int(p[0]) and _is_int(p[1]) for p in v),
}

_KINDS: dict[str, type[Message]] = {}


class Message:
    """Base of the control messages: positional msgpack encoding, typed decoding."""

    KIND: ClassVar[str] = ""
    TYPES: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        _KINDS[cls.KIND] = cls

    def encode(self) -> bytes:
        values = []
        for name in _field_names(type(self)):
            v = getattr(self, name)
            if isinstance(v, tuple):  # tuples of pairs go over the wire as lists
                v = [list(p) if isinstance(p, tuple) else p for p in v]
            values.append(v)
        return msgpack.packb([PROTOCOL_VERSION, self.KIND, *values], use_bin_type=True)


_NAMES: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    """A message class's field names, looked up once (``dataclasses.fields`` per call is slow)."""
    names = _NAMES.get(cls)
    if names is None:
        names = _NAMES[cls] = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
    return names


def decode(data: bytes) -> Message:
    """Decode one control message; anything malformed raises ``ProtocolError``."""
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise ProtocolError(f"not msgpack: {exc}") from exc
    if not isinstance(obj, list) or len(obj) < 2:
        raise ProtocolError("not a protocol message (expected [version, kind, ...])")
    version, kind, *values = obj
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {version!r}, expected {PROTOCOL_VERSION}")
    cls = _KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ProtocolError(f"unknown message kind {kind!r}")
    names = _field_names(cls)
    if len(values) != len(names):
        raise ProtocolError(f"{kind}: {len(values)} fields, expected {len(names)}")
    for i, (name, typ, v) in enumerate(zip(names, cls.TYPES, values, strict=True)):
        if not _CHECKS[typ](v):
            raise ProtocolError(f"{kind}.{name} = {v!r} is not {typ}")
        if typ in ("pairs", "int_pairs"):
            values[i] = tuple(tuple(p) for p in v)
        elif typ == "ints":
            values[i] = tuple(v)
        elif typ == "float":
            values[i] = float(v)
    return cls(*values)


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """host -> bridge: I am up and connected (sent once after the session opens)."""

    KIND: ClassVar[str] = "hello"
    TYPES: ClassVar[tuple[str, ...]] = ("str", "int", "int", "bytes")
    host: str
    pid: int
    capacity: int  # how many stations this host can take (1 for ``obu run``)
    # a host that joined (maybe on another machine): its X25519 public key, to which simbridge
    # seals the credentials of its assignments (obu/cosim/credbox.py; b"": none)
    box_key: bytes = b""


@dataclass(frozen=True, slots=True)
class Assign(Message):
    """bridge -> host: from now on you are ``station`` on this CAN channel."""

    KIND: ClassVar[str] = "assign"
    TYPES: ClassVar[tuple[str, ...]] = ("int", "str", "str", "int", "str", "int", "str", "dict", "int",
                                        "float", "str", "bytes", "int", "bytes")
    station: int
    can_interface: str
    can_channel: str
    can_port: int
    # the bus the OBU writes its output frames on ("" = none: on the input bus, as in a car)
    can_out_channel: str
    can_out_port: int
    events_path: str
    obu_tree: dict  # OBU config tree (as in config/obu.toml), validated by the host
    seed: int
    # where the vehicle enters: the radio subscribes there before Ready, so that a packet of the
    # very first step cannot be missed (NaN: unknown, subscribe at the first sample)
    x_hint_m: float
    # a signed run: the file with this OBU's credentials (ticket, key, trust anchors), readable
    # only by this machine's run user, to be read once and unlinked ("": unsigned; docs/cosim.md)
    credentials_path: str = ""
    # a signed run's credentials for a joined host: sealed to the key of its Hello (credbox.seal;
    # only that host can open them), instead of a file
    credentials_box: bytes = b""
    # the lockstep's step in ms: the station acks only the steps ``ack_due`` names (0: every step)
    step_ms: int = 0
    # zenoh CAN: the vehicle's input bus as its one writer (``ZenohCanBus.writer``: its id and
    # last seq): the OBU's bus takes only what simbridge sends from now on (b"": another bus)
    can_in_writer: bytes = b""


@dataclass(frozen=True, slots=True)
class Revoke(Message):
    """bridge -> host: a new revocation list signed by the root (``obu.wire.crl``), public data,
    for every station to check and apply from now on (before this step's cycle close)."""

    KIND: ClassVar[str] = "revoke"
    TYPES: ClassVar[tuple[str, ...]] = ("bytes",)
    crl: bytes


@dataclass(frozen=True, slots=True)
class Ready(Message):
    """host -> bridge: the assigned station's bus, core and log are open (or why not)."""

    KIND: ClassVar[str] = "ready"
    TYPES: ClassVar[tuple[str, ...]] = ("str", "int", "bool", "str", "bytes")
    host: str
    station: int
    ok: bool
    error: str
    # zenoh CAN: the OBU's output bus as its one writer (``ZenohCanBus.writer``): simbridge takes
    # the vehicle's output frames from it alone from now on (b"": another bus)
    can_out_writer: bytes = b""


@dataclass(frozen=True, slots=True)
class Release(Message):
    """bridge -> host: the vehicle left; read the station's frames up to step ``last_t_ms`` (-1:
    none was sent), close its bus and log, answer ``Released``."""

    KIND: ClassVar[str] = "release"
    TYPES: ClassVar[tuple[str, ...]] = ("int", "int")
    station: int
    last_t_ms: int = -1


@dataclass(frozen=True, slots=True)
class Released(Message):
    """host -> bridge: the station read its frames (``last_t_ms`` is the last step it read, -1:
    none) and is closed: everything it wrote is on its output bus."""

    KIND: ClassVar[str] = "released"
    TYPES: ClassVar[tuple[str, ...]] = ("str", "int", "int")
    host: str
    station: int
    last_t_ms: int


@dataclass(frozen=True, slots=True)
class StepAck(Message):
    """host -> bridge: these stations processed step ``t_ms``; ``key`` is the ivc key published on
    ("" if the step was not a cycle for that station)."""

    KIND: ClassVar[str] = "step_ack"
    TYPES: ClassVar[tuple[str, ...]] = ("str", "int", "pairs")
    host: str
    t_ms: int
    stations: tuple[tuple[int, str], ...]


@dataclass(frozen=True, slots=True)
class CycleClose(Message):
    """bridge -> host: cycle ``t_ms`` is complete on the bridge side; these (station, key) published."""

    KIND: ClassVar[str] = "close"
    TYPES: ClassVar[tuple[str, ...]] = ("int", "pairs")
    t_ms: int
    publishers: tuple[tuple[int, str], ...]


@dataclass(frozen=True, slots=True)
class CloseAck(Message):
    """host -> bridge: the cycle's packets were fed to the cores. ``missing`` lists
    (receiver, sender) pairs that timed out; since the host's last CloseAck, ``bad_keys`` samples
    came on malformed keys and ``dropped`` packets were dropped by the radios (late, tagged too far
    ahead, or beyond the buffer's bound: ``obu.io.reception.CycleBuffer``)."""

    KIND: ClassVar[str] = "close_ack"
    TYPES: ClassVar[tuple[str, ...]] = ("str", "int", "int_pairs", "int", "int")
    host: str
    t_ms: int
    missing: tuple[tuple[int, int], ...]
    bad_keys: int
    dropped: int = 0


@dataclass(frozen=True, slots=True)
class Shutdown(Message):
    """bridge -> host: the run is over; release everything and exit."""

    KIND: ClassVar[str] = "shutdown"
    TYPES: ClassVar[tuple[str, ...]] = ("str",)
    reason: str


@dataclass(frozen=True, slots=True)
class Bye(Message):
    """host -> bridge: I am exiting (after Shutdown, or on a fatal error)."""

    KIND: ClassVar[str] = "bye"
    TYPES: ClassVar[tuple[str, ...]] = ("str", "str")
    host: str
    reason: str


# ---------------------------------------------------------------------------------------------
# which steps are acked


def ack_due(t_ms: int, step_ms: int, cycle_ms: int) -> bool:
    """Whether step ``t_ms`` is a barrier step, acked by every station and waited for by simbridge:
    a cycle step (a point of the cycle grid ``k * cycle_ms`` in (t - step, t], where
    ``ObuCore.cycle_due`` fires) or the step before one (a grid point in (t, t + step]: the
    receivers' subscriptions for that step's positions must be in place before anyone publishes).
    ``step_ms`` or ``cycle_ms`` <= 0: every step."""
    if step_ms <= 0 or cycle_ms <= 0:
        return True
    # grid points in (a, b] = floor(b / c) - floor(a / c)
    return (t_ms + step_ms) // cycle_ms > (t_ms - step_ms) // cycle_ms


# ---------------------------------------------------------------------------------------------
# what a receiver waits for at a cycle close (the buffering is obu/io/reception.py)


def expected_senders(close: CycleClose, road: str, cells: frozenset[int] | set[int] | None,
                     self_station: int | None, keys: IvcKeyMemo | None = None) -> set[int]:
    """Publishers of a close whose packet a receiver subscribed to ``cells`` must wait for
    (``cells`` None: every publisher on ``road``). A station does not hear itself. ``keys``: the
    caller's memo of parsed keys (a host parses every publisher's key at every close)."""
    out = set()
    for station, key in close.publishers:
        if station == self_station:
            continue
        try:
            k = parse_ivc_key(key) if keys is None else keys.parse(key, close.t_ms)
        except ProtocolError:
            continue
        if k.road == road and (cells is None or k.cell in cells):
            out.add(station)
    return out
