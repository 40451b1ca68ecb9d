"""Runner and CLI: determinism across workers, counts, bad input, errors, plugins."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import mabench
from mabench import registry
from mabench.cli import main
from mabench.evaluation.runner import RunSpec, run_episodes, summarise


def outcomes(result):
    return [(r["seed"], r["outcome"], r["steps"], round(r["return"], 9)) for r in result["records"]]


def test_same_seeds_same_outcomes_for_1_and_2_workers(tmp_path):
    runs = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}.json"
        assert (
            main(
                [
                    "run",
                    "--agent",
                    "mpc",
                    "--scenario",
                    "intersection-moderate",
                    "--episodes",
                    "4",
                    "--seed",
                    "7",
                    "--workers",
                    str(workers),
                    "--out",
                    str(out),
                    "--no-progress",
                ]
            )
            == 0
        )
        runs.append(json.loads(out.read_text()))
    a, b = runs
    assert outcomes(a) == outcomes(b)
    assert a["counts"] == b["counts"]
    assert sum(a["counts"].values()) == a["episodes"] == 4
    assert [r["seed"] for r in a["records"]] == [7, 8, 9, 10]
    for key in (
        "agent",
        "scenario",
        "episodes",
        "seed",
        "counts",
        "rates",
        "mean_return",
        "step_time_ms",
        "solver_failures",
        "versions",
        "records",
    ):
        assert key in a
    assert set(a["step_time_ms"]) >= {"mean", "std", "median", "p95"}
    lo, hi = a["rates"]["success"]["ci95"]
    assert 0 <= lo <= a["rates"]["success"]["rate"] <= hi <= 1


def test_traffic_agents_are_recorded(tmp_path):
    out = tmp_path / "k.json"
    assert (
        main(
            [
                "run",
                "--agent",
                "lane_follow",
                "--scenario",
                "intersection-easy",
                "--episodes",
                "2",
                "--controlled-vehicles",
                "3",
                "--traffic-agent",
                "idle",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    for record in result["records"]:
        assert set(record["agents"]) == {"ego", "agent_1", "agent_2"}
    assert result["traffic_agent"] == "idle" and result["traffic_options"] == {}
    assert result["traffic_checkpoint"] is None  # idle has no policy file


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--agent", "mcp", "--scenario", "merge-easy"], "Did you mean 'mpc'"),
        (["--agent", "mpc", "--scenario", "merge-hrad"], "Did you mean 'merge-hard'"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--out", "/nonexistent-dir/x.json"], "does not exist"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "horizn=3"], "horizon"),
        (
            ["--agent", "mpc", "--scenario", "merge-easy", "--scenario-option", "controlled_vehicles=abc"],
            "--controlled-vehicles",
        ),
        (
            [
                "--agent",
                "mpc",
                "--scenario",
                "merge-easy",
                "--agent-option",
                "avoidance=plus",
                "--agent-option",
                "horizon=nan",
            ],
            "finite",
        ),
        (["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "max_iter=0"], "> 0"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "max_iter=3000000000"], "2147483647"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "mpc_horizon=5000"], "at most 200"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "v_ref=fast"], "a speed in [0, 30] m/s"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "horizon=8"], "mpc_horizon"),
        (
            ["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "tol=1", "--agent-option", "tol=2"],
            "given twice",
        ),
        (["--agent", "MPC", "--scenario", "merge-easy"], "Did you mean 'mpc'"),
        (["--agent", "idle", "--scenario", "merge-easy", "--agent-option", "foo=1"], "none to choose from"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--traffic-agent", "idle"], "--controlled-vehicles K"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--traffic-agent", "idel"], "Did you mean 'idle'"),
        (["--agent", "lane_follow", "--scenario", "merge-easy", "--agent-option", "lookahead=-20"], "> 0 m"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--out", "/nonexistent-mabench-dir/"], "names a directory"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--out", "/"], "is a directory"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--controlled-vehicles", "9"], "in [1, 7]"),
        (["--agent", "mpc_plus", "--scenario", "merge-easy", "--agent-option", "levels=1,2"], "fastest first"),
        (["--agent", "mpc_plus", "--scenario", "merge-easy", "--agent-option", "defer_decel=-1"], "[0.0, 5.0]"),
        (["--agent", "mpc_plus", "--scenario", "merge-easy", "--agent-option", "dt=0"], "'dt' expects"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--out", ""], "empty"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "v_ref=1e3"], "in [0, 30] m/s"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--agent-option", "v_ref=-1"], "in [0, 30] m/s"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--episodes", "100000000"], "at most 10,000,000"),
        (["--agent", "mpc", "--scenario", "merge-easy", "--epsiodes", "3"], "did you mean --episodes?"),
    ],
)
def test_user_mistakes_exit_2_with_one_line(argv, message, capsys, tmp_path):
    argv = [*argv] + ([] if "--episodes" in argv else ["--episodes", "1"])
    try:
        code = main(["run", *argv, "--no-progress"] + ([] if "--out" in argv else ["--out", str(tmp_path / "x.json")]))
    except SystemExit as exc:  # argparse's own errors (unrecognized arguments) exit 2 with the usage line
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if not line.startswith(("usage:", " "))]
    assert message in err and "Traceback" not in err and len(lines) == 1, err


def test_a_run_in_this_process_leaves_ctrl_c_to_the_caller():
    import signal

    before = signal.getsignal(signal.SIGINT)
    run_episodes(RunSpec("idle", "merge-easy", episodes=1), workers=1, progress=False)
    assert signal.getsignal(signal.SIGINT) is before


def test_tuple_options_from_the_command_line():
    from mabench.options import parse_key_values

    opts = parse_key_values(["levels=1.0,0.7,0.4", "b=[1, 2]", "name=a,b", "v=3"], "--agent-option")
    assert opts == {"levels": (1.0, 0.7, 0.4), "b": (1, 2), "name": "a,b", "v": 3}
    agent = mabench.make_agent("mpc_plus", None, None, levels=opts["levels"])
    assert agent.collision.levels.tolist() == [1.0, 0.7, 0.4]
    with pytest.raises(ValueError, match="levels=1.0,0.7,0.4"):
        mabench.make_agent("mpc_plus", None, None, levels="fast")
    # one level on the command line is a number, not a tuple: one profile
    assert mabench.make_agent("mpc_plus", None, None, levels=0.5).collision.levels.tolist() == [0.5]


def test_negative_seed_rejected(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--agent", "mpc", "--scenario", "merge-easy", "--seed", "-1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "integer >= 0" in err and "Traceback" not in err


@pytest.mark.parametrize("episodes", ["0", "-3"])
def test_non_positive_episodes_rejected(episodes, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--agent", "mpc", "--scenario", "merge-easy", "--episodes", episodes])
    assert exc.value.code == 2
    assert "positive integer" in capsys.readouterr().err


class Flaky:
    """Raises on the 5th step of episodes with an odd seed."""

    def reset(self, agent_id, seed=None):
        self.seed, self.t = seed, 0

    def act(self, observation):
        self.t += 1
        if self.seed % 2 and self.t == 5:
            raise RuntimeError("boom")
        return np.zeros(2)


def test_an_agent_that_raises_is_recorded_as_error_and_the_run_goes_on(monkeypatch):
    monkeypatch.setattr(
        registry,
        "agent_spec",
        lambda name: type("S", (), {"load": lambda self: lambda o, a, **k: Flaky(), "package": "test"})(),
    )
    spec = RunSpec(agent="flaky", scenario="merge-easy", episodes=4, seed=0, scenario_options={"episode_steps": 10})
    records, interrupted = run_episodes(spec, workers=1, progress=False)
    result = summarise(spec, records)
    assert [r["outcome"] for r in records] == ["timeout", "error", "timeout", "error"]
    assert "boom" in records[1]["error"] and records[1]["steps"] == 4
    assert result["counts"]["error"] == 2 and sum(result["counts"].values()) == 4


class InterruptedInCompiledCode:
    """As numba or a C extension reports a signal handler's KeyboardInterrupt raised while it ran."""

    def reset(self, agent_id, seed=None):
        self.seed = seed

    def act(self, observation):
        if self.seed == 1:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as exc:
                raise SystemError("<built-in function kernel> returned a result with an exception set") from exc
        return np.zeros(2)


