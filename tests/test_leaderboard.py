"""Leaderboard: paired suites, reproducibility across workers/backends, schema, check, resume."""

import copy
import json
import os

import pytest

from mabench.agents.checkpoint import default_checkpoint
from mabench.errors import MabenchError, UnknownNameError
from mabench.evaluation import leaderboard as lb
from mabench.evaluation import stats
from mabench.evaluation.suites import Suite, SuiteAgent, get_suite

TINY = Suite(
    "tiny",
    (
        SuiteAgent("lane_follow", "Follow", {"speed": 12.0}),
        SuiteAgent("idle", "Idle"),
        SuiteAgent("ppo", "PPO?", {"checkpoint": "/nonexistent/policy"}, "intersection-hard"),
    ),
    ("intersection-easy", "merge-easy"),
    2,
    base_seed=5,
)


def counts(board):
    return {(c["agent"], c["scenario"]): c["counts"] for c in board["cells"]}


def test_builtin_suites():
    paper = get_suite("paper")
    assert len(paper.tasks()) == 6 * 7 * 1000
    assert [(a.name, a.label) for a in paper.agents] == [
        ("mpc", "Pure MPC"),
        ("ppo", "Pure PPO"),
        ("mpc_rl", "MPC-RL"),
        ("mpc_plus", "MPC+ (mabench)"),
        ("mpc_rl_plus", "MPC-RL+ (mabench)"),
        ("mpc", "Pure MPC without avoidance (published merge MPC)"),
    ]
    assert paper.agents[-1].options == {"avoidance": "none"}
    assert paper.agents[-1].reproduces == ("Pure MPC", ("merge-paper",))
    assert paper.cells[:6] == (
        "intersection-easy",
        "intersection-moderate",
        "intersection-hard",
        "merge-easy",
        "merge-moderate",
        "merge-hard",
    ) and paper.cells[6:] == ("merge-paper",)
    ci = get_suite("ci")
    assert ci.cells[:7] == paper.cells and ci.agents[:6] == paper.agents and ci.episodes < 10
    # a few cells of every track: marl, robustness, sweep, and one ablation row of each MPC-RL
    for name in ("marl", "robustness", "sweep"):
        assert set(ci.cells) & set(get_suite(name).cells), name
    ablation = get_suite("ablation")
    extra = ci.agents[6:]
    assert all(a in ablation.agents and a.label not in ablation.reference for a in extra)
    assert {ablation.reference_of(a.label) for a in extra} == set(ablation.reference)
    # paired: every agent sees the same seeds in every cell
    seeds = {(a.label, c): [] for a in ci.agents for c in ci.cells}
    for a, c, s in ci.tasks():
        seeds[(a.label, c)].append(s)
    assert len({tuple(v) for v in seeds.values()}) == 1
    # every board beyond the paper's has mabench's own MPC-RL+ beside the paper's methods
    for name in ("marl", "robustness", "sweep", "ablation"):
        labels = {a.label for a in get_suite(name).agents}
        assert "MPC-RL+ (mabench)" in labels and "MPC-RL" in labels, name
    with pytest.raises(UnknownNameError, match="paper"):
        get_suite("papr")


def test_same_counts_for_1_and_2_workers_and_errors_are_counted(tmp_path):
    a = lb.run_suite(TINY, str(tmp_path / "a"), workers=1, progress=False)
    b = lb.run_suite(TINY, str(tmp_path / "b"), workers=2, progress=False)
    assert counts(a) == counts(b)
    assert not lb.diff_boards(a, b)
    ppo = [c for c in a["cells"] if c["agent"] == "PPO?"]
    assert all(c["counts"]["error"] == 2 and c["errors"] for c in ppo)  # a broken agent is recorded, never dropped
    assert all(sum(c["counts"].values()) == 2 for c in a["cells"])
    for name in ("tiny.json", "tiny.md", "tiny_outcomes.png", "tiny_transfer.png", "tiny.episodes.jsonl"):
        assert (tmp_path / "a" / name).exists()
    md = (tmp_path / "a" / "tiny.md").read_text()
    assert "Pairwise comparisons" in md and "Transfer matrix" in md
    assert {c["transfer"] for c in a["cells"]} == {None, "zero-shot"}
    lb.read_board(str(tmp_path / "a" / "tiny.json"))  # validates


def test_check_reports_differing_cells(tmp_path):
    board = lb.run_suite(TINY, str(tmp_path), workers=1, progress=False)
    changed = copy.deepcopy(board)
    changed["cells"][0]["counts"]["success"] += 1
    changed["cells"][0]["step_time_ms"]["episode_median"] = 123.0
    diff = lb.diff_boards(changed, board)
    assert len(diff) == 1 and "Follow on intersection-easy" in diff[0]
    timing_only = copy.deepcopy(board)
    timing_only["cells"][1]["step_time_ms"]["mean"] = 99.0
    timing_only["run"]["wall_time_s"] = 1e6
    assert lb.diff_boards(timing_only, board) == []


def test_schema_refuses_a_bad_board_with_the_field_path(tmp_path):
    board = lb.run_suite(TINY, str(tmp_path), workers=1, progress=False)
    bad = copy.deepcopy(board)
    bad["cells"][2]["rates"]["success"]["rate"] = 1.5
    with pytest.raises(MabenchError, match="cells/2/rates/success/rate"):
        lb.validate(bad)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(MabenchError, match="cells/2/rates/success/rate"):
        lb.read_board(str(path))


def test_resume_does_not_redo_finished_episodes(tmp_path, monkeypatch):
    full = lb.run_suite(TINY, str(tmp_path / "full"), workers=1, progress=False)
    out = tmp_path / "part"
    out.mkdir()
    lines = (tmp_path / "full" / "tiny.episodes.jsonl").read_text().splitlines()
    (out / "tiny.episodes.jsonl").write_text("\n".join(lines[:5]) + "\n" + lines[5][:20])  # killed mid-write
    ran = []
    real = lb.run_task
    monkeypatch.setattr(lb, "run_task", lambda *t: ran.append(t[1:]) or real(*t))
    resumed = lb.run_suite(TINY, str(out), workers=1, resume=True, progress=False)
    assert len(ran) == len(TINY.tasks()) - 5
    assert counts(resumed) == counts(full)


