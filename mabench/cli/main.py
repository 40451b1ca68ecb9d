"""The ``mabench`` command line.

    mabench list
    mabench run --agent mpc --scenario intersection-hard --episodes 100 --workers 2 --out run.json
    mabench render --agent mpc --scenario intersection-hard --seed 3 --out episode.gif

A user mistake (unknown name, bad value, unwritable path) prints one line and exits with 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from mabench.errors import MabenchError
from mabench.options import parse_key_values as _parse_options


def _int_at_least(low: int, expected: str):
    """An argparse type: an integer >= ``low``, else an error naming ``expected``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1, "a positive integer")
_seed = _int_at_least(0, "an integer >= 0")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mabench", description="Multi-agent driving benchmark: scenarios, agents, leaderboards."
    )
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

    r = sub.add_parser("run", help="evaluate an agent on a scenario")
    common(r)
    r.add_argument("--episodes", type=_positive_int, default=100, help="episodes (seeds SEED .. SEED+N-1)")
    r.add_argument("--seed", type=_seed, default=0, help="base seed (>= 0)")
    r.add_argument("--workers", type=_positive_int, default=1, help="processes (results are identical for any count)")
    r.add_argument("--out", default=None, help="result JSON path (default: runs/<agent>_<scenario>.json)")
    r.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    v = sub.add_parser("render", help="write an animated GIF of one episode")
    common(v)
    v.add_argument("--seed", type=_seed, default=0, help="the episode's seed (>= 0)")
    v.add_argument("--out", default="episode.gif")
    v.add_argument("--fps", type=_positive_int, default=10)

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
    for name, spec in registry.agent_specs().items():
        try:
            description = spec.description
        except MabenchError as exc:
            description = f"(cannot load: {exc})"
        print(f"  {name:<24} {description}  [{spec.distribution}]")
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
        traffic_options={},
        scenario_options=_parse_options(args.scenario_option, "--scenario-option"),
    )


def cmd_run(args) -> int:
    from mabench._io import check_writable, write_json_atomic
    from mabench.evaluation import runner

    spec = _spec(args, args.episodes, args.seed)
    out = args.out or os.path.join("runs", f"{spec.agent}_{spec.scenario}.json")
    if args.out is None:
        os.makedirs("runs", exist_ok=True)
    check_writable(out)
    spec.validate()  # unknown agent/scenario/options fail here, before any episode
    t0 = time.perf_counter()
    records, interrupted = runner.run_episodes(spec, workers=args.workers, progress=not args.no_progress)
    result = runner.summarise(spec, records, interrupted, time.perf_counter() - t0, args.workers)
    write_json_atomic(out, result)
    print(runner.format_table(result))
    print(f"wrote {out}" + (" (interrupted: partial results)" if interrupted else ""))
    if interrupted:
        return 130
    if result["counts"]["error"]:
        errors = [r for r in result["records"] if r["outcome"] == "error"]
        print(
            f"error: {len(errors)} episode(s) ended with an agent error, e.g. seed {errors[0]['seed']}: {errors[0]['error']}",
            file=sys.stderr,
        )
        return 1
    return 0


def cmd_render(args) -> int:
    from mabench.cli.render import render_episode

    spec = _spec(args, 1, args.seed)
    spec.validate()
    render_episode(spec, args.out, fps=args.fps)
    print(f"wrote {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    handlers = {"list": cmd_list, "run": cmd_run, "render": cmd_render}
    handler = handlers.get(args.command) or getattr(args, "handler", None)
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
