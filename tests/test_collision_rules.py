"""The two collision rules behind one option: the published rule (facts of the authors' code),
mabench's own (``plus``), route speed limits as the MPC's nominal speed, and the option errors."""

import re

import numpy as np
import pytest

import mabench
from mabench.agents.mpc import MPCAgent, make_mpc, make_mpc_plus
from mabench.agents.mpc import published as P
from mabench.agents.mpc.agent import route_speed_limits
from mabench.agents.mpc.model import A_MAX, N
from mabench.agents.mpc.plus import (
    PlusAvoidance,
    _match_motion,
    _predict_yaw_accel,
    deferred_stop_times,
    profile_times,
    stop_times,
)

#: the plus rule without its impatience, deferring and turn-rate change (each tested on its own)
BASIC = {"patience": 0.0, "defer_decel": 0.0, "yaw_accel_max": 0.0}


def straight_route(v_limit=10.0, k=50, x0=0.0):
    s = np.arange(k, dtype=float)
    return np.stack([x0 + s, np.zeros(k), np.zeros(k), np.full(k, v_limit)], axis=1)


def crossing_car(x_cross, t_arrive, speed=10.0):
    """A neighbour row driving up the line x = x_cross, reaching y = 0 after t_arrive seconds."""
    nb = np.zeros((9, 6))
    nb[0] = [1.0, x_cross, -speed * t_arrive, 0.0, speed, np.pi / 2]
    return nb


# --- the published rule against its facts ----------------------------------------------------------
def test_ego_prediction_accelerates_at_3_5_up_to_max_v_10():
    route = straight_route()
    path = P.ego_prediction(route, 4.0)
    assert path.shape == (P.EGO_STEPS + 1, 2)
    t = P.DT * np.arange(P.EGO_STEPS + 1)
    t_acc = (10.0 - 4.0) / 3.5
    s = np.where(t < t_acc, 4.0 * t + 1.75 * t**2, 4.0 * t_acc + 1.75 * t_acc**2 + 10.0 * (t - t_acc))
    assert np.allclose(path[:, 0], s, atol=1e-9)
    fast = P.ego_prediction(route, 14.0)  # above 10 m/s: constant speed
    assert np.allclose(np.diff(fast[:, 0]), 1.4)
    # past the route's end the path goes straight on
    assert np.allclose(P.ego_prediction(straight_route(k=5), 10.0)[-1], [30.0, 0.0])


@pytest.mark.parametrize("index_gap, expected", [(7, True), (8, False)])
def test_conflict_when_nearest_indices_differ_by_fewer_than_8(index_gap, expected):
    # The ego at 10 m/s reaches x = 15 m at index 15; the other reaches the crossing at 15 + gap.
    nb = crossing_car(15.0, (15 + index_gap) * 0.1)
    conflict, point, ie, io = P.published_conflicts(straight_route(), 10.0, nb)
    assert conflict[0] == expected
    if expected:
        assert np.allclose(point[0], [15.0, 0.0]) and (ie[0], io[0]) == (15, 22)


def test_standing_car_never_conflicts_and_ttc_is_unused():
    nb = np.zeros((9, 6))
    nb[0] = [1.0, 10.0, 0.0, 0.0, 0.0, 0.0]  # standing on the route, 10 m ahead
    assert not P.published_conflicts(straight_route(), 10.0, nb)[0].any()
    # a crossing 2.9 s ahead conflicts (no TTC threshold), one beyond the 3 s prediction does not
    assert P.published_conflicts(straight_route(), 10.0, crossing_car(29.0, 2.9))[0][0]
    assert not P.published_conflicts(straight_route(), 10.0, crossing_car(35.0, 3.5))[0][0]


def test_hold_ten_steps_without_recheck_and_ramp_to_zero_five_metres_before():
    rule = P.PublishedAvoidance()
    state = np.array([0.0, 0.0, 0.0, 10.0])
    assert rule.update(state, straight_route(), crossing_car(20.0, 2.0))
    assert np.allclose(rule.crossing, [20.0, 0.0]) and rule.s_cross == pytest.approx(20.0)
    v, w_v = rule.reference_speed(10.0, 10.0, N + 1, 0.1)
    assert w_v == P.W_V_ACTIVE and v[0] == 10.0 and v[-1] < v[0]
    assert np.sum(v[:-1]) * 0.1 <= 20.0 - P.STOP_MARGIN + 1e-9  # never past 5 m before the crossing
    for _ in range(P.HOLD_STEPS - 1):  # held with no re-check, even with the road empty
        assert rule.update(state, straight_route(), np.zeros((9, 6)))
        assert rule.last_conflicts is None
    assert not rule.update(state, straight_route(), np.zeros((9, 6)))  # re-checked: clear
    rule.update(state, straight_route(), crossing_car(20.0, 2.0))
    rule.reset()
    assert not rule.active and rule.crossing is None


