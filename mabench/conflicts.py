"""Predicted path conflicts between one vehicle and its neighbours (paper Section III-A.3).

The MPC's collision avoidance, the MPC-RL features (distance to the nearest predicted
conflict) and the renderer all ask the same question: *where does a neighbour's predicted
path cross my route, and do we both get there at about the same time?*

- The ego is predicted **along its route** (arc-length spaced waypoints ``k``): it reaches
  waypoint ``k`` (arc length ``s_k``) at ``t_ego(s_k)``, from its current speed (floored at
  ``min_speed``), accelerating at ``ego_accel`` up to ``ego_cruise`` (what it does when
  nothing holds it back; ``0, 0``: constant speed).
- Each present neighbour within ``radius`` is predicted with **constant velocity** from its
  ``(x, y, vx, vy)`` at ``t_j = j * dt``, ``j = 0 .. round(horizon / dt)`` (paper:
  ``x_{i,k+1} = x_{i,k} + v cos(theta) dt``).
- The paths *cross* where they come within ``d_min`` of each other: the pairs ``(j, k)`` with
  ``|p_j - w_k| < d_min`` (the paper's proximity test, eq. (7)). The stretch of the ego route
  covered by such pairs is the *conflict zone* of that neighbour; the reported crossing is the
  **zone entry**, the first such waypoint (arc length ``s``, time ``t_ego``). For a crossing
  at an angle the zone is a few metres long around the intersection of the centrelines; for
  a merge (or a car standing on the route) it starts where the ego's path first comes close
  to the other's, well before the centrelines meet. Stopping before the zone entry never
  leaves the ego's nose in the other's lane (stopping before the centreline intersection of a
  merge did: the ego stood in the other lane and was clipped).
- The crossing is a *conflict* when some close pair is also reached **within the time gap**:
  ``|t_ego(s_k) - t_j| < time_gap``. For two point vehicles on straight crossing paths this
  is the published rule ``|t_ego - t_other| < time_gap`` at the crossing point, with the
  vehicles' extent (``d_min``) added; it also holds for merges and for vehicles on the route
  (a car standing on the route ahead is a conflict as soon as the ego would get there within
  the horizon), which a single crossing point does not describe.

The test runs every control step (the MPC's collision logic and every observation's features),
so it is compiled with numba (``_conflicts_kernel``): loops over neighbours, time samples and
waypoints in machine code, no shapely geometry: the NumPy broadcast over (neighbours x time
samples x waypoints) it replaces was mostly NumPy call overhead (``benchmarks/bench_mpc.py``
times both; docs/decisions.md). Neighbours whose whole swept segment stays
farther than ``d_min`` from every waypoint (most of them on the paper's cells) are dropped
first by an exact point-to-segment test; the rest are tested sample by sample, so dropping them
changes nothing (a test checks it, and another compares the kernel with the NumPy broadcast).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mabench._jit import njit

__all__ = ["Conflicts", "predict_conflicts", "speed_ramp", "lowered_reference", "arc_length", "travel_time"]


@dataclass(frozen=True)
class Conflicts:
    """Per-neighbour crossing predictions; every array has one entry per row of ``neighbours``.

    Rows without a crossing (absent, out of radius, ignored follower, or paths never within
    ``d_min`` over the horizon) have ``has_crossing = False``, ``s = t_ego = t_other = inf``,
    ``is_conflict = on_path = False`` and ``points = nan``.
    """

    has_crossing: np.ndarray  # (n,) bool, the paths come within d_min over the horizon
    s: np.ndarray  # (n,) arc length of the zone entry along the ego path [m]
    t_ego: np.ndarray  # (n,) ego arrival time at the zone entry [s] (its time to conflict)
    t_other: np.ndarray  # (n,) first time the neighbour is within d_min of the ego path [s]
    is_conflict: np.ndarray  # (n,) bool, some close pair is reached within the time gap
    points: np.ndarray  # (n, 2) zone entry (a route waypoint) [m], nan if none
    on_path: np.ndarray  # (n,) bool, the neighbour is within d_min of the ego path now (t = 0)

    @property
    def any(self) -> bool:
        """True if at least one neighbour is in conflict."""
        return bool(self.is_conflict.any())

    @property
    def nearest_distance(self) -> float:
        """Arc length [m] to the nearest crossing that is a conflict, inf if none."""
        return float(self.s[self.is_conflict].min()) if self.is_conflict.any() else float("inf")

    @property
    def min_ttc(self) -> float:
        """Smallest ego arrival time [s] among conflicts (time to conflict), inf if none."""
        return float(self.t_ego[self.is_conflict].min()) if self.is_conflict.any() else float("inf")

    @property
    def nearest_index(self) -> int:
        """Row of the neighbour whose conflict is nearest along the path, -1 if none."""
        if not self.is_conflict.any():
            return -1
        return int(np.argmin(np.where(self.is_conflict, self.s, np.inf)))


def arc_length(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length [m] of a (K, >=2) polyline, starting at 0; shape (K,)."""
    path = np.asarray(path, dtype=float)
    if len(path) == 0:
        return np.empty(0)
    return _arc_length(np.ascontiguousarray(path[:, :2]))