def test_a_repeated_episode_counts_once_and_a_missing_one_keeps_the_board_incomplete(tmp_path, capsys):
    suite = Suite("dup", (SuiteAgent("idle", "Idle"),), ("merge-easy",), 3, base_seed=0)
    board = lb.run_suite(suite, str(tmp_path), workers=1, progress=False)
    path = tmp_path / "dup.episodes.jsonl"
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], lines[0], lines[1]]) + "\n")  # seed 0 twice, seed 2 missing
    records = lb.load_jsonl(str(path))
    assert [r["seed"] for r in records] == [0, 1]
    assert "1 record(s) repeat an episode" in capsys.readouterr().err
    partial = lb.build(suite, [records[0], records[0], records[1]])  # build is just as careful
    assert not partial["complete"] and partial["episodes_run"] == 2
    assert sum(partial["cells"][0]["counts"].values()) == 2
    resumed = lb.run_suite(suite, str(tmp_path), workers=1, progress=False, resume=True)
    assert resumed["complete"] and resumed["episodes_run"] == 3 and counts(resumed) == counts(board)
    assert len(path.read_text().splitlines()) == 3
    # an episode the suite no longer has (a seed past its count): kept in the file, named, left off the board
    extra = {**json.loads(lines[0]), "seed": 7}
    path.write_text(path.read_text() + json.dumps(extra) + "\n")
    capsys.readouterr()
    again = lb.run_suite(suite, str(tmp_path), workers=1, progress=False, resume=True)
    err = capsys.readouterr().err
    assert "1 record(s) in" in err and "seed 7): kept in the file, left off the board" in err
    assert counts(again) == counts(board) and json.dumps(extra) in path.read_text()


def test_a_rebuild_with_nothing_to_run_keeps_the_runs_provenance(tmp_path, monkeypatch):
    suite = Suite("keep_run", (SuiteAgent("idle", "Idle"),), ("merge-easy",), 2, base_seed=0)
    lb.run_suite(suite, str(tmp_path), workers=2, progress=False)
    path = tmp_path / "keep_run.json"
    board = json.loads(path.read_text())
    board.update(git_commit="0123456789abcdef", run={**board["run"], "wall_time_s": 99.0})
    path.write_text(json.dumps(board))
    (tmp_path / ".keep_run.wall").write_text("99.000\n")
    monkeypatch.setattr(lb, "git_commit", lambda: "fedcba9876543210")
    rebuilt = lb.run_suite(suite, str(tmp_path), workers=1, progress=False, resume=True)
    assert rebuilt["git_commit"] == "0123456789abcdef"  # the commit of the run, not of the rebuild
    assert rebuilt["run"]["workers"] == 2 and rebuilt["run"]["wall_time_s"] == 99.0
    assert counts(rebuilt) == counts(board)


def test_a_second_run_on_the_same_episodes_file_is_refused(tmp_path):
    suite = Suite("lock", (SuiteAgent("idle", "Idle"),), ("merge-easy",), 1, base_seed=0)
    with lb._exclusive(lb.jsonl_path(str(tmp_path), suite)):
        with pytest.raises(MabenchError, match="another mabench leaderboard run is writing"):
            lb.run_suite(suite, str(tmp_path), workers=1, progress=False)
    assert lb.run_suite(suite, str(tmp_path), workers=1, progress=False)["complete"]  # free again
    assert not (tmp_path / "lock.episodes.jsonl.lock").exists()  # and no lock file left behind


def test_resume_says_when_a_row_mixes_definitions_or_commits(tmp_path, capsys):
    def suite(speed):
        return Suite("mix", (SuiteAgent("lane_follow", "Follow", {"speed": speed}),), ("merge-easy",), 2, base_seed=0)

    lb.run_suite(suite(12.0), str(tmp_path), workers=1, progress=False)
    path = tmp_path / "mix.episodes.jsonl"
    first = json.loads(path.read_text().splitlines()[0])
    path.write_text(json.dumps({**first, "commit": "0123456789abcdef"}) + "\n")  # one kept, another commit
    capsys.readouterr()
    lb.run_suite(suite(11.0), str(tmp_path), workers=1, progress=False, resume=True)
    err = capsys.readouterr().err
    assert "row 'Follow' was defined otherwise when its 1 kept episode(s) ran" in err
    assert "'speed': 12.0" in err and "'speed': 11.0" in err
    assert "keeps episodes of commit(s) 0123456789" in err or not lb._episode_commit()
    lb.run_suite(suite(11.0), str(tmp_path), workers=1, progress=False, resume=True)  # nothing to run: quiet
    assert "warning" not in capsys.readouterr().err


def test_resume_reruns_episodes_of_another_checkpoint(tmp_path, monkeypatch):
    out = tmp_path / "b"
    monkeypatch.setattr(
        lb, "_checkpoint_ids", lambda suite: {a.label: ("old" if a.label == "Follow" else None) for a in suite.agents}
    )
    first = lb.run_suite(TINY, str(out), workers=1, progress=False)
    lines = [json.loads(x) for x in (out / "tiny.episodes.jsonl").read_text().splitlines()]
    assert {r.get("checkpoint") for r in lines if r["agent"] == "Follow"} == {"old"}
    # a new policy is shipped for "Follow": its episodes are run again, the others are kept
    monkeypatch.setattr(
        lb, "_checkpoint_ids", lambda suite: {a.label: ("new" if a.label == "Follow" else None) for a in suite.agents}
    )
    ran = []
    real = lb.run_task
    monkeypatch.setattr(lb, "run_task", lambda *t: ran.append(t) or real(*t))
    resumed = lb.run_suite(TINY, str(out), workers=1, resume=True, progress=False)
    assert {t[0].label for t in ran} == {"Follow"}
    assert len(ran) == sum(1 for t in TINY.tasks() if t[0].label == "Follow")
    lines = [json.loads(x) for x in (out / "tiny.episodes.jsonl").read_text().splitlines()]
    assert len(lines) == len(TINY.tasks())
    assert {r.get("checkpoint") for r in lines if r["agent"] == "Follow"} == {"new"}
    assert counts(resumed) == counts(first)


def test_board_records_the_checkpoints_it_evaluated():
    info = lb.checkpoint_info(SuiteAgent("mpc_rl", "MPC-RL"))
    with open(default_checkpoint("mpc_rl") + ".json") as fh:
        meta = json.load(fh)
    assert info["sha256"] == meta["sha256"] and info["steps"] == meta["steps"]
    assert lb.checkpoint_info(SuiteAgent("mpc", "Pure MPC")) is None
    assert lb.checkpoint_info(SuiteAgent("ppo", "PPO?", {"checkpoint": "/nonexistent/policy"})) is None


def test_check_names_a_changed_checkpoint():
    a = {"suite": {}, "cells": [], "checkpoints": {"MPC-RL": {"sha256": "a" * 64}}}
    b = {"suite": {}, "cells": [], "checkpoints": {"MPC-RL": {"sha256": "b" * 64}}}
    lines = lb.diff_boards(a, b)
    assert any("MPC-RL" in x and "aaaa" in x and "bbbb" in x for x in lines)


