"""Statistics against known values."""

import pytest

from mabench.evaluation import stats


def test_wilson_known_values():
    # Wilson 95% interval for 8/10 (Newcombe 1998, also statsmodels proportion_confint(method="wilson"))
    lo, hi = stats.wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    lo, hi = stats.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert stats.wilson(0, 0) == (0.0, 1.0)


def test_fisher_known_value():
    # The lady tasting tea: [[3, 1], [1, 3]] -> two-sided p = 0.4857
    assert stats.fisher(3, 4, 1, 4) == pytest.approx(0.48571, abs=1e-5)
    assert stats.fisher(5, 5, 5, 5) == pytest.approx(1.0)


def test_holm_known_values():
    # p = (0.01, 0.04, 0.03, 0.005): sorted 0.005*4=0.02, 0.01*3=0.03, 0.03*2=0.06, 0.04*1 -> max(0.06, 0.04)
    assert stats.holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_relative_change_as_the_paper_reports_it():
    # Paper: MPC-RL 81.6% vs Pure MPC 76.6% success pooled -> +6.5%; collision 18.2 vs 23.1 -> -21.2%
    assert 100 * stats.relative_change(0.816, 0.766) == pytest.approx(6.5, abs=0.05)
    assert 100 * stats.relative_change(0.182, 0.231) == pytest.approx(-21.2, abs=0.05)
    assert stats.relative_change(0.5, 0.0) is None


def test_timing_summary():
    t = stats.timing_summary([1.0, 2.0, 3.0, 4.0])
    assert t["mean"] == 2.5 and t["median"] == 2.5 and t["n"] == 4
    assert t["p95"] == pytest.approx(3.85)
    assert stats.timing_summary([])["mean"] is None
