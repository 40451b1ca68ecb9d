"""``mabench train`` and ``mabench plot training`` subcommands."""
from __future__ import annotations

import os


def add_parser(sub, help_text: str) -> None:
    from mabench.training import TrainConfig

    t = sub.add_parser("train", help=help_text)
    d = TrainConfig()
    t.add_argument("--agent", default=d.agent, choices=["mpc_rl", "ppo"], help="policy to train")
    t.add_argument("--scenario", default=d.scenario, help="scenario id to train on")
    t.add_argument("--steps", type=int, default=d.steps, help="environment steps in total (a resumed run continues to this total)")
    t.add_argument("--seed", type=int, default=d.seed)
    t.add_argument("--envs", type=int, default=d.envs, help="parallel environment processes")
    t.add_argument("--controlled-vehicles", type=int, default=d.controlled_vehicles, help="agents per environment sharing the policy")
    t.add_argument("--out", default=None, help="run directory (default runs/<agent>_<scenario>)")
    t.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR")
    t.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every, help="steps between resumable saves")
    t.set_defaults(handler=cmd_train)


def cmd_train(args) -> int:
    import json

    from mabench.errors import MabenchError
    from mabench import registry
    from mabench.training import TrainConfig, train

    registry.scenario_spec(args.scenario)
    if args.envs < 1 or args.controlled_vehicles < 1:
        raise MabenchError("--envs and --controlled-vehicles must be positive")
    out = args.resume or args.out or os.path.join("runs", f"{args.agent}_{args.scenario}")
    if args.resume:
        with open(os.path.join(args.resume, "run.json")) as fh:
            saved = json.load(fh)
        if saved["agent"] != args.agent:
            raise MabenchError(f"--resume {args.resume!r} is a {saved['agent']!r} run, not {args.agent!r}")
    cfg = TrainConfig(agent=args.agent, scenario=args.scenario, steps=args.steps, seed=args.seed, envs=args.envs,
                      controlled_vehicles=args.controlled_vehicles, out=out, checkpoint_every=args.checkpoint_every)
    summary = train(cfg, resume=bool(args.resume))
    rate = f"{summary['steps_per_s']:.0f} steps/s" if summary["steps_per_s"] else "n/a"
    print(f"trained {summary['steps']} steps in {summary['wall_time_s']:.0f} s ({rate}); policy: {summary['policy']}")
    return 0
