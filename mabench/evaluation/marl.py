"""Per-agent and joint metrics of episodes with several controlled cars (the ``marl`` track).

An episode record with ``controlled_vehicles > 1`` carries ``agents``: per controlled car
(the ego included) its ``outcome``, ``steps``, ``return``, final ``speed`` [m/s] and, for a
collision, ``collided_with`` (another agent's id, ``"traffic"``, ``"obstacle"`` or
``"unknown"``; see ``Scenario._collision_partner``). :func:`joint_stats` turns a cell's
records into:

- ``pooled``: outcome counts and rates over every controlled car of every episode;
- ``all_success``: episodes in which every controlled car reached its own goal;
- ``any_collision``: episodes in which at least one controlled car collided;
- ``collisions``: colliding cars split by what they hit: ``controlled`` (another controlled
  car or its wreck), ``traffic``, ``obstacle``, ``unknown``; ``controlled_episodes``: episodes
  with a controlled-vs-controlled collision;
- ``deadlock``: episodes in which two or more controlled cars end in ``timeout`` while stopped
  (speed below :data:`STOPPED_SPEED`);
- ``time_to_success_s``: mean time to success over successful cars, with a Student-t interval.

Rates carry Wilson 95% intervals. The pooled intervals count cars as independent trials;
cars of one episode are not (one crash between two controlled cars fails both), so those
intervals are too narrow. The episode-level rates (``all_success``, ``any_collision``,
``deadlock``) have honest intervals, and the leaderboard's Fisher tests use them.
"""

from __future__ import annotations

from typing import Any

from mabench.evaluation import stats

STOPPED_SPEED = 1.0  #: [m/s] below this a car that times out counts as stopped (deadlock test)
PARTNERS = ("controlled", "traffic", "obstacle", "unknown")
EPISODE_METRICS = ("all_success", "any_collision", "deadlock")  #: per-episode binary metrics (Fisher-tested)


def _rate(k: int, n: int) -> dict[str, Any]:
    return {"count": int(k), "rate": k / n if n else None, "ci95": list(stats.wilson(k, n))}


def partner_kind(partner: str | None, agent_ids) -> str:
    """``controlled`` / ``traffic`` / ``obstacle`` / ``unknown`` for a ``collided_with`` value."""
    if partner in agent_ids:
        return "controlled"
    return partner if partner in ("traffic", "obstacle") else "unknown"


def episode_flags(record: dict[str, Any]) -> dict[str, bool]:
    """The per-episode binary metrics of one multi-agent record."""
    cars = record["agents"]
    outcomes = [c["outcome"] for c in cars.values()]
    stopped = sum(c["outcome"] == "timeout" and abs(c.get("speed") or 0.0) < STOPPED_SPEED for c in cars.values())
    return {
        "all_success": all(o == "success" for o in outcomes),
        "any_collision": any(o == "collision" for o in outcomes),
        "deadlock": stopped >= 2,
        "controlled_collision": any(
            c["outcome"] == "collision" and partner_kind(c.get("collided_with"), cars) == "controlled"
            for c in cars.values()
        ),
    }


def joint_stats(records: list[dict[str, Any]], outcomes: tuple[str, ...], dt: float = 0.1) -> dict[str, Any] | None:
    """The joint metrics of a cell's multi-agent records (None if none has ``agents``);
    ``dt`` is the scenario's control period [s]."""
    records = [r for r in records if r.get("agents")]
    if not records:
        return None
    n_eps = len(records)
    cars = [(r, aid, c) for r in records for aid, c in r["agents"].items()]
    n_cars = len(cars)
    counts = {o: sum(c["outcome"] == o for _, _, c in cars) for o in outcomes}
    flags = [episode_flags(r) for r in records]
    hits = {k: 0 for k in PARTNERS}
    for r, _aid, c in cars:
        if c["outcome"] == "collision":
            hits[partner_kind(c.get("collided_with"), r["agents"])] += 1
    times = [c["steps"] * dt for _, _, c in cars if c["outcome"] == "success"]
    return {
        "controlled_vehicles": max(len(r["agents"]) for r in records),
        "episodes": n_eps,
        "cars": n_cars,
        "pooled": {"counts": counts, "rates": {o: _rate(counts[o], n_cars) for o in outcomes}},
        **{m: _rate(sum(f[m] for f in flags), n_eps) for m in EPISODE_METRICS},
        "collisions": {
            "by_partner": {k: _rate(v, n_cars) for k, v in hits.items()},
            "controlled_episodes": _rate(sum(f["controlled_collision"] for f in flags), n_eps),
        },
        "time_to_success_s": stats.mean_ci(times),
    }


def format_joint(joint: dict[str, Any]) -> list[str]:
    """Lines for ``mabench run``'s summary of a multi-agent run."""

    def pct(r):
        return (
            "n/a"
            if r["rate"] is None
            else f"{100 * r['rate']:5.1f}% [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]"
        )

    p = joint["pooled"]["rates"]
    lines = [
        f"  all {joint['controlled_vehicles']} controlled cars ({joint['cars']} car-episodes; intervals treat cars as independent):"
    ]
    for o, r in p.items():
        if r["count"] or o in ("success", "collision", "timeout"):
            lines.append(f"    {o:<10} {r['count']:>6} {pct(r)}")
    by = joint["collisions"]["by_partner"]
    lines.append(
        "    collisions with: "
        + ", ".join(f"{k} {by[k]['count']}" for k in PARTNERS if by[k]["count"] or k != "unknown")
    )
    lines.append(
        f"  episodes: every car succeeds {joint['all_success']['count']} {pct(joint['all_success'])}; "
        f"any collision {joint['any_collision']['count']} {pct(joint['any_collision'])}; "
        f"deadlock {joint['deadlock']['count']} {pct(joint['deadlock'])}"
    )
    t = joint["time_to_success_s"]
    if t["mean"] is not None:
        ci = f" [{t['ci95'][0]:.2f}, {t['ci95'][1]:.2f}]" if t["ci95"] else ""
        lines.append(f"  time to success {t['mean']:.2f} s{ci} over {t['n']} successful cars")
    return lines