def test_ray_backend_gives_the_same_counts_on_the_ci_suite(tmp_path):
    pytest.importorskip("ray")
    ci = get_suite("ci")
    suite = Suite("ci_part", ci.agents, ("intersection-hard", "merge-paper", "merge-hard@3"), 2)
    local = lb.run_suite(suite, str(tmp_path / "local"), workers=2, progress=False)
    ray_board = lb.run_suite(suite, str(tmp_path / "ray"), workers=2, backend="ray", progress=False)
    assert counts(ray_board) == counts(local)
    assert ray_board["run"]["backend"] == "ray"


def test_comparisons_put_the_later_agent_first_like_the_paper():
    # "MPC-RL vs Pure MPC" (the paper's framing): the relative change is MPC-RL's gain.
    paper = get_suite("paper")
    none = "Pure MPC without avoidance (published merge MPC)"
    plus = "MPC-RL+ (mabench)"
    rates = {"Pure MPC": 0.5, "Pure PPO": 0.1, "MPC-RL": 0.6, "MPC+ (mabench)": 0.7, plus: 0.8, none: 0.3}
    by_cell = {}
    for a in paper.agents:
        for c in paper.cells:
            k = int(100 * rates[a.label])
            by_cell[(a.label, c)] = {"episodes": 100, "counts": {"success": k, "collision": 100 - k}}
    rows = lb._comparisons(paper, by_cell)
    pairs = {(r["a"], r["b"]) for r in rows}
    assert pairs == {
        ("Pure PPO", "Pure MPC"),
        ("MPC-RL", "Pure MPC"),
        ("MPC-RL", "Pure PPO"),
        ("MPC+ (mabench)", "Pure MPC"),
        ("MPC+ (mabench)", "Pure PPO"),
        ("MPC+ (mabench)", "MPC-RL"),
        *((plus, b) for b in ("Pure MPC", "Pure PPO", "MPC-RL", "MPC+ (mabench)")),
        *((none, b) for b in ("Pure MPC", "Pure PPO", "MPC-RL", "MPC+ (mabench)", plus)),
    }
    row = next(
        r
        for r in rows
        if (r["a"], r["b"], r["metric"], r["scope"]) == ("MPC-RL", "Pure MPC", "success", "intersection (pooled)")
    )
    assert row["a_rate"] == pytest.approx(0.6) and row["b_rate"] == pytest.approx(0.5)
    assert row["relative_change"] == pytest.approx(0.2)
    assert 0 < row["p"] <= row["p_holm"] <= 1


def test_ablation_rows_are_tested_against_their_own_full_method_only():
    abl = get_suite("ablation")
    refs = ["MPC-RL", "MPC-RL+ (mabench)"]
    assert list(abl.reference) == refs and abl.to_json()["reference"] == refs
    assert "reference" not in get_suite("paper").to_json()  # boards of other suites keep their suite block
    by_cell = {
        (a.label, c): {"episodes": 100, "counts": {"success": 50 + i, "collision": 10}}
        for i, a in enumerate(abl.agents)
        for c in abl.cells
    }
    rows = lb._comparisons(abl, by_cell)
    agent_of = {a.label: a.name for a in abl.agents}
    variants = {a.label for a in abl.agents} - set(refs)
    assert {r["a"] for r in rows} == variants and {r["b"] for r in rows} == set(refs)
    # every variant against the full method of its own agent, never across agents
    assert all(agent_of[r["a"]] == agent_of[r["b"]] for r in rows)
    assert {r["b"] for r in rows if r["a"] == "MPC+ (mabench) + random v_ref"} == {"MPC-RL+ (mabench)"}
    # 14 variants x (3 cells + the pooled intersection) x (success, collision), Holm over exactly these
    assert len(variants) == 14 and len(rows) == len(variants) * 4 * 2
    assert all(r["p"] <= r["p_holm"] for r in rows)
    # Holm over the whole family: the adjusted p-values are stats.holm of the raw ones, and correct some
    assert [r["p_holm"] for r in rows] == stats.holm([r["p"] for r in rows])
    assert any(r["p_holm"] > r["p"] for r in rows if r["p"] < 1)


def test_a_suite_refuses_references_it_cannot_use():
    rows = (SuiteAgent("mpc_rl", "A"), SuiteAgent("mpc_rl", "A'"), SuiteAgent("mpc", "B"))
    with pytest.raises(MabenchError, match="not rows of the suite"):
        Suite("s", rows, ("intersection-easy",), 1, reference=("C",))
    with pytest.raises(MabenchError, match="share an agent"):
        Suite("s", rows, ("intersection-easy",), 1, reference=("A", "A'"))
    with pytest.raises(MabenchError, match=r"\['B'\] have no reference row"):
        Suite("s", rows, ("intersection-easy",), 1, reference=("A",))


def test_in_process_run_leaves_the_callers_reset_cache_as_it_was():
    """``execute`` with one worker turns the reset cache on in this very process while it runs,
    and gives back the caller's setting afterwards (also after an error)."""
    from mabench.scenarios import base

    seen = []
    previous = base.set_reset_cache(2)
    try:
        lb.execute([], workers=1, on_record=seen.append, progress=False)
        assert base.set_reset_cache(2) == 2
        with pytest.raises(TypeError):
            lb.execute([("not", "a task")], workers=1, on_record=seen.append, progress=False)
        assert base.set_reset_cache(0) == 2 and seen == []
    finally:
        base.set_reset_cache(previous)


# --- wrong_exit and the reproduction table, on boards built from hand-made records ---------------------
def records_for(label, cell, outcomes, base_seed=0):
    """Hand-made episode records: one per outcome, seeds base_seed, base_seed + 1, ..."""
    return [
        {
            "agent": label,
            "scenario": cell,
            "seed": base_seed + i,
            "outcome": o,
            "steps": 50,
            "return": 1.0,
            "act_ms": [50, 1.0, 0.1, 1.0, 1.2],
        }
        for i, o in enumerate(outcomes)
    ]


