"""Policy checkpoints: export/load round trip, refusal of corrupt or mismatched files."""
import json

import numpy as np
import pytest
from gymnasium import spaces

import mabench
from mabench.agents.checkpoint import CheckpointError, export_actor, load_actor, space_meta
from mabench.agents.learned import MPC_RL_ACTION_SPACE, PPO_ACTION_SPACE


def _obs_space():
    return mabench.make("intersection-easy").observation_space("ego")


def _export(tmp_path, action_space=PPO_ACTION_SPACE, out=2):
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(16, 86)).astype(np.float32), rng.normal(size=16).astype(np.float32)),
              (rng.normal(size=(out, 16)).astype(np.float32), rng.normal(size=out).astype(np.float32))]
    meta = {"agent": "ppo", "observation_space": space_meta(_obs_space()["features"]), "action_space": space_meta(action_space)}
    return export_actor(layers, str(tmp_path / "policy"), meta), layers


def test_round_trip_keeps_actions(tmp_path):
    path, layers = _export(tmp_path)
    actor = load_actor(path, _obs_space()["features"], PPO_ACTION_SPACE)
    x = np.random.default_rng(1).uniform(-1, 1, size=86).astype(np.float32)
    expected = np.clip(np.tanh(x @ layers[0][0].T + layers[0][1]) @ layers[1][0].T + layers[1][1], -1, 1)
    assert np.array_equal(actor(x), expected)
    agent = mabench.make_agent("ppo", _obs_space(), None, checkpoint=path)
    obs, _ = mabench.make("intersection-easy").reset(seed=0)
    a = agent.act(obs["ego"])
    assert a.shape == (2,) and np.all(np.abs(a) <= [5, np.pi / 3])


def test_truncated_file_is_refused(tmp_path):
    path, _ = _export(tmp_path)
    weights = tmp_path / "policy.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_actor(path)


def test_wrong_hash_is_refused(tmp_path):
    path, _ = _export(tmp_path)
    meta = json.loads((tmp_path / "policy.json").read_text())
    meta["sha256"] = "0" * 64
    (tmp_path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="sha256"):
        load_actor(path)


def test_other_spaces_are_refused(tmp_path):
    path, _ = _export(tmp_path, MPC_RL_ACTION_SPACE, out=1)
    with pytest.raises(CheckpointError, match="action_space"):
        load_actor(path, _obs_space()["features"], PPO_ACTION_SPACE)
    with pytest.raises(CheckpointError, match="observation_space"):
        load_actor(path, spaces.Box(-1, 1, shape=(10,)), MPC_RL_ACTION_SPACE)


def test_missing_checkpoint_says_how_to_get_one(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_actor(str(tmp_path / "nothing"))
