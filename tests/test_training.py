"""Tiny training runs: each agent trains, exports a checkpoint that loads and acts."""
import json

import numpy as np
import pytest

import mabench
from mabench.plot_cli import plot_training
from mabench.training import PAPER_HYPERPARAMETERS, TrainConfig, train

TINY = {**PAPER_HYPERPARAMETERS, "n_steps_total": 64, "batch_size": 32, "n_epochs": 1, "net_arch": [32, 32]}


@pytest.mark.parametrize("agent", ["ppo", "mpc_rl"])
def test_tiny_training_run_exports_a_loadable_policy(agent, tmp_path):
    cfg = TrainConfig(agent=agent, scenario="intersection-easy", steps=128, seed=0, envs=1, controlled_vehicles=2,
                      out=str(tmp_path / agent), checkpoint_every=64, hyperparameters=TINY)
    summary = train(cfg)
    assert summary["steps"] >= 128
    meta = json.loads((tmp_path / agent / "policy.json").read_text())
    assert meta["agent"] == agent and meta["steps"] == summary["steps"] and len(meta["sha256"]) == 64
    assert meta["hyperparameters"]["net_arch"] == [32, 32]
    rows = (tmp_path / agent / "progress.csv").read_text().splitlines()
    assert len(rows) >= 2 and "train/value_loss" in rows[0] and "rollout/success_rate" in rows[0]
    env = mabench.make("intersection-easy")
    policy = mabench.make_agent(agent, env.observation_space("ego"), env.action_space("ego"), checkpoint=str(tmp_path / agent / "policy.json"))
    obs, _ = env.reset(seed=0)
    policy.reset("ego", 0)
    a1 = policy.act(obs["ego"])
    policy.reset("ego", 0)
    assert np.array_equal(a1, policy.act(obs["ego"]))
    # resume continues the same run to a larger budget
    cfg2 = TrainConfig(**{**cfg.__dict__, "steps": 192})
    resumed = train(cfg2, resume=True)["steps"]
    assert 192 <= resumed < 192 + 64  # stops at the total (rounded up to one 64-step rollout), not 128 + 192
    png = plot_training([str(tmp_path / agent)], str(tmp_path / "curves.png"))
    assert (tmp_path / "curves.png").stat().st_size > 1000 and png.endswith(".png")