def recorded_traffic(episodes=3):
    """(route, speed, neighbours) of every step of a few Pure MPC episodes on intersection-hard
    and merge-hard."""
    records = []
    for sid in ("intersection-hard", "merge-hard"):
        env = mabench.make(sid)
        agent = make_mpc()
        for seed in range(episodes):
            obs, _ = env.reset(seed=seed)
            agent.reset("ego", seed)
            while env.agents:
                o = obs["ego"]
                records.append((o["route"].copy(), float(o["state"][3]), o["neighbours"].copy()))
                obs, *_ = env.step({"ego": agent.act(o)})
    return records


def test_compiled_published_rule_equals_the_numpy_formulation_on_recorded_traffic():
    records = recorded_traffic()
    conflicts = 0
    for route, speed, nb in records:
        for v in (speed, 0.0, 6.0, 15.0):  # the recorded speed, and others on the same traffic
            fast = P.published_conflicts(route, v, nb)
            slow = P.published_conflicts_numpy(route, v, nb)
            assert np.array_equal(fast[0], slow[0])
            assert np.array_equal(fast[2], slow[2]) and np.array_equal(fast[3], slow[3])
            assert np.allclose(fast[1], slow[1], equal_nan=True, atol=1e-9)
            conflicts += int(fast[0].sum())
    assert conflicts > 30  # the recorded traffic exercises the rule


# --- one option, two (four) rules -------------------------------------------------------------------
def test_avoidance_option_selects_the_rule_and_refuses_bad_names():
    assert isinstance(make_mpc().collision, P.PublishedAvoidance)
    assert isinstance(make_mpc_plus().collision, PlusAvoidance)
    assert make_mpc(avoidance="none").collision is None
    with pytest.raises(ValueError, match=r"avoidance must be one of .*'plus'.*got 'plsu' \(did you mean 'plus'\?\)"):
        make_mpc(avoidance="plsu")
    with pytest.raises(ValueError, match="not options of the collision rule avoidance='published'"):
        make_mpc(time_gap=0.5)
    with pytest.raises(TypeError, match="mpc_plus is the MPC with avoidance='plus'"):
        make_mpc_plus(avoidance="published")
    # an unknown name: which options the MPC takes, and which each rule adds
    with pytest.raises(
        TypeError, match=r"'patiense'\. For 'patiense', did you mean 'patience'\? The MPC takes v_ref, "
    ):
        make_mpc(patiense=1)
    with pytest.raises(TypeError, match=r"with avoidance='plus' \(the agent mpc_plus\) also levels, .*defer_decel"):
        make_mpc(foo=1)


def test_bad_avoidance_from_the_cli_is_a_clear_error(capsys):
    from mabench.cli import main

    code = main(
        [
            "run",
            "--agent",
            "mpc",
            "--scenario",
            "intersection-easy",
            "--episodes",
            "1",
            "--agent-option",
            "avoidance=publshed",
            "--no-progress",
            "--out",
            "/dev/null",
        ]
    )
    err = capsys.readouterr().err
    assert code != 0 and "published" in err and "Traceback" not in err


# --- nominal speed: the route's speed limit --------------------------------------------------------
def test_nominal_speed_follows_the_route_limit_per_reference_point():
    route = straight_route(10.0)
    route[10:, 3] = 20.0  # the limit rises 10 m ahead
    obs = {"state": np.array([0.0, 0.0, 0.0, 10.0]), "route": route, "neighbours": np.zeros((9, 6))}
    limits = route_speed_limits(obs)
    assert limits.shape == (N + 1,) and limits[0] == 10.0 and limits[-1] == 20.0
    assert np.all(limits[np.arange(N + 1) * 0.1 * 10.0 < 10.0] == 10.0)
    agent = MPCAgent(avoidance="none")
    agent.reset("ego")
    agent.act(obs)
    assert agent.last_v_ref[0] == 10.0 and agent.last_v_ref[-1] > 10.0
    fixed = MPCAgent(avoidance="none", v_ref=5.0)  # v_ref still overrides
    fixed.reset("ego")
    fixed.act(obs)
    assert fixed.last_v_ref[-1] == 5.0
    # a route without the column: the documented fallback
    assert np.all(route_speed_limits({"state": obs["state"], "route": route[:, :3]}) == 10.0)