def test_wrong_exit_counts_rates_markdown_and_plots(tmp_path):
    suite = Suite("we", (SuiteAgent("lane_follow", "Follow"),), ("intersection-easy", "merge-easy"), 10, base_seed=0)
    records = records_for(
        "Follow", "intersection-easy", ["success"] * 5 + ["wrong_exit"] * 3 + ["collision", "timeout"]
    )
    records += records_for("Follow", "merge-easy", ["success"] * 9 + ["offroad"])
    board = lb.build(suite, records)
    lb.validate(board)
    cell = {c["scenario"]: c for c in board["cells"]}
    ix = cell["intersection-easy"]
    assert ix["counts"] == {"success": 5, "collision": 1, "wrong_exit": 3, "offroad": 0, "timeout": 1, "error": 0}
    assert ix["rates"]["wrong_exit"]["rate"] == pytest.approx(0.3)
    assert ix["rates"]["wrong_exit"]["ci95"] == pytest.approx(list(stats.wilson(3, 10)))
    assert ix["rates"]["success"]["rate"] == pytest.approx(0.5)  # the benchmark's success: own exit only
    assert cell["merge-easy"]["counts"]["wrong_exit"] == 0
    md = lb.markdown(board)
    header = next(line for line in md.splitlines() if line.startswith("| cell | agent"))
    row = next(line for line in md.splitlines() if line.startswith("| intersection-easy | Follow"))
    columns = [x.strip() for x in header.strip("|").split("|")]
    assert [x.strip() for x in row.strip("|").split("|")][columns.index("wrong exit")] == "30.0"
    assert board["reproduction"] is None and "Reproduction" not in md  # no paper method in this suite
    lb.plots(board, str(tmp_path))
    assert (tmp_path / "we_outcomes.png").exists()
    # a 1.0 board (no wrong_exit) is refused by the 2.0 schema
    old = copy.deepcopy(board)
    del old["cells"][0]["counts"]["wrong_exit"]
    with pytest.raises(MabenchError, match="wrong_exit"):
        lb.validate(old)


REPRO = Suite(
    "repro",
    (
        SuiteAgent("mpc", "Pure MPC"),
        SuiteAgent("ppo", "Pure PPO", trained_on="intersection-hard"),
        SuiteAgent("mpc_rl", "MPC-RL", trained_on="intersection-hard"),
        SuiteAgent("mpc_plus", "MPC+ (mabench)"),
    ),
    ("intersection-easy", "intersection-hard", "merge-easy", "merge-paper"),
    100,
)


def repro_board():
    plan = {  # (label, cell): {outcome: count}, 100 episodes each
        ("Pure MPC", "intersection-easy"): {
            "success": 85,
            "wrong_exit": 5,
            "collision": 10,
        },  # 90 / 10: paper 89.4 / 10.5 inside
        ("MPC-RL", "intersection-easy"): {"success": 60, "collision": 40},  # paper 94.8 / 5.2: both outside
        ("Pure PPO", "intersection-easy"): {
            "success": 70,
            "wrong_exit": 13,
            "collision": 6,
            "timeout": 11,
        },  # 83 / 6: inside
        ("Pure MPC", "intersection-hard"): {"success": 50, "wrong_exit": 12, "collision": 38},  # 62 / 38: inside
        ("MPC-RL", "intersection-hard"): {"success": 67, "collision": 33},
        ("Pure PPO", "intersection-hard"): {"offroad": 100},
        ("Pure MPC", "merge-paper"): {"success": 100},  # paper 100 / 100 / 87.8: the last outside
        ("MPC-RL", "merge-paper"): {"success": 90, "collision": 10},
        ("Pure PPO", "merge-paper"): {"offroad": 100},
        ("Pure MPC", "merge-easy"): {"collision": 100},  # mabench's own merge: never in the reproduction table
        ("MPC-RL", "merge-easy"): {"collision": 100},
        ("Pure PPO", "merge-easy"): {"collision": 100},
    }
    records = []
    for a in REPRO.agents:
        for c in REPRO.cells:
            counts = plan.get((a.label, c), {"success": 100})
            records += records_for(a.label, c, [o for o, k in counts.items() for _ in range(k)], REPRO.base_seed)
    return lb.build(REPRO, records), plan


def test_reproduction_table_uses_the_papers_scoring_and_marks_values_outside_our_interval():
    board, plan = repro_board()
    lb.validate(board)
    rep = board["reproduction"]
    rows = rep["rows"]
    assert len(rows) == 18 and {r["agent"] for r in rows} == {"Pure MPC", "Pure PPO", "MPC-RL"}  # not mabench's own
    assert [(r["paper_cell"], r["cell"]) for r in rows[::3]] == [
        ("intersection-easy", "intersection-easy"),
        ("intersection-moderate", "intersection-moderate"),
        ("intersection-hard", "intersection-hard"),
        ("merge-easy", "merge-paper"),
        ("merge-moderate", "merge-paper"),
        ("merge-hard", "merge-paper"),
    ]
    n_marks = 0
    for r in rows:
        if r["cell"] not in REPRO.cells:  # intersection-moderate: not run, never marked
            assert r["episodes"] == 0 and r["ours"]["success"]["rate"] is None and not any(r["outside"].values())
            continue
        counts = plan.get((r["agent"], r["cell"]), {"success": 100})
        k_success = counts.get("success", 0) + counts.get("wrong_exit", 0)  # the paper's success: any exit
        k_collision = counts.get("collision", 0)
        assert r["episodes"] == 100
        assert (r["ours"]["success"]["count"], r["ours"]["collision"]["count"]) == (k_success, k_collision)
        for metric, k in (("success", k_success), ("collision", k_collision)):
            lo, hi = stats.wilson(k, 100)
            assert r["ours"][metric]["ci95"] == pytest.approx([lo, hi])
            paper = lb.PAPER_RESULTS[r["paper_cell"]][r["agent"]][0 if metric == "success" else 1] / 100
            assert r["paper"][metric] == pytest.approx(paper)
            assert r["outside"][metric] == (not lo <= paper <= hi)
            n_marks += r["outside"][metric]
    by = {(r["paper_cell"], r["agent"]): r for r in rows}
    assert by[("intersection-easy", "Pure MPC")]["ours"]["success"]["rate"] == pytest.approx(0.90)
    assert not any(by[("intersection-easy", "Pure MPC")]["outside"].values())
    assert all(by[("intersection-easy", "MPC-RL")]["outside"].values())
    assert [by[(c, "Pure MPC")]["outside"]["success"] for c in ("merge-easy", "merge-moderate", "merge-hard")] == [
        False,
        False,
        True,
    ]
    assert by[("merge-hard", "Pure MPC")]["ours"] == by[("merge-easy", "Pure MPC")]["ours"]  # one cell, three rows

    md = lb.reproduction_markdown(board)
    table = [line for line in md.splitlines() if line.startswith("| intersection") or line.startswith("| merge")]
    assert len(table) == 18 and sum(line.count(lb.OUTSIDE_MARK) for line in table) == n_marks > 0
    row = next(line for line in table if line.startswith("| intersection-easy | MPC-RL"))
    assert row.count(lb.OUTSIDE_MARK) == 2
    row = next(line for line in table if line.startswith("| intersection-easy | Pure MPC"))
    assert lb.OUTSIDE_MARK not in row and "| 90.0 [" in row
    for words in (
        "BicycleVehicle",
        "time limit",
        "5/0.3, medium 10/0.6, hard 15/0.9",
        "any exit",
        "slower traffic",
        "merge-paper",
    ):
        assert words in md
    assert len(rep["differences"]) >= 6 and all("\n" not in d for d in rep["differences"])
    assert md.rstrip("\n") in lb.markdown(board)  # the board's page carries it
    assert lb.reproduction_markdown(board, heading=None).startswith("The paper's reported")

    brief = lb.reproduction_summary_markdown(board).splitlines()  # the README's form: one row per cell of ours
    assert len(brief) == 2 + 4 and brief[-1].startswith("| merge-easy / merge-moderate / merge-hard (`merge-paper`) |")
    assert sum(line.count(lb.OUTSIDE_MARK) for line in brief) == n_marks
    header, easy = ([c.strip() for c in line.strip("|").split("|")][1:] for line in (brief[0], brief[2]))
    easy = dict(zip(header, easy, strict=True))
    assert easy["Pure MPC"].endswith("\u2192 90.0/10.0") and lb.OUTSIDE_MARK not in easy["Pure MPC"]
    assert easy["MPC-RL"].split(" \u2192 ")[0].count(lb.OUTSIDE_MARK) == 2


