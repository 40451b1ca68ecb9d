"""The ``mabench`` command line.

    mabench list
    mabench run --agent mpc --scenario intersection-hard --episodes 100 --workers 2 --out run.json
    mabench render --agent mpc --scenario intersection-hard --seed 3 --out episode.gif
    mabench compare runs/mpc_intersection-hard.json runs/mpc_plus_intersection-hard.json

A user mistake (unknown name, bad value, unwritable path) prints one line and exits with 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

from mabench.cli._types import _int_range, _positive_int, _seed
from mabench.errors import MabenchError
from mabench.options import parse_key_values as _parse_options


class _Parser(argparse.ArgumentParser):
    """argparse with a close match for a misspelt choice (``--agent mcp_rl``: did you mean 'mpc_rl'?)."""

    def error(self, message: str):
        import difflib
        import re

        found = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if found:
            choices = re.findall(r"'([^']*)'", found.group(2))
            close = difflib.get_close_matches(found.group(1), choices, n=1, cutoff=0.4)
            if close:
                message += f"; did you mean {close[0]!r}?"
        super().error(message)


def _unrecognized(parser: argparse.ArgumentParser, args, extras: list[str]) -> None:
    """Refuse ``extras`` through the subcommand's parser, with the close match of each option."""
    import difflib

    # keyed by the subcommand's name; looked up with args.command, None without a subcommand
    choices: dict[Any, argparse.ArgumentParser] = next(
        a for a in parser._actions if isinstance(a, argparse._SubParsersAction)
    ).choices
    sub = choices.get(getattr(args, "command", None), parser)
    options = [s for a in sub._actions for s in a.option_strings]
    hints = []
    for extra in extras:
        close = (
            difflib.get_close_matches(extra.split("=")[0], options, n=1, cutoff=0.6) if extra.startswith("-") else []
        )
        hints.append(f"{extra} (did you mean {close[0]}?)" if close else extra)
    sub.error("unrecognized arguments: " + " ".join(hints))


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mabench")
    except PackageNotFoundError:  # pragma: no cover
        return "unknown"


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="mabench", description="Multi-agent driving benchmark: scenarios, agents, leaderboards.")
    p.add_argument("--version", action="version", version=f"mabench {_version()}")
    sub = p.add_subparsers(dest="command", required=True)

    sub.add_parser("list", help="show every registered scenario and agent, and where it comes from")

    def common(q):
        q.add_argument("--agent", required=True, help="agent name (see `mabench list`)")
        q.add_argument("--scenario", required=True, help="scenario id, e.g. intersection-hard")
        q.add_argument(
            "--agent-option",
            action="append",
            metavar="KEY=VALUE",
            help="option passed to the agent factory (repeatable)",
        )
        q.add_argument(
            "--scenario-option", action="append", metavar="KEY=VALUE", help="scenario parameter override (repeatable)"
        )
        q.add_argument(
            "--controlled-vehicles",
            type=_positive_int,
            default=1,
            help="1 = ego only; K > 1: ego plus K-1 traffic agents",
        )
        q.add_argument("--traffic-agent", default=None, help="agent driving the K-1 traffic agents (default: --agent)")
        q.add_argument(
            "--traffic-option",
            action="append",
            metavar="KEY=VALUE",
            help="option passed to the traffic agents' factory (repeatable; default: the --agent-option values "
            "when the traffic agents are the --agent, none for another --traffic-agent)",
        )

    r = sub.add_parser("run", help="evaluate an agent on a scenario")
    common(r)
    r.add_argument("--episodes", type=_positive_int, default=100, help="episodes (seeds SEED .. SEED+N-1; default 100)")
    r.add_argument("--seed", type=_seed, default=0, help="base seed (>= 0; default 0)")
    r.add_argument(
        "--workers", type=_positive_int, default=1, help="processes (default 1; results are identical for any count)"
    )
    r.add_argument(
        "--out",
        default=None,
        help="result JSON path (default: runs/<agent>_<scenario>.json, with @K for K controlled cars)",
    )
    r.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    r.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted or killed run with the same --out and options: keep the episodes in its "
        "episodes stream (runs/x.episodes.jsonl for --out runs/x.json) and run only the missing seeds",
    )

    v = sub.add_parser("render", help="write an animated GIF of one episode")
    common(v)
    v.add_argument("--seed", type=_seed, default=0, help="the episode's seed (>= 0; default 0)")
    v.add_argument("--out", default="episode.gif", help="the animated GIF's path (.gif; default episode.gif)")
    v.add_argument(
        "--fps", type=_int_range(1, 50), default=10, help="frames per second of the GIF (1-50; 10 is real time)"
    )

    c = sub.add_parser(
        "compare",
        help="compare two runs of one scenario on the seeds both ran (paired McNemar tests)",
        description="Compare two result files of `mabench run` of the same scenario, paired by seed: per outcome "
        "the two rates with Wilson intervals, the exact McNemar test (Holm-corrected over the outcomes) and "
        "Fisher's exact test.",
    )
    c.add_argument("a", help="run result A (.json of `mabench run`)")
    c.add_argument("b", help="run result B (.json of `mabench run`, same scenario and seeds)")
    c.add_argument("--out", default=None, help="also write the comparison as JSON to this path")

    from mabench.cli import leaderboard, plot, train

    train.add_parser(sub, "train a PPO or MPC-RL policy")
    leaderboard.add_parser(sub, "run a leaderboard suite")
    plot.add_parser(sub, "plot training curves")
    return p


