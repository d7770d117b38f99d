"""Two-carriageway IDM + MOBIL freeway, vectorised with numpy (pure: time and the seed are inputs).

One ``step()`` advances ``dt_s`` in phases from the complete old state, as MovSim's
``RoadNetwork.timeStep`` does:

1. lane changes: MOBIL on a snapshot of the old state (``mobil.mobil_targets``); the simultaneous
   changes are then re-checked on the new configuration and a change is undone if its actual new
   follower would have to brake harder than ``b_safe`` or a gap would be negative;
2. accelerations: IDM for every vehicle behind its leader in the (new) lane;
3. positions: ballistic update ``x += v dt + a dt^2 / 2``, ``v += a dt``; a vehicle that would
   reach negative speed stops inside the step after ``-v^2 / (2 a)`` (no negative speed);
4. free outflow: a vehicle whose front passes the downstream end leaves;
5. inflow (MovSim-like insertion): each lane of each upstream end accumulates its demand
   ``q dt``; when at least one vehicle waits, the next one (its desired speed and equipment drawn
   from the one seeded Generator) enters with speed ``v = min(v0, v_last)`` if the gap to the last
   vehicle of the lane is at least the IDM desired gap ``s0 + v T`` for that speed. So it enters
   consistent with the traffic it joins. It is placed up to ``v dt`` into the road (as far as the gap
   allows) to account for the time it waited within the step; the backlog is kept, never dropped.

With ``[traffic] initial = "equilibrium"`` the road starts full at the equilibrium of its demand
(``simbridge.traffic.prefill``); those vehicles are in the first step's ``entered``.

The temporary blockage is a standing zero-length obstacle on the blocked lanes, seen as leader by
every vehicle upstream of it, except those already too close to stop at ``b_safe`` at its onset.

Usage (``simbridge.traffic.backend.TrafficBackend``, the interface every backend offers)::

    engine = TrafficEngine(scenario.traffic, seed)      # or TrafficEngine.from_scenario(scenario)
    res = engine.step()        # res.entered / res.left: vids (np.ndarray) entered / left this step
    engine.t_s, engine.dt_s    # time after the last step [s], step [s]
    snap = engine.snapshot()   # arrays sorted by vid: vid, carriageway, lane, x_m, v_mps, a_mps2, equipped
    # vehicle ids: unique ints in insertion order, starting at 0; also stats(), close()
"""

from __future__ import annotations

from typing import Any

import numpy as np

from simbridge.traffic.ballistic import ballistic_update
from simbridge.traffic.idm import idm_accel_free, idm_free_term
from simbridge.traffic.mobil import mobil_targets
from simbridge.traffic.prefill import equilibrium_fill
from simbridge.traffic.road import Snapshot, StepResult, TrafficConfig, road_x_m

_EMPTY_I = np.zeros(0, dtype=np.int64)
_EMPTY_F = np.zeros(0)


