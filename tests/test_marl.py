"""The multi-agent track: per-car outcomes, collision attribution, joint metrics, marl cells."""

import json

import numpy as np
import pytest

import mabench
from mabench.errors import MabenchError
from mabench.evaluation.leaderboard import build, run_suite
from mabench.evaluation.marl import joint_stats
from mabench.evaluation.runner import RESULT_OUTCOMES
from mabench.evaluation.suites import SUITES, Suite, SuiteAgent, parse_cell, same_cell


def teleport(env, agent, position, heading=0.0, speed=5.0):
    vehicle = env.vehicles[agent]
    vehicle.position = np.asarray(position, dtype=float)
    vehicle.heading, vehicle.speed = heading, speed
    return vehicle


def zero(env):
    return env.step({a: np.zeros(2) for a in env.agents})


@pytest.fixture
def quiet_intersection():
    env = mabench.make("intersection-easy", controlled_vehicles=4, initial_vehicle_count=0, spawn_probability=0.0)
    env.reset(seed=3)
    return env


def test_two_controlled_cars_crash_the_others_go_on(quiet_intersection):
    env = quiet_intersection
    target = env.vehicles["agent_2"]
    teleport(env, "agent_1", target.position + [1.0, 0.0], heading=target.heading)
    _, _, terms, _, infos = zero(env)
    assert infos["agent_1"]["outcome"] == infos["agent_2"]["outcome"] == "collision"
    assert infos["agent_1"]["collided_with"] == "agent_2" and infos["agent_2"]["collided_with"] == "agent_1"
    assert terms["agent_1"] and terms["agent_2"]
    assert env.agents == ["ego", "agent_3"]  # the others drive on
    assert "outcome" not in infos["ego"] and "outcome" not in infos["agent_3"]
    # a later car that runs into a controlled car's wreck is attributed to that car
    wreck = env.vehicles["agent_1"]
    teleport(env, "agent_3", wreck.position + [0.5, 0.5], heading=wreck.heading)
    _, _, _, _, infos = zero(env)
    assert infos["agent_3"]["collided_with"] in ("agent_1", "agent_2")
    assert env.agents == ["ego"]


def test_collision_with_traffic_is_attributed_to_traffic():
    env = mabench.make("intersection-hard", controlled_vehicles=2)
    env.reset(seed=5)
    others = [v for v in env.world.road.vehicles if v not in env.vehicles.values()]
    assert others
    teleport(env, "ego", others[0].position + [0.5, 0.0], heading=others[0].heading)
    _, _, _, _, infos = zero(env)
    assert infos["ego"]["outcome"] == "collision" and infos["ego"]["collided_with"] == "traffic"
    assert "agent_1" in env.agents


def test_collision_with_the_ramp_obstacle_is_an_obstacle():
    env = mabench.make("merge-easy", highway_vehicles=0)
    env.reset(seed=0)
    obstacle = env.world.road.objects[0]
    teleport(env, "ego", obstacle.position + [-0.5, 0.0])
    _, _, _, _, infos = zero(env)
    assert infos["ego"]["outcome"] == "collision" and infos["ego"]["collided_with"] == "obstacle"


def car(outcome, steps=50, speed=8.0, hit=None):
    c = {"outcome": outcome, "steps": steps, "return": 0.0, "speed": speed}
    if hit:
        c["collided_with"] = hit
    return c


