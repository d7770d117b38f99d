"""Front properties from detections (simbridge/analysis/front_fit.py): hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simbridge.analysis import front_fit as ff
from simbridge.analysis.errors import Detection

UP, DOWN = 1, 2
C0 = -15.0 / 3.6


def det(vid: int, t: float, x: float, front: int = UP, cw: int = 0) -> Detection:
    return Detection(vid, front, cw, t, x)


def test_offset_of_one_displaced_detection_is_its_displacement():
    # detections every 20 s on x = 3000 - 4 t; one at t = 50 s displaced by +30 m: its neighbours
    # lie exactly on the line, so its offset is 30 m; without it every offset is 0
    on_line = [det(i, t, 3000.0 - 4.0 * t) for i, t in enumerate(range(0, 101, 20))]
    assert np.allclose(ff.local_offsets(on_line, UP), 0.0, atol=1e-9)
    odd = det(99, 50.0, 3000.0 - 200.0 + 30.0)
    offs = ff.local_offsets([*on_line, odd], UP)
    assert len(offs) == 7 and 30.0 in np.round(offs, 9)
    # other types, and a detection 500 m off the prior line (another front), are not neighbours
    other = [det(50 + i, t, 3000.0 - 4.0 * t, front=DOWN) for i, t in enumerate((10, 30))]
    far = det(98, 55.0, 3000.0 - 220.0 - 500.0)
    offs2 = ff.local_offsets([*on_line, *other, far], UP)
    # the far one has no neighbours (skipped), and is nobody's neighbour
    assert np.allclose(offs2, 0.0, atol=1e-9) and len(offs2) == 6


def test_scatter_by_hand():
    # rms of |o| < 150: sqrt((9 + 16 + 0) / 3); median 1.5, |o - 1.5| = 1.5, 5.5, 1.5, 198.5 -> MAD 3.5
    s = ff.scatter(np.array([3.0, -4.0, 0.0, 200.0]))
    assert s["n"] == 4
    assert s["rms_m"] == pytest.approx(math.sqrt(25.0 / 3.0), rel=1e-12)
    assert s["robust_sd_m"] == pytest.approx(1.4826 * 3.5, rel=1e-12)
    assert ff.scatter(np.array([]))["n"] == 0


def test_main_front_follows_the_first_front_only():
    first = [det(i, t, 4000.0 - 3.9 * (t - 200.0)) for i, t in enumerate((200.0, 260.0, 330.0, 400.0))]
    second = [det(20 + i, t, 4000.0 - 3.9 * (t - 200.0) - 1500.0) for i, t in enumerate((250.0, 350.0))]
    late = det(30, 990.0, 4000.0 - 3.9 * 790.0)
    f = ff.main_front([*first, *second, late], UP, 0, t_max_s=950.0)
    assert f[:, 0].tolist() == [200.0, 260.0, 330.0, 400.0]


def _relaxing(x0: float, c0: float, tau: float, times) -> np.ndarray:
    """Independent: the path of a front whose speed relaxes from c0 to -15 km/h."""
    t = np.asarray(times, dtype=float)
    dt = t - t[0]
    return np.column_stack([t, x0 + C0 * dt + tau * (1.0 - np.exp(-dt / tau)) * (c0 - C0)])


def test_relaxation_fit_recovers_tau_and_the_initial_speed():
    fronts = [_relaxing(4300.0, -12.0 / 3.6, 300.0, np.arange(200.0, 900.0, 35.0)),
              _relaxing(4100.0, -11.0 / 3.6, 300.0, np.arange(250.0, 950.0, 50.0))]
    exact = ff.relaxation_fit(fronts, 300.0, C0)
    assert exact["rms_m"] == pytest.approx(0.0, abs=1e-6)
    assert exact["c0_mps"] == pytest.approx(-11.5 / 3.6, rel=1e-9)  # mean of the two
    assert ff.relaxation_fit(fronts, 150.0, C0)["rms_m"] > 5.0
    assert ff.relaxation_fit(fronts, math.inf, C0)["rms_m"] > 5.0
    # a straight front at -15 km/h: every tau fits it (u = 0), straight lines exactly
    straight = [np.column_stack([np.arange(0.0, 300.0, 30.0), 3000.0 + C0 * np.arange(0.0, 300.0, 30.0)])]
    assert ff.relaxation_fit(straight, math.inf, C0)["rms_m"] == pytest.approx(0.0, abs=1e-9)
    assert ff.relaxation_fit(straight, 300.0, C0)["c0_mps"] == pytest.approx(C0, rel=1e-9)
    assert ff.relaxation_fit([straight[0][:2]], 300.0, C0)["n"] == 0  # too short
