"""Leaderboard suites: named sets of agents x scenario cells x episodes x base seed.

Episode i of every cell uses seed ``base_seed + i`` for every agent (a paired design: all
agents face the same initial traffic). Built-in suites:

- ``paper``: the paper's protocol, Pure MPC / Pure PPO / MPC-RL (the paper's methods) on the
  six scenario cells plus ``merge-paper`` (the published code's merge, for the reproduction
  table), mabench's own ``mpc_plus`` and ``mpc_rl_plus``, and Pure MPC without collision
  avoidance (the published merge MPC) on the same seeds, 1,000 episodes each (6 x 7 x 1,000 = 42,000 episodes).
- ``marl``: the multi-agent track (:data:`MARL_CELLS`): every controlled car runs its own
  instance of the agent under test (learned agents: the same policy), 500 episodes per cell,
  seeds from :data:`MARL_SEED`; cells carry per-car and joint metrics (``mabench.evaluation.marl``).
- ``ci``: the paper suite's agents and cells plus two ``marl`` cells, a ``robustness`` and a
  ``sweep`` cell and one ablation row of each MPC-RL, 3 episodes each: small enough for CI,
  regenerated there and compared with the committed ``leaderboards/ci.json``.

A cell is a scenario id, or ``<scenario id>@<k>`` for the scenario with ``controlled_vehicles=k``
(:func:`parse_cell`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from mabench.errors import MabenchError, UnknownNameError
from mabench.options import cell_id  # noqa: F401  (cell ids: parse_cell reads what it writes)

PAPER_CELLS = (
    "intersection-easy",
    "intersection-moderate",
    "intersection-hard",
    "merge-easy",
    "merge-moderate",
    "merge-hard",
    "merge-paper",
)
#: cells for the reproduction table only: reported per cell, never pooled with their family
REPRODUCTION_CELLS = ("merge-paper",)
EVAL_SEED = 10_000  #: base seed of evaluation episodes (training uses seeds from 0)
MARL_SEED = 20_000  #: base seed of the ``marl`` suite (disjoint from the paper suite's 10,000..10,999)
#: the multi-agent track's cells: ``<scenario>@<k>`` = the scenario with ``controlled_vehicles=k``
MARL_CELLS = ("intersection-easy@4", "intersection-moderate@4", "intersection-hard@4", "merge-hard@3")


ABLATION_SEED = 50_000  #: base seed of the ``ablation`` suite
ROBUSTNESS_SEED = 30_000  #: base seed of the ``robustness`` suite
SWEEP_SEED = 40_000  #: base seed of the ``sweep`` suite
NOISE_LEVELS = (0.0, 0.02, 0.05, 0.10, 0.20)  #: the published code's observation-noise sigmas
SPAWN_PROBABILITIES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def sweep_initial_vehicles(spawn_probability: float) -> int:
    """Initial vehicles scaled with the spawn probability: ``round(50 p / 3)``, which gives the
    intersection's own levels (2 / 5 / 10 / 15 at p = 0.1 / 0.3 / 0.6 / 0.9)."""
    return int(round(50.0 * spawn_probability / 3.0))


ROBUSTNESS_CELLS = tuple(f"intersection-hard[observation_noise={s}]" for s in NOISE_LEVELS)
SWEEP_CELLS = tuple(
    f"intersection-hard[spawn_probability={p},initial_vehicle_count={sweep_initial_vehicles(p)}]"
    for p in SPAWN_PROBABILITIES
)


def parse_cell(cell: str) -> tuple[str, int, dict[str, Any]]:
    """A cell id -> (scenario id, controlled vehicles, scenario options):
    ``"intersection-hard@4"`` -> ``("intersection-hard", 4, {})``,
    ``"intersection-hard[observation_noise=0.05]"`` -> ``("intersection-hard", 1, {"observation_noise": 0.05})``,
    a plain scenario id -> (id, 1, {}); a value in parentheses is a tuple (``x[levels=(1.0,0.5)]``)."""
    from mabench.options import parse_literal, split_top_level

    base, options = cell, {}
    if cell.endswith("]") and "[" in cell:
        if "controlled_vehicles=" in cell:
            raise MabenchError(f"cell {cell!r}: give controlled vehicles as '<scenario>@<k>', not as an option")
        base, _, inner = cell[:-1].partition("[")
        for pair in split_top_level(inner):
            key, sep, value = pair.partition("=")
            if not sep or not key.strip():
                raise MabenchError(f"cell {cell!r}: expected '<scenario>[key=value,...]', got {pair!r}")
            options[key.strip()] = parse_literal(value.strip())
    scenario, sep, k = base.partition("@")
    if not sep:
        return scenario, 1, options
    if not k.isdigit() or int(k) < 1:
        raise MabenchError(
            f"cell {cell!r}: expected '<scenario>@<controlled vehicles>' with a positive integer, got {k!r}"
        )
    return scenario, int(k), options


