"""Driving-quality metrics and reward terms in episode records (evaluation tracks)."""

import itertools

import numpy as np
import pytest

import mabench
from mabench.agents.baselines import LaneFollow
from mabench.evaluation.episode import EpisodeRunner, RunSpec, driving_quality
from mabench.scenarios.base import REWARD_TERMS


def test_driving_quality_on_a_hand_made_track():
    dt = 0.1
    # constant jerk 10 m/s^3: v = 5 t^2 at 0, 0.1, 0.2, 0.3, 0.4 s; heading turning 0.2 rad per step
    t = np.arange(5) * dt
    v = 5 * t**2 + 1.0
    h = 0.2 * np.arange(5)
    near = np.array([np.inf, 30.0, 12.0, 8.0, np.inf])
    q = driving_quality(np.stack([v, h, near], axis=1), dt, success_steps=4)
    assert q["mean_abs_jerk"] == pytest.approx(10.0) and q["max_abs_jerk"] == pytest.approx(10.0)
    assert q["max_abs_lat_acc"] == pytest.approx(v[-1] * 2.0)  # speed x yaw rate (0.2 rad / 0.1 s)
    assert q["min_distance"] == 8.0 and q["time_to_success_s"] == pytest.approx(0.4)
    assert q["mean_speed"] == pytest.approx(v[1:].mean())
    alone = driving_quality(np.array([[5.0, 0.0, np.inf], [5.0, 0.0, np.inf]]), dt, None)
    assert alone["min_distance"] is None and alone["time_to_success_s"] is None and alone["mean_abs_jerk"] is None


def test_reward_terms_sum_to_the_return():
    env = mabench.make("intersection-hard")
    obs, _ = env.reset(seed=3)
    agent, total = LaneFollow(), 0.0
    while env.agents:
        obs, rewards, *_ = env.step({"ego": agent.act(obs["ego"])})
        total += rewards["ego"]
    assert env.reward_sums["ego"].sum() == pytest.approx(total) and len(REWARD_TERMS) == 6


def test_every_record_carries_quality_and_reward_terms():
    record = EpisodeRunner(RunSpec("lane_follow", "merge-easy", 1)).episode(0)
    assert set(record["reward_terms"]) == set(REWARD_TERMS)
    assert sum(record["reward_terms"].values()) == pytest.approx(record["return"])
    assert record["quality"]["mean_speed"] > 0
    assert (record["quality"]["time_to_success_s"] is None) == (record["outcome"] != "success")


def test_observation_noise_is_seeded_leaves_traffic_and_route_alone():
    clean, noisy = mabench.make("intersection-hard"), mabench.make("intersection-hard", observation_noise=0.05)
    a, _ = clean.reset(seed=4)
    b, _ = noisy.reset(seed=4)
    again, _ = mabench.make("intersection-hard", observation_noise=0.05).reset(seed=4)
    assert np.array_equal(b["ego"]["state"], again["ego"]["state"])  # seeded
    assert not np.allclose(a["ego"]["state"], b["ego"]["state"])
    assert np.array_equal(a["ego"]["route"], b["ego"]["route"])  # map knowledge stays exact
    presence = np.arange(10) * 8
    assert np.array_equal(a["ego"]["features"][presence], b["ego"]["features"][presence])
    from mabench.testing import check_observation

    check_observation(noisy, "ego", b["ego"])
    assert b["ego"]["navigation"][9] == pytest.approx(b["ego"]["state"][3] / 40.0)  # one noisy speed
    for _ in range(15):
        clean.step({"ego": np.zeros(2)})
        noisy.step({"ego": np.zeros(2)})
    assert [tuple(v.position) for v in clean.world.road.vehicles] == [
        tuple(v.position) for v in noisy.world.road.vehicles
    ]


def test_sweep_and_robustness_suites():
    from mabench.evaluation.leaderboard import sweep_axis
    from mabench.evaluation.suites import SUITES, parse_cell, sweep_initial_vehicles

    assert [sweep_initial_vehicles(p) for p in (0.1, 0.3, 0.6, 0.9)] == [2, 5, 10, 15]
    sweep, robust = SUITES["sweep"], SUITES["robustness"]
    assert sweep.episodes == robust.episodes == 300
    assert sweep_axis(list(sweep.cells)) == ("spawn_probability", [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9])
    assert sweep_axis(list(robust.cells))[1] == [0.0, 0.02, 0.05, 0.10, 0.20]
    assert sweep_axis(["intersection-hard", "merge-hard"]) is None
    from mabench.evaluation.leaderboard import _tick_labels

    assert _tick_labels(list(robust.cells))[2] == "observation_noise=0.05"
    assert _tick_labels(["intersection-hard", "merge-hard"]) == ["intersection-hard", "merge-hard"]
    for cell in sweep.cells + robust.cells:  # every cell makes a valid scenario
        scenario, k, options = parse_cell(cell)
        mabench.make(scenario, controlled_vehicles=k, **options)


def test_mpc_rl_ablations_constant_and_random_reference_speeds():
    env = mabench.make("intersection-easy")
    space, act = env.observation_space("ego"), env.action_space("ego")
    obs, _ = env.reset(seed=2)
    const = mabench.make_agent("mpc_rl", space, act, v_ref_policy="constant")
    const.reset("ego", 2)
    assert const.v_ref(obs["ego"]) == 7.5
    rand = [mabench.make_agent("mpc_rl", space, act, v_ref_policy="random") for _ in range(2)]
    draws = []
    for agent in rand:
        agent.reset("ego", 2)
        draws.append([agent.v_ref(obs["ego"]) for _ in range(5)])
    assert draws[0] == draws[1] and len(set(draws[0])) == 5  # seeded, and a new draw every step
    from mabench.errors import MabenchError

    with pytest.raises(MabenchError, match="random"):
        mabench.make_agent("mpc_rl", space, act, v_ref_policy="rand")


