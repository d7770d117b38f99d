"""``sample_refusal`` (the rule of ``ObuCore.on_sample``, with a direct path for the plain floats of
every step) against the rule as it was written before, kept here as the oracle: the same verdict
and the same reason text on edge and random values."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from obu.core.sample_check import sample_refusal
from obu.wire.packet import MAX_ABS_X_M, MAX_T_S


def _reference(t_s, v_mps, x_m, carriageway, last_t_ms):
    for name, value in (("t_s", t_s), ("v_mps", v_mps), ("x_m", x_m)):
        if isinstance(value, bool) or not isinstance(value, float | int) or not math.isfinite(value):
            return f"{name} = {value!r} is not a finite number"
    if not 0.0 <= t_s <= MAX_T_S:
        return f"t_s = {t_s!r} is outside [0, {MAX_T_S}]"
    if v_mps < 0.0:
        return f"v_mps = {v_mps!r} is negative"
    if abs(x_m) > MAX_ABS_X_M:
        return f"x_m = {x_m!r} is outside +-{MAX_ABS_X_M}"
    if isinstance(carriageway, bool) or carriageway not in (0, 1):
        return f"carriageway = {carriageway!r} is not 0 or 1"
    t_ms = round(t_s * 1000.0)
    if last_t_ms is not None and t_ms <= last_t_ms:
        return f"t_s = {t_s!r} does not advance past {last_t_ms / 1000.0!r}"
    return None


_EDGE = [0.0, -0.0, 1.0, -1.0, 0.0004, 0.0005, 0.9994, 1.0005, MAX_T_S, MAX_T_S + 1e-3, MAX_ABS_X_M,
         -MAX_ABS_X_M, MAX_ABS_X_M * (1 + 1e-15), math.inf, -math.inf, math.nan, 5, True, False, "1",
         None, np.float64(2.5), np.int64(3)]
_VALUE = st.one_of(st.sampled_from(_EDGE), st.floats(), st.floats(-1e5, 1e5), st.integers(-10, 10**12))


@settings(max_examples=2000, deadline=None)
@given(t=_VALUE, v=_VALUE, x=_VALUE, cw=st.sampled_from([0, 1, 2, -1, True, False, 0.0, 1.0, 1.5, "0", None]),
       last=st.one_of(st.none(), st.integers(-5, 10**6), st.sampled_from([0, 999, 1000, 1001])))
def test_sample_refusal_equals_the_rule_as_written(t, v, x, cw, last):
    assert sample_refusal(t, v, x, cw, last) == _reference(t, v, x, cw, last)


def test_hand_made_samples():
    assert sample_refusal(1.0, 30.0, 100.0, 0, None) is None
    assert sample_refusal(1.0, 30.0, 100.0, 1, 999) is None
    assert sample_refusal(1.0, 30.0, 100.0, 1, 1000) == "t_s = 1.0 does not advance past 1.0"
    assert sample_refusal(0.9994, 30.0, 100.0, 0, 1000) == "t_s = 0.9994 does not advance past 1.0"
    assert sample_refusal(1.0, math.inf, 100.0, 0, None) == "v_mps = inf is not a finite number"
    assert sample_refusal(1.0, -0.0, 100.0, 0, None) is None
    assert sample_refusal(1.0, 1.0, 100.0, True, None) == "carriageway = True is not 0 or 1"
