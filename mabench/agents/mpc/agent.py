"""The pure-MPC agent (paper Section III-A): route tracking + a collision rule's speed change.

``MPCAgent`` follows the agent protocol (``mabench.agents.base``): ``reset(agent_id, seed)`` and
``act(observation) -> [a, delta]``. It reads only the physical-unit observation fields
(``state``, ``route``, ``neighbours``). ``make_mpc`` is the ``mabench.agents`` entry point.
"""

from __future__ import annotations

import inspect
import numbers
from typing import Any

import numpy as np

from mabench.conflicts import arc_length

from .collision import CollisionAvoidance
from .controller import MPCController
from .model import A_MAX, TS, V_MAX, N
from .plus import OPTION_BOUNDS as PLUS_BOUNDS
from .plus import POSITIVE as PLUS_POSITIVE
from .plus import PREDICTIONS, PlusAvoidance
from .published import PublishedAvoidance

#: the longest MPC horizon [steps] taken (20 s ahead; each step adds to every solve)
MAX_HORIZON = 200

__all__ = ["MPCAgent", "make_mpc", "make_mpc_plus", "AVOIDANCE_RULES", "route_speed_limits", "rule_defaults"]


#: collision rules (``avoidance=``): the paper's published rule, mabench's own, mabench's first
#: rule (kept for the checkpoints trained with it), or none
AVOIDANCE_RULES = ("published", "plus", "cautious", "none")
_RULE_CLASSES: dict[str, type[PublishedAvoidance | PlusAvoidance | CollisionAvoidance]] = {
    "published": PublishedAvoidance,
    "plus": PlusAvoidance,
    "cautious": CollisionAvoidance,
}


def rule_option_names(avoidance: str) -> list[str]:
    """The options the collision rule ``avoidance`` takes (its constructor's parameters)."""
    cls = _RULE_CLASSES.get(avoidance)
    if cls is None:
        return []
    return [p for p in inspect.signature(cls.__init__).parameters if p != "self"]


def rule_defaults(avoidance: str) -> dict[str, Any]:
    """Every parameter of the collision rule ``avoidance`` with its default (tuples as lists,
    for JSON): what a checkpoint records as the rule it was trained with."""
    cls = _RULE_CLASSES.get(avoidance)
    if cls is None:
        return {}
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    return {p.name: list(p.default) if isinstance(p.default, tuple) else p.default for p in params}


#: every rule option of any rule (for the factory's unknown-option check)
PLUS_OPTIONS = tuple(dict.fromkeys(rule_option_names("plus") + rule_option_names("cautious")))
#: [m/s] nominal speed when the observation's route has no speed-limit column (3 columns)
FALLBACK_SPEED_LIMIT = 10.0


