"""mabench's own collision rule (``avoidance="plus"``, agent ``mpc_plus``): speed-profile gap acceptance.

The published rule (``published``) and mabench's first rule (``collision``, kept as
``avoidance="cautious"``) answer a conflict in one way only: stop before the crossing. In dense
traffic that is what makes an MPC wait until the episode ends: a gap that the car could take
by keeping its speed, or by slowing a little to pass behind a crossing car, is never taken.

This rule asks, every control step, *which speed can I drive at without conflict?*

1. Candidate speed profiles: from the current speed ``v``, accelerate (``accel``) or brake
   (``decel``) to a target ``c * v_cruise`` and hold it, for ``c`` in ``levels`` (fastest
   first; ``v_cruise`` is the caller's reference speed, e.g. the road's limit).
2. For each profile, the ego's arrival time at every route waypoint; each neighbour is
   predicted with constant velocity over ``horizon`` seconds; a neighbour conflicts with a
   profile when some predicted position within ``d_min`` of a waypoint is reached within
   ``time_gap`` of the ego (the close-pair test of ``mabench.conflicts``, with the ego's
   timing of that profile). Neighbours behind the ego in its own direction are ignored
   (they follow it), as in ``mabench.conflicts``.
3. The fastest conflict-free profile is tracked (speed weight ``w_v_active`` when it is below
   the nominal speed). If none is, the ego stops ``stop_margin`` metres before the nearest
   zone entry of a conflicting neighbour (``conflicts.speed_ramp``), unless it can no longer
   stop ``commit_distance`` before it (then it drives through at the fastest profile, as
   braking would leave it standing in the other's path) and the other car is not on the
   route already.
4. Hysteresis: after a step without a clear profile, a faster profile is taken only once it
   has been clear for ``release_steps`` steps in a row, so that one step of a flickering
   prediction does not send the car into a crossing it has just braked for.

``docs/mpc_plus.md`` says how the defaults were chosen (on seeds below 10,000, outside the
leaderboards').
"""
from __future__ import annotations

import numpy as np

from mabench._jit import njit
from mabench.conflicts import _arc_length, _may_come_close, speed_ramp

from .model import A_MAX

__all__ = ["PlusAvoidance", "profile_times"]

_SLACK = 1e-6


@njit
def _profile_time(s, v0, target, accel, decel):
    """Time [s] to cover arc length ``s`` from ``v0``, changing speed to ``target`` at
    ``accel`` (up) or ``decel`` (down), then holding it; inf if never (target 0)."""
    if target > v0:
        a = accel
    elif target < v0:
        a = -decel
    else:
        a = 0.0
    if a == 0.0:
        return s / v0 if v0 > 1e-9 else np.inf
    t1 = (target - v0) / a
    s1 = 0.5 * (v0 + target) * t1
    if s <= s1:
        disc = v0 * v0 + 2.0 * a * s
        if disc < 0.0:
            return np.inf
        return (-v0 + np.sqrt(disc)) / a
    if target <= 1e-9:
        return np.inf
    return t1 + (s - s1) / target


@njit
def _profile_times(s_path, v0, targets, accel, decel):
    out = np.empty((targets.shape[0], s_path.shape[0]))
    for p in range(targets.shape[0]):
        for k in range(s_path.shape[0]):
            out[p, k] = _profile_time(s_path[k], v0, targets[p], accel, decel)
    return out


def profile_times(s_path: np.ndarray, v0: float, targets: np.ndarray, accel: float, decel: float) -> np.ndarray:
    """(P, K) arrival times [s] at arc lengths ``s_path`` (K,) for each target speed (P,)."""
    return _profile_times(np.ascontiguousarray(s_path, dtype=float), float(v0),
                          np.ascontiguousarray(targets, dtype=float), float(accel), float(decel))


@njit
def _plan_kernel(path, nb, m, dt, time_gap, radius, d_min, t_ego, ignore_followers):
    """Per profile p and neighbour i: conflict[p, i]; per neighbour the zone entry arc length,
    and whether it is within ``d_min`` of the path now (on_path)."""
    n, k_len, n_prof = nb.shape[0], path.shape[0], t_ego.shape[0]
    conflict = np.zeros((n_prof, n), dtype=np.bool_)
    s_entry = np.full(n, np.inf)
    on_path = np.zeros(n, dtype=np.bool_)
    ox, oy = path[0, 0], path[0, 1]
    check_followers = False
    tx = ty = tangent_heading = 0.0
    if ignore_followers and k_len > 1:
        tx, ty = path[1, 0] - ox, path[1, 1] - oy
        norm = np.hypot(tx, ty)
        if norm > 1e-9:
            tx, ty = tx / norm, ty / norm
            tangent_heading = np.arctan2(ty, tx)
            check_followers = True
    s_path = _arc_length(path)
    t_end = (m - 1) * dt
    d2_min = d_min * d_min
    for i in range(n):
        x, y, vx, vy = nb[i, 1], nb[i, 2], nb[i, 3], nb[i, 4]
        rx, ry = x - ox, y - oy
        if not (nb[i, 0] > 0.5 and rx * rx + ry * ry <= radius * radius):
            continue
        if check_followers and rx * tx + ry * ty < 0.0 and np.cos(nb[i, 5] - tangent_heading) > 0.5:
            continue
        if not _may_come_close(x, y, t_end * vx, t_end * vy, path, d_min + _SLACK):
            continue
        k_first = k_len
        for j in range(m):
            t = j * dt
            px, py = x + t * vx, y + t * vy
            for k in range(k_len):
                dx, dy = px - path[k, 0], py - path[k, 1]
                if dx * dx + dy * dy < d2_min:
                    if k < k_first:
                        k_first = k
                    if j == 0:
                        on_path[i] = True
                    for p in range(n_prof):
                        if abs(t_ego[p, k] - t) < time_gap:
                            conflict[p, i] = True
        if k_first < k_len:
            s_entry[i] = s_path[k_first]
    return conflict, s_entry, on_path