def _empty(n: int) -> Conflicts:
    inf = np.full(n, np.inf)
    no = np.zeros(n, dtype=bool)
    return Conflicts(no, inf, inf.copy(), inf.copy(), no.copy(), np.full((n, 2), np.nan), no.copy())


def predict_conflicts(
    ego_path: np.ndarray,
    ego_speed: float,
    neighbours: np.ndarray,
    horizon: float = 3.0,
    dt: float = 0.1,
    time_gap: float = 0.8,
    radius: float = 100.0,
    d_min: float = 3.5,
    *,
    min_speed: float = 1.0,
    ignore_followers: bool = True,
    ego_accel: float = 0.0,
    ego_cruise: float = 0.0,
) -> Conflicts:
    """Predict where each neighbour's constant-velocity path crosses the ego path (module doc).

    Args:
        ego_path: (K, 2) or (K, 3) waypoints [x, y, (heading)] [m], arc-length spaced, starting
            at the ego's projection on its route (the observation's ``route``).
        ego_speed: ego speed [m/s]. The ego is predicted along the path from
            ``max(ego_speed, min_speed)``: a stopped ego (speed 0) would otherwise have
            ``t_ego = inf`` everywhere and never see a conflict, and would pull out in front
            of crossing traffic as soon as the conflict memory expired. With the default
            ``min_speed = 1.0`` m/s (a creep speed), ``t_ego`` reads "if I set off now".
        neighbours: (n, 6) rows [presence, x, y, vx, vy, heading] [m, m/s, rad]; rows with
            presence <= 0.5 are ignored.
        horizon: neighbour prediction horizon [s] (the published code: 3 s).
        dt: neighbour prediction step [s].
        time_gap: arrival-time difference below which a close pair is a conflict [s] (0.8 s,
            the published code's value).
        radius: neighbours farther than this from the path start are ignored [m].
        d_min: centre distance below which a predicted neighbour position and a waypoint are
            "close" [m]. 3.5 m is the two half widths (2 x 1 m) plus 1.5 m of clearance, and
            stays below the 4 m lane width so that traffic in an adjacent parallel lane
            (e.g. oncoming on the approach) never crosses.
        min_speed: floor on the ego speed used for ``t_ego`` [m/s] (see ``ego_speed``).
        ignore_followers: ignore a neighbour that is currently behind the ego (negative
            projection on the path's initial tangent) and heading within 60 degrees of the ego
            path. Without this, a car following in the same lane "crosses" the ego path at
            s ~ 0 within the time gap and the ego brakes for a car behind it, which only
            makes a rear-end collision more likely.
        ego_accel, ego_cruise: the ego's predicted acceleration [m/s^2] and the speed it
            accelerates up to [m/s] (``travel_time``); 0, 0 gives constant speed.

    Returns:
        Conflicts with one entry per row of ``neighbours``.
    """
    path = np.ascontiguousarray(np.asarray(ego_path, dtype=float)[:, :2])
    nb = np.ascontiguousarray(np.asarray(neighbours, dtype=float).reshape(-1, 6))
    n = nb.shape[0]
    if n == 0 or len(path) == 0:
        return _empty(n)
    v0 = max(float(ego_speed), float(min_speed))
    return Conflicts(
        *_conflicts_kernel(
            path,
            nb,
            int(round(horizon / dt)) + 1,
            float(dt),
            float(time_gap),
            float(radius),
            float(d_min),
            v0,
            float(ego_accel),
            float(ego_cruise),
            bool(ignore_followers),
            _PREFILTER,
        )
    )


