"""Run a suite and build its leaderboard: JSON (schema-validated), Markdown, plots.

Flow: suite -> tasks (agent, cell, seed) -> episodes (local processes or Ray tasks), streamed
to ``<out>/<suite>.episodes.jsonl`` as they finish (a killed run resumes from it) -> per-cell
statistics -> pairwise Fisher tests with Holm correction -> transfer matrix -> reproduction
table -> ``<suite>.json`` + ``<suite>.md`` + ``<suite>_outcomes.png`` + ``<suite>_transfer.png``.

The reproduction table (:func:`reproduction`, :func:`reproduction_markdown`)
sets the paper's 18 reported cells (its 3 methods x intersection and merge, easy / moderate /
hard) beside ours under the paper's scoring: success = ``success + wrong_exit`` (any exit,
highway-env's ``has_arrived``), the intersection rows from ``intersection-<density>``, the three
merge rows all from ``merge-paper`` (the published merge reads no density). The benchmark's own
tables keep own-exit success.

Schema 2.0 (from 1.0): the ``wrong_exit`` outcome in every cell's counts and rates, and the
``reproduction`` section. 2.1: multi-agent cells (``<scenario>@<k>``, ``controlled_vehicles``
per cell, the ``joint`` metrics of ``mabench.evaluation.marl``) and the episode-level
comparison metrics ``all_success``, ``any_collision`` and ``deadlock``.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import sys
import textwrap
import time
from collections import defaultdict
from itertools import combinations
from typing import Any

import numpy as np

from mabench._io import (
    exclusive,
    save_figure_atomic,
    write_atomic,
    write_json_atomic,
    write_lines_atomic,
    write_text_atomic,
)
from mabench._signals import worker_signals
from mabench.agents.checkpoint import describe
from mabench.errors import MabenchError
from mabench.evaluation import stats
from mabench.evaluation.episode import EpisodeRunner, RunSpec
from mabench.evaluation.marl import EPISODE_METRICS, joint_stats
from mabench.evaluation.runner import RESULT_OUTCOMES, is_episode_record, played_mean_return, process_context
from mabench.evaluation.suites import (
    PUBLISHED_MERGE_MPC,
    REPRODUCTION_CELLS,
    Suite,
    SuiteAgent,
    is_plain,
    parse_cell,
    same_setting,
)
from mabench.provenance import git_commit, platform_info, short_commit, versions

SCHEMA_VERSION = "2.4"
SCHEMA_PATH = os.path.join(os.path.dirname(os.path.dirname(__file__)), "schemas", "leaderboard.schema.json")

#: the paper's intersection and merge results tables: success / collision [%]
PAPER_RESULTS = {
    "intersection-easy": {"MPC-RL": (94.8, 5.2), "Pure MPC": (89.4, 10.5), "Pure PPO": (83.4, 5.9)},
    "intersection-moderate": {"MPC-RL": (82.6, 17.2), "Pure MPC": (77.6, 22.3), "Pure PPO": (73.8, 26.1)},
    "intersection-hard": {"MPC-RL": (67.3, 32.2), "Pure MPC": (62.8, 36.4), "Pure PPO": (53.3, 42.1)},
    "intersection (pooled)": {"MPC-RL": (81.6, 18.2), "Pure MPC": (76.6, 23.1), "Pure PPO": (70.2, 24.7)},
    "merge-easy": {"MPC-RL": (100.0, 0.0), "Pure MPC": (100.0, 0.0), "Pure PPO": (0.0, 0.0)},
    "merge-moderate": {"MPC-RL": (100.0, 0.0), "Pure MPC": (100.0, 0.0), "Pure PPO": (0.0, 0.0)},
    "merge-hard": {"MPC-RL": (83.3, 16.7), "Pure MPC": (87.8, 12.2), "Pure PPO": (0.0, 0.0)},
}
#: the paper's 18 cells of the reproduction table: (paper's cell, our cell it is compared with)
REPRODUCTION_CELL_MAP = (
    ("intersection-easy", "intersection-easy"),
    ("intersection-moderate", "intersection-moderate"),
    ("intersection-hard", "intersection-hard"),
    ("merge-easy", "merge-paper"),  # the published merge reads no density: one scenario, three rows
    ("merge-moderate", "merge-paper"),
    ("merge-hard", "merge-paper"),
)
PAPER_METHODS = ("MPC-RL", "Pure MPC", "Pure PPO")  #: suite labels of the paper's methods, in its tables' order
PAPER_SUCCESS_OUTCOMES = ("success", "wrong_exit")  #: the paper's success: arrival at any exit
OUTSIDE_MARK = "\u2020"  #: marks a paper value outside our Wilson 95% interval
PAPER_EPISODES = 1000  #: the paper's episodes per method and cell
PAPER_TRAINING_STEPS = 4_000_000  #: the paper's PPO budget (its hyper-parameter table)
MERGE_MPC = PUBLISHED_MERGE_MPC.label  #: the paper's "Pure MPC" of its merge table
#: every comparative claim of the paper's Section V (its intersection and merge results tables and their text):
#: (A, B, the paper's cell, our cell, metric, direction of A vs B: +1 higher, -1 lower, 0 no significant difference,
#: the paper's significance). The paper's change is computed from :data:`PAPER_RESULTS`; the merge rows compare
#: on merge-paper, which all three of the paper's merge rows come from.
PAPER_CLAIMS = (
    ("MPC-RL", "Pure MPC", "intersection (pooled)", "intersection (pooled)", "success", +1, "p < 0.001"),
    ("MPC-RL", "Pure MPC", "intersection (pooled)", "intersection (pooled)", "collision", -1, "p < 0.001"),
    ("MPC-RL", "Pure PPO", "intersection (pooled)", "intersection (pooled)", "success", +1, "p < 0.001"),
    ("MPC-RL", "Pure PPO", "intersection (pooled)", "intersection (pooled)", "collision", -1, "p < 0.001"),
    ("Pure MPC", "Pure PPO", "intersection (pooled)", "intersection (pooled)", "success", +1, "p < 0.001"),
    ("Pure MPC", "Pure PPO", "intersection (pooled)", "intersection (pooled)", "collision", 0, "p = 0.146"),
    ("MPC-RL", "Pure MPC", "intersection-easy", "intersection-easy", "success", +1, "p < 0.001"),
    ("MPC-RL", "Pure MPC", "intersection-easy", "intersection-easy", "collision", -1, "p < 0.001"),
    ("MPC-RL", "Pure MPC", "intersection-moderate", "intersection-moderate", "success", +1, "p < 0.01"),
    ("MPC-RL", "Pure MPC", "intersection-moderate", "intersection-moderate", "collision", -1, "p < 0.01"),
    ("MPC-RL", "Pure MPC", "intersection-hard", "intersection-hard", "success", +1, "p = 0.039"),
    ("MPC-RL", "Pure MPC", "intersection-hard", "intersection-hard", "collision", 0, "p = 0.053"),
    ("MPC-RL", MERGE_MPC, "merge-easy", "merge-paper", "success", 0, "identical outcomes"),
    ("MPC-RL", MERGE_MPC, "merge-moderate", "merge-paper", "success", 0, "identical outcomes"),
    (MERGE_MPC, "MPC-RL", "merge-hard", "merge-paper", "success", +1, "p < 0.01"),
    (MERGE_MPC, "MPC-RL", "merge-hard", "merge-paper", "collision", -1, "p < 0.01"),
)
CLAIM_ALPHA = 0.05  #: a claim is supported when its Holm-corrected Fisher p is below this, in its direction


# --- episodes ------------------------------------------------------------------------------------
_CACHE: dict[tuple, EpisodeRunner] = {}


def _spec(agent: SuiteAgent, cell: str) -> RunSpec:
    scenario, k, options = parse_cell(cell)
    return RunSpec(
        scenario_options=options,
        agent=agent.name,
        scenario=scenario,
        episodes=1,
        controlled_vehicles=k,
        agent_options=dict(agent.options),
    )


def checkpoint_info(agent: SuiteAgent) -> dict[str, Any] | None:
    """Which policy a suite row evaluates (``mabench.agents.checkpoint.describe``)."""
    return describe(agent.name, agent.options)


def _checkpoint_ids(suite: Suite) -> dict[str, str | None]:
    """Per agent label, the short checkpoint hash that its episode records carry."""
    ids = {}
    for agent in suite.agents:
        info = checkpoint_info(agent)
        ids[agent.label] = info["sha256"][:16] if info and info.get("sha256") else None
    return ids


def run_task(agent: SuiteAgent, cell: str, seed: int, checkpoint: str | None = None) -> dict[str, Any]:
    """One episode, as a JSONL record (tagged with the agent's checkpoint hash, so a resumed
    run never mixes episodes of two policies). Each worker keeps its (agent, cell) set-ups."""
    key = (agent.name, json.dumps(agent.options, sort_keys=True), cell)
    worker = _CACHE.get(key)
    if worker is None:
        if len(_CACHE) >= 32:
            _CACHE.pop(next(iter(_CACHE)))
        try:
            worker = _CACHE[key] = EpisodeRunner(_spec(agent, cell))
        except MabenchError as exc:
            return {
                "agent": agent.label,
                "scenario": cell,
                "seed": seed,
                "outcome": "error",
                "steps": 0,
                "return": 0.0,
                "error": str(exc),
                **({"checkpoint": checkpoint} if checkpoint else {}),
            }
    record = worker.episode(seed)
    times = record.pop("_times", [])
    record.pop("traceback", None)
    t = np.asarray(times)
    record["act_ms"] = [
        int(t.size),
        float(t.mean()) if t.size else None,
        float(t.std()) if t.size else None,
        float(np.median(t)) if t.size else None,
        float(np.percentile(t, 95)) if t.size else None,
    ]
    commit = _episode_commit()
    return {
        "agent": agent.label,
        "scenario": cell,
        **record,
        **({"checkpoint": checkpoint} if checkpoint else {}),
        **({"commit": commit} if commit else {}),
    }


@functools.lru_cache(maxsize=1)
def _episode_commit() -> str | None:
    """The mabench commit that runs this episode (10 hex digits, ``-dirty`` after them for a
    checkout with uncommitted changes; once per process), so that a board
    whose rows were run at different commits (``--resume``) says which commit ran each row."""
    return short_commit(git_commit())


def row_commits(
    records: list[dict], labels: list[str], known: dict[str, list[str]] | None = None
) -> dict[str, list[str]]:
    """Per row, the commits its episodes were run at. Episodes of before 2026-12-18 do not carry
    theirs: for them the previous board's ``known`` entry of the row is kept (``--resume``), else
    ``"unrecorded"``."""
    seen: dict[str, set] = {label: set() for label in labels}
    for r in records:
        label = r.get("agent")
        if label not in seen:
            continue
        if r.get("commit"):
            seen[label].add(r["commit"])
        else:
            seen[label].update([c for c in (known or {}).get(label, []) if c != "unrecorded"] or ["unrecorded"])
    return {label: sorted(c) for label, c in seen.items()}


def _previous_board(out_dir: str, suite: Suite) -> dict[str, Any]:
    """The board a ``--resume`` adds to, as written (empty if there is none or it cannot be read)."""
    try:
        with open(os.path.join(out_dir, f"{suite.name}.json")) as fh:
            board = json.load(fh)
    except (OSError, ValueError):
        return {}
    return board if isinstance(board, dict) else {}


def previous_row_commits(out_dir: str, suite: Suite) -> dict[str, list[str]]:
    """``row_commits`` of the board a ``--resume`` adds to (empty if there is none, or it has none)."""
    rows = _previous_board(out_dir, suite).get("row_commits")
    return rows if isinstance(rows, dict) else {}


def _warn_mixed_rows(out_dir: str, suite: Suite, done: list[dict], rows: set[str]) -> None:
    """On ``--resume``, say which rows with episodes to run now will mix episodes of two definitions
    (the previous board's row options differ) or of two commits (the kept episodes record another)."""
    try:
        before = {a.get("label"): a for a in _previous_board(out_dir, suite)["suite"]["agents"]}
    except (KeyError, TypeError, AttributeError):
        before = {}
    now = {a["label"]: a for a in suite.to_json()["agents"]}
    commit = _episode_commit()
    have = {episode_key(r) for r in done}
    to_run = {a.label for a, c, seed in suite.tasks() if (a.label, c, seed) not in have}
    for label in sorted(rows & to_run):
        kept = [r for r in done if r.get("agent") == label]
        if not kept:
            continue
        if label in before and before[label] != now[label]:
            print(
                f"warning: resume: row {label!r} was defined otherwise when its {len(kept)} kept episode(s) ran "
                f"({before[label]} then, {now[label]} now); use --overwrite to run it again in full",
                file=sys.stderr,
            )
        others = sorted({r["commit"] for r in kept if r.get("commit") and r["commit"] != commit})
        if commit and others:
            print(
                f"warning: resume: row {label!r} keeps episodes of commit(s) {', '.join(others)}; "
                f"the rest run at {commit} (the board's row_commits lists both)",
                file=sys.stderr,
            )


#: reset states each worker keeps: the agents of a (cell, seed) run together (see ``execute``)
RESET_CACHE = 4


def _init_pool_worker() -> None:
    """Pool worker set-up: as :func:`_init_local`, and Ctrl-C is left to the main process
    (which keeps the finished episodes and stops the pool): a terminal's SIGINT reaches the
    whole process group, and workers would otherwise each print a KeyboardInterrupt."""
    worker_signals()
    _init_local()


def _init_local() -> int:
    """Worker set-up (a pool worker, or this process for one worker); returns the reset-cache
    size it replaced."""
    from mabench.scenarios.base import set_reset_cache

    previous = set_reset_cache(RESET_CACHE)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    return previous


def _run_local_task(task):
    return run_task(*task)


def execute(
    tasks,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    on_record=None,
    progress: bool = True,
    group: int = 1,
):
    """Run tasks, calling ``on_record`` for each finished episode (in completion order).

    ``group``: tasks are handed to workers in chunks of this many consecutive tasks (a
    suite's agents per (cell, seed)), so that each worker resets a paired episode once.
    """
    from tqdm import tqdm

    if not tasks:  # nothing to run (a rebuild): start no worker
        return
    bar = tqdm(total=len(tasks), unit="ep", desc="leaderboard", disable=not progress, file=sys.stderr, mininterval=1.0)
    try:
        if backend == "local":
            if workers <= 1:
                from mabench.scenarios.base import set_reset_cache

                previous = _init_local()
                try:
                    for task in tasks:
                        on_record(run_task(*task))
                        bar.update(1)
                finally:  # the cache is the leaderboard's: not left on in the caller's process
                    set_reset_cache(previous)
            else:
                with process_context().Pool(min(workers, len(tasks)), initializer=_init_pool_worker) as pool:
                    for record in pool.imap_unordered(_run_local_task, tasks, chunksize=max(int(group), 1)):
                        on_record(record)
                        bar.update(1)
                    # done: let the workers end by themselves (the with's terminate() would signal
                    # them, and one still starting has the main process's handlers)
                    pool.close()
                    pool.join()
        elif backend == "ray":
            _execute_ray(tasks, workers, address, on_record, bar, group)
        else:
            raise MabenchError(f"--backend must be 'local' or 'ray', got {backend!r}")
    finally:
        bar.close()


def require_ray():
    """The ``ray`` module, or a clear error naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise MabenchError("the ray backend needs Ray: pip install 'mabench[ray]'") from None
    return ray


def _execute_ray(tasks, workers, address, on_record, bar, group: int = 1) -> None:
    ray = require_ray()
    started = not ray.is_initialized()
    if started:
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
            ignore_reinit_error=True,
        )
    remote = ray.remote(num_cpus=1)(_ray_batch)
    batch = 2 * max(int(group), 1)  # whole (cell, seed) groups per Ray task
    pending = [remote.remote(tasks[i : i + batch]) for i in range(0, len(tasks), batch)]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for record in ray.get(done[0]):
                on_record(record)
                bar.update(1)
    finally:
        if started:
            ray.shutdown()


def _ray_batch(tasks):
    _init_local()
    return [run_task(*t) for t in tasks]


# --- the run -------------------------------------------------------------------------------------
def jsonl_path(out_dir: str, suite: Suite) -> str:
    return os.path.join(out_dir, f"{suite.name}.episodes.jsonl")


def load_jsonl(path: str, damaged: list[int] | None = None) -> list[dict]:
    """The episode records of ``path``. A line that is not a record (the last one a kill cut short,
    or a damaged one) is skipped with a warning, and every intact record is kept; a resumed run
    then runs the skipped episodes again. A repeat of an episode already read (same agent, cell
    and seed: two runs appended to one file) is dropped with a warning; the first one is kept."""
    records: list[dict] = []
    bad: list[int] = []
    seen: set[tuple] = set()
    repeats = 0
    if not os.path.exists(path):
        return records
    with open(path, "rb") as fh:  # bytes: a damaged line need not be UTF-8, and costs only itself
        lines = fh.read().decode("utf-8", errors="replace").split("\n")
    for number, line in enumerate(lines, 1):
        line = line.strip()
        if not line:
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if is_episode_record(record) and all(isinstance(record.get(k), str) for k in ("agent", "scenario")):
            key = episode_key(record)
            if key in seen:
                repeats += 1
                continue
            seen.add(key)
            records.append(record)
        else:
            bad.append(number)
    cut = bad == [len(lines) if lines[-1].strip() else len(lines) - 1]  # only the last line: a kill mid-write
    if bad and not cut:
        if damaged is not None:
            damaged.extend(bad)
        shown = ", ".join(map(str, bad[:10])) + (" ..." if len(bad) > 10 else "")
        print(
            f"warning: {path}: {len(bad)} line(s) are not episode records (line {shown}): skipped; "
            f"{len(records)} records kept",
            file=sys.stderr,
        )
    if repeats:
        print(
            f"warning: {path}: {repeats} record(s) repeat an episode read before (same agent, cell and seed): "
            "dropped, the first of each kept",
            file=sys.stderr,
        )
    return records


def episode_key(record: dict) -> tuple:
    """What identifies an episode of a suite: its row, cell and seed."""
    return (record["agent"], record["scenario"], record["seed"])


def select_agents(suite: Suite, names: list[str] | None) -> list[SuiteAgent]:
    """The suite rows named in ``names`` (agent names such as ``mpc_plus``, or row labels); all
    rows when ``names`` is None."""
    if not names:
        return list(suite.agents)
    from mabench.errors import UnknownNameError

    known = {a.name: a for a in suite.agents} | {a.label: a for a in suite.agents}
    for name in names:
        if name not in known:
            raise UnknownNameError("agent", name, list(dict.fromkeys(known)), of=f"in suite {suite.name!r}")
    return [a for a in suite.agents if a.name in names or a.label in names]


def run_suite(
    suite: Suite,
    out_dir: str,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
    agents: list[str] | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Run (or resume) a suite and write its leaderboard files; returns the leaderboard dict.

    ``agents``: run only these rows (names or labels); the board covers the whole suite and
    is marked incomplete until every row has run (``--resume`` adds rows to a board).
    Episodes already in ``<out_dir>/<suite>.episodes.jsonl`` are kept (``resume``) or, only with
    ``overwrite``, discarded; with neither the run is refused, so that no finished episode is lost."""
    rows = {a.label for a in select_agents(suite, agents)}
    os.makedirs(out_dir, exist_ok=True)
    path = jsonl_path(out_dir, suite)
    with _exclusive(path):
        return _run_suite(suite, out_dir, path, rows, workers, backend, address, resume, progress, overwrite)


def _exclusive(path: str):
    """Hold ``<path>.lock`` while inside: a second run on the same episodes file is refused (its
    appends would otherwise interleave with this run's, or go to a file this run replaces)."""
    return exclusive(
        path + ".lock",
        f"another mabench leaderboard run is writing {path!r}: wait for it to end, or give another --out",
        remove=True,
    )


def _run_suite(suite, out_dir, path, rows, workers, backend, address, resume, progress, overwrite) -> dict[str, Any]:
    if not resume and not overwrite and os.path.exists(path) and os.path.getsize(path) > 0:
        raise MabenchError(
            f"{path!r} already holds episodes of this suite: add --resume to keep them (it runs only the "
            "missing episodes, and with none missing rebuilds the board), or --overwrite to run every episode again"
        )
    ids = _checkpoint_ids(suite)
    damaged: list[int] = []
    done = load_jsonl(path, damaged) if resume else []
    previous_wall = _previous_wall(out_dir, suite) if resume and done else 0.0
    if done:
        _warn_mixed_rows(out_dir, suite, done, rows)
        expected = {(a.label, c, s) for a, c, s in suite.tasks()}
        foreign = [r for r in done if episode_key(r) not in expected]
        if foreign:
            e = foreign[0]
            print(
                f"resume: {len(foreign)} record(s) in {path} are not episodes of suite {suite.name!r} as it is now "
                f"(e.g. {e['agent']!r} on {e['scenario']!r}, seed {e['seed']}): kept in the file, left off the board",
                file=sys.stderr,
            )

    def is_stale(r):  # an episode of a policy that has changed since
        return r.get("agent") in ids and r.get("checkpoint") != ids[r["agent"]]

    stale = [r for r in done if is_stale(r) and r["agent"] in rows]
    if stale:
        # Episodes of another policy (a checkpoint shipped since) in a row this run runs: re-run
        # them, and keep the JSONL honest by rewriting it without them (atomically).
        labels = sorted({r["agent"] for r in stale})
        print(
            f"resume: {len(stale)} episode(s) of {', '.join(labels)} were run with another checkpoint: removed, and "
            "run again",
            file=sys.stderr,
        )
        done = [r for r in done if not (is_stale(r) and r["agent"] in rows)]
        # previous_wall stays: it over-counts (it includes the discarded episodes), never under-counts
    idle = [r for r in done if is_stale(r)]  # of rows this run does not run: kept in the file, off the board
    if idle:
        labels = sorted({r["agent"] for r in idle})
        print(
            f"resume: {len(idle)} episode(s) of {', '.join(labels)} were run with another checkpoint (or one not found "
            "now): kept in the file, left off the board; run those rows (--agents) to run them again",
            file=sys.stderr,
        )
    if resume:
        if damaged:  # keep the file as it was, damaged lines included, beside the rewritten one
            write_atomic(path + ".damaged", lambda tmp: shutil.copyfile(path, tmp))
            print(f"resume: the file as it was is kept as {path}.damaged", file=sys.stderr)
        # rewrite what was read (without stale episodes, and without a line a kill cut short,
        # which would otherwise hide every record appended after it), atomically
        write_lines_atomic(path, done)
    finished = {(r["agent"], r["scenario"], r["seed"]) for r in done}
    tasks = [
        (a, c, s, ids[a.label]) for a, c, s in suite.tasks() if (a.label, c, s) not in finished and a.label in rows
    ]
    t0 = time.perf_counter()
    kept = len(done)
    with open(path, "a" if resume else "w") as fh:
        if resume and done:
            fh.seek(0, os.SEEK_END)

        def on_record(record):
            done.append(record)
            fh.write(json.dumps(record) + "\n")
            fh.flush()

        interrupted = False
        try:
            execute(tasks, workers, backend, address, on_record, progress, group=len(rows))
        except KeyboardInterrupt:
            interrupted = True
    wall = previous_wall + (time.perf_counter() - t0 if tasks else 0.0)
    _save_wall(out_dir, suite, wall)
    known = previous_row_commits(out_dir, suite) if resume else {}
    board = build(
        suite,
        [r for r in done if not is_stale(r)],
        wall_time=wall,
        workers=workers,
        backend=backend,
        known_commits=known,
    )
    if resume and not tasks:
        # a rebuild (nothing left to run) keeps the provenance of the run that made the episodes
        previous = _previous_board(out_dir, suite)
        board.update({k: previous[k] for k in _RUN_PROVENANCE if k in previous})
    write_board(board, out_dir)  # an interrupted run writes its partial board too ("complete": false)
    if interrupted:
        ran = len(done) - kept
        suite_keys = {(a.label, c, s) for a, c, s in suite.tasks()}  # others (other suites, stale) are off the board
        of_suite = sum(episode_key(r) in suite_keys and not is_stale(r) for r in done)
        raise KeyboardInterrupt(
            f"{ran} of the {len(tasks)} episodes this run had to run finished; {of_suite} of the suite's "
            f"{len(suite.tasks())} are in {path}; rerun with --resume"
        )
    return board


_RUN_PROVENANCE = ("git_commit", "versions", "platform", "run")  #: what a rebuild keeps of the board it rebuilds


def _wall_path(out_dir, suite):
    return os.path.join(out_dir, f".{suite.name}.wall")


def _previous_wall(out_dir, suite) -> float:
    try:
        with open(_wall_path(out_dir, suite)) as fh:
            return float(fh.read().strip())
    except (OSError, ValueError):
        return 0.0


def _save_wall(out_dir, suite, wall) -> None:
    write_text_atomic(_wall_path(out_dir, suite), f"{wall:.3f}\n")


# --- statistics ----------------------------------------------------------------------------------
def control_period(cell: str) -> float:
    """The control period [s] of a cell's scenario (its ``policy_frequency``)."""
    from mabench import registry

    scenario, _, options = parse_cell(cell)
    try:
        return 1.0 / registry.scenario_spec(scenario).config(**options).policy_frequency
    except MabenchError:  # a board of a scenario that is not installed here: mabench's default
        return 0.1


def _cell_stats(records: list[dict], dt: float = 0.1) -> dict[str, Any]:
    n = len(records)
    counts = {o: sum(r["outcome"] == o for r in records) for o in RESULT_OUTCOMES}
    rates = {
        o: {"rate": counts[o] / n if n else None, "ci95": list(stats.wilson(counts[o], n))} for o in RESULT_OUTCOMES
    }
    succ = [r["steps"] for r in records if r["outcome"] == "success"]
    timing = [r["act_ms"] for r in records if r.get("act_ms") and r["act_ms"][0]]
    if timing:
        ns = np.array([t[0] for t in timing], dtype=float)
        means, stds = np.array([t[1] for t in timing]), np.array([t[2] for t in timing])
        mean = float((ns * means).sum() / ns.sum())
        var = float((ns * (stds**2 + (means - mean) ** 2)).sum() / ns.sum())
        # mean and std are pooled over every step; a pooled median or p95 would need every
        # sample, so the board gives the median over episodes of each episode's median / p95
        step_time = {
            "mean": mean,
            "std": var**0.5,
            "episode_median": float(np.median([t[3] for t in timing])),
            "episode_p95": float(np.median([t[4] for t in timing])),
            "n": int(ns.sum()),
        }
    else:
        step_time = {"mean": None, "std": None, "episode_median": None, "episode_p95": None, "n": 0}
    return {
        "episodes": n,
        "counts": counts,
        "rates": rates,
        "mean_return": played_mean_return(records),
        "mean_time_to_success_s": float(np.mean(succ)) * dt if succ else None,
        "step_time_ms": step_time,
        "solver_failures": int(sum(r.get("solver_failures", 0) for r in records)),
        "errors": sorted({r["error"] for r in records if r["outcome"] == "error"})[:5],
        "joint": joint_stats(records, RESULT_OUTCOMES, dt),
        "quality": quality_stats(records),
    }


#: the comfort table's metrics (``quality`` of successful episodes), with their units
COMFORT_METRICS = (
    ("mean_speed", "mean speed [m/s]"),
    ("mean_abs_jerk", "mean abs jerk [m/s^3]"),
    ("max_abs_lat_acc", "max abs lateral acc [m/s^2]"),
    ("min_distance", "min distance [m]"),
    ("time_to_success_s", "time to success [s]"),
)


def quality_stats(records: list[dict]) -> dict[str, Any] | None:
    """Means (Student-t 95% intervals) of each driving-quality metric over the successful
    episodes whose records carry ``quality`` (records of older runs do not), and the mean of
    each reward term over all such episodes; None when no record has them."""
    from mabench.evaluation.episode import QUALITY_METRICS

    with_q = [r for r in records if r.get("quality")]
    if not with_q:
        return None
    arrived = [r["quality"] for r in with_q if r["outcome"] == "success"]
    out = {
        "episodes": len(with_q),
        "successes": len(arrived),
        "metrics": {m: stats.mean_ci([q[m] for q in arrived if q.get(m) is not None]) for m in QUALITY_METRICS},
    }
    terms = [r["reward_terms"] for r in with_q if r.get("reward_terms")]
    out["reward_terms"] = {k: float(np.mean([t[k] for t in terms])) for k in terms[0]} if terms else None
    return out


def comparison_scopes(cells) -> list[tuple[str, list[str]]]:
    """(scope, its cells) of the single-agent comparisons: every single-agent cell, and per family
    ("intersection", "merge") its plain cells pooled."""
    single = [c for c in cells if parse_cell(c)[1] == 1]
    scopes = [(c, [c]) for c in single]
    plain = [c for c in single if is_plain(c)]
    # merge-paper is not one of the merges; multi-agent cells are compared on their own (_comparisons)
    pooled = [c for c in plain if c not in REPRODUCTION_CELLS]
    for family in sorted({c.split("-")[0] for c in pooled}):
        members = [c for c in pooled if c.split("-")[0] == family]
        if len(members) > 1:
            scopes.append((f"{family} (pooled)", members))
    return scopes


def _tested(cell: dict[str, Any] | None, metric: str = "success") -> tuple[int, int]:
    """(count of ``metric``, episodes) of a cell for the tests: its ``error`` episodes (the agent or
    the simulator failed, so no outcome was observed) are left out; (0, 0) for no cell."""
    if not cell:
        return 0, 0
    return cell["counts"][metric], cell["episodes"] - cell["counts"].get("error", 0)


def _comparisons(suite: Suite, by_cell: dict, played_joint: dict | None = None) -> list[dict[str, Any]]:
    """The pairwise tests; ``played_joint[(label, cell)]``: the joint metrics of a multi-agent cell
    without its ``error`` episodes (the episode-level tests leave them out, as the ego's do)."""
    played_joint = played_joint or {}
    labels = [a.label for a in suite.agents]
    scopes = comparison_scopes(suite.cells)
    rows: list[dict[str, Any]] = []
    # A later agent of the suite against an earlier one ("MPC-RL vs Pure MPC"): the paper's
    # framing, the new method against the baseline, so a relative change is A's gain over B.
    # A suite with reference rows (an ablation) tests every other row against its agent's reference only.
    if suite.reference:
        pairs = [(suite.reference_of(a), a) for a in labels if a not in suite.reference]
    else:
        pairs = list(combinations(labels, 2))
    for b, a in pairs:
        for scope, members in scopes:
            # a pooled scope is compared only once both rows have every one of its cells (an
            # incomplete board would otherwise pool different cells for the two rows)
            if len(members) > 1 and not all(_tested(by_cell.get((x, c)))[1] for x in (a, b) for c in members):
                continue
            for metric in ("success", "collision"):
                ka = sum(_tested(by_cell.get((a, c)), metric)[0] for c in members)
                na = sum(_tested(by_cell.get((a, c)))[1] for c in members)
                kb = sum(_tested(by_cell.get((b, c)), metric)[0] for c in members)
                nb = sum(_tested(by_cell.get((b, c)))[1] for c in members)
                if not na or not nb:
                    continue
                rel = stats.relative_change(ka / na, kb / nb)
                rows.append(
                    {
                        "a": a,
                        "b": b,
                        "scope": scope,
                        "metric": metric,
                        "a_rate": ka / na,
                        "b_rate": kb / nb,
                        "relative_change": rel,
                        "p": stats.fisher(ka, na, kb, nb),
                    }
                )
    # Multi-agent cells: the ego's success and collision, and the episode-level joint metrics
    # (every car succeeds, any car collides, deadlock): episodes are independent, cars of one
    # episode are not, so no test is run on the rates pooled over cars.
    for b, a in pairs:
        for cell in (c for c in suite.cells if parse_cell(c)[1] > 1):
            sa, sb = by_cell.get((a, cell)), by_cell.get((b, cell))
            if not sa or not sb or not sa["episodes"] or not sb["episodes"]:
                continue
            for metric in ("success", "collision", *EPISODE_METRICS):
                if metric in EPISODE_METRICS:
                    ja, jb = played_joint.get((a, cell), sa.get("joint")), played_joint.get((b, cell), sb.get("joint"))
                    if not ja or not jb:
                        continue
                    ka, kb = ja[metric]["count"], jb[metric]["count"]
                    na, nb = ja["episodes"], jb["episodes"]
                else:
                    (ka, na), (kb, nb) = _tested(sa, metric), _tested(sb, metric)
                if not na or not nb:
                    continue
                rows.append(
                    {
                        "a": a,
                        "b": b,
                        "scope": cell,
                        "metric": metric,
                        "a_rate": ka / na,
                        "b_rate": kb / nb,
                        "relative_change": stats.relative_change(ka / na, kb / nb),
                        "p": stats.fisher(ka, na, kb, nb),
                    }
                )
    for row, adj in zip(rows, stats.holm([r["p"] for r in rows])):
        row["p_holm"] = adj
    return rows


def build(
    suite: Suite,
    records: list[dict],
    wall_time: float | None = None,
    workers: int = 1,
    backend: str = "local",
    known_commits: dict[str, list[str]] | None = None,
) -> dict[str, Any]:
    """The leaderboard dict from the suite's episode records (order-independent); ``known_commits``:
    the previous board's ``row_commits``, for episodes that do not record their commit."""
    expected = {(a.label, c, s) for a, c, s in suite.tasks()}
    grouped: dict[tuple, list] = defaultdict(list)
    counted: set[tuple] = set()
    for r in records:
        key = episode_key(r)
        if key in expected and key not in counted:  # each expected episode once
            counted.add(key)
            grouped[(r["agent"], r["scenario"])].append(r)
    cells, by_cell = [], {}
    for agent in suite.agents:
        for cell in suite.cells:
            recs = sorted(grouped.get((agent.label, cell), []), key=lambda r: r["seed"])
            s = _cell_stats(recs, control_period(cell))
            by_cell[(agent.label, cell)] = s
            transfer = (
                None
                if agent.trained_on is None
                else ("in-distribution" if same_setting(cell, agent.trained_on) else "zero-shot")
            )
            cells.append(
                {
                    "agent": agent.label,
                    "agent_name": agent.name,
                    "trained_on": agent.trained_on,
                    "scenario": cell,
                    "controlled_vehicles": parse_cell(cell)[1],
                    "transfer": transfer,
                    "seed_range": [recs[0]["seed"], recs[-1]["seed"]] if recs else None,
                    **s,
                }
            )
    matrix = {
        "rows": [{"agent": a.label, "trained_on": a.trained_on} for a in suite.agents],
        "columns": list(suite.cells),
        "success": [[by_cell[(a.label, c)]["rates"]["success"]["rate"] for c in suite.cells] for a in suite.agents],
        "collision": [[by_cell[(a.label, c)]["rates"]["collision"]["rate"] for c in suite.cells] for a in suite.agents],
    }
    n_done = len(counted)
    checkpoints = {a.label: checkpoint_info(a) for a in suite.agents}
    played_joint = {
        key: joint_stats([r for r in grouped.get(key, []) if r["outcome"] != "error"], RESULT_OUTCOMES)
        for key in by_cell
        if by_cell[key]["counts"].get("error") and by_cell[key].get("joint")
    }
    comparisons = _comparisons(suite, by_cell, played_joint)
    return {
        "schema_version": SCHEMA_VERSION,
        "suite": suite.to_json(),
        "complete": n_done == len(expected),
        "episodes_run": n_done,
        "versions": versions(),
        "git_commit": git_commit(),
        "row_commits": row_commits(
            [r for v in grouped.values() for r in v], [a.label for a in suite.agents], known_commits
        ),
        "platform": platform_info(),
        "run": {
            "wall_time_s": wall_time,
            "workers": workers,
            "backend": backend,
            "episodes_per_s": (n_done / wall_time) if wall_time else None,
        },
        "checkpoints": checkpoints,
        "cells": cells,
        "comparisons": comparisons,
        "claims": claims(comparisons),
        "transfer_matrix": matrix,
        "reproduction": reproduction(suite, by_cell, checkpoints),
        "paper_reference": {
            k: {a: {"success": v[0], "collision": v[1]} for a, v in d.items()} for k, d in PAPER_RESULTS.items()
        },
    }


# --- the reproduction table (the paper's results tables) -------------------------------------------------------------
def paper_scored(counts: dict[str, int], episodes: int) -> dict[str, dict[str, Any]]:
    """Success and collision under the paper's scoring (success = any exit), each with its count,
    rate and Wilson 95% interval (rate None when ``episodes`` is 0)."""
    out = {}
    for metric, outcomes in (("success", PAPER_SUCCESS_OUTCOMES), ("collision", ("collision",))):
        k = int(sum(counts.get(o, 0) for o in outcomes))
        out[metric] = {"count": k, "rate": k / episodes if episodes else None, "ci95": list(stats.wilson(k, episodes))}
    return out


def protocol_differences(suite: Suite, checkpoints: dict[str, Any] | None = None) -> list[str]:
    """Every known difference between the paper's protocol and this table's, one line each."""
    from mabench.scenarios.intersection import IntersectionScenario
    from mabench.scenarios.merge import MergeScenario

    published = {"easy": (5, 0.3), "moderate": (10, 0.6), "hard": (15, 0.9)}  # the published code's levels
    ours = {d: (o["initial_vehicle_count"], o["spawn_probability"]) for d, o in IntersectionScenario.densities.items()}
    paper_merge = MergeScenario.densities["paper"]
    limit = paper_merge["episode_steps"]
    lines = [
        "Pure PPO's car and inputs: the published PPO drove highway-env's dynamic `BicycleVehicle` and read 80 "
        "kinematic values; ours drives the kinematic `Vehicle` that every agent drives and reads what its "
        "checkpoint records (the 86 `features` plus `navigation`, which holds its own speed from observation "
        "contract v3 on; the v1 checkpoint: `features`).",
        f"Merge time limit: the published merge had none; `merge-paper` stops at {limit} steps ({limit * control_period('merge-paper'):.0f} s), "
        "which never binds.",
        "Merge density: the published merge reads no density, so the paper's three merge rows are one scenario, "
        "all compared here with the one `merge-paper` cell.",
        "Intersection densities (initial vehicles / spawn probability): ours are the paper text's ("
        + ", ".join(f"{d} {ours[d][0]}/{ours[d][1]}" for d in published if d in ours)
        + "); the published code used "
        + ", ".join(f"{'medium' if d == 'moderate' else d} {v[0]}/{v[1]}" for d, v in published.items())
        + ".",
        "Success: the paper counts arrival at any exit (highway-env's `has_arrived`); this table does the same "
        "(success + wrong_exit); the benchmark's own tables count only the agent's own exit.",
        *(
            f"Pure MPC on the merge: the published code's merge MPC checked no collisions, so the paper's "
            f'Pure MPC merge rows are compared with our row "{a.label}" (`avoidance=none`); the `mpc` '
            "agent itself keeps the published intersection rule everywhere."
            for a in suite.agents
            if a.reproduces and a.reproduces[0] == "Pure MPC"
        ),
        "Merge traffic: `merge-paper` has the published code's six fast cars, which mostly pass or lead the ego; "
        "mabench's own `merge-{easy,moderate,hard}` place slower traffic that meets the ego and stay the benchmark's "
        "merge (not compared here).",
    ]
    budgets = [
        (label, info["steps"])
        for label, info in (checkpoints or {}).items()
        if label in PAPER_METHODS and info and info.get("steps")
    ]
    if budgets:
        lines.append(
            f"Training budget: the paper's {PAPER_TRAINING_STEPS:,} PPO steps; ours "
            + ", ".join(f"{label} {steps:,}" for label, steps in budgets)
            + " (the checkpoints evaluated)."
        )
    return lines


def claims(comparisons: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's comparative claims (:data:`PAPER_CLAIMS`) tested on this board's pairwise
    comparisons (of either order). A claim of a difference is ``supported`` (the paper's direction,
    Holm-corrected p < :data:`CLAIM_ALPHA`), ``contradicted`` (the opposite direction, significant)
    or ``not significant``; a claim of no significant difference is ``supported`` when ours is not
    significant either and ``contradicted`` when it is. Claims whose rows or cell the suite lacks
    are left out."""
    index = {(r["a"], r["b"], r["scope"], r["metric"]): r for r in comparisons}
    out = []
    for a, b, paper_cell, scope, metric, direction, paper_sig in PAPER_CLAIMS:
        row = index.get((a, b, scope, metric))
        a_rate = b_rate = None
        if row is not None:
            a_rate, b_rate = row["a_rate"], row["b_rate"]
        elif (b, a, scope, metric) in index:
            row = index[(b, a, scope, metric)]
            a_rate, b_rate = row["b_rate"], row["a_rate"]
        else:
            continue
        sign = np.sign(a_rate - b_rate)
        significant = row["p_holm"] < CLAIM_ALPHA and sign != 0
        if direction == 0:
            verdict = "contradicted" if significant else "supported"
        else:
            verdict = ("supported" if sign == direction else "contradicted") if significant else "not significant"
        short_a, short_b = (_claim_name(x) for x in (a, b))
        text = (
            f"no significant {metric} difference between {short_a} and {short_b}"
            if direction == 0
            else f"{short_a} {'higher' if direction > 0 else 'lower'} {metric} than {short_b}"
        )
        paper = PAPER_RESULTS[paper_cell]
        paper_rates = [paper["Pure MPC" if x == MERGE_MPC else x][0 if metric == "success" else 1] for x in (a, b)]
        paper_change = stats.relative_change(*paper_rates)
        out.append(
            {
                "a": a,
                "b": b,
                "scope": scope,
                "paper_scope": paper_cell,
                "metric": metric,
                "claim": text,
                "paper_change": ("n/a" if paper_change is None else f"{100 * paper_change:+.1f}%") + f" ({paper_sig})",
                "a_rate": a_rate,
                "b_rate": b_rate,
                "relative_change": stats.relative_change(a_rate, b_rate),
                "p": row["p"],
                "p_holm": row["p_holm"],
                "verdict": verdict,
            }
        )
    return out


def _claim_name(label: str) -> str:
    return "Pure MPC*" if label == MERGE_MPC else label


def claims_markdown(board: dict[str, Any]) -> str:
    rows = board.get("claims") or []
    out = [
        "## The paper's claims, tested",
        "",
        "Every comparative claim of the paper's results section, on the paper's cell and ours (own-exit success; the "
        "paper's merge rows all come from merge-paper, where * is the published merge MPC), Fisher's exact test, "
        "Holm-corrected over every comparison of the board. A claimed difference is supported when ours has the "
        f"paper's direction with p (Holm) < {CLAIM_ALPHA}, contradicted when the opposite one is significant; a claim of "
        "no significant difference is supported when ours is not significant either. The paper's change is A vs B "
        "from its tables, with its own (uncorrected) significance.",
        "",
        "| claim | paper's cell | ours | paper | ours: A / B [%] | ours: change | p | p (Holm) | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rel = "n/a" if r["relative_change"] is None else f"{100 * r['relative_change']:+.1f}%"
        out.append(
            f"| {r['claim']} | {r.get('paper_scope', r['scope'])} | {r['scope']} | {r['paper_change']} "
            f"| {_pct(r['a_rate'])} / {_pct(r['b_rate'])} | {rel} | {r['p']:.3g} | {r['p_holm']:.3g} "
            f"| **{r['verdict']}** |"
        )
    out.append("")
    return "\n".join(out)


def reproduction(
    suite: Suite, by_cell: dict[tuple[str, str], dict[str, Any]], checkpoints: dict[str, Any] | None = None
) -> dict[str, Any] | None:
    """The reproduction table: the paper's 18 cells beside ours under the paper's scoring.

    ``by_cell[(agent label, cell)]`` holds ``episodes`` and ``counts`` (as :func:`build` makes
    them). One row per (paper cell, paper method), in the paper's order; ``outside`` says
    whether the paper's value lies outside our Wilson 95% interval (never when we have no
    episodes). None when the suite has none of the paper's methods or none of the cells, or
    when it tests its rows against a reference row of its own (an ablation: its full method
    on other seeds is not a reproduction).
    """
    if suite.reference:
        return None
    labels = {a.label for a in suite.agents}
    methods = [m for m in PAPER_METHODS if m in labels]
    if not methods or not any(ours in suite.cells for _, ours in REPRODUCTION_CELL_MAP):
        return None
    # a row that stands for a paper method on some cells (the published code's merge MPC)
    stand_in = {(a.reproduces[0], c): a.label for a in suite.agents if a.reproduces for c in a.reproduces[1]}
    rows = []
    for paper_cell, ours in REPRODUCTION_CELL_MAP:
        for method in methods:
            row_label = stand_in.get((method, ours), method)
            cell = by_cell.get((row_label, ours)) if ours in suite.cells else None
            n = _tested(cell)[1]  # error episodes are left out, as in the tests
            measured = paper_scored(cell["counts"] if cell else {}, n)
            paper = dict(
                zip(("success", "collision"), (round(v / 100.0, 6) for v in PAPER_RESULTS[paper_cell][method]))
            )
            outside = {m: bool(n) and not (measured[m]["ci95"][0] <= paper[m] <= measured[m]["ci95"][1]) for m in paper}
            # the paper's value is itself a sample of PAPER_EPISODES: a two-sample test of it against ours
            two_sample = {
                m: stats.fisher(round(paper[m] * PAPER_EPISODES), PAPER_EPISODES, measured[m]["count"], n)
                if n
                else None
                for m in paper
            }
            rows.append(
                {
                    "paper_cell": paper_cell,
                    "cell": ours,
                    "agent": method,
                    **({"row": row_label} if row_label != method else {}),
                    "episodes": n,
                    "paper": paper,
                    "ours": measured,
                    "outside": outside,
                    "two_sample_p": two_sample,
                }
            )
    return {
        "scoring": "success = success + wrong_exit (any exit, the paper's and highway-env's has_arrived); "
        "collision as in the benchmark",
        "rows": rows,
        "differences": protocol_differences(suite, checkpoints),
    }


def _reproduction_of(board: dict[str, Any]) -> dict[str, Any]:
    """``board["reproduction"]``, or a clear error for a board without one."""
    rep = board.get("reproduction")
    if not rep:
        raise MabenchError(
            f"leaderboard {board.get('suite', {}).get('name')!r} has no reproduction table "
            "(it needs the paper's methods and cells)"
        )
    return rep


def reproduction_summary_markdown(board: dict[str, Any]) -> str:
    """The reproduction table of a board in brief: one row per cell of ours (the paper's three
    merge rows share ``merge-paper``), one column per paper method, ``paper -> ours`` success /
    collision [%] under the paper's scoring, with ``OUTSIDE_MARK`` on a paper value outside our
    Wilson interval and ``*`` on ours when a stand-in row was measured. The README's
    reproduction table is this text (``tests/test_readme.py`` checks it against
    ``leaderboards/paper.json``); :func:`reproduction_markdown` has the intervals."""
    rep = _reproduction_of(board)
    metrics = ("success", "collision")
    methods = list(dict.fromkeys(r["agent"] for r in rep["rows"]))
    groups: dict[str, dict[str, list]] = {}  # our cell -> method -> its rows (one per paper cell)
    for r in rep["rows"]:
        groups.setdefault(r["cell"], {}).setdefault(r["agent"], []).append(r)

    def entry(rows):
        paper = ", ".join(
            "/".join(f"{100 * r['paper'][m]:.1f}{OUTSIDE_MARK if r['outside'][m] else ''}" for m in metrics)
            for r in rows
        )
        if not rows[0]["episodes"]:
            return f"{paper} \u2192 n/a"
        ours = "/".join(_pct(rows[0]["ours"][m]["rate"]) for m in metrics)
        return f"{paper} \u2192 {ours}{'*' if rows[0].get('row') else ''}"

    out = ["| paper cell (ours) | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    for cell, by_method in groups.items():
        paper_cells = [r["paper_cell"] for r in next(iter(by_method.values()))]
        label = cell if paper_cells == [cell] else f"{' / '.join(paper_cells)} (`{cell}`)"
        out.append(f"| {label} | " + " | ".join(entry(by_method[m]) for m in methods) + " |")
    return "\n".join(out) + "\n"


def reproduction_markdown(
    board: dict[str, Any], heading: str | None = "## Reproduction of the paper's intersection and merge results tables"
) -> str:
    """The reproduction table of a board (``board["reproduction"]``) as Markdown, with the list of
    protocol differences below it; ``heading`` (a Markdown heading line, or None for none) first.
    The board's page carries it; the README has :func:`reproduction_summary_markdown`."""
    rep = _reproduction_of(board)
    n = sorted({r["episodes"] for r in rep["rows"] if r["episodes"]})
    out = [heading, ""] if heading else []
    out += [
        "The paper's reported success / collision [%] beside ours under the paper's scoring (success = own exit "
        "+ wrong exit, as the paper's any-exit success; the benchmark's tables above count only the own exit). "
        "Ours with Wilson 95% intervals"
        + (f", {'/'.join(str(x) for x in n)} episodes per cell" if n else "")
        + f"; {OUTSIDE_MARK} where the paper's value lies outside our interval. That interval ignores the paper's own "
        f"sampling error ({PAPER_EPISODES:,} episodes per cell): p is Fisher's exact two-sample test of the paper's count "
        "against ours (two-sided, uncorrected), which can find a marked gap not significant. The paper's three merge "
        "rows are all compared with our one `merge-paper` cell.",
        "",
        "| paper cell | method | our cell | paper success | our success [95% CI] | p | paper collision "
        "| our collision [95% CI] | p |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def ours(row, metric):
        m = row["ours"][metric]
        if m["rate"] is None:
            return "n/a | n/a"  # the interval's column and the p column
        mark = f" {OUTSIDE_MARK}" if row["outside"][metric] else ""
        p = (row.get("two_sample_p") or {}).get(metric)
        return f"{_pct(m['rate'])} [{_pct(m['ci95'][0])}, {_pct(m['ci95'][1])}]{mark} | " + (
            "n/a" if p is None else f"{p:.3g}"
        )

    stand_ins: dict[str, str] = {}  # row label -> the paper method it stands for, in order of appearance
    for row in rep["rows"]:
        if row.get("row"):
            stand_ins.setdefault(row["row"], row["agent"])
        method = row["agent"] + ("*" * (list(stand_ins).index(row["row"]) + 1) if row.get("row") else "")
        out.append(
            f"| {row['paper_cell']} | {method} | {row['cell']} | {100 * row['paper']['success']:.1f} | {ours(row, 'success')} "
            f"| {100 * row['paper']['collision']:.1f} | {ours(row, 'collision')} |"
        )
    for i, (label, method) in enumerate(stand_ins.items()):
        stars = "\\*" * (i + 1)  # escaped: a line that starts with "*" is a Markdown list item
        out += ["", f'{stars} {method} measured on the row "{label}" (see the protocol differences).']
    out += ["", "Known protocol differences:", ""]
    out += [f"- {line}" for line in rep["differences"]]
    out.append("")
    return "\n".join(out)


# --- schema ----------------------------------------------------------------------------------------
def validate(board: dict[str, Any], where: str = "leaderboard") -> None:
    """Validate against the JSON Schema; the error names the offending field's path."""
    import jsonschema

    with open(SCHEMA_PATH) as fh:
        schema = json.load(fh)
    errors = sorted(jsonschema.Draft202012Validator(schema).iter_errors(board), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        path = "/".join(str(p) for p in e.absolute_path) or "(top level)"
        raise MabenchError(f"{where} does not match the leaderboard schema {SCHEMA_VERSION} at {path}: {e.message}")


def read_board(path: str) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as fh:
            board = json.load(fh)
    except FileNotFoundError:
        raise MabenchError(f"leaderboard {path!r} does not exist") from None
    except IsADirectoryError:
        raise MabenchError(f"leaderboard {path!r} is a directory; expected the board's JSON file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MabenchError(f"leaderboard {path!r} is not valid JSON: {exc}") from None
    except OSError as exc:
        raise MabenchError(f"leaderboard {path!r} cannot be read: {exc.strerror}") from None
    validate(board, path)
    return board


def write_board(board: dict[str, Any], out_dir: str) -> None:
    validate(board)
    name = board["suite"]["name"]
    write_json_atomic(os.path.join(out_dir, f"{name}.json"), board)
    write_text_atomic(os.path.join(out_dir, f"{name}.md"), markdown(board))
    plots(board, out_dir)


# --- check -------------------------------------------------------------------------------------------
def outcome_table(board: dict[str, Any]) -> dict[tuple[str, str], dict[str, int]]:
    return {(c["agent"], c["scenario"]): c["counts"] for c in board["cells"]}


def joint_table(board: dict[str, Any]) -> dict[tuple[str, str], Any]:
    """Per multi-agent cell, the outcome counts over every car and what the collisions hit."""
    return {
        (c["agent"], c["scenario"]): (
            c["joint"]["pooled"]["counts"],
            {k: v["count"] for k, v in c["joint"]["collisions"]["by_partner"].items()},
        )
        for c in board["cells"]
        if c.get("joint")
    }


def diff_boards(committed: dict[str, Any], fresh: dict[str, Any]) -> list[str]:
    """Cells whose outcome counts differ (timing fields are not compared)."""
    a, b = outcome_table(committed), outcome_table(fresh)
    lines = []
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            lines.append(f"{key[0]} on {key[1]}: committed {a.get(key)}, regenerated {b.get(key)}")
    ja, jb = joint_table(committed), joint_table(fresh)
    for key in sorted(set(ja) | set(jb)):
        if ja.get(key) != jb.get(key):
            lines.append(
                f"{key[0]} on {key[1]} (every controlled car): committed {ja.get(key)}, regenerated {jb.get(key)}"
            )
    if committed["suite"] != fresh["suite"]:
        lines.append("the suite definition differs")
    for label, info in (fresh.get("checkpoints") or {}).items():
        old = (committed.get("checkpoints") or {}).get(label)
        if (old or {}).get("sha256") != (info or {}).get("sha256"):
            was = ((old or {}).get("sha256") or "none")[:16]
            now = ((info or {}).get("sha256") or "none")[:16]
            lines.append(f"{label}: committed with checkpoint {was}, now {now} (regenerate the committed file)")
    return lines


# --- presentation ---------------------------------------------------------------------------------
def _pct(x):
    return "n/a" if x is None else f"{100 * x:.1f}"


def _rows_ran_at(board: dict[str, Any]) -> str:
    """Which commit ran each row, when that is not simply the board's commit (rows added with ``--resume``)."""
    rows = board.get("row_commits")
    here = str(short_commit(board.get("git_commit")))
    if not rows or all(c == [here] for c in rows.values() if c):
        return ""
    if all(c in ([], ["unrecorded"]) for c in rows.values()):
        return f" (the last run's; rows kept with `--resume` ran earlier: `git log` of `{board['suite']['name']}.episodes.jsonl`)"
    parts = [f"{label} {', '.join(c)}" for label, c in rows.items() if c]
    return " (the last run's); rows ran at: " + "; ".join(parts)


def markdown(board: dict[str, Any]) -> str:
    s = board["suite"]
    run = board["run"]
    out = [f"# mabench leaderboard: `{s['name']}`", "", s.get("description", ""), ""]
    wall = run.get("wall_time_s")
    out.append(
        (
            f"{board['episodes_run']} episodes"
            if board["complete"]
            else f"{board['episodes_run']} of the suite's {len(s['agents']) * len(s['cells']) * s['episodes']} episodes"
        )  # fmt: skip
        + f" ({s['episodes']} per agent per cell, seeds {s['base_seed']}..{s['base_seed'] + s['episodes'] - 1}, "
        f"paired across agents){'' if board['complete'] else ' -- INCOMPLETE'}. "
        f"Wall time {wall / 60:.1f} min with {run['workers']} {run['backend']} worker(s) on {board['platform']['cpus']} CPUs "
        f"({board['platform']['machine']}, Python {board['platform']['python']}); mabench {board['versions'].get('mabench')}, "
        f"commit {short_commit(board.get('git_commit'))}{_rows_ran_at(board)}."
        if wall
        else ""
    )
    ckpts = [(label, info) for label, info in (board.get("checkpoints") or {}).items() if info]
    if ckpts:
        out += [
            "",
            "Policies evaluated: "
            + "; ".join(
                f"{label} `{info['file']}` ({info['steps']:,} training steps on {info.get('scenario')}, sha256 {str(info['sha256'])[:12]})"
                for label, info in ckpts
            )
            + ".",
        ]
    out += [
        "",
        "Rates in %, with Wilson 95% intervals; success is the agent's own exit (a wrong exit is counted apart). "
        + (
            "The paper's numbers are in the reproduction table below, under its own scoring."
            if board.get("reproduction")
            else ""
        )
        + (
            (" " if board.get("reproduction") else "")
            + "In a multi-agent cell (`<scenario>@<k>`) the rates of this table and of the transfer matrix are the "
            "ego's; the multi-agent table below has every car's."
            if any(c.get("joint") for c in board["cells"])
            else ""
        ),
        "",
        "act [ms]: the ego's `act` time, the mean over every step and the median over the episodes of each "
        "episode's 95th percentile (which a few slow episodes can put below the mean).",
        "",
    ]
    out.append(
        "| cell | agent | trained on | success | collision | wrong exit | off-road | timeout | error episodes | act [ms]: mean / median episode p95 |"
    )
    out.append("|---|---|---|---|---|---|---|---|---|---|")
    for c in board["cells"]:
        r = c["rates"]
        st = c["step_time_ms"]
        t = f"{st['mean']:.2f} / {st['episode_p95']:.2f}" if st["mean"] is not None else ""
        trained = f"{c['trained_on']} ({c['transfer']})" if c["trained_on"] else "-"
        out.append(
            f"| {c['scenario']} | {c['agent']} | {trained} | {_pct(r['success']['rate'])} [{_pct(r['success']['ci95'][0])}, {_pct(r['success']['ci95'][1])}] "
            f"| {_pct(r['collision']['rate'])} [{_pct(r['collision']['ci95'][0])}, {_pct(r['collision']['ci95'][1])}] "
            f"| {_pct(r['wrong_exit']['rate'])} | {_pct(r['offroad']['rate'])} | {_pct(r['timeout']['rate'])} | {c['counts']['error']} | {t} |"
        )
    if any(c.get("joint") for c in board["cells"]):
        out += ["", marl_markdown(board).rstrip("\n")]
    if any((c.get("quality") or {}).get("successes") for c in board["cells"]):
        out += ["", comfort_markdown(board).rstrip("\n")]
    if board.get("reproduction"):
        out += ["", reproduction_markdown(board).rstrip("\n")]
    if board.get("claims"):
        out += ["", claims_markdown(board).rstrip("\n")]
    out += [
        "",
        "## Pairwise comparisons",
        "",
        "Fisher's exact test (two-sided), Holm-corrected over all comparisons listed; relative change of A vs B as the paper reports it. "
        "The test treats the two rows' episodes as independent samples; they are paired by seed, so the p-values are "
        "conservative (`python benchmarks/paired_tests.py --suite <name>` gives exact McNemar tests of the same pairs).",
        "",
        "| scope | A vs B | metric | A | B | relative change | p | p (Holm) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in board["comparisons"]:
        rel = "n/a" if row["relative_change"] is None else f"{100 * row['relative_change']:+.1f}%"
        out.append(
            f"| {row['scope']} | {row['a']} vs {row['b']} | {row['metric']} | {_pct(row['a_rate'])} | {_pct(row['b_rate'])} | {rel} | {row['p']:.3g} | {row['p_holm']:.3g} |"
        )
    m = board["transfer_matrix"]
    out += [
        "",
        "## Transfer matrix (success %)",
        "",
        *(
            ["In a multi-agent cell: the ego's success (every car's is in the multi-agent table above).", ""]
            if any(c.get("joint") for c in board["cells"])
            else []
        ),
        "| agent (trained on) | " + " | ".join(m["columns"]) + " |",
        "|---|" + "---|" * len(m["columns"]),
    ]
    for row, vals in zip(m["rows"], m["success"]):
        out.append(
            f"| {row['agent']} ({row['trained_on'] or 'not learned'}) | " + " | ".join(_pct(v) for v in vals) + " |"
        )
    joint_plot = f", `{s['name']}_joint.png` (multi-agent cells)" if any(c.get("joint") for c in board["cells"]) else ""
    out += [
        "",
        f"Plots: `{s['name']}_outcomes.png` (success and collision with 95% intervals, and every outcome per cell), "
        f"`{s['name']}_transfer.png`{joint_plot}.",
        "",
    ]
    return "\n".join(out)


def summary_markdown(board: dict[str, Any], outcomes: tuple[str, ...] = ("success", "collision", "timeout")) -> str:
    """A compact table: one row per cell, one column per agent, ``outcomes`` rates in % (the
    README's results tables are this function's output)."""
    agents = [a["label"] for a in board["suite"]["agents"]]
    by = {(c["agent"], c["scenario"]): c for c in board["cells"]}
    out = [
        f"| {' / '.join(o.replace('_', ' ') for o in outcomes)} [%] | " + " | ".join(agents) + " |",
        "|---|" + "---|" * len(agents),
    ]
    for cell in board["suite"]["cells"]:
        row = []
        for agent in agents:
            c = by.get((agent, cell))
            row.append(
                "n/a" if not c or not c["episodes"] else " / ".join(_pct(c["rates"][o]["rate"]) for o in outcomes)
            )
        out.append(f"| {cell} | " + " | ".join(row) + " |")
    return "\n".join(out) + "\n"


def comfort_markdown(board: dict[str, Any]) -> str:
    """The comfort table: driving-quality means of the successful episodes, per cell."""
    out = [
        "## Driving quality (successful episodes)",
        "",
        "Means with Student-t 95% intervals over the successful episodes (n) of records that carry the metrics; "
        "jerk is the second difference of the speed, lateral acceleration speed x yaw rate, at the control rate; "
        "min distance is centre to centre.",
        "",
        "| cell | agent | n | " + " | ".join(label for _, label in COMFORT_METRICS) + " |",
        "|---|---|---|" + "---|" * len(COMFORT_METRICS),
    ]
    for c in board["cells"]:
        q = c.get("quality")
        if not q or not q["successes"]:
            continue
        vals = []
        for m, _ in COMFORT_METRICS:
            s = q["metrics"][m]
            vals.append(
                "n/a"
                if s["mean"] is None
                else f"{s['mean']:.2f}" + (f" [{s['ci95'][0]:.2f}, {s['ci95'][1]:.2f}]" if s["ci95"] else "")
            )
        out.append(f"| {c['scenario']} | {c['agent']} | {q['successes']} | " + " | ".join(vals) + " |")
    out += _without_metrics(board, [c for c in board["cells"] if (c.get("quality") or {}).get("successes")], True)
    terms = [c for c in board["cells"] if (c.get("quality") or {}).get("reward_terms")]
    if terms:
        names = list(terms[0]["quality"]["reward_terms"])
        out += [
            "",
            "Reward decomposition: each term's mean sum per episode (all episodes of records that carry it).",
            "",
            "| cell | agent | n | " + " | ".join(names) + " |",
            "|---|---|---|" + "---|" * len(names),
        ]
        for c in terms:
            q = c["quality"]
            out.append(
                f"| {c['scenario']} | {c['agent']} | {q['episodes']} | "
                + " | ".join(f"{q['reward_terms'][k]:.1f}" for k in names)
                + " |"
            )
        out += _without_metrics(board, terms)
    out.append("")
    return "\n".join(out)


def _without_metrics(board: dict[str, Any], shown: list[dict[str, Any]], of_successes: bool = False) -> list[str]:
    """Lines naming the rows a table above leaves out, and why: their records carry no such metrics
    (run before mabench recorded them), or (``of_successes``: the table of successful episodes) they
    carry them but none of their episodes succeeded."""
    rows = {c["agent"] for c in shown}
    missing = [a for a in dict.fromkeys(c["agent"] for c in board["cells"] if c.get("episodes")) if a not in rows]
    carries = (
        {c["agent"] for c in board["cells"] if (c.get("quality") or {}).get("episodes")} if of_successes else set()
    )
    old = [a for a in missing if a not in carries]
    failed = [a for a in missing if a in carries]
    lines = ["Not in the table (no record of theirs carries these metrics): " + ", ".join(old) + "."] if old else []
    if failed:
        lines.append("Not in the table (no successful episode): " + ", ".join(failed) + ".")
    return ["", *lines] if lines else []


def marl_markdown(board: dict[str, Any]) -> str:
    """The multi-agent cells' table: per-car and joint metrics (``mabench.evaluation.marl``)."""

    def ci(r):
        return "n/a" if r["rate"] is None else f"{_pct(r['rate'])} [{_pct(r['ci95'][0])}, {_pct(r['ci95'][1])}]"

    out = [
        "## Multi-agent cells: every controlled car runs the agent",
        "",
        "Per cell (`<scenario>@<k>`: k controlled cars), over every controlled car of every episode: success, "
        "collision and timeout (Wilson intervals that count cars as independent, which cars of one episode are "
        "not: read them as too narrow); then per episode: every car succeeds, any car collides, deadlock (two or "
        "more cars time out standing, below 1 m/s), with honest Wilson intervals (the Fisher tests below use "
        "these and the ego's own rates); colliding cars by what they hit (another controlled car or its wreck / "
        "traffic / obstacle); mean time to success of the successful cars [s]. In the JSON, the Wilson intervals "
        "of the colliding cars by what they hit and the Student-t interval of the time to success count cars as "
        "independent too.",
        "",
        "| cell | agent | cars: success | cars: collision | cars: timeout | ego success | every car succeeds "
        "| any collision | deadlock | hit controlled / traffic / obstacle | time to success [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in board["cells"]:
        j = c.get("joint")
        if not j:
            continue
        p = j["pooled"]["rates"]
        by = j["collisions"]["by_partner"]
        t = j["time_to_success_s"]
        tt = "n/a" if t["mean"] is None else f"{t['mean']:.2f}"
        out.append(
            f"| {c['scenario']} | {c['agent']} | {ci(p['success'])} | {ci(p['collision'])} | {_pct(p['timeout']['rate'])} "
            f"| {_pct(c['rates']['success']['rate'])} | {ci(j['all_success'])} | {ci(j['any_collision'])} | {ci(j['deadlock'])} "
            f"| {by['controlled']['count']} / {by['traffic']['count']} / {by['obstacle']['count']} | {tt} |"
        )
    out.append("")
    return "\n".join(out)


def _joint_plot(board: dict[str, Any], out_dir: str) -> None:
    import matplotlib.pyplot as plt

    s = board["suite"]
    agents = [a["label"] for a in s["agents"]]
    by = {(c["agent"], c["scenario"]): c["joint"] for c in board["cells"] if c.get("joint")}
    cells = [c for c in s["cells"] if any((a, c) in by for a in agents)]
    panels = (
        ("cars: success*", lambda j: j["pooled"]["rates"]["success"]),
        ("every car succeeds", lambda j: j["all_success"]),
        ("any car collides", lambda j: j["any_collision"]),
        ("cars hitting a controlled car*", lambda j: j["collisions"]["by_partner"]["controlled"]),
        ("deadlock (>= 2 cars stopped at timeout)", lambda j: j["deadlock"]),
    )
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.4), constrained_layout=True)
    width = 0.8 / max(len(agents), 1)
    colors = _row_colors(len(agents))
    for ax, (title, get) in zip(axes, panels):
        for i, agent in enumerate(agents):
            rates = [get(by[(agent, c)]) if (agent, c) in by else {"rate": None, "ci95": [0, 0]} for c in cells]
            _rate_bars(ax, rates, i, len(agents), width, agent, colors[i])
        ax.set_xticks(np.arange(len(cells)), cells, rotation=25, ha="right")
        ax.set_title(title, fontsize=10)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("rate [%] (Wilson 95%)")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"mabench `{s['name']}`: multi-agent cells, {s['episodes']} episodes per cell "
        "(* over cars: the intervals count the cars of one episode as independent, too narrow)"
    )
    save_figure_atomic(fig, os.path.join(out_dir, f"{s['name']}_joint.png"))


def sweep_axis(cells: list[str]) -> tuple[str, list[float]] | None:
    """(option, values) when the cells are one scenario whose first option varies (a sweep:
    the ``robustness`` and ``sweep`` suites); None otherwise."""
    parsed = [parse_cell(c) for c in cells]
    if len(parsed) < 2 or len({(s, k) for s, k, _ in parsed}) != 1 or not all(o for _, _, o in parsed):
        return None
    key = next(iter(parsed[0][2]))
    values: list[Any] = [o.get(key) for _, _, o in parsed]  # any option values: checked next
    if not all(isinstance(v, (int, float)) for v in values) or len(set(values)) != len(values):
        return None
    return key, [float(v) for v in values]


def _tick_labels(cells: list[str]) -> list[str]:
    """Axis labels for cells: a sweep's cells by the swept option's value (their full ids, one
    scenario with a long option list each, would crowd the axis); other cells as they are."""
    axis = sweep_axis(list(cells))
    if axis is None:
        return list(cells)
    key, values = axis
    return [f"{key}={v:g}" for v in values]


def _sweep_plot(board: dict[str, Any], out_dir: str, key: str, values: list[float]) -> None:
    import matplotlib.pyplot as plt

    s = board["suite"]
    by = {(c["agent"], c["scenario"]): c for c in board["cells"]}
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
    for ax, metric in zip(axes, ("success", "collision", "timeout")):
        for agent in [a["label"] for a in s["agents"]]:
            rates = [by[(agent, c)]["rates"][metric] for c in s["cells"]]
            y = np.array([np.nan if r["rate"] is None else 100 * r["rate"] for r in rates])
            lo, hi = np.array([100 * r["ci95"][0] for r in rates]), np.array([100 * r["ci95"][1] for r in rates])
            ax.plot(values, y, marker="o", label=agent)
            ax.fill_between(values, lo, hi, alpha=0.15)
        ax.set_xlabel(key)
        ax.set_ylabel(f"{metric} [%]")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"mabench `{s['name']}`: outcomes against {key}, {s['episodes']} paired episodes per point, Wilson 95% bands"
    )
    save_figure_atomic(fig, os.path.join(out_dir, f"{s['name']}_sweep.png"))


def _rate_bars(ax, rates: list[dict[str, Any]], i: int, n: int, width: float, label: str, color) -> None:
    """Row ``i`` of ``n`` as grouped bars, one per cell: the rate [%] with its Wilson 95 % interval
    as error bars (a missing rate, ``None``, draws no bar)."""
    y = np.array([np.nan if r["rate"] is None else 100 * r["rate"] for r in rates])
    lo = np.array([100 * r["ci95"][0] for r in rates])
    hi = np.array([100 * r["ci95"][1] for r in rates])
    x = np.arange(len(rates)) + (i - (n - 1) / 2) * width
    ax.bar(x, y, width, label=label, color=color, yerr=[np.nan_to_num(y - lo), np.nan_to_num(hi - y)], capsize=2)


def _row_colors(n: int) -> list:
    """One colour per row: matplotlib's default cycle (tab10) up to 10 rows, tab20 beyond, so
    that no two rows of a large suite (the ablation's 14) share a colour."""
    import matplotlib

    return [matplotlib.colormaps["tab10" if n <= 10 else "tab20"](i % 20) for i in range(n)]


def plots(board: dict[str, Any], out_dir: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = board["suite"]
    agents = [a["label"] for a in s["agents"]]
    cells = s["cells"]
    by = {(c["agent"], c["scenario"]): c for c in board["cells"]}
    fig = plt.figure(figsize=(13, 8.4), constrained_layout=True)
    grid = fig.add_gridspec(2, 2)
    axes = [fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])]
    width = 0.8 / max(len(agents), 1)
    colors = _row_colors(len(agents))
    for ax, metric in zip(axes, ("success", "collision")):
        for i, agent in enumerate(agents):
            rates = [by[(agent, c)]["rates"][metric] for c in cells]
            _rate_bars(ax, rates, i, len(agents), width, agent, colors[i])
        ax.set_xticks(np.arange(len(cells)), _tick_labels(cells), rotation=25, ha="right")
        ax.set_ylabel(f"{metric} rate [%]")
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    # beside the collision panel, where it covers no bar however many rows the suite has
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    # every outcome (wrong exit, off-road, timeout, error too), stacked per agent and cell
    ax = fig.add_subplot(grid[1, :])
    outcome_colors = {
        "success": "tab:green",
        "collision": "tab:red",
        "wrong_exit": "tab:purple",
        "offroad": "tab:brown",
        "timeout": "tab:gray",
        "error": "k",
    }
    bars = [(agent, c) for c in cells for agent in agents]
    x = np.array([j + (i - (len(agents) - 1) / 2) * width for j in range(len(cells)) for i in range(len(agents))])
    bottom = np.zeros(len(bars))
    for outcome in RESULT_OUTCOMES:
        y = np.array([100 * (by[b]["rates"][outcome]["rate"] or 0.0) for b in bars])
        ax.bar(x, y, width * 0.95, bottom=bottom, label=outcome.replace("_", " "), color=outcome_colors.get(outcome))
        bottom += y
    for xi, (agent, _c) in zip(x, bars):
        ax.text(xi, 1, str(agents.index(agent) + 1), ha="center", va="bottom", fontsize=7, color="w")
    ax.set_xticks(np.arange(len(cells)), _tick_labels(cells), rotation=25, ha="right")
    ax.set_ylabel("outcomes [%]")
    ax.set_ylim(0, 100)
    ax.set_title(
        textwrap.fill(
            "all outcomes per cell (bars " + ", ".join(f"{i + 1} = {a}" for i, a in enumerate(agents)) + ")", 120
        ),
        fontsize=9,
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    fig.suptitle(f"mabench `{s['name']}`: {s['episodes']} episodes per cell, Wilson 95% intervals")
    save_figure_atomic(fig, os.path.join(out_dir, f"{s['name']}_outcomes.png"))

    m = board["transfer_matrix"]
    data = np.array([[np.nan if v is None else 100 * v for v in row] for row in m["success"]])
    fig, ax = plt.subplots(figsize=(1.6 * len(cells) + 2, 0.7 * len(agents) + 1.6), constrained_layout=True)
    im = ax.imshow(data, vmin=0, vmax=100, cmap="viridis")
    ax.set_xticks(range(len(cells)), _tick_labels(cells), rotation=25, ha="right")
    ax.set_yticks(range(len(agents)), [f"{r['agent']}\n({r['trained_on'] or 'not learned'})" for r in m["rows"]])
    for i in range(data.shape[0]):
        for j in range(data.shape[1]):
            if not np.isnan(data[i, j]):
                ax.text(j, i, f"{data[i, j]:.0f}", ha="center", va="center", color="w" if data[i, j] < 60 else "k")
    fig.colorbar(im, ax=ax, label="success [%]")
    ax.set_title("transfer: success by agent (training scenario) and evaluation cell")
    save_figure_atomic(fig, os.path.join(out_dir, f"{s['name']}_transfer.png"))
    if any(c.get("joint") for c in board["cells"]):
        _joint_plot(board, out_dir)
    axis = sweep_axis(list(s["cells"]))
    if axis:
        _sweep_plot(board, out_dir, *axis)
    plt.close("all")
