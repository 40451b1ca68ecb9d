"""Scenario suite: PettingZoo contract, outcomes, geometry, observation, bad input."""

import numpy as np
import pytest
from highway_env.vehicle.objects import Obstacle

import mabench
from mabench import registry
from mabench.agents.baselines import Idle, LaneFollow
from mabench.errors import MabenchError, UnknownNameError
from mabench.scenarios import observation as O
from mabench.scenarios.route import Route
from mabench.testing import check_scenario, supported_agent_counts

IDS = list(registry.scenario_specs())


def test_builtin_scenarios_are_registered():
    for sid in [
        "intersection-easy",
        "intersection-moderate",
        "intersection-hard",
        "merge-easy",
        "merge-moderate",
        "merge-hard",
    ]:
        assert sid in mabench.list_scenarios()
        assert mabench.list_scenarios()[sid]


@pytest.mark.parametrize("sid, k", [(sid, k) for sid in IDS for k in supported_agent_counts(sid)])
def test_pettingzoo_conformance(sid, k):
    check_scenario(sid, controlled_vehicles=k, cycles=25)


def test_a_scenario_declares_how_many_agents_it_places():
    from mabench.scenarios.merge import MergeScenario

    class EgoOnly(MergeScenario):  # a third-party scenario whose _populate places the ego only
        max_controlled_vehicles = 1

        def _populate(self):
            return super()._populate()[:1]

    assert supported_agent_counts(EgoOnly) == [1]
    assert supported_agent_counts("merge-hard") == [1, 3]
    env = EgoOnly("easy")
    env.reset(seed=0)
    assert env.agents == ["ego"]
    with pytest.raises(MabenchError, match=r"in \[1, 1\]"):
        EgoOnly("easy", controlled_vehicles=2)
    for k in (8, 9):  # the scenario's own bound, also beyond the generic 1-8
        with pytest.raises(MabenchError, match=r"controlled_vehicles expects a value in \[1, 7\].*got " + str(k)):
            mabench.make("merge-hard", controlled_vehicles=k)


@pytest.mark.parametrize("sid", IDS)
def test_densities_and_timing(sid):
    env = mabench.make(sid)
    c = env.config
    assert (c.policy_frequency, c.simulation_frequency) == (10, 30)
    expected = {
        "intersection-easy": (130, 2, 0.1),
        "intersection-moderate": (130, 5, 0.3),
        "intersection-hard": (130, 10, 0.6),
        "intersection-extreme": (130, 15, 0.9),
        "merge-easy": (200, 1),
        "merge-moderate": (200, 2),
        "merge-hard": (200, 4),
        "merge-paper": (600, 6),
    }[sid]
    if sid.startswith("intersection"):
        assert (c.episode_steps, c.initial_vehicle_count, c.spawn_probability) == expected
    else:
        assert (c.episode_steps, c.highway_vehicles) == expected
        env.reset(seed=3)
        assert len(env.world.road.vehicles) == 1 + c.highway_vehicles


def clear_traffic(env):
    ego = env.vehicles["ego"]
    env.world.road.vehicles = [v for v in env.world.road.vehicles if v in env.vehicles.values()]
    env.config = (
        type(env.config)(**{**env.config.__dict__, "spawn_probability": 0.0})
        if hasattr(env.config, "spawn_probability")
        else env.config
    )
    return ego


def run(env, agent, obs):
    last = None
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: agent.act(obs[a]) for a in env.agents})
        last = (rewards, terms, truncs, infos)
    return last


@pytest.mark.parametrize("sid", ["intersection-easy", "merge-easy"])
def test_success_with_a_simple_controller(sid):
    env = mabench.make(sid)
    obs, _ = env.reset(seed=0)
    clear_traffic(env)
    rewards, terms, truncs, infos = run(env, LaneFollow(speed=14.0), obs)
    assert infos["ego"]["outcome"] == "success"
    assert terms["ego"] and not truncs["ego"]
    assert rewards["ego"] == 20.0


