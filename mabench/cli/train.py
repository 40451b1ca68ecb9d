"""``mabench train`` and ``mabench plot training`` subcommands."""

from __future__ import annotations

import os


def add_parser(sub, help_text: str) -> None:
    from mabench.cli._types import _integer
    from mabench.training import AGENTS, TRAIN_MPC_OPTIONS, TrainConfig

    t = sub.add_parser(
        "train",
        help=help_text,
        description=(
            "Train a PPO or MPC-RL policy (SB3 PPO, the paper's hyper-parameters). The run directory gets progress.csv, "
            "run.json, the resumable state resume/ (safetensors + JSON, no pickle; saved every "
            "--checkpoint-every steps and at the end) and the exported policy.json + policy.safetensors. "
            "--resume DIR continues a run with its own configuration (agent, scenario, seed, hyper-parameters); "
            "only --steps, --envs, --checkpoint-every, --rollout and --tensorboard may change (each segment's envs and "
            "rollout are recorded in run.json)."
        ),
    )
    d = TrainConfig()
    t.add_argument(
        "--agent",
        default=None,
        choices=sorted(AGENTS),
        help=f"policy to train (default {d.agent}; with --resume: the run's)",
    )
    t.add_argument(
        "--scenario", default=None, help=f"scenario id to train on (default {d.scenario}; with --resume: the run's)"
    )
    t.add_argument(
        "--steps",
        type=_integer,
        default=None,
        help=f"environment steps in total (default {d.steps}; a resumed run continues to this total, default the run's)",
    )
    t.add_argument("--seed", type=_integer, default=None, help=f"default {d.seed}")
    t.add_argument("--envs", type=_integer, default=None, help=f"parallel environment processes (default {d.envs})")
    t.add_argument(
        "--controlled-vehicles",
        type=_integer,
        default=None,
        help=f"agents per environment sharing the policy (default {d.controlled_vehicles})",
    )
    t.add_argument(
        "--scenario-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario parameter override for training (repeatable; the checkpoint is then trained_on "
        "<scenario>[KEY=VALUE,...])",
    )
    t.add_argument(
        "--observation-fields",
        default=None,
        help="comma-separated observation fields of the policy input (default: features,navigation)",
    )
    t.add_argument("--out", default=None, help="run directory (default runs/<agent>_<scenario>)")
    t.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR from its resumable state")
    t.add_argument(
        "--overwrite", action="store_true", help="start the run in --out again, discarding the run that is there"
    )
    t.add_argument(
        "--checkpoint-every",
        type=_integer,
        default=None,
        help=f"steps between resumable saves (default {d.checkpoint_every})",
    )
    t.add_argument(
        "--tensorboard",
        action="store_true",
        help="also write TensorBoard event files (not needed: progress.csv has the curves)",
    )
    t.add_argument(
        "--rollout",
        default=None,
        choices=["workers", "supersuit"],
        help="rollout collection: workers (default: each env copy runs its share of every rollout on its own, "
        "in its own process) or supersuit (the previous SuperSuit vector env + SB3's lockstep loop, for comparisons)",
    )
    t.add_argument(
        "--mpc-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the MPC under MPC-RL (repeatable; VALUE none for None), over the training defaults "
        f"{TRAIN_MPC_OPTIONS} (cold_start_jump: the solver's cold start after a jump of v_ref, m/s)",
    )
    t.set_defaults(handler=cmd_train)


def _mpc_options(pairs: list[str], base: dict) -> dict:
    """``--mpc-option KEY=VALUE`` pairs (VALUE ``none``: None) over ``base``, checked by building
    an MPC with them."""
    from mabench.agents.mpc import make_mpc
    from mabench.errors import MabenchError
    from mabench.options import parse_key_values

    given = parse_key_values(pairs, "--mpc-option")
    options = {**base, **{k: None if str(v).lower() == "none" else v for k, v in given.items()}}
    if given:
        rule = {k for k in options if k in ("avoidance", "v_ref")}
        if rule:
            raise MabenchError(f"--mpc-option {sorted(rule)}: the agent decides these, not an MPC option")
        try:
            make_mpc(**options)
        except (TypeError, ValueError) as exc:
            raise MabenchError(f"--mpc-option: {exc}") from None
    return options


PPO_HAS_NO_MPC = "--mpc-option: agent 'ppo' drives end to end, without an MPC (mpc_rl and mpc_rl_plus have one)"


def _check_new_run(cfg, overwrite: bool) -> None:
    """Before any process starts: the run directory, the observation fields and the agents per
    environment (an error inside an environment worker would come with its traceback)."""
    import mabench
    from mabench.errors import MabenchError, UnknownNameError

    if os.path.exists(cfg.out) and not os.path.isdir(cfg.out):
        raise MabenchError(f"--out {cfg.out!r} is a file; expected a run directory")
    held = [
        n for n in ("resume", "policy.json", "progress.csv", "run.json") if os.path.exists(os.path.join(cfg.out, n))
    ]
    if held and not overwrite:
        if os.path.exists(os.path.join(cfg.out, "resume", "state.json")):
            how = f"--resume {cfg.out} continues it, --overwrite starts it again"
        else:  # e.g. killed before its first save
            how = "it has no resumable state (it stopped before its first save): --overwrite starts it again"
        raise MabenchError(f"--out {cfg.out!r} already holds a run ({', '.join(held)}): {how}, or choose another --out")
    env = mabench.make(cfg.scenario, controlled_vehicles=cfg.controlled_vehicles, **cfg.scenario_options)
    try:
        valid = list(env.observation_space("ego").spaces)
        for name in cfg.fields():
            if name not in valid:
                raise UnknownNameError("observation field", name, valid)
    finally:
        env.close()


