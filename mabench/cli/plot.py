"""``mabench plot training RUN_DIR [RUN_DIR ...]``: loss curves side by side (paper Fig. 5)."""

from __future__ import annotations

import os
import sys

PANELS = [
    ("train/loss", "total loss"),
    ("train/policy_gradient_loss", "policy loss"),
    ("train/value_loss", "value loss"),
    ("train/entropy_loss", "entropy loss"),
    ("rollout/mean_return", "mean episode return"),
    ("rollout/success_rate", "training success rate"),
]


def add_parser(sub, help_text: str) -> None:
    p = sub.add_parser("plot", help=help_text)
    p.add_argument("what", choices=["training"], help="what to plot")
    p.add_argument("runs", nargs="+", help="run directories written by `mabench train`")
    p.add_argument("--out", default="training.png", help="figure path: .png, .pdf or .svg (default: training.png)")
    p.set_defaults(handler=cmd_plot)


def plot_training(runs: list[str], out: str) -> str:
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mabench._io import save_figure_atomic
    from mabench.errors import MabenchError
    from mabench.training import read_progress

    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    names = [os.path.basename(os.path.normpath(run)) for run in runs]
    if len(set(map(os.path.realpath, runs))) < len(runs):
        raise MabenchError(f"plot training: a run directory is given twice ({', '.join(runs)})")
    legend: dict[str, str] = {}  # label -> colour of every run with a line in some panel
    for i, (run, name) in enumerate(zip(runs, names, strict=True)):
        colour = f"C{i % 10}"
        data = read_progress(run)
        label = name
        try:
            with open(os.path.join(run, "run.json")) as fh:
                method = {"mpc_rl": "MPC-RL", "ppo": "Pure PPO", "mpc_rl_plus": "MPC-RL+ (mabench)"}.get(
                    json.load(fh)["agent"]
                )
            if method:
                label = f"{method} ({name})"  # the directory tells two runs of one method apart
        except (OSError, KeyError, ValueError, TypeError):
            pass
        x = data.get("time/total_timesteps")
        if x is None or not any(key in data for key, _ in PANELS):
            print(
                f"warning: {run}: no training progress to plot (expected progress.csv with time/total_timesteps "
                "and SB3's columns)",
                file=sys.stderr,
            )
        for ax, (key, title) in zip(axes.ravel(), PANELS):
            if key in data and x is not None:
                ax.plot(x, data[key], color=colour, lw=1.2, marker="o" if len(x) < 3 else None)
                legend[label] = colour
            ax.set_title(title)
            ax.set_xlabel("environment steps")
            ax.grid(alpha=0.3)
    for ax in axes.ravel():
        if not ax.get_lines():  # e.g. a run of one update has no rolling episode statistics yet
            ax.text(0.5, 0.5, "no data yet", ha="center", va="center", transform=ax.transAxes, color="grey")
    with_lines = [ax for ax in axes.ravel() if ax.get_lines()]
    if not with_lines:
        plt.close(fig)
        raise MabenchError(
            f"plot training: no run given has training progress to plot ({', '.join(runs)}): expected directories "
            f"written by `mabench train`, with a progress.csv of at least one update; {out!r} was not written"
        )
    # one legend for every run: a resumed run, or one of a single update, has no loss rows, so a
    # panel's own legend would leave it unnamed
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, lw=1.2) for c in legend.values()]
    fig.legend(handles, list(legend), loc="outside lower center", ncol=min(len(handles), 4))
    save_figure_atomic(fig, out, dpi=110)
    return out


FIGURE_TYPES = (".png", ".pdf", ".svg")


def cmd_plot(args) -> int:
    from mabench._io import check_writable
    from mabench.errors import MabenchError

    if os.path.splitext(args.out)[1].lower() not in FIGURE_TYPES:
        raise MabenchError(f"--out: expected a {', '.join(FIGURE_TYPES)} path, got {args.out!r}")
    check_writable(args.out)
    print(f"wrote {plot_training(args.runs, args.out)}")
    return 0
