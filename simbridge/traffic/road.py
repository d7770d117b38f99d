"""Carriageway geometry, traffic configuration types and the state arrays of the engine (pure).

Geometry (see ``obu/core/model.py``): one road coordinate ``x_m`` in [0, length_m]. Carriageway 0 drives
towards +x, carriageway 1 towards -x. Inside the engine every vehicle carries its driving-direction
coordinate ``s_m`` (0 at its upstream end, ``length_m`` at its downstream end) of its FRONT bumper;
``x_m = s_m`` on carriageway 0 and ``x_m = length_m - s_m`` on carriageway 1. Lane 0 is the right
(slow) lane of each carriageway, lane ``lanes - 1`` the left one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, slots=True)
class RoadConfig:
    length_m: float = 5000.0
    lanes: int = 2  # per carriageway
    carriageways: int = 2  # 1 (carriageway 0 only) or 2


@dataclass(frozen=True, slots=True)
class DriverConfig:
    """IDM parameters; the desired speed is drawn per vehicle from a clipped Gaussian."""

    v0_mean_mps: float = 120.0 / 3.6
    v0_sd_mps: float = 18.0 / 3.6
    v0_min_mps: float = 70.0 / 3.6
    v0_max_mps: float = 170.0 / 3.6
    time_gap_s: float = 1.5
    s0_m: float = 2.0
    a_mps2: float = 1.0
    b_mps2: float = 2.0
    delta: float = 4.0
    length_m: float = 5.0


@dataclass(frozen=True, slots=True)
class MobilConfig:
    enabled: bool = True
    politeness: float = 0.2  # p [1]
    threshold_mps2: float = 0.1  # Delta a_th
    b_safe_mps2: float = 4.0  # the new follower must not have to brake harder than this
    bias_right_mps2: float = 0.3  # keep-right bias Delta a_bias (added for right, subtracted for left)


@dataclass(frozen=True, slots=True)
class BlockageConfig:
    """A temporary obstacle (standing, zero length) at road position ``x_m`` on some lanes;
    with ``period_s`` > 0 it comes back every ``period_s`` after ``start_s`` (a long run with a
    new jam each time)."""

    carriageway: int = 0
    x_m: float = 4500.0
    lanes: tuple[int, ...] = (0, 1)
    start_s: float = 180.0
    duration_s: float = 90.0
    period_s: float = 0.0  # 0: once

    def active(self, t_s: float) -> bool:
        if t_s < self.start_s:
            return False
        since = t_s - self.start_s
        if self.period_s > 0.0:
            since %= self.period_s
        return since < self.duration_s


@dataclass(frozen=True, slots=True)
class TrafficConfig:
    """Everything the traffic engine needs (the ``traffic`` part of a Scenario)."""

    road: RoadConfig = field(default_factory=RoadConfig)
    drivers: DriverConfig = field(default_factory=DriverConfig)
    mobil: MobilConfig = field(default_factory=MobilConfig)
    blockage: BlockageConfig | None = None
    dt_s: float = 0.25
    duration_s: float = 1200.0
    # demand per lane at the upstream end of each carriageway [veh/h/lane]
    inflow_veh_h_lane: tuple[float, ...] = (1800.0, 1800.0)
    alpha: float = 0.03  # probability that an inserted vehicle is equipped
    backend: str = "builtin"  # simbridge.traffic.backend.BACKENDS: which traffic runs
    # the road at t = 0: "empty", "equilibrium" or "jams" (simbridge/traffic/prefill.py)
    initial: str = "empty"
    jam_every_m: float = 1000.0  # initial = "jams": one standing jam per this much road and carriageway
    jam_length_m: float = 150.0  # initial = "jams": each jam's length


@dataclass(frozen=True, slots=True)
class Snapshot:
    """State after a step, arrays sorted by vid (insertion order); do not mutate."""

    t_s: float
    vid: np.ndarray  # int64
    carriageway: np.ndarray  # int8
    lane: np.ndarray  # int8
    x_m: np.ndarray  # road coordinate of the front bumper
    v_mps: np.ndarray
    a_mps2: np.ndarray  # acceleration applied during the last step
    equipped: np.ndarray  # bool

    def __len__(self) -> int:
        return int(self.vid.size)

    @property
    def step_t_s(self) -> float:
        """The step's time at millisecond resolution: what the OBUs and their vehicles' frames see."""
        return round(self.t_s * 1000.0) / 1000.0


@dataclass(frozen=True, slots=True)
class StepResult:
    t_s: float  # time after the step
    entered: np.ndarray  # vids inserted in this step
    left: np.ndarray  # vids that left the road in this step
    lane_changes: int = 0


def road_x_m(carriageway: np.ndarray, s_m: np.ndarray, length_m: float) -> np.ndarray:
    """Road coordinate from the driving-direction coordinate."""
    return np.where(carriageway == 0, s_m, length_m - s_m)


def driving_s_m(carriageway: np.ndarray | int, x_m: np.ndarray | float, length_m: float) -> np.ndarray:
    """Driving-direction coordinate from the road coordinate (inverse of ``road_x_m``)."""
    return np.where(np.asarray(carriageway) == 0, x_m, length_m - np.asarray(x_m, dtype=float))
