"""Plot the collision / timeout front of ``mpc_plus``'s variants on intersection-hard (dev seeds).

Reads the rows that ``benchmarks/plus_variants.py`` wrote to ``benchmarks/results/plus_variants.jsonl``
and keeps those of one scenario and seed range (default: intersection-hard, seeds 5000-5299). Each
variant is a point (collision %, timeout %); the issue's caps for that cell (collisions <= 5 %,
timeouts <= 15 %) are drawn as a box, and the line where collisions + timeouts make 20 % (all the
caps allow together) as a diagonal. Variants that leave the plotted range (``gap 0``, ``prediction=turns``)
are listed in the caption instead.

    python benchmarks/plot_front.py                      # -> docs/plus_front.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
MARKERS = {
    "revisited": "o",
    "impatience": "s",
    "defer": "^",
    "starts": "v",
    "release": "P",
    "profiles": "D",
    "growth": "X",
    "deferturns": "*",
}


def load(path: Path, scenario: str, seeds: list[int]) -> list[dict]:
    """The rows of ``path`` for ``scenario`` and the seed range ``seeds`` (first, last), last row of
    each key kept."""
    rows: dict[str, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            row = json.loads(line)
            if row["scenario"] == scenario and row["seeds"] == seeds and not row.get("scenario_options"):
                rows[row["key"]] = row
    return list(rows.values())


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", type=Path, default=HERE / "results" / "plus_variants.jsonl")
    p.add_argument("--scenario", default="intersection-hard")
    p.add_argument("--seeds", type=int, nargs=2, default=[5000, 5299], metavar=("FIRST", "LAST"))
    p.add_argument("--collision-cap", type=float, default=5.0, help="[%%] the cell's collision cap")
    p.add_argument("--timeout-cap", type=float, default=15.0, help="[%%] the timeout cap")
    p.add_argument("--xmax", type=float, default=8.0, help="[%%] points beyond it are listed, not drawn")
    p.add_argument("--ymax", type=float, default=40.0)
    p.add_argument("--out", type=Path, default=HERE.parent / "docs" / "plus_front.png")
    args = p.parse_args(argv)
    rows = load(args.results, args.scenario, args.seeds)
    if not rows:
        raise SystemExit(f"no rows for {args.scenario}, seeds {args.seeds[0]}-{args.seeds[1]} in {args.results}")
    n = args.seeds[1] - args.seeds[0] + 1
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    ax.add_patch(plt.Rectangle((0, 0), args.collision_cap, args.timeout_cap, color="tab:green", alpha=0.12, lw=0))
    ax.text(0.15, 0.6, "both caps met", color="tab:green", fontsize=9)
    total = args.collision_cap + args.timeout_cap
    ax.plot([0, total], [total, 0], ls="--", color="grey", lw=0.8)
    ax.text(
        args.xmax - 0.1,
        total - args.xmax + 0.6,
        f"collisions + timeouts = {total:g} %",
        color="grey",
        fontsize=8,
        ha="right",
    )
    left_out = []
    for table, marker in MARKERS.items():
        pts = [r for r in rows if r["table"] == table]
        xs, ys, names = [], [], []
        for r in pts:
            c = 100 * r["counts"].get("collision", 0) / n
            t = 100 * r["counts"].get("timeout", 0) / n
            if c > args.xmax or t > args.ymax:
                left_out.append(f"{r['name']} ({c:.0f} % / {t:.0f} %)")
                continue
            xs.append(c)
            ys.append(t)
            names.append(r["name"])
        if xs:
            ax.scatter(xs, ys, marker=marker, s=36, label=table, alpha=0.8)
        for x, y, name in zip(xs, ys, names):
            if name in ("default", "patience 3", "defer 4, patience 2", "defer 4, patience 3", "rule of 2026-12-17"):
                ax.annotate(name, (x, y), textcoords="offset points", xytext=(6, 4), fontsize=8)
    ax.set_xlim(0, args.xmax)
    ax.set_ylim(0, args.ymax)
    ax.set_xlabel("collisions [% of episodes]")
    ax.set_ylabel("timeouts [% of episodes]")
    ax.set_title(f"mpc_plus variants on {args.scenario}, dev seeds {args.seeds[0]}-{args.seeds[1]} ({n} episodes each)")
    ax.legend(title="plus_variants.py --table", fontsize=8, title_fontsize=8, loc="upper right")
    if left_out:
        fig.text(0.01, 0.005, "off the plot: " + "; ".join(left_out), fontsize=7, color="grey")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(args.out)
    print(f"wrote {args.out} ({len(rows)} variants)")


if __name__ == "__main__":
    main()
