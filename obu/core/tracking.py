"""Jam-front predictor that tracks several fronts of one type at once (pure).

The paper's predictor fits one line through every message of a type in its window, so when a
wave dissolves and a new one forms upstream it predicts a front between them. Here the messages
of a type (own carriageway, not the own station's, newer than ``history_s`` before the newest
one) are taken in detection-time order and grouped into fronts:

- each front is a Kalman filter on (position x_m, speed c_mps) in the space-time plane, with a
  prior speed of about -15 km/h in the driving direction (``front_speed_kmh``, the characteristic
  speed of jam fronts) and process noise on both. An upstream front's speed relaxes towards that
  characteristic speed with the time constant ``speed_relaxation_s`` (an Ornstein-Uhlenbeck mean:
  a front that is still forming, e.g. the upstream front of the queue behind a blockage, moves
  slower at first and reaches the characteristic speed over several minutes; ``math.inf`` is the
  constant-speed model, the downstream front's default): over dt the difference c - c_char decays
  by phi = exp(-dt/tau) and the position moves by c_char dt + tau (1 - phi) (c - c_char). The
  detection scatter and the relaxation are per front type (``TrackerParams.of``);
- a message joins the front whose prediction at its time explains it best (smallest normalised
  innovation), if that is within the gate (``gate_sigma`` standard deviations); otherwise it
  starts a new front at its position with the prior speed;
- a front without a message within ``window_s`` of the newest message of the type is stale and
  dropped (the paper's 120 s window, applied per front instead of to the whole type);
- the warning uses the first front the vehicle will meet (smallest time to meet among the
  fronts ahead, preferring fronts confirmed by ``min_support`` messages); if none is ahead, the
  nearest one behind (as the paper's predictor, a prediction is made whenever messages exist);
- a Prediction is a line: the one through the front at its last message and where (when) the
  vehicle meets the front's relaxing path (``line_speed``; its ``c_mps`` is the front's mean
  speed until then), or, with no meeting, where the front is now.

Everything is a function of the message set and the arguments (sorted by identity on entry),
so it is deterministic. ``FrontTracker`` only adds ids that persist between cycles.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

from obu.core.events import Prediction
from obu.core.model import FrontType, JamFrontMessage, direction_sign, kmh_to_mps
from obu.core.predictor import meeting_point


@dataclass(frozen=True, slots=True)
class TrackerParams:
    front_speed_kmh: float = 15.0  # prior: fronts move upstream at about this speed
    front_speed_sd_kmh: float = 5.0  # prior uncertainty of that speed
    # scatter (sd) of a detection position about the front line: measured on the detections of
    # the paper scenario (leave-one-out about the local line, rms within 150 m): upstream 18-20 m,
    # downstream 26-33 m (its acceleration is smoother, its detection later and more variable)
    position_sd_m: float = 20.0
    position_noise_m2_per_s: float = 10.0  # random walk of the front position
    speed_noise_m2_per_s3: float = 1e-3  # random walk of the front speed
    gate_sigma: float = 3.0  # a message further than this from every front starts a new one
    history_s: float = 180.0  # messages older than this before the newest of the type are not used
    min_support: int = 2  # messages that confirm a front (confirmed fronts are preferred)
    # pool the speed with the partner front of the other type of one jam (the downstream front
    # ahead of an upstream one, within this distance; both move at the same speed): 0 = off
    pool_width_m: float = 0.0
    pool_min_support: int = 3  # messages a partner front needs to lend its speed
    # the front speed relaxes towards front_speed_kmh with this time constant (math.inf: constant
    # speed): an upstream front's speed follows the inflow, the queue behind a blockage starts at
    # about -12 km/h and reaches -15 km/h with tau ~ 300 s (fit of the paper scenario's
    # detections, docs/experiments.md); demand changes on time scales of 5-10 min (the paper)
    speed_relaxation_s: float = 300.0
    # the downstream front's values of the two above: a downstream front moves at a constant
    # speed (the paper: "can even be constant for hours"), not relaxing
    downstream_position_sd_m: float = 30.0
    downstream_speed_relaxation_s: float = math.inf

    def of(self, front: FrontType | int) -> TrackerParams:
        """The parameters of one front type: ``position_sd_m`` and ``speed_relaxation_s`` are the
        downstream ones for DOWNSTREAM (the functions below take these per-type parameters)."""
        if front != FrontType.DOWNSTREAM:
            return self
        return replace(self, position_sd_m=self.downstream_position_sd_m,
                       speed_relaxation_s=self.downstream_speed_relaxation_s)


DEFAULT_PARAMS = TrackerParams()


@dataclass(slots=True)
class TrackedFront:
    """One front: its state at ``t_ref_s`` (last message) and the covariance of (x, c)."""

    key: tuple[int, int]  # identity of the front's first message
    t_ref_s: float
    x_m: float
    c_mps: float
    p_xx: float
    p_xc: float
    p_cc: float
    keys: list[tuple[int, int]] = field(default_factory=list)
    carriageway: int = 0  # the sign of the characteristic speed the front relaxes to

    @property
    def n(self) -> int:
        return len(self.keys)

    def c_char_mps(self, params: TrackerParams = DEFAULT_PARAMS) -> float:
        return -direction_sign(self.carriageway) * kmh_to_mps(params.front_speed_kmh)  # upstream

    def x_at(self, t_s: float, params: TrackerParams = DEFAULT_PARAMS) -> float:
        dt = t_s - self.t_ref_s
        if math.isinf(params.speed_relaxation_s):
            return self.x_m + self.c_mps * dt
        _, g = _transition(dt, params)
        c_char = self.c_char_mps(params)
        return self.x_m + c_char * dt + g * (self.c_mps - c_char)

    def c_at(self, t_s: float, params: TrackerParams = DEFAULT_PARAMS) -> float:
        if math.isinf(params.speed_relaxation_s):
            return self.c_mps
        phi, _ = _transition(t_s - self.t_ref_s, params)
        c_char = self.c_char_mps(params)
        return c_char + phi * (self.c_mps - c_char)

    def sd_at(self, t_s: float, params: TrackerParams = DEFAULT_PARAMS) -> float:
        """Standard deviation (m) of the front position at ``t_s`` (extrapolated from t_ref)."""
        p_xx, _, _ = _propagate(self.p_xx, self.p_xc, self.p_cc, t_s - self.t_ref_s, params)
        return math.sqrt(max(p_xx, 0.0))


def _transition(dt: float, params: TrackerParams) -> tuple[float, float]:
    """(phi, g) of the state transition over dt: c - c_char scales by phi = exp(-dt/tau), the
    position moves by c_char dt + g (c - c_char), g = tau (1 - phi); (1, dt) for tau = inf."""
    tau = params.speed_relaxation_s
    if math.isinf(tau):
        return 1.0, dt
    phi = math.exp(-dt / tau)
    return phi, tau * (1.0 - phi)


def _propagate(p_xx: float, p_xc: float, p_cc: float, dt: float,
               params: TrackerParams) -> tuple[float, float, float]:
    """P' = F P F^T + Q for F = [[1, g], [0, phi]] (``_transition``), Q of a continuous white-noise
    acceleration plus position noise (accumulating with |dt|)."""
    phi, g = _transition(dt, params)
    h = abs(dt)  # noise accumulates either way
    q_c, q_x = params.speed_noise_m2_per_s3, params.position_noise_m2_per_s
    return (p_xx + 2.0 * g * p_xc + g * g * p_cc + q_x * h + q_c * h ** 3 / 3.0,
            phi * (p_xc + g * p_cc) + q_c * dt * h / 2.0,
            phi * phi * p_cc + q_c * h)


def _innovation(f: TrackedFront, m: JamFrontMessage, params: TrackerParams) -> tuple[float, float]:
    """(innovation, its variance) of message m against front f."""
    p_xx, _, _ = _propagate(f.p_xx, f.p_xc, f.p_cc, m.t_s - f.t_ref_s, params)
    return m.x_m - f.x_at(m.t_s, params), p_xx + params.position_sd_m ** 2


def _update(f: TrackedFront, m: JamFrontMessage, params: TrackerParams) -> None:
    dt = m.t_s - f.t_ref_s
    p_xx, p_xc, p_cc = _propagate(f.p_xx, f.p_xc, f.p_cc, dt, params)
    x, c = f.x_at(m.t_s, params), f.c_at(m.t_s, params)
    s = p_xx + params.position_sd_m ** 2
    k_x, k_c = p_xx / s, p_xc / s
    nu = m.x_m - x
    f.x_m, f.c_mps, f.t_ref_s = x + k_x * nu, c + k_c * nu, m.t_s
    f.p_xx, f.p_xc, f.p_cc = (1.0 - k_x) * p_xx, (1.0 - k_x) * p_xc, p_cc - k_c * p_xc
    f.keys.append(m.key)


def _new_front(m: JamFrontMessage, carriageway: int, params: TrackerParams) -> TrackedFront:
    c0 = -direction_sign(carriageway) * kmh_to_mps(params.front_speed_kmh)  # upstream
    return TrackedFront(m.key, m.t_s, m.x_m, c0, params.position_sd_m ** 2, 0.0,
                        kmh_to_mps(params.front_speed_sd_kmh) ** 2, [m.key], carriageway)


def track_fronts(messages: Iterable[JamFrontMessage], front: FrontType, carriageway: int, window_s: float,
                 own_id: int | None = None, params: TrackerParams = DEFAULT_PARAMS) -> list[TrackedFront]:
    """The live fronts of one type on one carriageway, from the messages (see module docstring);
    with ``params.pool_width_m`` > 0 each speed pooled with its partner front's (``pool_speeds``)."""
    messages = list(messages)
    fronts = _track_type(messages, front, carriageway, window_s, own_id, params.of(front))
    if params.pool_width_m > 0.0 and fronts and front in (FrontType.UPSTREAM, FrontType.DOWNSTREAM):
        other = FrontType.DOWNSTREAM if front == FrontType.UPSTREAM else FrontType.UPSTREAM
        pool_speeds(fronts, _track_type(messages, other, carriageway, window_s, own_id, params.of(other)),
                    front, carriageway, params)
    return fronts


