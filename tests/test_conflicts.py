"""Exact unit tests of mabench.conflicts (predicted crossings and the stopping ramp)."""

import numpy as np
import pytest

from mabench.conflicts import Conflicts, predict_conflicts, speed_ramp, travel_time


def straight_route(k: int = 50) -> np.ndarray:
    s = np.arange(k, dtype=float)
    return np.stack([s, np.zeros(k), np.zeros(k)], axis=1)  # along +x from the origin


def neighbours(*rows) -> np.ndarray:
    """(9, 6) table from rows (x, y, vx, vy); heading from the velocity."""
    nb = np.zeros((9, 6))
    for i, (x, y, vx, vy) in enumerate(rows):
        nb[i] = [1.0, x, y, vx, vy, np.arctan2(vy, vx)]
    return nb


def test_crossing_with_matched_arrival_is_a_conflict():
    # Ego at 10 m/s along y = 0; the other car crosses x = 20 upwards at 10 m/s, both there at
    # t = 2 s. The zone entry is the first waypoint within d_min = 3.5 m of the other's
    # predicted path: x = 17 (3 m from it), reached at t = 1.7 s; the other first comes within
    # 3.5 m of the route at y = -3, t = 1.7 s.
    c = predict_conflicts(straight_route(), 10.0, neighbours((20.0, -20.0, 0.0, 10.0)))
    assert isinstance(c, Conflicts)
    assert c.has_crossing[0] and c.is_conflict[0]
    assert c.s[0] == pytest.approx(17.0, abs=1e-9)
    assert np.allclose(c.points[0], [17.0, 0.0])
    assert c.t_ego[0] == pytest.approx(1.7, abs=1e-9)
    assert c.t_other[0] == pytest.approx(1.7, abs=1e-9)
    assert not c.on_path[0]
    assert c.nearest_distance == pytest.approx(17.0, abs=1e-9)
    assert c.min_ttc == pytest.approx(1.7, abs=1e-9)
    assert c.any and c.nearest_index == 0
    assert not c.is_conflict[1:].any() and np.isinf(c.s[1:]).all() and np.isnan(c.points[1:]).all()


def test_time_gap_decides_which_crossings_are_conflicts():
    # The other car starts at (20, y0), 10 m/s upwards; the ego at 10 m/s along y = 0. Both
    # sample at 1 m / 0.1 s, so the ego is at waypoint k at t = k / 10 and the other at
    # y0 + j at t = j / 10. A pair (j, k) is close when (k - 20)^2 + (y0 + j)^2 < 3.5^2
    # (k in 17..23) and in time when |k - j| / 10 < 0.75, i.e. |k - j| <= 7.
    # Other too early: for y0 = -8 every close pair has k - j >= 8 (j = 9..11 at y = 1..3
    # against k >= 17, 18, 19); y0 = -9 has (j, k) = (12, 19). Other too late: y0 = -31 has
    # (28, 21) (y = -3), y0 = -32 needs k >= 24 or j <= 28, impossible.
    conflicting = [
        y0
        for y0 in range(-45, 0)
        if predict_conflicts(
            straight_route(), 10.0, neighbours((20.0, float(y0), 0.0, 10.0)), horizon=5.0, time_gap=0.75
        ).is_conflict[0]
    ]
    assert conflicting == list(range(-31, -8))
    # Every one of them still crosses the route (a crossing, not a conflict).
    for y0 in (-40, -32, -8, -5):
        c = predict_conflicts(
            straight_route(), 10.0, neighbours((20.0, float(y0), 0.0, 10.0)), horizon=5.0, time_gap=0.75
        )
        assert c.has_crossing[0] and c.s[0] == pytest.approx(17.0) and not c.is_conflict[0]
        assert c.nearest_distance == np.inf and c.min_ttc == np.inf


def test_parallel_and_diverging_paths_do_not_cross():
    nb = neighbours(
        (5.0, 4.0, 10.0, 0.0),  # adjacent lane (4 m lane width), same direction
        (40.0, -4.0, -10.0, 0.0),  # adjacent lane, oncoming
        (10.0, 4.0, 0.0, 8.0),  # moving away from the route
        (30.0, -6.0, 3.0, -8.0),  # diverging
    )
    c = predict_conflicts(straight_route(), 10.0, nb, horizon=5.0)
    assert not c.has_crossing.any()
    assert not c.is_conflict.any() and not c.on_path.any()
    assert c.nearest_distance == np.inf and c.min_ttc == np.inf


