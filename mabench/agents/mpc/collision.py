"""TTC-triggered reference-speed change (paper Section III-A.3; SPEC section 3).

Every control step the ego's route is checked against constant-velocity predictions of its
neighbours (``mabench.conflicts``). A crossing triggers when the ego's time to it is below
``ttc_threshold`` (3 s) and both vehicles reach it within ``time_gap`` (0.8 s). While
triggered, and for ``memory_steps`` (10 steps = 1 s) after the last trigger, the MPC tracks a
linear ramp from the current speed to 0 that ends ``stop_margin`` metres before the crossing
(``conflicts.speed_ramp``) with the speed weight ``w_v = 100`` instead of 1.
"""
from __future__ import annotations

import numpy as np

from mabench.conflicts import Conflicts, arc_length, predict_conflicts, speed_ramp

from .model import A_MAX

__all__ = ["CollisionAvoidance"]


class CollisionAvoidance:
    """Conflict detection with memory, and the reference-speed profile it implies.

    Args:
        ttc_threshold: trigger when the ego's time to the crossing is below this [s].
        time_gap: ... and the arrival times differ by less than this [s].
        horizon: neighbour prediction horizon [s].
        dt: neighbour prediction step [s].
        radius: neighbours beyond this distance are ignored [m].
        d_min: proximity threshold for a crossing [m].
        memory_steps: control steps a conflict stays active after its last trigger (10 = 1 s).
        stop_margin: the ramp stops this far before the crossing [m].
        w_v_active: speed-tracking weight while a conflict is active (1 otherwise).

    Attributes:
        active: whether a conflict is active after the last ``update``.
        last_conflicts: the ``Conflicts`` of the last ``update`` (None before).
        crossing: (2,) global position [m] of the crossing being yielded to, or None.
    """

    def __init__(
        self,
        ttc_threshold: float = 3.0,
        time_gap: float = 0.8,
        horizon: float = 3.0,
        dt: float = 0.1,
        radius: float = 100.0,
        d_min: float = 3.5,
        memory_steps: int = 10,
        stop_margin: float = 7.0,
        w_v_active: float = 100.0,
        ego_accel: float = 4.0,
        commit_distance: float = 3.5,
    ) -> None:
        self.commit_distance = float(commit_distance)
        self.ego_accel = float(ego_accel)
        self.ttc_threshold = float(ttc_threshold)
        self.time_gap = float(time_gap)
        self.horizon = float(horizon)
        self.dt = float(dt)
        self.radius = float(radius)
        self.d_min = float(d_min)
        self.memory_steps = int(memory_steps)
        self.stop_margin = float(stop_margin)
        self.w_v_active = float(w_v_active)
        self.reset()

    def reset(self) -> None:
        """Forget any active conflict (new episode)."""
        self.active = False
        self.last_conflicts: Conflicts | None = None
        self.crossing: np.ndarray | None = None
        self._steps_since = self.memory_steps + 1  # steps since the last trigger
        self._s_cross = np.inf

    def update(self, state: np.ndarray, route: np.ndarray, neighbours: np.ndarray, v_cruise: float = 0.0) -> bool:
        """Check for conflicts at this step; returns whether a conflict is active.

        Args:
            state: (4,) ego [x, y, heading, speed].
            route: (K, 3) ego route [x, y, heading], starting at the ego's projection.
            neighbours: (9, 6) [presence, x, y, vx, vy, heading].
        """
        c = predict_conflicts(route, float(state[3]), neighbours, self.horizon, self.dt,
                              self.time_gap, self.radius, self.d_min,
                              ego_accel=self.ego_accel, ego_cruise=float(v_cruise))
        self.last_conflicts = c
        # A crossing the ego can no longer stop before (with the margin) is committed to:
        # braking there would leave it standing in the other car's path.
        v = max(float(state[3]), 0.0)
        can_stop = c.s - v * v / (2.0 * A_MAX) > self.commit_distance
        triggered = c.is_conflict & (c.t_ego < self.ttc_threshold) & can_stop
        if triggered.any():
            i = int(np.argmin(np.where(triggered, c.s, np.inf)))
            self.crossing = c.points[i].copy()
            self._s_cross = float(c.s[i])
            self._steps_since = 0
        else:
            self._steps_since += 1
            if self._steps_since <= self.memory_steps and self.crossing is not None:
                # Remembered conflict: the crossing is fixed in space, the ego has moved on.
                xy = np.asarray(route, dtype=float)[:, :2]
                k = int(np.argmin(np.sum((xy - self.crossing) ** 2, axis=1)))
                self._s_cross = float(arc_length(xy)[k])
        self.active = self._steps_since <= self.memory_steps
        if not self.active:
            self.crossing, self._s_cross = None, np.inf
        return self.active

    @property
    def s_cross(self) -> float:
        """Arc length [m] from the ego to the active crossing along its route, inf if none."""
        return self._s_cross

    def reference_speed(self, v_nominal, v_now: float, n_points: int, ts: float) -> tuple[np.ndarray, float]:
        """Reference-speed profile (n_points,) [m/s] and speed weight w_v for the MPC.

        Without an active conflict: ``v_nominal`` (scalar or (n_points,)) and w_v = 1. With
        one: ``min(v_nominal, speed_ramp(...))`` (the collision logic can only lower the
        speed, as in the published MPC-RL code) and ``w_v_active``.
        """
        v_nom = np.broadcast_to(np.asarray(v_nominal, dtype=float), (n_points,))
        if not self.active:
            return v_nom.copy(), 1.0
        ramp = speed_ramp(v_now, self._s_cross, n_points, ts, self.stop_margin, A_MAX)
        return np.minimum(v_nom, ramp), self.w_v_active