# --- plus ------------------------------------------------------------------------------------------
def test_plus_slows_to_pass_behind_a_crossing_car_instead_of_stopping():
    rule = PlusAvoidance(**BASIC, prediction="cv", time_gap=0.3)
    state = np.array([0.0, 0.0, 0.0, 10.0])
    # a car crossing 20 m ahead, 0.8 s before the ego would be there at 10 m/s (a conflict at a 0.3 s gap)
    assert rule.update(state, straight_route(), crossing_car(20.0, 1.2), v_cruise=10.0)
    assert 0 < rule.level < len(rule.levels)  # a slower profile, not a stop
    # the full-speed profile's first conflict: the ego's front reaches the car's path at ~1.7 s
    first = rule.last_first
    assert first.shape == (len(rule.levels), 9) and 1.5 < first[0, 0] < 2.0
    assert np.isinf(first[rule.level, 0]) and np.isinf(first[:, 1:]).all()
    v, w_v = rule.reference_speed(10.0, 10.0, N + 1, 0.1)
    assert w_v == rule.w_v_active and v[-1] < 10.0 and v[-1] > 0.0
    # nothing around: nominal, not engaged
    rule.reset()
    assert not rule.update(state, straight_route(), np.zeros((9, 6)), v_cruise=10.0) and rule.level == 0


def test_plus_predicts_a_car_already_turning_along_its_arc():
    """The default prediction (constant turn rate): a car turning away from the route 9 m to the
    side is clear; along its tangent (constant velocity) it would cross the route in front of the ego."""
    assert PlusAvoidance().prediction == "ctrv"
    state = np.array([0.0, 0.0, 0.0, 10.0])

    def turning_car(heading, position, speed=6.0):
        nb = np.zeros((9, 6))
        nb[0] = [1.0, *position, speed * np.cos(heading), speed * np.sin(heading), heading]
        return nb

    now, before = np.pi / 2, np.pi / 2 - 0.1  # 1 rad/s, turning from heading up the y axis towards -x
    p_now = np.array([20.0, -9.0])
    p_before = p_now - 0.1 * 6.0 * np.array([np.cos(before), np.sin(before)])
    for prediction, conflicts in (("cv", True), ("ctrv", False)):
        rule = PlusAvoidance(prediction=prediction)
        rule.update(state, straight_route(), turning_car(before, p_before), v_cruise=10.0)  # the step before
        rule.update(state, straight_route(), turning_car(now, p_now), v_cruise=10.0)
        assert bool(rule.last_conflicts[0][0].any()) == conflicts, prediction


def test_plus_matches_neighbours_by_predicted_position_for_their_turn_rate_and_acceleration():
    """Rows are matched to the last step's car whose constant-velocity position is nearest (within
    1 m), whatever their order; a car that moved at both steps gets its turn rate."""
    prev = np.zeros((4, 6))
    prev[0] = [1.0, 50.0, 50.0, 0.0, 0.0, 0.0]  # standing
    prev[1] = [1.0, 0.0, 0.0, 10.0, 0.0, 0.0]  # 10 m/s along +x
    prev[2] = [1.0, 30.0, 0.0, 1.0, 0.0, 0.0]  # 1 m/s, about to stop
    now = np.zeros((5, 6))
    h = 0.1  # turned 0.1 rad in the 0.1 s step: 1 rad/s
    now[0] = [1.0, 1.0, 0.0, 10.5 * np.cos(h), 10.5 * np.sin(h), h]  # prev[1], 0.5 m/s faster
    now[1] = [1.0, 50.0, 50.0, 0.0, 0.0, 0.0]  # prev[0], still standing
    now[2] = [1.0, 30.1, 0.0, 0.0, 0.0, 0.0]  # prev[2], stopped
    now[3] = [1.0, 80.0, 0.0, 5.0, 0.0, 0.0]  # new: nothing within 1 m
    yaw, acc, turning = _match_motion(now, prev, 0.1)
    assert yaw == pytest.approx([1.0, 0.0, 0.0, 0.0, 0.0])
    assert acc == pytest.approx([5.0, 0.0, -10.0, 0.0, 0.0])
    assert list(turning) == [1, -1, -1, -1, -1]  # only the car moving at both steps has a turn rate
    assert not _match_motion(now, np.zeros((0, 6)), 0.1)[0].any()


def test_plus_turn_rate_change_tightens_a_turn_up_to_the_lateral_bound_and_straightens_a_leaving_one():
    nb = np.zeros((2, 6))
    nb[0] = [1.0, 0.0, 0.0, 10.0, 0.0, 0.0]
    nb[1] = [1.0, 0.0, 20.0, 10.0, 0.0, 0.0]
    m, dt = 31, 0.1
    traj = _predict_yaw_accel(nb, np.array([0.1, 0.4]), np.array([5.0, -5.0]), m, dt, 10.0, 5.0)
    rate = np.diff(traj[:, :, 2], axis=1) / dt
    # growing from 0.1 rad/s at 5 rad/s^2, held at 5 m/s^2 / 10 m/s = 0.5 rad/s
    assert rate[0, :2] == pytest.approx([0.1, 0.5]) and np.allclose(rate[0, 2:], 0.5)
    # shrinking from 0.4 rad/s: 0.4, then 0 (it does not turn the other way)
    assert rate[1, 0] == pytest.approx(0.4) and np.allclose(rate[1, 1:], 0.0)