def test_forced_collision():
    env = mabench.make("intersection-easy")
    obs, _ = env.reset(seed=0)
    ego = clear_traffic(env)
    lane = ego.lane
    s = lane.local_coordinates(ego.position)[0] + 15.0
    env.world.road.objects.append(Obstacle(env.world.road, lane.position(s, 0), lane.heading_at(s)))
    rewards, terms, truncs, infos = run(env, LaneFollow(speed=10.0), obs)
    assert infos["ego"]["outcome"] == "collision" and terms["ego"]
    assert rewards["ego"] == -50.0


def test_forced_offroad():
    env = mabench.make("merge-easy")
    env.reset(seed=0)
    clear_traffic(env)
    infos = None
    while env.agents:
        _, rewards, terms, truncs, infos = env.step({"ego": np.array([0.0, -0.5])})  # hard left, off the ramp
    assert infos["ego"]["outcome"] == "offroad" and terms["ego"]
    assert rewards["ego"] == -10.0


def test_timeout():
    env = mabench.make("intersection-easy", episode_steps=20)
    obs, _ = env.reset(seed=0)
    clear_traffic(env)
    rewards, terms, truncs, infos = run(env, Idle(), obs)
    assert infos["ego"]["outcome"] == "timeout"
    assert truncs["ego"] and not terms["ego"] and infos["ego"]["step"] == 20
    assert -5 < rewards["ego"] < 5  # a timeout is not a terminal event: the step reward applies


def test_one_agents_crash_leaves_the_others_running():
    env = mabench.make("intersection-easy", controlled_vehicles=3)
    obs, _ = env.reset(seed=0)
    ego = clear_traffic(env)
    lane = ego.lane
    s = lane.local_coordinates(ego.position)[0] + 12.0
    env.world.road.objects.append(Obstacle(env.world.road, lane.position(s, 0), lane.heading_at(s)))
    driver, idle = LaneFollow(speed=10.0), Idle()
    while "ego" in env.agents:
        actions = {a: (driver if a == "ego" else idle).act(obs[a]) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
    assert infos["ego"]["outcome"] == "collision"
    assert env.agents == ["agent_1", "agent_2"]
    assert "ego" not in env.agents and env.vehicles["ego"] in env.world.road.vehicles  # the wreck stays
    obs, rewards, terms, truncs, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert set(obs) == {"agent_1", "agent_2"}


def test_merge_ego_starts_on_the_ramp():
    env = mabench.make("merge-hard")
    obs, _ = env.reset(seed=0)
    ego = env.vehicles["ego"]
    assert ego.lane_index == ("j", "k", 0)
    x, y, heading, speed = obs["ego"]["state"]
    assert (x, y, speed) == pytest.approx((110.0, 14.5, 20.0))


def test_intersection_route_turns_left_to_exit_o1():
    env = mabench.make("intersection-hard")
    env.reset(seed=0)
    route = env.routes["ego"]
    network = env.world.road.network
    exit_lane = network.get_lane(("il1", "o1", 0))
    goal = route.xy[np.searchsorted(route.s, route.goal_s)]
    s, lat = exit_lane.local_coordinates(goal)
    assert abs(lat) < 1e-6 and s == pytest.approx(25.0, abs=0.3)
    end = exit_lane.position(exit_lane.length, 0)
    assert np.min(np.linalg.norm(route.xy - end, axis=1)) < 0.3  # the route reaches the exit's end
    assert np.linalg.norm(route.xy[0] - network.get_lane(("o0", "ir0", 0)).position(0, 0)) < 1e-6


@pytest.mark.parametrize("sid", ["intersection-hard", "merge-hard"])
def test_route_waypoints_on_centrelines_and_evenly_spaced(sid):
    env = mabench.make(sid)
    obs, _ = env.reset(seed=0)
    network = env.world.road.network
    for _ in range(30):
        route = obs["ego"]["route"]
        spacing = np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1)
        assert np.allclose(spacing, 1.0, atol=0.01)
        for x, y, _h, limit in route:
            lanes = [ln for ln in network.lanes_list() if ln.on_lane(np.array([x, y]), margin=0.5)]
            # the waypoint's speed limit is the one its lane declares (10 m/s / 20 m/s on the two roads)
            assert limit in {ln.speed_limit for ln in lanes} and limit == (
                10.0 if sid.startswith("intersection") else 20.0
            )
            if sid.startswith("merge") and 230 <= x <= 310:
                continue  # the documented ramp-to-lane blend along b->c
            lat = min(abs(ln.local_coordinates(np.array([x, y]))[1]) for ln in lanes)
            assert lat < 0.02
        obs, *_ = env.step({"ego": LaneFollow(10).act(obs["ego"])})
        if not env.agents:
            break


