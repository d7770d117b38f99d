"""A road already filled at the equilibrium of its demand (pure: the seeded Generator is an input).

A run that starts on an empty road needs ``length / v`` of simulated time before the last metre
carries traffic (an hour for 50 km); ``[traffic] initial = "equilibrium"`` starts it full instead:

- the speed ``v_e`` is the IDM equilibrium speed of the demand ``q`` (veh/s per lane) of the
  carriageway on the free-flow branch: ``q = v / (s_e(v) + l)`` with the equilibrium gap
  ``s_e(v) = (s0 + v T) / sqrt(1 - (v / v0)^delta)`` of a driver with the mean desired speed
  ``v0_mean`` and vehicle length ``l``; of the two solutions (free and congested) the faster one;
- vehicles of a lane are spaced ``v_e / q = s_e(v_e) + l`` apart (front to front), so the density
  is ``q / v_e`` per lane and the flow ``q``; lane ``k`` of a carriageway is shifted downstream by
  ``k / lanes`` of a spacing (lanes staggered), the first vehicle of lane 0 at ``s = 0``;
- each vehicle drives ``min(v_e, v0)`` with its own desired speed ``v0`` (a driver slower than
  ``v_e`` would brake at once otherwise); desired speeds and equipment are drawn from the engine's
  Generator as for a vehicle that enters, so the fill is a function of the seed;
- vehicle ids: carriageway 0 first, downstream first (as if they had entered in that order).

``[traffic] initial = "jams"`` starts the same road with standing queues in it (a jam in every
``jam_every_m`` of each carriageway, so that detections, full stores and long broadcasts come
within seconds, not after a blockage has built a queue; bench/scaling.py ``--jam``):

- jam ``k`` of a carriageway has its head (downstream end) at ``h = (k + 1/2) * jam_every_m`` (for
  every ``h`` on the road); in lane ``j`` its vehicles stand (``v = 0``) with fronts at
  ``h - (i + 1 - j / lanes) * (s0 + l)``, ``i = 0 .. floor(jam_length_m / (s0 + l)) - 1``: the
  jam spacing ``s0 + l`` front to front, the lanes staggered as above;
- the equilibrium fronts in ``[h - jam_length_m - l - c, h + l)`` are left out, with the clear
  stretch ``c = v_e T + v_e^2 / (2 b) + s0`` (the IDM's desired gap ``s0 + v T`` plus the
  comfortable braking distance): the first vehicle upstream of a jam meets its end as the end of
  a queue, and the first one downstream of its head is at least half a jam spacing away;
- everywhere else the equilibrium fill above.

A demand above the road's capacity (the maximum of ``q(v)``) has no free-flow equilibrium: a
``ValueError`` (the scenario check reports it as a ConfigError).
"""

from __future__ import annotations

import math

import numpy as np

from simbridge.traffic.idm import equilibrium_gap_m
from simbridge.traffic.road import DriverConfig, TrafficConfig

INITIAL_STATES = ("empty", "equilibrium", "jams")  # [traffic] initial
_GRID = 2000  # speed samples for the capacity maximum (refined by bisection after)


def flow_of_speed(v_mps: np.ndarray | float, d: DriverConfig) -> np.ndarray:
    """Equilibrium flow per lane ``v / (s_e(v) + l)`` [veh/s] of the mean driver, 0 <= v < v0."""
    v = np.asarray(v_mps, dtype=float)
    return v / (equilibrium_gap_m(v, d.v0_mean_mps, d.time_gap_s, d.s0_m, d.delta) + d.length_m)


def capacity(d: DriverConfig) -> tuple[float, float]:
    """(q_max [veh/s per lane], v_c [m/s]): the maximum of ``flow_of_speed`` and where it is."""
    v0 = d.v0_mean_mps
    v = np.linspace(0.0, v0, _GRID, endpoint=False)
    k = int(np.argmax(flow_of_speed(v, d)))
    lo, hi = v[max(k - 1, 0)], v[min(k + 1, _GRID - 1)]
    for _ in range(60):  # ternary search: q(v) is unimodal
        a, b = lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0
        if flow_of_speed(a, d) < flow_of_speed(b, d):
            lo = a
        else:
            hi = b
    v_c = 0.5 * (lo + hi)
    return float(flow_of_speed(v_c, d)), float(v_c)


def equilibrium_speed_of_flow(q_veh_s: float, d: DriverConfig) -> float:
    """The free-flow equilibrium speed of a flow per lane ``q`` [veh/s] (ValueError above capacity)."""
    if not (math.isfinite(q_veh_s) and q_veh_s > 0.0):
        raise ValueError(f"flow {q_veh_s!r} veh/s: a positive flow has an equilibrium speed")
    q_max, v_c = capacity(d)
    if q_veh_s > q_max:
        raise ValueError(f"demand {q_veh_s * 3600.0:.0f} veh/h/lane is above the IDM capacity "
                         f"{q_max * 3600.0:.0f} veh/h/lane of these drivers: no free-flow equilibrium")
    lo, hi = v_c, d.v0_mean_mps  # q decreases from q_max to 0 on [v_c, v0)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if flow_of_speed(mid, d) > q_veh_s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def check_demand(config: TrafficConfig) -> None:
    """ValueError if a carriageway's demand has no free-flow equilibrium (above capacity)."""
    for q_h in config.inflow_veh_h_lane[:config.road.carriageways]:
        if q_h > 0.0:
            equilibrium_speed_of_flow(q_h / 3600.0, config.drivers)


