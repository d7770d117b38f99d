"""Core event records: the OBU's event log, one deterministic JSON line per event (pure).

Every event has a ``kind`` and a ``t_s`` (the GNSS time the core was given; never wall-clock).
``to_json()`` gives one line with sorted keys and ``repr``-exact floats, so identical inputs in
any run mode give byte-identical logs; ``event_from_json(line)`` reads it back for analysis.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from typing import Any, ClassVar


class _EventBase:
    __slots__ = ()
    kind: ClassVar[str]

    def to_json(self) -> str:
        """One deterministic line: sorted keys, compact, floats as ``repr`` (shortest exact)."""
        return to_json(self)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class Detection(_EventBase):
    """The own vehicle detected a front (or crossed the dummy position) and created a message."""

    kind: ClassVar[str] = "detection"
    t_s: float
    origin_id: int
    seq: int
    front: int  # FrontType value
    carriageway: int
    x_m: float
    v_mps: float
    v_ema_mps: float | None  # None for DUMMY messages


@dataclass(frozen=True, slots=True)
class Sent(_EventBase):
    """A packet was built for broadcast at a communication cycle."""

    kind: ClassVar[str] = "sent"
    t_s: float
    n_messages: int
    n_bytes: int


@dataclass(frozen=True, slots=True)
class Received(_EventBase):
    """A packet passed the range, loss and direction rules; ``n_new`` messages were stored."""

    kind: ClassVar[str] = "received"
    t_s: float
    sender_id: int
    sender_x_m: float
    n_messages: int
    n_new: int


@dataclass(frozen=True, slots=True)
class Rejected(_EventBase):
    """An input was refused as malformed (a packet that failed decoding, a broken sample)."""

    kind: ClassVar[str] = "rejected"
    t_s: float
    reason: str


@dataclass(frozen=True, slots=True)
class Dropped(_EventBase):
    """A stored message was removed: ``expired``, ``passed``, ``capacity`` or ``terminated``."""

    kind: ClassVar[str] = "dropped"
    t_s: float
    reason: str
    origin_id: int
    seq: int


@dataclass(frozen=True, slots=True)
class Prediction(_EventBase):
    """One jam-front prediction made at ``t_s`` from ``n`` messages (``keys``).

    The predicted front line is X(t) = x_ref_m + c_mps * (t - t_ref_s) (road coordinate), so
    the paper's error e(t_pr) = x(t_fr) - X(t_fr) can be computed after the run.
    ``gap_m``: distance from the own position to the front line now, in the driving
    direction (negative: the front is behind). ``d_hat_m``/``t_hat_s``: distance and time
    until the vehicle meets the front (``x_meet_m`` where), None if it will not meet it.
    ``front_id``/``position_sd_m``: the tracked front's persistent id and the sd of its position
    where the vehicle meets it (``[predictor] method = "tracking"``); None for the paper's method,
    and then not written to the log (logs of the paper's method stay as they were).
    ``used``: the content ``(t_s, x_m)`` of each message of ``keys`` as the core held it (same
    order), so that an analysis can tell a prediction from honest messages from one resting on a
    forged or altered message with an honest identity (docs/v2x.md, "The attacker scenario");
    None (absent from the line) only for predictions not made by ``ObuCore``.
    """

    kind: ClassVar[str] = "prediction"
    t_s: float
    front: int  # FrontType value
    x_ref_m: float
    t_ref_s: float
    c_mps: float
    n: int
    keys: tuple[tuple[int, int], ...]
    x_m: float
    v_mps: float
    carriageway: int
    gap_m: float
    d_hat_m: float | None
    t_hat_s: float | None
    x_meet_m: float | None
    front_id: int | None = None
    position_sd_m: float | None = None
    used: tuple[tuple[float, float], ...] | None = None

    def front_x_m(self, t_s: float) -> float:
        """The predicted front position X(t) at time ``t_s``."""
        return self.x_ref_m + self.c_mps * (t_s - self.t_ref_s)


@dataclass(frozen=True, slots=True)
class Fault(_EventBase):
    """The input became invalid (``stale`` True) or valid again (False)."""

    kind: ClassVar[str] = "fault"
    t_s: float
    stale: bool


@dataclass(frozen=True, slots=True)
class WarningChange(_EventBase):
    """A JamWarning changed state (``active``, ``cleared``, ``none``; obu/core/warning.py)."""

    kind: ClassVar[str] = "warning"
    t_s: float
    front: int  # FrontType value
    front_id: int
    state: str
    reason: str


Event = Detection | Sent | Received | Rejected | Dropped | Prediction | Fault | WarningChange
EVENT_TYPES: dict[str, type] = {cls.kind: cls for cls in (Detection, Sent, Received, Rejected, Dropped,
                                                            Prediction, Fault, WarningChange)}


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}  # per event class (dataclasses.fields per call is slow)


def _fields_dict(event: Event) -> dict[str, Any]:
    names = _FIELD_NAMES.get(type(event))
    if names is None:
        names = _FIELD_NAMES[type(event)] = tuple(f.name for f in fields(event))
    d: dict[str, Any] = {name: getattr(event, name) for name in names}
    d["kind"] = event.kind
    if type(event) is Prediction:
        for name in _OPTIONAL_PREDICTION_FIELDS:
            if d[name] is None:
                del d[name]
    return d


_OPTIONAL_PREDICTION_FIELDS = ("front_id", "position_sd_m", "used")  # absent from a line when None


def event_to_dict(event: Event) -> dict[str, Any]:
    """The event as plain data (a Prediction's keys as lists of [origin_id, seq])."""
    d = _fields_dict(event)
    if isinstance(event, Prediction):
        d["keys"] = [list(k) for k in event.keys]
        if event.used is not None:
            d["used"] = [list(u) for u in event.used]
    return d


def to_json(event: Event) -> str:
    """One deterministic line: sorted keys, compact, floats as ``repr`` (shortest exact)."""
    kind = type(event)
    # the events of every received packet and every cycle, written directly: the same bytes as json.dumps
    # (tests), used only for plain ints and finite floats; anything else takes the general path
    if kind is Received:
        t, x = event.t_s, event.sender_x_m  # type: ignore[union-attr]
        ints = (event.n_messages, event.n_new, event.sender_id)  # type: ignore[union-attr]
        if (type(t) is float and type(x) is float and -_INF < t < _INF and -_INF < x < _INF
                and all(type(i) is int for i in ints)):
            return (f'{{"kind":"received","n_messages":{ints[0]},"n_new":{ints[1]},'
                    f'"sender_id":{ints[2]},"sender_x_m":{x!r},"t_s":{t!r}}}')
    elif kind is Sent:
        t, n, b = event.t_s, event.n_messages, event.n_bytes  # type: ignore[union-attr]
        if type(t) is float and -_INF < t < _INF and type(n) is int and type(b) is int:
            return f'{{"kind":"sent","n_bytes":{b},"n_messages":{n},"t_s":{t!r}}}'
    elif kind is Dropped:
        t = event.t_s  # type: ignore[union-attr]
        o, q, r = event.origin_id, event.seq, event.reason  # type: ignore[union-attr]
        if type(t) is float and -_INF < t < _INF and type(o) is int and type(q) is int and r in _PLAIN:
            return f'{{"kind":"dropped","origin_id":{o},"reason":"{r}","seq":{q},"t_s":{t!r}}}'
    elif kind is Prediction:
        line = _prediction_json(event)  # type: ignore[arg-type]
        if line is not None:
            return line
    # (tuples encode as JSON arrays: a Prediction's keys need no conversion to lists)
    return json.dumps(_fields_dict(event), sort_keys=True, separators=(",", ":"), allow_nan=False)


# the JSON of (origin_id, seq) and (t_s, x_m) pairs written before: a prediction's keys and used
# repeat those of the stored messages, cycle after cycle and in every core of a process
_KEY_JSON: dict[tuple[int, int], str] = {}
_USED_JSON: dict[tuple[float, float], str] = {}
_PAIRS_LIMIT = 16_384  # pairs kept per table (then it starts again; about 2 MB)


def _pairs_json(pairs: object, kind: type, memo: dict[Any, str]) -> str | None:
    """A tuple or list of pairs of plain ``kind`` (int, or finite float) as json.dumps writes it,
    or None for anything else. A float pair with a zero is written each time (0.0 == -0.0: a
    table would mix them up); the types are checked before the table (1 == 1.0 == True)."""
    if type(pairs) is not tuple and type(pairs) is not list:
        return None
    parts = []
    for pair in pairs:  # type: ignore[attr-defined]
        if (type(pair) is not tuple and type(pair) is not list) or len(pair) != 2:
            return None
        a, b = pair
        if type(a) is not kind or type(b) is not kind:
            return None
        key = (a, b) if kind is int or (a and b) else None
        text = None if key is None else memo.get(key)
        if text is None:
            if kind is float and not (-_INF < a < _INF and -_INF < b < _INF):
                return None  # (json.dumps refuses it: the general path says so)
            text = f"[{a!r},{b!r}]"
            if key is not None:
                if len(memo) >= _PAIRS_LIMIT:
                    memo.clear()
                memo[key] = text
        parts.append(text)
    return "[" + ",".join(parts) + "]"


def _prediction_json(p: Prediction) -> str | None:
    """A Prediction's line: json.dumps of its fields but ``keys`` and ``used``, which are written
    by ``_pairs_json`` and put in their sorted places (``keys`` before ``kind``, ``used`` before
    ``v_mps``); None when a pair is not plain (the general path then writes or refuses it)."""
    keys = _pairs_json(p.keys, int, _KEY_JSON)
    used = None if p.used is None else _pairs_json(p.used, float, _USED_JSON)
    if keys is None or (used is None and p.used is not None):
        return None
    d = _fields_dict(p)
    del d["keys"]
    d.pop("used", None)
    line = json.dumps(d, sort_keys=True, separators=(",", ":"), allow_nan=False)
    if line.count(',"kind":') != 1 or line.count(',"v_mps":') != 1:  # (only numbers around them)
        return None
    i = line.index(',"kind":')
    line = f'{line[:i]},"keys":{keys}{line[i:]}'
    if used is not None:
        i = line.index(',"v_mps":')
        line = f'{line[:i]},"used":{used}{line[i:]}'
    return line


_INF = float("inf")
_PLAIN = frozenset(("capacity", "expired", "passed"))  # reasons that need no JSON escaping


class EventFormatError(ValueError):
    """An event log line cannot be read back."""


def event_from_json(line: str) -> Event:
    """Inverse of ``to_json``: ``event_from_json(to_json(e)) == e``."""
    try:
        d = json.loads(line)
        cls = EVENT_TYPES[d.pop("kind")]
        if cls is Prediction:
            d["keys"] = tuple((int(a), int(b)) for a, b in d["keys"])
            if "used" in d:
                d["used"] = tuple((float(t), float(x)) for t, x in d["used"])
        return cls(**d)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise EventFormatError(f"not an event line: {line[:200]!r}: {exc}") from exc
