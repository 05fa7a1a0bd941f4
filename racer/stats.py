"""Statistics over training seeds (or episodes): tests, effect sizes, corrections, bootstrap intervals, tables.

    from racer import stats
    stats.welch(a, b)                       # Test(statistic, p_value) of Welch's t-test
    stats.hedges_g(a, b)                    # effect size of a against b
    stats.holm([p1, p2, p3])                # Holm-Bonferroni adjusted p-values
    stats.bootstrap_ci(a, stats.iqm)        # (low, high) of the interquartile mean, 95 %
    stats.proportion_ci(9, 10)              # (low, high) of a rate: 9 races finished of 10, 95 %
    print(stats.compare({"beta": a, "normal": b}).markdown())

Every function takes array-likes of per-seed results (one value per seed, or
``(seeds, tasks)`` for the stratified bootstrap). Tests are two-sided and come
from :mod:`scipy.stats`; NaNs (a seed without a result) are an error, since
dropping them silently would bias the comparison: pass the results you have.
:func:`compare` turns a ``{method: results}`` dict into one
:class:`Comparison` table; :func:`plot_curves` draws learning curves with
bootstrap bands.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

from racer.atomic import csv_text

__all__ = [
    "Comparison", "Test", "bootstrap_ci", "cohens_d", "compare", "hedges_g", "holm", "iqm", "ks", "mann_whitney",
    "plot_curves", "proportion_ci", "welch", "wilcoxon",
]  # fmt: skip


@dataclass(frozen=True)
class Test:
    """A test's statistic and two-sided p-value."""

    statistic: float
    p_value: float


def _values(x, name: str = "results", least: int = 1) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0:
        a = a[None]
    if not np.isfinite(a).all():
        raise ValueError(f"{name} hold non-finite values {a[~np.isfinite(a)].tolist()}: pass only the seeds that have a result")
    if a.shape[0] < least:
        raise ValueError(f"{name} need at least {least} values; got {a.shape[0]}")
    return a


def welch(a, b) -> Test:
    """Welch's t-test (unequal variances) of mean(a) = mean(b); 2+ values each."""
    r = _st.ttest_ind(_values(a, "a", 2), _values(b, "b", 2), equal_var=False)
    return Test(float(r.statistic), float(r.pvalue))


def mann_whitney(a, b) -> Test:
    """Mann-Whitney U test (U of ``a``) of equal distributions, two-sided; exact for small samples without ties."""
    r = _st.mannwhitneyu(_values(a, "a"), _values(b, "b"), alternative="two-sided")
    return Test(float(r.statistic), float(r.pvalue))


def ks(a, b) -> Test:
    """Two-sample Kolmogorov-Smirnov test: the largest gap between the empirical CDFs, and its p-value."""
    r = _st.ks_2samp(_values(a, "a"), _values(b, "b"))
    return Test(float(r.statistic), float(r.pvalue))


def wilcoxon(a, b) -> Test:
    """Wilcoxon signed-rank test on paired results (``a[i]`` and ``b[i]`` share seed i): the smaller rank sum."""
    a, b = _values(a, "a"), _values(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"paired results need the same shape; got {a.shape} and {b.shape}")
    if np.all(a == b):
        return Test(0.0, 1.0)
    r = _st.wilcoxon(a, b)
    return Test(float(r.statistic), float(r.pvalue))