def cmd_list(args) -> int:
    from mabench import registry

    print("Scenarios:")
    for sid, spec in registry.scenario_specs().items():
        print(f"  {sid:<24} {spec.description}  [{spec.distribution}]")
    for family, error in registry.scenario_plugin_errors().items():
        print(f"  {family + '-*':<24} (cannot load: {error})")
    print("Agents:")
    for name, agent_spec in registry.agent_specs().items():
        try:
            description = agent_spec.description
        except MabenchError as exc:
            description = f"(cannot load: {exc})"
        print(f"  {name:<24} {description}  [{agent_spec.distribution}]")
    for name, ignored in registry.agent_name_clashes().items():
        print(
            f"  note: agent {name!r} is also registered by {', '.join(ignored)}, which is ignored "
            f"(give that entry point another name)"
        )
    return 0


def _spec(args, episodes: int, seed: int):
    from mabench.evaluation.episode import RunSpec

    return RunSpec(
        agent=args.agent,
        scenario=args.scenario,
        episodes=episodes,
        seed=seed,
        controlled_vehicles=args.controlled_vehicles,
        traffic_agent=args.traffic_agent,
        agent_options=_parse_options(args.agent_option, "--agent-option"),
        traffic_options=_parse_options(args.traffic_option, "--traffic-option"),
        scenario_options=_parse_options(args.scenario_option, "--scenario-option"),
    )


def default_run_path(spec) -> str:
    """``runs/<agent>_<scenario>.json``, ``runs/<agent>_<scenario>@<k>.json`` with k controlled cars
    (the leaderboard's cell name), so the two commands of the README's quick start keep both files."""
    k = spec.controlled_vehicles
    return os.path.join("runs", f"{spec.agent}_{spec.scenario}{f'@{k}' if k and k > 1 else ''}.json")


def _refuse_other_options(out: str, spec) -> None:
    """The default path holds a result of other options (the name carries only agent, scenario and
    K): refuse to replace it, rather than lose it without a word."""
    import json

    try:
        with open(out, encoding="utf-8") as fh:
            old = json.load(fh)
    except (OSError, ValueError):
        return
    if not isinstance(old, dict):
        return
    from mabench.evaluation.runner import run_options

    new = json.loads(json.dumps(run_options(spec)))  # as read back from a file
    differ = [k for k in new if (old.get(k) or None) != (new[k] or None)]
    if differ:
        detail = "; ".join(f"{k} {old.get(k)!r} there, {new[k]!r} now" for k in differ)
        raise MabenchError(
            f"{out} holds a run with other options ({detail}): give --out for this one to keep both, "
            "or delete that file"
        )


def _refuse_other_files(out: str) -> None:
    """``--out`` names a file that is not a run result (a checkpoint, a board, data): refuse to
    replace it. A run result, or an empty file, is replaced as before."""
    import json

    if not os.path.isfile(out) or os.path.getsize(out) == 0:
        return
    try:
        with open(out, encoding="utf-8") as fh:
            old = json.load(fh)
    except (OSError, ValueError):
        old = None
    if isinstance(old, dict) and str(old.get("schema", "")).startswith("mabench.run/"):
        return
    what = f" (a file of schema {old['schema']!r})" if isinstance(old, dict) and "schema" in old else ""
    raise MabenchError(
        f"--out {out!r} exists and is not a result of `mabench run`{what}: give another --out, "
        "or delete that file to replace it"
    )


def cmd_run(args) -> int:
    from mabench._io import check_writable, exclusive, make_out_dir
    from mabench.evaluation import runner

    spec = _spec(args, args.episodes, args.seed)
    spec.validate()  # unknown agent/scenario/options fail here, before any episode or directory
    out = args.out if args.out is not None else default_run_path(spec)
    if args.out is None:
        make_out_dir("runs", "--out (default runs/)")
        _refuse_other_options(out, spec)
    check_writable(out)
    _refuse_other_files(out)
    stream = runner.stream_path(out)
    busy = f"another mabench run is writing {out!r}: wait for it to end, or give another --out"
    with exclusive(out + ".lock", busy, remove=True):
        return _run_locked(args, spec, out, stream)