class MPCAgent:
    """IPOPT MPC tracking the route at the route's speed limit, yielding at predicted conflicts.

    Args:
        v_ref: nominal reference speed [m/s]; None (default): the route's speed limit under
            each reference point (``route[:, 3]``: 10 m/s on the intersection, 20 m/s on the
            merge road), so a reference that crosses a limit change follows it.
        avoidance: collision rule: ``"published"`` (the paper's code, ``published`` module;
            the default of ``mpc``), ``"plus"`` (mabench's own, ``plus`` module; the default of
            ``mpc_plus``), ``"cautious"`` (mabench's first rule, ``collision`` module; the rule
            the v1 MPC-RL checkpoint was trained with) or ``"none"``.
        warm_start: warm-start the solver from the shifted previous solution.
        method: NLP method, ``"ipopt"`` (paper) or ``"sqp"`` (faster, same optimum).
        shooting: ``"multiple"`` or ``"single"`` transcription.
        max_iter: solver iteration limit.
        tol: solver tolerance.
        jit: compile the NLP to C (slower start-up).
        mpc_horizon: prediction steps of the MPC (the paper's N = 16; the published ablations
            use 4, 8 and 24). Not the rules' ``horizon``, which is a prediction time in seconds.
        cold_start_jump: [m/s] start the solve cold after a jump of the reference speed larger
            than this (``MPCController``; None, the default: always warm). MPC-RL training
            sets it (``mabench.training.TRAIN_MPC_OPTIONS``) and its checkpoints record it.
        **rule_options: parameters of the chosen rule (``plus``: ``PlusAvoidance``,
            ``mabench.agents.mpc.plus``; ``cautious``: ``CollisionAvoidance``,
            ``mabench.agents.mpc.collision``); an option the rule does not take is refused.
            The published rule has no parameters: its numbers are facts of the published code.

    Attributes:
        solver_failures: solves that fell back to a safe control, since construction.
        last_plan: (N + 1, 4) predicted [x, y, theta, v] of the last solve (None before).
        collision: the rule object (``active``, ``crossing``, ``s_cross``), None for ``"none"``.
    """

    def __init__(
        self,
        v_ref: float | None = None,
        avoidance: str = "published",
        warm_start: bool = True,
        method: str = "ipopt",
        shooting: str = "multiple",
        max_iter: int = 100,
        tol: float = 1e-6,
        jit: bool = False,
        mpc_horizon: int = N,
        cold_start_jump: float | None = None,
        **rule_options: Any,
    ) -> None:
        if isinstance(v_ref, str) and v_ref.lower() in ("none", "limit"):
            v_ref = None  # from the command line: the route's limit, as when v_ref is not given
        if v_ref is not None and (
            isinstance(v_ref, bool) or not isinstance(v_ref, numbers.Real) or not (0 <= v_ref <= V_MAX)
        ):
            raise ValueError(
                f"v_ref must be a speed in [0, {V_MAX:g}] m/s (the MPC's speed bound), or none for the route's limit; "
                f"got {v_ref!r}"
            )
        if avoidance not in AVOIDANCE_RULES:
            import difflib

            close = difflib.get_close_matches(str(avoidance), AVOIDANCE_RULES, n=1)
            raise ValueError(
                f"avoidance must be one of {list(AVOIDANCE_RULES)}, got {avoidance!r}"
                + (f" (did you mean {close[0]!r}?)" if close else "")
            )
        wrong = sorted(set(rule_options) - set(rule_option_names(avoidance)))
        if wrong:
            takes = rule_option_names(avoidance)
            hint = "; the MPC's own horizon is mpc_horizon (steps)" if "horizon" in wrong else ""
            raise ValueError(
                f"option(s) {wrong} are not options of the collision rule avoidance={avoidance!r}, "
                f"which takes {takes if takes else 'none'}{hint}"
            )
        self.v_ref = None if v_ref is None else float(v_ref)
        self.avoidance = avoidance
        if int(mpc_horizon) > MAX_HORIZON:
            raise ValueError(
                f"mpc_horizon must be at most {MAX_HORIZON} steps ({MAX_HORIZON * TS:.0f} s; the paper's is {N}), "
                f"got {mpc_horizon}"
            )
        self.horizon = int(mpc_horizon)
        self.controller = MPCController(
            warm_start=warm_start,
            method=method,
            shooting=shooting,
            max_iter=max_iter,
            tol=tol,
            jit=jit,
            horizon=self.horizon,
            cold_start_jump=cold_start_jump,
        )
        self._speed_reach = np.arange(self.horizon + 1) * TS * A_MAX  # (H + 1,) k Ts a_max
        cls = _RULE_CLASSES.get(avoidance)
        self.collision = cls(**rule_options) if cls is not None else None
        self.agent_id: str | None = None
        self.last_v_ref: np.ndarray | None = None  # (N + 1,) reference speeds of the last step

    @property
    def collision_avoidance(self) -> bool:
        return self.collision is not None

    @property
    def solver_failures(self) -> int:
        return self.controller.solver_failures

    @property
    def last_plan(self) -> np.ndarray | None:
        return self.controller.last_plan

    def reset(self, agent_id: str, seed: int | None = None) -> None:
        """Start an episode: clear the warm start, the plan and the conflict memory.

        The agent is deterministic; ``seed`` is accepted for the protocol and ignored.
        """
        self.agent_id = agent_id
        self.controller.reset()
        if self.collision is not None:
            self.collision.reset()
        self.last_v_ref = None

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """[acceleration m/s^2, steering rad] (float64 (2,)) at the nominal speed."""
        if self.v_ref is not None:
            return self.act_with_speed(observation, self.v_ref)
        return self.act_with_speed(observation, route_speed_limits(observation, self.horizon))

    def act_with_speed(self, observation: dict[str, np.ndarray], v_ref) -> np.ndarray:
        """Like ``act`` with the reference speed ``v_ref`` [m/s] chosen by the caller (MPC-RL):
        a scalar, or (N + 1,) speeds, one per reference point.

        The collision logic can only lower it: the tracked profile is
        ``min(v_ref, ramp)`` while a conflict is active.
        """
        state = np.asarray(observation["state"], dtype=float)
        route = np.asarray(observation["route"], dtype=float)
        if state.shape != (4,) or route.ndim != 2 or route.shape[1] < 3 or len(route) < 1:
            raise ValueError(
                "Expected observation['state'] of shape (4,) and observation['route'] of shape "
                f"(K, 4), actually: {state.shape} and {route.shape}"
            )
        v_ref = np.maximum(np.asarray(v_ref, dtype=float), 0.0)
        sight = getattr(self.collision, "sight_speed", None)  # the plus rule's cap (its module doc, 5.)
        if sight is not None:
            v_ref = np.minimum(v_ref, sight(route))
        # The nominal profile goes from the current speed to v_ref no faster than the input
        # bound allows: a reference the car cannot follow (e.g. 20 -> 10 m/s in one step at the
        # merge's start) makes IPOPT exhaust its iterations. Equal to v_ref once reached.
        reach = self._speed_reach
        v_nominal = np.minimum(np.maximum(v_ref, state[3] - reach), state[3] + reach)  # = np.clip
        if self.collision is not None:
            v_cruise = float(np.max(v_ref))
            self.collision.update(state, route, np.asarray(observation["neighbours"], dtype=float), v_cruise=v_cruise)
            v_profile, w_v = self.collision.reference_speed(v_nominal, state[3], self.horizon + 1, TS)
        else:
            v_profile, w_v = v_nominal, 1.0
        self.last_v_ref = v_profile
        return self.controller.track(state, route, v_profile, w_v)