def test_merge_paper_is_not_pooled_with_the_merges():
    suite = get_suite("paper")
    by_cell = {
        (a.label, c): {"episodes": 100, "counts": {"success": 100 if c == "merge-paper" else 50, "collision": 0}}
        for a in suite.agents
        for c in suite.cells
    }
    rows = lb._comparisons(suite, by_cell)
    pooled = [r for r in rows if r["scope"] == "merge (pooled)"]
    assert pooled and all(r["a_rate"] == pytest.approx(0.5) for r in pooled if r["metric"] == "success")
    assert any(r["scope"] == "merge-paper" for r in rows)  # compared on its own
    matrix = lb.build(suite, [])["transfer_matrix"]
    assert matrix["columns"][-1] == "merge-paper" and all(len(row) == 7 for row in matrix["success"])


def test_claims_verdicts_follow_direction_and_holm_p():
    def row(metric, a_rate, b_rate, p_holm):
        return {
            "a": "MPC-RL",
            "b": "Pure MPC",
            "scope": "intersection (pooled)",
            "metric": metric,
            "a_rate": a_rate,
            "b_rate": b_rate,
            "relative_change": (a_rate - b_rate) / b_rate,
            "p": p_holm / 10,
            "p_holm": p_holm,
        }

    verdicts = {
        c["metric"]: c["verdict"]
        for c in lb.claims([row("success", 0.8, 0.7, 0.001), row("collision", 0.3, 0.2, 0.01)])
    }
    assert verdicts == {"success": "supported", "collision": "contradicted"}
    verdicts = {
        c["metric"]: c["verdict"] for c in lb.claims([row("success", 0.8, 0.7, 0.2), row("collision", 0.1, 0.2, 0.049)])
    }
    assert verdicts == {"success": "not significant", "collision": "supported"}
    assert lb.claims([]) == []


def test_claims_of_no_difference_and_of_pairs_the_board_orders_the_other_way():
    def row(a, b, scope, metric, a_rate, b_rate, p_holm):
        return {"a": a, "b": b, "scope": scope, "metric": metric, "a_rate": a_rate, "b_rate": b_rate,
                "relative_change": None, "p": p_holm, "p_holm": p_holm}  # fmt: skip

    pooled = "intersection (pooled)"
    rows = [  # the board compares Pure PPO with Pure MPC; the paper, Pure MPC with Pure PPO
        row("Pure PPO", "Pure MPC", pooled, "success", 0.70, 0.80, 0.001),
        row("Pure PPO", "Pure MPC", pooled, "collision", 0.20, 0.25, 0.3),
        row("MPC-RL", "Pure MPC", "intersection-hard", "collision", 0.2, 0.4, 0.001),
        row(lb.MERGE_MPC, "MPC-RL", "merge-paper", "success", 0.9, 1.0, 0.001),
    ]
    got = {(c["paper_scope"], c["metric"], c["a"]): c for c in lb.claims(rows)}
    mpc_ppo = got[(pooled, "success", "Pure MPC")]
    assert (mpc_ppo["a_rate"], mpc_ppo["b_rate"], mpc_ppo["verdict"]) == (0.80, 0.70, "supported")
    assert mpc_ppo["relative_change"] == pytest.approx(0.8 / 0.7 - 1) and mpc_ppo["paper_change"] == "+9.1% (p < 0.001)"
    # the paper found no significant collision difference between them (p = 0.146); neither do we here
    assert got[(pooled, "collision", "Pure MPC")]["verdict"] == "supported"
    # ... nor between MPC-RL and Pure MPC on hard (p = 0.053); a significant one contradicts it
    assert got[("intersection-hard", "collision", "MPC-RL")]["verdict"] == "contradicted"
    # the paper's merge-hard: its Pure MPC (the published merge MPC) higher success than MPC-RL
    merge = {k[0]: c for k, c in got.items() if c["scope"] == "merge-paper"}
    assert merge["merge-hard"]["verdict"] == "contradicted" and merge["merge-easy"]["verdict"] == "contradicted"
    assert merge["merge-hard"]["claim"] == "Pure MPC* higher success than MPC-RL"


def test_the_published_merge_mpc_row_stands_in_for_pure_mpc_on_merge_paper():
    from dataclasses import replace

    from mabench.evaluation.suites import PUBLISHED_MERGE_MPC

    suite = replace(REPRO, agents=REPRO.agents + (PUBLISHED_MERGE_MPC,))
    plan = {
        ("Pure MPC", "merge-paper"): {"success": 75, "collision": 25},
        (PUBLISHED_MERGE_MPC.label, "merge-paper"): {"success": 97, "collision": 3},
        (PUBLISHED_MERGE_MPC.label, "intersection-easy"): {"success": 40, "collision": 60},
    }
    records = []
    for a in suite.agents:
        for c in suite.cells:
            counts = plan.get((a.label, c), {"success": 100})
            records += records_for(a.label, c, [o for o, k in counts.items() for _ in range(k)], suite.base_seed)
    board = lb.build(suite, records)
    lb.validate(board)
    rows = {(r["paper_cell"], r["agent"]): r for r in board["reproduction"]["rows"]}
    assert len(rows) == 18  # still the paper's 18 cells: the stand-in adds no rows of its own
    for paper_cell in ("merge-easy", "merge-moderate", "merge-hard"):
        r = rows[(paper_cell, "Pure MPC")]
        assert r["row"] == PUBLISHED_MERGE_MPC.label and r["ours"]["success"]["count"] == 97
    # on the intersection, Pure MPC's own row, not the stand-in's
    r = rows[("intersection-easy", "Pure MPC")]
    assert "row" not in r and r["ours"]["success"]["count"] == 100
    assert "row" not in rows[("merge-easy", "MPC-RL")]
    md = lb.reproduction_markdown(board)
    assert "| merge-hard | Pure MPC* | merge-paper | 87.8 | 97.0 [" in md
    assert f'\\* Pure MPC measured on the row "{PUBLISHED_MERGE_MPC.label}"' in md
    assert "checked no collisions" in md
    # the main table keeps both Pure MPC rows as measured
    cells = {(c["agent"], c["scenario"]): c for c in board["cells"]}
    assert cells[("Pure MPC", "merge-paper")]["counts"]["success"] == 75