def test_an_interruption_inside_compiled_code_stops_the_run_not_an_error(monkeypatch):
    monkeypatch.setattr(
        registry,
        "agent_spec",
        lambda name: type("S", (), {"load": lambda self: lambda o, a, **k: InterruptedInCompiledCode()})(),
    )
    spec = RunSpec(agent="x", scenario="merge-easy", episodes=4, seed=0, scenario_options={"episode_steps": 5})
    records, interrupted = run_episodes(spec, workers=1, progress=False)
    assert interrupted and [r["seed"] for r in records] == [0] and records[0]["outcome"] != "error"


def test_ctrl_c_keeps_finished_episodes(monkeypatch):
    calls = {"n": 0}
    real = mabench.evaluation.runner._run_one

    def interrupting(seed):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(seed)

    monkeypatch.setattr(mabench.evaluation.runner, "_run_one", interrupting)
    spec = RunSpec(agent="idle", scenario="merge-easy", episodes=5, scenario_options={"episode_steps": 5})
    records, interrupted = run_episodes(spec, workers=1, progress=False)
    assert interrupted and [r["seed"] for r in records] == [0, 1]


@pytest.mark.parametrize("finished", [0, 2])
def test_an_interrupted_run_never_replaces_an_earlier_result(finished, monkeypatch, tmp_path, capsys):
    from mabench.evaluation import runner

    out = tmp_path / "r.json"
    out.write_text('{"schema": "mabench.run/4", "earlier": true}')
    records = [{"seed": s, "outcome": "timeout", "steps": 5, "return": 0.0} for s in range(finished)]
    monkeypatch.setattr(runner, "run_episodes", lambda spec, workers, progress, **kw: (records, True))
    argv = ["run", "--agent", "idle", "--scenario", "merge-easy", "--episodes", "5", "--out", str(out), "--no-progress"]
    assert main(argv) == 130
    assert json.loads(out.read_text()) == {"schema": "mabench.run/4", "earlier": True}
    partial = tmp_path / "r.interrupted.json"
    assert partial.exists() == bool(finished)
    if finished:
        assert json.loads(partial.read_text())["episodes"] == finished
    else:
        assert "nothing written" in capsys.readouterr().out


