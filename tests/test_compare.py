"""``mabench compare``: two runs of one scenario, paired by seed."""

import json

import pytest
from scipy import stats as sps

from mabench.cli import main
from mabench.errors import MabenchError
from mabench.evaluation.compare import compare_runs, format_comparison, read_run
from mabench.evaluation.stats import mcnemar


def _run(outcomes, agent="a", scenario="intersection-hard", first_seed=0, **extra):
    records = [{"seed": first_seed + i, "outcome": o} for i, o in enumerate(outcomes)]
    return {"schema": "mabench.run/4", "agent": agent, "scenario": scenario, "scenario_options": {},
            "controlled_vehicles": 1, "agent_options": {}, "records": records, **extra}  # fmt: skip


def _row(result, outcome):
    return next(r for r in result["outcomes"] if r["outcome"] == outcome)


def test_mcnemar_is_the_exact_binomial_test_on_the_discordant_pairs():
    a = [True] * 10 + [False] * 5
    b = [True] * 4 + [False] * 6 + [True] * 2 + [False] * 3
    p, only_a, only_b = mcnemar(a, b)
    assert (only_a, only_b) == (6, 2) and p == pytest.approx(sps.binomtest(6, 8, 0.5).pvalue)
    assert mcnemar([True, False], [True, False]) == (1.0, 0, 0)


def test_two_runs_are_paired_on_the_seeds_both_ran():
    a = _run(["success"] * 10 + ["collision"] * 2)  # seeds 0-11
    b = _run(["success"] * 5 + ["collision"] * 5, agent="b", first_seed=2)  # seeds 2-11
    c = compare_runs(a, b)
    assert c["paired_seeds"] == 10 and c["seed_range"] == [2, 11]
    s = _row(c, "success")
    # seeds 2-9 A succeeds, 10-11 A collides; B succeeds on 2-6, collides on 7-11
    assert (s["a"]["count"], s["b"]["count"], s["only_a"], s["only_b"]) == (8, 5, 3, 0)
    assert s["mcnemar_p"] == pytest.approx(0.25) and s["difference"] == pytest.approx(-0.3)
    assert s["fisher_p"] == pytest.approx(sps.fisher_exact([[8, 2], [5, 5]]).pvalue)
    # Holm over the two outcomes that differ (success, collision: the same p here)
    assert s["mcnemar_p_holm"] == pytest.approx(0.5) and _row(c, "collision")["mcnemar_p_holm"] == pytest.approx(0.5)
    assert _row(c, "timeout")["mcnemar_p"] == 1.0 and _row(c, "timeout")["only_a"] == 0


def test_runs_that_do_not_pair_are_refused(tmp_path):
    a = _run(["success"] * 3)
    with pytest.raises(MabenchError, match="scenario 'intersection-hard' against 'merge-hard'"):
        compare_runs(a, _run(["success"], scenario="merge-hard"))
    with pytest.raises(MabenchError, match="no seed in common"):
        compare_runs(a, _run(["success"], first_seed=100))
    (tmp_path / "x.json").write_text('{"schema": "mabench.leaderboard"}')
    with pytest.raises(MabenchError, match="not a run result"):
        read_run(str(tmp_path / "x.json"))
    with pytest.raises(MabenchError, match="does not exist"):
        read_run(str(tmp_path / "none.json"))


