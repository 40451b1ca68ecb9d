"""numba compilation of mabench's per-step kernels (conflict check, reference sampling)."""

from __future__ import annotations

import warnings

import numba

__all__ = ["njit"]


def njit(fn):
    """``numba.njit(cache=True)``: compiled at first use and cached on disk (the package's
    ``__pycache__``, else numba's user cache directory, or ``NUMBA_CACHE_DIR``), so that later
    processes load it in milliseconds. Where none of these is writable numba refuses to cache;
    the function is then compiled in every process instead (a few seconds at its first use)."""
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError as exc:  # "cannot cache function ...: no locator available"
        if "cannot cache" not in str(exc):
            raise
        warnings.warn(
            f"mabench: numba cannot cache {fn.__qualname__} ({exc}); it is compiled in each "
            "process. Set NUMBA_CACHE_DIR to a writable directory to cache it.",
            RuntimeWarning,
            stacklevel=2,
        )
        return numba.njit(fn)