def _run_argv(out, episodes=4, *extra):
    argv = ["run", "--agent", "idle", "--scenario", "merge-easy", "--episodes", str(episodes)]
    return argv + ["--scenario-option", "episode_steps=5", "--out", str(out), "--no-progress", *extra]


def test_a_killed_run_resumes_from_its_episodes_stream_to_the_same_result(tmp_path, capsys):
    full, out = tmp_path / "full.json", tmp_path / "r.json"
    assert main(_run_argv(full)) == 0
    assert not (tmp_path / "full.episodes.jsonl").exists() and not (tmp_path / "full.json.lock").exists()
    expected = json.loads(full.read_text())
    # what a kill after two episodes leaves: the stream's header, two records and a line cut short
    from mabench.evaluation import runner

    header = runner.stream_header(RunSpec("idle", "merge-easy", scenario_options={"episode_steps": 5}))
    kept = [dict(r, _times=[0.1] * r["steps"]) for r in expected["records"][1:3]]
    stream = tmp_path / "r.episodes.jsonl"
    stream.write_text("".join(json.dumps(x) + "\n" for x in [header, *kept]) + '{"seed": 3, "outc')
    assert main(_run_argv(out)) == 2  # not without --resume: those episodes would be lost
    assert "add --resume" in capsys.readouterr().err
    assert main(_run_argv(out, 4, "--controlled-vehicles", "2", "--resume")) == 2  # another run's episodes
    assert "holds episodes of another run (controlled_vehicles 1, not 2)" in capsys.readouterr().err
    assert main(_run_argv(out, 4, "--resume")) == 0
    err = capsys.readouterr().err
    assert "2 of the 4 episodes were in" in err and "1 line(s) are not episode records" in err
    got = json.loads(out.read_text())
    assert got["records"] == expected["records"] and got["counts"] == expected["counts"]
    assert got["step_time_ms"]["n"] == expected["step_time_ms"]["n"]  # the kept episodes' act times too
    assert not stream.exists()  # complete: the result holds every episode
    assert main(_run_argv(out, 4, "--resume")) == 2  # nothing left to continue
    assert "no episodes stream" in capsys.readouterr().err
    # a resume over another seed range would lose the episodes outside it: refused
    stream.write_text("".join(json.dumps(x) + "\n" for x in [header, *kept]))
    assert main(_run_argv(out, 4, "--seed", "2", "--resume")) == 2
    assert "holds episodes of seeds outside --seed 2 --episodes 4 (e.g. seed 1" in capsys.readouterr().err
    assert main(_run_argv(out, 6, "--resume")) == 0  # a longer run over the same seeds keeps them
    assert len(json.loads(out.read_text())["records"]) == 6


