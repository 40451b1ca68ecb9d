"""The ``mabench`` command line: one module per subcommand (``main``: the parser, ``list``,
``run``; ``train``, ``leaderboard``, ``plot``, ``render``)."""

from mabench.cli.main import main

__all__ = ["main"]
