"""A cache whose entries go when the caller's clock says they have not been used for a while
(pure).

The caches of the receive path keep what depends on a frame's bytes alone (its parse, its
verdict), so that a frame heard again, or by another core of the same host, costs nothing. What
they need to hold is what is still on the air: a frame that nobody sent for as long as a message
is valid will not come back (its message has expired, and the stores forward no expired message).
Bounding them by count alone lets them grow with the run's whole history until the count is
reached, hours into a soak; bounding them by the time since last use keeps them to what is alive.
The clock is the caller's (simulated time in a co-simulation, never the wall clock), in any unit;
a clock that goes back (a new run in the same process) only delays the pruning. ``max_entries``
stays as a hard bound (the entry used longest ago goes first).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class AgeCache(Generic[K, V]):
    """Values by key, each dropped once unused for more than ``retain`` (in the clock's units)."""

    __slots__ = ("_d", "_newest", "max_entries", "retain")

    def __init__(self, retain: float, max_entries: int) -> None:
        if retain < 0 or max_entries < 1:
            raise ValueError("retain must be >= 0 and max_entries >= 1")
        self.retain = retain
        self.max_entries = max_entries
        self._d: OrderedDict[K, list] = OrderedDict()  # key -> [value, last use]; oldest use first
        self._newest = float("-inf")

    def __len__(self) -> int:
        return len(self._d)

    def get(self, key: K, now: float) -> V | None:
        e = self._d.get(key)
        if e is None:
            return None
        if now > e[1]:
            e[1] = now
        self._d.move_to_end(key)
        return e[0]

    def put(self, key: K, value: V, now: float) -> None:
        d = self._d
        d[key] = [value, now]
        d.move_to_end(key)
        self.prune(now)
        while len(d) > self.max_entries:
            d.popitem(last=False)

    def prune(self, now: float) -> None:
        """Drop the entries last used more than ``retain`` before ``now``."""
        if now <= self._newest:
            return  # nothing can have aged since the last prune at this or a later time
        self._newest = now
        d = self._d
        horizon = now - self.retain
        while d:
            e = next(iter(d.values()))
            if e[1] >= horizon:
                return
            d.popitem(last=False)

    def clear(self) -> None:
        self._d.clear()


__all__ = ["AgeCache"]