def test_an_interrupted_run_keeps_its_stream_for_resume(monkeypatch, tmp_path, capsys):
    calls = {"n": 0}
    real = mabench.evaluation.runner._run_one

    def interrupting(seed):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(seed)

    monkeypatch.setattr(mabench.evaluation.runner, "_run_one", interrupting)
    out = tmp_path / "r.json"
    assert main(_run_argv(out, 5)) == 130
    assert "--resume" in capsys.readouterr().out
    lines = (tmp_path / "r.episodes.jsonl").read_text().splitlines()
    assert len(lines) == 3 and [json.loads(x)["seed"] for x in lines[1:]] == [0, 1]
    monkeypatch.setattr(mabench.evaluation.runner, "_run_one", real)
    assert main(_run_argv(out, 5, "--resume")) == 0
    assert [r["seed"] for r in json.loads(out.read_text())["records"]] == [0, 1, 2, 3, 4]


def test_the_default_result_path_names_the_controlled_cars():
    from mabench.cli.main import default_run_path

    assert default_run_path(RunSpec("mpc", "intersection-hard", 1)) == os.path.join(
        "runs", "mpc_intersection-hard.json"
    )
    four = RunSpec("mpc", "intersection-hard", 1, controlled_vehicles=4)
    assert default_run_path(four) == os.path.join("runs", "mpc_intersection-hard@4.json")


PLUGIN = '''
import numpy as np


class Brake:
    """Third-party test agent: brakes."""

    def reset(self, agent_id, seed=None):
        pass

    def act(self, observation):
        return np.array([-1.0, 0.0])


def factory(observation_space, action_space, **options):
    """Third-party braking agent (test plugin)."""
    return Brake()
'''


def test_third_party_agent_through_an_installed_distribution(tmp_path):
    """A package with one entry-point line becomes runnable without touching mabench."""
    site = tmp_path / "site"
    (site / "mabench_brake").mkdir(parents=True)
    (site / "mabench_brake" / "__init__.py").write_text(PLUGIN)
    dist = site / "mabench_brake-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mabench-brake\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[mabench.agents]\nbrake = mabench_brake:factory\n")
    env = {**os.environ, "PYTHONPATH": str(site) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    listed = subprocess.run(
        [sys.executable, "-m", "mabench", "list"], capture_output=True, text=True, env=env, check=True
    ).stdout
    assert "brake" in listed and "mabench-brake" in listed
    out = tmp_path / "brake.json"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "mabench",
            "run",
            "--agent",
            "brake",
            "--scenario",
            "merge-easy",
            "--episodes",
            "2",
            "--scenario-option",
            "episode_steps=8",
            "--out",
            str(out),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    result = json.loads(out.read_text())
    assert result["counts"]["timeout"] == 2
    assert result["agent_package"] == "mabench-brake 0.1"  # runs of two versions of an agent differ here


def test_scenario_plugin_by_subclassing(tmp_path, monkeypatch):
    site = tmp_path / "site"
    (site / "my_scenarios").mkdir(parents=True)
    (site / "my_scenarios" / "__init__.py").write_text(
        textwrap.dedent('''
        from mabench.scenarios.merge import MergeScenario

        class QuietMerge(MergeScenario):
            """A merge with an empty highway."""
            family = "quietmerge"
            description = "merge with no traffic"
            densities = {"default": {"highway_vehicles": 0}}
    ''')
    )
    dist = site / "my_scenarios-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-scenarios\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[mabench.scenarios]\nquietmerge = my_scenarios:QuietMerge\n")
    monkeypatch.syspath_prepend(str(site))
    registry.refresh()
    try:
        assert "quietmerge" in mabench.list_scenarios()
        env = mabench.make("quietmerge")
        env.reset(seed=0)
        assert len(env.world.road.vehicles) == 1
    finally:
        monkeypatch.undo()
        registry.refresh()


