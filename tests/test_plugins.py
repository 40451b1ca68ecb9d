"""A third-party agent's protocol mistakes: one clear error before any episode, or an ``error``
record per episode (the run goes on); the result names the agent's package."""

import json
import textwrap

import pytest

import mabench
from mabench import registry
from mabench.cli import main
from mabench.errors import MabenchError
from mabench.evaluation.runner import RunSpec, run_episodes

AGENTS = '''
import numpy as np


class Good:
    def reset(self, agent_id, seed=None):
        pass

    def act(self, observation):
        return np.array([0.0, 0.0])


class NoReset:
    def act(self, observation):
        return np.array([0.0, 0.0])


class OldReset(Good):
    def reset(self, agent_id):  # no seed
        pass


class ActTakesTwo(Good):
    def act(self, observation, info):
        return np.array([0.0, 0.0])


class FailsAfterSeed0(Good):
    def reset(self, agent_id, seed=None):
        if seed:
            raise RuntimeError("cannot load map cache")


class Words(Good):
    def act(self, observation):
        return ["fast", "left"]


def good(obs_space, act_space, **options):
    """Does nothing."""
    return Good()


def none(obs_space, act_space, **options):
    return None


def no_reset(obs_space, act_space, **options):
    return NoReset()


def old_reset(obs_space, act_space, **options):
    return OldReset()


def act_takes_two(obs_space, act_space, **options):
    return ActTakesTwo()


def fails_after_seed0(obs_space, act_space, **options):
    return FailsAfterSeed0()


def words(obs_space, act_space, **options):
    return Words()


class Exits(Good):
    def act(self, observation):
        raise SystemExit(3)


def exits(obs_space, act_space, **options):
    return Exits()


class NanLater(Good):
    def reset(self, agent_id, seed=None):
        self.steps = 0

    def act(self, observation):
        self.steps += 1
        return np.array([0.0, np.nan if self.steps > 3 else 0.0])


def nan_later(obs_space, act_space, **options):
    return NanLater()


class Unseeded(Good):
    def act(self, observation):
        return np.array([np.random.default_rng().uniform(-1, 1), 0.0])


def unseeded(obs_space, act_space, **options):
    return Unseeded()


def missing_weights(obs_space, act_space, **options):
    with open("weights/no-such-policy.pt", "rb"):
        pass


def buggy(obs_space, act_space, **options):
    return len(options.get("layers"))


not_callable = 42


def no_args():
    return Good()


def needs_checkpoint(obs_space, act_space, *, checkpoint):
    return Good()
'''

NAMES = (
    "good",
    "none",
    "no_reset",
    "old_reset",
    "act_takes_two",
    "fails_after_seed0",
    "words",
    "not_callable",
    "no_args",
    "needs_checkpoint",
    "exits",
    "nan_later",
    "unseeded",
    "missing_weights",
    "buggy",
)


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    (tmp_path / "walk_agents.py").write_text(textwrap.dedent(AGENTS))
    monkeypatch.syspath_prepend(str(tmp_path))
    builtin = registry.agent_specs()
    extra = {f"walk_{n}": registry.AgentSpec(f"walk_{n}", f"walk_agents:{n}", "walk-agent") for n in NAMES}
    monkeypatch.setattr(registry, "agent_specs", lambda: {**builtin, **extra})
    return tmp_path


def make(name):
    env = mabench.make("merge-easy")
    return mabench.make_agent(name, env.observation_space("ego"), env.action_space("ego"))


@pytest.mark.parametrize(
    "name, message",
    [
        ("walk_none", "its factory returned 'NoneType', which has no reset() and no act()"),
        ("walk_no_reset", "its factory returned 'NoReset', which has no reset();"),
        ("walk_old_reset", "its reset(agent_id) cannot be called as reset(agent_id, seed=None)"),
        ("walk_act_takes_two", "its act(observation, info) cannot be called as act(observation)"),
    ],
)
def test_a_protocol_mistake_is_refused_when_the_agent_is_made(plugins, name, message):
    with pytest.raises(MabenchError) as err:
        make(name)
    assert message in str(
        err.value
    ) and "expected an object with reset(agent_id, seed=None) and act(observation)" in str(err.value)
    make("walk_good")  # the protocol as documented passes