def test_observation_fields_and_ranges():
    env = mabench.make("intersection-hard", controlled_vehicles=2)
    obs, _ = env.reset(seed=4)
    for _ in range(40):
        for agent, o in obs.items():
            assert o["features"].shape == (86,) and o["features"].dtype == np.float32
            assert o["state"].shape == (4,) and o["neighbours"].shape == (9, 6) and o["route"].shape == (50, 4)
            assert o["navigation"].shape == (10,) and o["navigation"].dtype == np.float32
            assert o["navigation"][9] == pytest.approx(o["state"][3] / 40.0, abs=1e-6)  # own speed / 40 m/s
            assert o["navigation"][8] == pytest.approx(10.0 / 30.0)  # the intersection's limit 20 m ahead
            assert env.observation_space(agent).contains(o)
            assert -np.pi <= o["state"][2] <= np.pi
            assert set(np.unique(o["neighbours"][:, 0])) <= {0.0, 1.0}
            present = o["neighbours"][:, 0] == 1
            d = np.hypot(*(o["neighbours"][present, 1:3] - o["state"][:2]).T)
            assert np.all(np.diff(d) >= 0) and np.all(d < 100)
        obs, *_ = env.step({a: np.zeros(2) for a in env.agents})
        if not env.agents:
            break
    assert env.observation_space("ego") is env.observation_space("ego")


def test_navigation_layout_on_a_hand_built_state():
    """Facing +y at (10, 5), 1 m left of a route heading 0.1 rad to the right of the car."""
    ahead = np.array([[10.0, 10.0], [10.0, 15.0], [12.0, 25.0]])  # 5, 10, 20 m ahead (global)
    nav = O.navigation(np.array([10.0, 5.0]), np.pi / 2, 1.0, np.pi / 2 - 0.1, ahead, limit_ahead=20.0, speed=12.0)
    assert O.NAVIGATION_NAMES[-1] == "speed" and nav.shape == (O.NAVIGATION_DIM,) == (10,)
    # lateral / 4 m, heading error / pi, points in the own frame (x forward, y left) / distance, limit / 30, speed / 40
    expected = [0.25, 0.1 / np.pi, 1.0, 0.0, 1.0, 0.0, 1.0, -0.1, 20 / 30, 0.3]
    assert nav == pytest.approx(expected, abs=1e-6)
    far = O.navigation(np.zeros(2), 0.0, -9.0, 0.0, np.zeros((3, 2)), limit_ahead=45.0, speed=50.0)
    assert far[0] == -1.0 and far[8] == 1.0 and far[9] == 1.0  # each value clipped to [-1, 1]


