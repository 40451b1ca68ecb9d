"""Leaderboard: paired suites, reproducibility across workers/backends, schema, check, resume."""
import copy
import json

import pytest

from mabench.agents.checkpoint import default_checkpoint
from mabench.errors import MabenchError, UnknownNameError
from mabench.evaluation import leaderboard as lb
from mabench.evaluation.suites import SUITES, Suite, SuiteAgent, get_suite

TINY = Suite(
    "tiny",
    (SuiteAgent("lane_follow", "Follow", {"speed": 12.0}), SuiteAgent("idle", "Idle"), SuiteAgent("ppo", "PPO?", {"checkpoint": "/nonexistent/policy"}, "intersection-hard")),
    ("intersection-easy", "merge-easy"),
    2,
    base_seed=5,
)


def counts(board):
    return {(c["agent"], c["scenario"]): c["counts"] for c in board["cells"]}


def test_builtin_suites():
    paper = get_suite("paper")
    assert len(paper.tasks()) == 18_000
    assert {a.name for a in paper.agents} == {"mpc", "ppo", "mpc_rl"} and len(paper.cells) == 6
    ci = get_suite("ci")
    assert ci.cells == paper.cells and ci.agents == paper.agents and ci.episodes < 10
    # paired: every agent sees the same seeds in every cell
    seeds = {(a.label, c): [] for a in ci.agents for c in ci.cells}
    for a, c, s in ci.tasks():
        seeds[(a.label, c)].append(s)
    assert len({tuple(v) for v in seeds.values()}) == 1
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
    changed["cells"][0]["step_time_ms"]["median"] = 123.0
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


def test_resume_reruns_episodes_of_another_checkpoint(tmp_path, monkeypatch):
    out = tmp_path / "b"
    monkeypatch.setattr(lb, "_checkpoint_ids", lambda suite: {a.label: ("old" if a.label == "Follow" else None) for a in suite.agents})
    first = lb.run_suite(TINY, str(out), workers=1, progress=False)
    lines = [json.loads(x) for x in (out / "tiny.episodes.jsonl").read_text().splitlines()]
    assert {r.get("checkpoint") for r in lines if r["agent"] == "Follow"} == {"old"}
    # a new policy is shipped for "Follow": its episodes are run again, the others are kept
    monkeypatch.setattr(lb, "_checkpoint_ids", lambda suite: {a.label: ("new" if a.label == "Follow" else None) for a in suite.agents})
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
    suite = get_suite("ci")
    local = lb.run_suite(suite, str(tmp_path / "local"), workers=2, progress=False)
    ray_board = lb.run_suite(suite, str(tmp_path / "ray"), workers=2, backend="ray", progress=False)
    assert counts(ray_board) == counts(local)
    assert ray_board["run"]["backend"] == "ray"


def test_comparisons_put_the_later_agent_first_like_the_paper():
    # "MPC-RL vs Pure MPC" (the paper's framing): the relative change is MPC-RL's gain.
    paper = get_suite("paper")
    rates = {"Pure MPC": 0.5, "Pure PPO": 0.1, "MPC-RL": 0.6}
    by_cell = {}
    for a in paper.agents:
        for c in paper.cells:
            k = int(100 * rates[a.label])
            by_cell[(a.label, c)] = {"episodes": 100, "counts": {"success": k, "collision": 100 - k}}
    rows = lb._comparisons(paper, by_cell)
    pairs = {(r["a"], r["b"]) for r in rows}
    assert pairs == {("Pure PPO", "Pure MPC"), ("MPC-RL", "Pure MPC"), ("MPC-RL", "Pure PPO")}
    row = next(r for r in rows if (r["a"], r["b"], r["metric"], r["scope"]) == ("MPC-RL", "Pure MPC", "success", "intersection (pooled)"))
    assert row["a_rate"] == pytest.approx(0.6) and row["b_rate"] == pytest.approx(0.5)
    assert row["relative_change"] == pytest.approx(0.2)
    assert 0 < row["p"] <= row["p_holm"] <= 1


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
