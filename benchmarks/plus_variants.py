"""The variant tables of docs/mpc_plus.md (2026-12-18), re-run from their agent options.

Each row is ``mpc_plus`` with some ``--agent-option`` values on some dev seeds (below 10,000,
outside the boards'); the tables are the ones of the sections "Revisited on 2026-12-18" and
"Tried on 2026-12-18 (later): impatience", "Tried on 2026-12-18 (seventh session): deferring"
and "Tried on 2026-12-18 (eighth session)".
One JSON line per row is appended to ``--out`` as it
finishes (a killed run goes on from there), with the row's options, seeds, counts and commit; the
summary prints success / collision / timeout (and off-road where any).

    python benchmarks/plus_variants.py --table revisited --workers 2
    python benchmarks/plus_variants.py --table impatience --workers 2
    python benchmarks/plus_variants.py --table defer --workers 2
    python benchmarks/plus_variants.py --table starts --workers 2
    python benchmarks/plus_variants.py --table profiles --workers 2
    python benchmarks/plus_variants.py --table release --workers 2
    python benchmarks/plus_variants.py --table yaw --workers 2     # into plus_yaw_accel_v2.jsonl
    python benchmarks/plus_variants.py --table growth --workers 2
    python benchmarks/plus_variants.py --table deferturns --workers 2
    python benchmarks/plus_variants.py --table all                 # every table, each into its own file
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from mabench.evaluation.episode import RunSpec
from mabench.evaluation.runner import run_episodes
from mabench.provenance import git_commit, short_commit

#: the rule of 2026-12-17 (today's ``avoidance=plus`` with the defaults of that day)
RULE_1217 = {"prediction": "cv", "accel": 4.0, "horizon": 3.5, "time_gap": 0.15}
HARD = ("intersection-hard", 5000, 300)
#: the dev-seed candidate of 2026-12-22 (checked on the board's seeds: docs/mpc_plus.md)
CANDIDATE = {"defer_decel": 5.0, "patience": 2.0, "yaw_accel_max": 5.0}
NOISE = {"observation_noise": 0.05}
#: the other traffic the defaults and impatience were checked on (scenario, first seed, episodes)
OTHERS = (
    ("intersection-easy", 5000, 200),
    ("intersection-moderate", 5000, 100),
    ("intersection-extreme", 5000, 60),
    ("merge-easy", 5000, 60),
    ("merge-moderate", 5000, 60),
    ("merge-hard", 5000, 60),
    ("merge-paper", 5000, 40),
)

TABLES: dict[str, list[tuple[str, dict, tuple]]] = {
    "revisited": [
        ("rule of 2026-12-17", RULE_1217, HARD),
        ("prediction=ctrv", {**RULE_1217, "prediction": "ctrv"}, HARD),
        ("... accel 5, horizon 3.0", {**RULE_1217, "prediction": "ctrv", "accel": 5.0, "horizon": 3.0}, HARD),
        ("... horizon 2.5", {"horizon": 2.5, "time_gap": 0.15}, HARD),
        ("... horizon 3.0, stop margin 4", {"time_gap": 0.15, "stop_margin": 4.0}, HARD),
        ("... horizon 3.0, braking 4", {"time_gap": 0.15, "decel": 4.0}, HARD),
        ("... horizon 3.5, gap 0.1", {"horizon": 3.5}, HARD),
        ("... four profiles, gap 0.1", {"levels": (1.0, 0.8, 0.6, 0.4)}, HARD),
        ("default", {}, HARD),
        ("gap 0.05", {"time_gap": 0.05}, HARD),
        ("gap 0.05, d_across 1.3", {"time_gap": 0.05, "d_across": 1.3}, HARD),
        ("gap 0.05, d_across 1.2", {"time_gap": 0.05, "d_across": 1.2}, HARD),
        ("gap 0.05, d_across 1.3, d_along 2.75", {"time_gap": 0.05, "d_across": 1.3, "d_along": 2.75}, HARD),
        ("gap 0", {"time_gap": 0.0}, HARD),
        ("gap 0.05 (easy)", {"time_gap": 0.05}, ("intersection-easy", 5000, 200)),
        *[("default", {}, cell) for cell in OTHERS],
        ("rule of 2026-12-17", RULE_1217, ("intersection-easy", 5000, 100)),
        *[("rule of 2026-12-17", RULE_1217, cell) for cell in OTHERS[1:3]],
        *[
            ("noise 0.05: " + n, o, ("intersection-hard", 5000, 60, NOISE))
            for n, o in (("default", {}), ("rule of 2026-12-17", RULE_1217))
        ],
    ],
    "impatience": [
        ("patience 3, margins 0.25 / 0.3", {"patience": 3.0, "impatient_along": 2.75, "impatient_across": 1.3}, HARD),
        ("patience 3", {"patience": 3.0}, HARD),
        ("patience 3, across 0", {"patience": 3.0, "impatient_across": 1.0}, HARD),
        *[(f"patience {p}", {"patience": float(p)}, HARD) for p in (1, 2, 4, 5)],
        ("patience 3, gap 0.02", {"patience": 3.0, "impatient_gap": 0.02}, HARD),
        *[
            (f"wait_speed {w}, patience {p}", {"patience": p, "wait_speed": w}, HARD)
            for w, p in ((1.0, 0.5), (1.0, 1.0), (1.0, 2.0), (2.0, 1.0))
        ],
        *[("patience 3", {"patience": 3.0}, cell) for cell in OTHERS[:3] + OTHERS[5:6]],
        *[("wait_speed 1, patience 0.5", {"patience": 0.5, "wait_speed": 1.0}, cell) for cell in OTHERS[:3]],
    ],
    "defer": [
        *[(f"defer {d}", {"defer_decel": float(d)}, HARD) for d in (3, 4, 5)],
        *[
            (f"defer {d}, patience {p}", {"defer_decel": float(d), "patience": float(p)}, HARD)
            for d, p in ((3, 3), (4, 3), (4, 2), (5, 3))
        ],
        *[("default", {}, cell) for cell in (("intersection-easy", 5000, 200), ("intersection-moderate", 5000, 200))],
        *[
            ("defer 4", {"defer_decel": 4.0}, cell)
            for cell in (("intersection-easy", 5000, 200), ("intersection-moderate", 5000, 200), OTHERS[2], OTHERS[5])
        ],
        *[
            ("defer 4, patience 3", {"defer_decel": 4.0, "patience": 3.0}, cell)
            for cell in (("intersection-easy", 5000, 200), ("intersection-moderate", 5000, 200), OTHERS[2])
        ],
        ("defer 4, patience 2", {"defer_decel": 4.0, "patience": 2.0}, ("intersection-moderate", 5000, 200)),
        ("stop margin 7", {"stop_margin": 7.0}, HARD),
        ("stop margin 7, defer 4, patience 2", {"stop_margin": 7.0, "defer_decel": 4.0, "patience": 2.0}, HARD),
        ("prediction=ctra", {"prediction": "ctra"}, HARD),
        ("prediction=turns", {"prediction": "turns"}, HARD),
    ],
    "profiles": [  # docs/mpc_plus.md, after "Sight speed": seeds 5000-5099 with the rule of 2026-12-17
        *[
            (name, {**RULE_1217, **o}, ("intersection-hard", 5000, 100))
            for name, o in (
                ("rule of 2026-12-17", {}),
                ("six profiles", {"levels": (1.0, 0.85, 0.7, 0.55, 0.4, 0.25)}),
                ("v_ref 15", {"v_ref": 15.0}),
                ("v_ref 15, gap 0.3", {"v_ref": 15.0, "time_gap": 0.3}),
                ("profiles 150 / 100 / 70 / 40 %", {"levels": (1.5, 1.0, 0.7, 0.4)}),
            )
        ],
    ],
    "starts": [
        *[(f"start_speed {v}", {"start_speed": v}, HARD) for v in (0.5, 1.5)],
    ],
    "yaw": [  # docs/mpc_plus.md, tenth session, re-run with the turn-rate change fixed (2026-12-22)
        ("yaw_accel_max 5", {"yaw_accel_max": 5.0}, HARD),
        ("defer 4, patience 2, yaw_accel_max 2", {"defer_decel": 4.0, "patience": 2.0, "yaw_accel_max": 2.0}, HARD),
        ("defer 4, patience 2, yaw_accel_max 5", {"defer_decel": 4.0, "patience": 2.0, "yaw_accel_max": 5.0}, HARD),
        ("defer 4, patience 1.5, yaw_accel_max 5", {"defer_decel": 4.0, "patience": 1.5, "yaw_accel_max": 5.0}, HARD),
        *[
            ("defer 5, patience 2, yaw_accel_max 5", CANDIDATE, cell)
            for cell in (
                HARD,
                ("intersection-moderate", 5000, 200),
                ("intersection-easy", 5000, 200),
                *OTHERS[3:6],  # the three merges
                ("intersection-hard", 5300, 300),
                ("intersection-hard", 5600, 1000),
            )
        ],
        (
            "defer 4, patience 2, yaw_accel_max 5",
            {"defer_decel": 4.0, "patience": 2.0, "yaw_accel_max": 5.0},
            ("intersection-moderate", 5000, 200),
        ),
    ],
    "growth": [  # docs/mpc_plus.md, 2026-12-22 (fifteenth session): margins that grow with prediction time
        *[
            (name, {**base, **o}, HARD)
            for base, prefix in (({}, ""), (CANDIDATE, "candidate, "))
            for name, o in (
                (prefix + "growth 0.1", {"margin_growth": 0.1}),
                (prefix + "margins 0.2, growth 0.15", {"d_along": 2.7, "d_across": 1.2, "margin_growth": 0.15}),
                (prefix + "margins 0, growth 0.25", {"d_along": 2.5, "d_across": 1.0, "margin_growth": 0.25}),
            )
        ],
    ],
    "deferturns": [  # docs/mpc_plus.md, 2026-12-22 (sixteenth session): a reserve stop clear of turns
        *[
            (f"candidate, defer_turns {a:g}", {**CANDIDATE, "defer_turns": a}, HARD)
            for a in (3.0, 4.5, 6.0, 7.5, 10.0, 14.0)
        ],
        ("candidate, patience 1.5, defer_turns 6", {**CANDIDATE, "patience": 1.5, "defer_turns": 6.0}, HARD),
        ("candidate, patience 1, defer_turns 6", {**CANDIDATE, "patience": 1.0, "defer_turns": 6.0}, HARD),
        ("candidate, defer_turns 6", {**CANDIDATE, "defer_turns": 6.0}, ("intersection-hard", 5600, 1000)),
        ("candidate, defer_turns 6, gap 0.05", {**CANDIDATE, "defer_turns": 6.0, "time_gap": 0.05}, HARD),
        (
            "candidate, defer_turns 6, gap 0.05",
            {**CANDIDATE, "defer_turns": 6.0, "time_gap": 0.05},
            ("intersection-hard", 5600, 1000),
        ),
        ("candidate, defer_turns 6", {**CANDIDATE, "defer_turns": 6.0}, ("intersection-moderate", 5000, 200)),
        ("candidate, defer_turns 6", {**CANDIDATE, "defer_turns": 6.0}, ("intersection-easy", 5000, 200)),
    ],
    "release": [  # docs/mpc_plus.md, ninth session: a faster profile only after n clear steps
        *[(f"release_steps {n}", {"release_steps": n}, HARD) for n in (2, 3)],
        *[
            (f"release_steps {n}, defer 4, patience 2", {"release_steps": n, "defer_decel": 4.0, "patience": 2.0}, HARD)
            for n in (2, 3)
        ],
    ],
}


#: where each table's rows are kept (the yaw table's were re-run after two fixes of its option)
DEFAULT_OUT = Path("benchmarks/results/plus_variants.jsonl")
OUTS = {"yaw": Path("benchmarks/results/plus_yaw_accel_v2.jsonl")}


def key(name: str, options: dict, cell: tuple) -> str:
    return json.dumps([name, options, list(cell)], sort_keys=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", choices=[*TABLES, "all"], default="all")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--out", type=Path, default=None, help=f"results file (default: each table's own, {DEFAULT_OUT} or {OUTS})"
    )
    args = parser.parse_args(argv)
    tables = list(TABLES) if args.table == "all" else [args.table]
    done: dict[str, dict] = {}
    commit = short_commit(git_commit()) or ""
    for table in tables:
        out = args.out or OUTS.get(table, DEFAULT_OUT)
        if out.is_file():
            for line in out.read_text().splitlines():
                try:
                    row = json.loads(line)
                except ValueError:
                    continue  # a line a kill cut short
                done.setdefault(row["key"], row)
        for name, options, cell in TABLES[table]:
            scenario, seed, episodes = cell[:3]
            scenario_options = cell[3] if len(cell) > 3 else {}
            k = key(name, options, cell)
            if k not in done:
                spec = RunSpec(
                    "mpc_plus",
                    scenario,
                    episodes=episodes,
                    seed=seed,
                    agent_options=dict(options),
                    scenario_options=dict(scenario_options),
                )
                t0 = time.perf_counter()
                records, interrupted = run_episodes(spec, workers=args.workers, progress=False)
                if interrupted:
                    print("interrupted: rerun to go on", file=sys.stderr)
                    return 130
                counts: dict[str, int] = {}
                for r in records:
                    counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
                row = {
                    "key": k,
                    "table": table,
                    "name": name,
                    "options": options,
                    "scenario": scenario,
                    "scenario_options": scenario_options,
                    "seeds": [seed, seed + episodes - 1],
                    "counts": counts,
                    "commit": commit,
                    "wall_s": round(time.perf_counter() - t0, 1),
                }
                with out.open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                done[k] = row
            row = done[k]
            c = row["counts"]
            extra = f" / off-road {c['offroad']}" if c.get("offroad") else ""
            noise = " (noise)" if scenario_options else ""
            print(
                f"{table:11s} {scenario + noise:30s} {row['seeds'][0]}-{row['seeds'][1]} {name:40s} "
                f"{c.get('success', 0)} / {c.get('collision', 0)} / {c.get('timeout', 0)}{extra}   {options}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