def test_merge_zone_starts_where_the_paths_first_come_close():
    # The other car merges at a shallow angle: from (10, -6) it reaches (30, 0), where the
    # centrelines meet, at t = 3 s, when the ego does. Its path's distance from waypoint k is
    # |k - 30| * 6 / sqrt(20^2 + 6^2) = 0.287 |k - 30|: 3.45 m at k = 18, 3.74 m at k = 17.
    # The crossing (the point the ego must stop before) is the zone entry x = 18, not x = 30:
    # stopping before x = 30 would leave the ego's nose in the other's lane.
    c = predict_conflicts(straight_route(), 10.0, neighbours((10.0, -6.0, 20.0 / 3.0, 2.0)))
    assert c.is_conflict[0]
    assert c.s[0] == pytest.approx(18.0, abs=1e-9)
    assert c.t_ego[0] == pytest.approx(1.8, abs=1e-9)


def test_vehicle_beyond_radius_is_ignored():
    nb = neighbours((20.0, -20.0, 0.0, 10.0))  # 28 m from the ego, conflicting
    assert predict_conflicts(straight_route(), 10.0, nb, radius=100.0).is_conflict[0]
    c = predict_conflicts(straight_route(), 10.0, nb, radius=25.0)
    assert not c.has_crossing[0] and not c.is_conflict[0]


def test_no_neighbours():
    for nb in (np.zeros((9, 6)), np.zeros((0, 6))):
        c = predict_conflicts(straight_route(), 10.0, nb)
        assert c.is_conflict.shape == (len(nb),)
        assert not c.any
        assert c.nearest_distance == np.inf and c.min_ttc == np.inf and c.nearest_index == -1


def test_absent_rows_are_ignored_even_if_not_zero():
    nb = neighbours((20.0, -20.0, 0.0, 10.0))
    nb[0, 0] = 0.0
    assert not predict_conflicts(straight_route(), 10.0, nb).has_crossing.any()


def test_follower_in_the_same_lane_is_ignored_leader_is_not():
    follower = neighbours((-6.0, 0.0, 12.0, 0.0))
    assert not predict_conflicts(straight_route(), 10.0, follower).has_crossing[0]
    assert predict_conflicts(straight_route(), 10.0, follower, ignore_followers=False).is_conflict[0]
    leader = neighbours((6.0, 0.0, 2.0, 0.0))  # slow car 6 m ahead: 0.6 s headway
    c = predict_conflicts(straight_route(), 10.0, leader)
    # on the route now; zone entry 3 m ahead of the ego (3.5 m short of the leader's centre)
    assert c.is_conflict[0] and c.on_path[0]
    assert c.s[0] == pytest.approx(3.0) and c.t_other[0] == 0.0


def test_car_standing_on_the_route_is_a_conflict_within_the_horizon():
    standing = neighbours((25.0, 0.5, 0.0, 0.0))  # e.g. an IDM car yielding in the junction
    c = predict_conflicts(straight_route(), 10.0, standing, horizon=3.0)
    # zone entry: first k with (k - 25)^2 + 0.25 < 12.25, k = 22, reached at 2.2 s
    assert c.is_conflict[0] and c.on_path[0] and c.s[0] == pytest.approx(22.0)
    # ... but only while the ego gets there within the horizon (+ time gap): at 5 m/s the
    # ego is at the car's zone at 4.4 s > 3 + 0.8 s
    assert not predict_conflicts(straight_route(), 5.0, standing, horizon=3.0).is_conflict[0]
    assert predict_conflicts(straight_route(), 5.0, standing, horizon=5.0).is_conflict[0]


def test_stopped_ego_still_sees_a_crossing_ahead():
    # A car about to pass 2 m ahead of a stopped ego: t_ego uses the 1 m/s creep speed.
    c = predict_conflicts(straight_route(), 0.0, neighbours((2.0, -12.0, 0.0, 6.0)))
    assert c.has_crossing[0] and c.s[0] == 0.0 and c.t_ego[0] == 0.0
    assert c.is_conflict[0]


