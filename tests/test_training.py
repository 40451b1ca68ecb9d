"""Training: episode ends reach SB3 correctly, tiny runs of each learned agent export a checkpoint
that loads and acts, and a run resumes from its non-pickle state."""

import dataclasses
import glob
import json
import os

import numpy as np
import pytest

import mabench
from mabench import provenance
from mabench.agents.mpc.agent import rule_defaults
from mabench.cli.plot import plot_training
from mabench.training import (
    AGENTS,
    PAPER_HYPERPARAMETERS,
    TRAIN_MPC_OPTIONS,
    TrainConfig,
    _build_model,
    config_from_state,
    load_state,
    make_vec_env,
    read_state,
    train,
)

TINY = {**PAPER_HYPERPARAMETERS, "n_steps_total": 64, "batch_size": 32, "n_epochs": 1, "net_arch": [32, 32]}


def _vec(tmp_path, agent="ppo", k=1, **scenario_options):
    cfg = TrainConfig(
        agent=agent,
        scenario="intersection-easy",
        steps=64,
        seed=0,
        envs=1,
        controlled_vehicles=k,
        out=str(tmp_path / "run"),
        hyperparameters=TINY,
        scenario_options=scenario_options,
    )
    return cfg, make_vec_env(cfg)


def _run(venv, action, steps, seed=0):
    """Step the SB3 vector env with one constant action; yields (obs_before, obs, dones, infos)."""
    venv.seed(seed)
    obs = venv.reset()
    actions = np.tile(np.asarray(action, dtype=np.float32), (venv.num_envs, 1))
    for _ in range(steps):
        venv.step_async(actions)
        new_obs, _, dones, infos = venv.step_wait()
        yield obs, new_obs, dones, infos
        obs = new_obs


@pytest.mark.parametrize("k", [1, 2])
def test_timeouts_reach_sb3_as_truncations_with_their_final_observation(tmp_path, k):
    _, venv = _vec(tmp_path, k=k, episode_steps=5)
    ends = 0
    for t, (before, obs, dones, infos) in enumerate(_run(venv, [0.0, 0.0], 11)):
        for i in range(venv.num_envs):
            if (t + 1) % 5 == 0:
                assert dones[i] and infos[i]["outcome"] == "timeout"
                assert infos[i]["TimeLimit.truncated"] is True
                final = infos[i]["terminal_observation"]
                assert final.shape == venv.observation_space.shape
                # the final observation, not the reset one SB3 receives as the next observation
                assert not np.array_equal(final, obs[i]) and not np.array_equal(final, before[i])
                ends += 1
            else:
                assert not dones[i] and "TimeLimit.truncated" not in infos[i]
    venv.close()
    assert ends == 2 * k


def test_terminations_are_not_truncations(tmp_path):
    # full throttle and full left steering leaves the road within a few steps: off-road
    _, venv = _vec(tmp_path)
    outcomes = []
    for _, _, dones, infos in _run(venv, [1.0, 1.0], 10):
        if dones[0]:
            outcomes.append(infos[0]["outcome"])
            assert infos[0]["TimeLimit.truncated"] is False
            assert infos[0]["terminal_observation"] is not None  # present, but SB3 does not bootstrap
    assert "offroad" in outcomes
    # braking in the middle of the road: traffic runs into the car (a collision, a termination)
    collisions = 0
    for seed in range(4):
        for _, _, dones, infos in _run(venv, [-1.0, 0.0], 130, seed=seed):
            if dones[0]:
                assert infos[0]["TimeLimit.truncated"] is (infos[0]["outcome"] == "timeout")
                collisions += infos[0]["outcome"] == "collision"
                break
        if collisions:
            break
    venv.close()
    assert collisions, "no collision in 4 episodes of braking: pick another way to provoke one"


