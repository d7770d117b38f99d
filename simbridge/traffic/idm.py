"""Intelligent Driver Model (Treiber, Hennecke, Helbing 2000), vectorised over vehicles (pure).

Parameters and units (every argument may be a scalar or an array broadcastable to the others):

- ``s_m``      net gap to the leader's rear bumper [m]; ``np.inf`` for a free road
- ``v_mps``    own speed [m/s]
- ``dv_mps``   approach rate ``v - v_leader`` [m/s] (positive when closing in)
- ``v0_mps``   desired speed [m/s]
- ``time_gap_s``      desired time gap [s]
- ``s0_m``     minimum (jam) gap [m]
- ``a_mps2``   maximum acceleration [m/s^2]
- ``b_mps2``   comfortable deceleration [m/s^2], positive
- ``delta``    acceleration exponent [1]

The core is one pure function like MovSim's ``IDM.acc(s, v, dv)``.
"""

from __future__ import annotations

import numpy as np

# below this net gap the IDM interaction term is evaluated at this gap, so a touching pair
# brakes very hard instead of producing inf/nan
MIN_GAP_M = 0.01


def desired_gap_m(v_mps: np.ndarray | float, dv_mps: np.ndarray | float, time_gap_s: np.ndarray | float,
                  s0_m: np.ndarray | float, a_mps2: np.ndarray | float,
                  b_mps2: np.ndarray | float) -> np.ndarray:
    """IDM dynamic desired gap s* = s0 + max(0, v T + v dv / (2 sqrt(a b))) [m]."""
    v = np.asarray(v_mps, dtype=float)
    dyn = v * time_gap_s + v * np.asarray(dv_mps, dtype=float) / (2.0 * np.sqrt(np.asarray(a_mps2) * b_mps2))
    return s0_m + np.maximum(dyn, 0.0)


def idm_accel(s_m: np.ndarray | float, v_mps: np.ndarray | float, dv_mps: np.ndarray | float,
              v0_mps: np.ndarray | float, time_gap_s: np.ndarray | float, s0_m: np.ndarray | float,
              a_mps2: np.ndarray | float, b_mps2: np.ndarray | float,
              delta: np.ndarray | float = 4.0) -> np.ndarray:
    """IDM acceleration a [1 - (v/v0)^delta - (s*/s)^2] [m/s^2]; ``s_m = inf`` means no leader."""
    if (type(s_m) is np.ndarray and type(v_mps) is np.ndarray and type(dv_mps) is np.ndarray
            and type(v0_mps) is np.ndarray and s_m.shape == v_mps.shape == dv_mps.shape == v0_mps.shape
            and v_mps.dtype == np.float64 and delta == 4.0 and isinstance(time_gap_s, float)
            and isinstance(s0_m, float) and isinstance(a_mps2, float) and isinstance(b_mps2, float)):
        return _idm_accel_delta4(s_m, v_mps, dv_mps, v0_mps, time_gap_s, s0_m, a_mps2, b_mps2)
    v = np.asarray(v_mps, dtype=float)
    s = np.maximum(s_m, MIN_GAP_M)
    r = v / v0_mps
    if isinstance(delta, int | float) and delta == 4.0:
        r = r * r
        free = 1.0 - r * r  # the common case, several times faster than np.power
    else:
        free = 1.0 - np.power(r, delta)
    dyn = v * (time_gap_s + dv_mps * (0.5 / np.sqrt(a_mps2 * b_mps2)))
    inter = (s0_m + np.maximum(dyn, 0.0)) / s
    return a_mps2 * (free - inter * inter)


def _idm_accel_delta4(s_m: np.ndarray, v_mps: np.ndarray, dv_mps: np.ndarray, v0_mps: np.ndarray,
                      time_gap_s: float, s0_m: float, a_mps2: float, b_mps2: float) -> np.ndarray:
    """``idm_accel`` for equal-shape float arrays and delta = 4: the same operations in the same
    order (so bit-identical results), but in place in two temporaries (fewer allocations)."""
    return idm_accel_free(s_m, v_mps, dv_mps, idm_free_term(v_mps, v0_mps), time_gap_s, s0_m, a_mps2, b_mps2,
                          inplace=True)


def idm_free_term(v_mps: np.ndarray, v0_mps: np.ndarray, delta: float = 4.0) -> np.ndarray:
    """The IDM free-road term ``1 - (v/v0)^delta`` (a new array), computed as ``idm_accel`` does.

    It depends on the vehicle only, so a caller that evaluates one vehicle behind several
    leaders (or in several sorted orders) computes it once and passes it to ``idm_accel_free``."""
    r = np.divide(v_mps, v0_mps)
    if isinstance(delta, int | float) and delta == 4.0:
        np.multiply(r, r, out=r)
        np.multiply(r, r, out=r)
        np.subtract(1.0, r, out=r)
        return r
    return 1.0 - np.power(r, delta)


def idm_accel_free(s_m: np.ndarray, v_mps: np.ndarray, dv_mps: np.ndarray, free: np.ndarray,
                   time_gap_s: float, s0_m: float, a_mps2: float, b_mps2: float,
                   inplace: bool = False) -> np.ndarray:
    """IDM acceleration from a precomputed free-road term ``free`` (``idm_free_term``), bit-identical
    to ``idm_accel``; equal-shape float arrays. ``inplace``: ``free`` may be overwritten."""
    t = np.multiply(dv_mps, 0.5 / np.sqrt(a_mps2 * b_mps2))
    np.add(t, time_gap_s, out=t)
    np.multiply(v_mps, t, out=t)
    np.maximum(t, 0.0, out=t)
    np.add(t, s0_m, out=t)
    np.divide(t, np.maximum(s_m, MIN_GAP_M), out=t)  # s*/s
    np.multiply(t, t, out=t)
    r = free if inplace else t
    np.subtract(free, t, out=r)
    np.multiply(r, a_mps2, out=r)
    return r


def equilibrium_gap_m(v_mps: np.ndarray | float, v0_mps: np.ndarray | float, time_gap_s: np.ndarray | float,
                      s0_m: np.ndarray | float, delta: np.ndarray | float = 4.0) -> np.ndarray:
    """Closed-form equilibrium gap s_e(v) = (s0 + v T) / sqrt(1 - (v/v0)^delta) for 0 <= v < v0 [m]."""
    v = np.asarray(v_mps, dtype=float)
    return (s0_m + v * time_gap_s) / np.sqrt(1.0 - np.power(v / v0_mps, delta))


def equilibrium_speed_mps(s_m: np.ndarray | float, v0_mps: np.ndarray | float, time_gap_s: np.ndarray | float,
                          s0_m: np.ndarray | float, delta: np.ndarray | float = 4.0,
                          iterations: int = 60) -> np.ndarray:
    """Equilibrium speed v_e(s), the inverse of ``equilibrium_gap_m``, by bisection (vectorised) [m/s].

    s_e(v) increases strictly on [0, v0), so bisection on v converges; gaps <= s0 give 0.
    """
    s = np.asarray(s_m, dtype=float)
    lo = np.zeros(np.broadcast(s, v0_mps).shape)
    hi = np.broadcast_to(np.asarray(v0_mps, dtype=float), lo.shape).copy()
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        too_fast = equilibrium_gap_m(mid, v0_mps, time_gap_s, s0_m, delta) > s
        hi = np.where(too_fast, mid, hi)
        lo = np.where(too_fast, lo, mid)
    return 0.5 * (lo + hi)