def test_an_ablation_board_has_no_reproduction_table():
    abl = get_suite("ablation")
    by_cell = {
        (a.label, c): {"episodes": 10, "counts": {"success": 5, "collision": 5}} for a in abl.agents for c in abl.cells
    }
    assert lb.reproduction(abl, by_cell) is None


def test_each_row_says_which_commit_ran_it(tmp_path, monkeypatch):
    suite = Suite(
        "rc", (SuiteAgent("lane_follow", "Follow"), SuiteAgent("idle", "Idle")), ("merge-easy",), 3, base_seed=0
    )
    new = records_for("Follow", "merge-easy", ["success"] * 3)
    for r in new:
        r["commit"] = "aaaaaaaaaa"
    old = records_for("Idle", "merge-easy", ["timeout"] * 3)  # episodes of before records carried a commit
    board = lb.build(suite, new + old)
    lb.validate(board)
    assert board["row_commits"] == {"Follow": ["aaaaaaaaaa"], "Idle": ["unrecorded"]}
    # a resumed board keeps what the previous board knew of rows whose episodes do not say
    kept = lb.build(suite, new + old, known_commits={"Idle": ["bbbbbbbbbb"], "Follow": ["cccccccccc"]})
    assert kept["row_commits"] == {"Follow": ["aaaaaaaaaa"], "Idle": ["bbbbbbbbbb"]}
    kept["git_commit"], kept["run"]["wall_time_s"] = "aaaaaaaaaa" + "0" * 30, 60.0
    header = lb.markdown(kept).splitlines()[4]
    assert "rows ran at: Follow aaaaaaaaaa; Idle bbbbbbbbbb" in header
    kept["row_commits"]["Idle"] = ["aaaaaaaaaa"]
    assert "rows ran at" not in lb.markdown(kept)  # one commit ran everything: the board's own
    # a real run records its commit in every episode, and --resume reads the previous board's rows
    monkeypatch.setattr(lb, "_episode_commit", lambda: "dddddddddd")
    out = tmp_path / "b"
    lb.run_suite(suite, str(out), workers=1, progress=False, agents=["Follow"])
    assert {json.loads(x)["commit"] for x in (out / "rc.episodes.jsonl").read_text().splitlines()} == {"dddddddddd"}
    board = json.loads((out / "rc.json").read_text())
    board["row_commits"]["Follow"] = ["eeeeeeeeee"]  # as if annotated: the records' own commit wins
    (out / "rc.json").write_text(json.dumps(board))
    resumed = lb.run_suite(suite, str(out), workers=1, progress=False, resume=True)
    assert resumed["row_commits"] == {"Follow": ["dddddddddd"], "Idle": ["dddddddddd"]}


def test_a_board_with_episodes_is_never_overwritten_unasked(tmp_path, capsys):
    from mabench.cli import main

    suite = Suite("keep", (SuiteAgent("idle", "Idle"),), ("merge-easy",), 3, base_seed=0)
    lb.run_suite(suite, str(tmp_path), workers=1, progress=False)
    path = tmp_path / "keep.episodes.jsonl"
    before = path.read_text()
    with pytest.raises(MabenchError, match="--resume to keep them.*--overwrite"):
        lb.run_suite(suite, str(tmp_path), workers=1, progress=False)
    assert path.read_text() == before
    lb.run_suite(suite, str(tmp_path), workers=1, progress=False, overwrite=True)
    assert len(path.read_text().splitlines()) == 3
    # a damaged line in the middle: the intact records after it are kept, the file as it was beside it
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], lines[1][:15], lines[2]]) + "\n")
    board = lb.run_suite(suite, str(tmp_path), workers=1, progress=False, resume=True)
    assert board["complete"] and board["episodes_run"] == 3
    assert "1 line(s) are not episode records (line 2)" in capsys.readouterr().err
    assert (tmp_path / "keep.episodes.jsonl.damaged").read_text().splitlines()[1] == lines[1][:15]
    # a record of the wrong shape is skipped the same way, not a traceback, and so is a line that is not UTF-8
    path.write_text("\n".join([lines[0], "[1, 2, 3]", '{"scenario": "merge-easy"}', lines[2]]) + "\n")
    assert len(lb.load_jsonl(str(path))) == 2
    path.write_bytes(b"\n".join([lines[0].encode(), b"\xff\xfe{", lines[2].encode()]) + b"\n")
    assert len(lb.load_jsonl(str(path))) == 2
    # a board that is not UTF-8, or a directory, is one line too
    (tmp_path / "bad.json").write_bytes(b"\xff\xfe")
    for bad, message in ((tmp_path / "bad.json", "is not valid JSON"), (tmp_path, "is a directory")):
        with pytest.raises(MabenchError, match=message):
            lb.read_board(str(bad))
    # --check runs the whole suite afresh: the options of a run are refused, not ignored
    assert main(["leaderboard", "--suite", "ci", "--check", "--agents", "mpc", "--resume"]) == 2
    assert "it takes no --agents, --resume" in capsys.readouterr().err
    # the command line: an empty --agents list is refused, before the output directory is made
    assert main(["leaderboard", "--suite", "ci", "--agents", ",", "--out", str(tmp_path / "new")]) == 2
    assert "expected comma-separated row names" in capsys.readouterr().err and not (tmp_path / "new").exists()


def test_a_checkout_with_uncommitted_changes_is_marked_dirty(monkeypatch):
    from mabench import provenance

    head = "0123456789" + "a" * 30
    answers = {("rev-parse", "HEAD"): head, ("status", "--porcelain", "--untracked-files=no"): ""}
    monkeypatch.setattr(provenance, "_git", lambda *args: answers[args])
    assert provenance.git_commit() == head and provenance.short_commit(head) == "0123456789"
    answers[("status", "--porcelain", "--untracked-files=no")] = " M mabench/agents/mpc/plus.py"
    assert provenance.git_commit() == head + "-dirty"
    assert provenance.short_commit(provenance.git_commit()) == "0123456789-dirty"
    answers[("rev-parse", "HEAD")] = None  # not a git checkout
    assert provenance.git_commit() is None


