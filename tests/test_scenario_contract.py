"""A third-party scenario's contract mistakes: each is one clear MabenchError (when the class is
discovered, when it resets, or in the episode's record), never a traceback of every command."""

import numpy as np
import pytest

from mabench import registry
from mabench.errors import MabenchError
from mabench.evaluation.episode import EpisodeRunner, RunSpec
from mabench.scenarios.base import Scenario
from mabench.scenarios.merge import MergeScenario


class Renamed(MergeScenario):
    family = "merge_x"


class ListDensities(MergeScenario):
    densities = ["easy", "hard"]


class NoSuccess(Scenario):
    family = "no_success"
    world_class = MergeScenario.world_class

    def _populate(self):
        return []


@pytest.mark.parametrize(
    "cls, name, message",
    [
        (Renamed, "merge_y", "its family is 'merge_x' but it is registered as 'merge_y': set family = 'merge_y'"),
        (ListDensities, "merge", "densities must be a non-empty {density: {option: value}} dict, got ['easy', 'hard']"),
        (NoSuccess, "no_success", "it must define _has_succeeded(self, agent, vehicle)"),
        (dict, "plain", "is <class 'dict'>; expected a subclass of mabench.scenarios.Scenario"),
    ],
)
def test_a_class_that_breaks_the_contract_is_a_broken_plugin(cls, name, message):
    with pytest.raises(MabenchError, match="scenario family") as info:
        registry._check_scenario_class(cls, name, f"pkg:{getattr(cls, '__name__', cls)}", "pkg")
    assert message in str(info.value)


def test_the_builtin_scenarios_keep_the_contract():
    assert registry.scenario_plugin_errors() == {}
    assert all(registry.scenario_spec(s).load().contract_problem(registry.scenario_spec(s).family) is None
               for s in registry.scenario_specs())  # fmt: skip


def test_an_entry_point_without_a_colon_or_with_a_misspelt_attribute_says_what_was_expected():
    with pytest.raises(MabenchError, match="expected 'module:attribute'"):
        registry._load("mabench.scenarios.merge.MergeScenario", "scenario family 'm'", "pkg")
    with pytest.raises(MabenchError, match="did you mean 'mabench.scenarios.merge:MergeScenario'"):
        registry._load("mabench.scenarios.merge:MergeScenaro", "scenario family 'm'", "pkg")


def test_an_id_of_a_family_that_failed_to_load_says_why(monkeypatch):
    monkeypatch.setattr(registry, "scenario_plugin_errors", lambda: {"roundabout": "scenario family 'roundabout' ..."})
    with pytest.raises(MabenchError, match="'roundabout-easy' is not available: scenario family 'roundabout'"):
        registry.scenario_spec("roundabout-easy")


class Populates(MergeScenario):
    returned = None

    def _populate(self):
        pairs = super()._populate()
        return {"none": None, "one": pairs[0], "swapped": [(r, v) for v, r in pairs], "fewer": pairs[:1]}[self.returned]


@pytest.mark.parametrize(
    "returned, k, message",
    [
        ("none", 1, "must return a list of (Vehicle, Route) pairs, one per agent (the ego first); got NoneType"),
        ("one", 1, "item 0 is Vehicle, not a (Vehicle, Route) pair"),  # the ego's pair itself, unwrapped
        ("swapped", 1, "item 0 is (Route, "),
        ("fewer", 3, "3 with controlled_vehicles=3; got 1; if it can place only 1, set max_controlled_vehicles = 1"),
    ],
)
def test_populate_returning_the_wrong_thing_is_one_clear_error(monkeypatch, returned, k, message):
    monkeypatch.setattr(Populates, "returned", returned)
    env = Populates("hard", controlled_vehicles=k)
    with pytest.raises(MabenchError) as info:
        env.reset(seed=0)
    assert message in str(info.value)


class StepFails(MergeScenario):
    def _after_step(self):
        if self.t == 3:
            raise ValueError("lane index out of range")
        return super()._after_step()


class WrongObservation(MergeScenario):
    def _observe_one(self, agent, vehicle, others):
        obs = super()._observe_one(agent, vehicle, others)
        return {**obs, "features": obs["features"][:80]}


def _runner(monkeypatch, cls):
    monkeypatch.setattr(registry.ScenarioSpec, "load", lambda self: cls)
    return EpisodeRunner(RunSpec("lane_follow", "merge-easy", 1))


def test_a_scenario_that_raises_in_step_is_a_scenario_error_record_not_an_agent_error(monkeypatch):
    record = _runner(monkeypatch, StepFails).episode(0)
    assert record["outcome"] == "error" and record["steps"] == 3
    assert record["error"] == "scenario error: StepFails.step raised ValueError: lane index out of range"


def test_an_observation_off_its_space_is_refused_at_the_first_reset(monkeypatch):
    with pytest.raises(MabenchError, match=r"features has shape \(80,\) and dtype float32, expected \(86,\)"):
        _runner(monkeypatch, WrongObservation).episode(0)
    assert np.all(np.isfinite(_runner(monkeypatch, MergeScenario).episode(0)["return"]))


def test_swapped_flags_say_what_the_name_is():
    with pytest.raises(MabenchError, match=r"\('mpc' is an agent.\)"):
        registry.scenario_spec("mpc")
    with pytest.raises(MabenchError, match=r"\('merge-hard' is a scenario.\)"):
        registry.agent_spec("merge-hard")