def test_features_layout_on_a_hand_built_state():
    own = np.array([50.0, -20.0, 3.0, -4.0, np.pi / 2])
    nb = np.zeros((9, 6))
    nb[0] = [1, 10.0, 200.0, -20.0, 40.0, -np.pi / 4]
    nb[1] = [1, -30.0, 5.0, 0.0, 2.0, 3 * np.pi]  # heading wraps to pi
    f = O.features(own, nb, speed=5.0, progress=0.25, nearest=12.0, conflict=np.inf, time_remaining=0.5, v_max=15.0)
    assert f.shape == (86,)
    rows = f[:80].reshape(10, 8)
    assert rows[0] == pytest.approx([1, 0.5, -0.2, 0.15, -0.2, 0.5, 1.0, 0.0], abs=1e-6)
    assert rows[1] == pytest.approx([1, 0.1, 1.0, -1.0, 1.0, -0.25, -np.sqrt(0.5), np.sqrt(0.5)], abs=1e-6)
    assert rows[2][[0, 1, 2, 3, 4]] == pytest.approx([1, -0.3, 0.05, 0.0, 0.1])
    assert abs(rows[2][5]) == pytest.approx(1.0) and rows[2][7] == pytest.approx(-1.0, abs=1e-6)
    assert np.all(rows[3:] == 0)
    assert f[80:] == pytest.approx([5 / 15, 0.25, 12 / 30, 1.0, 2 / 9, 0.5])


# --- bad input -----------------------------------------------------------------------------------
def test_unknown_scenario_suggests_close_matches():
    with pytest.raises(UnknownNameError, match="intersection-hard"):
        mabench.make("intersection-hrad")


@pytest.mark.parametrize(
    "options, match",
    [
        ({"controled_vehicles": 2}, "controlled_vehicles"),
        ({"controlled_vehicles": -1}, r"in \[1, 8\], got -1"),
        ({"controlled_vehicles": 2.5}, "expects an integer"),
        ({"spawn_probability": 1.5}, r"in \[0.0, 1.0\], got 1.5"),
        ({"initial_vehicle_count": -3}, "got -3"),
        ({"simulation_frequency": 25}, "multiple of policy_frequency"),
        ({"render_mode": "window"}, "render_mode"),
    ],
)
def test_bad_options(options, match):
    with pytest.raises(MabenchError, match=match):
        mabench.make("intersection-easy", **options)


@pytest.mark.parametrize(
    "action, match",
    [
        (np.zeros(3), r"expected shape \(2,\).*got shape \(3,\)"),
        (np.array([np.nan, 0.0]), "finite"),
        (np.array([np.inf, 0.0]), "finite"),
        ("fast", "expected 2 numbers"),
    ],
)
def test_bad_actions(action, match):
    env = mabench.make("merge-easy")
    env.reset(seed=0)
    with pytest.raises(MabenchError, match=match):
        env.step({"ego": action})
    with pytest.raises(UnknownNameError, match="ego"):
        env.step({"eg0": np.zeros(2)})


def test_out_of_bound_actions_are_clipped():
    a, b = mabench.make("merge-easy"), mabench.make("merge-easy")
    a.reset(seed=0), b.reset(seed=0)
    oa, *_ = a.step({"ego": np.array([50.0, -9.0])})
    ob, *_ = b.step({"ego": np.array([5.0, -np.pi / 3])})
    assert np.array_equal(oa["ego"]["state"], ob["ego"]["state"])


