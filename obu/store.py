"""Message store: own and received jam-front messages under the paper's IVC rules (pure).

Rules (paper section 2.1, transversal hopping only):
- identity is (origin_id, seq); a known identity is a ``duplicate`` and ignored;
- only packets whose sender drives on the opposite carriageway are accepted (a transmitter
  after the first hop, a user after the second); others are discarded (``wrong_direction``);
- messages older than ``max_age_s`` are dropped (``expired``: t_now - t_msg > max_age_s);
- received messages about a position on the own carriageway that the vehicle has already
  passed are dropped (``passed``: sign * x_msg < sign * x_own). Own messages are exempt:
  they are broadcast until they expire, as in the paper;
- at most ``capacity`` messages (``capacity``). Eviction order: received before own, then
  oldest detection time first, then smallest identity. A newly received message that would
  itself be the one evicted is refused (so a full store does not churn on re-broadcasts).

Refusals on arrival are only counted; removals of stored messages are also returned as
``Dropped`` events. Iteration order (the packet order) is insertion order, which depends
only on the order of the calls, so it is deterministic.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from obu.events import Dropped
from obu.model import JamFrontMessage, direction_sign

COUNTER_NAMES = ("stored_own", "stored_received", "duplicate", "wrong_direction", "expired", "passed",
                 "capacity")


class MessageStore:
    """Messages keyed by identity (a dict: O(1) dedup), with the drop rules above."""

    __slots__ = ("_capacity", "_max_age_s", "_msgs", "_own_id", "counters", "version")

    def __init__(self, own_id: int, capacity: int, max_age_s: float) -> None:
        if capacity < 1:
            raise ValueError(f"capacity {capacity} must be at least 1")
        self._own_id = own_id
        self._capacity = capacity
        self._max_age_s = max_age_s
        self._msgs: dict[tuple[int, int], JamFrontMessage] = {}
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self.version = 0  # incremented on every change (the core caches the encoded messages)

    def __len__(self) -> int:
        return len(self._msgs)

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self._msgs

    def messages(self) -> list[JamFrontMessage]:
        """Stored messages in insertion order."""
        return list(self._msgs.values())

    def get(self, key: tuple[int, int]) -> JamFrontMessage | None:
        return self._msgs.get(key)

    @staticmethod
    def accepts_sender(sender_carriageway: int, own_carriageway: int) -> bool:
        """Transversal hopping: only packets from the opposite driving direction."""
        return sender_carriageway != own_carriageway

    def _evict_rank(self, m: JamFrontMessage) -> tuple[bool, float, int, int]:
        return (m.origin_id == self._own_id, m.t_s, m.origin_id, m.seq)

    def _is_passed(self, m: JamFrontMessage, own_x_m: float | None, own_carriageway: int) -> bool:
        if own_x_m is None or m.origin_id == self._own_id or m.carriageway != own_carriageway:
            return False
        sign = direction_sign(own_carriageway)
        return sign * m.x_m < sign * own_x_m

    def add_own(self, t_s: float, msg: JamFrontMessage) -> list[Dropped]:
        """Store an own detection; returns the messages evicted to make room."""
        if msg.key in self._msgs:
            self.counters["duplicate"] += 1
            return []
        self._msgs[msg.key] = msg
        self.counters["stored_own"] += 1
        self.version += 1
        return self._enforce_capacity(t_s, new_keys=())

    def receive(self, t_s: float, keys: Sequence[tuple[int, int]],
                message_at: Callable[[int], JamFrontMessage], own_x_m: float | None,
                own_carriageway: int) -> tuple[list[JamFrontMessage], list[Dropped]]:
        """Store the unknown messages of an accepted packet.

        ``keys`` are the packet's identities, ``message_at(i)`` builds message i (only called
        for unknown identities, so a packet of known messages costs one dict lookup each).
        Returns the newly stored messages and the Dropped events of evicted stored messages.
        """
        msgs = self._msgs
        new_idx = [i for i, k in enumerate(keys) if k not in msgs]
        self.counters["duplicate"] += len(keys) - len(new_idx)
        if not new_idx:
            return [], []
        added: list[JamFrontMessage] = []
        max_age = self._max_age_s
        for i in new_idx:
            m = message_at(i)
            if m.key in msgs:  # the same identity twice in one packet
                self.counters["duplicate"] += 1
            elif t_s - m.t_s > max_age:
                self.counters["expired"] += 1
            elif self._is_passed(m, own_x_m, own_carriageway):
                self.counters["passed"] += 1
            else:
                msgs[m.key] = m
                added.append(m)
        if not added:
            return [], []
        self.version += 1
        if len(msgs) <= self._capacity:
            self.counters["stored_received"] += len(added)
            return added, []
        dropped = self._enforce_capacity(t_s, {m.key for m in added})
        added = [m for m in added if m.key in msgs]
        self.counters["stored_received"] += len(added)
        return added, dropped

    def _enforce_capacity(self, t_s: float, new_keys: Sequence[tuple[int, int]] | set[tuple[int, int]]
                          ) -> list[Dropped]:
        excess = len(self._msgs) - self._capacity
        if excess <= 0:
            return []
        victims = sorted(self._msgs.values(), key=self._evict_rank)[:excess]
        dropped: list[Dropped] = []
        for m in victims:
            del self._msgs[m.key]
            self.counters["capacity"] += 1
            if m.key not in new_keys:  # refused on arrival: counted only, no event
                dropped.append(Dropped(t_s, "capacity", m.origin_id, m.seq))
        self.version += 1
        return dropped

    def prune(self, t_s: float, own_x_m: float | None, own_carriageway: int) -> list[Dropped]:
        """Drop expired messages (all) and passed received ones; return their Dropped events."""
        max_age = self._max_age_s
        dropped: list[Dropped] = []
        for key, m in list(self._msgs.items()):
            if t_s - m.t_s > max_age:
                reason = "expired"
            elif self._is_passed(m, own_x_m, own_carriageway):
                reason = "passed"
            else:
                continue
            del self._msgs[key]
            self.counters[reason] += 1
            dropped.append(Dropped(t_s, reason, m.origin_id, m.seq))
        if dropped:
            self.version += 1
        return dropped