#: [m] a neighbour is dropped only if its swept segment clears ``d_min`` by this much: far above
#: the rounding error of the distances (~1e-13 m at coordinates of ~500 m).
_SLACK = 1e-6
#: Drop the neighbours that never come near the path before the full test (tests switch it off
#: to check that it changes nothing).
_PREFILTER = True


@njit
def _conflicts_kernel(path, nb, m, dt, time_gap, radius, d_min, v0, ego_accel, ego_cruise, ignore_followers, prefilter):
    """``predict_conflicts``'s work (its doc), compiled: the fields of ``Conflicts`` in order.

    ``path`` (K, 2) and ``nb`` (n, 6) are C-contiguous float64 with K, n >= 1; ``m`` time
    samples ``j * dt``; ``v0`` is the floored ego speed.
    """
    n, k_len = nb.shape[0], path.shape[0]
    has_crossing = np.zeros(n, dtype=np.bool_)
    s_out = np.full(n, np.inf)
    t_ego_out = np.full(n, np.inf)
    t_other_out = np.full(n, np.inf)
    is_conflict = np.zeros(n, dtype=np.bool_)
    points = np.full((n, 2), np.nan)
    on_path = np.zeros(n, dtype=np.bool_)

    ox, oy = path[0, 0], path[0, 1]
    # Followers: behind the ego (negative projection on the path's initial tangent) and heading
    # within 60 degrees of it.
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
    t_ego_k = _travel_time(s_path, v0, ego_accel, ego_cruise)
    t_end = (m - 1) * dt
    d2_min = d_min * d_min
    reach = d_min + _SLACK
    zone = np.zeros(k_len, dtype=np.bool_)
    for i in range(n):
        x, y, vx, vy = nb[i, 1], nb[i, 2], nb[i, 3], nb[i, 4]
        rx, ry = x - ox, y - oy
        if not (nb[i, 0] > 0.5 and rx * rx + ry * ry <= radius * radius):
            continue
        if check_followers and rx * tx + ry * ty < 0.0 and np.cos(nb[i, 5] - tangent_heading) > 0.5:
            continue
        if prefilter and not _may_come_close(x, y, t_end * vx, t_end * vy, path, reach):
            continue
        # Constant-velocity samples j against every waypoint k: close pairs (|p_j - w_k| < d_min).
        zone[:] = False
        j_in = -1
        conflict = False
        for j in range(m):
            t = j * dt
            px, py = x + t * vx, y + t * vy
            near = False
            for k in range(k_len):
                dx, dy = px - path[k, 0], py - path[k, 1]
                if dx * dx + dy * dy < d2_min:
                    zone[k] = near = True
                    if abs(t_ego_k[k] - t) < time_gap:
                        conflict = True
            if near and j_in < 0:
                j_in = j
            if j == 0:
                on_path[i] = near
        is_conflict[i] = conflict
        for k in range(k_len):
            if zone[k]:  # zone entry: the first waypoint inside the corridor
                has_crossing[i] = True
                s_out[i], t_ego_out[i], t_other_out[i] = s_path[k], t_ego_k[k], j_in * dt
                points[i, 0], points[i, 1] = path[k, 0], path[k, 1]
                break
    return has_crossing, s_out, t_ego_out, t_other_out, is_conflict, points, on_path


@njit
def _may_come_close(x, y, sx, sy, path, reach):
    """Whether segment ``(x, y) -> (x + sx, y + sy)`` passes within ``reach`` of some waypoint
    of ``path`` (K, 2) (exact point-segment distances)."""
    len2 = sx * sx + sy * sy
    reach2 = reach * reach
    for k in range(path.shape[0]):
        wx, wy = path[k, 0] - x, path[k, 1] - y
        u = (wx * sx + wy * sy) / len2 if len2 > 0.0 else 0.0
        u = min(max(u, 0.0), 1.0)  # position of the closest point along the segment
        rx, ry = wx - u * sx, wy - u * sy
        if rx * rx + ry * ry < reach2:
            return True
    return False


@njit
def _arc_length(path):
    out = np.empty(path.shape[0])
    out[0] = 0.0
    for k in range(1, path.shape[0]):
        out[k] = out[k - 1] + np.hypot(path[k, 0] - path[k - 1, 0], path[k, 1] - path[k - 1, 1])
    return out


