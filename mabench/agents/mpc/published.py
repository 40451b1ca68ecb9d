"""The published collision rule (``avoidance="published"``): the paper's method as its code runs it.

The paper (Section III-A.3) describes a TTC-triggered speed ramp. Its authors' published code
(``src_ray_version``, the intersection MPC environment's ``_check_collision`` and
``update_reference_states``) runs a narrower rule; these are its facts, re-implemented without
shapely (docs/decisions.md, "MPC and collision avoidance"):

1. The ego is predicted ``EGO_STEPS = 30`` steps of ``DT = 0.1`` s along its route, from its
   actual speed, accelerating at ``EGO_ACCEL = 3.5`` m/s^2 up to ``max(v, EGO_CRUISE)`` with
   ``EGO_CRUISE = 10`` m/s.
2. Each neighbour is predicted ``NEIGHBOUR_STEPS = 30`` constant-velocity steps of ``DT``.
3. A *conflict* is a crossing of the two zero-width predicted paths (polylines through the
   predicted points, index 0 = now) at which the indices of the two paths' points nearest to
   the crossing differ by fewer than ``INDEX_GAP = 8`` steps (0.8 s).
4. A neighbour standing still has a degenerate (zero-length) path: it never crosses, so it
   never conflicts.
5. On a conflict the reference speed ramps to 0 ``STOP_MARGIN = 5`` m before the crossing
   (``conflicts.speed_ramp``) and stays so for ``HOLD_STEPS = 10`` control steps with no
   re-check; the crossing stays where it was found.
6. The published code loads a ``ttc_threshold`` and never uses it: any crossing within the
   3 s prediction counts. Neighbours are those the observation holds (within 100 m).

While the rule holds, the speed weight is ``W_V_ACTIVE = 100`` (the published code) and the reference is
``min(v_nominal, ramp)`` (the published MPC-RL uses ``min(v_RL, v_TTC)``). The ramp is capped
at the car's braking bound, as the ``plus`` rule's is (a reference the car cannot follow only
makes IPOPT iterate; the car brakes fully either way).

The check is compiled (``_published_kernel``): per neighbour, a bounding-box test, then the
30 x 30 segment pairs. ``published_conflicts_numpy`` is a plain NumPy formulation of the same
facts, used by the tests to check the kernel.
"""

from __future__ import annotations

import numpy as np

from mabench._jit import njit
from mabench.conflicts import _arc_length, arc_length, lowered_reference, speed_ramp

from .controller import project_on_path
from .model import A_MAX

__all__ = ["PublishedAvoidance", "published_conflicts", "published_conflicts_numpy", "ego_prediction"]

DT = 0.1  #: [s] prediction step (fact 1, 2)
EGO_STEPS = 30  #: ego prediction steps (fact 1)
NEIGHBOUR_STEPS = 30  #: neighbour prediction steps (fact 2)
EGO_ACCEL = 3.5  #: [m/s^2] predicted ego acceleration (fact 1)
EGO_CRUISE = 10.0  #: [m/s] the ego accelerates up to max(v, this) (fact 1)
INDEX_GAP = 8  #: nearest-index difference below which a crossing conflicts (fact 3)
STOP_MARGIN = 5.0  #: [m] the ramp reaches 0 this far before the crossing (fact 5)
HOLD_STEPS = 10  #: control steps a conflict is held without re-check (fact 5)
W_V_ACTIVE = 100.0  #: speed weight while a conflict is held (the published code)
_EPS = 1e-12


def ego_prediction(route: np.ndarray, speed: float) -> np.ndarray:
    """(EGO_STEPS + 1, 2) predicted ego positions [m] at t = 0, DT, ... along ``route`` (fact 1).

    Beyond the route's last waypoint the path continues straight along its last segment.
    """
    xy = np.ascontiguousarray(np.asarray(route, dtype=float)[:, :2])
    return _ego_path(xy, float(speed))


@njit
def _ego_path(xy, v0):
    v0 = max(v0, 0.0)
    cruise = max(v0, EGO_CRUISE)
    s_route = _arc_length(xy)
    out = np.empty((EGO_STEPS + 1, 2))
    s, v = 0.0, v0
    k_len = xy.shape[0]
    for j in range(EGO_STEPS + 1):
        # position at arc length s along the polyline (straight extension past its end)
        if k_len == 1:
            out[j, 0], out[j, 1] = xy[0, 0], xy[0, 1]
        else:
            i = 0
            while i < k_len - 2 and s_route[i + 1] < s:
                i += 1
            seg = s_route[i + 1] - s_route[i]
            u = (s - s_route[i]) / seg if seg > _EPS else 0.0
            out[j, 0] = xy[i, 0] + u * (xy[i + 1, 0] - xy[i, 0])
            out[j, 1] = xy[i, 1] + u * (xy[i + 1, 1] - xy[i, 1])
        # exact kinematics over one step: accelerate at EGO_ACCEL until the cruise speed
        if v < cruise:
            t_acc = min((cruise - v) / EGO_ACCEL, DT)
            s += v * t_acc + 0.5 * EGO_ACCEL * t_acc * t_acc + cruise * (DT - t_acc)
            v = min(v + EGO_ACCEL * DT, cruise)
        else:
            s += v * DT
    return out


