"""``mabench leaderboard --suite NAME``: run a suite, write the leaderboard, or check it."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

from mabench._io import make_out_dir


def add_parser(sub, help_text: str) -> None:
    from mabench.cli._types import _positive_int

    p = sub.add_parser("leaderboard", help=help_text)
    p.add_argument("--suite", required=True, help="suite name: paper, marl, robustness, sweep, ablation, ci")
    p.add_argument("--workers", type=_positive_int, default=1, help="processes (local) or CPUs (ray); default 1")
    p.add_argument(
        "--backend", default="local", choices=["local", "ray"], help="local processes, or a Ray cluster (ray)"
    )
    p.add_argument("--address", default=None, help="address of an existing Ray cluster (ray backend)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from <out>/<suite>.episodes.jsonl (with nothing left to run: rebuild the board from it)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start over: discard the episodes already in <out>/<suite>.episodes.jsonl",
    )
    p.add_argument("--out", default=None, help="output directory (default: leaderboards)")
    p.add_argument(
        "--check",
        action="store_true",
        help="regenerate in a temporary directory and compare outcome counts with <out>/<suite>.json",
    )
    p.add_argument(
        "--agents",
        default=None,
        help="comma-separated rows to run (agent names, e.g. mpc,mpc_plus; default all); "
        "the board covers the whole suite and is complete once every row has run (--resume adds rows)",
    )
    p.add_argument(
        "--add-agent",
        action=_AddAgent,
        dest="added",
        metavar="NAME",
        help="a registered agent that is not a row of the suite (e.g. your plugin's, or a checkpoint of yours), added "
        "as one more row on the suite's cells and seeds (repeatable; needs --out; only the added rows run unless "
        "--agents says otherwise; rows added by earlier runs stay with --resume: copy leaderboards/<suite>.json and "
        "<suite>.episodes.jsonl into --out and add --resume to have the suite's rows beside them)",
    )
    p.add_argument(
        "--add-agent-option",
        action=_AddAgentOption,
        dest="added",
        metavar="KEY=VALUE",
        help="option of the --add-agent given before it (repeatable)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(handler=cmd_leaderboard)


class _AddAgent(argparse.Action):
    """``--add-agent NAME``: a new row, which the ``--add-agent-option`` values after it configure."""

    def __call__(self, parser, namespace, value, option_string=None):
        namespace.added = [*(namespace.added or []), (value, [])]


class _AddAgentOption(argparse.Action):
    def __call__(self, parser, namespace, value, option_string=None):
        if not namespace.added:  # refused by _added_rows, in one line
            namespace.added = [(None, [])]
        namespace.added[-1][1].append(value)


def _added_rows(args) -> list:
    """The rows of ``--add-agent`` (each with the ``--add-agent-option`` values given after it)."""
    from mabench.errors import MabenchError
    from mabench.evaluation.suites import added_agent
    from mabench.options import parse_key_values

    for name, pairs in args.added or []:
        if name is None:
            raise MabenchError(f"--add-agent-option {pairs[0]}: give the --add-agent NAME it is for before it")

    return [added_agent(name, parse_key_values(pairs, "--add-agent-option")) for name, pairs in (args.added or [])]


def _check_added(rows, suite) -> None:
    """Each added row's agent and options can be made on the suite's first cell (before any episode)."""
    from mabench.evaluation.episode import RunSpec
    from mabench.evaluation.suites import parse_cell

    scenario, k, scenario_options = parse_cell(suite.cells[0])
    for row in rows:
        RunSpec(
            agent=row.name,
            scenario=scenario,
            episodes=1,
            controlled_vehicles=k,
            agent_options=dict(row.options),
            scenario_options=scenario_options,
        ).validate()


def cmd_leaderboard(args) -> int:
    from mabench.errors import MabenchError
    from mabench.evaluation import leaderboard as lb
    from mabench.evaluation.suites import added_rows_of, get_suite, with_added_agents

    suite = get_suite(args.suite)
    if args.workers < 1:
        raise MabenchError(f"--workers must be positive, got {args.workers}")
    added = _added_rows(args)
    if args.check:
        given = [
            f
            for f, on in (
                ("--agents", args.agents is not None),
                ("--resume", args.resume),
                ("--overwrite", args.overwrite),
                ("--add-agent", bool(added)),
            )
            if on
        ]
        if given:
            raise MabenchError(
                f"--check runs the whole suite afresh in a temporary directory and compares it with the committed "
                f"board; it takes no {', '.join(given)}"
            )
    if args.out is None:
        if added:
            raise MabenchError(
                "--add-agent writes a board that is not the suite's own: give --out DIR (to have the suite's rows "
                f"beside yours, copy leaderboards/{suite.name}.json and {suite.name}.episodes.jsonl into it and add --resume)"
            )
        args.out = "leaderboards"
    if args.check:
        committed = lb.read_board(os.path.join(args.out, f"{suite.name}.json"))
        with tempfile.TemporaryDirectory() as tmp:
            fresh = lb.run_suite(suite, tmp, args.workers, args.backend, args.address, progress=not args.no_progress)
        diff = lb.diff_boards(committed, fresh)
        if diff:
            print(
                f"leaderboard {suite.name!r} differs from {os.path.join(args.out, suite.name + '.json')}:",
                file=sys.stderr,
            )
            for line in diff:
                print(f"  {line}", file=sys.stderr)
            return 1
        print(f"leaderboard {suite.name!r}: all {len(fresh['cells'])} cells reproduce the committed outcome counts")
        return 0
    if args.resume and args.overwrite:
        raise MabenchError("--resume keeps the episodes already run and --overwrite discards them: give one")
    if args.resume and not os.path.exists(lb.jsonl_path(args.out, suite)):
        raise MabenchError(
            f"--resume: no episodes file {lb.jsonl_path(args.out, suite)!r} to continue (is --out right?); run without "
            f"--resume to start the suite there, or copy leaderboards/{suite.name}.json and "
            f"{suite.name}.episodes.jsonl into it to add rows beside the committed ones"
        )
    board_path = os.path.join(args.out, f"{suite.name}.json")
    if args.resume and os.path.exists(board_path) and not lb._previous_board(args.out, suite):
        try:
            with open(board_path, encoding="utf-8") as fh:
                json.load(fh)
            why = f"it is not a board of suite {suite.name!r}"
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            why = f"it is not JSON: {exc}"
        raise MabenchError(
            f"--resume: {board_path!r} cannot be read as a board ({why}). --resume reads it for any rows that "
            "earlier --add-agent runs put on the board (their episodes are in the episodes file): restore it, or "
            "delete it to rebuild the board from the episodes file (without such rows)"
        )
    if args.address is not None and args.backend != "ray":
        raise MabenchError(f"--address is for --backend ray (an existing Ray cluster); got --backend {args.backend}")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise MabenchError(f"--out {args.out!r} is a file; expected a directory for the board's files")
    kept = []  # rows that earlier --add-agent runs put on the board a --resume continues: they stay on it
    if args.resume:
        # an added row replaces a kept one of the same agent and options (e.g. a plugin's new version): the
        # old row's episodes stay in the file, off the board
        new = {a.label for a in added} | {(a.name, json.dumps(a.options, sort_keys=True)) for a in added}
        kept = [
            r
            for r in added_rows_of(lb._previous_board(args.out, suite))
            if r.label not in new and (r.name, json.dumps(r.options, sort_keys=True)) not in new
        ]
    if added or kept:
        suite = with_added_agents(suite, kept + added)
        _check_added(added, suite)  # an agent that cannot be made fails before any episode
    # with --add-agent: only the added rows, unless --agents; rows kept from earlier runs are not run again
    # (their agent may be another version by now): give --add-agent again, or name them in --agents
    agents = [a.label for a in added] or ([a.label for a in suite.agents if a not in kept] if kept else None)
    if args.agents is not None:
        agents = [a.strip() for a in args.agents.split(",") if a.strip()]
        if not agents:
            raise MabenchError(f"--agents: expected comma-separated row names, e.g. mpc,mpc_plus, got {args.agents!r}")
    ran = {a.label for a in lb.select_agents(suite, agents)}  # unknown names fail before any episode
    if args.backend == "ray":
        lb.require_ray()  # before the output directory is made
    make_out_dir(args.out)
    try:
        board = lb.run_suite(
            suite,
            args.out,
            args.workers,
            args.backend,
            args.address,
            resume=args.resume,
            progress=not args.no_progress,
            agents=agents,
            overwrite=args.overwrite,
        )
    except KeyboardInterrupt as exc:
        detail = str(exc)
        if "--resume" not in detail:  # e.g. a second Ctrl-C, while the board was being written
            detail = (detail + "; " if detail else "") + (
                f"the finished episodes are safe in {lb.jsonl_path(args.out, suite)}; the same command with "
                "--resume continues and rebuilds the board"
            )
        print(f"interrupted: {detail}", file=sys.stderr)
        return 130
    print(
        f"wrote {os.path.join(args.out, suite.name)}.json, {suite.name}.md and plots "
        f"({board['episodes_run']} episodes{'' if board['complete'] else ', incomplete'}, {board['run']['wall_time_s']:.0f} s)"
    )
    failed = [c for c in board["cells"] if c["counts"].get("error") and c["agent"] in ran]  # this command's rows
    if failed:  # as mabench run: the board is written, and the command says so and fails
        c = failed[0]
        print(
            f"error: {sum(c['counts']['error'] for c in failed)} episode(s) ended with an error, in "
            f"{len(failed)} cell(s), e.g. {c['agent']} on {c['scenario']}: {(c.get('errors') or ['?'])[0]}",
            file=sys.stderr,
        )
        return 1
    return 0