def pool_speeds(fronts: list[TrackedFront], partners: list[TrackedFront], front: FrontType, carriageway: int,
                params: TrackerParams) -> None:
    """Both fronts of one jam move at about the same speed: the partner's speed estimate (the
    nearest partner on the jam side within ``pool_width_m`` at the front's time, with at least
    ``pool_min_support`` messages) is a measurement of the front's speed with the partner's
    speed variance (a Kalman update with H = [0, 1]; the position moves with the correlation).
    ``params``: of both types (``TrackerParams.of`` is applied here)."""
    sign = direction_sign(carriageway) * (1 if front == FrontType.UPSTREAM else -1)  # towards the jam
    other = FrontType.DOWNSTREAM if front == FrontType.UPSTREAM else FrontType.UPSTREAM
    p_other = params.of(other)
    for f in fronts:
        best, best_d = None, math.inf
        for g in partners:
            if g.n < params.pool_min_support:
                continue
            d = sign * (g.x_at(f.t_ref_s, p_other) - f.x_m)  # jam width: > 0 on the jam side
            if 0.0 <= d <= params.pool_width_m and d < best_d:
                best, best_d = g, d
        if best is None:
            continue
        _, _, g_cc = _propagate(best.p_xx, best.p_xc, best.p_cc, f.t_ref_s - best.t_ref_s, p_other)
        s = f.p_cc + g_cc
        k_x, k_c = f.p_xc / s, f.p_cc / s
        nu = best.c_at(f.t_ref_s, p_other) - f.c_mps
        f.x_m, f.c_mps = f.x_m + k_x * nu, f.c_mps + k_c * nu
        f.p_xx, f.p_xc, f.p_cc = f.p_xx - k_x * f.p_xc, f.p_xc - k_x * f.p_cc, f.p_cc - k_c * f.p_cc


