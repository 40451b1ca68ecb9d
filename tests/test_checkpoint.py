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
    layers = [
        (rng.normal(size=(16, 86)).astype(np.float32), rng.normal(size=16).astype(np.float32)),
        (rng.normal(size=(out, 16)).astype(np.float32), rng.normal(size=out).astype(np.float32)),
    ]
    meta = {
        "agent": "ppo",
        "observation_space": space_meta(_obs_space()["features"]),
        "action_space": space_meta(action_space),
    }
    return export_actor(layers, str(tmp_path / "policy"), meta), layers


def test_round_trip_keeps_actions(tmp_path):
    path, layers = _export(tmp_path)
    actor = load_actor(path, _obs_space()["features"], PPO_ACTION_SPACE)
    x = np.random.default_rng(1).uniform(-1, 1, size=86).astype(np.float32)
    w = [(a.astype(np.float64), b.astype(np.float64)) for a, b in layers]  # the actor computes in float64
    expected = np.clip(np.tanh(x.astype(np.float64) @ w[0][0].T + w[0][1]) @ w[1][0].T + w[1][1], -1, 1)
    np.testing.assert_allclose(actor(x), expected, rtol=0, atol=1e-12)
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


def test_a_policy_of_the_other_kind_is_refused_by_name():
    ppo = str(mabench.agents.checkpoint.default_checkpoint("ppo")) + ".json"
    rl = str(mabench.agents.checkpoint.default_checkpoint("mpc_rl_plus")) + ".json"
    space = _obs_space()
    with pytest.raises(CheckpointError, match="is an end-to-end PPO policy, trained as 'ppo'.*use ppo"):
        mabench.make_agent("mpc_rl", space, None, checkpoint=ppo)
    with pytest.raises(
        CheckpointError, match="is an MPC-RL policy.*trained as 'mpc_rl_plus'.*use mpc_rl or mpc_rl_plus"
    ):
        mabench.make_agent("ppo", space, None, checkpoint=rl)
    assert mabench.make_agent("mpc_rl", space, None, checkpoint=rl).mpc.avoidance == "plus"  # same kind: its rule