def test_render_rgb_array():
    env = mabench.make("intersection-hard", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    # the ego (red) and its route (gold) are drawn
    red = (frame[..., 0] > 200) & (frame[..., 1] < 60) & (frame[..., 2] < 60)
    gold = (frame[..., 0] > 240) & (frame[..., 1] > 200) & (frame[..., 2] < 30)
    assert red.sum() > 20 and gold.sum() > 50
    assert mabench.make("merge-easy").render() is None
    # the label box (white, top-left) is drawn only with labels
    from mabench.scenarios.render import render_frame

    white = lambda f: (f[:40, :200] > 245).all(axis=-1).sum()  # noqa: E731
    assert white(frame) > 500 and white(render_frame(env, labels=False)) < 50


@pytest.mark.parametrize("sid", ["intersection-hard", "merge-hard"])
def test_reset_cache_restores_the_same_episode_to_the_bit(sid):
    """With the leaderboard's reset cache on, a second reset with the same seed (here in
    another env instance, as for the next agent of a paired episode) is a restore; the episode
    must be the one a plain reset gives, step for step, and share nothing with the first."""
    from mabench.scenarios import base

    def rollout(env, seed, steps=40):
        obs, _ = env.reset(seed=seed)
        agent = LaneFollow(speed=12.0)
        agent.reset("ego", seed)
        trace = [obs["ego"]]
        for _ in range(steps):
            if not env.agents:
                break
            obs, rewards, terms, truncs, infos = env.step({"ego": agent.act(obs["ego"])})
            trace.append(
                (
                    obs.get("ego"),
                    rewards.get("ego"),
                    infos["ego"].get("outcome"),
                    [(tuple(v.position), v.heading, v.speed) for v in env.world.road.vehicles],
                )
            )
        return trace

    def same(a, b):
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, (tuple, list)):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        if isinstance(a, np.ndarray):
            return np.array_equal(a, b)
        return a == b

    try:
        base.set_reset_cache(4)
        first, second = mabench.make(sid), mabench.make(sid)
        trace_first = rollout(first, 5)  # computes and caches the reset
        assert len(base._RESET_CACHE) == 1
        trace_second = rollout(second, 5)  # restores it
        assert second.world is not first.world and second.observation_space("ego") is not None
        trace_again = rollout(first, 5)  # restores into the instance that made it
    finally:
        base.set_reset_cache(0)
    trace_plain = rollout(mabench.make(sid), 5)
    assert same(trace_plain, trace_first) and same(trace_plain, trace_second) and same(trace_plain, trace_again)
    assert len(trace_plain) > 10


# --- merge-paper: the published code's merge (SPEC section 2, version 2) ----------------------------
def highway_cars(env):
    return [v for v in env.world.road.vehicles if v is not env.vehicles["ego"]]


def test_merge_paper_places_the_published_six_cars():
    from mabench.scenarios.merge import PUBLISHED_TRAFFIC

    env = mabench.make("merge-paper")
    assert (env.config.traffic, env.config.success_lane_check, env.config.episode_steps) == ("published", False, 600)
    lanes_seen = set()
    for seed in range(8):
        env.reset(seed=seed)
        ego = env.vehicles["ego"]
        assert ego.lane_index == ("j", "k", 0) and ego.position[0] == pytest.approx(110.0) and ego.speed == 20.0
        cars = highway_cars(env)
        assert len(cars) == 6
        for car, (x, lane_id, speed) in zip(cars, PUBLISHED_TRAFFIC):
            assert abs(car.position[0] - x) <= 5.0 and abs(car.speed - speed) <= 1.0
            assert car.lane_index[:2] == (("a", "b") if car.position[0] <= 230.0 else ("b", "c"))
            assert car.lane_index[2] in (0, 1) and (lane_id is None or car.lane_index[2] == lane_id)
            assert car.position[1] == pytest.approx(4.0 * car.lane_index[2])  # on the lane's centreline
            if lane_id is None:
                lanes_seen.add(car.lane_index[2])
    assert lanes_seen == {0, 1}  # the first four are on a random highway lane


def test_merge_paper_is_seeded():
    def layout(seed):
        env = mabench.make("merge-paper")
        env.reset(seed=seed)
        return [(v.lane_index, *v.position, v.speed) for v in env.world.road.vehicles]

    assert layout(4) == layout(4)
    assert layout(4) != layout(5)


def test_merge_paper_success_has_no_lane_check():
    """x > 370 m is success on merge-paper wherever the car is; mabench's merges also need lane c->d."""
    for sid, expected in (("merge-paper", True), ("merge-easy", False)):
        env = mabench.make(sid)
        env.reset(seed=0)
        ego = env.vehicles["ego"]
        ego.position = np.array([380.0, 20.0])  # past the end, on no highway lane
        assert env._has_succeeded("ego", ego) is expected
        ego.position = np.array([360.0, 4.0])
        assert not env._has_succeeded("ego", ego)


