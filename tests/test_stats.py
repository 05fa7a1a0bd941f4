"""racer.stats against SciPy and hand-computed cases."""

import math

import numpy as np
import pytest
from scipy import stats as st

from racer import stats

A = [84.6, 85.1, 84.9, 86.0, 85.4]
B = [83.9, 84.2, 84.8, 84.0, 84.5, 84.1]


def test_welch_matches_scipy_and_the_formula():
    r = stats.welch(A, B)
    ref = st.ttest_ind(A, B, equal_var=False)
    assert r.statistic == pytest.approx(ref.statistic) and r.p_value == pytest.approx(ref.pvalue)
    a, b = np.array(A), np.array(B)
    t = (a.mean() - b.mean()) / math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    assert r.statistic == pytest.approx(t)


def test_mann_whitney_u_counts_pairs():
    r = stats.mann_whitney(A, B)
    u = sum((x > y) + 0.5 * (x == y) for x in A for y in B)
    assert r.statistic == pytest.approx(u)
    assert r.p_value == pytest.approx(st.mannwhitneyu(A, B, alternative="two-sided").pvalue)


def test_ks_statistic_is_the_largest_cdf_gap():
    r = stats.ks(A, B)
    grid = np.sort(np.concatenate([A, B]))
    gap = max(abs(np.mean(np.array(A) <= x) - np.mean(np.array(B) <= x)) for x in grid)
    assert r.statistic == pytest.approx(gap)
    assert r.p_value == pytest.approx(st.ks_2samp(A, B).pvalue)


def test_wilcoxon_on_paired_seeds():
    a, b = [1.0, 2.0, 3.0, 4.0, 5.0], [1.5, 1.0, 3.5, 2.0, 1.0]
    # differences -0.5, 1, -0.5, 2, 4: ranks 1.5, 3, 1.5, 4, 5; negative rank sum 3 is the smaller
    r = stats.wilcoxon(a, b)
    assert r.statistic == pytest.approx(3.0)
    assert r.p_value == pytest.approx(st.wilcoxon(a, b).pvalue)
    assert stats.wilcoxon(a, a).p_value == 1.0
    with pytest.raises(ValueError, match="same shape"):
        stats.wilcoxon(a, b[:4])


def test_effect_sizes_by_hand():
    # means 2 and 4, both sample sds 1: d = -2; g = d * (1 - 3 / (4 * 6 - 9)) = -1.6
    assert stats.cohens_d([1, 2, 3], [3, 4, 5]) == pytest.approx(-2.0)
    assert stats.hedges_g([1, 2, 3], [3, 4, 5]) == pytest.approx(-1.6)
    assert stats.cohens_d([1, 1], [1, 1]) == 0.0


def test_holm_by_hand():
    # sorted 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 = 0.04 -> monotone 0.06
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    np.testing.assert_allclose(stats.holm([0.5, 0.9]), [1.0, 1.0])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        stats.holm([0.2, 1.5])


def test_iqm_is_the_mean_of_the_middle_half():
    assert stats.iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)
    assert stats.iqm([0, 10, 10, 10, 10, 10, 10, 1000]) == pytest.approx(10.0)


def test_bootstrap_interval_covers_and_stratifies():
    rng = np.random.default_rng(1)
    x = rng.normal(85.0, 1.0, size=40)
    low, high = stats.bootstrap_ci(x)
    assert low < x.mean() < high and high - low < 1.5
    assert stats.bootstrap_ci(x) == (low, high)  # seeded
    assert stats.bootstrap_ci([3.0, 3.0, 3.0]) == (3.0, 3.0)
    # (runs, tasks): each column resamples its own runs, so column 0 never sees column 1's values
    grid = np.array([[0.0, 100.0], [1.0, 101.0], [0.5, 100.5]])
    lo0, hi0 = stats.bootstrap_ci(grid, lambda s: s[:, 0].max())
    assert 0.0 <= lo0 <= hi0 <= 1.0
    lo1, hi1 = stats.bootstrap_ci(grid, lambda s: s[:, 1].mean())
    assert 100.0 <= lo1 <= hi1 <= 101.0


def test_non_finite_results_are_refused_with_the_fix():
    with pytest.raises(ValueError, match="only the seeds that have a result"):
        stats.welch([1.0, float("nan")], [1.0, 2.0])
    with pytest.raises(ValueError, match="at least 2"):
        stats.welch([1.0], [1.0, 2.0])


def test_compare_table_corrects_over_the_family():
    res = {"normal": A, "beta": B, "truncated": [85.0, 85.2, 84.7, 85.5, 85.1]}
    t = stats.compare(res, metric="lap_s")
    by = {r["method"]: r for r in t.rows}
    assert by["normal"]["diff"] is None and by["normal"]["welch_p"] is None
    p = [stats.welch(B, A).p_value, stats.welch(res["truncated"], A).p_value]
    np.testing.assert_allclose([by["beta"]["welch_p_holm"], by["truncated"]["welch_p_holm"]], stats.holm(p))
    assert by["beta"]["hedges_g"] == pytest.approx(stats.hedges_g(B, A))
    assert by["beta"]["lap_s mean"] == pytest.approx(np.mean(B))
    md = t.markdown()
    assert md.splitlines()[0].startswith("| method | n | lap_s mean") and "| beta | 6 |" in md
    assert t.csv().splitlines()[0].split(",")[:3] == ["method", "n", "lap_s mean"]
    with pytest.raises(ValueError, match="baseline 'sac'"):
        stats.compare(res, baseline="sac")


def test_plot_curves_draws_a_line_and_band_per_method():
    x = [0, 1000, 2000]
    ax = stats.plot_curves({"beta": (x, [[0, 1, 2], [0, 2, 3]]), "normal": (x, [[0, 1, np.nan], [0, 1, 1]])})
    assert len(ax.lines) == 2 and len(ax.collections) == 2
    assert ax.lines[0].get_ydata()[2] == pytest.approx(2.5)
    assert ax.lines[1].get_ydata()[2] == pytest.approx(1.0)  # the seed without a point is left out there
    with pytest.raises(ValueError, match="3 x values"):
        stats.plot_curves({"beta": (x, [[0, 1]])})


def test_wilson_interval_of_a_rate_hand_computed_and_refusals():
    # 9 of 10, z = 1.96: centre (0.9 + z^2/20) / (1 + z^2/10) = 0.789, half-width 0.193
    assert stats.proportion_ci(9, 10) == pytest.approx((0.5958, 0.9821), abs=1e-4)
    low, high = stats.proportion_ci(26, 30)
    assert 0.70 < low < 26 / 30 < high < 0.95
    assert stats.proportion_ci(0, 3)[0] == 0.0 and stats.proportion_ci(10, 10)[1] == 1.0
    assert stats.proportion_ci(9, 10, confidence=0.5)[0] > stats.proportion_ci(9, 10)[0]  # a narrower interval
    with pytest.raises(ValueError, match="0 <= successes <= trials"):
        stats.proportion_ci(11, 10)
    with pytest.raises(ValueError, match="whole counts"):
        stats.proportion_ci(2.5, 10)
    with pytest.raises(ValueError, match="confidence=1.5"):
        stats.proportion_ci(1, 2, confidence=1.5)
