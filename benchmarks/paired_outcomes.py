"""Paired outcomes on a committed board: what did the other agents do where one agent ended one way?

The boards run every agent on the same seeds, so for the episodes where ``--agent`` ended with
``--outcome`` in ``--scenario``, the other rows' outcomes on those seeds say how the same traffic
went for them (docs/mpc_plus.md: where ``mpc_plus`` times out, how often did the others get through?).

    python benchmarks/paired_outcomes.py
    python benchmarks/paired_outcomes.py --board leaderboards/paper.episodes.jsonl \\
        --agent "MPC+ (mabench)" --scenario intersection-hard --outcome timeout
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def paired(rows: list[dict], agent: str, scenario: str, outcome: str) -> tuple[int, dict[str, collections.Counter]]:
    """Seeds where ``agent`` ended with ``outcome`` in ``scenario``, and every other row's outcomes there."""
    ends = {(r["agent"], r["seed"]): r["outcome"] for r in rows if r["scenario"] == scenario}
    seeds = sorted(s for (a, s), o in ends.items() if a == agent and o == outcome)
    others = sorted({a for a, _ in ends} - {agent})
    table = {a: collections.Counter(ends.get((a, s), "missing") for s in seeds) for a in others}
    return len(seeds), table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--board", type=Path, default=ROOT / "leaderboards" / "paper.episodes.jsonl")
    parser.add_argument("--agent", default="MPC+ (mabench)", help="a row name of the board")
    parser.add_argument("--scenario", default="intersection-hard")
    parser.add_argument("--outcome", default="timeout")
    args = parser.parse_args(argv)
    if not args.board.is_file():
        parser.error(f"--board: expected an episodes .jsonl file, got {str(args.board)!r} (not a file)")
    rows = [json.loads(line) for line in args.board.read_text().splitlines() if line.strip()]
    names = sorted({r["agent"] for r in rows})
    if args.agent not in names:
        parser.error(f"--agent: expected one of {names}, got {args.agent!r}")
    n, table = paired(rows, args.agent, args.scenario, args.outcome)
    print(f"# {args.board.name}: {n} {args.scenario} episodes where {args.agent!r} ended with {args.outcome!r}")
    for other, counts in table.items():
        parts = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        print(f"  {other}: {parts}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
