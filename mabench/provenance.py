"""Where a result comes from: package versions, the mabench commit, the machine."""

from __future__ import annotations

import os
import platform
import subprocess
from importlib import metadata

#: packages whose versions every result file records
PACKAGES = ("mabench", "highway-env", "pettingzoo", "gymnasium", "numpy", "casadi", "stable-baselines3", "torch")


def versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for package in PACKAGES:
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = None
    return out


DIRTY = "-dirty"  #: appended to the commit of a checkout whose tracked files differ from it


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args], capture_output=True, text=True, check=True, cwd=os.path.dirname(os.path.abspath(__file__))
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def short_commit(commit: str | None) -> str | None:
    """A commit's first 10 hex digits, keeping a ``-dirty`` mark."""
    if not commit:
        return commit
    return commit[:10] + (DIRTY if commit.endswith(DIRTY) else "")


def git_commit() -> str | None:
    """The commit of the mabench checkout, if it is one, with ``-dirty`` appended when its tracked
    files have changes not committed (results of such a run are not those of the commit alone)."""
    head = _git("rev-parse", "HEAD")
    if not head:
        return None
    status = _git("status", "--porcelain", "--untracked-files=no")
    return head + DIRTY if status else head


def platform_info() -> dict[str, str | int | None]:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "system": platform.system(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or None,
    }


def provenance() -> dict[str, object]:
    """``versions``, ``git_commit`` and ``platform``, as every result file carries them."""
    return {"versions": versions(), "git_commit": git_commit(), "platform": platform_info()}