def test_add_agent_puts_a_row_beside_a_suites_committed_rows(tmp_path, monkeypatch, capsys):
    """`--add-agent` runs only the added row on the suite's cells and seeds; with the suite's episodes
    file and --resume the board holds both, and the same agent and options as a row is refused."""
    from mabench.cli import main
    from mabench.evaluation import suites

    suite = Suite("addto", (SuiteAgent("idle", "Idle"),), ("merge-easy",), 2, base_seed=0)
    monkeypatch.setitem(suites.SUITES, "addto", suite)
    out = str(tmp_path)
    assert main(["leaderboard", "--suite", "addto", "--out", out, "--no-progress"]) == 0
    committed = (tmp_path / "addto.episodes.jsonl").read_text()
    argv = ["leaderboard", "--suite", "addto", "--out", out, "--no-progress", "--resume"]
    argv += ["--add-agent", "lane_follow", "--add-agent-option", "speed=5"]
    assert main(argv) == 0
    board = json.loads((tmp_path / "addto.json").read_text())
    assert board["complete"] and board["episodes_run"] == 4
    assert [a["label"] for a in board["suite"]["agents"]] == ["Idle", "lane_follow (speed=5)"]
    assert (
        board["suite"]["agents"][1]["package"].startswith("mabench ") and "package" not in board["suite"]["agents"][0]
    )
    assert (tmp_path / "addto.episodes.jsonl").read_text().startswith(committed)  # the suite's rows kept, not re-run
    assert {c["agent"] for c in board["cells"]} == {"Idle", "lane_follow (speed=5)"}
    capsys.readouterr()
    for extra, message in (
        (["--add-agent", "idle"], "already has that agent with these options, as row 'Idle'"),
        (["--add-agent", "lane_folow"], "Did you mean 'lane_follow'?"),
        (["--add-agent-option", "speed=5"], "give the --add-agent NAME it is for before it"),
    ):
        assert main(["leaderboard", "--suite", "addto", "--out", out, "--resume", *extra]) == 2
        assert message in capsys.readouterr().err
    # a later run adds two more rows (each with its own options); the row added before stays, not re-run
    argv = ["leaderboard", "--suite", "addto", "--out", out, "--no-progress", "--resume"]
    argv += ["--add-agent", "lane_follow", "--add-agent-option", "speed=8", "--add-agent", "mpc"]
    argv += ["--add-agent-option", "v_ref=6"]
    before = (tmp_path / "addto.episodes.jsonl").read_text()
    assert main(argv) == 0
    board = json.loads((tmp_path / "addto.json").read_text())
    labels = ["Idle", "lane_follow (speed=5)", "lane_follow (speed=8)", "mpc (v_ref=6)"]
    assert [a["label"] for a in board["suite"]["agents"]] == labels and board["complete"]
    assert board["episodes_run"] == 8 and (tmp_path / "addto.episodes.jsonl").read_text().startswith(before)
    assert main(["leaderboard", "--suite", "addto", "--out", out, "--no-progress", "--resume"]) == 0  # a rebuild
    assert [a["label"] for a in json.loads((tmp_path / "addto.json").read_text())["suite"]["agents"]] == labels
    # a new version of an added agent (same agent and options, another label) replaces its row: the old
    # row's episodes stay in the file, off the board
    path, board_path = tmp_path / "addto.episodes.jsonl", tmp_path / "addto.json"
    old_label = "lane_follow (speed=8) [old-dist 0.1]"
    path.write_text(path.read_text().replace('"lane_follow (speed=8)"', json.dumps(old_label)))
    board_path.write_text(board_path.read_text().replace('"lane_follow (speed=8)"', json.dumps(old_label)))
    argv = ["leaderboard", "--suite", "addto", "--out", out, "--no-progress", "--resume"]
    assert main([*argv, "--add-agent", "lane_follow", "--add-agent-option", "speed=8"]) == 0
    rows = [a["label"] for a in json.loads(board_path.read_text())["suite"]["agents"]]
    assert rows == ["Idle", "lane_follow (speed=5)", "mpc (v_ref=6)", "lane_follow (speed=8)"]
    assert old_label in path.read_text()
    capsys.readouterr()
    assert main(["leaderboard", "--suite", "addto", "--add-agent", "lane_follow"]) == 2
    assert "give --out DIR" in capsys.readouterr().err
    assert main(["leaderboard", "--suite", "ablation", "--add-agent", "idle", "--out", out]) == 2
    assert "an added agent has none: add it to another suite" in capsys.readouterr().err


def test_stale_episodes_of_a_row_not_run_stay_in_the_file(tmp_path, capsys):
    """A row whose checkpoint changed since is re-run when this run runs it; a row it does not run
    keeps its episodes in the file (off the board) instead of losing them."""
    import shutil

    base = default_checkpoint("ppo")
    for ext in (".json", ".safetensors"):
        shutil.copyfile(base + ext, tmp_path / f"policy{ext}")
    suite = Suite(
        "stale",
        (SuiteAgent("idle", "Idle"), SuiteAgent("ppo", "Mine", {"checkpoint": str(tmp_path / "policy.json")})),
        ("merge-easy",),
        1,
        base_seed=0,
    )
    out = tmp_path / "b"
    lb.run_suite(suite, str(out), progress=False)
    meta = json.loads((tmp_path / "policy.json").read_text())
    (tmp_path / "policy.json").write_text(json.dumps({**meta, "sha256": "0" * 64}))  # retrained since
    capsys.readouterr()
    board = lb.run_suite(suite, str(out), progress=False, resume=True, agents=["Idle"])
    assert "kept in the file, left off the board" in capsys.readouterr().err
    assert counts(board)[("Mine", "merge-easy")] == {k: 0 for k in counts(board)[("Mine", "merge-easy")]}
    assert sum(json.loads(line)["agent"] == "Mine" for line in (out / "stale.episodes.jsonl").open()) == 1


def test_describe_ignores_a_json_that_is_not_a_checkpoint(tmp_path):
    from mabench.agents.checkpoint import describe

    (tmp_path / "list.json").write_text("[1, 2]")
    assert describe("ppo", {"checkpoint": str(tmp_path / "list.json")}) is None


def test_resume_needs_the_episodes_file_a_readable_board_and_address_needs_ray(tmp_path, capsys):
    import os

    from mabench.cli import main

    out = str(tmp_path / "typo")
    assert main(["leaderboard", "--suite", "ci", "--out", out, "--resume"]) == 2
    assert "--resume: no episodes file" in capsys.readouterr().err
    assert main(["leaderboard", "--suite", "ci", "--out", out, "--address", "1.2.3.4:6379"]) == 2
    assert "--address is for --backend ray" in capsys.readouterr().err
    os.makedirs(out)
    (tmp_path / "typo" / "ci.episodes.jsonl").write_text("")
    (tmp_path / "typo" / "ci.json").write_text('{"schema_version": "2.4", "cel')  # cut short
    assert main(["leaderboard", "--suite", "ci", "--out", out, "--resume"]) == 2
    err = capsys.readouterr().err
    assert "cannot be read as a board (it is not JSON: " in err and "for any rows that earlier --add-agent" in err