@pytest.mark.parametrize(
    "name, message",
    [
        ("walk_not_callable", "'walk_agents:not_callable' is a int, not a factory; expected a callable factory("),
        ("walk_no_args", "its factory no_args() cannot be called as factory(observation_space, action_space, **"),
    ],
)
def test_a_factory_that_is_not_one_is_refused(plugins, name, message):
    with pytest.raises(MabenchError) as info:
        make(name)
    assert message in str(info.value)


def test_a_protocol_mistake_stops_mabench_run_before_any_episode(plugins, capsys):
    out = plugins / "r.json"
    code = main(["run", "--agent", "walk_old_reset", "--scenario", "merge-easy", "--episodes", "2", "--out", str(out)])
    assert code == 2 and not out.exists() and not (plugins / "r.episodes.jsonl").exists()
    err = capsys.readouterr().err
    assert "cannot be called as reset(agent_id, seed=None)" in err and "Traceback" not in err


def test_a_raising_reset_is_an_error_record_and_the_run_goes_on(plugins, capsys):
    spec = RunSpec(
        agent="walk_fails_after_seed0", scenario="merge-easy", episodes=2, scenario_options={"episode_steps": 5}
    )
    records, interrupted = run_episodes(spec, workers=1, progress=False)
    assert not interrupted and [r["outcome"] for r in records] == ["timeout", "error"]
    assert records[1]["error"] == "'ego''s reset: RuntimeError: cannot load map cache"
    assert "cannot load map cache" in records[1]["traceback"]
    out = plugins / "r.json"
    argv = ["run", "--agent", "walk_fails_after_seed0", "--scenario", "merge-easy", "--episodes", "2"]
    argv += ["--scenario-option", "episode_steps=5", "--out", str(out), "--no-progress"]
    assert main(argv) == 1
    result = json.loads(out.read_text())
    assert result["counts"]["error"] == 1 and result["counts"]["timeout"] == 1
    assert result["agent_package"] == "walk-agent"  # not installed: its name without a version


def test_check_agent_says_what_a_wrong_action_was(plugins):
    from mabench.testing import check_agent

    with pytest.raises(AssertionError, match=r"act returned \['fast', 'left'\]; expected 2 numbers"):
        check_agent("walk_words", "merge-easy", episodes=1)


def test_a_stream_without_episodes_does_not_block_the_next_run(plugins):
    out = plugins / "r.json"
    stream = plugins / "r.episodes.jsonl"
    stream.write_text(json.dumps({"format": "mabench.run-episodes/1"}) + "\n")  # what a run that failed at once left
    argv = ["run", "--agent", "walk_good", "--scenario", "merge-easy", "--episodes", "1"]
    argv += ["--scenario-option", "episode_steps=3", "--out", str(out), "--no-progress"]
    assert main(argv) == 0 and out.exists() and not stream.exists()
    stream.write_text(json.dumps({"format": "mabench.run-episodes/1"}) + '\n{"seed": 0}\n')
    assert main(argv) == 2 and stream.exists()  # a stream with an episode is kept: --resume or delete it


def test_builtin_agents_record_mabench_as_their_package():
    assert registry.agent_spec("mpc").package == f"mabench {mabench.__version__}"