class TrafficEngine:
    """The traffic world; see the module docstring for the update rule."""

    def __init__(self, config: TrafficConfig, seed: int = 0) -> None:
        road = config.road
        if not (config.dt_s > 0.0 and road.length_m > 0.0 and road.lanes >= 1
                and road.carriageways in (1, 2)):
            raise ValueError(f"invalid traffic config: dt_s={config.dt_s}, road={road}")
        if len(config.inflow_veh_h_lane) < road.carriageways:
            raise ValueError(f"inflow_veh_h_lane={config.inflow_veh_h_lane}: one value per carriageway")
        self.config = config
        self.dt_s = float(config.dt_s)
        self.t_s = 0.0
        self.steps = 0
        self._rng = np.random.default_rng(seed)
        self._lanes = int(road.lanes)
        self._n_cw = int(road.carriageways)
        self._length_m = float(road.length_m)
        self._stride = self._length_m + 10_000.0  # key = group * stride + s keeps lanes apart
        n_groups = self._n_cw * self._lanes
        q = np.zeros(n_groups)
        for cw in range(self._n_cw):
            q[cw * self._lanes:(cw + 1) * self._lanes] = config.inflow_veh_h_lane[cw] / 3600.0
        self._q_veh_s = q
        self._q_dt_arr = q * self.dt_s  # demand per step and lane
        self._q_dt = self._q_dt_arr.tolist()
        self._queue_list = [0.0] * n_groups  # vehicles waiting at each lane's entrance
        self._pending: list[tuple[float, bool] | None] = [None] * n_groups  # drawn, not yet entered
        self.entered_per_group = np.zeros(n_groups, dtype=np.int64)
        self.demand_per_group = np.zeros(n_groups)
        self.lane_change_count = 0
        self.reverted_lane_changes = 0
        self._next_vid = 0
        # state arrays, in vid order (vehicles enter with increasing vid and are only deleted)
        self._vid = _EMPTY_I.copy()
        self._cw = np.zeros(0, dtype=np.int8)
        self._gbase = _EMPTY_I.copy()  # carriageway * lanes (int64): group = _gbase + lane
        self._lane = np.zeros(0, dtype=np.int8)
        self._s = np.zeros(0)
        self._v = np.zeros(0)
        self._a = np.zeros(0)
        self._v0 = np.zeros(0)
        self._equipped = np.zeros(0, dtype=bool)
        self._exempt = np.zeros(0, dtype=bool)  # passes the blockage (too close at its onset)
        self._blockage_was_active = False
        self._ar = np.arange(0)  # 0, 1, 2, ... (views of it replace per-step np.arange calls)
        # a prefilled road's vehicles are on it at t = 0 and count as entered in the first step
        self._initial = self.add_vehicles(*equilibrium_fill(config, self._rng)) \
            if config.initial != "empty" else _EMPTY_I

    @classmethod
    def from_scenario(cls, scenario: Any) -> TrafficEngine:
        return cls(scenario.traffic, scenario.seed)
    @property
    def n_vehicles(self) -> int:
        return int(self._vid.size)

    @property
    def vehicles_entered(self) -> int:
        """Vehicles inserted so far (the next vid)."""
        return self._next_vid

    @property
    def v0_mps(self) -> np.ndarray:
        """Desired speeds of the vehicles on the road, sorted by vid (read-only view)."""
        return self._v0

    def snapshot(self) -> Snapshot:
        """The state after the last step (cheap: a handful of small array operations)."""
        return Snapshot(
            t_s=self.t_s,
            vid=self._vid,
            carriageway=self._cw,
            lane=self._lane,
            x_m=road_x_m(self._cw, self._s, self._length_m),
            v_mps=self._v,
            a_mps2=self._a,
            equipped=self._equipped,
        )

    def stats(self) -> dict[str, int]:  # counters for the run summary (TrafficBackend.stats)
        return {"lane_changes": self.lane_change_count, "lane_changes_reverted": self.reverted_lane_changes}

    def close(self) -> None:  # nothing to release (TrafficBackend.close)
        pass

    def delivered_inflow(self) -> dict[str, list[float]]:
        """Entered vehicles and demand per carriageway (sums over lanes) so far."""
        lanes = self._lanes
        ent = [float(self.entered_per_group[c * lanes:(c + 1) * lanes].sum()) for c in range(self._n_cw)]
        dem = [float(self.demand_per_group[c * lanes:(c + 1) * lanes].sum()) for c in range(self._n_cw)]
        return {"entered": ent, "demand": dem}

    def add_vehicles(self, carriageway: np.ndarray, lane: np.ndarray, x_m: np.ndarray, v_mps: np.ndarray,
                     v0_mps: np.ndarray | None = None, equipped: np.ndarray | None = None) -> np.ndarray:
        """Place vehicles directly (initial conditions, benchmarks); returns their new vids.

        Desired speeds and equipment not given are drawn from the engine's Generator. The caller
        is responsible for non-overlapping positions.
        """
        cw = np.asarray(carriageway, dtype=np.int8)
        k = cw.size
        d = self.config.drivers
        if v0_mps is None:
            v0_mps = np.clip(self._rng.normal(d.v0_mean_mps, d.v0_sd_mps, k), d.v0_min_mps, d.v0_max_mps)
        if equipped is None:
            equipped = self._rng.random(k) < self.config.alpha
        vids = np.arange(self._next_vid, self._next_vid + k, dtype=np.int64)
        self._next_vid += k
        self._vid = np.concatenate((self._vid, vids))
        self._cw = np.concatenate((self._cw, cw))
        self._gbase = np.concatenate((self._gbase, cw.astype(np.int64) * self._lanes))
        self._lane = np.concatenate((self._lane, np.asarray(lane, dtype=np.int8)))
        s = np.where(cw == 0, np.asarray(x_m, float), self._length_m - np.asarray(x_m, float))
        self._s = np.concatenate((self._s, s))
        self._v = np.concatenate((self._v, np.asarray(v_mps, float)))
        self._a = np.concatenate((self._a, np.zeros(k)))
        self._v0 = np.concatenate((self._v0, np.asarray(v0_mps, float)))
        self._equipped = np.concatenate((self._equipped, np.asarray(equipped, dtype=bool)))
        self._exempt = np.concatenate((self._exempt, np.zeros(k, dtype=bool)))
        return vids

    def _obstacles(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        blk = self.config.blockage
        if blk is None or not blk.active(t_s) or blk.carriageway >= self._n_cw:
            return _EMPTY_F, _EMPTY_I
        lanes = np.array([ln for ln in blk.lanes if 0 <= ln < self._lanes], dtype=np.int64)
        s_b = blk.x_m if blk.carriageway == 0 else self._length_m - blk.x_m
        # an obstacle's "front" sits one vehicle length ahead so that its rear is at s_b
        s_front = np.full(lanes.size, s_b + self.config.drivers.length_m)
        return s_front, blk.carriageway * self._lanes + lanes

    def _sorted_state(self, group_veh: np.ndarray, obs_s: np.ndarray, obs_g: np.ndarray
                      ) -> dict[str, np.ndarray]:
        """Vehicles plus obstacles, sorted by (group, s), with leader/follower indices."""
        n = self._vid.size
        group = np.concatenate((group_veh, obs_g)) if obs_g.size else group_veh
        s = np.concatenate((self._s, obs_s)) if obs_g.size else self._s
        key = group * self._stride + s
        order = np.argsort(key, kind="stable")
        key_s = key[order]
        g_s = group[order]
        m = order.size
        is_veh = order < n
        same_next = np.zeros(m, dtype=bool)
        if m > 1:
            same_next[:-1] = g_s[1:] == g_s[:-1]
        if self._ar.size < m + 2:
            self._ar = np.arange(2 * m + 2)
        ar = self._ar
        lead = np.where(same_next, ar[1:m + 1], -1)
        if obs_g.size:
            # exempt vehicles look through the obstacle to the vehicle beyond it
            ex = np.zeros(m, dtype=bool)
            ex[is_veh] = self._exempt[order[is_veh]]
            nxt = np.minimum(ar[1:m + 1], m - 1)
            through = ex & same_next & ~is_veh[nxt]
            if through.any():
                nxt2 = np.minimum(ar[2:m + 2], m - 1)
                ok2 = np.zeros(m, dtype=bool)
                ok2[:-2] = g_s[2:] == g_s[:-2]
                lead = np.where(through, np.where(ok2, nxt2, -1), lead)
        follow = np.empty(m, dtype=np.int64)
        if m:
            follow[0] = -1
            follow[1:] = np.where(same_next[:-1], ar[:m - 1], -1)
        return {"order": order, "key": key_s, "group": g_s, "s": s[order], "is_veh": is_veh,
                "lead": lead, "follow": follow, "n_obs": obs_g.size}

    def _accelerations(self, st: dict[str, np.ndarray], v_s: np.ndarray, free_s: np.ndarray) -> np.ndarray:
        """IDM accelerations of the sorted entries; ``free_s``: their free-road terms (``idm_free_term``)."""
        d = self.config.drivers
        lead = st["lead"]
        has = lead >= 0
        ld = np.where(has, lead, 0)
        s = st["s"]
        gap = np.where(has, s[ld] - d.length_m - s, np.inf)
        # no mask on dv: with an infinite gap the IDM interaction term is 0 for any finite dv
        acc = idm_accel_free(gap, v_s, v_s - v_s[ld], free_s, d.time_gap_s, d.s0_m, d.a_mps2, d.b_mps2)
        return np.where(st["is_veh"], acc, 0.0) if st["n_obs"] else acc

    def step(self) -> StepResult:
        """Advance by ``dt_s``; returns the vids that entered and left in this step."""
        dt = self.dt_s
        n = self._vid.size
        obs_s, obs_g = self._obstacles(self.t_s)
        active = obs_g.size > 0
        if active and not self._blockage_was_active:
            self._mark_exempt(obs_s, obs_g)
        self._blockage_was_active = active

        n_obs = obs_g.size
        v_ext = np.concatenate((self._v, np.zeros(n_obs))) if n_obs else self._v
        v0_ext = np.concatenate((self._v0, np.ones(n_obs))) if n_obs else self._v0
        # the free-road IDM term depends on the vehicle only: computed once per step, then gathered
        free_ext = idm_free_term(v_ext, v0_ext, self.config.drivers.delta)
        group = self._gbase + self._lane

        # phase 1: lane changes decided on the old state
        new_lane, st, acc_s, changes = self._lane_changes(group, obs_s, obs_g, v_ext, free_ext)

        # phase 2: accelerations (acc_s already belongs to the final configuration)
        acc = np.empty(n)
        if n_obs:
            acc[st["order"][st["is_veh"]]] = acc_s[st["is_veh"]]
        else:
            acc[st["order"]] = acc_s

        # phase 3: ballistic positions from the complete old state
        s_new, v_new = ballistic_update(self._s, self._v, acc, dt)

        # phase 4: free outflow
        gone = s_new > self._length_m
        left = self._vid[gone] if gone.any() else _EMPTY_I

        # phase 5: inflow (uses the updated positions of the vehicles that stay)
        ins = self._insertions(s_new, v_new, gone, st, obs_s)

        if left.size:
            self._keep(~gone, new_lane, s_new, v_new, acc)
        else:
            self._lane, self._s, self._v, self._a = new_lane, s_new, v_new, acc
        entered = self._append(ins) if ins else _EMPTY_I
        if self.steps == 0 and self._initial.size:
            entered = np.concatenate((self._initial, entered))
        self.lane_change_count += changes
        self.steps += 1
        self.t_s = round(self.steps * dt, 9)  # no drift: t is steps * dt
        return StepResult(t_s=self.t_s, entered=entered, left=left, lane_changes=changes)

    def _lane_changes(self, group: np.ndarray, obs_s: np.ndarray, obs_g: np.ndarray, v_ext: np.ndarray,
                      free_ext: np.ndarray) -> tuple[np.ndarray, dict[str, Any], np.ndarray, int]:
        """MOBIL on the old state, verified: (new lanes, sorted state, accelerations in the sorted
        order of the final configuration, number of changes)."""
        cfg = self.config
        st = self._sorted_state(group, obs_s, obs_g)
        order = st["order"]
        v_s = v_ext[order]
        free_s = free_ext[order]
        acc_s = self._accelerations(st, v_s, free_s)
        changes = 0
        new_lane = self._lane
        if cfg.mobil.enabled and self._lanes > 1 and self._vid.size > 0:
            if obs_g.size:
                lane_s = np.zeros(order.size, dtype=np.int64)
                lane_s[st["is_veh"]] = self._lane[order[st["is_veh"]]]
            else:
                lane_s = self._lane[order].astype(np.int64)
            tgt_s = mobil_targets(st["key"], st["group"], lane_s, st["s"], v_s, None, acc_s, st["is_veh"],
                                  st["lead"], st["follow"], self._lanes, self._stride, cfg.drivers, cfg.mobil,
                                  free_s=free_s)
            moved_s = tgt_s != lane_s
            if moved_s.any():
                new_lane = self._lane.copy()
                veh_idx = order[moved_s]
                new_lane[veh_idx] = tgt_s[moved_s]
                new_lane, st, v_s, acc_s, changes = self._verify_changes(
                    new_lane, veh_idx, obs_s, obs_g, v_ext, free_ext)
        return new_lane, st, acc_s, changes

    def _keep(self, keep: np.ndarray, new_lane: np.ndarray, s_new: np.ndarray, v_new: np.ndarray,
              acc: np.ndarray) -> None:
        for name in ("_vid", "_cw", "_gbase", "_v0", "_equipped", "_exempt"):
            setattr(self, name, getattr(self, name)[keep])
        self._lane, self._s, self._v, self._a = new_lane[keep], s_new[keep], v_new[keep], acc[keep]

    def _append(self, ins: list[tuple]) -> np.ndarray:
        """Add the inserted vehicles (carriageway, lane, s, v, v0, equipped); their new vids."""
        k = len(ins)
        lanes = self._lanes
        entered = np.arange(self._next_vid, self._next_vid + k, dtype=np.int64)
        self._next_vid += k
        self._vid = np.concatenate((self._vid, entered))
        self._cw = np.concatenate((self._cw, np.array([i[0] for i in ins], dtype=np.int8)))
        self._gbase = np.concatenate((self._gbase, np.array([i[0] * lanes for i in ins], dtype=np.int64)))
        self._lane = np.concatenate((self._lane, np.array([i[1] for i in ins], dtype=np.int8)))
        self._s = np.concatenate((self._s, np.array([i[2] for i in ins])))
        self._v = np.concatenate((self._v, np.array([i[3] for i in ins])))
        self._a = np.concatenate((self._a, np.zeros(k)))
        self._v0 = np.concatenate((self._v0, np.array([i[4] for i in ins])))
        self._equipped = np.concatenate((self._equipped, np.array([i[5] for i in ins], dtype=bool)))
        self._exempt = np.concatenate((self._exempt, np.zeros(k, dtype=bool)))
        return entered

    def _verify_changes(self, new_lane: np.ndarray, changed: np.ndarray, obs_s: np.ndarray,
                        obs_g: np.ndarray, v_ext: np.ndarray, free_ext: np.ndarray) -> tuple[Any, ...]:
        """Undo simultaneous changes that are unsafe in the configuration they produce together."""
        b_safe = self.config.mobil.b_safe_mps2
        length = self.config.drivers.length_m
        n = self._vid.size
        changed_mask = np.zeros(n, dtype=bool)
        changed_mask[changed] = True
        for attempt in range(4):
            group = self._gbase + new_lane
            st = self._sorted_state(group, obs_s, obs_g)
            order = st["order"]
            v_s = v_ext[order]
            acc_s = self._accelerations(st, v_s, free_ext[order])
            is_veh = st["is_veh"]
            ch_s = np.zeros(order.size, dtype=bool)
            ch_s[is_veh] = changed_mask[order[is_veh]]
            if not ch_s.any():
                break
            fol = st["follow"]
            has_f = fol >= 0
            f = np.where(has_f, fol, 0)
            s = st["s"]
            f_veh = has_f & is_veh[f]
            bad = ch_s & f_veh & ((acc_s[f] < -b_safe) | (s - length - s[f] < 0.0))
            ld = st["lead"]
            has_l = ld >= 0
            lidx = np.where(has_l, ld, 0)
            bad |= ch_s & has_l & (s[lidx] - length - s < 0.0)
            if not bad.any():
                break
            undo = order[bad]
            if attempt == 3:
                undo = order[ch_s]  # give up on this step's changes altogether
            new_lane = new_lane.copy()
            new_lane[undo] = self._lane[undo]
            changed_mask[undo] = False
            self.reverted_lane_changes += int(undo.size)
        group = self._gbase + new_lane
        if attempt == 3:
            st = self._sorted_state(group, obs_s, obs_g)
            order = st["order"]
            v_s = v_ext[order]
            acc_s = self._accelerations(st, v_s, free_ext[order])
        return new_lane, st, v_s, acc_s, int(changed_mask.sum())

    def _mark_exempt(self, obs_s: np.ndarray, obs_g: np.ndarray) -> None:
        """At the blockage onset: vehicles that cannot stop before it at b_safe pass it."""
        if self._vid.size == 0:
            return
        b = self.config.mobil.b_safe_mps2
        group = self._gbase + self._lane
        rear = obs_s[0] - self.config.drivers.length_m
        in_lane = np.isin(group, obs_g)
        upstream = self._s <= rear
        too_close = (rear - self._s) < self._v * self._v / (2.0 * b) + self.config.drivers.s0_m
        self._exempt = self._exempt | (in_lane & upstream & too_close)

    def _insertions(self, s_new: np.ndarray, v_new: np.ndarray, gone: np.ndarray, st: dict[str, np.ndarray],
                    obs_s: np.ndarray) -> list[tuple[int, int, float, float, float, bool]]:
        """Phase 5; ``st`` is the sorted state of this step's final lanes (order within a lane is
        kept by the position update, so a lane's first entry is its upstream-most vehicle)."""
        cfg = self.config
        d = cfg.drivers
        dt = self.dt_s
        # a few lanes: plain Python floats (the same IEEE sums as the array ops, less overhead)
        queue = self._queue_list
        for g, q_dt in enumerate(self._q_dt):
            queue[g] += q_dt
        self.demand_per_group += self._q_dt_arr
        out: list[tuple[int, int, float, float, float, bool]] = []
        if max(queue) < 1.0:
            return out
        waiting = np.array([g for g, w in enumerate(queue) if w >= 1.0], dtype=np.int64)
        n = s_new.size
        g_sorted = st["group"]
        first = np.searchsorted(g_sorted, waiting, side="left")
        for g, f in zip(waiting.tolist(), first.tolist(), strict=True):
            cw, lane = divmod(g, self._lanes)
            if self._pending[g] is None:
                # min/max on the Python float: the same value as np.clip, without its overhead
                v0 = min(max(float(self._rng.normal(d.v0_mean_mps, d.v0_sd_mps)), d.v0_min_mps), d.v0_max_mps)
                self._pending[g] = (v0, bool(self._rng.random() < cfg.alpha))
            v0, equipped = self._pending[g]  # type: ignore[misc]
            leader_s = leader_v = None
            if f < g_sorted.size and g_sorted[f] == g:
                e = int(st["order"][f])
                if e >= n:  # an obstacle is the upstream-most entry of this lane
                    leader_s, leader_v = float(obs_s[e - n]), 0.0
                elif not gone[e]:  # (if it left, every vehicle of the lane left)
                    leader_s, leader_v = float(s_new[e]), float(v_new[e])
            if leader_s is not None and leader_v is not None:
                rear = leader_s - d.length_m
                v_in = min(v0, leader_v)
                need = d.s0_m + v_in * d.time_gap_s
                if rear < need:
                    continue  # the vehicle keeps waiting (the backlog is never dropped)
                s_in = min(rear - need, v_in * dt)
            else:
                v_in, s_in = v0, 0.0
            queue[g] -= 1.0
            self.entered_per_group[g] += 1
            self._pending[g] = None
            out.append((cw, lane, s_in, v_in, v0, equipped))
        return out
