"""Fast simulation (``fast=True``) gives the same traffic as the reference mode (``fast=False``).

For every registered scenario id and seed, the reference run drives every agent with the
``LaneFollow`` baseline; the fast run replays the very same actions. At every step both have
the same vehicles (count, order, kind, lane), positions, headings and speeds within 1e-9,
the same crashes, rewards, terminations and outcomes, and the same observations.

Every seed compares at least ``MIN_STEPS`` control steps: an intersection episode ends after
43-88 steps (the ego arrives or crashes), so after the episode the traffic keeps running
(the physics frames and spawning of ``Scenario.step``, without agents) up to ``MIN_STEPS``.

CI runs 3 seeds per id; the 20-seed check of issue 4 is marked ``slow`` and runs with
``pytest -m slow tests/test_fast_equivalence.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from highway_env.road.lane import CircularLane, StraightLane
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

import mabench
from mabench.agents.baselines import LaneFollow
from mabench.scenarios import fast

SCENARIOS = list(mabench.list_scenarios())
TOL = 1e-9
#: control steps compared per seed at least. Episodes can end much earlier (the intersection's
#: LaneFollow ego arrives or crashes within 43-88 steps), which would leave most of the traffic
#: dynamics (spawned vehicles, yielding, queues, longer IDM runs) unchecked; success and
#: collision end an episode whatever ``episode_steps`` says, so the traffic is stepped on.
MIN_STEPS = 100


def _kind(vehicle) -> str:
    """Class name, with the fast subclasses mapped to the class they stand in for."""
    name = type(vehicle).__name__
    return name[4:] if name.startswith("Fast") else name


def _snapshot(env) -> dict:
    vehicles = env.world.road.vehicles
    return {
        "kinds": [_kind(v) for v in vehicles],
        "lanes": [v.lane_index for v in vehicles],
        "crashed": [bool(v.crashed) for v in vehicles],
        "state": np.array([[v.position[0], v.position[1], v.heading, v.speed] for v in vehicles]).reshape(-1, 4),
    }


def _step_traffic(env) -> None:
    """One control step of a finished episode: ``Scenario.step``'s physics frames and
    ``_after_step`` (the intersection's clean-up and spawning), with no agent left."""
    frames = env.config.simulation_frequency // env.config.policy_frequency
    dt = 1.0 / env.config.simulation_frequency
    for _ in range(frames):
        env.world.road.act()
        env.world.road.step(dt)
    env._after_step()


def _run(scenario_id: str, seed: int, fast_mode: bool, actions: list | None = None, **options):
    """One episode, then traffic alone up to ``MIN_STEPS`` control steps; records LaneFollow's
    actions when ``actions`` is None, else replays them. Returns the actions, the per-step
    records, the outcomes and the step at which the episode ended (None: not ended)."""
    env = mabench.make(scenario_id, fast=fast_mode, **options)
    observations, _ = env.reset(seed=seed)
    agent = LaneFollow()
    record = actions is None
    actions = [] if record else actions
    steps = [(_snapshot(env), observations, None)]
    t = 0
    while env.agents and (record or t < len(actions)):
        if record:
            actions.append({a: agent.act(observations[a]) for a in env.agents})
        observations, rewards, terminations, truncations, infos = env.step(actions[t])
        t += 1
        steps.append((_snapshot(env), observations, (rewards, terminations, truncations, infos)))
    ended = None if env.agents else t
    while ended is not None and t < MIN_STEPS:
        _step_traffic(env)
        t += 1
        steps.append((_snapshot(env), {}, None))
    return actions, steps, dict(env.outcomes), ended


def _assert_same(reference, candidate, where: str) -> None:
    assert len(reference) == len(candidate), f"{where}: {len(reference)} vs {len(candidate)} steps"
    for t, ((snap_r, obs_r, out_r), (snap_f, obs_f, out_f)) in enumerate(zip(reference, candidate)):
        at = f"{where}, step {t}"
        assert snap_r["kinds"] == snap_f["kinds"], f"{at}: vehicles differ"
        assert snap_r["lanes"] == snap_f["lanes"], f"{at}: lanes differ"
        assert snap_r["crashed"] == snap_f["crashed"], f"{at}: crashes differ"
        err = np.max(np.abs(snap_r["state"] - snap_f["state"]), initial=0.0)
        assert err <= TOL, f"{at}: states differ by {err}"
        assert obs_r.keys() == obs_f.keys(), at
        for agent in obs_r:
            for key in obs_r[agent]:
                np.testing.assert_allclose(
                    obs_f[agent][key], obs_r[agent][key], rtol=0, atol=1e-6, err_msg=f"{at} {agent} {key}"
                )
        if out_r is not None:
            rewards_r, term_r, trunc_r, infos_r = out_r
            rewards_f, term_f, trunc_f, infos_f = out_f
            assert term_r == term_f and trunc_r == trunc_f, at
            assert rewards_r.keys() == rewards_f.keys(), at
            for agent in rewards_r:
                assert abs(rewards_r[agent] - rewards_f[agent]) <= 1e-6, f"{at}: reward of {agent}"
                assert infos_r[agent].get("outcome") == infos_f[agent].get("outcome"), at


def _check(scenario_id: str, seed: int, **options) -> None:
    actions, reference, outcomes_r, ended_r = _run(scenario_id, seed, False, **options)
    _, candidate, outcomes_f, ended_f = _run(scenario_id, seed, True, actions, **options)
    where = f"{scenario_id} seed {seed}"
    assert ended_r is not None and len(reference) > MIN_STEPS, f"{where}: {len(reference) - 1} steps compared"
    assert ended_f == ended_r, f"{where}: the episode ended at step {ended_f}, in the reference mode at {ended_r}"
    _assert_same(reference, candidate, where)
    assert outcomes_r == outcomes_f


@pytest.mark.parametrize("scenario_id", SCENARIOS)
@pytest.mark.parametrize("seed", range(3))
def test_same_traffic(scenario_id, seed):
    _check(scenario_id, seed)


@pytest.mark.parametrize("scenario_id", ["intersection-hard", "merge-hard"])
def test_same_traffic_several_agents(scenario_id):
    _check(scenario_id, 0, controlled_vehicles=3)


@pytest.mark.slow
@pytest.mark.parametrize("scenario_id", SCENARIOS)
def test_same_traffic_20_seeds(scenario_id):  # deselected by the default "-m 'not slow'"
    for seed in range(20):
        _check(scenario_id, seed)


def test_reference_mode_uses_highway_env_classes():
    from highway_env.road.regulation import RegulatedRoad
    from highway_env.vehicle.behavior import IDMVehicle

    env = mabench.make("intersection-hard", fast=False)
    env.reset(seed=0)
    road = env.world.road
    assert type(road) is RegulatedRoad and type(road.network) is RoadNetwork
    assert not any(type(v).__module__.startswith("mabench.scenarios.fast") for v in road.vehicles)
    env = mabench.make("merge-hard", fast=False)
    env.reset(seed=0)
    assert not any(isinstance(v, fast.FastIDMMixin) for v in env.world.road.vehicles)
    assert any(type(v) is IDMVehicle for v in env.world.road.vehicles)
    env = mabench.make("intersection-hard")
    env.reset(seed=0)
    assert isinstance(env.world.road, fast.FastRegulatedRoad)
    assert isinstance(env.world.road.network, fast.FastRoadNetwork)


# --- exact unit checks of the replaced methods -----------------------------------------------------
@pytest.mark.parametrize("scenario_id", ["intersection-hard", "merge-hard"])
def test_closest_lane_matches_full_scan(scenario_id):
    env = mabench.make(scenario_id)
    env.reset(seed=0)
    network = env.world.road.network
    assert isinstance(network, fast.FastRoadNetwork)
    rng = np.random.default_rng(0)
    lanes = network.lanes_list()
    xy = np.array([lane.position(s, 0.0) for lane in lanes for s in np.linspace(-10, lane.length + 10, 25)])
    lo, hi = xy.min(axis=0) - 30, xy.max(axis=0) + 30
    points = np.concatenate([xy + rng.normal(0, 3, xy.shape), rng.uniform(lo, hi, (2000, 2))])
    for p in points:
        for heading in (None, float(rng.uniform(-4, 4))):
            assert network.get_closest_lane_index(p, heading) == RoadNetwork.get_closest_lane_index(network, p, heading)


@pytest.mark.parametrize("scenario_id", ["intersection-hard", "merge-hard"])
def test_on_lane_filter_never_drops_a_vehicle_on_the_lane(scenario_id):
    """``maybe_on_lanes`` may only say False where ``lane.on_lane(.., margin=1)`` fails, also
    just inside the lane's edges and ends; and it is a real filter (most pairs are False)."""
    env = mabench.make(scenario_id)
    env.reset(seed=0)
    network = env.world.road.network
    lanes = network.lanes_list()
    rng = np.random.default_rng(2)
    # points on, near and just inside the lateral and longitudinal limits of every lane
    pts = []
    for lane in lanes:
        for s in np.linspace(-lane.VEHICLE_LENGTH, lane.length + lane.VEHICLE_LENGTH - 1e-9, 15):
            for r in (0.0, lane.width / 2 + 1.0 - 1e-9, -(lane.width / 2 + 1.0 - 1e-9), lane.width / 2 + 1.5):
                pts.append(lane.position(s, r))
    pts = np.concatenate([np.array(pts), rng.uniform(-150, 500, (500, 2))])
    rows, ok = network.maybe_on_lanes(pts, margin=1.0)
    on = np.array([[lane.on_lane(p, margin=1) for p in pts] for lane in lanes])
    order = [rows[id(lane)] for lane in lanes]
    assert np.all(ok[order] | ~on), "the filter dropped a point that is on the lane"
    assert on.any() and (~ok).mean() > 0.5


def test_closest_lane_ties_pick_first_lane():
    network = fast.FastRoadNetwork()
    network.add_lane("a", "b", StraightLane([0, 0], [100, 0]))
    network.add_lane("c", "d", StraightLane([0, 0], [100, 0]))  # same geometry
    network.add_lane("e", "f", CircularLane([50, 20], 20, -np.pi / 2, 0.0))
    for p in ([10.0, 1.0], [50.0, 0.0], [60.0, 2.0], [300.0, -40.0]):
        p = np.array(p)
        assert network.get_closest_lane_index(p, 0.0) == RoadNetwork.get_closest_lane_index(network, p, 0.0)


def test_known_coordinates_are_the_lane_coordinates_and_go_stale_when_the_position_moves():
    env = mabench.make("intersection-hard")
    env.reset(seed=1)
    network = env.world.road.network
    rng = np.random.default_rng(1)
    hits = 0
    for vehicle in env.world.road.vehicles:
        position = vehicle.position
        index = network.get_closest_lane_index(position, vehicle.heading)
        lane = network.get_lane(index)
        known = network.known_coordinates(lane, position)
        assert known is not None and known == lane.local_coordinates(position)  # the very numbers
        hits += 1
        far_lane = (
            network.get_lane(("o2", "ir2", 0)) if index[:2] != ("o2", "ir2") else network.get_lane(("o0", "ir0", 0))
        )
        known_far = network.known_coordinates(far_lane, position)
        assert known_far is None or known_far == far_lane.local_coordinates(position)
        saved = position.copy()
        position[0] += float(rng.uniform(0.01, 1.0))  # moved in place: the memo must not answer
        assert network.known_coordinates(lane, position) is None
        position[:] = saved
        assert network.known_coordinates(lane, position.copy()) is None  # another array
    assert hits > 0


@pytest.mark.parametrize("crashed", [False, True])
def test_kinematic_prediction_matches_deepcopy(crashed):
    env = mabench.make("intersection-hard")
    env.reset(seed=1)
    ego = env.vehicles["ego"]
    ego.act({"acceleration": 1.0, "steering": 0.3})
    ego.speed = 9.3
    if crashed:
        ego.impact = np.array([0.2, -0.1])
    times = np.arange(0.25, 3, 0.25)
    positions, headings = Vehicle.predict_trajectory_constant_speed(ego, times)
    fast_positions, fast_headings = fast.predict_constant_speed(ego, times)
    np.testing.assert_array_equal(np.array(fast_positions), np.array(positions))
    np.testing.assert_array_equal(np.array(fast_headings), np.array(headings))


def test_math_cos_sin_equal_numpy_on_this_platform():
    # FastIDMMixin.step uses math.cos / math.sin where highway-env uses np.cos / np.sin on one
    # float; that is bit-identical only if both give the same values (they do on glibc x86-64).
    x = np.random.default_rng(0).uniform(-20.0, 20.0, 20_000)
    assert all(math.cos(v) == np.cos(v) and math.sin(v) == np.sin(v) for v in x.tolist())