def cmd_train(args) -> int:
    from mabench import registry
    from mabench.errors import MabenchError
    from mabench.options import parse_key_values
    from mabench.training import TrainConfig, config_from_state, train

    for name in ("envs", "controlled_vehicles", "steps", "checkpoint_every"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise MabenchError(f"--{name.replace('_', '-')} must be positive, got {value}")
    most = max(8, 4 * (os.cpu_count() or 1))  # each env is a process; more only queue for the cores
    if args.envs is not None and args.envs > most:
        raise MabenchError(
            f"--envs must be at most {most} (4 processes per CPU of this machine's {os.cpu_count()}, at least 8), "
            f"got {args.envs}"
        )
    scenario_options = parse_key_values(args.scenario_option, "--scenario-option")
    if "controlled_vehicles" in scenario_options:
        raise MabenchError("--scenario-option controlled_vehicles: give --controlled-vehicles instead")
    fields = None
    if args.observation_fields is not None:
        fields = [f.strip() for f in args.observation_fields.split(",") if f.strip()]
        twice = sorted({f for f in fields if fields.count(f) > 1})
        if not fields or twice:
            raise MabenchError(
                f"--observation-fields: expected comma-separated field names, each once (e.g. features,navigation), "
                f"got {args.observation_fields!r}" + (f" ({', '.join(twice)} twice)" if twice else "")
            )
    if args.seed is not None and not 0 <= args.seed < 2**32:
        raise MabenchError(f"--seed must be an integer in [0, 2**32), got {args.seed}")
    if args.resume and args.overwrite:
        raise MabenchError("--resume continues a run and --overwrite starts it again: give one")
    for flag, path in (("--out", args.out), ("--resume", args.resume)):
        if path is not None and not path.strip():
            raise MabenchError(f"{flag}: expected a run directory, got an empty path")
    if args.resume and os.path.isfile(args.resume):
        raise MabenchError(
            f"--resume {args.resume!r} is a file; expected a run directory (the --out of `mabench train`)"
        )
    if args.resume:
        if args.out and os.path.abspath(args.out) != os.path.abspath(args.resume):
            raise MabenchError("--resume DIR continues the run in DIR; --out cannot name another directory")
        cfg = config_from_state(
            args.resume,
            steps=args.steps,
            envs=args.envs,
            checkpoint_every=args.checkpoint_every,
            tensorboard=args.tensorboard or None,
            rollout=args.rollout,
        )
        if args.mpc_option and cfg.agent == "ppo":
            raise MabenchError(PPO_HAS_NO_MPC)
        if args.mpc_option and _mpc_options(args.mpc_option, cfg.mpc_options) != cfg.mpc_options:
            raise MabenchError(
                f"--resume {args.resume!r}: the run's MPC options are {cfg.mpc_options}; a resumed run keeps them "
                "(only --steps, --envs, --checkpoint-every, --rollout and --tensorboard may change)"
            )
        given = {
            "agent": args.agent,
            "scenario": args.scenario,
            "seed": args.seed,
            "controlled_vehicles": args.controlled_vehicles,
            "observation_fields": fields,
            "scenario_options": scenario_options or None,
        }
        for key, value in given.items():
            have = cfg.fields() if key == "observation_fields" else getattr(cfg, key)  # (None: the agent's default)
            if value is not None and value != have:
                raise MabenchError(f"--resume {args.resume!r} is a run with {key} {have!r}, not {value!r}")
    else:
        d = TrainConfig()
        agent, scenario = args.agent or d.agent, args.scenario or d.scenario
        if args.mpc_option and agent == "ppo":
            raise MabenchError(PPO_HAS_NO_MPC)
        cfg = TrainConfig(
            agent=agent,
            scenario=scenario,
            steps=args.steps or d.steps,
            seed=d.seed if args.seed is None else args.seed,
            envs=args.envs or d.envs,
            controlled_vehicles=args.controlled_vehicles or d.controlled_vehicles,
            out=args.out or os.path.join("runs", f"{agent}_{scenario}"),
            checkpoint_every=args.checkpoint_every or d.checkpoint_every,
            observation_fields=fields,
            scenario_options=scenario_options,
            tensorboard=args.tensorboard,
            rollout=args.rollout or d.rollout,
            mpc_options=_mpc_options(args.mpc_option, d.mpc_options),
        )
    registry.scenario_spec(cfg.scenario)
    if not args.resume:
        _check_new_run(cfg, overwrite=args.overwrite)
    summary = train(cfg, resume=bool(args.resume))
    rate = f"{summary['steps_per_s']:.0f} steps/s" if summary["steps_per_s"] else "n/a"
    if not summary.get("interrupted") and summary.get("steps_trained") == 0:
        print(
            f"nothing to train: the run is at {summary['steps']} steps, --steps asks for {cfg.steps}; policy exported "
            f"again: {summary['policy']}; train on with: mabench train --resume {cfg.out} --steps N (N > {summary['steps']})"
        )
        return 0
    if summary.get("interrupted") and summary.get("steps_trained") == 0:
        print(
            f"interrupted before an update finished: no steps trained (the rollout under way is discarded); the run is at "
            f"{summary['steps']} steps; policy: {summary['policy']}; resume with: mabench train --resume {cfg.out} --steps N"
        )
        return 130
    total = f" (the run is at {summary['steps']})" if summary["steps_trained"] != summary["steps"] else ""
    print(
        ("interrupted: " if summary.get("interrupted") else "")
        + f"trained {summary['steps_trained']} steps{total} in {summary['wall_time_s']:.0f} s ({rate}); "
        f"policy: {summary['policy']}; resume with: mabench train --resume {cfg.out} --steps N"
    )
    return 130 if summary.get("interrupted") else 0
