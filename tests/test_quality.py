"""Driving-quality metrics and reward terms in episode records (evaluation tracks)."""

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