@njit
def _travel_time(s, v0, accel, cruise):
    out = np.empty(s.shape[0])
    if accel <= 0.0 or cruise <= v0:
        for k in range(s.shape[0]):
            out[k] = s[k] / v0
        return out
    s_acc = (cruise * cruise - v0 * v0) / (2.0 * accel)
    for k in range(s.shape[0]):
        t_acc = (-v0 + np.sqrt(v0 * v0 + 2.0 * accel * min(s[k], s_acc))) / accel
        out[k] = t_acc + max(s[k] - s_acc, 0.0) / cruise
    return out


def travel_time(s, v0: float, accel: float = 0.0, cruise: float = 0.0):
    """Time [s] to cover arc length ``s`` [m] from speed ``v0`` (> 0), accelerating at
    ``accel`` up to ``cruise`` (constant speed if ``accel <= 0`` or ``cruise <= v0``)."""
    s = np.asarray(s, dtype=float)
    out = _travel_time(np.ascontiguousarray(s.reshape(-1)), float(v0), float(accel), float(cruise))
    return out.reshape(s.shape) if s.ndim else float(out[0])


def speed_ramp(
    v_now: float,
    s_cross: float,
    n_points: int,
    ts: float,
    stop_margin: float = 5.0,
    a_max: float | None = 5.0,
) -> np.ndarray:
    """Reference speeds that stop the ego ``stop_margin`` metres before a crossing.

    The published linear ramp (paper Section III-A.3): ``v_ref,k = v_now (1 - k / k_stop)`` for
    ``k < k_stop``, 0 after, with ``k_stop`` chosen from the stopping distance
    ``s_stop = s_cross - stop_margin``:

        k_stop = floor(2 s_stop / (v_now ts) - 1)

    The rounding down makes the reference's travelled distance
    ``sum_k v_ref,k ts = v_now ts (k_stop + 1) / 2`` at most ``s_stop``. So a reference
    sampled at ``v_ref,k * ts`` spacing along the route (what the MPC controller does) never
    passes the point ``stop_margin`` metres before the crossing (= ``stop_margin`` route
    waypoints at the observation's 1 m spacing); the profile is exactly 0 from ``k_stop`` on.

    The ramp is never steeper than the car can brake, ``k_stop >= ceil(v_now / (a_max ts))``:
    when the crossing is too close to stop before it (including ``s_stop <= 0``), the profile
    is the full-braking one and the reference stays dynamically feasible. (An infeasible
    reference is answered by the tracking cost of eq. (6) with bang-bang steering, weaving to
    shed along-path error, and costs IPOPT tens of iterations.) With ``a_max=None`` there is
    no cap and a stop point closer than one step (``k_stop < 1``) gives all zeros.

    Args:
        v_now: current speed [m/s].
        s_cross: arc length to the crossing [m] (inf gives the constant ``v_now``).
        n_points: profile length (N + 1 for an MPC with horizon N).
        ts: step between profile points [s].
        stop_margin: stop this far before the crossing [m] (ego half length 2.5 m + the
            crossing vehicle's half width ~1 m + ~1.5 m tracking slack).
        a_max: steepest deceleration of the ramp [m/s^2] (the MPC's bound); None: no cap.

    Returns:
        (n_points,) non-increasing reference speeds [m/s], >= 0, starting at ``v_now``
        (unless all zeros).
    """
    v_now = max(float(v_now), 0.0)
    if not np.isfinite(s_cross):
        return np.full(n_points, v_now)
    if v_now <= 1e-9:
        return np.zeros(n_points)
    s_stop = float(s_cross) - stop_margin
    k_stop = np.floor(2.0 * s_stop / (v_now * ts) - 1.0) if s_stop > 0.0 else 0.0
    if a_max is not None:
        k_stop = max(k_stop, np.ceil(v_now / (a_max * ts) - 1e-9))
    if k_stop < 1.0:
        return np.zeros(n_points)
    k = np.arange(n_points, dtype=float)
    return v_now * np.clip(1.0 - k / k_stop, 0.0, 1.0)


def lowered_reference(v_nominal, n_points: int, cap: np.ndarray | None, w_v_active: float) -> tuple[np.ndarray, float]:
    """What every collision rule gives the MPC: ``v_nominal`` (scalar or (n_points,)) with speed
    weight 1 when ``cap`` is None, else ``min(v_nominal, cap)`` (a rule can only lower the speed,
    as in the published MPC-RL code) with ``w_v_active``."""
    v_nom = np.broadcast_to(np.asarray(v_nominal, dtype=float), (n_points,))
    if cap is None:
        return v_nom.copy(), 1.0
    return np.minimum(v_nom, cap), w_v_active