def test_plus_matches_a_neighbour_only_within_1_m_of_its_predicted_position():
    prev = np.zeros((1, 6))
    prev[0] = [1.0, 0.0, 0.0, 10.0, 0.0, 0.0]  # predicted at x = 1 m after 0.1 s
    now = np.zeros((2, 6))
    now[0] = [1.0, 1.5, 0.0, 11.0, 0.0, 0.0]  # 0.5 m from it: the same car, 1 m/s faster
    now[1] = [1.0, 2.5, 0.0, 11.0, 0.0, 0.0]  # 1.5 m: another car
    assert _match_motion(now[:1], prev, 0.1)[1] == pytest.approx([10.0])
    assert _match_motion(now[1:], prev, 0.1)[1] == pytest.approx([0.0])


def test_plus_turn_rate_change_keeps_a_sharper_turn_grows_from_straight_and_turns_either_way():
    nb = np.zeros((3, 6))
    for i in range(3):
        nb[i] = [1.0, 0.0, 20.0 * i, 10.0, 0.0, 0.0]
    dt = 0.1
    traj = _predict_yaw_accel(nb, np.array([0.8, 0.0, -0.1]), np.array([5.0, 2.0, -5.0]), 31, dt, 10.0, 5.0)
    rate = np.diff(traj[:, :, 2], axis=1) / dt
    assert np.allclose(rate[0], 0.8)  # above the lateral bound (0.5 rad/s at 10 m/s) already: kept, not cut
    assert rate[1, :4] == pytest.approx([0.0, 0.2, 0.4, 0.5]) and np.allclose(rate[1, 3:], 0.5)  # from 0
    assert rate[2, :2] == pytest.approx([-0.1, -0.5]) and np.allclose(rate[2, 2:], -0.5)  # a right turn tightens


def test_plus_turn_rate_change_is_the_clipped_difference_of_each_matched_cars_turn_rate():
    """``yaw_accel_max``: a car's turn rate is differenced against its own (matched) row of the last
    step, whatever the rows' order, and clipped to +-``yaw_accel_max``."""

    def car(x, y, heading, speed=10.0):
        return [1.0, x, y, speed * np.cos(heading), speed * np.sin(heading), heading]

    standing = [1.0, 50.0, 50.0, 0.0, 0.0, 0.0]
    p1 = np.array([1.0, 0.0])  # where the constant-velocity prediction of the first step puts it
    p2 = p1 + 0.1 * 10.0 * np.array([np.cos(0.05), np.sin(0.05)])
    steps = (
        np.array([car(0.0, 0.0, 0.0), standing]),
        np.array([standing, car(*p1, 0.05)]),  # 0.5 rad/s, in the other row
        np.array([car(*p2, 0.17), standing]),  # 1.2 rad/s: 7 rad/s^2
    )
    for limit, expected in ((10.0, 7.0), (3.0, 3.0)):
        rule = PlusAvoidance(**{**BASIC, "yaw_accel_max": limit})
        for nb in steps:
            yaw, _ = rule._motion(nb)
        assert yaw == pytest.approx([1.2, 0.0])
        assert rule._yaw_acc == pytest.approx([expected, 0.0]), limit


def test_plus_turn_rate_change_is_off_by_default_bounded_and_for_ctrv_only(monkeypatch):
    from mabench.agents.mpc import plus

    assert PlusAvoidance().yaw_accel_max == 0.0
    for bad in (-1.0, 51.0, "abc"):
        with pytest.raises(ValueError, match="yaw_accel_max"):
            PlusAvoidance(yaw_accel_max=bad)
    calls = []

    def spy(*args):
        calls.append(args)
        return predict(*args)

    predict = plus._predict_yaw_accel
    monkeypatch.setattr(plus, "_predict_yaw_accel", spy)
    for prediction, used in (("ctrv", True), ("ctra", False), ("cv", False)):
        calls.clear()
        rule = PlusAvoidance(**{**BASIC, "yaw_accel_max": 5.0}, prediction=prediction)
        rule.update(np.array([0.0, 0.0, 0.0, 10.0]), straight_route(), crossing_car(20.0, 2.0), v_cruise=10.0)
        assert bool(calls) == used, prediction


