"""Compare two runs of ``mabench run`` on the same seeds: ``mabench compare A.json B.json``.

Episode ``seed`` is the same traffic for every agent, so two runs of one scenario are paired by
seed: for each outcome, the exact McNemar test (``stats.mcnemar``) asks whether the two agents
differ on the seeds both ran, with Holm's correction over the outcomes; Fisher's exact test on
the same counts is given beside it (it treats the episodes as independent, as the leaderboard's
comparisons do). Runs of different scenarios, scenario options or controlled cars are not paired
and are refused.
"""

from __future__ import annotations

import json
from typing import Any

from mabench.errors import MabenchError
from mabench.evaluation import stats
from mabench.scenarios.base import OUTCOMES

COMPARE_SCHEMA = "mabench.compare/2"
#: what must match for two runs' episodes to be paired by seed
PAIRING = ("scenario", "scenario_options", "controlled_vehicles")


def read_run(path: str) -> dict[str, Any]:
    """A run result written by ``mabench run`` (refused with what is wrong otherwise)."""
    try:
        with open(path, encoding="utf-8") as fh:
            run = json.load(fh)
    except FileNotFoundError:
        raise MabenchError(f"run result {path!r} does not exist") from None
    except IsADirectoryError:
        raise MabenchError(f"{path!r} is a directory; expected a run result (.json) written by `mabench run`") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MabenchError(f"run result {path!r} cannot be read as JSON: {exc}") from None
    if not (isinstance(run, dict) and str(run.get("schema", "")).startswith("mabench.run/")):
        got = repr(run.get("schema") if isinstance(run, dict) else type(run).__name__)
        if isinstance(run, dict) and "schema_version" in run and "cells" in run:
            got = f"a leaderboard of suite {run.get('suite', {}).get('name', '?')!r}"  # its cells are not runs
        raise MabenchError(f"{path!r} is not a run result of `mabench run` (expected schema mabench.run/N, got {got})")
    if not isinstance(run.get("records"), list):
        raise MabenchError(f"run result {path!r} has no episode records")
    _check_run(path, run)
    return run


def _check_run(path: str, run: dict[str, Any]) -> None:
    """Refuse a run result whose fields the comparison reads are damaged, naming the field or
    the record and what was expected (a hand-edited or truncated-and-repaired file)."""
    from mabench.evaluation.runner import RESULT_OUTCOMES, RUN_SCHEMA

    def refuse(what: str) -> None:
        raise MabenchError(f"run result {path!r}: {what}")

    newest = int(RUN_SCHEMA.rsplit("/", 1)[1])
    version = str(run["schema"]).rsplit("/", 1)[1]
    if not version.isdigit() or not 1 <= int(version) <= newest:
        refuse(f"schema {run['schema']!r} is not one this mabench reads (mabench.run/1 .. {RUN_SCHEMA})")
    if not isinstance(run.get("agent"), str) or not run["agent"]:
        refuse(f"'agent' must be the agent's name, got {run.get('agent')!r}")
    for key in ("agent_options", "traffic_options", "checkpoint", "traffic_checkpoint"):
        if run.get(key) is not None and not isinstance(run[key], dict):
            refuse(f"{key!r} must be an object (or null), got {type(run[key]).__name__} {run[key]!r}")
    first: dict[int, int] = {}
    for i, record in enumerate(run["records"]):
        if not isinstance(record, dict):
            refuse(f"record {i} is {type(record).__name__} {record!r}; expected an object with 'seed' and 'outcome'")
        seed, outcome = record.get("seed"), record.get("outcome")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            refuse(f"record {i} has seed {seed!r}; expected an integer >= 0")
        if outcome not in RESULT_OUTCOMES:
            import difflib

            close = difflib.get_close_matches(str(outcome), RESULT_OUTCOMES, n=1)
            refuse(
                f"record {i} (seed {seed}) has outcome {outcome!r}; expected one of {list(RESULT_OUTCOMES)}"
                + (f" (did you mean {close[0]!r}?)" if close else "")
            )
        if seed in first:
            refuse(f"records {first[seed]} and {i} are both of seed {seed}; a run has one episode per seed")
        first[seed] = i


def _label(run: dict[str, Any]) -> str:
    """The agent, its options and, for a learned one, its policy's hash (two checkpoints written at
    one path in turn are two policies)."""

    def one(agent, options, checkpoint):
        sha = (checkpoint or {}).get("sha256")
        return (
            agent
            + (" " + " ".join(f"{k}={v}" for k, v in sorted((options or {}).items())) if options else "")
            + (f" (policy {sha[:12]})" if sha else "")
        )

    label = one(run["agent"], run.get("agent_options"), run.get("checkpoint"))
    if (run.get("controlled_vehicles") or 1) > 1 and run.get("traffic_agent"):  # the other controlled cars' agent
        label += ", traffic " + one(run["traffic_agent"], run.get("traffic_options"), run.get("traffic_checkpoint"))
    return label