def test_a_broken_scenario_plugin_is_listed_not_dropped(tmp_path, monkeypatch, capsys):
    site = tmp_path / "site"
    dist = site / "broken_plugin-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[mabench.scenarios]\nroundabout = no_such_module_xyz:Roundabout\n")
    monkeypatch.syspath_prepend(str(site))
    registry.refresh()
    try:
        assert "roundabout" in registry.scenario_plugin_errors()
        assert main(["list"]) == 0
        out = capsys.readouterr().out
        assert "roundabout-*" in out and "cannot load" in out and "intersection-hard" in out
    finally:
        monkeypatch.undo()
        registry.refresh()


@pytest.mark.parametrize("name, options", [("lane_follow", {}), ("idle", {}), ("mpc", {"method": "sqp"})])
def test_builtin_agents_pass_the_plugin_conformance_check(name, options):
    from mabench.testing import check_agent

    check_agent(name, "merge-easy", episodes=1, **options)


def test_summary_counts_wrong_exit_and_prints_the_papers_any_exit_success():
    from mabench.evaluation.runner import RESULT_OUTCOMES, RunSpec, format_table, summarise

    assert RESULT_OUTCOMES == ("success", "collision", "wrong_exit", "offroad", "timeout", "error")
    records = [
        {"seed": i, "outcome": o, "steps": 10, "return": 0.0}
        for i, o in enumerate(["success", "wrong_exit", "wrong_exit", "collision"])
    ]
    result = summarise(RunSpec("idle", "intersection-easy", 4), records)
    assert result["schema"] == "mabench.run/4"
    assert result["counts"]["wrong_exit"] == 2 and result["rates"]["wrong_exit"]["rate"] == 0.5
    text = format_table(result)
    assert "wrong_exit      2" in text and "any exit        3   75.0%" in text


def test_the_summary_names_the_seeds_that_ran_after_an_interruption():
    from mabench.evaluation.runner import RunSpec, format_table, summarise

    def head(seeds, requested=6):
        records = [{"seed": s, "outcome": "success", "steps": 10, "return": 0.0} for s in seeds]
        return format_table(summarise(RunSpec("idle", "intersection-easy", requested, seed=3), records)).splitlines()[0]

    assert head([3, 4, 5, 6, 7, 8]).endswith("6 episodes (seeds 3..8)")
    assert head([3, 4]).endswith("2 episodes (seeds 3..4)")
    # two workers stopped by Ctrl-C: seeds 3 and 5 finished, 4 did not
    assert head([5, 3]).endswith("2 episodes (2 of seeds 3..8)")


@pytest.mark.parametrize("controlled", [1, 2])
def test_a_seeded_random_agent_gives_the_same_records_for_1_2_and_3_workers(controlled):
    # MPC-RL with a random reference speed draws from the agent's seed every step: a runner that
    # reset an agent unseeded, or seeded it by worker, would give other records here.
    spec = RunSpec(
        "mpc_rl",
        "merge-easy",
        episodes=5,
        seed=3,
        controlled_vehicles=controlled,
        agent_options={"v_ref_policy": "random"},
        scenario_options={"episode_steps": 15},
    )

    def records(workers):
        got, interrupted = run_episodes(spec, workers=workers, progress=False)
        assert not interrupted
        return [
            (r["seed"], r["outcome"], r["steps"], r["return"], json.dumps(r.get("agents"), sort_keys=True)) for r in got
        ]

    one = records(1)
    assert [r[0] for r in one] == [3, 4, 5, 6, 7]
    assert records(2) == one and records(3) == one
    assert len({r[3] for r in one}) > 1  # the episodes differ: the comparison has something to compare