def test_an_added_checkpoint_trained_with_k_cars_is_in_distribution_on_its_k_cell(tmp_path):
    import shutil

    from mabench.evaluation.suites import added_agent

    base = default_checkpoint("ppo")
    for ext in (".json", ".safetensors"):
        shutil.copyfile(base + ext, tmp_path / f"policy{ext}")
    meta = json.loads((tmp_path / "policy.json").read_text())
    (tmp_path / "policy.json").write_text(json.dumps({**meta, "controlled_vehicles": 4}))
    row = added_agent("ppo", {"checkpoint": str(tmp_path / "policy.json")})
    assert row.trained_on == "intersection-hard@4"
    assert added_agent("ppo").trained_on == "intersection-hard"  # the shipped one: one car


def test_a_reproduction_row_without_episodes_keeps_every_column():
    board = json.loads(open(os.path.join(os.path.dirname(__file__), "..", "leaderboards", "paper.json")).read())
    row = board["reproduction"]["rows"][0]
    row["episodes"], row["two_sample_p"] = 0, {"success": None, "collision": None}
    for metric in ("success", "collision"):
        row["ours"][metric]["rate"] = None
    table = [line for line in lb.reproduction_markdown(board).splitlines() if line.startswith("| intersection-easy")]
    assert {line.count("|") for line in table} == {10}


def test_an_interrupted_run_counts_only_the_suites_own_episodes(tmp_path, monkeypatch):
    suite = Suite("cut", (SuiteAgent("idle", "Idle"),), ("merge-easy",), 3, base_seed=0)
    lb.run_suite(suite, str(tmp_path), workers=1, progress=False)
    path = tmp_path / "cut.episodes.jsonl"
    lines = path.read_text().splitlines()
    foreign = [json.dumps({**json.loads(lines[0]), "seed": 50 + i}) for i in range(5)]  # not episodes of the suite
    path.write_text("\n".join([lines[0], *foreign]) + "\n")  # seeds 1 and 2 still to run

    def stop(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(lb, "execute", stop)
    with pytest.raises(
        KeyboardInterrupt, match=r"0 of the 2 episodes this run had to run finished; 1 of the suite's 3"
    ):
        lb.run_suite(suite, str(tmp_path), workers=1, progress=False, resume=True)


def _records(agent, cell, outcomes, **extra):
    return [
        {"agent": agent, "scenario": cell, "seed": s, "outcome": o, "steps": 50, "return": 1.0, **extra}
        for s, o in enumerate(outcomes)
    ]


def test_error_episodes_are_left_out_of_the_tests_and_the_reproduction_table():
    """An episode whose agent failed has no outcome: a row that could not be built gets no verdicts
    (it read as 0 % success and 0 % collision, significantly different from every other row)."""
    rows = (SuiteAgent("mpc", "Pure MPC"), SuiteAgent("ppo", "Pure PPO", trained_on="intersection-hard"))
    cells = ("intersection-easy", "intersection-hard")
    suite = Suite("syn", rows, cells, 30, base_seed=0)
    played = ["success" if s % 4 else "collision" for s in range(30)]
    records = [r for c in cells for r in _records("Pure MPC", c, played)]
    records += [r for c in cells for r in _records("Pure PPO", c, ["error"] * 30, error="no checkpoint")]
    board = lb.build(suite, records)
    assert board["comparisons"] == [] and all(c["verdict"] != "supported" for c in board["claims"])
    ppo = [r for r in board["reproduction"]["rows"] if r["agent"] == "Pure PPO"]
    assert ppo and all(r["episodes"] == 0 and not any(r["outside"].values()) for r in ppo)
    assert {c["counts"]["error"] for c in board["cells"] if c["agent"] == "Pure PPO"} == {30}  # still counted
    # one failed episode among played ones: the test counts the 29 that were played
    records[-30:] = _records("Pure PPO", "intersection-hard", ["error"] + played[1:])
    records[-30]["error"] = "solver crashed"
    records[-60:-30] = _records("Pure PPO", "intersection-easy", played)
    hard = [
        r
        for r in lb.build(suite, records)["comparisons"]
        if r["scope"] == "intersection-hard" and r["metric"] == "success"
    ]
    assert hard[0]["a_rate"] == sum(o == "success" for o in played[1:]) / 29


def test_a_pooled_comparison_waits_until_both_rows_have_every_cell():
    """On an incomplete board the pooled scope would add up other cells for each row: two rows
    identical on every shared episode came out significantly different."""
    rows = (SuiteAgent("mpc", "Pure MPC"), SuiteAgent("mpc_rl", "MPC-RL", trained_on="intersection-hard"))
    suite = Suite("syn", rows, ("intersection-easy", "intersection-hard"), 20, base_seed=0)
    records = _records("Pure MPC", "intersection-easy", ["success"] * 20)
    records += _records("Pure MPC", "intersection-hard", ["collision"] * 20)
    records += _records("MPC-RL", "intersection-easy", ["success"] * 20)  # not yet run on -hard
    scopes = {r["scope"] for r in lb.build(suite, records)["comparisons"]}
    assert scopes == {"intersection-easy"}
    records += _records("MPC-RL", "intersection-hard", ["collision"] * 20)
    pooled = [r for r in lb.build(suite, records)["comparisons"] if r["scope"] == "intersection (pooled)"]
    assert pooled and all(r["a_rate"] == r["b_rate"] for r in pooled)


def test_the_episode_level_tests_leave_error_episodes_out_too():
    """A multi-agent cell's every-car / any-collision / deadlock tests count only the episodes played."""
    rows = (SuiteAgent("lane_follow", "LF"), SuiteAgent("idle", "Idle"))
    suite = Suite("syn", rows, ("merge-easy@2",), 4, base_seed=0)
    standing = {"ego": {"outcome": "timeout", "speed": 0.0}, "agent_1": {"outcome": "timeout", "speed": 0.0}}
    records = []
    for label in ("LF", "Idle"):
        for seed in range(4):
            failed = label == "Idle" and seed < 2
            cars = {a: {"outcome": "error" if failed else c["outcome"], "steps": 5, "return": 0.0,
                        "speed": None if failed else c["speed"]} for a, c in standing.items()}  # fmt: skip
            records.append(
                {
                    "agent": label,
                    "scenario": "merge-easy@2",
                    "seed": seed,
                    "steps": 5,
                    "return": 0.0,
                    "agents": cars,
                    "outcome": "error" if failed else "timeout",
                    **({"error": "synthetic"} if failed else {}),
                }  # fmt: skip
            )
    deadlock = [r for r in lb.build(suite, records)["comparisons"] if r["metric"] == "deadlock"]
    assert [(r["a"], r["a_rate"], r["b_rate"]) for r in deadlock] == [("Idle", 1.0, 1.0)]
