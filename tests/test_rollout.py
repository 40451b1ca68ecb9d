"""The workers rollout of ``mabench train`` (mabench.rollout): what it stores is what SB3's own
collect_rollouts stores, runs are reproducible with worker processes, and workers stop cleanly."""

import json
import time

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from mabench.errors import MabenchError
from mabench.rollout import ProcVecEnv, WorkerPPO, evaluate, policy_weights
from mabench.training import PAPER_HYPERPARAMETERS, TrainConfig, _build_model, make_vec_env, train

TINY = {**PAPER_HYPERPARAMETERS, "n_steps_total": 64, "batch_size": 32, "n_epochs": 1, "net_arch": [32, 32]}


def _cfg(tmp_path, **kw):
    base = dict(
        agent="ppo",
        scenario="intersection-easy",
        steps=64,
        seed=0,
        envs=1,
        out=str(tmp_path / "run"),
        hyperparameters=TINY,
    )
    return TrainConfig(**{**base, **kw})


def _rollout(model, venv, sb3: bool):
    _, callback = model._setup_learn(model.n_steps * venv.num_envs, None)
    collect = PPO.collect_rollouts if sb3 else WorkerPPO.collect_rollouts
    assert collect(model, venv, callback, model.rollout_buffer, model.n_steps)
    return model.rollout_buffer


@pytest.mark.parametrize("k", [1, 2])
def test_workers_rollout_stores_what_sb3s_collect_rollouts_stores(tmp_path, k):
    """With the action noise switched off (std ~ 0) both loops drive the same episodes: the same
    observations, actions, rewards (timeouts bootstrapped), episode starts, values, returns."""
    cfg = _cfg(tmp_path, controlled_vehicles=k, scenario_options={"episode_steps": 5})
    buffers = []
    for sb3 in (True, False):
        venv = make_vec_env(cfg)
        model = _build_model(cfg, venv)
        with torch.no_grad():
            model.policy.log_std.fill_(-14.0)
        buffers.append(_rollout(model, venv, sb3))
        venv.close()
    ours, theirs = buffers[1], buffers[0]
    assert theirs.episode_starts[1:].any()  # episodes ended (5-step timeouts)
    for name in ("observations", "actions", "rewards", "episode_starts", "values", "returns", "advantages"):
        np.testing.assert_allclose(getattr(ours, name), getattr(theirs, name), rtol=1e-4, atol=1e-4, err_msg=name)