def test_accelerating_ego_prediction():
    # From 2 m/s at 4 m/s^2 to 10 m/s: 12 m in 2 s, then 10 m/s.
    assert travel_time(12.0, 2.0, 4.0, 10.0) == pytest.approx(2.0)
    assert travel_time(32.0, 2.0, 4.0, 10.0) == pytest.approx(4.0)
    assert travel_time(6.0, 2.0, 0.0, 0.0) == pytest.approx(3.0)
    # A stopped ego that would set off now sees a car that reaches x = 12 at t = 2 s, which
    # at the 1 m/s creep speed it would miss by 10 s.
    nb = neighbours((12.0, -12.0, 0.0, 6.0))
    assert not predict_conflicts(straight_route(), 0.0, nb).is_conflict[0]
    assert predict_conflicts(straight_route(), 0.0, nb, ego_accel=4.0, ego_cruise=10.0).is_conflict[0]


def broadcast_oracle(
    path, ego_speed, nb, horizon=3.0, dt=0.1, time_gap=0.8, radius=100.0, d_min=3.5, ego_accel=0.0, ego_cruise=0.0
):
    """The module doc's definition as one NumPy broadcast over (neighbours x time x waypoints),
    every neighbour kept (the implementation this package had before its compiled kernel)."""
    path = np.asarray(path, dtype=float)[:, :2]
    n = len(nb)
    rel = nb[:, 1:3] - path[0]
    keep = (nb[:, 0] > 0.5) & (np.sum(rel * rel, axis=1) <= radius * radius)
    tangent = (path[1] - path[0]) / np.hypot(*(path[1] - path[0]))
    keep &= ~((rel @ tangent < 0.0) & (np.cos(nb[:, 5] - np.arctan2(tangent[1], tangent[0])) > 0.5))
    t = np.arange(int(round(horizon / dt)) + 1) * dt
    s_path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    v0 = max(ego_speed, 1.0)
    t_ego = s_path / v0
    if ego_accel > 0.0 and ego_cruise > v0:  # accelerating at ego_accel up to ego_cruise
        s_acc = (ego_cruise**2 - v0**2) / (2.0 * ego_accel)
        t_acc = (-v0 + np.sqrt(v0 * v0 + 2.0 * ego_accel * np.minimum(s_path, s_acc))) / ego_accel
        t_ego = t_acc + np.maximum(s_path - s_acc, 0.0) / ego_cruise
    pred = nb[:, None, 1:3] + t[None, :, None] * nb[:, None, 3:5]  # (n, M, 2)
    close = np.sum((pred[:, :, None, :] - path[None, None]) ** 2, axis=-1) < d_min * d_min  # (n, M, K)
    close &= keep[:, None, None]
    zone, near_t = close.any(axis=1), close.any(axis=2)
    found, k_in, j_in = zone.any(axis=1), zone.argmax(axis=1), near_t.argmax(axis=1)
    sync = np.abs(t_ego[None, :] - t[:, None]) < time_gap
    inf = np.full(n, np.inf)
    return {
        "has_crossing": found,
        "s": np.where(found, s_path[k_in], inf),
        "t_ego": np.where(found, t_ego[k_in], inf),
        "t_other": np.where(found, t[j_in], inf),
        "is_conflict": (close & sync[None]).any(axis=(1, 2)),
        "points": np.where(found[:, None], path[k_in], np.nan),
        "on_path": near_t[:, 0],
    }


def random_traffic(rng, route, cases=200):
    """(neighbours, ego speed, horizon) cases around ``route``: random cars, one standing by the
    route, one driving along it and one crossing it at the route's waypoints."""
    out = []
    for _ in range(cases):
        nb = np.zeros((9, 6))
        nb[:, 0] = rng.random(9) < 0.8
        nb[:, 1:3] = rng.uniform(-40.0, 60.0, (9, 2))
        nb[:, 3:5] = rng.uniform(-12.0, 12.0, (9, 2))
        k = rng.integers(0, len(route), 2)
        nb[0, 1:5] = [*(route[k[0], :2] + rng.normal(0.0, 2.0, 2)), 0.0, 0.0]  # standing by the route
        nb[1, 1:3] = route[k[1], :2] - 3.0 * nb[1, 3:5]  # at a waypoint in 3 s
        nb[:, 5] = np.arctan2(nb[:, 4], nb[:, 3])
        out.append((nb, float(rng.uniform(0.0, 12.0)), float(rng.choice([3.0, 5.0]))))
    return out


