"""Shared pieces of the development studies in this folder (dev seeds are below 10,000)."""

from __future__ import annotations

import argparse


def dev_parser(doc: str, episodes: int = 100) -> argparse.ArgumentParser:
    """A command line with ``--scenario``, ``--seed`` (first dev seed) and ``--episodes``."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="intersection-hard")
    p.add_argument("--seed", type=int, default=5000, help="first seed (use seeds below 10,000, outside the boards')")
    p.add_argument("--episodes", type=int, default=episodes)
    return p


def outcome(env, agent, seed: int) -> str:
    """The ego's outcome of one episode of ``agent`` on ``seed`` (the world is left at its end)."""
    obs, _ = env.reset(seed=seed)
    agent.reset("ego", seed)
    while True:
        obs, _, term, trunc, info = env.step({"ego": agent.act(obs["ego"])})
        if term["ego"] or trunc["ego"]:
            return info["ego"]["outcome"]