def test_missing_checkpoint_says_how_to_get_one(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_actor(str(tmp_path / "nothing"))
    (tmp_path / "run.json").write_text('{"agent": "ppo", "steps": 10}')  # a training run's run.json
    with pytest.raises(CheckpointError, match="run.json' is not a policy file: expected format .*got None"):
        load_actor(str(tmp_path / "run.json"))


def _export_fields(tmp_path, fields, shapes=None, out=2, agent="ppo", **extra):
    """A checkpoint reading ``fields`` of the intersection's observation (random weights)."""
    from mabench.agents.checkpoint import concat_space

    space = _obs_space()
    dim = sum(int(np.prod(space[f].shape)) for f in fields)
    rng = np.random.default_rng(0)
    layers = [
        (rng.normal(size=(16, dim)).astype(np.float32), rng.normal(size=16).astype(np.float32)),
        (rng.normal(size=(out, 16)).astype(np.float32), rng.normal(size=out).astype(np.float32)),
    ]
    action_space = PPO_ACTION_SPACE if out == 2 else MPC_RL_ACTION_SPACE
    meta = {
        "agent": agent,
        "observation_fields": list(fields),
        "observation_field_shapes": shapes or {f: list(space[f].shape) for f in fields},
        "observation_space": space_meta(concat_space(space, fields)),
        "action_space": space_meta(action_space),
        **extra,
    }
    return export_actor(layers, str(tmp_path / "policy"), meta), layers


def test_agents_read_the_recorded_fields_in_order(tmp_path):
    path, layers = _export_fields(tmp_path, ["navigation", "features"])
    agent = mabench.make_agent("ppo", _obs_space(), None, checkpoint=path)
    obs, _ = mabench.make("intersection-easy").reset(seed=0)
    x = np.concatenate([obs["ego"]["navigation"], obs["ego"]["features"]]).astype(np.float64)
    w = [(a.astype(np.float64), b.astype(np.float64)) for a, b in layers]
    expected = np.clip(np.tanh(x @ w[0][0].T + w[0][1]) @ w[1][0].T + w[1][1], -1, 1)
    np.testing.assert_allclose(agent.act(obs["ego"]), expected * [5.0, np.pi / 3], rtol=0, atol=1e-11)


def test_a_checkpoint_whose_inputs_the_observation_lacks_is_refused(tmp_path):
    path, _ = _export_fields(tmp_path, ["features", "navigation"])
    without = spaces.Dict({k: v for k, v in _obs_space().spaces.items() if k != "navigation"})
    for name in ("ppo",):
        with pytest.raises(
            CheckpointError,
            match=r"reads the observation fields \[features \[86\], navigation \[10\]\].*navigation \(missing\)",
        ):
            mabench.make_agent(name, without, None, checkpoint=path)
    # a recorded shape the observation does not have
    path, _ = _export_fields(tmp_path, ["features", "navigation"], shapes={"features": [86], "navigation": [8]})
    with pytest.raises(CheckpointError, match=r"navigation \[8\].*has navigation \[10\]"):
        load_actor(path, _obs_space(), PPO_ACTION_SPACE)


def test_a_checkpoint_of_contract_v2_reads_the_first_nine_navigation_values(tmp_path):
    """v3 appended the own speed to ``navigation``; a policy trained on v2's nine values reads those."""
    from mabench.agents.checkpoint import concat_space

    space = _obs_space()
    rng = np.random.default_rng(1)
    layers = [
        (rng.normal(size=(16, 95)).astype(np.float32), rng.normal(size=16).astype(np.float32)),
        (rng.normal(size=(2, 16)).astype(np.float32), rng.normal(size=2).astype(np.float32)),
    ]
    v2 = concat_space(space, ["features", "navigation"], {"navigation": 9})
    assert v2.shape == (95,)
    meta = {
        "agent": "ppo",
        "observation_fields": ["features", "navigation"],
        "observation_field_shapes": {"features": [86], "navigation": [9]},
        "observation_space": space_meta(v2),
        "action_space": space_meta(PPO_ACTION_SPACE),
    }
    path = export_actor(layers, str(tmp_path / "policy"), meta)
    agent = mabench.make_agent("ppo", space, None, checkpoint=path)
    obs, _ = mabench.make("intersection-easy").reset(seed=0)
    assert obs["ego"]["navigation"].shape == (10,)
    x = np.concatenate([obs["ego"]["features"], obs["ego"]["navigation"][:9]]).astype(np.float64)
    np.testing.assert_array_equal(agent.actor.input(obs["ego"]), x.astype(np.float32))
    w = [(a.astype(np.float64), b.astype(np.float64)) for a, b in layers]
    expected = np.clip(np.tanh(x @ w[0][0].T + w[0][1]) @ w[1][0].T + w[1][1], -1, 1)
    np.testing.assert_allclose(agent.act(obs["ego"]), expected * [5.0, np.pi / 3], rtol=0, atol=1e-11)
    # a shape that is no older layout is still refused
    meta["observation_field_shapes"]["navigation"] = [7]
    path = export_actor(layers, str(tmp_path / "policy7"), meta)
    with pytest.raises(CheckpointError, match=r"navigation \[7\]"):
        load_actor(path, space, PPO_ACTION_SPACE)


def test_mpc_rl_refuses_inputs_it_cannot_supply(tmp_path):
    path, _ = _export_fields(
        tmp_path, ["features", "navigation"], out=1, agent="mpc_rl", avoidance="published", v_ref_scaling="speed_limit"
    )
    without = spaces.Dict({k: v for k, v in _obs_space().spaces.items() if k != "navigation"})
    with pytest.raises(CheckpointError, match="navigation"):
        mabench.make_agent("mpc_rl", without, None, checkpoint=path)


def test_mpc_rl_uses_the_checkpoints_rule_and_scaling_unless_told(tmp_path):
    from mabench.agents.learned import v_ref_from_alpha

    path, _ = _export_fields(
        tmp_path, ["features", "navigation"], out=1, agent="mpc_rl", avoidance="published", v_ref_scaling="speed_limit"
    )
    env = mabench.make("merge-easy")
    obs, _ = env.reset(seed=0)
    agent = mabench.make_agent("mpc_rl_plus", env.observation_space("ego"), None, checkpoint=path)
    assert agent.avoidance == agent.mpc.avoidance == "published" and agent.v_ref_scaling == "speed_limit"
    agent.reset("ego", 0)
    agent.act(obs["ego"])
    alpha = float(agent.actor(agent.actor.input(obs["ego"]))[0])
    assert obs["ego"]["route"][0, 3] == 20.0  # the merge road's limit
    assert (
        agent.last_v_ref == pytest.approx(1.5 * 20.0 * (alpha + 1) / 2) == v_ref_from_alpha(alpha, "speed_limit", 20.0)
    )
    told = mabench.make_agent("mpc_rl", env.observation_space("ego"), None, checkpoint=path, avoidance="plus")
    assert told.avoidance == told.mpc.avoidance == "plus"
    with pytest.raises(mabench.MabenchError, match="v_max"):
        mabench.make_agent("mpc_rl", env.observation_space("ego"), None, checkpoint=path, v_max=20.0)


def test_mpc_rl_uses_the_rule_parameters_it_was_trained_with(tmp_path):
    """A checkpoint's MPC is the rule as recorded (``avoidance_options``), not today's defaults;
    a checkpoint without them gets its rule's legacy parameters; another rule gets its defaults."""
    from mabench.agents.checkpoint import LEGACY_AVOIDANCE_OPTIONS
    from mabench.agents.mpc.plus import PlusAvoidance

    space = _obs_space()
    fields = ["features", "navigation"]
    recorded, _ = _export_fields(
        tmp_path,
        fields,
        out=1,
        agent="mpc_rl_plus",
        avoidance="plus",
        v_ref_scaling="speed_limit",
        avoidance_options={"time_gap": 0.45, "levels": [1.0, 0.5]},
    )
    rl = mabench.make_agent("mpc_rl_plus", space, None, checkpoint=recorded)
    assert rl.mpc.collision.time_gap == 0.45 and list(rl.mpc.collision.levels) == [1.0, 0.5]
    assert rl.mpc.collision.horizon == PlusAvoidance().horizon  # unrecorded: the default
    # options added to the rule after the checkpoint recorded it stay off, whatever today's default
    assert (rl.mpc.collision.patience, rl.mpc.collision.defer_decel, rl.mpc.collision.yaw_accel_max) == (0, 0, 0)
    told = mabench.make_agent("mpc_rl_plus", space, None, checkpoint=recorded, avoidance="cautious")
    assert told.avoidance_options == {} and told.mpc.avoidance == "cautious"
    (tmp_path / "legacy").mkdir()
    legacy, _ = _export_fields(
        tmp_path / "legacy", fields, out=1, agent="mpc_rl_plus", avoidance="plus", v_ref_scaling="speed_limit"
    )
    old = mabench.make_agent("mpc_rl_plus", space, None, checkpoint=legacy)
    assert old.mpc.collision.time_gap == LEGACY_AVOIDANCE_OPTIONS["plus"]["time_gap"] == 0.3
    assert PlusAvoidance().time_gap != 0.3  # the default moved on; the shipped policy did not
    assert (old.mpc.collision.patience, old.mpc.collision.defer_decel) == (0, 0)


def test_shipped_checkpoints_record_their_inputs_rule_and_budget():
    from mabench.agents.checkpoint import default_checkpoint

    env = mabench.make("intersection-hard")
    obs, _ = env.reset(seed=0)
    for name in ("ppo", "mpc_rl", "mpc_rl_plus"):
        meta = json.loads(open(default_checkpoint(name) + ".json").read())
        assert meta["agent"] == name and meta["observation_fields"] == ["features", "navigation"]
        assert meta["scenario"] == "intersection-hard" and meta["steps"] >= 1_000_000
    for name, rule in (("mpc_rl", "published"), ("mpc_rl_plus", "plus")):
        rl = mabench.make_agent(name, env.observation_space("ego"), env.action_space("ego"))
        assert rl.avoidance == rule and rl.v_ref_scaling == "speed_limit"
        if rule == "plus":  # trained with the rule's 0.3 s time gap, recorded in full
            assert meta["avoidance_options"]["time_gap"] == rl.mpc.collision.time_gap == 0.3
        assert rl.mpc.controller.cold_start_jump is None  # trained before the solver's cold starts: none
        rl.reset("ego", 0)
        rl.act(obs["ego"])
        assert 0.0 <= rl.last_v_ref <= 1.5 * 10.0  # 1.5 x the intersection's limit at most


def test_legacy_checkpoints_act_as_before(tmp_path):
    """A checkpoint without the recorded fields (v1) reads features only, MPC-RL with the
    'cautious' rule and v_ref = 15 (alpha + 1) / 2, whatever the road's limit."""
    path, layers = _export_fields(tmp_path, ["features"], out=1, agent="mpc_rl")
    meta = json.loads(open(path).read())
    for key in ("observation_fields", "observation_field_shapes", "avoidance", "v_ref_scaling"):
        meta.pop(key, None)
    with open(path, "w") as fh:
        json.dump(meta, fh)
    env = mabench.make("merge-easy")
    obs, _ = env.reset(seed=0)
    o = obs["ego"]
    rl = mabench.make_agent("mpc_rl", env.observation_space("ego"), env.action_space("ego"), checkpoint=path)
    assert (
        rl.observation_fields == ["features"]
        and rl.avoidance == rl.mpc.avoidance == "cautious"
        and rl.v_ref_scaling == "v_max"
    )
    rl.reset("ego", 0)
    rl.act(o)
    assert rl.last_v_ref == pytest.approx(15.0 * (float(rl.actor(o["features"])[0]) + 1) / 2)


def test_a_learned_agent_without_a_shipped_checkpoint_says_how_to_train_one(tmp_path, monkeypatch):
    from mabench.agents import checkpoint

    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", str(tmp_path))  # as if none were shipped
    for name in checkpoint.LEARNED_AGENTS:
        with pytest.raises(CheckpointError, match=f"mabench train --agent {name} "):
            mabench.make_agent(name, _obs_space(), None)


def test_actor_is_the_plain_mlp_in_a_fixed_order():
    """``MLPActor`` computes tanh layers and a linear head in float64, each sum in index order
    (the same bits on every CPU): equal to NumPy's float64 formulation within rounding, a batch
    row by row, clipped to [-1, 1]."""
    from mabench.agents.checkpoint import MLPActor

    rng = np.random.default_rng(0)
    shapes = [(16, 7), (8, 16), (2, 8)]
    weights = [(rng.normal(size=s).astype(np.float32), rng.normal(size=s[0]).astype(np.float32)) for s in shapes]
    actor = MLPActor(weights, {})
    x = rng.normal(size=(5, 7)).astype(np.float32)
    h = x.astype(np.float64)
    for i, (w, b) in enumerate(weights):
        h = h @ w.astype(np.float64).T + b.astype(np.float64)
        h = np.tanh(h) if i < len(weights) - 1 else h
    expected = np.clip(h, -1.0, 1.0)
    out = actor(x)
    assert out.shape == (5, 2) and out.dtype == np.float64
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
    assert np.array_equal(np.stack([actor(row) for row in x]), out)  # a batch is its rows, bit for bit
    assert (np.abs(out) <= 1.0).all() and (np.abs(expected) == 1.0).any()


@pytest.mark.parametrize("bound", ["low", "high"])
def test_a_checkpoint_trained_on_other_bounds_is_refused(tmp_path, bound):
    path, _ = _export(tmp_path)
    meta_path = path if path.endswith(".json") else path + ".json"
    meta = json.loads(open(meta_path).read())
    meta["observation_space"][bound] = [0.5 * v for v in meta["observation_space"][bound]]  # same shape
    open(meta_path, "w").write(json.dumps(meta))
    with pytest.raises(CheckpointError, match="bounds"):
        load_actor(path, _obs_space()["features"], PPO_ACTION_SPACE)


def test_rule_options_added_after_a_checkpoint_recorded_its_rule_stay_off_and_recorded_ones_are_kept():
    from mabench.agents.checkpoint import ADDED_AVOIDANCE_OPTIONS, LEGACY_AVOIDANCE_OPTIONS, avoidance_options

    off = ADDED_AVOIDANCE_OPTIONS["plus"]
    assert off == {"patience": 0.0, "defer_decel": 0.0, "yaw_accel_max": 0.0, "margin_growth": 0.0, "defer_turns": 0.0}
    recorded = {"time_gap": 0.45, "patience": 1.5, "levels": [1.0, 0.5]}
    assert avoidance_options({"avoidance": "plus", "avoidance_options": recorded}) == {
        **off,
        "time_gap": 0.45,
        "patience": 1.5,  # recorded: kept, not turned off
        "levels": (1.0, 0.5),
    }
    assert avoidance_options({"avoidance": "plus", "avoidance_options": {"time_gap": 0.45}}) == {
        **off,
        "time_gap": 0.45,
    }
    assert avoidance_options({"avoidance": "plus"}) == {**off, **LEGACY_AVOIDANCE_OPTIONS["plus"]}  # none recorded
    assert avoidance_options({"avoidance": "published", "avoidance_options": {"x": [1, 2]}}) == {"x": (1, 2)}


def test_describe_names_the_training_cell_of_a_checkpoint_with_k_cars_or_scenario_options(tmp_path):
    from mabench.agents.checkpoint import describe

    path, _ = _export(tmp_path)
    meta_path = path if path.endswith(".json") else path + ".json"
    meta = json.loads(open(meta_path).read())
    meta["scenario"] = "intersection-easy"

    def described(**extra):
        open(meta_path, "w").write(json.dumps({**meta, **extra}))
        return describe("ppo", {"checkpoint": path})

    plain = described()
    assert plain["scenario"] == "intersection-easy"
    assert not {"trained_on", "controlled_vehicles", "scenario_options"} & set(plain)  # the plain scenario
    assert not {"trained_on", "controlled_vehicles"} & set(described(controlled_vehicles=1, scenario_options={}))
    options = {"spawn_probability": 0.2, "traffic": "published"}
    one = described(scenario_options=options)
    assert one["trained_on"] == "intersection-easy[spawn_probability=0.2,traffic=published]"
    assert one["scenario_options"] == options and "controlled_vehicles" not in one
    four = described(controlled_vehicles=4, scenario_options=options)
    assert four["trained_on"] == "intersection-easy@4[spawn_probability=0.2,traffic=published]"
    assert four["controlled_vehicles"] == 4
