"""Record one episode as an animated GIF: road, traffic, routes and the agent's plan."""
from __future__ import annotations

import numpy as np

from mabench.errors import MabenchError


def render_episode(spec, out: str, fps: int = 10) -> list[np.ndarray]:
    """Run episode ``spec.seed`` of ``spec`` and write a GIF to ``out``; returns the frames.

    The planned trajectory is drawn for every agent that exposes ``last_plan``
    ((n, >=2) positions [m], e.g. the MPC's predicted states, as in the paper's Fig. 4).
    """
    import imageio.v2 as imageio

    from mabench.evaluation.runner import _Worker, check_writable
    from mabench.render import render_frame

    if not out.lower().endswith(".gif"):
        raise MabenchError(f"--out must be a .gif path, got {out!r}")
    check_writable(out)
    worker = _Worker(spec)
    env, agents = worker.env, worker.agents
    obs, _ = env.reset(seed=spec.seed)
    for agent_id, agent in agents.items():
        agent.reset(agent_id, spec.seed)
    frames = [render_frame(env)]
    while env.agents:
        actions = {a: agents[a].act(obs[a]) for a in env.agents}
        plans = {a: getattr(agents[a], "last_plan", None) for a in actions}
        obs, *_ = env.step(actions)
        frames.append(render_frame(env, plans))
    imageio.mimsave(out, frames, duration=1000 / fps, loop=0)
    return frames
