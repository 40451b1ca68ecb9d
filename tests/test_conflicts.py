"""Exact unit tests of mabench.conflicts (predicted crossings and the stopping ramp)."""
import time

import numpy as np
import pytest

from mabench.conflicts import Conflicts, predict_conflicts, speed_ramp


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
    # Ego at 10 m/s reaches x = 20 at t = 2 s; the other car, from y = -20 at 10 m/s, too.
    c = predict_conflicts(straight_route(), 10.0, neighbours((20.0, -20.0, 0.0, 10.0)))
    assert isinstance(c, Conflicts)
    assert c.has_crossing[0] and c.is_conflict[0]
    assert c.s[0] == pytest.approx(20.0, abs=1.0)
    assert c.t_ego[0] == pytest.approx(2.0, abs=0.1)
    # first sample within d_min = 2.5 m of the route: 0.25 s early at 10 m/s
    assert c.t_other[0] == pytest.approx(1.8, abs=0.11)
    assert c.nearest_distance == pytest.approx(20.0, abs=1.0)
    assert c.min_ttc == pytest.approx(2.0, abs=0.1)
    assert c.any and c.nearest_index == 0
    assert not c.is_conflict[1:].any() and np.isinf(c.s[1:]).all()


def test_crossing_with_different_arrival_times_is_not_a_conflict():
    # Other car reaches the crossing ~1.5 s before the ego: a crossing, not a conflict.
    c = predict_conflicts(straight_route(), 10.0, neighbours((20.0, -5.0, 0.0, 10.0)))
    assert c.has_crossing[0]
    assert not c.is_conflict[0]
    assert c.nearest_distance == np.inf and c.min_ttc == np.inf


def test_parallel_and_diverging_paths_do_not_cross():
    nb = neighbours(
        (5.0, 3.5, 10.0, 0.0),  # adjacent lane, same direction
        (40.0, -3.5, -10.0, 0.0),  # adjacent lane, oncoming
        (10.0, 4.0, 0.0, 8.0),  # moving away from the route
        (30.0, -6.0, 3.0, -8.0),  # diverging
    )
    c = predict_conflicts(straight_route(), 10.0, nb)
    assert not c.has_crossing.any()
    assert not c.is_conflict.any()
    assert c.nearest_distance == np.inf and c.min_ttc == np.inf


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
    assert c.is_conflict[0] and c.s[0] == pytest.approx(6.0, abs=1.0)


def test_stopped_ego_still_sees_a_crossing_ahead():
    # A car about to pass 2 m ahead of a stopped ego: t_ego uses the 1 m/s creep speed.
    c = predict_conflicts(straight_route(), 0.0, neighbours((2.0, -12.0, 0.0, 6.0)))
    assert c.has_crossing[0] and np.isfinite(c.t_ego[0])
    assert c.is_conflict[0]


def test_speed_is_vectorised_and_fast():
    rng = np.random.default_rng(0)
    nb = np.zeros((9, 6))
    nb[:, 0] = 1
    nb[:, 1:3] = rng.uniform(-40, 40, (9, 2))
    nb[:, 3:5] = rng.uniform(-10, 10, (9, 2))
    route = straight_route()
    predict_conflicts(route, 10.0, nb)
    n = 300
    t0 = time.perf_counter()
    for _ in range(n):
        predict_conflicts(route, 10.0, nb)
    assert (time.perf_counter() - t0) / n < 2e-3  # ~0.1 ms on the reference machine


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
