"""Agents: anything with ``reset(agent_id, seed=None)`` and ``act(observation) -> action``.

See :mod:`mabench.agents.base` for the protocol; built-ins are registered in mabench's
``pyproject.toml`` under the entry-point group ``mabench.agents``.
"""
