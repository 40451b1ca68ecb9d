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

Everything is one broadcast over (neighbours x time samples x waypoints); there is no Python
loop over vehicles and no shapely geometry (9 neighbours x 51 samples x 50 waypoints: about
0.2 ms per call, mostly NumPy call overhead). Neighbours whose whole swept segment stays
farther than ``d_min`` from every waypoint (about 94 % of them on the paper's cells) are
dropped first by an exact point-to-segment test, which halves the cost; the rest are computed
row by row as before, so the result is the same to the bit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Conflicts", "predict_conflicts", "speed_ramp", "arc_length", "travel_time"]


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
    seg = np.hypot(np.diff(path[:, 0]), np.diff(path[:, 1]))
    out = np.empty(len(path))
    out[0] = 0.0
    np.cumsum(seg, out=out[1:])
    return out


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
        horizon: neighbour prediction horizon [s] (SPEC: 3 s).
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
    path = np.asarray(ego_path, dtype=float)[:, :2]
    nb = np.asarray(neighbours, dtype=float).reshape(-1, 6)
    n = nb.shape[0]
    if n == 0 or len(path) == 0:
        return _empty(n)

    origin = path[0]
    rel = nb[:, 1:3] - origin  # (n, 2)
    keep = (nb[:, 0] > 0.5) & (np.einsum("ij,ij->i", rel, rel) <= radius * radius)
    if ignore_followers and len(path) > 1:
        tangent = path[min(1, len(path) - 1)] - origin
        norm = np.hypot(*tangent)
        if norm > 1e-9:
            tangent = tangent / norm
            behind = rel @ tangent < 0.0
            aligned = np.cos(nb[:, 5] - np.arctan2(tangent[1], tangent[0])) > 0.5  # < 60 deg
            keep &= ~(behind & aligned)
    t = np.arange(int(round(horizon / dt)) + 1) * dt  # (M,)
    # Most neighbours never come near the path (about 94 % on the paper's cells): drop those
    # whose whole swept segment stays farther than d_min (+ _SLACK) from every waypoint. The
    # segment contains every predicted sample, so no dropped row had a close pair, and the
    # rows kept are computed exactly as before (row by row), bit for bit.
    keep[keep] = _may_come_close(nb[keep, 1:3], t[-1] * nb[keep, 3:5], path, d_min + _SLACK)
    if not keep.any():
        return _empty(n)

    idx = np.flatnonzero(keep)
    s_path = arc_length(path)  # (K,)
    # Constant-velocity prediction, (m, M, 2).
    pred = nb[idx, None, 1:3] + t[None, :, None] * nb[idx, None, 3:5]
    # Squared distances to every waypoint, (m, M, K); expanded form avoids a 4-D temporary.
    d2 = (
        np.einsum("mtc,mtc->mt", pred, pred)[:, :, None]
        - 2.0 * pred @ path.T
        + np.einsum("kc,kc->k", path, path)[None, None, :]
    )
    close = d2 < d_min * d_min  # (m, M, K) close pairs
    zone = close.any(axis=1)  # (m, K) ego waypoints inside the neighbour's swept corridor
    found = zone.any(axis=1)
    k_in = zone.argmax(axis=1)  # zone entry (first waypoint), 0 where not found
    near_t = close.any(axis=2)  # (m, M)
    j_in = near_t.argmax(axis=1)

    v0 = max(float(ego_speed), float(min_speed))
    t_ego_k = travel_time(s_path, v0, ego_accel, ego_cruise)  # (K,)
    sync = np.abs(t_ego_k[None, :] - t[:, None]) < time_gap  # (M, K)
    conflict = (close & sync[None]).any(axis=(1, 2))

    out = _empty(n)
    out.has_crossing[idx] = found
    out.s[idx] = np.where(found, s_path[k_in], np.inf)
    out.t_ego[idx] = np.where(found, t_ego_k[k_in], np.inf)
    out.t_other[idx] = np.where(found, t[j_in], np.inf)
    out.is_conflict[idx] = conflict
    out.on_path[idx] = near_t[:, 0]
    out.points[idx[found]] = path[k_in[found]]
    return out


#: [m] a neighbour is dropped only if its swept segment clears ``d_min`` by this much: far above
#: the rounding error of the squared distances below (~1e-10 m^2 at coordinates of ~500 m).
_SLACK = 1e-6


def _may_come_close(start: np.ndarray, sweep: np.ndarray, path: np.ndarray, reach: float) -> np.ndarray:
    """(m,) bool: whether segment ``start -> start + sweep`` (rows of (m, 2)) passes within
    ``reach`` of some waypoint of ``path`` (K, 2) (exact point-segment distances)."""
    w = path[None, :, :] - start[:, None, :]  # (m, K, 2)
    len2 = np.einsum("mc,mc->m", sweep, sweep)  # (m,)
    proj = np.einsum("mkc,mc->mk", w, sweep) / np.where(len2 > 0.0, len2, 1.0)[:, None]
    u = np.clip(proj, 0.0, 1.0)  # (m, K) position of the closest point along the segment
    r = w - u[:, :, None] * sweep[:, None, :]
    return (np.einsum("mkc,mkc->mk", r, r) < reach * reach).any(axis=1)


def travel_time(s, v0: float, accel: float = 0.0, cruise: float = 0.0):
    """Time [s] to cover arc length ``s`` [m] from speed ``v0`` (> 0), accelerating at
    ``accel`` up to ``cruise`` (constant speed if ``accel <= 0`` or ``cruise <= v0``)."""
    s = np.asarray(s, dtype=float)
    if accel <= 0.0 or cruise <= v0:
        return s / v0
    s_acc = (cruise * cruise - v0 * v0) / (2.0 * accel)
    t_acc = (-v0 + np.sqrt(v0 * v0 + 2.0 * accel * np.minimum(s, s_acc))) / accel
    return t_acc + np.maximum(s - s_acc, 0.0) / cruise


def speed_ramp(
    v_now: float,
    s_cross: float,
    n_points: int,
    ts: float,
    stop_margin: float = 5.0,
    a_max: float | None = 5.0,
) -> np.ndarray:
    """Reference speeds that stop the ego ``stop_margin`` metres before a crossing.

    The SPEC's linear ramp (paper Section III-A.3): ``v_ref,k = v_now (1 - k / k_stop)`` for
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