def cohens_d(a, b) -> float:
    """(mean(a) - mean(b)) / pooled standard deviation (sample variances, n - 1); 2+ values each."""
    a, b = _values(a, "a", 2), _values(b, "b", 2)
    na, nb = len(a), len(b)
    pooled = math.sqrt(((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / (na + nb - 2))
    diff = float(a.mean() - b.mean())
    if pooled == 0:
        return 0.0 if diff == 0 else math.copysign(math.inf, diff)
    return diff / pooled


def hedges_g(a, b) -> float:
    """Cohen's d with the small-sample correction ``1 - 3 / (4 (na + nb) - 9)``."""
    n = len(np.atleast_1d(a)) + len(np.atleast_1d(b))
    return cohens_d(a, b) * (1 - 3 / (4 * n - 9))


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values of one family of comparisons (same order as given): the i-th smallest
    times ``m - i``, made monotone, capped at 1. Reject where the adjusted value is below alpha."""
    p = _values(p_values, "p-values")
    if ((p < 0) | (p > 1)).any():
        raise ValueError(f"p-values must lie in [0, 1]; got {p.tolist()}")
    m = len(p)
    order = np.argsort(p)
    adjusted = np.maximum.accumulate(np.minimum(p[order] * (m - np.arange(m)), 1.0))
    out = np.empty(m)
    out[order] = adjusted
    return out


def iqm(x) -> float:
    """The interquartile mean: the mean of the middle 50 % of all values (scipy's ``trim_mean(x, 0.25)``)."""
    return float(_st.trim_mean(_values(x).ravel(), 0.25))


def bootstrap_ci(x, statistic: Callable[[np.ndarray], float] = np.mean, confidence: float = 0.95,
                 n_resamples: int = 2000, seed: int = 0) -> tuple[float, float]:  # fmt: skip
    """Percentile bootstrap interval of ``statistic`` over runs.

    ``x`` is ``(runs,)`` or ``(runs, tasks)``: with tasks (tracks, say) the resampling is stratified, drawing runs
    with replacement within each task's column, and ``statistic`` sees the whole ``(runs, tasks)`` resample (e.g.
    :func:`iqm` over all of it). Seeded, so a table prints the same interval each time.
    """
    a = _values(x)
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1); got {confidence}")
    rng = np.random.default_rng(seed)
    runs = a.shape[0]
    draws = rng.integers(0, runs, size=(n_resamples,) + a.shape)  # an index per cell: columns resample apart
    if a.ndim == 1:
        samples = a[draws]
    else:
        samples = np.take_along_axis(a[None], draws, axis=1)
    values = np.array([statistic(s) for s in samples], dtype=np.float64)
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


@dataclass
class Comparison:
    """One row per method: n, mean, IQM, its bootstrap interval, and against the baseline: the difference of
    means, Hedges' g, Welch's and Mann-Whitney's p-values, and their Holm-corrected values (one family each
    over the non-baseline methods)."""

    rows: list[dict]
    metric: str

    def csv(self) -> str:
        return csv_text(self.rows)

    def markdown(self) -> str:
        cols = list(self.rows[0])
        lines = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
        lines += ["| " + " | ".join(_cell(r[c]) for c in cols) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"


def proportion_ci(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """(low, high) of the Wilson score interval of a rate, ``successes`` of ``trials`` (races finished of races
    run, say): where the rate of the process that gave them lies, at ``confidence``. 9 of 10 gives (0.60, 0.98),
    so ten races cannot tell a 90 % finisher from a 70 % one."""
    if isinstance(successes, bool) or isinstance(trials, bool) or int(successes) != successes or int(trials) != trials:
        raise ValueError(f"proportion_ci({successes!r}, {trials!r}): give whole counts of successes and trials")
    if not 0 <= successes <= trials or trials < 1:
        raise ValueError(f"proportion_ci({successes}, {trials}): give 0 <= successes <= trials and at least one trial")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence={confidence}: give a level in (0, 1), e.g. 0.95")
    ci = _st.binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.3g}" if (abs(v) < 1e-2 and v != 0) else f"{v:.3f}"
    return str(v)


def compare(results: Mapping[str, Sequence[float]], baseline: str | None = None, metric: str = "value",
            confidence: float = 0.95, seed: int = 0) -> Comparison:  # fmt: skip
    """The :class:`Comparison` table of ``{method: per-seed results}`` against ``baseline`` (default: the first
    method). Methods with fewer than two results get their own statistics and empty test columns."""
    if not results:
        raise ValueError("compare needs at least one method's results")
    baseline = next(iter(results)) if baseline is None else baseline
    if baseline not in results:
        raise ValueError(f"baseline {baseline!r} is not among the methods {sorted(results)}")
    base = _values(results[baseline], baseline)
    rows, tested = [], []
    ci = f"{round(confidence * 100)}% CI"
    for name, raw in results.items():
        a = _values(raw, name)
        low, high = bootstrap_ci(a, iqm, confidence, seed=seed)
        row = {"method": name, "n": len(a), f"{metric} mean": float(a.mean()),
               "sd": float(a.std(ddof=1)) if len(a) > 1 else 0.0, "IQM": iqm(a), f"IQM {ci}": f"[{low:.3f}, {high:.3f}]",
               "diff": None, "hedges_g": None, "welch_p": None, "welch_p_holm": None, "mwu_p": None, "mwu_p_holm": None}  # fmt: skip
        if name != baseline:
            row["diff"] = float(a.mean() - base.mean())
            if len(a) > 1 and len(base) > 1:
                row["hedges_g"] = hedges_g(a, base)
                row["welch_p"] = welch(a, base).p_value if np.ptp(np.concatenate([a, base])) > 0 else 1.0
                row["mwu_p"] = mann_whitney(a, base).p_value
                tested.append(row)
        rows.append(row)
    if tested:
        for key in ("welch_p", "mwu_p"):
            for row, adjusted in zip(tested, holm([r[key] for r in tested])):
                row[f"{key}_holm"] = float(adjusted)
    return Comparison(rows, metric)


def plot_curves(curves: Mapping[str, tuple[Sequence[float], Sequence[Sequence[float]]]], ax=None,
                statistic: Callable[[np.ndarray], float] = np.mean, confidence: float = 0.95,
                xlabel: str = "environment steps", ylabel: str = "return", seed: int = 0):  # fmt: skip
    """Learning curves with bootstrap bands: ``{method: (x, values)}``, ``values`` ``(seeds, len(x))`` (NaN where
    a seed has no point yet; such points use the seeds that have one). Draws ``statistic`` over seeds and its
    bootstrap interval at each x on ``ax`` (a new figure when None); returns the axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4))
    for name, (x, values) in curves.items():
        x, v = np.asarray(x, dtype=np.float64), np.atleast_2d(np.asarray(values, dtype=np.float64))
        if v.shape[1] != len(x):
            raise ValueError(f"{name}: values have {v.shape[1]} points per seed for {len(x)} x values")
        centre, low, high = (np.full(len(x), np.nan) for _ in range(3))
        for j in range(len(x)):
            col = v[:, j][np.isfinite(v[:, j])]
            if len(col):
                centre[j] = statistic(col)
                low[j], high[j] = bootstrap_ci(col, statistic, confidence, n_resamples=500, seed=seed)
        (line,) = ax.plot(x, centre, label=f"{name} (n={v.shape[0]})")
        ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend()
    return ax