def _track_type(messages: list[JamFrontMessage], front: FrontType, carriageway: int, window_s: float,
                own_id: int | None, params: TrackerParams) -> list[TrackedFront]:
    group = [m for m in messages
             if m.front == front and m.carriageway == carriageway and m.origin_id != own_id
             and math.isfinite(m.x_m) and math.isfinite(m.t_s)]
    if not group:
        return []
    newest = max(m.t_s for m in group)
    used = sorted((m for m in group if newest - m.t_s <= params.history_s),
                  key=lambda m: (m.t_s, m.origin_id, m.seq))
    fronts: list[TrackedFront] = []
    for m in used:
        best, best_d2 = None, math.inf
        for f in fronts:  # ties: the earlier front (creation order)
            nu, s = _innovation(f, m, params)
            if nu * nu / s < best_d2:
                best, best_d2 = f, nu * nu / s
        if best is None or best_d2 > params.gate_sigma ** 2:
            fronts.append(_new_front(m, carriageway, params))
        else:
            _update(best, m, params)
    return [f for f in fronts if newest - f.t_ref_s <= window_s]


@dataclass(frozen=True, slots=True)
class TrackedPrediction:
    """A Prediction of the chosen front (its ``front_id`` and ``position_sd_m`` set), with the
    chosen front's first message and the number of live fronts."""

    prediction: Prediction
    front_key: tuple[int, int]  # identity of the chosen front's first message
    front_id: int  # persistent id (FrontTracker), else derived from front_key
    position_sd_m: float  # sd of the front position where (when) the vehicle meets it, else now
    n_fronts: int  # live fronts of this type