def test_sb3_bootstraps_timeouts_and_not_terminations(tmp_path):
    """What SB3's PPO does with the marks: on a timeout the reward in its rollout buffer gains
    gamma * V(final observation); on any other step it is the environment's reward."""
    from stable_baselines3.common.callbacks import BaseCallback

    cfg, venv = _vec(tmp_path, episode_steps=6)
    model = _build_model(cfg, venv)

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.raw, self.truncated = [], []

        def _on_step(self):
            self.raw.append(np.array(self.locals["rewards"], copy=True))  # SB3 adds the bootstrap after this
            self.truncated.append(
                [d and i.get("TimeLimit.truncated", False) for d, i in zip(self.locals["dones"], self.locals["infos"])]
            )
            return True

    rec = Record()
    model.learn(64, callback=rec)
    venv.close()
    raw, truncated = np.array(rec.raw), np.array(rec.truncated)
    stored = model.rollout_buffer.rewards
    assert raw.shape == stored.shape and truncated.any()
    assert np.all(stored[~truncated] == raw[~truncated])
    assert np.all(stored[truncated] != raw[truncated])


@pytest.mark.parametrize("agent,k", [("ppo", 2), ("mpc_rl", 1), ("mpc_rl_plus", 1)])
def test_tiny_training_run_exports_a_loadable_policy(agent, k, tmp_path):
    out = tmp_path / agent
    cfg = TrainConfig(
        agent=agent,
        scenario="intersection-easy",
        steps=128,
        seed=0,
        envs=1,
        controlled_vehicles=k,
        out=str(out),
        checkpoint_every=64,
        hyperparameters=TINY,
    )
    summary = train(cfg)
    assert summary["steps"] >= 128
    meta = json.loads((out / "policy.json").read_text())
    assert meta["agent"] == agent and meta["steps"] == summary["steps"] and len(meta["sha256"]) == 64
    assert meta["hyperparameters"]["net_arch"] == [32, 32]
    assert meta["observation_fields"] == ["features", "navigation"] == AGENTS[agent]["observation_fields"]
    assert meta["observation_field_shapes"] == {"features": [86], "navigation": [10]}
    assert meta["observation_space"]["shape"] == [96]
    assert meta["train_steps_per_s"] > 0 and meta["train_wall_time_s"] > 0
    if agent != "ppo":
        assert meta["avoidance"] == {"mpc_rl": "published", "mpc_rl_plus": "plus"}[agent]
        assert meta["v_ref_scaling"] == "speed_limit"
        assert meta["avoidance_options"] == rule_defaults(meta["avoidance"])  # the rule as trained, in full
        assert meta["mpc_options"] == TRAIN_MPC_OPTIONS == {"cold_start_jump": 1.0}  # the solver as trained
    rows = (out / "progress.csv").read_text().splitlines()
    assert len(rows) >= 2 and "train/value_loss" in rows[0] and "rollout/success_rate" in rows[0]
    # nothing pickled, no TensorBoard files
    assert not (out / "model.zip").exists() and not glob.glob(str(out / "**" / "events.out.tfevents*"), recursive=True)
    assert read_state(str(out))["num_timesteps"] == summary["steps"]

    env = mabench.make("intersection-easy")
    policy = mabench.make_agent(
        agent, env.observation_space("ego"), env.action_space("ego"), checkpoint=str(out / "policy.json")
    )
    obs, _ = env.reset(seed=0)
    policy.reset("ego", 0)
    a1 = policy.act(obs["ego"])
    assert a1.shape == (2,) and np.all(np.abs(a1) <= [5.0, np.pi / 3 + 1e-9])
    policy.reset("ego", 0)
    assert np.array_equal(a1, policy.act(obs["ego"]))
    if agent != "ppo":
        assert policy.avoidance == meta["avoidance"] and policy.mpc.avoidance == meta["avoidance"]
        assert policy.mpc.controller.cold_start_jump == 1.0  # the recorded solver options are used
        limit = obs["ego"]["route"][0, 3]
        alpha = float(policy.actor(np.concatenate([obs["ego"]["features"], obs["ego"]["navigation"]]))[0])
        assert policy.last_v_ref == pytest.approx(1.5 * limit * (alpha + 1) / 2)

    # resume continues the same run to a larger budget, from the non-pickle state
    resumed = train(config_from_state(str(out), steps=192), resume=True)["steps"]
    assert 192 <= resumed < 192 + 64  # stops at the total (rounded up to one 64-step rollout), not 128 + 192
    state = read_state(str(out))
    assert state["num_timesteps"] == resumed and [s["from_steps"] for s in state["segments"]] == [0, summary["steps"]]
    # each segment records the code it ran (the project is a git checkout under test)
    commit = provenance.git_commit()
    assert [s["git_commit"] for s in state["segments"]] == [commit, commit]
    assert [s["git_commit"] for s in json.loads((out / "policy.json").read_text())["train_segments"]] == [commit] * 2
    assert json.loads((out / "policy.json").read_text())["steps"] == resumed
    assert len(glob.glob(str(out / "progress*.csv"))) == 2
    png = plot_training([str(out)], str(tmp_path / "curves.png"))
    assert (tmp_path / "curves.png").stat().st_size > 1000 and png.endswith(".png")