def same_cell(a: str, b: str) -> bool:
    """Whether two cell ids name the same cell: the same scenario and controlled vehicles, and
    the same options in any order (``x[a=1,b=2]`` is ``x[b=2,a=1.0]``); ids that do not parse
    are compared as text."""
    try:
        return parse_cell(a) == parse_cell(b)
    except MabenchError:
        return a == b


def same_setting(a: str, b: str) -> bool:
    """Whether two cells run the same scenario setting: :func:`same_cell`, or the same registered
    scenario and controlled vehicles whose options give the same config (``x[noise=0.0]`` is ``x``
    when 0.0 is the scenario's default). Used to tell a learned row's training cell from a transfer."""
    if same_cell(a, b):
        return True
    try:
        (sa, ka, oa), (sb, kb, ob) = parse_cell(a), parse_cell(b)
        if (sa, ka) != (sb, kb):
            return False
        from mabench import registry

        spec = registry.scenario_spec(sa)
        return bool(spec.config(**oa) == spec.config(**ob))
    except MabenchError:  # an id that does not parse, an unknown scenario or a bad option: not the same
        return False


def is_plain(cell: str) -> bool:
    """A cell that is a scenario id as it is (one agent, no options): these pool by family."""
    return parse_cell(cell)[1:] == (1, {})


@dataclass(frozen=True)
class SuiteAgent:
    """One row of a suite: a registered agent with options, and what it was trained on."""

    name: str
    label: str
    options: dict[str, Any] = field(default_factory=dict)
    trained_on: str | None = None  #: scenario id of its training data, None if not learned
    #: (paper method, cells): in the reproduction table this row stands for that method on those
    #: cells (the published code ran a different configuration of it there); None: no such role
    reproduces: tuple[str, tuple[str, ...]] | None = None
    #: a row added by ``mabench leaderboard --add-agent``: the distribution and version that
    #: registered its agent (None: a row of the suite as mabench defines it)
    package: str | None = None


def _agent_json(agent: SuiteAgent) -> dict[str, Any]:
    d = asdict(agent)
    if d["package"] is None:  # absent unless set: the suite's own rows stay as they were
        del d["package"]
    if d["reproduces"] is None:  # absent unless set: boards of rows without one stay as they were
        del d["reproduces"]
    else:
        assert agent.reproduces is not None  # d is asdict(agent)
        d["reproduces"] = {"method": agent.reproduces[0], "cells": list(agent.reproduces[1])}
    return d


@dataclass(frozen=True)
class Suite:
    name: str
    agents: tuple[SuiteAgent, ...]
    cells: tuple[str, ...]
    episodes: int
    base_seed: int = EVAL_SEED
    description: str = ""
    #: labels of the rows the others are tested against (an ablation's full methods): each other row
    #: against the reference row of the same registered agent (:meth:`reference_of`); empty: every pair
    reference: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        labels = {a.label for a in self.agents}
        refs = {a.name: a.label for a in self.agents if a.label in self.reference}
        missing = [r for r in self.reference if r not in labels]
        if missing:
            raise MabenchError(f"suite {self.name!r}: reference rows {missing} are not rows of the suite")
        if len(refs) != len(self.reference):
            raise MabenchError(f"suite {self.name!r}: reference rows {list(self.reference)} share an agent")
        orphans = [a.label for a in self.agents if self.reference and a.name not in refs]
        if orphans:
            raise MabenchError(f"suite {self.name!r}: rows {orphans} have no reference row of their agent")

    def reference_of(self, label: str) -> str | None:
        """Label of the row that row ``label`` is tested against: the reference row of the same
        registered agent; None for a reference row, or in a suite without references."""
        if not self.reference or label in self.reference:
            return None
        name = next(a.name for a in self.agents if a.label == label)
        return next(a.label for a in self.agents if a.name == name and a.label in self.reference)

    def tasks(self) -> list[tuple[SuiteAgent, str, int]]:
        """Every (agent, cell, seed) of the suite, seed-major: a partial run holds the first
        paired seeds of every cell, not every seed of the first cells. The agents of one
        (cell, seed) are adjacent, so a worker that runs them together resets that episode
        once (``mabench.scenarios.base.set_reset_cache``)."""
        return [(a, c, self.base_seed + i) for i in range(self.episodes) for c in self.cells for a in self.agents]

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["agents"] = [_agent_json(a) for a in self.agents]
        d["cells"] = list(self.cells)
        if not self.reference:  # absent unless set: boards of suites without one stay as they were
            del d["reference"]
        else:
            d["reference"] = list(self.reference)
        return d


