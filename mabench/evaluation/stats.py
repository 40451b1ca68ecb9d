"""Statistics for benchmark results (the paper's Section V protocol), on scipy.stats.

- :func:`wilson`: Wilson score 95% interval of a binomial proportion.
- :func:`fisher`: two-sided Fisher's exact test on a 2x2 table (successes/failures of two agents).
- :func:`mcnemar`: exact two-sided McNemar test of paired binary outcomes (two agents on the same seeds).
- :func:`holm`: Holm-Bonferroni adjusted p-values.
- :func:`relative_change`: the paper's relative differences ("+6.5% success").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for k successes out of n trials ((0, 1) when n = 0)."""
    if n == 0:
        return (0.0, 1.0)
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def fisher(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided Fisher's exact p-value: does k1/n1 differ from k2/n2?"""
    return float(stats.fisher_exact([[k1, n1 - k1], [k2, n2 - k2]], alternative="two-sided").pvalue)


def mcnemar(a: Sequence[bool], b: Sequence[bool]) -> tuple[float, int, int]:
    """Exact two-sided McNemar p-value of paired binary outcomes (a two-sided binomial test on
    the discordant pairs), and the discordant counts (a only, b only); p = 1 without any."""
    only_a = sum(bool(x) and not y for x, y in zip(a, b, strict=True))
    only_b = sum(bool(y) and not x for x, y in zip(a, b, strict=True))
    if only_a + only_b == 0:
        return 1.0, 0, 0
    return float(stats.binomtest(only_a, only_a + only_b, 0.5).pvalue), only_a, only_b


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni step-down adjusted p-values, in the input order."""
    p = np.asarray(pvalues, dtype=float)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()


def relative_change(new: float, old: float) -> float | None:
    """(new - old) / old, as the paper reports differences; None when old is 0."""
    return None if old == 0 else (new - old) / old


def timing_summary(samples_ms: Sequence[float]) -> dict[str, float | None]:
    """mean, std, median and p95 of per-step times [ms]."""
    x = np.asarray(samples_ms, dtype=float)
    if x.size == 0:
        return {"mean": None, "std": None, "median": None, "p95": None, "n": 0}
    return {
        "mean": float(x.mean()),
        "std": float(x.std()),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "n": int(x.size),
    }


def mean_ci(samples: Sequence[float], confidence: float = 0.95) -> dict[str, float | int | list[float] | None]:
    """Mean with its Student-t interval (``ci95`` None with fewer than 2 samples)."""
    x = np.asarray(samples, dtype=float)
    if x.size == 0:
        return {"mean": None, "ci95": None, "n": 0}
    mean = float(x.mean())
    if x.size < 2:
        return {"mean": mean, "ci95": None, "n": 1}
    half = float(stats.t.ppf(0.5 + confidence / 2, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))
    return {"mean": mean, "ci95": [mean - half, mean + half], "n": int(x.size)}