def published_conflicts(route: np.ndarray, speed: float, neighbours: np.ndarray):
    """The rule's check at one step (facts 1-4, 6).

    Args:
        route: (K, >=2) ego route waypoints [m] from its projection.
        speed: ego speed [m/s].
        neighbours: (n, 6) [presence, x, y, vx, vy, heading].

    Returns:
        ``(is_conflict (n,) bool, point (n, 2), ego_index (n,), other_index (n,))``: for each
        neighbour whether it conflicts, the first conflicting crossing along the ego path
        (nan if none) and the nearest-point indices there (-1 if none).
    """
    ego = ego_prediction(route, speed)
    nb = np.ascontiguousarray(np.asarray(neighbours, dtype=float).reshape(-1, 6))
    return _published_kernel(ego, nb)


@njit
def _segment_cross(ax, ay, bx, by, cx, cy, dx, dy):
    """Parameters (u, w) in [0, 1]^2 where segment a-b meets segment c-d, or (-1, -1).
    Parallel (and degenerate) segments do not cross."""
    rx, ry, sx, sy = bx - ax, by - ay, dx - cx, dy - cy
    den = rx * sy - ry * sx
    if abs(den) < _EPS:
        return -1.0, -1.0
    qx, qy = cx - ax, cy - ay
    u = (qx * sy - qy * sx) / den
    w = (qx * ry - qy * rx) / den
    if 0.0 <= u <= 1.0 and 0.0 <= w <= 1.0:
        return u, w
    return -1.0, -1.0


@njit
def _nearest_index(path, px, py):
    best, best_d = 0, np.inf
    for j in range(path.shape[0]):
        d = (path[j, 0] - px) ** 2 + (path[j, 1] - py) ** 2
        if d < best_d:
            best, best_d = j, d
    return best


@njit
def _published_kernel(ego, nb):
    n = nb.shape[0]
    is_conflict = np.zeros(n, dtype=np.bool_)
    points = np.full((n, 2), np.nan)
    ego_index = np.full(n, -1, dtype=np.int64)
    other_index = np.full(n, -1, dtype=np.int64)
    exmin, exmax = ego[:, 0].min(), ego[:, 0].max()
    eymin, eymax = ego[:, 1].min(), ego[:, 1].max()
    other = np.empty((NEIGHBOUR_STEPS + 1, 2))
    for i in range(n):
        if nb[i, 0] <= 0.5:
            continue
        x, y, vx, vy = nb[i, 1], nb[i, 2], nb[i, 3], nb[i, 4]
        if vx * vx + vy * vy <= _EPS:  # fact 4: standing still, degenerate path
            continue
        xe, ye = x + NEIGHBOUR_STEPS * DT * vx, y + NEIGHBOUR_STEPS * DT * vy
        if max(x, xe) < exmin or min(x, xe) > exmax or max(y, ye) < eymin or min(y, ye) > eymax:
            continue
        for j in range(NEIGHBOUR_STEPS + 1):
            other[j, 0], other[j, 1] = x + j * DT * vx, y + j * DT * vy
        # crossings in order along the ego path; the first that conflicts is kept
        done = False
        for a in range(EGO_STEPS):
            for b in range(NEIGHBOUR_STEPS):
                u, w = _segment_cross(
                    ego[a, 0],
                    ego[a, 1],
                    ego[a + 1, 0],
                    ego[a + 1, 1],
                    other[b, 0],
                    other[b, 1],
                    other[b + 1, 0],
                    other[b + 1, 1],
                )
                if u < 0.0:
                    continue
                px = ego[a, 0] + u * (ego[a + 1, 0] - ego[a, 0])
                py = ego[a, 1] + u * (ego[a + 1, 1] - ego[a, 1])
                ie, io = _nearest_index(ego, px, py), _nearest_index(other, px, py)
                if abs(ie - io) < INDEX_GAP:
                    is_conflict[i] = True
                    points[i, 0], points[i, 1] = px, py
                    ego_index[i], other_index[i] = ie, io
                    done = True
                    break
            if done:
                break
    return is_conflict, points, ego_index, other_index