#: the paper's methods (their labels are the paper's, and key the reproduction table)
PAPER_AGENTS = (
    SuiteAgent("mpc", "Pure MPC"),
    SuiteAgent("ppo", "Pure PPO", trained_on="intersection-hard"),
    SuiteAgent("mpc_rl", "MPC-RL", trained_on="intersection-hard"),
)
#: mabench's own agents, rows of the same suites on the same seeds
MABENCH_AGENTS = (
    SuiteAgent("mpc_plus", "MPC+ (mabench)"),
    SuiteAgent("mpc_rl_plus", "MPC-RL+ (mabench)", trained_on="intersection-hard"),
)
SUITE_AGENTS = PAPER_AGENTS + MABENCH_AGENTS
#: the published code's merge MPC had no collision avoidance (its merge env checks none), and the
#: paper's Pure MPC merge rows come from it: this row is Pure MPC's merge row of the reproduction
#: table, and on the other cells shows what the published rule buys
PUBLISHED_MERGE_MPC = SuiteAgent(
    "mpc",
    "Pure MPC without avoidance (published merge MPC)",
    {"avoidance": "none"},
    reproduces=("Pure MPC", ("merge-paper",)),
)


def _ablations(agent: str, label: str, mpc: str) -> tuple[SuiteAgent, ...]:
    """An MPC-RL agent and the published code's ablations of it (collision avoidance, the
    reference speed's source, the MPC horizon); ``mpc`` names its MPC alone (the no-RL rows)."""
    learned: dict[str, Any] = {"trained_on": "intersection-hard"}
    return (
        SuiteAgent(agent, label, **learned),
        SuiteAgent(agent, f"{label} without collision avoidance", {"avoidance": "none"}, **learned),
        SuiteAgent(agent, f"{mpc} + constant v_ref 7.5 m/s", {"v_ref_policy": "constant"}),
        SuiteAgent(agent, f"{mpc} + random v_ref", {"v_ref_policy": "random"}),
        # alpha = 1 every step: 1.5 x the intersection's 10 m/s limit, where the trained policies
        # put v_ref in ~90 % of their steps (docs/decisions.md, "What the learned v_ref does")
        SuiteAgent(
            agent,
            f"{mpc} + constant v_ref 15 m/s (alpha = 1)",
            {"v_ref_policy": "constant", "constant_v_ref": 15.0},
        ),
        *(SuiteAgent(agent, f"{label} (MPC horizon {h})", {"mpc_horizon": h}, **learned) for h in (4, 8, 24)),
    )


#: MPC-RL and mabench's own MPC-RL+ (over the ``plus`` rule), each with the published ablations
ABLATION_AGENTS = (
    *_ablations("mpc_rl", "MPC-RL", "MPC"),
    *_ablations("mpc_rl_plus", "MPC-RL+ (mabench)", "MPC+ (mabench)"),
)

#: one ablation of each MPC-RL, rows of the ``ci`` suite (it checks a few cells of every track)
CI_ABLATION_AGENTS = tuple(
    a for a in ABLATION_AGENTS if a.label in ("MPC-RL without collision avoidance", "MPC+ (mabench) + random v_ref")
)
#: the multi-agent track's rows: every controlled car runs its own instance of the agent
MARL_AGENTS = (
    SuiteAgent("mpc", "Pure MPC"),
    SuiteAgent("mpc_plus", "MPC+ (mabench)"),
    SuiteAgent("mpc_rl", "MPC-RL", trained_on="intersection-hard"),
    SuiteAgent("ppo", "Pure PPO", trained_on="intersection-hard"),
    SuiteAgent("mpc_rl_plus", "MPC-RL+ (mabench)", trained_on="intersection-hard"),
)