def test_mpc_horizon_is_an_option_and_the_default_is_the_papers():
    from mabench.agents.mpc.model import N

    default, short = mabench.make_agent("mpc", None, None), mabench.make_agent("mpc", None, None, mpc_horizon=4)
    assert default.horizon == N == 16 and short.controller.problem.horizon == 4
    env = mabench.make("intersection-easy")
    obs, _ = env.reset(seed=0)
    short.reset("ego", 0)
    action = short.act(obs["ego"])
    assert action.shape == (2,) and short.last_plan.shape == (5, 4)


def test_observation_noise_continues_on_unseeded_resets():
    envs = [mabench.make("merge-easy", observation_noise=0.1) for _ in range(2)]
    clean = mabench.make("merge-easy")
    states, first = [], []
    for env in envs:
        obs, _ = env.reset(seed=1)
        first.append(obs["ego"]["state"])
        obs, _ = env.reset()
        states.append(obs["ego"]["state"])
    assert np.array_equal(states[0], states[1])  # reproducible from the last seed
    clean_first = clean.reset(seed=1)[0]["ego"]["state"]
    clean_next = clean.reset()[0]["ego"]["state"]
    # ... and continued, not restarted: the second episode's noise is not the first one's again
    assert not np.allclose(states[0] - clean_next, first[0] - clean_first)


def test_random_reference_differs_between_cars():
    env = mabench.make("intersection-easy", controlled_vehicles=2)
    obs, _ = env.reset(seed=2)
    space, act = env.observation_space("ego"), env.action_space("ego")
    cars = {a: mabench.make_agent("mpc_rl", space, act, v_ref_policy="random") for a in ("ego", "agent_1")}
    for a, agent in cars.items():
        agent.reset(a, 2)
    assert cars["ego"].v_ref(obs["ego"]) != cars["agent_1"].v_ref(obs["agent_1"])


def test_zero_observation_noise_leaves_observations_bit_identical():
    clean, zero = mabench.make("intersection-hard"), mabench.make("intersection-hard", observation_noise=0.0)
    a, _ = clean.reset(seed=7)
    b, _ = zero.reset(seed=7)
    for _ in range(10):
        for key in a["ego"]:
            assert np.array_equal(a["ego"][key], b["ego"][key]) and a["ego"][key].dtype == b["ego"][key].dtype
        a, *_ = clean.step({"ego": np.array([1.0, 0.0])})
        b, *_ = zero.step({"ego": np.array([1.0, 0.0])})


def _mpc_rl_signature(agent) -> dict:
    mpc = agent.mpc
    return {
        "weights": agent.actor.meta["sha256"],
        "v_ref_scaling": agent.v_ref_scaling,
        "v_ref_policy": agent.v_ref_policy,
        "constant_v_ref": agent.constant_v_ref,
        "avoidance": mpc.avoidance,
        "rule": None if mpc.collision is None else type(mpc.collision).__name__,
        "mpc_horizon": mpc.horizon,
        "v_ref_override": mpc.v_ref,
    }


def test_each_ablation_row_changes_what_it_names_and_nothing_else():
    from mabench.evaluation.suites import SUITES

    env = mabench.make("intersection-hard")
    space, act = env.observation_space("ego"), env.action_space("ego")
    suite = SUITES["ablation"]
    changed = {
        "avoidance": {"avoidance", "rule"},
        "v_ref_policy": {"v_ref_policy"},
        "mpc_horizon": {"mpc_horizon"},
    }
    for ref, rule in (("MPC-RL", "published"), ("MPC-RL+ (mabench)", "plus")):
        (base,) = [a for a in suite.agents if a.label == ref]
        full = _mpc_rl_signature(mabench.make_agent(base.name, space, act, **base.options))
        assert base.options == {} and full["avoidance"] == rule and full["mpc_horizon"] == 16
        variants = [a for a in suite.agents if suite.reference_of(a.label) == ref]
        assert len(variants) == 7 and all(a.name == base.name for a in variants)
        for row in variants:
            sig = _mpc_rl_signature(mabench.make_agent(row.name, space, act, **row.options))
            option = next(iter(row.options))
            expect = changed[option] | ({"constant_v_ref"} if "constant_v_ref" in row.options else set())
            assert {k for k in full if sig[k] != full[k]} == expect, row.label
    # the constant-reference rows are the MPC tracking 7.5 (15) m/s: the same actions as the MPC told v_ref
    for (rl_name, mpc_name), v in itertools.product((("mpc_rl", "mpc"), ("mpc_rl_plus", "mpc_plus")), (7.5, 15.0)):
        const = mabench.make_agent(rl_name, space, act, v_ref_policy="constant", constant_v_ref=v)
        mpc = mabench.make_agent(mpc_name, space, act, v_ref=v, **const.avoidance_options)  # the rule as trained
        obs, _ = env.reset(seed=3)
        const.reset("ego", 3)
        mpc.reset("ego", 3)
        for _ in range(8):
            u = const.act(obs["ego"])
            assert np.array_equal(u, mpc.act(obs["ego"])), rl_name
            obs, *_ = env.step({"ego": u})


def test_records_count_the_traffic_the_reset_placed():
    # merge-hard places 4 highway cars; with 3 controlled cars on seed 20011 only 3 fit (docs/reference.md)
    one = EpisodeRunner(RunSpec("lane_follow", "merge-hard", 1)).episode(20011)
    three = EpisodeRunner(RunSpec("lane_follow", "merge-hard", 1, controlled_vehicles=3)).episode(20011)
    assert (one["traffic_at_start"], three["traffic_at_start"]) == (4, 3)