@pytest.mark.parametrize("workers, stop", [("1", "SIGINT"), ("2", "SIGINT"), ("2", "SIGTERM")])
def test_a_real_ctrl_c_stops_the_run_and_keeps_what_finished(tmp_path, workers, stop):
    import signal
    import time

    out = tmp_path / "r.json"
    argv = [sys.executable, "-m", "mabench", "run", "--agent", "idle", "--scenario", "merge-easy"]
    argv += ["--episodes", "100000", "--workers", workers, "--scenario-option", "episode_steps=20"]
    argv += ["--out", str(out), "--no-progress"]
    proc = subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as in a terminal
    )
    time.sleep(10)
    proc.send_signal(getattr(signal, stop))  # Ctrl-C, or a kill / a scheduler's stop
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + getattr(signal, stop) and "Traceback" not in err, err  # 130 or 143
    result = json.loads(out.read_text())
    seeds = [r["seed"] for r in result["records"]]
    assert result["interrupted"] and len(seeds) < 100000 and len(set(seeds)) == len(seeds)


def test_no_more_worker_processes_than_episodes(monkeypatch):
    from mabench.evaluation import runner

    def no_pool():
        raise AssertionError("a pool was started for a single episode")

    monkeypatch.setattr(runner, "process_context", no_pool)
    records, interrupted = run_episodes(RunSpec("idle", "merge-easy", episodes=1), workers=64, progress=False)
    assert len(records) == 1 and not interrupted


def test_summary_rates_are_over_the_episodes_that_finished_and_steps_over_successes():
    spec = RunSpec(agent="idle", scenario="intersection-easy", episodes=10)
    records = [
        {"seed": 0, "outcome": "success", "steps": 80, "return": 1.0},
        {"seed": 1, "outcome": "timeout", "steps": 130, "return": 0.0},
        {"seed": 2, "outcome": "timeout", "steps": 130, "return": 0.0},
        {"seed": 3, "outcome": "collision", "steps": 20, "return": -50.0},
    ]
    s = summarise(spec, records, interrupted=True)
    assert s["episodes"] == 4 and s["episodes_requested"] == 10
    assert s["rates"]["success"]["rate"] == pytest.approx(0.25) and s["rates"]["timeout"]["rate"] == pytest.approx(0.5)
    assert s["mean_steps_to_success"] == pytest.approx(80.0)


def test_traffic_agents_get_their_own_options_and_only_the_ego_is_timed():
    from mabench.evaluation.episode import EpisodeRunner

    spec = RunSpec(
        agent="mpc",
        scenario="intersection-easy",
        controlled_vehicles=2,
        traffic_agent="lane_follow",
        agent_options={"avoidance": "none"},  # an option lane_follow does not take
        scenario_options={"initial_vehicle_count": 0, "spawn_probability": 0.0},
    )
    runner = EpisodeRunner(spec)
    assert runner.agents["ego"].avoidance == "none" and type(runner.agents["agent_1"]).__name__ == "LaneFollow"
    record = runner.episode(0)
    ego_steps = record["agents"]["ego"]["steps"] if "agents" in record else record["steps"]
    assert len(record["_times"]) == ego_steps  # one act time per ego step, none of the other car's