def test_plus_stops_for_a_car_standing_on_the_route():
    rule = PlusAvoidance()
    nb = np.zeros((9, 6))
    nb[0] = [1.0, 20.0, 0.0, 0.0, 0.0, 0.0]  # every profile reaches it within the 3 s horizon
    assert rule.update(np.array([0.0, 0.0, 0.0, 10.0]), straight_route(), nb, v_cruise=10.0)
    assert rule.level == len(rule.levels) and rule.s_cross < 20.0
    v, _ = rule.reference_speed(10.0, 10.0, N + 1, 0.1)
    assert v[0] == 10.0 and np.all(np.diff(v) < 0)  # the ramp towards the stop point


def test_plus_impatience_accepts_a_closer_pass_after_waiting_patience_seconds():
    """A car standing 2.3 m beside the route: inside the default 0.5 m margin, outside the
    impatient 0.1 m. Off with ``patience=0``; with ``patience`` the rule waits that long, then passes."""
    nb = np.zeros((9, 6))
    nb[0] = [1.0, 20.0, 2.3, 0.0, 0.0, 0.0]
    state = np.array([0.0, 0.0, 0.0, 10.0])
    patient = PlusAvoidance(**BASIC)
    for _ in range(30):
        assert patient.update(state, straight_route(), nb, v_cruise=10.0) and patient.level == len(patient.levels)
    assert patient.waited == pytest.approx(3.0) and not patient.impatient_now
    rule = PlusAvoidance(**{**BASIC, "patience": 0.5})
    levels = [(rule.update(state, straight_route(), nb, v_cruise=10.0), rule.level) for _ in range(7)]
    assert levels[:5] == [(True, len(rule.levels))] * 5  # waiting 0.5 s
    assert levels[5:] == [(False, 0)] * 2 and rule.impatient_now
    rule.reset()
    assert rule.waited == 0.0 and not rule.impatient_now
    # a slow-enough limit: time spent faster than wait_speed does not count
    rolling = PlusAvoidance(**{**BASIC, "patience": 0.5}, wait_speed=1.0)
    for _ in range(10):
        rolling.update(state, straight_route(), nb, v_cruise=10.0)
    assert rolling.waited == 0.0 and rolling.level == len(rolling.levels)
    with pytest.raises(ValueError, match="wait_speed must be a speed >= 0 m/s"):
        PlusAvoidance(wait_speed="abc")


def test_plus_margin_growth_widens_the_margins_with_the_prediction_time_only():
    """A car standing 2.6 m beside the route (0.1 m outside the default across margin): clear with
    constant margins; with ``margin_growth=0.1`` a conflict 20 m ahead (the ego there after ~1.5 s)
    but not 3 m ahead (there within ~0.5 s, the margin grown by 0.05 m at most)."""
    state = np.array([0.0, 0.0, 0.0, 10.0])

    def conflicts(x: float, growth: float) -> bool:
        nb = np.zeros((9, 6))
        nb[0] = [1.0, x, 2.6, 0.0, 0.0, 0.0]
        rule = PlusAvoidance(**{**BASIC, "margin_growth": growth})
        rule.update(state, straight_route(), nb, v_cruise=10.0)
        return bool(rule.last_conflicts[0][0, 0])

    assert PlusAvoidance().margin_growth == 0.0
    assert not conflicts(20.0, 0.0) and conflicts(20.0, 0.1)
    assert not conflicts(3.0, 0.1)


def test_plus_defers_a_far_conflict_while_a_stop_before_it_stays_possible():
    """Off with ``defer_decel=0``; with ``defer_decel`` the fastest profile is kept while stopping 5 m short
    of the conflict needs no more than that rate, and not when the conflict is too near."""
    state = np.array([0.0, 0.0, 0.0, 10.0])
    default = PlusAvoidance(**BASIC)
    default.update(state, straight_route(), crossing_car(29.0, 2.9), v_cruise=10.0)
    assert default.last_conflicts[0][0, 0] and default.level > 0 and not default.deferred
    rule = PlusAvoidance(**{**BASIC, "defer_decel": 4.0})
    rule.update(state, straight_route(), crossing_car(29.0, 2.9), v_cruise=10.0)
    assert rule.last_conflicts[0][0, 0] and rule.level == 0 and rule.deferred and rule.active
    near = PlusAvoidance(**{**BASIC, "defer_decel": 4.0})
    near.update(state, straight_route(), crossing_car(12.0, 1.2), v_cruise=10.0)
    assert near.last_conflicts[0][0, 0] and near.level > 0 and not near.deferred
    for bad in (-1.0, 6.0, "abc"):
        with pytest.raises(ValueError, match=r"defer_decel must be a braking rate in \[0, 5\] m/s\^2"):
            PlusAvoidance(defer_decel=bad)