def published_conflicts_numpy(route: np.ndarray, speed: float, neighbours: np.ndarray):
    """The same facts in plain NumPy (no compiled code), as a test oracle for the kernel.

    The ego path is built by its own closed-form kinematics and interpolation (np.interp),
    crossings by a broadcast over all segment pairs.
    """
    xy = np.asarray(route, dtype=float)[:, :2]
    v0 = max(float(speed), 0.0)
    cruise = max(v0, EGO_CRUISE)
    t = DT * np.arange(EGO_STEPS + 1)
    t_acc = (cruise - v0) / EGO_ACCEL
    s = np.where(
        t < t_acc, v0 * t + 0.5 * EGO_ACCEL * t**2, v0 * t_acc + 0.5 * EGO_ACCEL * t_acc**2 + cruise * (t - t_acc)
    )
    s_route = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    if len(xy) > 1:
        last = xy[-1] - xy[-2]
        last = last / max(np.hypot(*last), _EPS)
        ext = np.maximum(s - s_route[-1], 0.0)
        ego = np.stack([np.interp(s, s_route, xy[:, 0]), np.interp(s, s_route, xy[:, 1])], axis=1) + ext[:, None] * last
    else:
        ego = np.repeat(xy[:1], len(t), axis=0)
    nb = np.asarray(neighbours, dtype=float).reshape(-1, 6)
    n = len(nb)
    out = (np.zeros(n, bool), np.full((n, 2), np.nan), np.full(n, -1), np.full(n, -1))
    j = DT * np.arange(NEIGHBOUR_STEPS + 1)
    a0, a1 = ego[:-1], ego[1:]
    for i, (p, x, y, vx, vy, _) in enumerate(nb):
        if p <= 0.5 or vx * vx + vy * vy <= _EPS:
            continue
        other = np.stack([x + j * vx, y + j * vy], axis=1)
        b0, b1 = other[:-1], other[1:]
        r = (a1 - a0)[:, None, :]
        q = (b1 - b0)[None, :, :]
        c = b0[None, :, :] - a0[:, None, :]
        den = r[..., 0] * q[..., 1] - r[..., 1] * q[..., 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = (c[..., 0] * q[..., 1] - c[..., 1] * q[..., 0]) / den
            w = (c[..., 0] * r[..., 1] - c[..., 1] * r[..., 0]) / den
        hit = (np.abs(den) >= _EPS) & (u >= 0) & (u <= 1) & (w >= 0) & (w <= 1)
        for a, b in zip(*np.nonzero(hit)):  # row-major: in order along the ego path
            pt = a0[a] + u[a, b] * (a1[a] - a0[a])
            ie = int(np.argmin(np.sum((ego - pt) ** 2, axis=1)))
            io = int(np.argmin(np.sum((other - pt) ** 2, axis=1)))
            if abs(ie - io) < INDEX_GAP:
                out[0][i], out[1][i], out[2][i], out[3][i] = True, pt, ie, io
                break
    return out


def _arc_to(xy: np.ndarray, point: np.ndarray) -> float:
    """Arc length [m] along the route ``xy`` to ``point``'s projection; past the route's end
    (the ego prediction extends straight beyond it) the remaining distance is added."""
    s = project_on_path(xy, point)
    s_end = float(arc_length(xy)[-1])
    if s >= s_end - 1e-9:
        s = s_end + float(np.hypot(*(point - xy[-1])))
    return float(s)


class PublishedAvoidance:
    """The published rule behind the interface of ``CollisionAvoidance`` (module doc).

    Attributes:
        active: whether a conflict is held after the last ``update``.
        crossing: (2,) global position [m] of the held crossing, or None.
        last_conflicts: the ``published_conflicts`` tuple of the last check (None when held
            without re-check, or before the first).
        triggers: conflicts found since construction.
    """

    def __init__(self) -> None:
        self.triggers = 0
        self.reset()

    def reset(self) -> None:
        """Forget any held conflict (new episode)."""
        self.active = False
        self.crossing: np.ndarray | None = None
        self.last_conflicts = None
        self._hold = 0  # steps left without re-check
        self._s_cross = np.inf

    def update(self, state: np.ndarray, route: np.ndarray, neighbours: np.ndarray, v_cruise: float = 0.0) -> bool:
        """Check (unless a conflict is held) and return whether a conflict is active.

        ``v_cruise`` is accepted for the interface and unused: the published prediction
        accelerates to ``max(v, 10 m/s)`` whatever the reference speed (fact 1).
        """
        if self._hold > 0:
            self._hold -= 1
            self.last_conflicts = None
        else:
            c = published_conflicts(route, float(state[3]), neighbours)
            self.last_conflicts = c
            if c[0].any():
                # the nearest conflicting crossing along the ego path
                i = int(np.argmin(np.where(c[0], c[2], np.iinfo(np.int64).max)))
                self.crossing = c[1][i].copy()
                self._hold = HOLD_STEPS - 1  # this step and HOLD_STEPS - 1 more
                self.active = True
                self.triggers += 1
            else:
                self.active, self.crossing, self._s_cross = False, None, np.inf
                return False
        assert self.crossing is not None  # set with the conflict held (_hold)
        self._s_cross = _arc_to(np.asarray(route, dtype=float)[:, :2], self.crossing)
        return True

    @property
    def s_cross(self) -> float:
        """Arc length [m] from the ego to the held crossing along its route, inf if none."""
        return self._s_cross

    def reference_speed(self, v_nominal, v_now: float, n_points: int, ts: float) -> tuple[np.ndarray, float]:
        """(n_points,) reference speeds [m/s] and the speed weight (as ``CollisionAvoidance``)."""
        cap = speed_ramp(v_now, self._s_cross, n_points, ts, STOP_MARGIN, A_MAX) if self.active else None
        return lowered_reference(v_nominal, n_points, cap, W_V_ACTIVE)
