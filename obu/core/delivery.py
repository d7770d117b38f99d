"""A cycle's decoded packets sorted for all receivers of a host at once (pure: numpy).

``route`` (obu/io/reception.py) hands each receiver every packet sent within ``reach_m`` of it.
Most of those a core only counts (``ObuCore._receive`` and ``_accept``): a packet beyond the
core's radio range is ``out_of_range``; one in range from the core's own carriageway makes its
sender heard and counts ``wrong_direction_packets`` and its messages. At full equipment that is
more than half of what a fleet host hands its cores, one Python call chain per packet and core.

``split`` makes the same decisions for every (packet, receiver) pair in a few array operations:
the prefilter of ``route`` (``x_r`` in ``[x_p - reach_m, x_p + reach_m]``, not the own packet)
and the core's rules (``|x_p - x_r| > range_m``, the carriageway), with the same IEEE float
operations on the same float64 values, so every decision is the per-packet one. A receiver then
gets a ``Handed``: the packets it judges, in the order given, and the counts of the rest, which
``ObuCore.on_split`` books as ``on_packet_decoded`` of each would (tests/unit/test_delivery.py).

Only for a receiver whose core takes a split (``ObuCore.listener``: no channel model, no loss,
a position) and for views whose positions are all finite (a NaN is ordered differently by
``bisect`` than by an array comparison); ``route_split`` sends everything else the old way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True, slots=True)
class Listener:
    """What the split needs of one receiver's core (``ObuCore.listener``)."""

    station: int
    x_m: float
    carriageway: int
    range_m: float
    view_types: tuple[type, ...]


@dataclass(slots=True)
class Handed:
    """What a cycle hands one receiver: the packets it judges (in range, the opposite
    carriageway; in the order given) and the counts of the ones it only counts."""

    judged: list[Any] = field(default_factory=list)
    heard: list[int] = field(default_factory=list)  # senders in range on the receiver's carriageway
    heard_messages: int = 0  # the message records those carried
    out_of_range: int = 0  # handed by the prefilter, beyond the receiver's range

    def __len__(self) -> int:
        """How many packets ``route`` would have handed (``judged``, ``heard`` and the rest)."""
        return len(self.judged) + len(self.heard) + self.out_of_range


def finite_positions(views: Sequence[Any]) -> bool:
    """Whether every view's sender position is finite (only then does ``split`` apply)."""
    return bool(np.isfinite(np.array([v.sender_x_m for v in views], dtype=np.float64)).all())


def split(views: Sequence[Any], listeners: Sequence[Listener], reach_m: float) -> list[Handed]:
    """The ``Handed`` of each listener (in the order given) for the decoded ``views``, whose
    sender positions are finite (``finite_positions``)."""
    if not views or not listeners:
        return [Handed() for _ in listeners]
    px = np.array([v.sender_x_m for v in views], dtype=np.float64)[:, None]
    p_cw = np.array([v.sender_carriageway for v in views], dtype=np.int64)[:, None]
    p_sid = np.array([v.sender_id for v in views], dtype=np.int64)
    p_msgs = np.array([len(v.ids) for v in views], dtype=np.int64)[:, None]
    rx = np.array([li.x_m for li in listeners], dtype=np.float64)[None, :]
    r_cw = np.array([li.carriageway for li in listeners], dtype=np.int64)[None, :]
    r_sid = np.array([li.station for li in listeners], dtype=np.int64)[None, :]
    r_range = np.array([li.range_m for li in listeners], dtype=np.float64)[None, :]
    handed = (rx >= px - reach_m) & (rx <= px + reach_m) & (p_sid[:, None] != r_sid)
    far = handed & (np.abs(px - rx) > r_range)
    near = handed & ~far
    same = near & (p_cw == r_cw)
    judged = (near & ~same).T
    same_t = same.T
    n_far = far.sum(axis=0).tolist()
    n_msgs = (same * p_msgs).sum(axis=0).tolist()
    out: list[Handed] = []
    for r in range(len(listeners)):
        picked = np.flatnonzero(judged[r]).tolist()
        out.append(Handed([views[i] for i in picked], p_sid[same_t[r]].tolist(), n_msgs[r], n_far[r]))
    return out


__all__ = ["Handed", "Listener", "finite_positions", "split"]
