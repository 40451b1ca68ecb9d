"""Where a result comes from: package versions, the mabench commit, the machine."""

from __future__ import annotations

import os
import platform
import subprocess
from importlib import metadata

#: packages whose versions every result file records
PACKAGES = ("mabench", "highway-env", "pettingzoo", "gymnasium", "numpy", "casadi", "stable-baselines3", "torch")


def versions() -> dict[str, str | None]:
    out = {}
    for package in PACKAGES:
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = None
    return out


def git_commit() -> str | None:
    """The commit of the mabench checkout, if it is one."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=os.path.dirname(os.path.abspath(__file__)),
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip() or None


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