def test_stored_values_and_log_probs_are_the_policys(tmp_path):
    cfg = _cfg(tmp_path, controlled_vehicles=2)
    venv = make_vec_env(cfg)
    model = _build_model(cfg, venv)
    buf = _rollout(model, venv, sb3=False)
    venv.close()
    obs = torch.from_numpy(buf.observations.reshape(-1, buf.observations.shape[-1]))
    with torch.no_grad():
        values, log_probs, _ = model.policy.evaluate_actions(obs, torch.from_numpy(buf.actions.reshape(-1, 2)))
    np.testing.assert_allclose(buf.values.reshape(-1), values.numpy().reshape(-1), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(buf.log_probs.reshape(-1), log_probs.numpy(), rtol=1e-4, atol=1e-4)
    mean, value = evaluate(policy_weights(model.policy), obs.numpy()[:3])
    with torch.no_grad():
        np.testing.assert_allclose(mean, model.policy.get_distribution(obs[:3]).distribution.mean.numpy(), atol=1e-6)


def test_runs_with_worker_processes_are_reproducible(tmp_path):
    hashes = []
    for i in range(2):
        out = tmp_path / f"run{i}"
        summary = train(_cfg(tmp_path, envs=2, steps=128, out=str(out), checkpoint_every=10**9))
        assert summary["steps"] == 128
        hashes.append(json.loads((out / "policy.json").read_text())["sha256"])
        segment = json.loads((out / "run.json").read_text())["segments"][-1]
        assert len(segment["env_workers_cpu_s"]) == 2 and segment["update_cpu_s"] > 0
    assert hashes[0] == hashes[1]


def test_the_copies_start_from_their_own_seeds(tmp_path):
    venv = make_vec_env(_cfg(tmp_path, envs=2))
    venv.seed(7)
    obs = venv.reset()
    venv.close()
    single = make_vec_env(_cfg(tmp_path, envs=1))
    for i in range(2):
        single.seed(7 + i)
        np.testing.assert_array_equal(single.reset()[0], obs[i])
    single.close()
    assert not np.array_equal(obs[0], obs[1])


def test_close_stops_a_rollout_in_flight(tmp_path):
    cfg = _cfg(tmp_path, envs=2)
    venv = make_vec_env(cfg)
    model = _build_model(cfg, venv)
    venv.reset()
    spec = {
        "weights": policy_weights(model.policy),
        "gamma": 0.99,
        "action_shape": (2,),
        "low": -np.ones(2, np.float32),
        "high": np.ones(2, np.float32),
        "noise": np.zeros((100_000, 1, 2), np.float32),
    }
    for c in venv.copies:
        c.request("rollout", spec)
    time.sleep(0.5)
    t0 = time.perf_counter()
    venv.close()
    assert time.perf_counter() - t0 < 10
    assert all(not c.process.is_alive() for c in venv.copies)


def test_a_failing_worker_is_reported(tmp_path):
    def broken():
        raise ValueError("no such environment")

    with pytest.raises(MabenchError, match="no such environment"):
        ProcVecEnv(broken, 2)


@pytest.mark.parametrize("k", [1, 2])
def test_agent_slots_step_as_the_supersuit_path(tmp_path, k):
    """Step for step, the workers path's vector env gives what SuperSuit's (with mabench's marks)
    gives: observations, rewards, dones, truncation marks, final observations, outcomes."""
    venvs = [
        make_vec_env(_cfg(tmp_path, controlled_vehicles=k, rollout=r, scenario_options={"episode_steps": 7}))
        for r in ("supersuit", "workers")
    ]
    rng = np.random.default_rng(0)
    for venv in venvs:
        venv.seed(3)
    first = [venv.reset() for venv in venvs]
    np.testing.assert_array_equal(first[0], first[1])
    ends = 0
    for _ in range(30):
        actions = rng.uniform(-1, 1, (k, 2)).astype(np.float32)
        actions[:, 1] *= 0.2
        results = []
        for venv in venvs:
            venv.step_async(actions)
            results.append(venv.step_wait())
        (o0, r0, d0, i0), (o1, r1, d1, i1) = results
        np.testing.assert_array_equal(o0, o1)
        np.testing.assert_array_equal(r0, r1)
        np.testing.assert_array_equal(d0, d1)
        for a, b, done in zip(i0, i1, d0):
            assert a.get("outcome") == b.get("outcome") and a.get("TimeLimit.truncated") == b.get("TimeLimit.truncated")
            if done:
                np.testing.assert_array_equal(a["terminal_observation"], b["terminal_observation"])
                ends += 1
    for venv in venvs:
        venv.close()
    assert ends >= 3 * k


def test_workers_end_when_the_main_process_dies(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    code = (
        "import sys, time\n"
        "from mabench.training import TrainConfig, make_vec_env\n"
        f"venv = make_vec_env(TrainConfig(agent='ppo', scenario='intersection-easy', envs=2, out={str(tmp_path)!r}))\n"
        "venv.reset()\n"
        "print(' '.join(str(c.process.pid) for c in venv.copies), flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        with open(f"/proc/{pid}/stat") as fh:  # a zombie (exited, not yet reaped by init) is gone
            return fh.read().split(")")[-1].split()[0] != "Z"

    deadline = time.time() + 15
    while time.time() < deadline and any(alive(p) for p in pids):
        time.sleep(0.2)
    assert not any(alive(p) for p in pids)
