"""Pure MPC agent (paper Section III-A): model, problem, controller, collision logic, agent.

- ``model``: kinematic bicycle ``f_d`` (CasADi and NumPy), the paper's constants.
- ``problem``: the NLP of eq. (6), built once as a parametric solver.
- ``controller``: ``MPCController`` (reference sampling, warm start, fallback).
- ``published``: ``PublishedAvoidance``, the paper's published collision rule (``mpc``).
- ``plus``: ``PlusAvoidance``, mabench's own rule (``avoidance="plus"``, ``mpc_plus``).
- ``collision``: ``CollisionAvoidance``, mabench's first rule (``avoidance="cautious"``).
- ``agent``: ``MPCAgent`` and the entry-point factory ``make_mpc``.
"""

from .agent import AVOIDANCE_RULES, MPCAgent, make_mpc, make_mpc_plus
from .collision import CollisionAvoidance
from .controller import MPCController, project_on_path, sample_reference
from .model import f_d, f_d_numpy, rollout
from .problem import MPCProblem, build_problem
from .published import PublishedAvoidance

__all__ = [
    "MPCAgent",
    "make_mpc",
    "make_mpc_plus",
    "AVOIDANCE_RULES",
    "PublishedAvoidance",
    "CollisionAvoidance",
    "MPCController",
    "MPCProblem",
    "build_problem",
    "f_d",
    "f_d_numpy",
    "rollout",
    "project_on_path",
    "sample_reference",
]