def test_traffic_options_from_the_command_line(capsys):
    from mabench.cli.main import _parser, _spec
    from mabench.evaluation.episode import EpisodeRunner

    base = ["run", "--agent", "mpc", "--scenario", "intersection-easy", "--controlled-vehicles", "2"]
    base += ["--scenario-option", "initial_vehicle_count=0", "--scenario-option", "spawn_probability=0"]
    args = _parser().parse_args([*base, "--agent-option", "v_ref=7", "--traffic-option", "v_ref=4"])
    runner = EpisodeRunner(_spec(args, 1, 0))
    assert runner.agents["ego"].v_ref == 7 and runner.agents["agent_1"].v_ref == 4
    args = _parser().parse_args([*base, "--agent-option", "v_ref=7"])  # none given: the ego's, same agent
    assert EpisodeRunner(_spec(args, 1, 0)).agents["agent_1"].v_ref == 7
    args = _parser().parse_args([*base, "--agent-option", "v_ref=7", "--traffic-agent", "mpc"])  # named, same agent
    assert EpisodeRunner(_spec(args, 1, 0)).agents["agent_1"].v_ref == 7
    args = _parser().parse_args([*base, "--agent-option", "v_ref=7", "--traffic-agent", "lane_follow"])
    assert _spec(args, 1, 0).effective_traffic_options() == {}  # another agent: none of the ego's
    assert main(["run", "--agent", "mpc", "--scenario", "merge-easy", "--traffic-option", "v_ref=4"]) == 2
    assert "--traffic-option is for the K-1 other controlled cars" in capsys.readouterr().err
    assert main([*base, "--traffic-agent", "idle", "--traffic-option", "v_ref=4"]) == 2
    assert "for agent 'idle'" in capsys.readouterr().err


def test_resume_refuses_a_stream_of_another_policy_at_the_same_path(tmp_path):
    """A checkpoint retrained at the same path is another run: its stream's episodes are not kept."""
    import shutil

    from mabench.agents.checkpoint import default_checkpoint
    from mabench.errors import MabenchError
    from mabench.evaluation import runner

    base = default_checkpoint("ppo")
    for ext in (".json", ".safetensors"):
        shutil.copyfile(base + ext, tmp_path / f"policy{ext}")
    spec = RunSpec("ppo", "merge-easy", agent_options={"checkpoint": str(tmp_path / "policy.json")})
    stream = tmp_path / "r.episodes.jsonl"
    stream.write_text(
        json.dumps(runner.stream_header(spec))
        + "\n"
        + json.dumps({"seed": 0, "outcome": "success", "steps": 9, "return": 1.0})
        + "\n"
    )
    assert [r["seed"] for r in runner.load_stream(str(stream), spec)] == [0]
    meta = json.loads((tmp_path / "policy.json").read_text())
    (tmp_path / "policy.json").write_text(json.dumps({**meta, "sha256": "0" * 64}))  # retrained
    with pytest.raises(MabenchError, match="ran with another policy .*the checkpoint has changed since"):
        runner.load_stream(str(stream), spec)
    old = runner.stream_header(spec)
    del old["run"]["policy"]  # a stream written before the policies were recorded: not compared
    stream.write_text(
        json.dumps(old) + "\n" + json.dumps({"seed": 0, "outcome": "success", "steps": 9, "return": 1.0}) + "\n"
    )
    assert [r["seed"] for r in runner.load_stream(str(stream), spec)] == [0]


def test_a_bad_traffic_option_names_the_traffic_agent_and_the_flag():
    from mabench.errors import MabenchError

    spec = RunSpec("ppo", "intersection-easy", controlled_vehicles=2, traffic_agent="mpc_plus",
                   traffic_options={"patiense": 3})  # fmt: skip
    with pytest.raises(
        MabenchError, match=r"traffic agent 'mpc_plus' \(with --traffic-option\): .*did you mean 'patience'"
    ):
        spec.validate()