_MEET_ITERATIONS = 30  # line_speed's meeting-time iterations (a paper run needs at most 11)
_MEET_TOL_S = 1e-6


def line_speed(f: TrackedFront, t_s: float, x_m: float, v_mps: float, carriageway: int,
               params: TrackerParams = DEFAULT_PARAMS) -> float:
    """Speed of the line through the front at t_ref and on its path where the vehicle (at x_m, v_mps
    at t_s) meets it, else where the front is at t_s: the secant of the relaxing path, found by
    iterating the meeting time (a contraction: the secant's speed changes by at most
    |c - c_char| / (2 tau) per second of meeting time); ``c_mps`` for the constant-speed model.
    ``params``: the front type's (``TrackerParams.of``)."""
    if math.isinf(params.speed_relaxation_s):
        return f.c_mps
    t_end, c_line = t_s, f.c_mps
    for _ in range(_MEET_ITERATIONS):
        dt = t_end - f.t_ref_s
        c_line = (f.x_at(t_end, params) - f.x_m) / dt if dt > 0.0 else f.c_mps
        _, _, t_hat, _ = meeting_point(f.x_m, f.t_ref_s, c_line, t_s, x_m, v_mps, carriageway)
        t_next = t_s + t_hat if t_hat is not None else t_s
        if abs(t_next - t_end) <= _MEET_TOL_S:
            break
        t_end = t_next
    return c_line


def choose_front(fronts: list[TrackedFront], t_s: float, x_m: float, v_mps: float, carriageway: int,
                 params: TrackerParams = DEFAULT_PARAMS) -> TrackedFront | None:
    """The first front the vehicle will meet; confirmed fronts first; else the nearest behind.
    ``params``: the front type's (``TrackerParams.of``)."""
    if not fronts:
        return None
    confirmed = [f for f in fronts if f.n >= params.min_support]
    pool = confirmed or fronts
    ahead = []
    behind = []
    for f in pool:
        c = line_speed(f, t_s, x_m, v_mps, carriageway, params)
        gap, _, t_hat, _ = meeting_point(f.x_m, f.t_ref_s, c, t_s, x_m, v_mps, carriageway)
        if t_hat is not None:
            ahead.append((t_hat, gap, f.key, f))
        else:
            behind.append((-gap, f.key, f))
    if ahead:
        return min(ahead, key=lambda a: a[:3])[3]
    return min(behind, key=lambda b: b[:2])[2]