def test_plus_defer_turns_refuses_a_reserve_stop_that_a_turning_car_would_sweep():
    """With ``defer_turns`` the deferred plan's stop must also be clear of each mover's left and right
    turn at that lateral acceleration, from when the ego would stand there: here a car driving west
    on a parallel road 12 m away, clear as it drives, would cross the stop point (x = 8 m, reached
    after 2.4 s) 2-2.8 s from now if it turned left at 6 m/s^2; a wider turn (3 m/s^2) misses it."""
    state = np.array([0.0, 0.0, 0.0, 6.0])
    nb = crossing_car(16.0, 1.6)
    nb[1] = [1.0, 18.7, 12.0, -8.0, 0.0, np.pi]
    outcomes = {}
    for turns in (0.0, 6.0, 3.0):
        rule = PlusAvoidance(**{**BASIC, "defer_decel": 4.0, "defer_turns": turns})
        rule.update(state, straight_route(), nb, v_cruise=10.0)
        assert rule.last_conflicts[0][0, 0] and not rule.last_conflicts[0][:, 1].any()  # only the crossing car
        outcomes[turns] = (rule.level, rule.deferred)
    assert outcomes == {0.0: (0, True), 6.0: (2, False), 3.0: (0, True)}
    assert PlusAvoidance().defer_turns == 0.0


def test_deferred_stop_times_drive_one_step_then_brake_uniformly():
    s = np.arange(30.0)
    t_in, t_out = deferred_stop_times(s, 10.0, 10.0, 21.0, 5.0, 3.0, 4.0)
    # 1 m in the first 0.1 s, then 20 m braking uniformly from 10 m/s (2.5 m/s^2, 4 s)
    assert t_in[1] == pytest.approx(0.1) and t_in[21] == pytest.approx(4.1)
    assert np.isinf(t_out[21]) and np.isinf(t_in[22:]).all() and np.allclose(t_out[:21], t_in[:21])
    assert np.all(np.diff(t_in[:22]) > 0)
    assert deferred_stop_times(s, 10.0, 10.0, 11.0, 5.0, 3.0, 4.0) is None  # 10 m of braking: 5 m/s^2 > 4


def test_stop_times_stand_at_the_stop_point():
    s = np.arange(50.0)
    t_in, t_out = stop_times(s, 10.0, 20.0, 5.0)
    assert np.isfinite(t_in[:21]).all() and np.isinf(t_in[21:]).all()
    assert np.isinf(t_out[20]) and np.allclose(t_out[:20], t_in[:20])
    assert t_in[20] == pytest.approx(4.0)  # 20 m at a uniform 2.5 m/s^2 from 10 m/s
    t_in, t_out = stop_times(s, 0.0, 10.0, 5.0)  # standing: where it is
    assert t_in[0] == 0.0 and np.isinf(t_out[0]) and np.isinf(t_in[1:]).all()


def test_plus_rule_caps_the_reference_at_the_speed_it_can_stop_from_within_the_route():
    """Sight speed: sqrt(2 A_MAX (L - stop_margin)) for a route of arc length L (21 m/s for the
    observation's 49 m); no cap for a route clamped at its end; references below it untouched."""
    from mabench.agents.mpc.model import A_MAX

    rule = PlusAvoidance()
    assert rule.sight_speed(straight_route(k=50)) == pytest.approx(np.sqrt(2 * A_MAX * (49.0 - 5.0)))
    assert rule.sight_speed(straight_route(k=20)) == pytest.approx(np.sqrt(2 * A_MAX * 14.0))
    clamped = straight_route(k=50)
    clamped[40:, 0] = clamped[40, 0]  # the route ends 40 m ahead: its last points repeat
    assert rule.sight_speed(clamped) == np.inf
    obs = {"state": np.array([0.0, 0.0, 0.0, 20.0]), "route": straight_route(20.0), "neighbours": np.zeros((9, 6))}
    for v_ref, expected in ((30.0, np.sqrt(2 * A_MAX * 44.0)), (20.0, 20.0)):
        plus = make_mpc_plus()
        plus.reset("ego")
        plus.act_with_speed(obs, v_ref)
        assert np.max(plus.last_v_ref) == pytest.approx(expected), v_ref  # reached: 21 - 20 < one step's reach
    # the other rules read the whole reference: the published rule's MPC asks 30 m/s
    pub = make_mpc()
    pub.reset("ego")
    pub.act_with_speed(obs, 30.0)
    assert np.max(pub.last_v_ref) > np.sqrt(2 * A_MAX * 44.0)


