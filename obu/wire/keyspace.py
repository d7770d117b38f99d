"""The zenoh key space of the IVC radio and of the co-simulation control channel (pure).

``ivc/<road>/<carriageway>/<cell>/<station>``
    One IVC broadcast of ``station``, published once per communication cycle on the cell of the
    sender's own position, ``cell = floor(x_m / cell_m)`` with ``cell_m`` = the broadcast range. A
    receiver subscribes to ``ivc/<road>/*/<cell>/*`` for every cell that can hold a sender within
    range (plus a margin, see ``CellPlanner``). The radio only delivers; the OBU core applies the
    range rule. The zenoh attachment of a sample is its cycle time (``cycle_tag``).
``cosim/<run>/up/<host>`` and ``cosim/<run>/down/<host>``
    The co-simulation control channel (messages in ``obu/cosim/protocol.py``): one key per host
    and direction, so zenoh's per-publisher ordering keeps each direction in order.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from obu.core.agecache import AgeCache

IVC_PREFIX = "ivc"
_DECIMAL = re.compile(r"0|-?[1-9][0-9]*")  # an int as f"{n}" writes it (ASCII digits only)
COSIM_PREFIX = "cosim"


class ProtocolError(ValueError):
    """A key (or a control message, ``obu/cosim/protocol.py``) that does not follow the protocol."""


# ---------------------------------------------------------------------------------------------
# key space


def _check_chunk(name: str, value: str) -> str:
    if not value or any(c in value for c in "/*$?#") or value.strip() != value:
        raise ProtocolError(f"{name} {value!r} is not a plain key chunk")
    return value


def ivc_cell(x_m: float, cell_m: float) -> int:
    """The cell index of a road position; cells are ``cell_m`` wide and start at x = 0."""
    if not math.isfinite(x_m):
        raise ProtocolError(f"position {x_m!r} is not finite")
    return math.floor(x_m / cell_m)


def ivc_key(road: str, carriageway: int, cell: int, station: int) -> str:
    """Where ``station`` publishes its packet when it is on ``carriageway`` in ``cell``."""
    return f"{IVC_PREFIX}/{_check_chunk('road', road)}/{int(carriageway)}/{int(cell)}/{int(station)}"


def ivc_cell_selector(road: str, cell: int) -> str:
    """Key expression of all packets sent from one cell (both carriageways, every sender)."""
    return f"{IVC_PREFIX}/{_check_chunk('road', road)}/*/{int(cell)}/*"


def ivc_road_selector(road: str) -> str:
    """Key expression of every packet on a road (the fleet host's one subscription)."""
    return f"{IVC_PREFIX}/{_check_chunk('road', road)}/**"


@dataclass(frozen=True, slots=True)
class IvcKey:
    road: str
    carriageway: int
    cell: int
    station: int


def parse_ivc_key(key: str) -> IvcKey:
    """Split an ``ivc`` key; anything that is not ``ivc/<road>/<cw>/<cell>/<station>`` as
    ``ivc_key`` writes it (a plain road chunk, integers in decimal without sign or leading zeros)
    raises ProtocolError, so an accepted key is the one key of its fields."""
    key = str(key)
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != IVC_PREFIX:
        raise ProtocolError(f"not an ivc key: {key!r}")
    _check_chunk("road", parts[1])
    if not all(_DECIMAL.fullmatch(p) for p in parts[2:]):
        raise ProtocolError(f"ivc key {key!r} has a non-integer field")
    try:
        cw, cell, station = int(parts[2]), int(parts[3]), int(parts[4])
    except ValueError as exc:
        raise ProtocolError(f"ivc key {key!r} has a non-integer field") from exc
    if cw not in (0, 1) or station < 0:
        raise ProtocolError(f"ivc key {key!r}: carriageway must be 0/1 and station >= 0")
    return IvcKey(parts[1], cw, cell, station)


# A sender keeps its key while it stays in a cell, for many cycles, and a host parses every key it
# hears at each sample and each cycle close. Kept by use on the receiver's clock, not by count: a
# receiver that lives for hours meets every key of the road (obu/core/agecache.py says why).
KEY_RETAIN_MS = 20_000  # ten of the paper's cycles; a key that comes back later is parsed again
KEY_MEMO_ENTRIES = 65_536  # hard bound, above the keys a fleet host hears in that time


class IvcKeyMemo:
    """``parse_ivc_key`` with the accepted keys kept while in use on the caller's clock (ms; pure).
    Refusals are not kept. Not locked: its owner serializes the calls (a radio's lock, a host's main
    thread)."""

    __slots__ = ("_cache",)

    def __init__(self, retain_ms: int = KEY_RETAIN_MS, max_entries: int = KEY_MEMO_ENTRIES) -> None:
        self._cache: AgeCache[str, IvcKey] = AgeCache(retain_ms, max_entries)

    def __len__(self) -> int:
        return len(self._cache)

    def parse(self, key: str, now_ms: int) -> IvcKey:
        """``parse_ivc_key(key)``, from the memo when ``key`` was accepted before."""
        k = self._cache.get(key, now_ms)
        if k is None:
            k = parse_ivc_key(key)  # ProtocolError: not kept
            self._cache.put(str(key), k, now_ms)
        return k


def up_key(run: str, host: str) -> str:
    return f"{COSIM_PREFIX}/{_check_chunk('run', run)}/up/{_check_chunk('host', host)}"


def up_selector(run: str) -> str:
    return f"{COSIM_PREFIX}/{_check_chunk('run', run)}/up/*"


def down_key(run: str, host: str) -> str:
    return f"{COSIM_PREFIX}/{_check_chunk('run', run)}/down/{_check_chunk('host', host)}"


def cells_covering(x_lo_m: float, x_hi_m: float, cell_m: float) -> range:
    """Cells that intersect [x_lo_m, x_hi_m]."""
    return range(ivc_cell(x_lo_m, cell_m), ivc_cell(x_hi_m, cell_m) + 1)


@dataclass(slots=True)
class CellPlanner:
    """Which ``ivc`` cells a receiver must subscribe to, with hysteresis (pure).

    A sender within ``range_m`` of the receiver is in a cell that intersects
    [x - range, x + range]. Because a sender may publish a cycle before the receiver has processed
    that step, the subscription made at the previous step must already cover the new position:
    ``margin_m`` must exceed the distance a vehicle moves in one step. The planner re-plans only
    when [x - range - margin, x + range + margin] leaves the subscribed cells, and then subscribes
    to [x - range - 2 margin, x + range + 2 margin], so changes are rare.
    """

    range_m: float
    margin_m: float
    cell_m: float = 0.0  # 0: as wide as the range
    cells: frozenset[int] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        if self.cell_m <= 0.0:
            self.cell_m = max(self.range_m, 1.0)
        if self.range_m < 0 or self.margin_m < 0:
            raise ProtocolError("range and margin must be >= 0")

    def update(self, x_m: float) -> tuple[frozenset[int], frozenset[int]]:
        """Move to ``x_m``; return (cells to subscribe, cells to unsubscribe)."""
        need = set(cells_covering(x_m - self.range_m - self.margin_m,
                                  x_m + self.range_m + self.margin_m, self.cell_m))
        if need <= self.cells:
            return frozenset(), frozenset()
        want = frozenset(cells_covering(x_m - self.range_m - 2 * self.margin_m,
                                        x_m + self.range_m + 2 * self.margin_m, self.cell_m))
        add, drop = want - self.cells, self.cells - want
        self.cells = want
        return add, drop


def cycle_tag(t_ms: int) -> bytes:
    """The zenoh attachment of an ivc sample: the sender's cycle time (8 bytes, little-endian)."""
    return int(t_ms).to_bytes(8, "little", signed=True)


def parse_cycle_tag(attachment: bytes | None) -> int | None:
    """The cycle of an ivc sample, None if it has no (valid) tag; never raises."""
    if attachment is None or len(attachment) != 8:
        return None
    return int.from_bytes(attachment, "little", signed=True)
