"""The pure-MPC agent (paper Section III-A): route tracking + TTC-triggered speed change.

``MPCAgent`` follows the agent protocol (SPEC section 3): ``reset(agent_id, seed)`` and
``act(observation) -> [a, delta]``. It reads only the physical-unit observation fields
(``state``, ``route``, ``neighbours``). ``make_mpc`` is the ``mabench.agents`` entry point.
"""
from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from .collision import CollisionAvoidance
from .controller import MPCController
from .model import A_MAX, N, TS

__all__ = ["MPCAgent", "make_mpc"]

#: (N + 1,) the most the speed can change k steps ahead [m/s]: k Ts a_max.
_SPEED_REACH = np.arange(N + 1) * TS * A_MAX


class MPCAgent:
    """IPOPT MPC tracking the route at ``v_ref``, yielding at predicted conflicts.

    Args:
        v_ref: nominal reference speed [m/s].
        collision_avoidance: apply the TTC-triggered speed ramp (SPEC section 3).
        warm_start: warm-start the solver from the shifted previous solution.
        method: NLP method, ``"ipopt"`` (paper) or ``"sqp"`` (faster, same optimum).
        shooting: ``"multiple"`` or ``"single"`` transcription.
        max_iter: solver iteration limit.
        tol: solver tolerance.
        jit: compile the NLP to C (slower start-up).
        ttc_threshold: conflict when the ego reaches the crossing within this [s].
        time_gap: ... and the neighbour arrives within this of the ego [s].
        memory_steps: control steps a conflict stays active after its last detection.
        stop_margin: stop this far before a conflicting crossing [m].
        radius: neighbours beyond this are ignored by the conflict check [m].
        d_min: proximity threshold of the conflict check [m].
        ego_accel: the ego's predicted acceleration up to ``v_ref`` in the check [m/s^2].
        horizon: neighbour prediction horizon of the check [s] (5 s, not the SPEC's 3 s:
            ``collision`` module doc says why).
        (Defaults and their reasons: ``mabench.agents.mpc.collision``.)

    Attributes:
        solver_failures: solves that fell back to a safe control, since construction.
        last_plan: (N + 1, 4) predicted [x, y, theta, v] of the last solve (None before).
        collision: the ``CollisionAvoidance`` (``active``, ``last_conflicts``, ``crossing``).
    """

    def __init__(
        self,
        v_ref: float = 10.0,
        collision_avoidance: bool = True,
        warm_start: bool = True,
        method: str = "ipopt",
        shooting: str = "multiple",
        max_iter: int = 100,
        tol: float = 1e-6,
        jit: bool = False,
        ttc_threshold: float = 3.0,
        time_gap: float = 0.8,
        memory_steps: int = 10,
        stop_margin: float = 7.0,
        radius: float = 100.0,
        d_min: float = 3.5,
        ego_accel: float = 4.0,
        horizon: float = 5.0,
    ) -> None:
        if v_ref < 0:
            raise ValueError(f"v_ref must be >= 0 m/s, got {v_ref}")
        self.v_ref = float(v_ref)
        self.collision_avoidance = bool(collision_avoidance)
        self.controller = MPCController(warm_start=warm_start, method=method, shooting=shooting,
                                        max_iter=max_iter, tol=tol, jit=jit)
        self.collision = CollisionAvoidance(ttc_threshold=ttc_threshold, time_gap=time_gap,
                                            memory_steps=memory_steps, stop_margin=stop_margin,
                                            radius=radius, d_min=d_min, ego_accel=ego_accel,
                                            horizon=horizon)
        self.agent_id: str | None = None
        self.last_v_ref: np.ndarray | None = None  # (N + 1,) reference speeds of the last step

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
        self.collision.reset()
        self.last_v_ref = None

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """[acceleration m/s^2, steering rad] (float64 (2,)) for the nominal ``v_ref``."""
        return self.act_with_speed(observation, self.v_ref)

    def act_with_speed(self, observation: dict[str, np.ndarray], v_ref: float) -> np.ndarray:
        """Like ``act`` with the reference speed ``v_ref`` [m/s] chosen by the caller (MPC-RL).

        The collision logic can only lower it: the tracked profile is
        ``min(v_ref, ramp)`` while a conflict is active.
        """
        state = np.asarray(observation["state"], dtype=float)
        route = np.asarray(observation["route"], dtype=float)
        if state.shape != (4,) or route.ndim != 2 or route.shape[1] < 2 or len(route) < 1:
            raise ValueError(
                "Expected observation['state'] of shape (4,) and observation['route'] of shape "
                f"(K, 3), actually: {state.shape} and {route.shape}"
            )
        v_ref = max(float(v_ref), 0.0)
        # The nominal profile goes from the current speed to v_ref no faster than the input
        # bound allows: a reference the car cannot follow (e.g. 20 -> 10 m/s in one step at the
        # merge's start) makes IPOPT exhaust its iterations. Equal to v_ref once reached.
        v_nominal = np.minimum(np.maximum(v_ref, state[3] - _SPEED_REACH), state[3] + _SPEED_REACH)  # = np.clip
        if self.collision_avoidance:
            self.collision.update(state, route, np.asarray(observation["neighbours"], dtype=float), v_cruise=v_ref)
            v_profile, w_v = self.collision.reference_speed(v_nominal, state[3], N + 1, TS)
        else:
            v_profile, w_v = v_nominal, 1.0
        self.last_v_ref = v_profile
        return self.controller.track(state, route, v_profile, w_v)


def _valid_options() -> list[str]:
    return [p for p in inspect.signature(MPCAgent.__init__).parameters if p != "self"]


def make_mpc(observation_space: Any = None, action_space: Any = None, **options: Any) -> MPCAgent:
    """Entry-point factory (``mabench.agents``: ``mpc = "mabench.agents.mpc:make_mpc"``).

    The spaces are accepted for the protocol (the MPC reads the documented physical fields).
    Unknown options raise ``TypeError`` naming the valid ones.
    """
    valid = _valid_options()
    unknown = sorted(set(options) - set(valid))
    if unknown:
        import difflib

        hints = {u: difflib.get_close_matches(u, valid, n=1) for u in unknown}
        hint = "; ".join(f"{u!r} (did you mean {h[0]!r}?)" for u, h in hints.items() if h)
        raise TypeError(
            f"Unknown MPC option(s) {unknown}. Valid options: {valid}." + (f" Closest: {hint}." if hint else "")
        )
    return MPCAgent(**options)