@pytest.mark.parametrize(
    "options, name",
    [
        ({"dt": 0}, "'dt'"),
        ({"dt": 1e-7}, "'dt'"),
        ({"horizon": -1}, "'horizon'"),
        ({"horizon": float("nan")}, "'horizon'"),
        ({"horizon": "3"}, "'horizon'"),
        ({"dt": 0.5, "horizon": 0.3}, "must not exceed 'horizon'"),
        ({"time_gap": -1}, "'time_gap'"),
        ({"radius": 0}, "'radius'"),
        ({"d_across": -1}, "'d_across'"),
        ({"stop_margin": -5}, "'stop_margin'"),
        ({"start_speed": -1}, "'start_speed'"),
        ({"accel": 50}, "'accel'"),
        ({"decel": 0}, "'decel'"),
        ({"release_steps": 1.7}, "'release_steps'"),
        ({"w_v_active": -100}, "'w_v_active'"),
        ({"patience": -1}, "'patience'"),
        ({"margin_growth": -0.1}, "'margin_growth'"),
        ({"defer_turns": -1.0}, "'defer_turns'"),
        ({"levels": (1.0, 2.0)}, "fastest first"),
        ({"levels": (1.0, 1.0)}, "fastest first"),
        ({"levels": (1.0, float("inf"))}, "fastest first"),
    ],
)
def test_plus_refuses_options_outside_their_range(options, name):
    with pytest.raises(ValueError, match=re.escape(name)):
        PlusAvoidance(**options)


def test_plus_accepts_the_edges_of_its_ranges():
    rule = PlusAvoidance(time_gap=0, start_speed=0, stop_margin=0, release_steps=0, accel=A_MAX, levels=(1.5, 1.0))
    assert rule.time_gap == 0.0 and isinstance(rule.time_gap, float) and rule.release_steps == 0


# --- facts that a planted bug once got past (a hand-made mutation audit) ----------------------------
def test_published_rule_holds_the_nearest_conflict_along_the_ego_path():
    # two conflicting cars; the nearer crossing along the ego path is reached later by its car
    nb = crossing_car(10.0, 1.6)  # ego index 10, the car's 16
    nb[1] = crossing_car(20.0, 1.4)[0]  # ego index 20, the car's 14
    rule = P.PublishedAvoidance()
    assert rule.update(np.array([0.0, 0.0, 0.0, 10.0]), straight_route(), nb)
    assert np.allclose(rule.crossing, [10.0, 0.0]) and rule.s_cross == pytest.approx(10.0)


def test_published_ramp_stands_still_five_metres_before_the_crossing():
    rule = P.PublishedAvoidance()
    assert rule.update(np.array([0.0, 0.0, 0.0, 10.0]), straight_route(), crossing_car(20.0, 2.0))
    v, w_v = rule.reference_speed(10.0, 10.0, 100, 0.1)  # long enough to come to rest
    assert w_v == 100.0  # the published code's speed weight while a conflict is held
    travelled = np.sum(v[:-1]) * 0.1
    assert 20.0 - 5.0 - 1.0 < travelled <= 20.0 - 5.0 + 1e-9 and np.all(v[-50:] == 0.0)


def test_published_crossing_beyond_the_route_end_counts_the_distance_past_it():
    # a 4 m route; the ego prediction goes straight on past its end and meets a car at x = 15 m
    rule = P.PublishedAvoidance()
    assert rule.update(np.array([0.0, 0.0, 0.0, 10.0]), straight_route(k=5), crossing_car(15.0, 1.5))
    assert np.allclose(rule.crossing, [15.0, 0.0]) and rule.s_cross == pytest.approx(15.0)


def test_published_rule_keeps_the_first_of_two_crossings_with_one_car():
    # a weaving route crosses the straight path of a car driving alongside it twice, both in time
    x = np.arange(60.0)
    y = 2.0 * np.sin(2.0 * np.pi * x / 20.0)
    route = np.stack([x, y, np.arctan2(np.gradient(y), 1.0), np.full(60, 10.0)], axis=1)
    nb = np.zeros((9, 6))
    nb[0] = [1.0, 0.0, 0.5, 10.0, 0.0, 0.0]
    for conflict, point, ie, _ in (
        P.published_conflicts(route, 10.0, nb),
        P.published_conflicts_numpy(route, 10.0, nb),
    ):
        assert conflict[0] and point[0][0] < 2.0 and ie[0] <= 2  # the first crossing, ~0.8 m ahead


def test_nominal_speed_of_a_standing_car_follows_the_limit_ahead():
    route = straight_route(10.0)
    route[10:, 3] = 20.0
    obs = {"state": np.array([0.0, 0.0, 0.0, 0.0]), "route": route}
    limits = route_speed_limits(obs)  # indexed at max(v, limit here) = 10 m/s, not at the standstill
    assert limits[9] == 10.0 and limits[11] == 20.0