def test_compare_from_the_command_line(tmp_path, capsys):
    for agent in ("idle", "lane_follow"):
        argv = ["run", "--agent", agent, "--scenario", "merge-easy", "--episodes", "3", "--no-progress"]
        assert main([*argv, "--out", str(tmp_path / f"{agent}.json")]) == 0
    capsys.readouterr()
    out = tmp_path / "c.json"
    assert main(["compare", str(tmp_path / "idle.json"), str(tmp_path / "lane_follow.json"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "A = idle, B = lane_follow; 3 paired seeds (0..2)" in printed and "McNemar" in printed
    result = json.loads(out.read_text())
    assert result["schema"] == "mabench.compare/2" and sum(r["a"]["count"] for r in result["outcomes"]) == 3
    assert main(["compare", str(tmp_path / "idle.json"), str(tmp_path / "nothing.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_two_policies_at_one_path_are_told_apart():
    """Runs of two checkpoints written at one path in turn carry their hashes; the labels show them."""
    options = {"agent_options": {"checkpoint": "mine/policy.json"}}
    a = _run(["success"], agent="ppo", checkpoint={"sha256": "683bd4" + "0" * 58}, **options)
    b = _run(["success"], agent="ppo", checkpoint={"sha256": "a1b2c3" + "0" * 58}, **options)
    c = compare_runs(a, b)
    assert c["a"]["agent"] == "ppo checkpoint=mine/policy.json (policy 683bd4000000)"
    assert c["b"]["agent"].endswith("(policy a1b2c3000000)")


def test_multi_agent_runs_name_their_traffic_agents_and_the_cell():
    from mabench.evaluation.compare import format_comparison

    extra = {"controlled_vehicles": 4, "scenario_options": {"observation_noise": 0.02}}
    a = _run(["success"], agent="mpc", traffic_agent="mpc", traffic_options={}, **extra)
    b = _run(["collision"], agent="mpc", traffic_agent="mpc_plus", traffic_options={"patience": 3}, **extra)
    text = format_comparison(compare_runs(a, b))
    assert text.startswith(
        "intersection-hard[observation_noise=0.02]@4: A = mpc, traffic mpc, B = mpc, traffic mpc_plus patience=3"
    )
    assert "the ego's outcomes" in text.splitlines()[0]


def test_a_board_given_to_compare_is_named_as_one():
    from pathlib import Path

    from mabench.evaluation.compare import read_run

    board = Path(__file__).parent.parent / "leaderboards" / "ci.json"
    with pytest.raises(MabenchError, match="got a leaderboard of suite 'ci'"):
        read_run(str(board))


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda r: r["records"][1].pop("seed"), r"record 1 has seed None; expected an integer >= 0"),
        (lambda r: r["records"][1].update(seed=[1]), r"record 1 has seed \[1\]"),
        (lambda r: r["records"][1].update(seed="1"), r"record 1 has seed '1'"),
        (lambda r: r["records"][2].pop("outcome"), r"record 2 \(seed 2\) has outcome None; expected one of"),
        (lambda r: r["records"][2].update(outcome="colision"), r"did you mean 'collision'\?"),
        (lambda r: r["records"].__setitem__(0, 7), r"record 0 is int 7; expected an object"),
        (lambda r: r["records"][2].update(seed=0), r"records 0 and 2 are both of seed 0"),
        (lambda r: r.pop("agent"), r"'agent' must be the agent's name, got None"),
        (lambda r: r.update(agent_options=["x"]), r"'agent_options' must be an object \(or null\), got list"),
        (lambda r: r.update(checkpoint="policy.json"), r"'checkpoint' must be an object"),
        (lambda r: r.update(schema="mabench.run/99"), r"schema 'mabench.run/99' is not one this mabench reads"),
    ],
)
def test_a_damaged_run_result_is_refused_with_what_is_wrong(tmp_path, damage, message):
    """A hand-edited run file is refused naming the record or field (not a traceback, nor rates
    silently computed without it)."""
    run = _run(["success", "collision", "timeout"])
    damage(run)
    path = tmp_path / "run.json"
    path.write_text(json.dumps(run))
    with pytest.raises(MabenchError, match=message):
        read_run(str(path))
    read_run_ok = tmp_path / "ok.json"
    read_run_ok.write_text(json.dumps(_run(["success", "collision", "timeout"])))
    assert len(read_run(str(read_run_ok))["records"]) == 3


def test_compare_does_not_write_over_a_run_it_compares(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_run(["success"])))
    b.write_text(json.dumps(_run(["collision"], agent="b", interrupted=True)))
    before = a.read_text()
    assert main(["compare", str(a), str(b), "--out", str(a)]) == 2
    assert "is one of the two runs compared" in capsys.readouterr().err and a.read_text() == before
    assert main(["compare", str(a), str(b)]) == 0
    assert "B is an interrupted run" in capsys.readouterr().out


def test_seeds_with_an_error_are_left_out_and_said_so():
    """A crashed agent has no outcome: its seeds must not read as 'no success, no collision'."""
    a = _run(["success"] * 6)
    b = _run(["error"] * 4 + ["success"] * 2, agent="b")
    c = compare_runs(a, b)
    assert c["paired_seeds"] == 2 and c["error_seeds"] == 4 and _row(c, "success")["mcnemar_p"] == 1.0
    assert "4 of the 6 seeds both ran ended with an error (A 0, B 4)" in format_comparison(c)
    assert all(r["outcome"] != "error" for r in c["outcomes"])
    with pytest.raises(MabenchError, match=r"every seed both runs have ended with an error in A \(0\) or B \(6\)"):
        compare_runs(a, _run(["error"] * 6, agent="b"))