def _run_locked(args, spec, out: str, stream: str) -> int:
    import json

    from mabench._io import write_json_atomic, write_lines_atomic
    from mabench.evaluation import runner

    done: list[dict] = []
    if args.resume:
        if not os.path.exists(stream):
            raise MabenchError(
                f"--resume: no episodes stream {stream!r} to continue (a run writes it as it goes and removes it "
                "when it completes); run without --resume"
            )
        done = runner.load_stream(stream, spec)
    elif runner.stream_has_episodes(stream):  # a stream of no episode (a run that failed at once) is replaced
        raise MabenchError(
            f"{stream!r} holds the episodes of an unfinished run: add --resume to keep them and run only the "
            f"missing seeds, or delete it to start again"
        )
    # (re)write the stream: its header and the episodes kept, without a line a kill cut short
    write_lines_atomic(stream, [runner.stream_header(spec), *done])
    if done:
        print(f"resume: {len(done)} of the {spec.episodes} episodes were in {stream}", file=sys.stderr)
    t0 = time.perf_counter()
    with open(stream, "a", encoding="utf-8") as fh:

        def on_record(record):
            fh.write(json.dumps(record) + "\n")
            fh.flush()

        records, interrupted = runner.run_episodes(
            spec, workers=args.workers, progress=not args.no_progress, on_record=on_record, done=done
        )
    result = runner.summarise(spec, records, interrupted, time.perf_counter() - t0, args.workers)
    # wall_time_s and workers are this command's; the episodes it kept from an earlier one ran before
    result["resumed_episodes"] = len(done)
    print(runner.format_table(result))
    resume_hint = f"; continue with the same command and --resume ({stream} keeps the episodes)"
    if interrupted and not records:
        os.unlink(stream)
        print(
            f"interrupted before any episode finished: nothing written{f' ({out} is unchanged)' if os.path.exists(out) else ''}"
        )
        return 130
    if interrupted and os.path.exists(out):  # a partial run never replaces a result
        root, ext = os.path.splitext(out)
        kept, out = out, f"{root}.interrupted{ext or '.json'}"
        print(f"{kept} is kept as it was")
    write_json_atomic(out, result)
    if interrupted:
        print(f"wrote {out} (interrupted: partial results){resume_hint}")
        return 130
    os.unlink(stream)  # complete: the result holds every episode
    print(f"wrote {out}")
    if result["counts"]["error"]:
        errors = [r for r in result["records"] if r["outcome"] == "error"]
        print(
            f"error: {len(errors)} episode(s) ended with an error, e.g. seed {errors[0]['seed']}: {errors[0]['error']}",
            file=sys.stderr,
        )
        return 1
    return 0


def cmd_compare(args) -> int:
    from mabench._io import check_writable, write_json_atomic
    from mabench.evaluation.compare import compare_runs, format_comparison, read_run

    if args.out is not None:
        inputs = {os.path.realpath(args.a), os.path.realpath(args.b)}
        if os.path.realpath(args.out) in inputs:
            raise MabenchError(
                f"--out {args.out!r} is one of the two runs compared: give another path, so that the run is kept"
            )
        check_writable(args.out)
    if os.path.realpath(args.a) == os.path.realpath(args.b):
        print(f"warning: {args.a} is compared with itself: every outcome is the same", file=sys.stderr)
    result = compare_runs(read_run(args.a), read_run(args.b))
    print(format_comparison(result))
    if args.out is not None:
        write_json_atomic(args.out, result)
        print(f"wrote {args.out}")
    return 0


def cmd_render(args) -> int:
    from mabench.cli.render import render_episode

    spec = _spec(args, 1, args.seed)
    spec.validate()
    record: dict = {}
    render_episode(spec, args.out, fps=args.fps, record=record)
    if record["outcome"] == "error":  # drawn up to the failing step; an agent's failure, as in `mabench run`
        print(f"wrote {args.out} up to step {record['steps']}: seed {spec.seed}", file=sys.stderr)
        print(f"error: the episode ended with an error: {record.get('error')}", file=sys.stderr)
        return 1
    cars = record.get("agents") or {}
    others = "".join(f", {a} {c['outcome']}" for a, c in cars.items() if a != "ego")
    print(f"wrote {args.out}: seed {spec.seed}, ego {record['outcome']} after {record['steps']} steps{others}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from mabench._signals import interrupt_on_termination, termination

    try:
        with interrupt_on_termination():  # kill / a closed terminal stop a command as Ctrl-C does
            code = _main(argv)
        # stopped: 130 after Ctrl-C (128 + SIGINT), 128 + the signal after a kill or a closed terminal
        stop = termination()
        return 128 + stop if code == 130 and stop is not None else code
    except BrokenPipeError:  # the reader of our output went away (`mabench list | head`): stop quietly
        _silence_stdout()
        return 141  # as a POSIX tool killed by SIGPIPE (128 + 13)


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush cannot fail again."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # a replaced stdout (tests) has no descriptor
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


def _main(argv: list[str] | None) -> int:
    try:
        parser = _parser()  # imports the training stack: Ctrl-C can come here too
        args, extras = parser.parse_known_args(argv)
        if extras:
            _unrecognized(parser, args, extras)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    handlers = {"list": cmd_list, "run": cmd_run, "render": cmd_render, "compare": cmd_compare}
    handler = handlers.get(args.command) or getattr(args, "handler", None)
    assert handler is not None  # the subcommand is required, and each has a handler
    try:
        return handler(args)
    except MabenchError as exc:
        print(f"mabench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
