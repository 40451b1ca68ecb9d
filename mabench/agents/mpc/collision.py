"""The cautious rule (``avoidance="cautious"``, mabench's first, not the paper's): a TTC-triggered
reference-speed change after the paper's Section III-A.3.

Every control step the ego's route is checked against constant-velocity predictions of its
neighbours (``mabench.conflicts.predict_conflicts``: crossing = entry of the ego route into
the neighbour's predicted corridor, conflict = a close pair reached within ``time_gap``).
A conflict *triggers* when the ego's time to the crossing is below ``ttc_threshold`` (3 s)
and the ego can still stop before it (see ``commit_distance``). While triggered, and for
``memory_steps`` (10 steps = 1 s) after the last trigger, the MPC tracks a linear ramp from
the current speed to 0 that ends ``stop_margin`` metres before the crossing
(``conflicts.speed_ramp``) with the speed weight ``w_v = 100`` instead of 1.

Because the ego is predicted as if it set off (or kept going) *now*, accelerating to its
cruise speed, and every neighbour's conflict zone is checked over the whole route ahead, a
stopped ego only enters the junction when its whole crossing sequence (near lane, far lane,
merge into the exit lane) is clear: the gap-acceptance check at the stop line.

Where the defaults deviate from the published numbers, and why (the measurements behind each,
with Pure MPC on ``intersection-easy``, are in docs/decisions.md, "MPC and collision avoidance"):

- ``horizon = 5 s`` (published: 3 s). The left turn crosses two lanes and merges into a third;
  from the stop line the ego needs about 3 s to clear the far lane. With 3 s the far lane's
  car was not yet predicted when the ego entered, and the ego stopped between the lanes and
  was clipped. 5 s covers the whole crossing sequence plus the 0.8 s gap; all other published
  numbers (0.8 s time gap, 3 s TTC threshold, ~1 s memory, w_v = 100) are kept.
- ``d_min = 3.5 m`` (the published code's proximity test uses about 2.5 m): two half widths
  plus 1.5 m, below the 4 m lane width so parallel lanes never cross.
- ``stop_margin = 7 m``: ego half length 2.5 m + ~1.5 m tracking slack + 3 m so that the ego's
  nose stays out of the corridor at an oblique (merging) approach (5 m let one collision through).
- ``ego_accel = 4 m/s^2``: the ego's predicted acceleration from a standstill (the MPC uses
  up to its 5 m/s^2 bound); a bit below the bound so that ``t_ego`` errs on the late side
  (5 m/s^2 measured no better).
- ``commit_distance = 3.5 m``: not in the paper. A crossing the ego can no longer stop more
  than this before is driven through instead of braked for (braking there leaves the ego
  standing in the other car's path), unless the other car is on the route already.

The remaining failures are timeouts (13 s episodes, the ego needs 7.6 s at v_ref): a stream
of oncoming traffic with the conservative published rule (0.8 s gap on top of the vehicles'
extent) and the 1 s memory after the last car.
"""

from __future__ import annotations

import numpy as np

from mabench.conflicts import Conflicts, arc_length, lowered_reference, predict_conflicts, speed_ramp

from .model import A_MAX

__all__ = ["CollisionAvoidance"]


class CollisionAvoidance:
    """Conflict detection with memory, and the reference-speed profile it implies.

    Args:
        ttc_threshold: trigger when the ego's time to the crossing is below this [s]
            (3 s, published).
        time_gap: ... and some close pair is reached within this of each other [s]
            (0.8 s, published code).
        horizon: neighbour prediction horizon [s] (5 s; published 3 s, see the module doc).
        dt: neighbour prediction step [s] (0.1 s, the control step).
        radius: neighbours beyond this distance are ignored [m] (100 m, published).
        d_min: proximity threshold between a predicted neighbour position and a route
            waypoint [m] (3.5 m, see the module doc).
        memory_steps: control steps a conflict stays active after its last trigger
            (10 = 1 s, published "about 1 s"; it bridges steps where a prediction flickers).
        stop_margin: the ramp stops this far before the crossing [m] (7 m, module doc).
        w_v_active: speed-tracking weight while a conflict is active (100, published; 1 otherwise).
        ego_accel: predicted ego acceleration up to the cruise speed [m/s^2] (4, module doc).
        commit_distance: no trigger for a crossing the ego cannot stop at least this far
            before at full braking, unless the other car is on the route now [m] (3.5 m,
            module doc).

    Attributes:
        active: whether a conflict is active after the last ``update``.
        last_conflicts: the ``Conflicts`` of the last ``update`` (None before).
        crossing: (2,) global position [m] of the crossing being yielded to, or None.
    """

    def __init__(
        self,
        ttc_threshold: float = 3.0,
        time_gap: float = 0.8,
        horizon: float = 5.0,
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
            v_cruise: the speed the ego accelerates to when nothing holds it back [m/s]
                (the caller's reference speed); 0 predicts the ego at constant speed.
        """
        c = predict_conflicts(
            route,
            float(state[3]),
            neighbours,
            self.horizon,
            self.dt,
            self.time_gap,
            self.radius,
            self.d_min,
            ego_accel=self.ego_accel,
            ego_cruise=float(v_cruise),
        )
        self.last_conflicts = c
        # A zone the ego can no longer stop before (with the margin) is committed to: braking
        # there would leave it standing in the other car's path. Unless the other car is on
        # the route already (standing or crossing in front): there is no driving through it.
        v = max(float(state[3]), 0.0)
        can_stop = (c.s - v * v / (2.0 * A_MAX) > self.commit_distance) | c.on_path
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
        cap = speed_ramp(v_now, self._s_cross, n_points, ts, self.stop_margin, A_MAX) if self.active else None
        return lowered_reference(v_nominal, n_points, cap, self.w_v_active)