SUITES = {
    "paper": Suite(
        "paper",
        SUITE_AGENTS + (PUBLISHED_MERGE_MPC,),
        PAPER_CELLS,
        1000,
        description="the paper's protocol (its 3 methods x its 6 cells + merge-paper, the published merge), "
        "mabench's own MPC+ and MPC-RL+, and Pure MPC without collision avoidance (the published code's merge MPC: Pure MPC's "
        "merge row of the reproduction table), 1,000 paired episodes per cell",
    ),
    "marl": Suite(
        "marl",
        MARL_AGENTS,
        MARL_CELLS,
        500,
        base_seed=MARL_SEED,
        description="the multi-agent track: every controlled car (4 at the intersection, one per approach; 3 on "
        "merge-hard, the ramp car and two highway cars) runs its own instance of the agent, among "
        "IDM traffic; 500 paired episodes per cell",
    ),
    "ablation": Suite(
        "ablation",
        ABLATION_AGENTS,
        PAPER_CELLS[:3],
        500,
        base_seed=ABLATION_SEED,
        reference=("MPC-RL", "MPC-RL+ (mabench)"),
        description="the published code's ablations of MPC-RL and of mabench's own MPC-RL+ (the plus rule): "
        "without collision avoidance, a constant 7.5 m/s reference (no RL), a constant 15 m/s reference "
        "(alpha = 1, the ceiling), a random reference every step, MPC horizons 4 / 8 / 24 (against 16), each "
        "against its full method, on the three intersection densities, 500 paired episodes each",
    ),
    "robustness": Suite(
        "robustness",
        SUITE_AGENTS,
        ROBUSTNESS_CELLS,
        300,
        base_seed=ROBUSTNESS_SEED,
        description="perception noise: the paper's agents and mabench's own on intersection-hard with Gaussian "
        "observation noise of sigma 0 / 0.02 / 0.05 / 0.10 / 0.20 (normalised units, every agent's observation), "
        "300 paired episodes each",
    ),
    "sweep": Suite(
        "sweep",
        SUITE_AGENTS,
        SWEEP_CELLS,
        300,
        base_seed=SWEEP_SEED,
        description="traffic density: the intersection at spawn probability 0.1 .. 0.9 with round(50 p / 3) "
        "initial vehicles, every agent, 300 paired episodes per point",
    ),
    "ci": Suite(
        "ci",
        SUITE_AGENTS + (PUBLISHED_MERGE_MPC,) + CI_ABLATION_AGENTS,
        PAPER_CELLS + ("intersection-hard@4", "merge-hard@3", ROBUSTNESS_CELLS[2], SWEEP_CELLS[7]),
        3,
        description="the paper suite's agents and cells, two cells each of the marl suite and of the robustness "
        "and sweep tracks, and one ablation row of each MPC-RL, 3 paired episodes each: regenerated and checked in CI",
    ),
}


def get_suite(name: str) -> Suite:
    if name not in SUITES:
        raise UnknownNameError("suite", name, SUITES)
    return SUITES[name]


def added_agent(name: str, options: dict[str, Any] | None = None) -> SuiteAgent:
    """A row for a registered agent that is not one of a suite's (``mabench leaderboard --add-agent``):
    labelled by its name, its options and, for a third-party agent, its package and version (so a
    resumed board never mixes two versions' episodes in one row)."""
    from mabench import registry
    from mabench.agents.checkpoint import describe

    options = dict(options or {})
    package = registry.agent_spec(name).package  # an unknown name fails here, with close matches
    label = name + (" (" + ", ".join(f"{k}={v}" for k, v in sorted(options.items())) + ")" if options else "")
    if not package.startswith("mabench "):
        label += f" [{package}]"
    info = describe(name, options) or {}
    trained_on = info.get("trained_on") or info.get("scenario")  # a learned agent: its checkpoint's training cell
    return SuiteAgent(name, label, options, trained_on=trained_on, package=package)


def added_rows_of(board: dict[str, Any]) -> list[SuiteAgent]:
    """The rows a board's earlier ``--add-agent`` runs added (those with a ``package``), as rows."""
    return [
        SuiteAgent(a["name"], a["label"], dict(a["options"]), a.get("trained_on"), package=a["package"])
        for a in (board.get("suite") or {}).get("agents", [])
        if a.get("package")
    ]


def with_added_agents(suite: Suite, added: list[SuiteAgent]) -> Suite:
    """``suite`` with ``added`` rows after its own, on its cells and seeds (refused where a label is
    already a row's, or in a suite whose rows are tested against reference rows)."""
    if not added:
        return suite
    if suite.reference:
        raise MabenchError(
            f"--add-agent: suite {suite.name!r} tests each row against a reference row of the same agent "
            f"({', '.join(suite.reference)}), and an added agent has none: add it to another suite (e.g. paper)"
        )
    rows = {a.label: a for a in suite.agents}
    for agent in added:
        same = (
            agent.label
            if agent.label in rows
            else next((a.label for a in rows.values() if (a.name, a.options) == (agent.name, agent.options)), None)
        )
        if same is not None:
            raise MabenchError(
                f"--add-agent {agent.label!r}: suite {suite.name!r} already has that agent with these options, as "
                f"row {same!r} (run it with --agents {same!r})"
            )
        rows[agent.label] = agent
    return replace(suite, agents=suite.agents + tuple(added))
