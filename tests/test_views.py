"""Training views: single-agent gymnasium env and SuperSuit vector env."""

import warnings

import numpy as np
from gymnasium.utils.env_checker import check_env

import mabench
from mabench.scenarios.views import EgoEnv, features_only, vector_env


def test_ego_view_passes_gymnasium_check_env():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(EgoEnv("intersection-moderate"), skip_render_check=True)
        check_env(EgoEnv("merge-easy", controlled_vehicles=2), skip_render_check=True)


def test_supersuit_vector_env_single_agent_dict():
    v = vector_env(mabench.make("intersection-easy"))
    obs, _ = v.reset(seed=0)
    assert obs["features"].shape == (1, 86) and obs["route"].shape == (1, 50, 4)
    obs, rewards, terms, truncs, infos = v.step(np.zeros((1, 2)))
    assert rewards.shape == (1,)


def test_supersuit_vector_env_parameter_sharing_resets_after_all_agents_finish():
    v = vector_env(features_only(mabench.make("intersection-easy", controlled_vehicles=3, episode_steps=15)))
    obs, _ = v.reset(seed=0)
    assert obs.shape == (3, 86)
    ends = 0
    for _ in range(40):
        obs, rewards, terms, truncs, infos = v.step(np.zeros((3, 2)))
        assert obs.shape == (3, 86)
        ends += bool((terms | truncs).all())
    assert ends >= 2  # episodes of <= 15 steps end and the vector env resets itself


def test_a_finished_agent_is_padded_with_zeros_until_the_episode_ends():
    from mabench.scenarios.views import PadFinished

    env = PadFinished(mabench.make("intersection-easy", controlled_vehicles=2, initial_vehicle_count=0))
    env.reset(seed=0)
    env.env.vehicles["agent_1"].position = np.array([60.0, 60.0])  # far from every lane: off-road, terminal
    act = {a: np.zeros(2) for a in env.agents}
    obs, rewards, terms, truncs, infos = env.step(act)
    assert infos["agent_1"]["outcome"] == "offroad" and terms["agent_1"] and env.agents == ["ego", "agent_1"]
    for _ in range(3):
        obs, rewards, terms, truncs, infos = env.step(act)
        assert all(not np.any(v) for v in obs["agent_1"].values())
        assert rewards["agent_1"] == 0.0 and terms["agent_1"] and not truncs["agent_1"]
        assert infos["agent_1"] == {"padded": True}
        assert np.any(obs["ego"]["features"]) and not terms["ego"]  # the other agent drives on


def test_sb3_vector_env_trains_with_a_seed_reproducibly():
    """SuperSuit 3.11's SB3 wrapper has no ``seed``: ``PPO(..., seed=0)`` fails on it; ours works
    and two runs from one seed act the same."""
    from stable_baselines3 import PPO

    from mabench.scenarios.views import features_only, sb3_vector_env

    def actions():
        venv = sb3_vector_env(features_only(mabench.make("merge-easy", controlled_vehicles=2)))
        model = PPO("MlpPolicy", venv, seed=0, n_steps=32, batch_size=32, n_epochs=1, device="cpu")
        model.learn(64)
        obs = venv.reset()
        return model.predict(obs, deterministic=True)[0]

    assert np.array_equal(actions(), actions())