def test_joint_metrics_on_hand_made_records():
    records = [
        {"seed": 0, "outcome": "success", "agents": {"ego": car("success", 80), "agent_1": car("success", 60)}},
        {
            "seed": 1,
            "outcome": "collision",
            "agents": {"ego": car("collision", hit="agent_1"), "agent_1": car("collision", hit="ego")},
        },
        {
            "seed": 2,
            "outcome": "timeout",
            "agents": {"ego": car("timeout", 130, 0.2), "agent_1": car("timeout", 130, 0.0)},
        },
        {
            "seed": 3,
            "outcome": "success",
            "agents": {"ego": car("success", 100), "agent_1": car("collision", hit="traffic")},
        },
        {
            "seed": 4,
            "outcome": "timeout",
            "agents": {"ego": car("timeout", 130, 6.0), "agent_1": car("timeout", 130, 0.0)},
        },
    ]
    j = joint_stats(records, RESULT_OUTCOMES)
    assert j["episodes"] == 5 and j["cars"] == 10 and j["controlled_vehicles"] == 2
    assert j["all_success"]["count"] == 1 and j["all_success"]["rate"] == pytest.approx(0.2)
    assert j["any_collision"]["count"] == 2
    assert j["deadlock"]["count"] == 1  # seed 4: one of the two timed-out cars still moves
    assert j["pooled"]["counts"]["success"] == 3 and j["pooled"]["counts"]["timeout"] == 4
    by = j["collisions"]["by_partner"]
    assert (by["controlled"]["count"], by["traffic"]["count"], by["obstacle"]["count"]) == (2, 1, 0)
    assert j["collisions"]["controlled_episodes"]["count"] == 1
    assert j["time_to_success_s"]["mean"] == pytest.approx((80 + 60 + 100) / 30)
    lo, hi = j["all_success"]["ci95"]
    assert 0 < lo < 0.2 < hi < 1
    assert joint_stats([{"seed": 0, "outcome": "success"}], RESULT_OUTCOMES) is None