def predict_tracked(messages: Iterable[JamFrontMessage], front: FrontType, t_s: float, x_m: float,
                    v_mps: float, carriageway: int, window_s: float, own_id: int | None = None,
                    params: TrackerParams = DEFAULT_PARAMS) -> TrackedPrediction | None:
    """The tracked prediction for ``front`` at ``t_s`` (None if there is no usable message)."""
    fronts = track_fronts(messages, front, carriageway, window_s, own_id, params)
    return _predict_from(fronts, front, t_s, x_m, v_mps, carriageway, params.of(front))


def _predict_from(fronts: list[TrackedFront], front: FrontType, t_s: float, x_m: float, v_mps: float,
                  carriageway: int, params: TrackerParams) -> TrackedPrediction | None:
    f = choose_front(fronts, t_s, x_m, v_mps, carriageway, params)
    if f is None:
        return None
    c = line_speed(f, t_s, x_m, v_mps, carriageway, params)
    gap, d_hat, t_hat, x_meet = meeting_point(f.x_m, f.t_ref_s, c, t_s, x_m, v_mps, carriageway)
    keys = tuple(sorted(f.keys))
    p = Prediction(t_s=t_s, front=int(front), x_ref_m=f.x_m, t_ref_s=f.t_ref_s, c_mps=c, n=len(keys),
                   keys=keys, x_m=x_m, v_mps=v_mps, carriageway=carriageway, gap_m=gap, d_hat_m=d_hat,
                   t_hat_s=t_hat, x_meet_m=x_meet)
    sd = f.sd_at(t_s + t_hat if t_hat is not None else t_s, params)
    fid = _derived_id(f.key)
    return TrackedPrediction(replace(p, front_id=fid, position_sd_m=sd), f.key, fid, sd, len(fronts))


def predict(messages: Iterable[JamFrontMessage], front: FrontType, t_s: float, x_m: float, v_mps: float,
            carriageway: int, window_s: float, own_id: int | None = None) -> Prediction | None:
    """Same call and result type as ``obu.core.predictor.predict``, by tracking fronts."""
    tp = predict_tracked(messages, front, t_s, x_m, v_mps, carriageway, window_s, own_id)
    return None if tp is None else tp.prediction


def _derived_id(key: tuple[int, int]) -> int:
    """A 16-bit id from the first message's identity (stable while that message is used)."""
    return ((key[0] * 40503) ^ key[1]) & 0xFFFF


class FrontTracker:
    """Ids that persist between cycles: a front keeps the id of the previous cycle's front with
    which it shares the most messages (ties: the smaller id); a front sharing none gets a new one."""

    def __init__(self, params: TrackerParams = DEFAULT_PARAMS) -> None:
        self.params = params
        self._next_id = 1
        self._ids: dict[int, dict[tuple[int, int], tuple[int, frozenset]]] = {}  # front type -> fronts

    def update(self, messages: Iterable[JamFrontMessage], front: FrontType, t_s: float, x_m: float,
               v_mps: float, carriageway: int, window_s: float,
               own_id: int | None = None) -> TrackedPrediction | None:
        fronts = track_fronts(messages, front, carriageway, window_s, own_id, self.params)
        ids = self._assign(int(front), fronts)
        tp = _predict_from(fronts, front, t_s, x_m, v_mps, carriageway, self.params.of(front))
        if tp is None:
            return None
        fid = ids[tp.front_key]
        return TrackedPrediction(replace(tp.prediction, front_id=fid), tp.front_key, fid, tp.position_sd_m,
                                 tp.n_fronts)

    def _assign(self, front: int, fronts: list[TrackedFront]) -> dict[tuple[int, int], int]:
        previous = self._ids.get(front, {})
        taken: set[int] = set()
        out: dict[tuple[int, int], int] = {}
        for f in fronts:  # creation order, so deterministic
            keys = frozenset(f.keys)
            shared = sorted(((-len(keys & old_keys), fid) for fid, old_keys in previous.values()
                             if fid not in taken and keys & old_keys))
            if shared:
                fid = shared[0][1]
            else:
                fid = self._next_id
                self._next_id += 1
            taken.add(fid)
            out[f.key] = fid
        self._ids[front] = {f.key: (out[f.key], frozenset(f.keys)) for f in fronts}
        return out