def test_a_plugin_module_that_raises_on_import_is_reported_not_raised(tmp_path, monkeypatch):
    (tmp_path / "walk_broken.py").write_text("import numpy\nnumpy.no_such_thing\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(MabenchError, match="module 'walk_broken' raised AttributeError"):
        registry._load("walk_broken:Scenario", "scenario family 'broken'", "walk-broken")


def test_a_factory_with_a_required_option_is_made_when_the_option_is_given(plugins):
    env = mabench.make("merge-easy")
    spaces = env.observation_space("ego"), env.action_space("ego")
    assert mabench.make_agent("walk_needs_checkpoint", *spaces, checkpoint="mine.json").act({}) is not None
    with pytest.raises(MabenchError, match="checkpoint"):  # not given: the factory's own TypeError, named
        mabench.make_agent("walk_needs_checkpoint", *spaces)


def test_a_factory_that_fails_is_one_clear_error_that_says_where(plugins, capsys):
    """Any exception of a plugin's factory (a missing weights file, its own bug) is a one-line error
    naming the exception and the plugin's line, not a traceback."""
    with pytest.raises(MabenchError, match=r"could not be built: FileNotFoundError: .*raised at .*walk_agents.py:\d+"):
        make("walk_missing_weights")
    with pytest.raises(
        MabenchError, match=r"'walk_buggy': object of type 'NoneType' has no len\(\) \(raised at .*walk_agents"
    ):
        make("walk_buggy")
    argv = ["run", "--agent", "walk_missing_weights", "--scenario", "merge-easy", "--episodes", "1", "--no-progress"]
    assert main([*argv, "--out", str(plugins / "r.json")]) == 2
    err = capsys.readouterr().err
    assert "FileNotFoundError" in err and "Traceback" not in err


def test_sys_exit_in_act_is_an_error_episode_not_a_silent_end(plugins, capsys):
    out = plugins / "r.json"
    argv = ["run", "--agent", "walk_exits", "--scenario", "merge-easy", "--episodes", "2", "--no-progress"]
    assert main([*argv, "--out", str(out)]) == 1
    result = json.loads(out.read_text())
    assert result["counts"]["error"] == 2 and "SystemExit(3)" in capsys.readouterr().err


def test_error_episodes_stay_out_of_the_mean_return(plugins):
    from mabench.evaluation.runner import summarise

    spec = RunSpec(
        agent="walk_fails_after_seed0", scenario="merge-easy", episodes=3, scenario_options={"episode_steps": 5}
    )
    records, _ = run_episodes(spec, workers=1, progress=False)
    assert [r["outcome"] for r in records] == ["timeout", "error", "error"]
    assert summarise(spec, records)["mean_return"] == records[0]["return"]


def test_a_broken_plugin_does_not_break_list_agents(plugins, monkeypatch):
    extra = {**registry.agent_specs(), "walk_gone": registry.AgentSpec("walk_gone", "walk_no_module:x", "walk-gone")}
    monkeypatch.setattr(registry, "agent_specs", lambda: extra)
    listed = mabench.list_agents()
    assert listed["walk_gone"].startswith("(cannot load:") and listed["walk_good"] == "Does nothing."


def test_a_plugin_named_like_a_builtin_is_reported(monkeypatch, capsys):
    """The built-in wins a name clash; the shadowed plugin is named by `mabench list` and when run."""
    from importlib.metadata import EntryPoint

    real = registry._agent_entry_points()
    shadow = (EntryPoint(name="idle", value="walk_agents:good", group=registry.AGENT_GROUP), "shadow-agents")
    monkeypatch.setattr(registry, "_agent_entry_points", lambda: [*real, shadow])
    assert registry.agent_name_clashes() == {"idle": ["shadow-agents"]}
    assert main(["list"]) == 0
    assert "agent 'idle' is also registered by shadow-agents, which is ignored" in capsys.readouterr().out
    monkeypatch.setattr(mabench, "_WARNED_CLASHES", set())
    with pytest.warns(UserWarning, match="registered by mabench and by shadow-agents: mabench's is used"):
        make("idle")


def test_render_keeps_the_frames_of_an_episode_that_ends_with_an_error(plugins, capsys):
    out = plugins / "e.gif"
    argv = ["render", "--agent", "walk_nan_later", "--scenario", "merge-easy", "--seed", "1", "--out", str(out)]
    assert main(argv) == 1 and out.stat().st_size > 0  # drawn up to the failing step, and an agent's error: 1
    err = capsys.readouterr().err
    assert "up to step 3" in err and "expected finite values" in err and "Traceback" not in err


def test_check_agent_says_where_two_runs_of_the_same_seeds_differ(plugins):
    from mabench.testing import check_agent

    with pytest.raises(AssertionError, match=r"same seeds must give the same actions \(seeds 0\.\.0.*\): action 0 of"):
        check_agent("walk_unseeded", "merge-easy", episodes=1)


def test_check_observation_says_how_far_apart_the_route_points_are():
    from mabench.testing import check_observation

    env = mabench.make("merge-easy")
    obs, _ = env.reset(seed=0)
    bad = {k: v.copy() for k, v in obs["ego"].items()}
    bad["route"][:, :2] *= 2.0  # 2 m apart
    with pytest.raises(AssertionError, match=r"at most 1 m apart, got 2\.000 m"):
        check_observation(env, "ego", bad)