def test_run_records_every_controlled_car(tmp_path):
    from mabench.cli import main

    out = tmp_path / "k.json"
    assert (
        main(
            [
                "run",
                "--agent",
                "lane_follow",
                "--scenario",
                "intersection-hard",
                "--episodes",
                "2",
                "--controlled-vehicles",
                "4",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    for record in result["records"]:
        assert set(record["agents"]) == {"ego", "agent_1", "agent_2", "agent_3"}
        assert record["agents"]["ego"]["outcome"] == record["outcome"]
        for c in record["agents"].values():
            assert c["outcome"] in RESULT_OUTCOMES
            assert (c["outcome"] == "collision") == ("collided_with" in c)
    assert result["joint"]["cars"] == 8 and result["joint"]["episodes"] == 2


def test_parse_cell():
    assert parse_cell("intersection-hard@4") == ("intersection-hard", 4, {})
    assert parse_cell("merge-paper") == ("merge-paper", 1, {})
    assert parse_cell("intersection-hard@2[spawn_probability=0.3,initial_vehicle_count=5]") == (
        "intersection-hard",
        2,
        {"spawn_probability": 0.3, "initial_vehicle_count": 5},
    )
    with pytest.raises(MabenchError, match="key=value"):
        parse_cell("merge-hard[oops]")
    with pytest.raises(MabenchError, match="positive integer"):
        parse_cell("merge-hard@x")


def test_a_cell_id_with_a_tuple_option_parses_back():
    """A value with commas (a tuple) is written in parentheses and does not split the options."""
    from mabench.options import cell_id

    for options in ({"a": (1.0, 0.5), "b": 2}, {"a": (0.3,)}, {"spawn_probability": 0.45, "b": "x"}):
        cell = cell_id("intersection-hard", 2, options)
        assert parse_cell(cell) == ("intersection-hard", 2, options), cell
    assert cell_id("x", 1, {"levels": (1.0, 0.7)}) == "x[levels=(1.0,0.7)]"
    assert same_cell("x[levels=(1,0.5),b=2]", "x[b=2,levels=(1.0,0.5)]")
    assert not same_cell("x[levels=(1,0.5)]", "x[levels=(1,0.4)]")


def test_a_training_cell_is_the_same_cell_with_its_options_in_any_order():
    """The board's in-distribution test: a checkpoint's ``trained_on`` against a suite's cell id."""
    assert same_cell("x@2[a=1,b=0.5]", "x@2[b=0.5,a=1.0]")
    assert not same_cell("x@2[a=1,b=0.5]", "x[a=1,b=0.5]")
    assert not same_cell("x[a=1]", "x[a=2]") and not same_cell("x[a=1]", "x") and not same_cell("x", "y")
    assert same_cell("x[oops]", "x[oops]") and not same_cell("x[oops]", "x")  # ids that do not parse: as text


def test_a_cell_that_spells_out_the_defaults_is_its_training_cell():
    """A cell whose options only repeat the scenario's defaults (the robustness suite's noise 0, the
    sweep's p = 0.6 preset) is in-distribution for a row trained on the plain scenario."""
    from mabench.evaluation import leaderboard as lb
    from mabench.evaluation.suites import same_setting

    assert same_setting("intersection-hard[observation_noise=0.0]", "intersection-hard")
    assert same_setting("intersection-hard[spawn_probability=0.6,initial_vehicle_count=10]", "intersection-hard")
    assert not same_setting("intersection-hard[observation_noise=0.05]", "intersection-hard")
    assert not same_setting("intersection-hard@2", "intersection-hard")
    assert not same_setting("merge-hard", "intersection-hard")
    assert not same_setting("intersection-hard[bogus=1]", "intersection-hard") and not same_setting("x[a=1]", "x")
    row = SuiteAgent("mpc_rl", "MPC-RL", trained_on="intersection-hard")
    cells = ("intersection-hard[observation_noise=0.0]", "intersection-hard[observation_noise=0.05]")
    board = lb.build(Suite("t", (row,), cells, episodes=1), [])
    assert [c["transfer"] for c in board["cells"]] == ["in-distribution", "zero-shot"]


def test_marl_suite_and_its_ci_cells():
    marl = SUITES["marl"]
    assert marl.cells == ("intersection-easy@4", "intersection-moderate@4", "intersection-hard@4", "merge-hard@3")
    assert marl.episodes == 500 and marl.base_seed >= SUITES["paper"].base_seed + SUITES["paper"].episodes
    assert {a.name for a in marl.agents} >= {"mpc", "mpc_plus", "mpc_rl", "ppo"}
    assert {"intersection-hard@4", "merge-hard@3"} <= set(SUITES["ci"].cells)


def test_marl_board_has_joint_cells_and_episode_level_tests(tmp_path):
    suite = Suite(
        "tiny", (SuiteAgent("lane_follow", "LF"), SuiteAgent("idle", "Idle")), ("merge-hard", "merge-hard@3"), 2
    )
    board = run_suite(suite, str(tmp_path), workers=1, progress=False)
    cells = {(c["agent"], c["scenario"]): c for c in board["cells"]}
    assert cells[("LF", "merge-hard")]["joint"] is None and cells[("LF", "merge-hard@3")]["controlled_vehicles"] == 3
    assert cells[("Idle", "merge-hard@3")]["joint"]["cars"] == 6
    metrics = {(r["scope"], r["metric"]) for r in board["comparisons"]}
    assert ("merge-hard@3", "all_success") in metrics and ("merge-hard", "all_success") not in metrics
    assert not any(
        r["scope"].startswith("merge (pooled)") and r["metric"] == "all_success" for r in board["comparisons"]
    )
    assert (tmp_path / "tiny_joint.png").exists()
    assert "every car succeeds" in (tmp_path / "tiny.md").read_text()
    # the board is a function of its records
    records = [json.loads(line) for line in (tmp_path / "tiny.episodes.jsonl").read_text().splitlines()]
    assert build(suite, records[::-1])["cells"] == board["cells"]


def test_agents_subset_refuses_to_overwrite_and_resume_keeps_other_rows(tmp_path):
    suite = Suite("sub", (SuiteAgent("lane_follow", "LF"), SuiteAgent("idle", "Idle")), ("merge-easy",), 2)
    run_suite(suite, str(tmp_path), workers=1, progress=False, agents=["idle"])
    path = tmp_path / "sub.episodes.jsonl"
    assert {json.loads(x)["agent"] for x in path.read_text().splitlines()} == {"Idle"}
    with pytest.raises(MabenchError, match="--resume"):
        run_suite(suite, str(tmp_path), workers=1, progress=False, agents=["lane_follow"])
    # a kill that cut the last line: the resume rewrites the file, so later records are not lost
    path.write_text(path.read_text() + '{"agent": "LF", "scen')
    board = run_suite(suite, str(tmp_path), workers=1, progress=False, agents=["lane_follow"], resume=True)
    lines = path.read_text().splitlines()
    assert len(lines) == 4 and all(json.loads(x) for x in lines)
    assert board["complete"]
    with pytest.raises(MabenchError, match="in suite"):
        run_suite(suite, str(tmp_path), workers=1, progress=False, agents=["mpc"], resume=True)


def test_controlled_vehicles_is_not_a_cell_option():
    with pytest.raises(MabenchError, match="@<k>"):
        parse_cell("merge-hard[controlled_vehicles=3]")


def test_a_deadlock_is_two_or_more_cars_timed_out_below_1_m_s():
    def flags(*cars):
        return joint_stats(
            [{"seed": 0, "outcome": "timeout", "agents": {f"agent_{i}": c for i, c in enumerate(cars)}}],
            RESULT_OUTCOMES,
        )["deadlock"]["count"]

    assert flags(car("timeout", 130, 0.7), car("timeout", 130, 0.0)) == 1  # both below 1 m/s
    assert flags(car("timeout", 130, 1.2), car("timeout", 130, 0.0)) == 0  # one still rolls
    assert flags(car("timeout", 130, 0.0), car("timeout", 130, 0.0), car("success", 90)) == 1  # two of three


def test_a_crash_by_impact_into_the_ramp_obstacle_names_the_obstacle():
    """At 40 m/s agent_1 reaches the end-of-ramp obstacle within one physics frame: highway-env marks
    only the car (its *impact*), and the partner was recorded as "unknown" (marl board: 34 such
    collisions, all "obstacle" when replayed)."""
    from mabench.evaluation.episode import EpisodeRunner, RunSpec

    record = EpisodeRunner(RunSpec("ppo", "merge-hard", controlled_vehicles=3)).episode(20027)
    assert record["agents"]["agent_1"]["outcome"] == "collision"
    assert record["agents"]["agent_1"]["collided_with"] == "obstacle"


def test_the_collision_partner_is_the_party_touched_not_an_older_wreck_nearby():
    """highway-env's crash marks stay set, so the nearest marked party can be an older wreck: seed 1
    blamed agent_1's wreck 3.9 m away for agent_3's crash with the ego, seed 48 a crashed traffic car
    for agent_3's crash into agent_1's wreck."""
    expected = {1: {"ego": "agent_3", "agent_3": "ego"}, 48: {"agent_3": "agent_1"}}
    for seed, pairs in expected.items():
        env = mabench.make("intersection-hard", controlled_vehicles=4)
        obs, _ = env.reset(seed=seed)
        agents = {
            a: mabench.make_agent("lane_follow", env.observation_space(a), env.action_space(a))
            for a in env.possible_agents
        }
        while env.agents:
            obs, *_ = env.step({a: agents[a].act(obs[a]) for a in env.agents})
        assert {a: env.collided_with.get(a) for a in pairs} == pairs, seed


def test_a_reversing_car_that_times_out_is_not_standing():
    """A deadlock counts cars that time out standing (|speed| < 1 m/s): a PPO car backing up at
    3 m/s is not one (``speed < 1`` counted it)."""
    from mabench.evaluation.marl import episode_flags

    cars = {"ego": {"outcome": "timeout", "speed": -3.26}, "agent_1": {"outcome": "timeout", "speed": 0.2}}
    assert not episode_flags({"agents": cars})["deadlock"]
    cars["ego"]["speed"] = -0.4
    assert episode_flags({"agents": cars})["deadlock"]