def test_plus_keeps_the_profile_it_chose_while_it_stays_clear():
    rule = PlusAvoidance(**BASIC, prediction="cv", time_gap=0.3, release_steps=3)
    state = np.array([0.0, 0.0, 0.0, 10.0])
    levels = []
    for _ in range(4):
        rule.update(state, straight_route(), crossing_car(20.0, 1.2), v_cruise=10.0)
        levels.append(rule.level)
    assert levels == [1] * 4


def test_plus_reference_ramps_at_the_profile_rates():
    rule = PlusAvoidance(**BASIC, prediction="cv", time_gap=0.3)  # accel 5, decel 3 m/s^2
    state = np.array([0.0, 0.0, 0.0, 10.0])
    rule.update(state, straight_route(), crossing_car(20.0, 1.2), v_cruise=10.0)
    assert rule.level == 1  # 70 % of 10 m/s
    down, _ = rule.reference_speed(10.0, 10.0, N + 1, 0.1)
    assert np.allclose(down[:5], 10.0 - 0.3 * np.arange(5)) and down[-1] == pytest.approx(7.0)
    up, _ = rule.reference_speed(10.0, 2.0, N + 1, 0.1)
    assert np.allclose(up[:5], 2.0 + 0.5 * np.arange(5)) and up[-1] == pytest.approx(7.0)


@pytest.mark.parametrize("x, conflicts", [(4.0, True), (8.0, True), (-8.0, False)])
def test_plus_ignores_only_followers_behind_the_ego(x, conflicts):
    nb = np.zeros((9, 6))
    nb[0] = [1.0, x, 0.0, 2.0, 0.0, 0.0]  # in the ego's lane, its way, at 2 m/s
    rule = PlusAvoidance()
    rule.update(np.array([0.0, 0.0, 0.0, 10.0]), straight_route(), nb, v_cruise=10.0)
    assert bool(rule.last_conflicts[0][0, 0]) == conflicts


def test_plus_takes_the_profile_whose_first_conflict_comes_latest_when_nothing_is_clear():
    nb = crossing_car(9.0, 1.8)  # passes 9 m ahead just after the full-speed ego
    nb[1] = [1.0, 60.0, 0.0, -15.0, 0.0, np.pi]  # oncoming on the ego's lane
    rule = PlusAvoidance()
    rule.update(np.array([0.0, 0.0, 0.0, 10.0]), straight_route(), nb, v_cruise=10.0)
    first = rule.last_first.min(axis=1)
    assert np.all(np.isfinite(first)) and rule.last_conflicts[3] is False  # no profile and no stop is clear
    assert rule.level == int(np.argmax(first)) == 0 and first[0] > first[1:].max()


def test_plus_profile_times_are_the_closed_form_accelerate_or_brake_then_hold():
    s = np.linspace(0.0, 40.0, 81)
    up = profile_times(s, 4.0, np.array([10.0]), 5.0, 3.0)[0]  # 4 -> 10 m/s at 5 m/s^2 over 8.4 m
    expected = np.where(s <= 8.4, (-4.0 + np.sqrt(16.0 + 10.0 * s)) / 5.0, 1.2 + (s - 8.4) / 10.0)
    assert np.allclose(up, expected)
    down = profile_times(s, 10.0, np.array([4.0]), 5.0, 3.0)[0]  # 10 -> 4 m/s at 3 m/s^2 over 14 m
    expected = np.where(s <= 14.0, (10.0 - np.sqrt(np.maximum(100.0 - 6.0 * s, 0.0))) / 3.0, 2.0 + (s - 14.0) / 4.0)
    assert np.allclose(down, expected)


def test_plus_turn_rate_change_of_a_car_in_a_steady_turn_is_zero_from_its_first_measured_rate():
    """A car first seen in a steady 1 rad/s turn: its first measured rate is not a change from 0
    (no rate was measured the step before), so it is not predicted to tighten the turn."""
    rule = PlusAvoidance(yaw_accel_max=5.0)
    state, route = np.array([0.0, 0.0, 0.0, 10.0]), straight_route()
    heading, position, changes = 0.0, np.array([30.0, 20.0]), []
    for _ in range(4):
        nb = np.zeros((9, 6))
        nb[0] = [1.0, *position, 6.0 * np.cos(heading), 6.0 * np.sin(heading), heading]
        rule.update(state, route, nb, v_cruise=10.0)
        changes.append(float(rule._yaw_acc[0]))
        position = position + 0.6 * np.array([np.cos(heading + 0.05), np.sin(heading + 0.05)])
        heading += 0.1
    assert changes == pytest.approx([0.0, 0.0, 0.0, 0.0], abs=1e-6)
