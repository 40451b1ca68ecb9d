"""Record one episode as an animated GIF: road, traffic, routes and the agent's plan."""

from __future__ import annotations

import numpy as np

from mabench.errors import MabenchError


def render_episode(spec, out: str, fps: int = 10, record: dict | None = None) -> list[np.ndarray]:
    """Run episode ``spec.seed`` of ``spec`` and write a GIF to ``out``; returns the frames
    (``record``, if given, is updated with the episode's record: outcome, steps, return...). An
    episode that ends with an error is drawn up to the failing step (its record says so).

    The planned trajectory is drawn for every agent that exposes ``last_plan``
    ((n, >=2) positions [m], e.g. the MPC's predicted states, as in the paper's Fig. 4).
    """
    import imageio.v2 as imageio

    from mabench._io import check_writable, write_atomic
    from mabench.evaluation.episode import EpisodeRunner
    from mabench.scenarios.render import render_frame

    if not out.lower().endswith(".gif"):
        raise MabenchError(f"--out must be a .gif path, got {out!r}")
    check_writable(out)
    frames: list[np.ndarray] = []

    def draw(env, agents):
        plans = {a: getattr(agents[a], "last_plan", None) for a in env.agents} if frames else None
        frames.append(render_frame(env, plans))

    result = EpisodeRunner(spec).episode(spec.seed, on_step=draw)
    if record is not None:
        record.update(result)
    if result["outcome"] == "error" and not frames:
        raise MabenchError(f"episode {spec.seed} ended with an error before its first frame: {result.get('error')}")
    # an episode that ended with an error is still drawn up to the failing step (the caller says so)
    write_atomic(
        out,
        lambda tmp: imageio.mimsave(tmp, frames, duration=1000 / fps, loop=0, format="GIF"),  # type: ignore[arg-type]  # imageio's stub: an invariant List[ArrayLike]
        suffix=".gif",
    )
    return frames
