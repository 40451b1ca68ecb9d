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
   predicted over ``horizon`` seconds at constant speed and turn rate (``prediction="ctrv"``:
   the rate from its heading change since the last step, so a car already in a turn is
   predicted along its arc, not along its tangent into the ego's path); a neighbour conflicts with a
   profile when a predicted footprint comes within the margins ``d_along`` / ``d_across`` of the
   ego's footprint at a waypoint within ``time_gap`` of the ego's time there under that profile.
   Neighbours behind the ego in its own lane and direction are ignored (they follow it).
3. The fastest conflict-free profile is tracked (speed weight ``w_v_active`` when it is below
   the nominal speed). If none is, the ego plans to stop ``stop_margin`` metres before the
   nearest conflicting footprint and checks standing there the same way; it stops if standing
   is clear or a car stands on the route ahead, and otherwise takes the option whose first
   conflict comes latest.
4. Hysteresis: after a step without a clear profile, a faster profile is taken only once it
   has been clear for ``release_steps`` steps in a row (default 1).
   Impatience (``patience``, off by default): after waiting that long, ``impatient_gap`` and
   the ``impatient_*`` margins are used for the rest of the episode.
   Deferring (``defer_decel``, off by default): the fastest profile is kept one more step while
   a stop before its conflict stays possible at that braking rate and clear.
5. Sight speed (:meth:`PlusAvoidance.sight_speed`): the rule checks only the route the
   observation holds (50 m), so the caller's reference speed is capped at the speed from which
   the car can stop within it, ``sqrt(2 A_MAX (L - stop_margin))`` (21 m/s for L = 49 m). Below
   the cap nothing changes (``mpc_plus`` drives at the road's limit, 10 or 20 m/s); it binds for
   MPC-RL+, whose reference reaches 1.5 x the limit (30 m/s on the merge road).

``docs/mpc_plus.md`` says how the defaults were chosen (on seeds below 10,000, outside the
leaderboards').
"""

from __future__ import annotations

import numbers

import numpy as np

from mabench._jit import njit
from mabench.conflicts import _arc_length, lowered_reference, speed_ramp
from mabench.errors import MabenchError
from mabench.options import check_signature_options

from .model import A_MAX, TS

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


def stop_times(s_path: np.ndarray, v0: float, s_stop: float, a_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(K,) times at which the ego reaches and leaves each waypoint when it brakes uniformly to a
    standstill at ``s_stop`` (or, if that needs more than ``a_max``, at its braking distance);
    it stands at the last waypoint before the stop point from then on (``t_out`` inf there)."""
    v0 = max(float(v0), 0.0)
    s_stop = max(float(s_stop), v0 * v0 / (2.0 * a_max), 0.0)
    t_in = np.full(len(s_path), np.inf)
    if v0 <= 1e-6 or s_stop <= 1e-6:
        reach = s_path <= 0.0
        t_in[reach] = 0.0
    else:
        a = max(v0 * v0 / (2.0 * s_stop), 1e-9)
        reach = s_path <= s_stop
        disc = np.maximum(v0 * v0 - 2.0 * a * s_path[reach], 0.0)
        t_in[reach] = (v0 - np.sqrt(disc)) / a
    t_out = t_in.copy()
    k_stop = int(np.nonzero(reach)[0].max()) if reach.any() else 0
    t_in[k_stop] = min(t_in[k_stop], np.inf) if np.isfinite(t_in[k_stop]) else 0.0
    t_out[k_stop] = np.inf
    return t_in, t_out


def deferred_stop_times(s_path, v0, target, s_stop, accel, decel, a_max, delay=TS):
    """(t_in, t_out) of driving the profile towards ``target`` for ``delay`` seconds, then braking
    uniformly to a standstill at ``s_stop`` (:func:`stop_times` from there); None if that needs
    more than ``a_max``."""
    v0 = max(float(v0), 0.0)
    a0 = accel if target > v0 else (-decel if target < v0 else 0.0)
    v1 = min(v0 + a0 * delay, target) if a0 > 0 else max(v0 + a0 * delay, target)
    s1 = 0.5 * (v0 + v1) * delay
    room = s_stop - s1
    if room <= 0.1 or v1 * v1 / (2.0 * room) > a_max:
        return None
    t_in, t_out = stop_times(s_path - s1, v1, room, a_max)
    t_in, t_out = t_in + delay, t_out + delay
    first = (s_path <= s1) & np.isfinite(t_out)  # driven before the braking starts
    t_in[first] = t_out[first] = _profile_times(
        np.ascontiguousarray(s_path[first]), v0, np.array([float(target)]), accel, decel
    )[0]
    return t_in, t_out


def profile_times(s_path: np.ndarray, v0: float, targets: np.ndarray, accel: float, decel: float) -> np.ndarray:
    """(P, K) arrival times [s] at arc lengths ``s_path`` (K,) for each target speed (P,)."""
    return _profile_times(
        np.ascontiguousarray(s_path, dtype=float),
        float(v0),
        np.ascontiguousarray(targets, dtype=float),
        float(accel),
        float(decel),
    )


def _start_hypotheses(nb: np.ndarray, start_speed: float) -> np.ndarray:
    """Indices of present neighbours slower than ``start_speed`` [m/s]: each also gets a
    predicted start (``START_ACCEL`` up to ``START_CRUISE`` along its heading)."""
    speed = np.hypot(nb[:, 3], nb[:, 4])
    return np.nonzero((nb[:, 0] > 0.5) & (speed < start_speed))[0]


START_ACCEL = 3.0  #: [m/s^2] a standing car's predicted start (half IDM's 6 m/s^2 comfort maximum)
START_CRUISE = 10.0  #: [m/s] ... up to the intersection's speed limit


@njit
def _match_motion(nb, prev, dt):
    """Yaw rate [rad/s], acceleration [m/s^2] and the matched row of ``prev`` of each present
    row of ``nb`` (-1 unless the car moved at both steps, so that it has a turn rate). A car is
    the previous step's car whose constant-velocity position ``dt`` later is nearest, within
    1 m; unmatched cars get 0 and 0."""
    n = nb.shape[0]
    yaw, acc = np.zeros(n), np.zeros(n)
    turning = np.full(n, -1)
    any_present = False
    for j in range(prev.shape[0]):
        any_present = any_present or prev[j, 0] > 0.5
    if not any_present:
        return yaw, acc, turning
    for i in range(n):
        if nb[i, 0] <= 0.5:
            continue
        j_best, d_best = -1, np.inf
        for j in range(prev.shape[0]):
            if prev[j, 0] > 0.5:
                d = np.hypot(prev[j, 1] + dt * prev[j, 3] - nb[i, 1], prev[j, 2] + dt * prev[j, 4] - nb[i, 2])
                if d < d_best:
                    j_best, d_best = j, d
        if d_best < 1.0:
            v_now, v_prev = np.hypot(nb[i, 3], nb[i, 4]), np.hypot(prev[j_best, 3], prev[j_best, 4])
            acc[i] = (v_now - v_prev) / dt
            if v_now > 0.5 and v_prev > 0.5:
                dh = np.arctan2(nb[i, 4], nb[i, 3]) - np.arctan2(prev[j_best, 4], prev[j_best, 3])
                yaw[i] = np.arctan2(np.sin(dh), np.cos(dh)) / dt
                turning[i] = j_best
    return yaw, acc, turning


@njit
def _predict(nb, yaw_rate, accel, m, dt, max_turn):
    """(n, m, 3) predicted [x, y, heading] of each neighbour at t = j dt: constant turn rate
    and acceleration (speed floored at 0, total turn capped at ``max_turn``)."""
    return _predict_core(nb, yaw_rate, accel, np.zeros(nb.shape[0]), m, dt, max_turn, np.inf)


@njit
def _predict_yaw_accel(nb, yaw_rate, yaw_acc, m, dt, max_turn, lat_max):
    """:func:`_predict` at constant speed with a turn rate that changes at ``yaw_acc`` [rad/s^2]:
    a rate that shrinks stops at 0 (the car straightens, it does not turn back), one that grows
    stops at the larger of its current value and ``lat_max / v`` (lateral acceleration)."""
    return _predict_core(nb, yaw_rate, np.zeros(nb.shape[0]), yaw_acc, m, dt, max_turn, lat_max)


@njit
def _predict_core(nb, yaw_rate, accel, yaw_acc, m, dt, max_turn, lat_max):
    """Both predictions: speed changing at ``accel`` (floored at 0), turn rate at ``yaw_acc``
    (a shrinking rate stops at 0, a growing one at max(|rate|, ``lat_max / v``)), total turn
    capped at ``max_turn``."""
    n = nb.shape[0]
    out = np.zeros((n, m, 3))
    for i in range(n):
        x, y = nb[i, 1], nb[i, 2]
        v = np.hypot(nb[i, 3], nb[i, 4])
        h = np.arctan2(nb[i, 4], nb[i, 3]) if v > 1e-6 else nb[i, 5]
        r, r_acc = yaw_rate[i], yaw_acc[i]
        cap = max(abs(r), lat_max / max(v, 1e-6))
        turned = 0.0
        for j in range(m):
            out[i, j, 0], out[i, j, 1], out[i, j, 2] = x, y, h
            dh = r * dt
            if abs(turned + dh) > max_turn:
                dh = 0.0
            turned += dh
            v_next = max(v + accel[i] * dt, 0.0)
            step = 0.5 * (v + v_next) * dt
            h_mid = h + 0.5 * dh
            x += step * np.cos(h_mid)
            y += step * np.sin(h_mid)
            h += dh
            v = v_next
            r_next = r + r_acc * dt
            if r * r_next < 0.0:  # a shrinking rate has reached 0: the car drives on straight
                r_next, r_acc = 0.0, 0.0
            if abs(r_next) > cap:
                r_next = cap if r_next > 0 else -cap
            r = r_next
    return out


@njit
def _plan_kernel(
    path, headings, nb, traj, dt, time_gap, radius, d_along, d_across, t_in, t_out, ignore_followers, growth=0.0
):
    """Per profile p and neighbour i: conflict[p, i] and the time of its first conflicting
    close pair t_first[p, i] (inf if none); per neighbour the zone entry arc length, and
    whether it is close to the path now (on_path). Profile p has the ego at waypoint k
    from ``t_in[p, k]`` to ``t_out[p, k]`` (equal while moving; inf for where it stops).

    A predicted position is *close* to waypoint k when the two footprints (rectangles, the
    ego's at waypoint k along the path) come within a margin: along the path within
    ``d_along`` (ego half length + margin) plus the other's half extent along it, across
    within ``d_across`` (ego half width + margin) plus its half extent across (half length x
    |sin| + half width x |cos| of the relative heading). A car standing across the path is
    seen from its nose, not its centre; a car in the adjacent parallel lane (4 m) is not close.
    Both margins grow by ``growth`` [m/s] times the prediction time (0: constant margins).
    """
    n, k_len, n_prof = nb.shape[0], path.shape[0], t_in.shape[0]
    m = traj.shape[1]
    conflict = np.zeros((n_prof, n), dtype=np.bool_)
    t_first = np.full((n_prof, n), np.inf)
    s_entry = np.full(n, np.inf)
    on_path = np.zeros(n, dtype=np.bool_)
    ox, oy = path[0, 0], path[0, 1]
    check_followers = False
    tangent_heading = 0.0
    if ignore_followers and k_len > 1:
        tx, ty = path[1, 0] - ox, path[1, 1] - oy
        norm = np.hypot(tx, ty)
        if norm > 1e-9:
            tangent_heading = np.arctan2(ty, tx)
            check_followers = True
    s_path = _arc_length(path)
    xmin, xmax = path[:, 0].min(), path[:, 0].max()
    ymin, ymax = path[:, 1].min(), path[:, 1].max()
    reach = max(d_along, d_across) + HALF_LENGTH + growth * (m - 1) * dt
    cosk, sink = np.cos(headings), np.sin(headings)
    for i in range(n):
        x, y = nb[i, 1], nb[i, 2]
        rx, ry = x - ox, y - oy
        if not (nb[i, 0] > 0.5 and rx * rx + ry * ry <= radius * radius):
            continue
        # A follower (behind the ego, in its lane, driving its way) is not the ego's to avoid.
        # Narrow on purpose: a car closing in from the side-rear (a merge into the exit lane)
        # is not a follower.
        if (
            check_followers
            and rx * np.cos(tangent_heading) + ry * np.sin(tangent_heading) < 0.0
            and abs(-rx * np.sin(tangent_heading) + ry * np.cos(tangent_heading)) < FOLLOWER_LATERAL
            and np.cos(nb[i, 5] - tangent_heading) > FOLLOWER_COS
        ):
            continue
        # bounding boxes first
        bx0, bx1 = traj[i, :, 0].min() - reach, traj[i, :, 0].max() + reach
        by0, by1 = traj[i, :, 1].min() - reach, traj[i, :, 1].max() + reach
        if bx1 < xmin or bx0 > xmax or by1 < ymin or by0 > ymax:
            continue
        k_first = k_len
        for j in range(m):
            t = j * dt
            grow = growth * t
            px, py, ph = traj[i, j, 0], traj[i, j, 1], traj[i, j, 2]
            for k in range(k_len):
                dx, dy = px - path[k, 0], py - path[k, 1]
                if abs(dx) > reach or abs(dy) > reach:
                    continue
                along = dx * cosk[k] + dy * sink[k]
                across = -dx * sink[k] + dy * cosk[k]
                rel = ph - headings[k]
                sr, cr = abs(np.sin(rel)), abs(np.cos(rel))
                if (
                    abs(along) < d_along + grow + HALF_LENGTH * cr + HALF_WIDTH * sr
                    and abs(across) < d_across + grow + HALF_LENGTH * sr + HALF_WIDTH * cr
                ):
                    if k < k_first:
                        k_first = k
                    if j == 0:
                        on_path[i] = True
                    for p in range(n_prof):
                        if t_in[p, k] - time_gap < t < t_out[p, k] + time_gap:
                            conflict[p, i] = True
                            t_first[p, i] = min(t_first[p, i], max(t, t_in[p, k]))
        if k_first < k_len:
            s_entry[i] = s_path[k_first]
    return conflict, s_entry, on_path, t_first


def _cap_speed(traj: np.ndarray, v_cap: float, dt: float) -> np.ndarray:
    """Re-time (n, m, 3) straight trajectories so that no step is longer than ``v_cap * dt``."""
    out = traj.copy()
    for i in range(traj.shape[0]):
        step = np.diff(traj[i, :, :2], axis=0)
        length = np.hypot(step[:, 0], step[:, 1])
        scale = np.minimum(1.0, v_cap * dt / np.maximum(length, 1e-12))
        out[i, 1:, :2] = traj[i, 0, :2] + np.cumsum(step * scale[:, None], axis=0)
    return out


HALF_LENGTH = 2.5  #: [m] half length of a highway-env car
FOLLOWER_LATERAL = 1.5  #: [m] a follower is within this of the ego's heading line ...
FOLLOWER_COS = 0.94  #: ... and heads within 20 degrees of it
HALF_WIDTH = 1.0  #: [m] half width
YAW_LAT_MAX = 5.0  #: [m/s^2] a growing predicted turn rate stops at this lateral acceleration (yaw_accel_max)


PREDICTIONS = ("cv", "ctrv", "ctra", "turns")  #: neighbour motion models (``prediction=``)

#: ``[low, high]`` of each numeric option of :class:`PlusAvoidance` (``POSITIVE`` ones also > 0),
#: checked by the rule and, before any episode, by the command line
#: (``mabench.agents.mpc.agent._check_numbers``)
OPTION_BOUNDS: dict[str, tuple[float, float]] = {
    "accel": (0.0, A_MAX),
    "decel": (0.0, A_MAX),
    "horizon": (0.0, 10.0),
    "dt": (0.01, 1.0),
    "time_gap": (0.0, 2.0),
    "radius": (0.0, 1000.0),
    "d_along": (0.0, 20.0),
    "d_across": (0.0, 20.0),
    "max_turn": (0.0, 2.0 * np.pi),
    "start_speed": (0.0, 40.0),
    "turn_accel": (0.0, 20.0),
    "stop_margin": (0.0, 50.0),
    "release_steps": (0, 100),
    "w_v_active": (0.0, 1e4),
    "patience": (0.0, 1e3),
    "impatient_gap": (0.0, 2.0),
    "impatient_along": (0.0, 20.0),
    "impatient_across": (0.0, 20.0),
    "defer_decel": (0.0, A_MAX),
    "yaw_accel_max": (0.0, 50.0),
    "margin_growth": (0.0, 10.0),
    "defer_turns": (0.0, 20.0),
}
POSITIVE = ("accel", "decel", "horizon", "radius", "d_along", "d_across", "turn_accel", "w_v_active",
            "impatient_along", "impatient_across")  # fmt: skip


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
        d_along, d_across: footprint margins of a close pair, along and across the path [m]
            (ego half length 2.5 + 0.5, half width 1 + 0.5; ``_plan_kernel``).
        max_turn: a neighbour's predicted heading change is capped at this [rad].
        prediction: neighbours' motion model: ``"cv"`` constant velocity, ``"ctrv"`` constant
            turn rate and speed, ``"ctra"`` constant turn rate and acceleration (rates
            estimated from the previous step's observation), ``"turns"`` constant velocity
            plus, for every car faster than 2 m/s, a left and a right turn at the lateral
            acceleration ``turn_accel`` [m/s^2] (a physical bound, not a map: at 30 m/s the
            turns are wide) — a conflict with any hypothesis counts.
        start_speed: a neighbour slower than this [m/s] is also predicted to set off
            (``START_ACCEL`` up to ``START_CRUISE`` along its heading); 0 disables it.
        stop_margin: stop this far before the zone entry [m].
        release_steps: steps a faster profile must stay clear before it is taken.
        w_v_active: speed weight while the tracked profile is below the nominal speed.
        patience: impatience (off at 0, the default): once the ego has spent this long [s] in
            total below its fastest profile (and, unless ``wait_speed`` is None, slower than
            ``wait_speed`` [m/s]), it accepts smaller gaps for the rest of the episode:
            ``impatient_gap`` instead of ``time_gap`` and the footprint margins
            ``impatient_along`` / ``impatient_across`` instead of ``d_along`` / ``d_across``.
            It trades timeouts for collisions (``docs/mpc_plus.md``).
        defer_decel: deferring (off at 0, the default): when the fastest profile meets a
            conflict but driving it one more control step still leaves a stop ``stop_margin``
            before that conflict's zone at no more than ``defer_decel`` [m/s^2], with the stop
            (and standing there) conflict-free, the fastest profile is driven and the choice
            made again at the next step (``deferred`` is then True). Also a trade of timeouts
            for collisions (``docs/mpc_plus.md``).
        yaw_accel_max: turn-rate change (off at 0, the default; ``prediction="ctrv"`` only): each
            neighbour's turn rate is also differenced against the last step's, and predicted to
            keep changing at that rate [rad/s^2], clipped to +-``yaw_accel_max``: a car entering a
            turn is predicted to tighten it (up to ``YAW_LAT_MAX`` lateral acceleration, or its
            current rate if higher), one leaving a turn to straighten (not to turn back).
        margin_growth: both footprint margins grow by this [m/s] times the prediction time (0, the
            default: constant margins), for a prediction that is surer of the next second than of
            the third.
        defer_turns: a robust reserve for deferring (off at 0, the default; with ``defer_decel``):
            the deferred plan's stop must also stay clear, from when the ego would stand there, of
            every car faster than 2 m/s predicted turning left and right at this lateral
            acceleration [m/s^2] (with the rule's time gap and margins): a stop kept in reserve
            inside a junction is where a turn that begins later sweeps (``docs/mpc_plus.md``).

    Attributes:
        active: the tracked profile is below the nominal one (or the ego stops).
        level: index of the chosen profile in ``levels``, ``len(levels)`` for a stop.
        crossing: (2,) zone entry [m] the ego stops before, or None.
        last_conflicts: ``(conflict (P, n), s_entry (n,), on_path (n,), stop_clear)`` of the last
            update (``stop_clear`` None when a profile was clear).
        last_first: (P, n) time [s] of each profile's first conflict with each neighbour (inf if
            none) in the last update.
        waited: [s] time spent below the fastest profile (and below ``wait_speed``) since reset.
        deferred: the last update kept the fastest profile by deferring (``defer_decel``).
    """

    # the checked options (set in __init__, from check_signature_options)
    accel: float
    decel: float
    horizon: float
    dt: float
    time_gap: float
    radius: float
    d_along: float
    d_across: float
    max_turn: float
    prediction: str
    start_speed: float
    turn_accel: float
    stop_margin: float
    release_steps: int
    w_v_active: float
    patience: float
    impatient: tuple[float, float, float]
    wait_speed: float
    defer_decel: float
    yaw_accel_max: float
    margin_growth: float
    defer_turns: float

    def __init__(
        self,
        levels: tuple[float, ...] = (1.0, 0.7, 0.4),
        accel: float = A_MAX,
        decel: float = 3.0,
        horizon: float = 3.0,
        dt: float = 0.1,
        time_gap: float = 0.1,
        radius: float = 100.0,
        d_along: float = 3.0,
        d_across: float = 1.5,
        max_turn: float = 1.6,
        prediction: str = "ctrv",
        start_speed: float = 0.0,
        turn_accel: float = 3.0,
        stop_margin: float = 5.0,
        release_steps: int = 1,
        w_v_active: float = 100.0,
        patience: float = 0.0,
        impatient_gap: float = 0.05,
        impatient_along: float = 2.5,
        impatient_across: float = 1.1,
        wait_speed: float | None = None,
        defer_decel: float = 0.0,
        yaw_accel_max: float = 0.0,
        margin_growth: float = 0.0,
        defer_turns: float = 0.0,
    ) -> None:
        try:
            self.levels = np.atleast_1d(np.asarray(levels, dtype=float))  # levels=0.5: one profile
        except (TypeError, ValueError):
            self.levels = np.zeros(0)
        if (
            self.levels.ndim != 1
            or len(self.levels) < 1
            or not np.all(np.isfinite(self.levels) & (self.levels > 0))
            or not np.all(np.diff(self.levels) < 0)
        ):
            raise ValueError(
                f"levels must be positive fractions of the reference speed, fastest first "
                f"(on the command line: levels=1.0,0.7,0.4), got {levels!r}"
            )
        if not (isinstance(defer_decel, numbers.Real) and 0 <= defer_decel <= A_MAX):
            raise ValueError(
                f"defer_decel must be a braking rate in [0, {A_MAX:g}] m/s^2 (0 turns deferring off), "
                f"got {defer_decel!r}"
            )
        c = check_signature_options(
            "avoidance='plus'",
            PlusAvoidance.__init__,
            {name: value for name, value in locals().items() if name in OPTION_BOUNDS},
            positive=POSITIVE,
            bounds=OPTION_BOUNDS,
        )
        if c["dt"] > c["horizon"]:
            raise MabenchError(
                f"avoidance='plus': option 'dt' (the prediction step) must not exceed 'horizon' "
                f"({c['horizon']!r} s), got {c['dt']!r}"
            )
        self.accel, self.decel = c["accel"], c["decel"]
        self.horizon, self.dt, self.time_gap = c["horizon"], c["dt"], c["time_gap"]
        self.radius, self.d_along, self.d_across = c["radius"], c["d_along"], c["d_across"]
        self.max_turn = c["max_turn"]
        if prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be 'cv', 'ctrv', 'ctra' or 'turns', got {prediction!r}")
        self.prediction = prediction
        self.start_speed, self.turn_accel, self.stop_margin = c["start_speed"], c["turn_accel"], c["stop_margin"]
        self.release_steps, self.w_v_active, self.patience = c["release_steps"], c["w_v_active"], c["patience"]
        self.impatient = (c["impatient_gap"], c["impatient_along"], c["impatient_across"])
        if wait_speed is not None and not (isinstance(wait_speed, numbers.Real) and wait_speed >= 0):
            raise ValueError(
                f"wait_speed must be a speed >= 0 m/s, or None to count every slowed step, got {wait_speed!r}"
            )
        self.wait_speed = np.inf if wait_speed is None else float(wait_speed)
        self.defer_decel = c["defer_decel"]
        self.yaw_accel_max = c["yaw_accel_max"]
        self.margin_growth = c["margin_growth"]
        self.defer_turns = c["defer_turns"]
        self.reset()

    def reset(self) -> None:
        self.active = False
        self.level = 0
        self.crossing: np.ndarray | None = None
        self.last_conflicts: tuple[np.ndarray, np.ndarray, np.ndarray, bool | None] | None = None
        self.last_first: np.ndarray | None = None
        self._s_cross = np.inf
        self._clear = np.zeros(len(self.levels), dtype=int)  # consecutive clear steps per profile
        self._target = np.inf
        self._prev_nb = np.zeros((0, 6))
        self._prev_yaw = np.zeros(0)
        self._yaw_acc = np.zeros(0)
        self._waited_steps = 0
        self.deferred = False

    def _motion(self, nb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Yaw rate [rad/s] and acceleration [m/s^2] of each neighbour, from the previous
        step's neighbours (matched by the constant-velocity position they predicted; 0 when
        unmatched). The observation holds no ids, so the agent keeps this memory itself."""
        yaw, acc, turning = _match_motion(nb, self._prev_nb, self.dt)
        prev = self._prev_nb
        if self.yaw_accel_max > 0:  # the change of each matched car's turn rate since the last step
            yaw_acc = np.zeros(nb.shape[0])
            if len(self._prev_yaw) == len(prev):
                ok = turning >= 0
                ok[ok] = np.isfinite(self._prev_yaw[turning[ok]])  # the car had a turn rate at the last step too
                yaw_acc[ok] = (yaw[ok] - self._prev_yaw[turning[ok]]) / self.dt
            self._prev_yaw = np.where(turning >= 0, yaw, np.nan)  # nan: no turn rate measured (unmatched or slow)
            self._yaw_acc = np.clip(yaw_acc, -self.yaw_accel_max, self.yaw_accel_max)
        self._prev_nb = nb.copy()
        return yaw, np.clip(acc, -6.0, 6.0)

    def _turns(self, nb: np.ndarray, lateral: float, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every car faster than 2 m/s predicted turning left, then every one turning right, at the
        lateral acceleration ``lateral`` [m/s^2]: (owners (2h,) indices into ``nb``, their rows, (2h, m, 3))."""
        speed = np.hypot(nb[:, 3], nb[:, 4])
        movers = np.nonzero((nb[:, 0] > 0.5) & (speed > 2.0))[0]
        owners = np.concatenate([movers, movers])
        yaw = np.concatenate([lateral / speed[movers], -lateral / speed[movers]])
        traj = _predict(nb[owners], yaw, np.zeros(len(owners)), m, self.dt, self.max_turn)
        return owners, nb[owners], traj

    def sight_speed(self, route: np.ndarray) -> float:
        """Highest reference speed [m/s] from which the car stops (at ``A_MAX``, ``stop_margin``
        short) within the route it checks, ``sqrt(2 A_MAX (L - stop_margin))`` with ``L`` the
        route's arc length; inf for a route that ends inside the observation (its last point
        repeats: the clamped end of the agent's route, nothing beyond it is unseen)."""
        path = np.asarray(route, dtype=float)[:, :2]
        if len(path) < 2 or np.array_equal(path[-1], path[-2]):
            return np.inf
        length = float(np.sum(np.hypot(*np.diff(path, axis=0).T)))
        return float(np.sqrt(2.0 * A_MAX * max(length - self.stop_margin, 0.0)))

    def update(self, state: np.ndarray, route: np.ndarray, neighbours: np.ndarray, v_cruise: float = 0.0) -> bool:
        path = np.ascontiguousarray(np.asarray(route, dtype=float)[:, :2])
        nb = np.ascontiguousarray(np.asarray(neighbours, dtype=float).reshape(-1, 6))
        v = max(float(state[3]), 0.0)
        v_cruise = max(float(v_cruise), 1.0)
        targets = self.levels * v_cruise
        s_path = _arc_length(path)
        t_ego = _profile_times(s_path, v, targets, self.accel, self.decel)
        m = int(round(self.horizon / self.dt)) + 1
        if self.prediction in ("ctrv", "ctra"):  # the only models that use the estimated rates
            yaw, acc = self._motion(nb)
            if self.prediction != "ctra":
                acc[:] = 0.0
        else:
            yaw, acc = np.zeros(len(nb)), np.zeros(len(nb))
        if self.yaw_accel_max > 0 and self.prediction == "ctrv":
            traj = _predict_yaw_accel(nb, yaw, self._yaw_acc, m, self.dt, self.max_turn, YAW_LAT_MAX)
        else:
            traj = _predict(nb, yaw, acc, m, self.dt, self.max_turn)
        # Extra hypotheses, each owned by a neighbour: a standing car that sets off, a moving
        # car that turns left or right (at the lateral acceleration ``turn_accel``).
        owners, extra_nb, extra_traj = [], [], []
        if self.start_speed > 0:
            starters = _start_hypotheses(nb, self.start_speed)
            if len(starters):
                extra = nb[starters].copy()
                extra[:, 3] = 1e-3 * np.cos(extra[:, 5])  # heading direction, accelerating from rest
                extra[:, 4] = 1e-3 * np.sin(extra[:, 5])
                t = _predict(
                    extra, np.zeros(len(starters)), np.full(len(starters), START_ACCEL), m, self.dt, self.max_turn
                )
                owners.append(starters)
                extra_nb.append(extra)
                extra_traj.append(_cap_speed(t, START_CRUISE, self.dt))
        if self.prediction == "turns":
            movers, turn_nb, turn_traj = self._turns(nb, self.turn_accel, m)
            if len(movers):
                owners.append(movers)
                extra_nb.append(turn_nb)
                extra_traj.append(turn_traj)
        n_real = len(nb)
        if owners:
            starters = np.concatenate(owners)
            traj = np.concatenate([traj] + extra_traj)
            nb = np.concatenate([nb] + extra_nb)
        headings = (
            np.ascontiguousarray(np.asarray(route, dtype=float)[:, 2])
            if np.shape(route)[1] > 2
            else np.zeros(len(path))
        )
        time_gap, d_along, d_across = self.time_gap, self.d_along, self.d_across
        if self.impatient_now:
            time_gap, d_along, d_across = self.impatient
        args = (path, headings, nb, traj, self.dt, time_gap, self.radius, d_along, d_across)
        g = self.margin_growth
        conflict, s_entry, on_path, t_first = _plan_kernel(*args, t_ego, t_ego, True, g)
        if len(nb) > n_real:  # a hypothesis counts for the neighbour it was made for
            conflict_real = conflict[:, :n_real].copy()
            t_real = t_first[:, :n_real].copy()
            s_real = s_entry[:n_real].copy()
            for h, owner in enumerate(starters):
                conflict_real[:, owner] |= conflict[:, n_real + h]
                t_real[:, owner] = np.minimum(t_real[:, owner], t_first[:, n_real + h])
                if conflict[:, n_real + h].any():
                    s_real[owner] = min(s_real[owner], s_entry[n_real + h])
            conflict, s_entry, on_path, t_first = conflict_real, s_real, on_path[:n_real], t_real
        clear = ~conflict.any(axis=1)
        self._clear = np.where(clear, self._clear + 1, 0)
        previous = self.level
        n_levels = len(self.levels)
        # 1. the fastest clear profile (a faster one than last step's only once clear long enough)
        level = n_levels
        for p in range(n_levels):
            if clear[p] and (p >= previous or self._clear[p] >= self.release_steps):
                level = p
                break
        self.deferred = False
        if level > 0 and not clear[0] and self.defer_decel > 0:
            # 1b. the fastest profile meets a conflict, but it can still be driven one more step
            # with a stop before its nearest conflicting zone kept in reserve (braking at no more
            # than defer_decel): drive it, and decide again at the next step.
            s_zone = float(np.min(np.where(conflict[0], s_entry, np.inf)))
            times = deferred_stop_times(
                s_path, v, targets[0], s_zone - self.stop_margin, self.accel, self.decel, self.defer_decel
            )
            if times is not None:
                d_conflict, _, _, _ = _plan_kernel(*args, times[0][None], times[1][None], True, g)
                if not d_conflict.any() and self.defer_turns > 0:
                    # the reserve stop must also be clear of every mover that turns left or right
                    # (at defer_turns m/s^2 lateral): a stop kept inside a junction is where a turn
                    # that begins later sweeps
                    movers, turn_nb, turn_traj = self._turns(nb[:n_real], self.defer_turns, m)
                    if len(movers):
                        stand_in = np.where(np.isinf(times[1]), times[0], np.inf)[None]
                        h_args = (path, headings, turn_nb, turn_traj, self.dt, time_gap, self.radius, d_along, d_across)
                        d_conflict, _, _, _ = _plan_kernel(*h_args, stand_in, times[1][None], True, g)
                if not d_conflict.any():
                    level = 0
                    self.deferred = True
        self.crossing, self._s_cross = None, np.inf
        stop_clear = None
        if level == n_levels:
            # 2. else stop before the nearest conflicting zone, if standing there is clear
            hit = conflict.any(axis=0)
            i = int(np.argmin(np.where(hit, s_entry, np.inf)))
            s_zone = float(s_entry[i])
            t_in, t_out = stop_times(s_path, v, s_zone - self.stop_margin, A_MAX)
            stop_conflict, _, _, stop_first = _plan_kernel(*args, t_in[None], t_out[None], True, g)
            stop_clear = not stop_conflict.any()
            # (stop_times stops at the braking distance when the margin cannot be kept, so a
            # zone too close to stop before shows as a stop that is not clear)
            # 3. nothing is clear: the option whose first conflict comes latest (standing wins
            # ties, and always when a car stands on the route ahead)
            t_move = t_first.min(axis=1)
            best = int(np.argmax(t_move))
            if on_path[i] or stop_clear or stop_first.min() >= t_move[best]:
                self._s_cross = s_zone
                k = int(np.searchsorted(s_path, s_zone))
                self.crossing = path[min(k, len(path) - 1)].copy()
            else:
                level = best
        self.last_conflicts = (conflict, s_entry, on_path, stop_clear)
        self.last_first = t_first
        self.level = level
        if level > 0 and v < self.wait_speed:
            self._waited_steps += 1
        self._target = targets[level] if level < n_levels else 0.0
        # Engaged when some profile meets a conflict: the chosen profile's timing is what made
        # it clear, so it is tracked as predicted (w_v_active), even the fastest one.
        self.active = bool(conflict.any())
        return self.active

    @property
    def waited(self) -> float:
        """[s] control steps spent below the fastest profile (and below ``wait_speed``) since
        the last reset."""
        return self._waited_steps * TS

    @property
    def impatient_now(self) -> bool:
        """The ego has waited ``patience`` seconds or more (``patience`` > 0; counted in
        whole control steps): the impatient margins apply."""
        return self.patience > 0 and self._waited_steps >= round(self.patience / TS)

    @property
    def s_cross(self) -> float:
        """Arc length [m] to the zone entry the ego stops before, inf if none."""
        return self._s_cross

    def reference_speed(self, v_nominal, v_now: float, n_points: int, ts: float) -> tuple[np.ndarray, float]:
        """(n_points,) reference speeds [m/s] and the speed weight: the chosen profile, or the
        ramp to the stop point, capping the nominal speed while engaged."""
        cap = None
        if self.active and self.level >= len(self.levels):
            cap = speed_ramp(v_now, self._s_cross, n_points, ts, self.stop_margin, A_MAX)
        elif self.active:
            k = np.arange(n_points) * ts
            v0, target = max(float(v_now), 0.0), self._target
            rate = self.accel if target > v0 else self.decel
            cap = v0 + np.sign(target - v0) * np.minimum(rate * k, abs(target - v0))
        return lowered_reference(v_nominal, n_points, cap, self.w_v_active)
