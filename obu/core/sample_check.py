"""The validity rule of one own-vehicle sample (pure): what ``ObuCore.on_sample`` refuses, and why."""

from __future__ import annotations

import math

from obu.wire.packet import MAX_ABS_X_M, MAX_T_S

_INF = math.inf


def sample_refusal(t_s: float, v_mps: float, x_m: float, carriageway: int,
                   last_t_ms: int | None) -> str | None:
    """Why a sample is refused (None: it is valid): finite numbers (not bools), t_s in
    [0, MAX_T_S] and past the last sample's ms, v_mps >= 0, |x_m| <= MAX_ABS_X_M, carriageway 0 or 1."""
    # the sample of every step: plain floats within their bounds (NaN fails every comparison)
    if (type(t_s) is float and type(v_mps) is float and type(x_m) is float and type(carriageway) is int
            and 0.0 <= t_s <= MAX_T_S and 0.0 <= v_mps < _INF and -MAX_ABS_X_M <= x_m <= MAX_ABS_X_M
            and (carriageway == 0 or carriageway == 1)
            and (last_t_ms is None or round(t_s * 1000.0) > last_t_ms)):
        return None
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
    if last_t_ms is not None and round(t_s * 1000.0) <= last_t_ms:
        return f"t_s = {t_s!r} does not advance past {last_t_ms / 1000.0!r}"
    return None