def test_a_stream_record_that_parses_but_lacks_what_results_need_is_skipped_as_damaged(tmp_path, capsys):
    from mabench.evaluation import leaderboard as lb
    from mabench.evaluation import runner

    good = {"agent": "A", "scenario": "merge-easy", "seed": 1, "outcome": "success", "steps": 9, "return": 1.0}
    bad = [
        {**good, "seed": 2, "outcome": "banana"},
        {**good, "seed": 3, "steps": "x"},
        {"seed": 4, "outcome": "success"},
    ]
    path = tmp_path / "s.episodes.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in [*bad, good]))
    assert [r["seed"] for r in lb.load_jsonl(str(path))] == [1]
    spec = RunSpec("lane_follow", "merge-easy", episodes=5)
    stream = tmp_path / "r.episodes.jsonl"
    stream.write_text("".join(json.dumps(r) + "\n" for r in [runner.stream_header(spec), *bad, good]))
    assert [r["seed"] for r in runner.load_stream(str(stream), spec)] == [1]
    assert "3 line(s) are not episode records" in capsys.readouterr().err
    assert (tmp_path / "r.episodes.jsonl.damaged").read_text() == stream.read_text()  # kept as it was


def test_the_default_result_path_is_not_replaced_by_a_run_of_other_options(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    base = ["run", "--agent", "lane_follow", "--scenario", "merge-easy", "--episodes", "1", "--no-progress"]
    assert main(base) == 0
    assert main([*base, "--agent-option", "speed=12"]) == 2
    assert "holds a run with other options (agent_options {} there, {'speed': 12} now)" in capsys.readouterr().err
    assert main([*base, "--episodes", "2"]) == 0  # the same options again: replaced
    assert main([*base, "--agent-option", "speed=12", "--out", "runs/fast.json"]) == 0


def test_a_reader_that_goes_away_stops_the_command_quietly():
    """`mabench list | head -1`: the closed pipe ends the command without a traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "mabench", "list"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    proc.stdout.close()  # before the command has written anything: its first write meets a closed pipe
    err = proc.stderr.read()
    proc.wait(timeout=120)
    assert proc.returncode == 141 and "Traceback" not in err and "Exception ignored" not in err, err


def test_after_a_broken_pipe_stdout_goes_to_devnull_so_the_last_flush_cannot_fail():
    """What the command had still buffered is not written (the reader is gone): stdout is pointed
    at /dev/null before the interpreter's last flush."""
    script = (
        "import importlib, sys\n"
        "m = importlib.import_module('mabench.cli.main')\n"
        "def broken(argv):\n"
        "    print('still buffered')\n"
        "    raise BrokenPipeError\n"
        "m._main = broken\n"
        "sys.exit(m.main([]))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # stdout buffered, as by default
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 141 and proc.stdout == "" and "Traceback" not in proc.stderr, proc.stderr


def test_run_does_not_replace_a_file_that_is_not_a_run_result(tmp_path, capsys):
    """--out naming a checkpoint (or any other file) is refused and the file kept; a run result
    there is replaced as before."""
    policy = tmp_path / "policy.json"
    policy.write_text('{"schema": "mabench.policy/2", "weights": []}')
    argv = ["run", "--agent", "idle", "--scenario", "merge-easy", "--episodes", "1", "--no-progress"]
    assert main([*argv, "--out", str(policy)]) == 2
    err = capsys.readouterr().err
    assert "exists and is not a result of `mabench run` (a file of schema 'mabench.policy/2')" in err
    assert json.loads(policy.read_text())["schema"] == "mabench.policy/2"
    data = tmp_path / "data.json"
    data.write_text("x,y\n1,2\n")
    assert main([*argv, "--out", str(data)]) == 2 and data.read_text() == "x,y\n1,2\n"
    run = tmp_path / "run.json"
    assert main([*argv, "--out", str(run)]) == 0
    assert main([*argv, "--out", str(run), "--seed", "3"]) == 0
    assert json.loads(run.read_text())["seed"] == 3


def test_a_termination_sets_the_exit_status_of_its_own_command_only():
    """128 + the signal for the command a kill stopped; the next command in the same process (tests,
    the Python API) starts without it."""
    import signal

    from mabench import _signals

    with _signals.interrupt_on_termination():
        with pytest.raises(KeyboardInterrupt, match="stopped by SIGTERM"):
            _signals._interrupt(signal.SIGTERM, None)
        assert _signals.termination() == signal.SIGTERM
    with _signals.interrupt_on_termination():
        assert _signals.termination() is None