def test_merge_traffic_option_is_checked():
    with pytest.raises(UnknownNameError, match="published"):
        mabench.make("merge-easy", traffic="publshed")
    with pytest.raises(MabenchError, match="expects a string"):
        mabench.make("merge-easy", traffic=1)
    with pytest.raises(MabenchError, match="6 highway vehicles"):
        mabench.make("merge-paper", highway_vehicles=7)
    env = mabench.make("merge-paper", highway_vehicles=2)
    env.reset(seed=0)
    assert len(highway_cars(env)) == 2


def test_human_render_mode_shows_a_window_and_returns_none():
    env = mabench.make("merge-easy", render_mode="human")  # SDL's dummy driver on a headless machine
    env.reset(seed=0)
    assert env.render() is None
    env.step({"ego": np.zeros(2)})
    assert env.render() is None and env._window is not None
    env.close()
    assert env._window is None


def test_reset_cache_keeps_two_configs_of_one_scenario_apart():
    """The sweep and robustness boards run one scenario id with other options at the same seeds:
    a cached reset of one configuration must never be restored for the other."""
    from mabench.scenarios import base

    def traffic(env, seed):
        env.reset(seed=seed)
        return [(tuple(v.position), v.speed) for v in env.world.road.vehicles]

    sparse = {"initial_vehicle_count": 2, "spawn_probability": 0.1}
    previous = base.set_reset_cache(0)
    try:
        plain = traffic(mabench.make("intersection-hard", **sparse), 5)
        base.set_reset_cache(4)
        traffic(mabench.make("intersection-hard"), 5)  # cached first, at the same seed
        cached = traffic(mabench.make("intersection-hard", **sparse), 5)
    finally:
        base.set_reset_cache(previous)
    assert cached == plain and len(plain) < len(traffic(mabench.make("intersection-hard"), 5))


def test_merge_traffic_reaches_the_merge_area_5_to_15_s_into_the_episode():
    """docs/reference.md: each highway car is placed so that it reaches x = 250 m 5-15 s in, so that
    it meets the ego (highway-env's own placement has it gone before the ego arrives)."""
    from mabench.scenarios.merge import ARRIVAL_WINDOW, MERGE_AREA_X

    assert ARRIVAL_WINDOW == (5.0, 15.0)
    env = mabench.make("merge-hard")
    arrivals = []
    for seed in range(5):
        env.reset(seed=seed)
        own = {id(v) for v in env.vehicles.values()}
        traffic = [v for v in env.world.road.vehicles if id(v) not in own]
        assert len(traffic) == 4
        arrivals += [(MERGE_AREA_X - v.position[0]) / v.speed for v in traffic]
    assert all(5.0 - 1e-9 <= t <= 15.0 + 1e-9 for t in arrivals), arrivals
    assert max(arrivals) - min(arrivals) > 3.0  # drawn across the window, not at one time


def test_route_speed_limits_change_where_the_next_piece_begins():
    first = np.stack([np.arange(11.0), np.zeros(11)], axis=1)  # x = 0 .. 10 m at 10 m/s
    second = np.stack([np.arange(11.0, 31.0), np.zeros(20)], axis=1)  # x = 11 .. 30 m at 20 m/s
    route = Route.from_pieces([first, second], speed_limits=[10.0, 20.0])
    assert list(route.limit_at(np.array([0.0, 10.0, 10.5, 10.75, 11.0, 11.25, 29.0]))) == [10, 10, 10, 10, 20, 20, 20]
    assert list(route.waypoints(9.0, count=4)[:, 3]) == [10.0, 10.0, 20.0, 20.0]  # at 9, 10, 11, 12 m