def route_speed_limits(observation: dict[str, np.ndarray], horizon: int = N) -> np.ndarray:
    """(H + 1,) speed limits [m/s] under the H + 1 reference points: the route's ``speed_limit``
    column at the arc length reached after k steps at ``max(v, limit here)``.
    ``FALLBACK_SPEED_LIMIT`` for a route without the column."""
    route = np.asarray(observation["route"], dtype=float)
    if route.ndim != 2 or route.shape[1] < 4 or len(route) < 1:
        return np.full(horizon + 1, FALLBACK_SPEED_LIMIT)
    limits = route[:, 3]
    if len(route) == 1 or np.all(limits == limits[0]):
        return np.full(horizon + 1, limits[0])
    s_route = arc_length(route[:, :2])
    v = max(float(np.asarray(observation["state"], dtype=float)[3]), float(limits[0]))
    k = np.searchsorted(s_route, np.arange(horizon + 1) * TS * v, side="right") - 1
    return limits[np.clip(k, 0, len(limits) - 1)]


def _valid_options() -> list[str]:
    return [p for p in inspect.signature(MPCAgent.__init__).parameters if p not in ("self", "rule_options")] + list(
        PLUS_OPTIONS
    )


def make_mpc(observation_space: Any = None, action_space: Any = None, **options: Any) -> MPCAgent:
    """Pure MPC (the paper's method): IPOPT route tracking, the published collision rule.

    Tracks the road's speed limit; ``avoidance="published"`` by default.

    The spaces are accepted for the protocol (the MPC reads the documented physical fields).
    Unknown options raise ``TypeError`` naming the valid ones.
    """
    valid = _valid_options()
    unknown = sorted(set(options) - set(valid))
    if unknown:
        import difflib

        hints = {u: difflib.get_close_matches(u, valid, n=1) for u in unknown}
        hint = " ".join(f"For {u!r}, did you mean {h[0]!r}?" for u, h in hints.items() if h)
        own = [p for p in inspect.signature(MPCAgent.__init__).parameters if p not in ("self", "rule_options")]
        rules = "; ".join(
            f"with avoidance={rule!r}{' (the agent mpc_plus)' if rule == 'plus' else ''} also "
            + ", ".join(rule_option_names(rule))
            for rule in _RULE_CLASSES
            if rule_option_names(rule)
        )
        raise TypeError(
            f"Unknown MPC option(s) {', '.join(map(repr, unknown))}." + (f" {hint}" if hint else "")
            + f" The MPC takes {', '.join(own)}; {rules} (the published rule has none)."
        )  # fmt: skip
    return MPCAgent(**_check_numbers(options))


def _check_numbers(options: dict[str, Any]) -> dict[str, Any]:
    """Types and ranges of the options, before any episode: every physical parameter is a
    finite number >= 0, the horizons and steps > 0 (``mabench.options``); returns them as read
    (``warm_start="no"`` is False)."""
    from mabench.options import check_signature_options

    options = check_signature_options(
        "mpc",
        MPCAgent.__init__,
        options,
        positive=("max_iter", "tol", "mpc_horizon"),
        choices={"method": ("ipopt", "sqp"), "shooting": ("multiple", "single")},
        skip=("avoidance",),
    )
    rule = _RULE_CLASSES.get(options.get("avoidance", "published"))
    if rule is not None:
        rule_options = {
            k: v for k, v in options.items() if k in rule_option_names(options.get("avoidance", "published"))
        }
        options.update(
            check_signature_options(
                f"mpc (avoidance={options.get('avoidance', 'published')!r})",
                rule.__init__,
                rule_options,
                positive=("horizon", "dt", "ttc_threshold", "radius")
                + (PLUS_POSITIVE if rule is PlusAvoidance else ()),
                choices={"prediction": PREDICTIONS},
                bounds=PLUS_BOUNDS if rule is PlusAvoidance else None,
            )
        )
    return options


def make_mpc_plus(observation_space: Any = None, action_space: Any = None, **options: Any) -> MPCAgent:
    """mabench's own MPC: the same MPC with mabench's stronger collision rule (avoidance=plus).

    See ``mabench.agents.mpc.plus`` and ``docs/mpc_plus.md`` for what the rule does and why."""
    if "avoidance" in options:
        raise TypeError(
            "mpc_plus is the MPC with avoidance='plus'; for another rule use the agent "
            f"'mpc' with --agent-option avoidance=..., got avoidance={options['avoidance']!r}"
        )
    return make_mpc(observation_space, action_space, avoidance="plus", **options)