def curved_route():
    s = np.linspace(0.0, np.pi / 2, 50)
    return np.stack([30 * np.sin(s), 30 * (1 - np.cos(s)), s], axis=1)


@pytest.mark.parametrize("route", [straight_route(), curved_route()], ids=["straight", "curved"])
def test_compiled_kernel_matches_the_numpy_broadcast(route):
    rng = np.random.default_rng(11)
    cases = random_traffic(rng, route)
    n_close = n_conflict = 0
    for nb, v, h in cases:
        for kw in ({}, {"ego_accel": 4.0, "ego_cruise": 10.0}):
            got = predict_conflicts(route, v, nb, horizon=h, **kw)
            want = broadcast_oracle(route, v, nb, horizon=h, **kw)
            for field, value in want.items():
                np.testing.assert_array_equal(getattr(got, field), value, err_msg=field)
            n_close += int(got.has_crossing.sum())
            n_conflict += int(got.is_conflict.sum())
    assert n_close > 300 and n_conflict > 100  # the cases do cross, and do conflict


@pytest.mark.parametrize("v_now,s_cross", [(10.0, 30.0), (10.0, 18.0), (6.0, 12.0), (14.0, 60.0), (3.0, 8.0)])
def test_speed_ramp_is_monotone_and_stops_before_the_crossing(v_now, s_cross):
    ts, margin = 0.1, 5.0
    v = speed_ramp(v_now, s_cross, 200, ts, stop_margin=margin)  # long enough to see the stop
    assert v.shape == (200,)
    assert v[0] == pytest.approx(v_now)
    assert np.all(np.diff(v) <= 1e-12) and np.all(v >= 0)
    # the reference sampled at v * ts spacing never passes the stop point
    assert np.sum(v) * ts <= s_cross - margin + 1e-9
    assert v[-1] == 0.0
    k_stop = int(np.argmax(v == 0.0))
    assert k_stop == max(np.floor(2 * (s_cross - margin) / (v_now * ts) - 1), np.ceil(v_now / (5.0 * ts)))
    # the profile over an MPC horizon is the same ramp, cut
    assert np.allclose(speed_ramp(v_now, s_cross, 17, ts, stop_margin=margin), v[:17])
    # never steeper than the car can brake
    assert np.all(-np.diff(v) / ts <= 5.0 + 1e-9)


def test_speed_ramp_edge_cases():
    assert np.all(speed_ramp(8.0, np.inf, 17, 0.1) == 8.0)
    assert np.all(speed_ramp(0.0, 20.0, 17, 0.1) == 0.0)
    # crossing closer than the margin: full braking, feasible
    v = speed_ramp(10.0, 3.0, 25, 0.1)
    assert v[0] == 10.0 and v[20:].max() == 0.0
    assert np.allclose(-np.diff(v)[:10], 5.0 * 0.1, atol=1e-9)
    # without the cap: zeros (brake now)
    assert np.all(speed_ramp(10.0, 3.0, 17, 0.1, a_max=None) == 0.0)


def test_dropping_far_neighbours_changes_nothing(monkeypatch):
    # predict_conflicts drops neighbours whose swept segment never comes within d_min of the
    # path; on random traffic around a curved route the result must equal the unpruned one.
    import mabench.conflicts as conflicts

    route = curved_route()
    cases = random_traffic(np.random.default_rng(3), route)
    pruned = [predict_conflicts(route, v, nb, horizon=h) for nb, v, h in cases]
    monkeypatch.setattr(conflicts, "_PREFILTER", False)
    full = [predict_conflicts(route, v, nb, horizon=h) for nb, v, h in cases]
    assert sum(int(c.has_crossing.sum()) for c in full) > 50  # the cases do cross
    for a, b in zip(pruned, full):
        for field in ("has_crossing", "s", "t_ego", "t_other", "is_conflict", "points", "on_path"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_kernels_compile_without_a_writable_cache(monkeypatch):
    # Where numba finds no writable cache directory it refuses cache=True at decoration time;
    # mabench's kernels then compile in each process instead of failing at import.
    import numba.core.caching

    from mabench._jit import njit

    monkeypatch.setattr(numba.core.caching.CacheImpl, "_locator_classes", [])
    with pytest.warns(RuntimeWarning, match="NUMBA_CACHE_DIR"):
        twice = njit(lambda x: 2.0 * x)
    assert twice(1.5) == 3.0
