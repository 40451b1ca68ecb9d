"""Paired (McNemar) tests of a committed board's comparisons, beside its Fisher tests.

A board's comparisons (SPEC section 5) use Fisher's exact test, which treats the two rows'
episodes as independent samples. They are not: episode i of a cell runs the same seed for every
row. This script re-tests each comparison of ``<dir>/<suite>.json`` on the same episodes,
paired by (cell, seed), with the exact McNemar test (a two-sided binomial test on the discordant
pairs, ``scipy.stats.binomtest``), Holm-corrected over the same family, and prints the
comparisons whose verdict at ``--alpha`` differs between the two tests.

    python benchmarks/paired_tests.py --suite paper
    python benchmarks/paired_tests.py --suite sweep --all     # every comparison
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

from mabench.evaluation import stats
from mabench.evaluation.leaderboard import comparison_scopes, load_jsonl
from mabench.evaluation.marl import EPISODE_METRICS, episode_flags

ROOT = Path(__file__).resolve().parent.parent


def indicator(record: dict, metric: str) -> bool:
    if metric in EPISODE_METRICS:
        return episode_flags(record)[metric]
    return record["outcome"] == metric


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", default="paper")
    p.add_argument("--dir", type=Path, default=ROOT / "leaderboards")
    p.add_argument("--alpha", type=float, default=0.05)
    p.add_argument("--all", action="store_true", help="print every comparison, not only changed verdicts")
    args = p.parse_args(argv)
    board = json.loads((args.dir / f"{args.suite}.json").read_text())
    by_row: dict[tuple[str, str], dict[int, dict]] = defaultdict(dict)  # (agent, cell) -> seed -> record
    for r in load_jsonl(str(args.dir / f"{args.suite}.episodes.jsonl")):
        by_row[(r["agent"], r["scenario"])][r["seed"]] = r
    cells = board["suite"]["cells"]
    scopes = {**{c: [c] for c in cells}, **dict(comparison_scopes(cells))}  # multi-agent cells: their own scope
    rows = []
    for c in board["comparisons"]:
        a, b = [], []
        for cell in scopes[c["scope"]]:
            ra, rb = by_row[(c["a"], cell)], by_row[(c["b"], cell)]
            for seed in sorted(ra.keys() & rb.keys()):
                a.append(indicator(ra[seed], c["metric"]))
                b.append(indicator(rb[seed], c["metric"]))
        pm, only_a, only_b = stats.mcnemar(a, b)
        rows.append({**c, "pairs": len(a), "only_a": only_a, "only_b": only_b, "p_paired": pm})
    for row, adj in zip(rows, stats.holm([r["p_paired"] for r in rows])):
        row["p_paired_holm"] = adj
    changed = [r for r in rows if (r["p_holm"] < args.alpha) != (r["p_paired_holm"] < args.alpha)]
    print(
        f"# {args.suite}: {len(rows)} comparisons; Holm-significant at {args.alpha}: Fisher "
        f"{sum(r['p_holm'] < args.alpha for r in rows)}, paired McNemar {sum(r['p_paired_holm'] < args.alpha for r in rows)}; "
        f"verdicts that differ: {len(changed)}"
    )
    print("| scope | A vs B | metric | A | B | pairs | A only / B only | Fisher p (Holm) | McNemar p (Holm) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows if args.all else changed:
        print(
            f"| {r['scope']} | {r['a']} vs {r['b']} | {r['metric']} | {100 * r['a_rate']:.1f} | {100 * r['b_rate']:.1f} "
            f"| {r['pairs']} | {r['only_a']} / {r['only_b']} | {r['p']:.3g} ({r['p_holm']:.3g}) "
            f"| {r['p_paired']:.3g} ({r['p_paired_holm']:.3g}) |"
        )


if __name__ == "__main__":
    main()