class PlusAvoidance:
    """Speed-profile gap acceptance (module doc); the interface of ``CollisionAvoidance``.

    Args:
        levels: target speeds of the candidate profiles, as fractions of ``v_cruise``
            (fastest first).
        accel, decel: profile acceleration and braking [m/s^2].
        horizon: neighbour prediction horizon [s].
        dt: neighbour prediction step [s].
        time_gap: arrival-time margin of a close pair [s].
        radius: neighbours beyond this are ignored [m].
        d_min: centre distance of a close pair [m].
        stop_margin: stop this far before the zone entry [m].
        commit_distance: drive through a zone the ego cannot stop this far before [m].
        release_steps: steps a faster profile must stay clear before it is taken.
        w_v_active: speed weight while the tracked profile is below the nominal speed.

    Attributes:
        active: the tracked profile is below the nominal one (or the ego stops).
        level: index of the chosen profile in ``levels``, ``len(levels)`` for a stop.
        crossing: (2,) zone entry [m] the ego stops before, or None.
        last_conflicts: ``(conflict (P, n), s_entry (n,), on_path (n,))`` of the last update.
    """

    def __init__(
        self,
        levels: tuple[float, ...] = (1.0, 0.7, 0.4),
        accel: float = 4.0,
        decel: float = 3.0,
        horizon: float = 5.0,
        dt: float = 0.1,
        time_gap: float = 0.6,
        radius: float = 100.0,
        d_min: float = 3.5,
        stop_margin: float = 5.0,
        commit_distance: float = 3.5,
        release_steps: int = 2,
        w_v_active: float = 100.0,
    ) -> None:
        self.levels = np.asarray(levels, dtype=float)
        if self.levels.ndim != 1 or len(self.levels) < 1 or np.any(self.levels <= 0):
            raise ValueError(f"levels must be positive fractions, got {levels!r}")
        self.accel, self.decel = float(accel), float(decel)
        self.horizon, self.dt, self.time_gap = float(horizon), float(dt), float(time_gap)
        self.radius, self.d_min = float(radius), float(d_min)
        self.stop_margin, self.commit_distance = float(stop_margin), float(commit_distance)
        self.release_steps = int(release_steps)
        self.w_v_active = float(w_v_active)
        self.reset()

    def reset(self) -> None:
        self.active = False
        self.level = 0
        self.crossing: np.ndarray | None = None
        self.last_conflicts = None
        self._s_cross = np.inf
        self._clear = np.zeros(len(self.levels), dtype=int)  # consecutive clear steps per profile
        self._target = np.inf

    def update(self, state: np.ndarray, route: np.ndarray, neighbours: np.ndarray, v_cruise: float = 0.0) -> bool:
        path = np.ascontiguousarray(np.asarray(route, dtype=float)[:, :2])
        nb = np.ascontiguousarray(np.asarray(neighbours, dtype=float).reshape(-1, 6))
        v = max(float(state[3]), 0.0)
        v_cruise = max(float(v_cruise), 1.0)
        targets = self.levels * v_cruise
        s_path = _arc_length(path)
        t_ego = _profile_times(s_path, v, targets, self.accel, self.decel)
        m = int(round(self.horizon / self.dt)) + 1
        conflict, s_entry, on_path = _plan_kernel(path, nb, m, self.dt, self.time_gap, self.radius, self.d_min,
                                                  t_ego, True)
        self.last_conflicts = (conflict, s_entry, on_path)
        clear = ~conflict.any(axis=1)
        self._clear = np.where(clear, self._clear + 1, 0)
        previous = self.level
        # The fastest profile that is clear (and, if faster than last step's, clear long enough).
        level = len(self.levels)
        for p in range(len(self.levels)):
            if clear[p] and (p >= previous or self._clear[p] >= self.release_steps):
                level = p
                break
        self.crossing, self._s_cross = None, np.inf
        if level == len(self.levels):
            hit = conflict.any(axis=0)
            i = int(np.argmin(np.where(hit, s_entry, np.inf)))
            s_zone = float(s_entry[i])
            can_stop = s_zone - v * v / (2.0 * A_MAX) > self.commit_distance
            if not can_stop and not on_path[i]:
                level = 0  # committed: drive through
            else:
                self._s_cross = s_zone
                k = int(np.searchsorted(s_path, s_zone))
                self.crossing = path[min(k, len(path) - 1)].copy()
        self.level = level
        self._target = targets[level] if level < len(self.levels) else 0.0
        self.active = level > 0
        return self.active

    @property
    def s_cross(self) -> float:
        """Arc length [m] to the zone entry the ego stops before, inf if none."""
        return self._s_cross

    def reference_speed(self, v_nominal, v_now: float, n_points: int, ts: float) -> tuple[np.ndarray, float]:
        v_nom = np.broadcast_to(np.asarray(v_nominal, dtype=float), (n_points,))
        if not self.active:
            return v_nom.copy(), 1.0
        if self.level >= len(self.levels):
            ramp = speed_ramp(v_now, self._s_cross, n_points, ts, self.stop_margin, A_MAX)
            return np.minimum(v_nom, ramp), self.w_v_active
        k = np.arange(n_points) * ts
        v0, target = max(float(v_now), 0.0), self._target
        rate = self.accel if target > v0 else self.decel
        profile = v0 + np.sign(target - v0) * np.minimum(rate * k, abs(target - v0))
        return np.minimum(v_nom, profile), self.w_v_active