def test_resume_restores_networks_optimizer_counters_and_rngs(tmp_path):
    import torch
    from safetensors.torch import load_file

    out = tmp_path / "ppo"
    cfg = TrainConfig(
        agent="ppo",
        scenario="intersection-easy",
        steps=128,
        seed=3,
        envs=1,
        out=str(out),
        checkpoint_every=10_000,
        hyperparameters=TINY,
    )
    train(cfg)
    state = read_state(str(out))
    saved = load_file(str(out / "resume" / state["tensors"]))
    assert any(k.startswith("optimizer.") and k.endswith("exp_avg_sq") for k in saved)

    cfg2 = config_from_state(str(out))
    venv = make_vec_env(cfg2)
    model = _build_model(cfg2, venv)  # fresh weights, seeded: not the trained ones
    assert not torch.equal(model.policy.state_dict()["action_net.weight"], saved["policy.action_net.weight"])
    load_state(model, str(out))
    venv.close()
    for key, value in model.policy.state_dict().items():
        assert torch.equal(value, saved[f"policy.{key}"]), key
    opt = model.policy.optimizer.state_dict()
    for index, entries in opt["state"].items():
        for name, value in entries.items():
            assert torch.equal(value, saved[f"optimizer.{index}.{name}"]), (index, name)
    assert opt["param_groups"][0]["lr"] == TINY["learning_rate"] and tuple(opt["param_groups"][0]["betas"]) == (
        0.9,
        0.999,
    )
    assert model.num_timesteps == 128 and model._n_updates == state["n_updates"] == 2
    assert torch.get_rng_state().tolist() == state["rng"]["torch"]
    assert np.random.get_state()[1].tolist() == state["rng"]["numpy"]["keys"]
    # the exported policy is the state's actor
    policy = load_file(str(out / "policy.safetensors"))
    assert torch.equal(policy["layer0.weight"], saved["policy.mlp_extractor.policy_net.0.weight"])