def test_navigation_of_a_car_beside_a_route_whose_limit_rises_ahead():
    """A hand-made route 1 m to the right of the ego, its limit 10 m/s for 12 m, then 30 m/s:
    the lateral offset is +1 m (left > 0) and the limit 20 m ahead is the 30 m/s."""
    env = mabench.make("intersection-easy", initial_vehicle_count=0, spawn_probability=0.0)
    env.reset(seed=0)
    ego = env.vehicles["ego"]
    ego.speed = 0.0
    h = ego.heading
    forward, left = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
    start = ego.position - 1.0 * left
    points = start + np.arange(80.0)[:, None] * forward
    env.routes["ego"] = Route(points, speed_limits=np.where(np.arange(80) < 12, 10.0, 30.0))
    obs, *_ = env.step({"ego": np.zeros(2)})
    nav = obs["ego"]["navigation"]
    assert nav[0] == pytest.approx(1.0 / 4.0, abs=1e-3) and nav[8] == pytest.approx(1.0)
    assert list(obs["ego"]["route"][[0, 11, 12, 40], 3]) == [10.0, 10.0, 30.0, 30.0]


def test_reward_terms_on_hand_set_states():
    """Each shaping term against SPEC's formula, with its numbers written out: 0.2 + 1.5 min(v /
    15, 1.5) - 2 (1 - 2 d)^2 [d < 0.5] - 0.3 |delta a| / 5 + 0.3 max(1 - |lateral| / 2, -1)."""
    env = mabench.make("intersection-easy", initial_vehicle_count=0, spawn_probability=0.0)
    env.reset(seed=0)
    cases = [  # speed [m/s], nearest [m], lateral [m], a, previous a
        (30.0, 100.0, 0.0, 0.0, 0.0),  # speed term capped at 1.5 x v_max / v_max
        (15.0, 6.0, 1.0, 2.0, -1.0),  # proximity at d = 0.2, smoothness |3| / 5, centring 0.5
        (7.5, 20.0, 7.0, 1.0, 1.0),  # d >= 0.5: no proximity; centring floored at -1
    ]
    for v, nearest, lateral, a, prev in cases:
        env.vehicles["ego"].speed = v
        env._progress["ego"] = (0.5, lateral, nearest)
        env._prev_acc["ego"] = prev
        d = nearest / 30.0
        expected = (
            0.2
            + 1.5 * min(v / 15.0, 1.5)
            + (-2.0 * (1.0 - 2.0 * d) ** 2 if d < 0.5 else 0.0)
            - 0.3 * abs(a - prev) / 5.0
            + 0.3 * max(1.0 - abs(lateral) / 2.0, -1.0)
        )
        assert env._reward("ego", None, a) == pytest.approx(expected, abs=1e-12), (v, nearest, lateral)


def test_conflict_distance_feature_is_over_45_m():
    f = O.features(np.zeros(5), np.zeros((9, 6)), 0.0, 0.0, np.inf, conflict=30.0, time_remaining=1.0, v_max=15.0)
    assert f[83] == pytest.approx(30.0 / 45.0)


