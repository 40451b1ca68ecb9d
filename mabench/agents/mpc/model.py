"""Kinematic bicycle model of the MPC (paper Section III-A.1, eqs. (2)-(5)).

State ``x = [x, y, theta, v]`` ([m, m, rad, m/s]), input ``u = [a, delta]`` ([m/s^2, rad]),
forward Euler with ``TS``. With ``L = 2.5`` and ``L_R = 1.25`` this is exactly highway-env's
kinematic ``Vehicle`` (length 5 m: ``beta = atan(0.5 tan delta)``,
``theta' = v sin(beta) / 2.5``), except that the simulator integrates at 30 Hz.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mabench.scenarios.base import ACTION_HIGH

__all__ = [
    "TS",
    "N",
    "L",
    "L_R",
    "A_MAX",
    "DELTA_MAX",
    "V_MIN",
    "V_MAX",
    "f_d",
    "f_d_numpy",
    "rollout",
]

TS = 0.1  # sampling time [s]
N = 16  # horizon [steps]
L = 2.5  # wheelbase in the paper's equations [m]
L_R = 1.25  # rear axle to centre of mass [m]
A_MAX = float(ACTION_HIGH[0])  # |a| bound [m/s^2]: the scenarios' action space
DELTA_MAX = float(ACTION_HIGH[1])  # |delta| bound [rad]
V_MIN, V_MAX = 0.0, 30.0  # speed bounds [m/s]


def _f_d_symbolic() -> ca.Function:
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    beta = ca.atan(L_R / L * ca.tan(u[1]))  # slip angle, eq. (2)
    x_next = x + TS * ca.vertcat(  # forward Euler, eqs. (3)-(4)
        x[3] * ca.cos(x[2] + beta),
        x[3] * ca.sin(x[2] + beta),
        x[3] / L * ca.sin(beta),
        u[0],
    )
    return ca.Function("f_d", [x, u], [x_next], ["x", "u"], ["x_next"])


#: CasADi discrete-time transition ``x_{k+1} = f_d(x_k, u_k)`` (eq. (5)).
f_d: ca.Function = _f_d_symbolic()


def f_d_numpy(x: np.ndarray, u: np.ndarray, ts: float = TS) -> np.ndarray:
    """NumPy ``f_d``; ``x`` (..., 4), ``u`` (..., 2) broadcast; returns (..., 4)."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    beta = np.arctan(L_R / L * np.tan(u[..., 1]))
    v = x[..., 3]
    return np.stack(
        [
            x[..., 0] + ts * v * np.cos(x[..., 2] + beta),
            x[..., 1] + ts * v * np.sin(x[..., 2] + beta),
            x[..., 2] + ts * v / L * np.sin(beta),
            v + ts * u[..., 0],
        ],
        axis=-1,
    )


def rollout(x0: np.ndarray, us: np.ndarray, ts: float = TS) -> np.ndarray:
    """States (len(us) + 1, 4) from ``x0`` under inputs ``us`` (n, 2)."""
    xs = np.empty((len(us) + 1, 4))
    xs[0] = x0
    for k, u in enumerate(us):
        xs[k + 1] = f_d_numpy(xs[k], u, ts)
    return xs