def test_cli_resume_uses_the_runs_configuration(tmp_path, capsys):
    from mabench.cli import main

    out = tmp_path / "ppo"
    train(
        TrainConfig(
            agent="ppo", scenario="intersection-easy", steps=64, seed=0, envs=1, out=str(out), hyperparameters=TINY
        )
    )
    assert main(["train", "--resume", str(out), "--steps", "128"]) == 0
    meta = json.loads((out / "policy.json").read_text())
    assert meta["steps"] == 128 and meta["hyperparameters"] == TINY and meta["scenario"] == "intersection-easy"
    printed = capsys.readouterr().out
    assert "resume with" in printed and "trained 64 steps (the run is at 128)" in printed  # this segment's steps
    assert main(["train", "--resume", str(out), "--agent", "mpc_rl"]) == 2
    assert "is a run with agent 'ppo', not 'mpc_rl'" in capsys.readouterr().err
    # the run's own fields, written out, are not a change; MPC options cannot change on a resume
    assert main(["train", "--resume", str(out), "--steps", "128", "--observation-fields", "features,navigation"]) == 0
    assert main(["train", "--resume", str(out), "--mpc-option", "max_iter=5"]) == 2
    assert "agent 'ppo' drives end to end, without an MPC" in capsys.readouterr().err  # a PPO run has no MPC
    state = out / "resume" / "state.json"
    text = state.read_text()
    for damaged, message in (
        (text[: len(text) // 2], "is damaged (not JSON"),
        ('{"format": "mabench.train-state/1"}', "is damaged (it lacks tensors, sha256, config)"),
    ):
        state.write_text(damaged)
        assert main(["train", "--resume", str(out)]) == 2
        assert message in capsys.readouterr().err
    os.remove(state)
    assert main(["train", "--resume", str(out)]) == 2
    assert "no resumable state" in capsys.readouterr().err
    # a run with no resumable state (killed before its first save) is not offered --resume
    assert main(["train", "--agent", "ppo", "--scenario", "intersection-easy", "--out", str(out)]) == 2
    assert "no resumable state (it stopped before its first save): --overwrite" in capsys.readouterr().err
    assert main(["train", "--agent", "ppo", "--out", str(tmp_path / "p2"), "--mpc-option", "max_iter=5"]) == 2
    assert "without an MPC" in capsys.readouterr().err


def test_a_resume_keeps_the_curve_up_to_the_saved_state_once(tmp_path):
    """A kill after updates past the last save leaves their rows in progress.csv; the resumed run
    does those updates again, so the curve keeps each update once (and earlier parts survive a
    second resume from the same save)."""
    from mabench.training import keep_progress_until, read_progress

    header = "time/total_timesteps,rollout/mean_return\n"
    (tmp_path / "progress.csv").write_text(header + "4096,1\n8192,2\n12288,3\n")
    keep_progress_until(str(tmp_path), 8192)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["progress.0000008192.csv"]
    (tmp_path / "progress.csv").write_text(header + "12288,4\n16")  # killed again before a save, mid-line
    keep_progress_until(str(tmp_path), 8192)
    (tmp_path / "progress.csv").write_text(header + "12288,5\n16384,6\n")
    got = read_progress(str(tmp_path))
    assert got["time/total_timesteps"].tolist() == [4096, 8192, 12288, 16384]
    assert got["rollout/mean_return"].tolist() == [1, 2, 5, 6]


def test_an_older_part_past_its_resume_point_keeps_each_update_once(tmp_path):
    """A part written before resumes cut their parts (``progress.<steps>.csv`` running past
    ``<steps>``): its rows past the resume point were done again by the next segment."""
    from mabench.training import read_progress

    header = "time/total_timesteps,rollout/mean_return\n"
    (tmp_path / "progress.0000008192.csv").write_text(header + "4096,1\n8192,2\n12288,3\n16384,4\n")
    (tmp_path / "progress.csv").write_text(header + "12288,5\n16384,6\n")
    got = read_progress(str(tmp_path))
    assert got["time/total_timesteps"].tolist() == [4096, 8192, 12288, 16384]
    assert got["rollout/mean_return"].tolist() == [1, 2, 5, 6]


def test_cli_mpc_options_are_checked_before_training(tmp_path, capsys):
    from mabench.cli import main
    from mabench.cli.train import _mpc_options

    assert _mpc_options(["cold_start_jump=none"], TRAIN_MPC_OPTIONS) == {"cold_start_jump": None}
    assert _mpc_options(["max_iter=50"], {}) == {"max_iter": 50}
    out = str(tmp_path / "run")
    for option, message in (
        ("cold_start_jmp=1", "did you mean 'cold_start_jump'?"),
        ("cold_start_jump=-1", "cold_start_jump must be a finite speed >= 0 m/s"),
        ("cold_start_jump", "expects KEY=VALUE"),
        ("avoidance=plus", "the agent decides these"),
    ):
        assert main(["train", "--agent", "mpc_rl", "--steps", "8", "--out", out, "--mpc-option", option]) == 2
        assert message in capsys.readouterr().err, option
    assert not os.path.exists(out)  # refused before anything was written


def test_an_interrupted_run_saves_the_last_updates_state_and_resumes(tmp_path, monkeypatch):
    from stable_baselines3 import PPO

    calls = {"n": 0}
    real_train = PPO.train

    def train_then_interrupt(self):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # Ctrl-C during the second update
        return real_train(self)

    monkeypatch.setattr(PPO, "train", train_then_interrupt)
    out = tmp_path / "ppo"
    cfg = TrainConfig(
        agent="ppo", scenario="intersection-easy", steps=256, seed=0, envs=1, out=str(out), hyperparameters=TINY
    )
    summary = train(cfg)
    assert summary["interrupted"] and summary["steps"] == 64  # the second rollout was not learned from
    state = read_state(str(out))
    assert state["num_timesteps"] == 64 and state["n_updates"] == 1
    monkeypatch.setattr(PPO, "train", real_train)
    assert train(config_from_state(str(out)), resume=True)["steps"] == 256


def test_a_run_started_on_contract_v2_resumes_on_its_nine_navigation_values(tmp_path):
    """A run saved before ``navigation`` gained the own speed (no ``observation_shapes`` in its
    state) goes on reading the nine values it was trained on, and its export records them."""
    out = tmp_path / "v2"
    cfg = TrainConfig(
        agent="ppo",
        scenario="intersection-easy",
        steps=64,
        envs=1,
        out=str(out),
        hyperparameters=TINY,
        observation_shapes={"navigation": [9]},
    )
    train(cfg)
    state_path = out / "resume" / "state.json"
    state = json.loads(state_path.read_text())
    del state["config"]["observation_shapes"]  # as a state saved before the key existed
    state_path.write_text(json.dumps(state))
    resumed = config_from_state(str(out), steps=128)
    assert resumed.observation_shapes == {"navigation": [9]} and resumed.prefix() == {"navigation": 9}
    train(resumed, resume=True)
    meta = json.loads((out / "policy.json").read_text())
    assert meta["observation_field_shapes"] == {"features": [86], "navigation": [9]}
    assert meta["observation_space"]["shape"] == [95]
    env = mabench.make("intersection-easy")
    obs, _ = env.reset(seed=0)
    agent = mabench.make_agent(
        "ppo", env.observation_space("ego"), env.action_space("ego"), checkpoint=str(out / "policy.json")
    )
    assert agent.actor.input(obs["ego"]).shape == (95,) and np.all(np.isfinite(agent.act(obs["ego"])))
    # told to read all ten values, the saved networks do not fit: refused before training
    with pytest.raises(mabench.MabenchError, match="field shapes"):
        train(config_from_state(str(out), steps=192, observation_shapes={}), resume=True)


def test_train_and_plot_refuse_mistakes_before_any_process_starts(tmp_path, capsys):
    from mabench.cli import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "policy.json").write_text("{}")
    argv = ["train", "--agent", "ppo", "--scenario", "merge-easy", "--steps", "10", "--out"]
    assert main([*argv, str(run)]) == 2
    assert "already holds a run" in capsys.readouterr().err  # --overwrite or --resume, never silently
    assert main([*argv, str(tmp_path / "r2"), "--observation-fields", "featurs"]) == 2
    assert "Did you mean 'features'" in capsys.readouterr().err and not (tmp_path / "r2").exists()
    for fields, said in ((",", "got ','"), ("features,features", "(features twice)")):
        assert main([*argv, str(tmp_path / "r2"), "--observation-fields", fields]) == 2
        assert "each once" in (err := capsys.readouterr().err) and said in err and not (tmp_path / "r2").exists()
    assert main([*argv, str(tmp_path / "r3"), "--seed", "-1"]) == 2
    assert "--seed" in capsys.readouterr().err
    base = ["train", "--agent", "ppo", "--scenario", "merge-easy", "--out", str(tmp_path / "r4")]
    for flags in (["--envs", "0", "--steps", "10"], ["--steps", "0"]):
        assert main([*base, *flags]) == 2
        assert f"{flags[0]} must be positive, got 0" in capsys.readouterr().err and not (tmp_path / "r4").exists()
    assert main([*base, "--envs", "1000", "--steps", "10"]) == 2  # a process each: refused before any starts
    assert "--envs must be at most" in capsys.readouterr().err and not (tmp_path / "r4").exists()
    for out in ("curves", str(tmp_path / "nodir" / "c.png")):
        assert main(["plot", "training", str(run), "--out", out]) == 2
        assert "--out" in capsys.readouterr().err


def test_option_values_read_alike_everywhere():
    from mabench.errors import MabenchError
    from mabench.options import check_value, parse_key_values

    for word, value in (("yes", True), ("off", False), (1, True), ("0", False), (True, True)):
        assert check_value("x", "flag", word, bool) is value
    with pytest.raises(MabenchError, match="yes/no"):
        check_value("x", "flag", "maybe", bool)
    from mabench.agents.mpc import make_mpc

    assert make_mpc(None, None, warm_start="no").controller.warm_start is False  # read, not only checked
    with pytest.raises(MabenchError, match="given twice"):
        parse_key_values(["a=1", "a=2"], "--agent-option")
    with pytest.raises(MabenchError, match="part of the scenario id"):
        mabench.make("intersection-easy", density="hard")


def test_the_papers_ppo_hyper_parameters_reach_the_model():
    """SPEC's Table III values, written out, in the model that training builds (the tests train
    with tiny budgets, so only this test sees them)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from mabench.training import PAPER_HYPERPARAMETERS, PolicyActionEnv, TrainConfig, _build_model

    assert PAPER_HYPERPARAMETERS == {
        "n_steps_total": 4096,
        "batch_size": 64,
        "n_epochs": 10,
        "learning_rate": 1e-4,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "max_grad_norm": 0.5,
        "ent_coef": 0.0,
        "net_arch": [512, 256],
    }
    import gymnasium

    from mabench.agents.learned import PPO_ACTION_SPACE

    space = PolicyActionEnv(mabench.make("intersection-easy"), "ppo").observation_space("ego")

    class Dummy(gymnasium.Env):
        observation_space, action_space = space, PPO_ACTION_SPACE

    model = _build_model(TrainConfig(agent="ppo", envs=1), DummyVecEnv([Dummy]))
    assert (model.n_steps, model.batch_size, model.n_epochs, model.gamma, model.gae_lambda) == (
        4096,
        64,
        10,
        0.99,
        0.95,
    )
    assert model.clip_range(1.0) == 0.2 and model.learning_rate == 1e-4 and model.max_grad_norm == 0.5
    for net in (model.policy.mlp_extractor.policy_net, model.policy.mlp_extractor.value_net):
        assert [m.out_features for m in net if hasattr(m, "out_features")] == [512, 256]


def test_policy_actions_in_physical_units_and_the_mpc_reads_the_latest_observation():
    from mabench.agents.learned import route_speed_limit
    from mabench.training import PolicyActionEnv

    ppo = PolicyActionEnv(mabench.make("intersection-easy"), "ppo")
    assert ppo.physical_action("ego", [1.0, -1.0]) == pytest.approx([5.0, -np.pi / 3])
    env = PolicyActionEnv(mabench.make("intersection-easy"), "mpc_rl")
    env.reset(seed=0)
    states = []
    for _ in range(2):
        env.step({"ego": np.array([1.0])})
        states.append(env._last_obs["ego"]["state"].copy())
    assert not np.array_equal(states[0], states[1])  # each step's observation, not the reset's
    route = np.zeros((50, 4))
    route[:20, 3], route[20:, 3] = 10.0, 20.0  # the limit where the car is, not farther on
    assert route_speed_limit({"route": route}) == 10.0


def test_resume_checks_the_seed_and_seeds_new_episodes_with_the_steps_done(tmp_path, monkeypatch):
    import dataclasses

    from mabench import training

    cfg = TrainConfig(
        agent="ppo",
        scenario="intersection-easy",
        steps=64,
        seed=3,
        envs=1,
        out=str(tmp_path / "r"),
        hyperparameters=TINY,
    )
    train(cfg)
    with pytest.raises(mabench.MabenchError, match="the run has seed 3, not 4"):
        train(dataclasses.replace(cfg, seed=4, steps=128), resume=True)
    seeds = []
    make = training.make_vec_env

    def spying(c):
        venv = make(c)
        seed = venv.seed

        def record(value=None):
            seeds.append(value)
            return seed(value)

        venv.seed = record
        return venv

    monkeypatch.setattr(training, "make_vec_env", spying)
    train(dataclasses.replace(cfg, steps=128), resume=True)
    assert seeds[-1] == 3 + 64  # (SB3 seeds the model's envs with the run's seed first)


def test_a_policy_trained_with_scenario_options_is_trained_on_that_cell(tmp_path, monkeypatch, capsys):
    """`mabench train --scenario-option`: the options reach training and the checkpoint, whose
    training cell names them (so a board marks the plain scenario as zero-shot for it)."""
    from mabench import training
    from mabench.agents.checkpoint import describe
    from mabench.cli import main
    from mabench.evaluation.suites import parse_cell

    out = tmp_path / "ppo"
    options = {"spawn_probability": 0.2, "initial_vehicle_count": 3}
    cfg = TrainConfig(
        agent="ppo", scenario="intersection-easy", steps=64, seed=0, envs=1, out=str(out), hyperparameters=TINY,
        scenario_options=options,
    )  # fmt: skip
    train(cfg)
    info = describe("ppo", {"checkpoint": str(out / "policy")})
    assert info["scenario_options"] == options
    assert info["trained_on"] == "intersection-easy[spawn_probability=0.2,initial_vehicle_count=3]"
    assert parse_cell(info["trained_on"]) == ("intersection-easy", 1, options)
    # a resumed run keeps its options; another value is refused
    assert main(["train", "--resume", str(out), "--scenario-option", "spawn_probability=0.3"]) == 2
    assert "is a run with scenario_options" in capsys.readouterr().err

    # the command line passes them to a new run
    class Stop(Exception):
        pass

    def record(c, resume=False):
        raise Stop(c)

    monkeypatch.setattr(training, "train", record)
    with pytest.raises(Stop) as stopped:
        main(["train", "--agent", "ppo", "--out", str(tmp_path / "new"), "--scenario-option", "spawn_probability=0.2"])
    assert stopped.value.args[0].scenario_options == {"spawn_probability": 0.2}


def test_train_scenario_options_from_the_command_line_are_checked_and_kept_on_resume(tmp_path, monkeypatch, capsys):
    """Without training: a bad option or controlled_vehicles among them is refused before the run
    starts; a resumed run keeps its options when none are given again."""
    import dataclasses

    from mabench import training
    from mabench.cli import main

    class Stop(Exception):
        pass

    def record(c, resume=False):
        raise Stop(c)

    monkeypatch.setattr(training, "train", record)
    base = ["train", "--agent", "ppo", "--scenario", "merge-easy", "--out", str(tmp_path / "new"), "--scenario-option"]
    assert main([*base, "controlled_vehicles=2"]) == 2
    assert "give --controlled-vehicles instead" in capsys.readouterr().err
    assert main([*base, "episode_step=5"]) == 2  # a misspelt option: refused by the scenario, before training
    assert "episode_step" in capsys.readouterr().err and not (tmp_path / "new").exists()
    saved = TrainConfig(
        agent="ppo", scenario="merge-easy", out=str(tmp_path / "run"), scenario_options={"episode_steps": 5}
    )

    def state(run_dir, **changes):
        return dataclasses.replace(saved, **{k: v for k, v in changes.items() if v is not None})

    monkeypatch.setattr(training, "config_from_state", state)
    with pytest.raises(Stop) as stopped:
        main(["train", "--resume", str(tmp_path / "run"), "--steps", "128"])
    assert stopped.value.args[0].scenario_options == {"episode_steps": 5} and stopped.value.args[0].steps == 128
    with pytest.raises(Stop):
        main(["train", "--resume", str(tmp_path / "run"), "--scenario-option", "episode_steps=5"])  # the same: fine


def test_an_interrupt_before_the_first_update_says_nothing_was_trained(tmp_path, monkeypatch, capsys):
    """The rate of a rollout that Ctrl-C threw away is not reported as the run's."""
    import mabench.training
    from mabench.cli import main

    def interrupted(cfg, resume=False):
        return {"steps": 0, "steps_trained": 0, "policy": str(tmp_path / "r" / "policy.json"), "steps_per_s": 275.0,
                "wall_time_s": 16.0, "interrupted": True}  # fmt: skip

    monkeypatch.setattr(mabench.training, "train", interrupted)
    argv = ["train", "--agent", "ppo", "--scenario", "merge-easy", "--steps", "10", "--out", str(tmp_path / "r")]
    assert main(argv) == 130
    out = capsys.readouterr().out
    assert "no steps trained (the rollout under way is discarded)" in out and "steps/s" not in out


def test_plot_training_with_nothing_to_plot_is_refused(tmp_path, capsys):
    from mabench.cli import main

    run = tmp_path / "empty_run"
    run.mkdir()
    (run / "progress.csv").write_text("")
    out = tmp_path / "c.png"
    assert main(["plot", "training", str(run), "--out", str(out)]) == 2
    assert "no run given has training progress to plot" in capsys.readouterr().err and not out.exists()


def test_overwrite_starts_a_clean_curve_and_nothing_to_train_leaves_the_state(tmp_path, capsys):
    """--overwrite: an earlier run's curve parts went on being joined to the new run's; a resume with
    nothing left to train rewrote the saved state (with the smaller --steps)."""
    from mabench.cli import main
    from mabench.training import read_progress

    out = tmp_path / "ppo"
    cfg = TrainConfig(
        agent="ppo", scenario="intersection-easy", steps=64, seed=0, envs=1, out=str(out), hyperparameters=TINY
    )
    train(cfg)
    (out / "progress.0000000064.csv").write_text("time/total_timesteps,rollout/mean_return\n64,999\n")  # old part
    train(dataclasses.replace(cfg, seed=5))  # as --overwrite does, after its checks
    assert read_progress(str(out))["time/total_timesteps"].tolist() == [64]
    assert not list(out.glob("progress.*.csv"))
    state = (out / "resume" / "state.json").read_text()
    assert main(["train", "--resume", str(out), "--steps", "32"]) == 0
    assert "nothing to train" in capsys.readouterr().out and (out / "resume" / "state.json").read_text() == state


def _tiny_run(out, agent: str) -> None:
    """A 64-step run of ``agent`` on intersection-easy into ``out``."""
    train(
        TrainConfig(
            agent=agent, scenario="intersection-easy", steps=64, seed=0, envs=1, out=str(out), hyperparameters=TINY
        )
    )


def test_train_refuses_empty_paths_a_file_to_resume_and_mpc_options_for_ppo(tmp_path, capsys):
    from mabench.cli import main

    assert main(["train", "--agent", "ppo", "--steps", "10", "--out", ""]) == 2
    assert "--out: expected a run directory, got an empty path" in capsys.readouterr().err
    result = tmp_path / "r.json"
    result.write_text("{}")
    assert main(["train", "--resume", str(result)]) == 2
    assert "is a file; expected a run directory" in capsys.readouterr().err
    out = tmp_path / "ppo"
    _tiny_run(out, "ppo")
    assert main(["train", "--resume", str(out), "--mpc-option", "max_iter=5"]) == 2
    assert "agent 'ppo' drives end to end, without an MPC" in capsys.readouterr().err
    state = out / "resume" / "state.json"
    damaged = json.loads(state.read_text())
    damaged["config"] = {}
    state.write_text(json.dumps(damaged))
    assert main(["train", "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert "resumable state is damaged (its config has no agent, scenario, seed)" in err and "Traceback" not in err


def test_a_second_interrupt_waits_for_the_save():
    """Ctrl-C and the terminations are held inside ``deferred`` and delivered after it."""
    import signal

    from mabench import _signals

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # (a background job ignores SIGINT)
    try:
        with pytest.raises(KeyboardInterrupt):
            with _signals.deferred():
                os.kill(os.getpid(), signal.SIGINT)
                saved = True  # reached: the signal waits for the block's end
    finally:
        signal.signal(signal.SIGINT, previous)
    assert saved


def test_the_training_figure_names_every_run(tmp_path, monkeypatch):
    """A run with no loss rows (resumed, or of one update) was drawn unnamed: the legend sat on the
    loss panel only."""
    import mabench._io

    header = "time/total_timesteps,rollout/mean_return,rollout/success_rate"
    for name, rows in (("a", header + ",train/loss\n64,1,0,5\n128,2,0.1,4\n"), ("b", header + "\n64,3,0.2\n")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "progress.csv").write_text(rows)
    figures = []
    monkeypatch.setattr(mabench._io, "save_figure_atomic", lambda fig, out, **kw: figures.append(fig))
    plot_training([str(tmp_path / "a"), str(tmp_path / "b")], str(tmp_path / "c.png"))
    assert [t.get_text() for t in figures[0].legends[0].get_texts()] == ["a", "b"]


def test_a_resumed_mpc_rl_run_keeps_its_mpc_options(tmp_path, capsys):
    from mabench.cli import main

    out = tmp_path / "mpc_rl"
    _tiny_run(out, "mpc_rl")
    assert main(["train", "--resume", str(out), "--mpc-option", "max_iter=5"]) == 2
    assert "a resumed run keeps them" in capsys.readouterr().err