def test_perception_noise_per_field_scale_seed_and_absent_rows():
    """sigma in normalised units: state x, y x 100 m, heading x pi, speed x 20 m/s; seeded by the
    episode; absent neighbour rows stay zero."""
    env = mabench.make("intersection-easy")
    clean, _ = env.reset(seed=4)
    space = env.observation_space("ego")
    rng = np.random.default_rng(0)
    d = np.array([O.add_noise(clean["ego"], 0.05, rng, space)["state"] - clean["ego"]["state"] for _ in range(2000)])
    assert np.std(d[:, :3], axis=0) == pytest.approx([5.0, 5.0, 0.05 * np.pi], rel=0.1)
    noisy = O.add_noise(clean["ego"], 0.05, rng, space)
    absent = clean["ego"]["neighbours"][:, 0] == 0
    assert absent.any() and np.all(noisy["neighbours"][absent] == 0.0)
    with_speed = dict(clean["ego"], state=clean["ego"]["state"] + [0, 0, 0, 30.0])  # away from the 0 floor
    dv = [O.add_noise(with_speed, 0.05, rng, space)["state"][3] - with_speed["state"][3] for _ in range(2000)]
    assert np.std(dv) == pytest.approx(1.0, rel=0.1)
    noisy_env = mabench.make("intersection-easy", observation_noise=0.05)
    offsets = []
    for seed in (4, 5, 4):
        obs, _ = noisy_env.reset(seed=seed)
        clean, _ = env.reset(seed=seed)
        offsets.append(obs["ego"]["state"] - clean["ego"]["state"])
    assert not np.allclose(offsets[0], offsets[1]) and np.array_equal(offsets[0], offsets[2])


def test_extra_controlled_cars_start_on_their_own_approaches_clear_of_traffic_with_their_own_exits():
    env = mabench.make("intersection-hard", controlled_vehicles=4)
    for seed in range(5):
        env.reset(seed=seed)
        cars = {a: env.vehicles[a] for a in env.agents}
        for i in range(1, 4):
            car = cars[f"agent_{i}"]
            assert car.lane_index[:2] == (f"o{i}", f"ir{i}")  # one car per approach
            d = env._destinations[f"agent_{i}"]
            assert d != i
            exit_lane = env.world.road.network.get_lane((f"il{d}", f"o{d}", 0))
            end = env.routes[f"agent_{i}"].xy[-1]
            assert abs(exit_lane.local_coordinates(end)[1]) < 0.1  # its route ends on its own exit lane
            for v in env.world.road.vehicles:
                if v not in cars.values():
                    assert np.linalg.norm(v.position - car.position) >= 15.0


def test_api_mistakes_say_what_to_do():
    env = mabench.make("merge-easy", controlled_vehicles=2)
    with pytest.raises(MabenchError, match=r"step\(\) called before reset\(\)"):
        env.step({"ego": [0.0, 0.0], "agent_1": [0.0, 0.0]})
    with pytest.warns(UserWarning, match=r"is ignored: .*fixed when it is made.*make\('merge-easy', episode_steps=5\)"):
        env.reset(seed=0, options={"episode_steps": 5})
    assert env.config.episode_steps != 5
    env.reset(seed=0)
    env.vehicles["agent_1"].position = np.array([0.0, -60.0])  # on no lane: off-road
    obs, rewards, terms, truncs, infos = env.step({"ego": [0.0, 0.0], "agent_1": [0.0, 0.0]})
    assert infos["agent_1"]["outcome"] == "offroad" and env.agents == ["ego"]
    with pytest.raises(MabenchError, match=r"actions for 'agent_1', which has finished \(offroad\).*\['ego'\]"):
        env.step({"ego": [0.0, 0.0], "agent_1": [0.0, 0.0]})
    env.close()  # in mid-episode
    with pytest.raises(MabenchError, match=r"after close\(\): call reset"):
        env.step({"ego": [0.0, 0.0]})
    env.reset(seed=0)  # a closed environment can be reset and used again
    env.step({"ego": [0.0, 0.0], "agent_1": [0.0, 0.0]})


def test_the_last_infos_give_the_return_by_term():
    from mabench.scenarios.base import REWARD_TERMS

    env = mabench.make("merge-easy", episode_steps=30)
    env.reset(seed=3)
    infos = {}
    while env.agents:
        assert "reward_terms" not in infos.get("ego", {})  # only on the last step
        obs, rewards, terms, truncs, infos = env.step({"ego": [1.0, 0.0]})
    by_term = infos["ego"]["reward_terms"]
    assert list(by_term) == list(REWARD_TERMS) and sum(by_term.values()) == pytest.approx(infos["ego"]["return"])