def compare_runs(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Paired comparison of two run results (``read_run``) on the seeds both ran."""
    differ = [k for k in PAIRING if a.get(k) != b.get(k)]
    if differ:
        detail = "; ".join(f"{k} {a.get(k)!r} against {b.get(k)!r}" for k in differ)
        raise MabenchError(
            f"the two runs are not of the same episodes ({detail}): only runs of one scenario pair by seed"
        )
    notes = []
    pa, pb = a.get("scenario_package"), b.get("scenario_package")
    if pa and pb and pa != pb:  # runs written before it was recorded have none
        notes.append(
            f"the scenario {a['scenario']!r} comes from {pa!r} in A and {pb!r} in B: if its traffic changed between "
            "the versions, the same seed is not the same episode and the paired tests do not hold"
        )
    ra = {r["seed"]: r for r in a["records"]}
    rb = {r["seed"]: r for r in b["records"]}
    seeds = sorted(set(ra) & set(rb))
    if not seeds:
        raise MabenchError(
            f"the two runs have no seed in common ({_seed_span(ra)} against {_seed_span(rb)}): "
            "run them with the same --seed and --episodes"
        )
    errors = {side: sum(r[s]["outcome"] == "error" for s in seeds) for side, r in (("A", ra), ("B", rb))}
    errored = {s for s in seeds if "error" in (ra[s]["outcome"], rb[s]["outcome"])}
    if errored:  # no outcome was observed there: a crashed agent must not read as "no success, no collision"
        notes.append(
            f"{len(errored)} of the {len(seeds)} seeds both ran ended with an error (A {errors['A']}, B "
            f"{errors['B']}): no outcome was observed there, so they are left out of the comparison"
        )
        seeds = [s for s in seeds if s not in errored]
        if not seeds:
            raise MabenchError(
                f"every seed both runs have ended with an error in A ({errors['A']}) or B ({errors['B']}): "
                "there is no outcome to compare (`mabench run` printed the errors)"
            )
    rows = []
    for outcome in OUTCOMES:
        xa = [ra[s]["outcome"] == outcome for s in seeds]
        xb = [rb[s]["outcome"] == outcome for s in seeds]
        ka, kb, n = sum(xa), sum(xb), len(seeds)
        p, only_a, only_b = stats.mcnemar(xa, xb)
        rows.append(
            {
                "outcome": outcome,
                "a": {"count": ka, "rate": ka / n, "ci95": list(stats.wilson(ka, n))},
                "b": {"count": kb, "rate": kb / n, "ci95": list(stats.wilson(kb, n))},
                "difference": (kb - ka) / n,
                "only_a": only_a,
                "only_b": only_b,
                "mcnemar_p": p,
                "fisher_p": stats.fisher(ka, n, kb, n),
            }
        )
    tested = [r for r in rows if r["only_a"] + r["only_b"] > 0]
    for r, adjusted in zip(tested, stats.holm([r["mcnemar_p"] for r in tested]), strict=True):
        r["mcnemar_p_holm"] = adjusted
    for r in rows:
        r.setdefault("mcnemar_p_holm", 1.0)
    return {
        "schema": COMPARE_SCHEMA,
        "scenario": a["scenario"],
        "scenario_options": a.get("scenario_options") or {},
        "controlled_vehicles": a.get("controlled_vehicles", 1),
        "a": {
            "agent": _label(a),
            "package": a.get("agent_package"),
            "episodes": len(ra),
            "interrupted": bool(a.get("interrupted")),
        },
        "b": {
            "agent": _label(b),
            "package": b.get("agent_package"),
            "episodes": len(rb),
            "interrupted": bool(b.get("interrupted")),
        },
        "notes": notes,
        "paired_seeds": len(seeds),
        "error_seeds": len(errored),
        "seed_range": [seeds[0], seeds[-1]],
        "outcomes": rows,
    }


def _seed_span(records: dict[int, Any]) -> str:
    return f"seeds {min(records)}..{max(records)}" if records else "no episodes"


def format_comparison(c: dict[str, Any]) -> str:
    """A short table of :func:`compare_runs`'s result."""

    def name(side):  # a third-party agent with its package's version (runs of two versions differ there)
        package = c[side].get("package") or ""
        return c[side]["agent"] + (f" [{package}]" if package and not package.startswith("mabench ") else "")

    a, b = name("a"), name("b")
    from mabench.evaluation.runner import cell_label

    lines = [
        f"{cell_label(c)}: A = {a}, B = {b}; {c['paired_seeds']} paired seeds ({c['seed_range'][0]}..{c['seed_range'][1]})"
        + ("; the ego's outcomes" if c.get("controlled_vehicles", 1) > 1 else "")
    ]
    lines += [f"  note: {note}" for note in c.get("notes", [])]
    for side in ("a", "b"):
        if c[side].get("interrupted"):
            lines.append(f"  ({side.upper()} is an interrupted run: its result holds only the episodes that finished)")
        if c[side]["episodes"] > c["paired_seeds"]:
            lines.append(f"  ({side.upper()} ran {c[side]['episodes']} episodes; only the seeds both ran are compared)")
    lines.append(
        f"  {'outcome':<10} {'A':>16} {'B':>16} {'B - A':>7}  {'A only':>6} {'B only':>6}  McNemar p (Holm)  Fisher p"
    )

    def cell(x):
        return f"{100 * x['rate']:5.1f}% [{100 * x['ci95'][0]:.0f}, {100 * x['ci95'][1]:.0f}]"

    for r in c["outcomes"]:
        if r["a"]["count"] == r["b"]["count"] == 0:
            continue
        p = f"{r['mcnemar_p']:.3g} ({r['mcnemar_p_holm']:.3g})"
        lines.append(
            f"  {r['outcome']:<10} {cell(r['a']):>16} {cell(r['b']):>16} {100 * r['difference']:+6.1f}  "
            f"{r['only_a']:>6} {r['only_b']:>6}  {p:<16}  {r['fisher_p']:.3g}"
        )
    lines.append(
        "  rates with Wilson 95% intervals; McNemar: exact, on the seeds where only one of the two had the outcome"
    )
    return "\n".join(lines)
