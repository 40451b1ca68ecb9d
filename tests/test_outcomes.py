"""Per-agent outcomes in their documented order: collision, success, wrong_exit, offroad, timeout."""

import numpy as np
import pytest

import mabench
from mabench.scenarios.base import REWARD_WRONG_EXIT


def place(env, agent, lane_index, s):
    vehicle = env.vehicles[agent]
    lane = env.world.road.network.get_lane(lane_index)
    vehicle.position = lane.position(s, 0.0)
    vehicle.heading = lane.heading_at(s)
    vehicle.speed = 5.0
    return vehicle


def step_ego(env):
    return env.step({a: np.array([0.0, 0.0]) for a in env.agents})


@pytest.fixture
def env():
    env = mabench.make("intersection-easy", initial_vehicle_count=0, spawn_probability=0.0)
    env.reset(seed=0)
    return env


def test_wrong_exit_after_the_junction_is_terminal(env):
    place(env, "ego", ("ir0", "il2", 0), 5.0)  # through the junction (straight on, not its left turn)
    step_ego(env)
    assert env.agents == ["ego"]
    place(env, "ego", ("il2", "o2", 0), 30.0)
    _, rewards, terms, truncs, infos = step_ego(env)
    assert infos["ego"]["outcome"] == "wrong_exit" and terms["ego"] and not truncs["ego"]
    assert rewards["ego"] == REWARD_WRONG_EXIT and env.agents == []


def test_own_exit_is_success_and_collision_comes_first(env):
    place(env, "ego", ("ir0", "il1", 0), 5.0)
    step_ego(env)
    place(env, "ego", ("il1", "o1", 0), 30.0)
    assert step_ego(env)[4]["ego"]["outcome"] == "success"

    env.reset(seed=0)
    place(env, "ego", ("ir0", "il2", 0), 5.0)
    step_ego(env)
    vehicle = place(env, "ego", ("il2", "o2", 0), 30.0)
    vehicle.crashed = True  # crashed on a wrong exit: a collision
    assert step_ego(env)[4]["ego"]["outcome"] == "collision"


def test_swerving_into_the_own_arms_outgoing_lane_is_not_an_exit(env):
    # The lane next to the approach, leaving the junction southwards, already > 25 m along:
    # without having passed through the junction this is no exit (it used to be one in 0.3 s).
    place(env, "ego", ("il0", "o0", 0), 60.0)
    _, _, terms, _, infos = step_ego(env)
    assert not terms["ego"] and "outcome" not in infos["ego"]


def test_offroad_after_wrong_exit_in_the_order():
    env = mabench.make("intersection-easy", initial_vehicle_count=0, spawn_probability=0.0)
    env.reset(seed=0)
    vehicle = env.vehicles["ego"]
    vehicle.position = np.array([60.0, 60.0])  # far from every lane
    assert step_ego(env)[4]["ego"]["outcome"] == "offroad"


@pytest.mark.parametrize(
    "case, expected",
    [
        ("crashed on the own exit", "collision"),  # collision before success
        ("crashed off the road", "collision"),  # collision before offroad
        ("own exit at the last step", "success"),  # success before timeout
        ("wrong exit at the last step", "wrong_exit"),  # wrong_exit before timeout
        ("off the road at the last step", "offroad"),  # offroad before timeout
        ("on the road at the last step", "timeout"),
    ],
)
def test_each_pair_of_outcomes_that_can_hold_together_is_decided_in_the_documented_order(case, expected):
    env = mabench.make("intersection-easy", initial_vehicle_count=0, spawn_probability=0.0, episode_steps=2)
    env.reset(seed=0)
    exit_lane = ("il1", "o1", 0) if "own exit" in case else ("il2", "o2", 0)
    through = ("ir0", "il1", 0) if "own exit" in case else ("ir0", "il2", 0)
    place(env, "ego", through, 5.0)  # step 1 of 2: into the junction, no outcome yet
    _, _, terms, truncs, infos = step_ego(env)
    assert not terms["ego"] and not truncs["ego"] and "outcome" not in infos["ego"]
    if "exit" in case:
        vehicle = place(env, "ego", exit_lane, 30.0)
    elif "off the road" in case:
        vehicle = env.vehicles["ego"]
        vehicle.position = np.array([60.0, 60.0])  # far from every lane
    else:
        vehicle = place(env, "ego", ("ir0", "il1", 0), 10.0)
    if "crashed" in case:
        vehicle.crashed = True
    assert step_ego(env)[4]["ego"]["outcome"] == expected  # step 2 of 2: the episode's last


def test_an_exit_counts_from_25_m_into_the_exit_lane(env):
    place(env, "ego", ("ir0", "il2", 0), 5.0)
    step_ego(env)
    place(env, "ego", ("il2", "o2", 0), 23.5)  # 24 m along after the step
    _, _, terms, _, infos = step_ego(env)
    assert not terms["ego"] and "outcome" not in infos["ego"]
    place(env, "ego", ("il2", "o2", 0), 25.0)
    assert step_ego(env)[4]["ego"]["outcome"] == "wrong_exit"


def test_merge_success_is_past_x_370_m_on_the_right_lane():
    env = mabench.make("merge-easy")
    env.reset(seed=0)
    lane = ("c", "d", 1)
    place(env, "ego", lane, 369.0 - 310.0)  # the lane starts at x = 310 m; 369.5 m after the step
    _, _, terms, _, infos = step_ego(env)
    assert not terms["ego"] and "outcome" not in infos["ego"]
    place(env, "ego", lane, 370.0 - 310.0)
    assert step_ego(env)[4]["ego"]["outcome"] == "success"