def equilibrium_fill(config: TrafficConfig, rng: np.random.Generator
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The vehicles of a road at the equilibrium of its demand (see the module docstring):
    (carriageway, lane, x_m, v_mps, v0_mps, equipped), in vid order, for ``add_vehicles``."""
    road, d = config.road, config.drivers
    cws: list[np.ndarray] = []
    lanes: list[np.ndarray] = []
    s_all: list[np.ndarray] = []
    v_lane: list[np.ndarray] = []
    for cw in range(road.carriageways):
        q_h = config.inflow_veh_h_lane[cw]
        if q_h <= 0.0:
            continue
        v_e = equilibrium_speed_of_flow(q_h / 3600.0, d)
        spacing_m = v_e / (q_h / 3600.0)
        lane_parts, s_parts, v_parts = [], [], []
        for lane in range(road.lanes):
            first_m = spacing_m * lane / road.lanes
            n = max(0, math.ceil((road.length_m - first_m) / spacing_m))  # fronts in [0, length)
            s_lane = first_m + spacing_m * np.arange(n)
            v_l = np.full(n, v_e)
            if config.initial == "jams":
                s_lane, v_l = _with_jams(s_lane, v_l, lane, v_e, config)
            lane_parts.append(np.full(s_lane.size, lane, dtype=np.int8))
            s_parts.append(s_lane)
            v_parts.append(v_l)
        lane_cw = np.concatenate(lane_parts)
        s_cw = np.concatenate(s_parts)
        order = np.lexsort((lane_cw, -s_cw))  # downstream first, lane 0 first at equal s
        cws.append(np.full(s_cw.size, cw, dtype=np.int8))
        lanes.append(lane_cw[order])
        s_all.append(s_cw[order])
        v_lane.append(np.concatenate(v_parts)[order])
    if not cws:
        empty = np.zeros(0)
        return np.zeros(0, dtype=np.int8), np.zeros(0, dtype=np.int8), empty, empty, empty, np.zeros(0, bool)
    cw_a, lane_a, s_a, v_a = (np.concatenate(x) for x in (cws, lanes, s_all, v_lane))
    k = cw_a.size
    v0 = np.clip(rng.normal(d.v0_mean_mps, d.v0_sd_mps, k), d.v0_min_mps, d.v0_max_mps)
    equipped = rng.random(k) < config.alpha
    x = np.where(cw_a == 0, s_a, road.length_m - s_a)
    return cw_a, lane_a, x, np.minimum(v_a, v0), v0, equipped


def jam_heads_m(config: TrafficConfig) -> np.ndarray:
    """Driving coordinates of the jams' heads: ``(k + 1/2) * jam_every_m`` on the road."""
    every = config.jam_every_m
    return every * (np.arange(math.floor(config.road.length_m / every + 0.5)) + 0.5)


def clear_before_jam_m(v_e_mps: float, d: DriverConfig) -> float:
    """The empty stretch upstream of a jam's tail: ``v_e T + v_e^2 / (2 b) + s0``."""
    return v_e_mps * d.time_gap_s + v_e_mps ** 2 / (2.0 * d.b_mps2) + d.s0_m


def _with_jams(s_lane: np.ndarray, v_lane: np.ndarray, lane: int, v_e: float, config: TrafficConfig
               ) -> tuple[np.ndarray, np.ndarray]:
    """One lane's equilibrium fronts with the jams put in (module docstring): (s, v), any order."""
    d = config.drivers
    heads = jam_heads_m(config)
    tails = heads - config.jam_length_m
    keep = np.ones(s_lane.size, dtype=bool)
    for lo, hi in zip(tails - d.length_m - clear_before_jam_m(v_e, d), heads + d.length_m, strict=True):
        keep &= ~((s_lane >= lo) & (s_lane < hi))
    jam_spacing_m = d.s0_m + d.length_m
    n_jam = math.floor(config.jam_length_m / jam_spacing_m)
    offset_m = jam_spacing_m * lane / config.road.lanes
    s_jam = (heads[:, None] - jam_spacing_m * np.arange(n_jam)[None, :] - (jam_spacing_m - offset_m)).ravel()
    s_jam = s_jam[(s_jam >= 0.0) & (s_jam < config.road.length_m)]
    return np.concatenate((s_lane[keep], s_jam)), np.concatenate((v_lane[keep], np.zeros(s_jam.size)))
