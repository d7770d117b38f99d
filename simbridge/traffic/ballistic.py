"""The position update of the traffic engine (pure numpy)."""

from __future__ import annotations

import numpy as np


def ballistic_update(s_m: np.ndarray, v_mps: np.ndarray, a_mps2: np.ndarray, dt_s: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """MovSim's ballistic update with no negative speed: returns (s_new, v_new).

    ``s += v dt + a dt^2 / 2`` and ``v += a dt``; a vehicle whose speed would become negative
    stops inside the step after ``-v^2 / (2 a)`` and has speed 0.
    """
    v_new = a_mps2 * dt_s
    v_new += v_mps
    ds = 0.5 * a_mps2
    ds *= dt_s
    ds *= dt_s
    ds += v_mps * dt_s  # (the same operations as v dt + a dt^2 / 2, in place)
    stops = v_new < 0.0
    if stops.any():
        ds = np.where(stops, -v_mps * v_mps / (2.0 * np.where(stops, a_mps2, -1.0)), ds)
        v_new = np.where(stops, 0.0, v_new)
    return s_m + ds, v_new
