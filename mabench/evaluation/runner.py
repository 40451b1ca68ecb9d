"""Run an agent on a scenario for many seeded episodes, in one or several processes.

Episode i uses seed ``base_seed + i`` (``mabench.evaluation.episode``), so results are
identical for any ``workers``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
from typing import Any

import numpy as np

from mabench import registry
from mabench._signals import worker_signals
from mabench.agents.checkpoint import describe
from mabench.errors import MabenchError
from mabench.evaluation.episode import EpisodeRunner, RunSpec
from mabench.evaluation.marl import format_joint, joint_stats
from mabench.evaluation.stats import timing_summary, wilson
from mabench.provenance import provenance
from mabench.scenarios.base import OUTCOMES

RESULT_OUTCOMES = (*OUTCOMES, "error")  #: every outcome a record can have, in the scenario's decision order


def is_episode_record(record: Any) -> bool:
    """Whether ``record`` (read back from a stream) has what results are built from: an int seed, a
    known outcome, int steps and a numeric return. A line that parses but lacks them is damaged."""
    return (
        isinstance(record, dict)
        and type(record.get("seed")) is int
        and record.get("outcome") in RESULT_OUTCOMES
        and type(record.get("steps")) is int
        and isinstance(record.get("return"), int | float)
        and not isinstance(record.get("return"), bool)
    )


#: /2: counts and rates carry ``wrong_exit``; /3: ``agents`` (per controlled car) and ``joint``;
#: /4: ``traffic_options``, ``traffic_checkpoint``, ``agent_package`` and ``traffic_package`` (distribution and version)
RUN_SCHEMA = "mabench.run/4"


_WORKER: EpisodeRunner | None = None


def process_context():
    """The multiprocessing context of every worker pool: ``fork`` on Linux (cheap, inherits
    the imported libraries), ``spawn`` elsewhere (macOS and Windows, where forking a process
    that has loaded these libraries is unsafe or impossible)."""
    import multiprocessing as mp

    return mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")


def _init_worker(spec: RunSpec) -> None:
    """A pool worker (``mabench._signals.worker_signals``)."""
    worker_signals()
    _make_worker(spec)


def _make_worker(spec: RunSpec) -> None:
    global _WORKER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    _WORKER = EpisodeRunner(spec)


def _run_one(seed: int) -> dict[str, Any]:
    assert _WORKER is not None  # made by _make_worker
    return _WORKER.episode(seed)


def run_episodes(
    spec: RunSpec, workers: int = 1, progress: bool = True, on_record=None, done: list[dict] | None = None
) -> tuple[list[dict], bool]:
    """Run ``spec.episodes`` episodes; returns (records sorted by seed, interrupted).

    ``done``: records of episodes of this run that already finished (a resumed run): their seeds
    are not run again and their records are returned with the new ones. ``on_record(record)`` is
    called as each new episode finishes (e.g. to stream to a file). At most one worker process
    per episode is started. Ctrl-C stops the run and returns what finished.
    """
    from tqdm import tqdm

    records: list[dict] = list(done or [])
    finished = {r["seed"] for r in records}
    seeds = [s for s in range(spec.seed, spec.seed + spec.episodes) if s not in finished]
    workers = min(workers, len(seeds))  # no process without an episode to run
    interrupted = False
    bar = tqdm(
        total=spec.episodes,
        initial=len(records),
        desc=f"{spec.agent} on {spec.scenario}",
        unit="ep",
        disable=not progress,
        file=sys.stderr,
    )

    def collect(record):
        records.append(record)
        if on_record is not None:
            on_record(record)
        counts = {o: sum(r["outcome"] == o for r in records) for o in ("success", "collision")}
        bar.set_postfix(success=counts["success"], collision=counts["collision"], refresh=False)
        bar.update(1)

    try:
        if not seeds:
            pass
        elif workers <= 1:
            _make_worker(spec)  # in this process: Ctrl-C stays the caller's
            for seed in seeds:
                collect(_run_one(seed))
        else:
            with process_context().Pool(min(workers, len(seeds)), initializer=_init_worker, initargs=(spec,)) as pool:
                try:
                    for record in pool.imap_unordered(_run_one, seeds, chunksize=1):
                        collect(record)
                    pool.close()  # done: the workers end by themselves (see leaderboard.execute)
                    pool.join()
                except KeyboardInterrupt:
                    pool.terminate()
                    raise
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    records.sort(key=lambda r: r["seed"])
    return records, interrupted


# --- the episodes stream of a run (``mabench run --resume``) ----------------------------------------
STREAM_FORMAT = "mabench.run-episodes/1"  #: first line of a run's episodes stream


def stream_path(out: str) -> str:
    """Where a run writing ``out`` streams its episodes while it goes: ``<out without .json>.episodes.jsonl``
    (removed when the run completes; kept after an interruption or a kill, for ``--resume``)."""
    root, ext = os.path.splitext(out)
    return (root if ext == ".json" else out) + ".episodes.jsonl"


def _identity(spec: RunSpec) -> dict[str, Any]:
    """What must match for a resumed run to keep earlier episodes: everything but the seed range,
    and the policies the agents act from (a checkpoint retrained at the same path is another run)."""
    fields = {k: v for k, v in dataclasses.asdict(spec).items() if k not in ("episodes", "seed")}
    fields["policy"] = _policy_hash(spec.agent, spec.agent_options)
    if spec.controlled_vehicles > 1:
        fields["traffic_policy"] = _policy_hash(spec.traffic_agent or spec.agent, spec.effective_traffic_options())
    return json.loads(json.dumps(fields))  # tuples as lists, as read back from the file


def _policy_hash(agent: str, options: dict[str, Any]) -> str | None:
    info = describe(agent, options)
    return (info or {}).get("sha256")


def stream_has_episodes(path: str) -> bool:
    """``path`` exists and holds a line after its header (an episode, or what a kill left of one)."""
    try:
        with open(path, "rb") as fh:
            return sum(1 for line in fh if line.strip()) > 1
    except FileNotFoundError:
        return False
    except OSError:
        return True  # cannot tell: keep it, --resume says what is wrong with it


def stream_header(spec: RunSpec) -> dict[str, Any]:
    return {"format": STREAM_FORMAT, "run": _identity(spec), "seed": spec.seed, "episodes": spec.episodes}


def load_stream(path: str, spec: RunSpec) -> list[dict]:
    """The records in ``path`` (a run's episodes stream) of the seeds ``spec`` runs. The stream
    must be of the same run (agent, scenario, options, controlled cars): else a
    :class:`MabenchError` says what differs. A line a kill cut short is skipped with a warning."""
    try:
        with open(path, encoding="utf-8") as fh:
            lines = [line for line in fh.read().split("\n") if line.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise MabenchError(f"--resume: cannot read {path!r}: {exc}") from None
    try:
        header = json.loads(lines[0]) if lines else None
    except json.JSONDecodeError:
        header = None
    if not isinstance(header, dict) or header.get("format") != STREAM_FORMAT:
        raise MabenchError(
            f"--resume: {path!r} is not a mabench run's episodes stream (its first line is not a {STREAM_FORMAT} header)"
        )
    saved, wanted = header.get("run") or {}, _identity(spec)
    # (a header written before the policies were recorded has no policy keys: those are not compared)
    differ = [k for k in wanted if saved.get(k) != wanted[k] and (k in saved or k not in ("policy", "traffic_policy"))]
    changed = [k for k in ("policy", "traffic_policy") if k in differ]
    if changed and changed == differ:
        k = changed[0]
        raise MabenchError(
            f"--resume: the episodes in {path!r} ran with another {'traffic ' if k == 'traffic_policy' else ''}policy "
            f"(checkpoint sha256 {str(saved.get(k))[:16]}, now {str(wanted[k])[:16]}): the checkpoint has changed since; "
            "delete the stream to run every episode with the new one, or give another --out"
        )
    if differ:
        detail = "; ".join(f"{k} {saved.get(k)!r}, not {wanted[k]!r}" for k in differ)
        raise MabenchError(
            f"--resume: {path!r} holds episodes of another run ({detail}): give that run's options, or another --out"
        )
    records: dict[Any, dict[str, Any]] = {}
    bad: list[int] = []
    for number, line in enumerate(lines[1:], 2):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if not is_episode_record(record):
            bad.append(number)
            continue
        records.setdefault(record["seed"], record)
    if bad:
        kept = ""
        if bad != [len(lines)]:  # not only the last line (what a kill leaves): keep the file as it was
            from mabench._io import write_atomic

            write_atomic(path + ".damaged", lambda tmp: shutil.copyfile(path, tmp))
            kept = f"; the file as it was is kept as {path}.damaged"
        print(
            f"warning: {path}: {len(bad)} line(s) are not episode records (damaged, or cut short by a kill): "
            f"skipped, their seeds run again{kept}",
            file=sys.stderr,
        )
    outside = [s for s in records if not spec.seed <= s < spec.seed + spec.episodes]
    if outside:  # they would be lost: the stream is rewritten with the run's seeds and removed at its end
        raise MabenchError(
            f"--resume: {path!r} holds episodes of seeds outside --seed {spec.seed} --episodes {spec.episodes} "
            f"(e.g. seed {min(outside)}; its run was --seed {header.get('seed', '?')} --episodes "
            f"{header.get('episodes', '?')}): resume with a seed range that covers them"
        )
    return [records[s] for s in sorted(records)]


def run_options(spec: RunSpec) -> dict[str, Any]:
    """The options a result records besides agent, scenario and K (the traffic's only with K > 1)."""
    k = spec.controlled_vehicles
    return {
        "agent_options": spec.agent_options,
        "scenario_options": spec.scenario_options,
        "traffic_agent": (spec.traffic_agent or spec.agent) if k > 1 else None,
        "traffic_options": spec.effective_traffic_options() if k > 1 else None,
    }


def summarise(
    spec: RunSpec, records: list[dict], interrupted: bool = False, wall_time: float | None = None, workers: int = 1
) -> dict[str, Any]:
    """The result JSON of a run (see README, "Result files")."""
    n = len(records)
    counts = {o: sum(r["outcome"] == o for r in records) for o in RESULT_OUTCOMES}
    rates = {}
    for o in RESULT_OUTCOMES:
        lo, hi = wilson(counts[o], n)
        rates[o] = {"rate": counts[o] / n if n else None, "ci95": [lo, hi]}
    times = [t for r in records for t in r.get("_times", [])]
    successes = [r["steps"] for r in records if r["outcome"] == "success"]
    result = {
        "schema": RUN_SCHEMA,
        "agent": spec.agent,
        "scenario": spec.scenario,
        "episodes": n,
        "episodes_requested": spec.episodes,
        "seed": spec.seed,
        "controlled_vehicles": spec.controlled_vehicles,
        **{k: v for k, v in run_options(spec).items() if k.startswith("traffic_")},
        "traffic_checkpoint": describe(spec.traffic_agent or spec.agent, spec.effective_traffic_options())
        if spec.controlled_vehicles > 1
        else None,
        "agent_options": spec.agent_options,
        "checkpoint": describe(spec.agent, spec.agent_options),
        "agent_package": registry.agent_spec(spec.agent).package,
        "traffic_package": registry.agent_spec(spec.traffic_agent or spec.agent).package
        if spec.controlled_vehicles > 1
        else None,
        "scenario_options": spec.scenario_options,
        "scenario_package": registry.scenario_spec(spec.scenario).package,
        "interrupted": interrupted,
        "counts": counts,
        "rates": rates,
        "mean_return": played_mean_return(records),
        "mean_steps_to_success": float(np.mean(successes)) if successes else None,
        "step_time_ms": timing_summary(times),
        "solver_failures": sum(r.get("solver_failures", 0) for r in records)
        if any("solver_failures" in r for r in records)
        else None,
        "workers": workers,
        "wall_time_s": wall_time,
        **provenance(),
        "joint": joint_stats(records, RESULT_OUTCOMES, _control_period(spec)) if spec.controlled_vehicles > 1 else None,
        "records": [{k: v for k, v in r.items() if not k.startswith("_")} for r in records],
    }
    return result


def _control_period(spec: RunSpec) -> float:
    return 1.0 / registry.scenario_spec(spec.scenario).config(**spec.scenario_options).policy_frequency


def _seed_label(result: dict[str, Any]) -> str:
    """The seeds a run's summary names: "seeds a..b", or after an interruption with several workers,
    whose finished seeds need not be the first ones, "n of seeds a..b" (the requested range)."""
    first, n = result["seed"], result["episodes"]
    if n == 0:
        return "none finished"
    seeds = sorted(r["seed"] for r in result.get("records") or [])
    if not seeds or seeds == list(range(first, first + len(seeds))):
        return f"seeds {first}..{first + n - 1}"
    last = first + max(result.get("episodes_requested") or n, 1) - 1
    return f"{len(seeds)} of seeds {first}..{last}"


def cell_label(result: dict[str, Any]) -> str:
    """The scenario of a run as a leaderboard cell id: ``<scenario>[key=value,...]@<k>``."""
    options = result.get("scenario_options") or {}
    k = result.get("controlled_vehicles") or 1
    return (
        result["scenario"]
        + ("[" + ",".join(f"{key}={value}" for key, value in sorted(options.items())) + "]" if options else "")
        + (f"@{k}" if k > 1 else "")
    )


def format_table(result: dict[str, Any]) -> str:
    """A short human-readable summary of a run."""
    n = result["episodes"]
    lines = [f"{result['agent']} on {cell_label(result)}: {n} episodes ({_seed_label(result)})"]
    lines.append(f"  {'outcome':<10} {'count':>6} {'rate':>7}   95% CI (Wilson)")
    for o in RESULT_OUTCOMES:
        c = result["counts"][o]
        if o == "error" and c == 0:
            continue
        r = result["rates"][o]
        rate = f"{100 * r['rate']:6.1f}%" if r["rate"] is not None else "   n/a"
        lines.append(f"  {o:<10} {c:>6} {rate}   [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]")
    if result["counts"].get("wrong_exit") and n:
        k = result["counts"]["success"] + result["counts"]["wrong_exit"]
        lo, hi = wilson(k, n)
        lines.append(
            f"  any exit   {k:>6} {100 * k / n:6.1f}%   [{100 * lo:.1f}, {100 * hi:.1f}]  (the paper's success: success + wrong_exit)"
        )
    if result.get("joint"):
        lines[0] += " -- the ego's outcomes; per car and joint below"
        lines += format_joint(result["joint"])
    st = result["step_time_ms"]
    if st["n"]:
        lines.append(f"  act time   median {st['median']:.2f} ms, p95 {st['p95']:.2f} ms, mean {st['mean']:.2f} ms")
    if result.get("mean_return") is not None:
        lines.append(f"  mean return {result['mean_return']:.2f}")
    if result.get("solver_failures") is not None:
        lines.append(f"  solver failures {result['solver_failures']}")
    return "\n".join(lines)


def played_mean_return(records: list[dict]) -> float | None:
    """The mean return of the episodes that were played out (an ``error`` episode's partial return
    is left out); None if there are none."""
    played = [r["return"] for r in records if r.get("outcome") != "error"]
    return float(np.mean(played)) if played else None
