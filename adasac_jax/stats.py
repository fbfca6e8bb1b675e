"""Statistics over seeds that claim no more than their data: intervals only from 5 seeds up,
paired differences with bootstrap intervals, Welch and Mann-Whitney p-values, Holm's
correction over the comparisons of a table."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MIN_SEEDS = 5
"""Below this many seeds no interval, IQM or probability of improvement is reported."""
NOT_ENOUGH = f"n/a (n < {MIN_SEEDS})"
ALPHA = 0.05
BOOTSTRAP_REPS = 10_000


def finite(values) -> np.ndarray:
    values = np.asarray(values, float)
    return values[np.isfinite(values)]


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A point estimate over seeds and its 95% interval (None below MIN_SEEDS)."""

    value: float
    n: int
    interval: tuple[float, float] | None

    def text(self, scale: float = 1.0, digits: int = 1) -> str:
        if self.n == 0 or math.isnan(self.value):
            return "n/a"
        point = f"{scale * self.value:.{digits}f}"
        if self.interval is None:
            return f"{point} (n = {self.n}, no interval)"
        low, high = (scale * v for v in self.interval)
        return f"{point} [{low:.{digits}f}, {high:.{digits}f}]"


def bootstrap_interval(values: np.ndarray, statistic, reps: int, seed: int) -> tuple[float, float]:
    """95% percentile-bootstrap interval of `statistic` (a function of a 1-D sample)."""
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, values.size, (reps, values.size))
    stats = np.apply_along_axis(statistic, 1, values[draws])
    low, high = np.percentile(stats, [2.5, 97.5])
    return (float(low), float(high))


def mean_estimate(values, reps: int = BOOTSTRAP_REPS, seed: int = 0) -> Estimate:
    """Mean over seeds (NaNs dropped) with a bootstrap interval from MIN_SEEDS seeds up."""
    values = finite(values)
    if values.size == 0:
        return Estimate(math.nan, 0, None)
    interval = None
    if values.size >= MIN_SEEDS:
        interval = bootstrap_interval(values, np.mean, reps, seed)
    return Estimate(float(values.mean()), int(values.size), interval)


def interquartile_mean(values: np.ndarray) -> float:
    """Mean of the middle 50% (scipy's trimmed mean, 25% off each end, as rliable's IQM)."""
    from scipy import stats

    return float(stats.trim_mean(values, 0.25))


def iqm_estimate(values, reps: int = BOOTSTRAP_REPS, seed: int = 0) -> Estimate:
    """IQM over seeds with a bootstrap interval; not reported below MIN_SEEDS (it would be a
    mean of one or two runs)."""
    values = finite(values)
    if values.size < MIN_SEEDS:
        return Estimate(math.nan, int(values.size), None)
    interval = bootstrap_interval(values, interquartile_mean, reps, seed)
    return Estimate(interquartile_mean(values), int(values.size), interval)


def probability_of_improvement(x, y, reps: int = 2_000, seed: int = 0) -> Estimate:
    """P(a run of x scores higher than a run of y; ties count half), bootstrap interval;
    not reported below MIN_SEEDS runs on either side."""
    x, y = finite(x), finite(y)
    n = min(x.size, y.size)
    if n < MIN_SEEDS:
        return Estimate(math.nan, n, None)

    def p_of(a, b):
        return float(((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :])).mean())

    rng = np.random.default_rng(seed)
    draws = [p_of(x[rng.integers(0, x.size, x.size)], y[rng.integers(0, y.size, y.size)])
             for _ in range(reps)]  # fmt: skip
    low, high = np.percentile(draws, [2.5, 97.5])
    return Estimate(p_of(x, y), n, (float(low), float(high)))


@dataclasses.dataclass(frozen=True)
class Comparison:
    """arm minus reference over the seeds both ran (paired by seed: the same seed plays the
    same test layouts), with two-sided p-values and their Holm-corrected versions."""

    arm: str
    reference: str
    n: int
    difference: Estimate
    welch_p: float
    mann_whitney_p: float
    welch_p_holm: float = math.nan
    mann_whitney_p_holm: float = math.nan

    @property
    def verdict(self) -> str:
        """ "higher" / "lower" when the Holm-corrected Welch p-value is below ALPHA and the
        paired interval excludes 0; else "cannot be told apart" (or n/a below MIN_SEEDS)."""
        if self.n < MIN_SEEDS or self.difference.interval is None:
            return NOT_ENOUGH
        low, high = self.difference.interval
        if self.welch_p_holm < ALPHA and (low > 0 or high < 0):
            return "higher" if self.difference.value > 0 else "lower"
        return "cannot be told apart"


def compare(arm: str, reference: str, arm_by_seed: dict, ref_by_seed: dict,
            reps: int = BOOTSTRAP_REPS, seed: int = 0) -> Comparison:  # fmt: skip
    """Paired difference of `arm_by_seed` and `ref_by_seed` ({seed: value}) over common seeds."""
    from scipy import stats

    seeds = sorted(s for s in set(arm_by_seed) & set(ref_by_seed)
                   if np.isfinite(arm_by_seed[s]) and np.isfinite(ref_by_seed[s]))  # fmt: skip
    x = np.array([arm_by_seed[s] for s in seeds], float)
    y = np.array([ref_by_seed[s] for s in seeds], float)
    n = len(seeds)
    if n < 2:
        nan = math.nan
        return Comparison(arm, reference, n, Estimate(nan if n == 0 else float(x[0] - y[0]), n,
                                                      None), nan, nan)  # fmt: skip
    difference = mean_estimate(x - y, reps, seed)
    if np.all(x == y):
        welch, mw = 1.0, 1.0
    else:
        welch = float(stats.ttest_ind(x, y, equal_var=False).pvalue)
        mw = float(stats.mannwhitneyu(x, y, alternative="two-sided").pvalue)
    welch = 1.0 if math.isnan(welch) else welch  # zero variance on both sides, equal means
    return Comparison(arm, reference, n, difference, welch, mw)


def holm(pvalues: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (NaNs stay NaN and are not counted)."""
    p = np.asarray(pvalues, float)
    out = np.full(p.shape, math.nan)
    index = np.nonzero(np.isfinite(p))[0]
    m = index.size
    order = index[np.argsort(p[index], kind="stable")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()


def corrected(comparisons: list[Comparison]) -> list[Comparison]:
    """The comparisons with Holm-corrected p-values over all of them (one table's family)."""
    welch = holm([c.welch_p for c in comparisons])
    mw = holm([c.mann_whitney_p for c in comparisons])
    return [dataclasses.replace(c, welch_p_holm=w, mann_whitney_p_holm=u)
            for c, w, u in zip(comparisons, welch, mw, strict=True)]  # fmt: skip


def quantiles(values, qs=(5, 25, 50, 75, 95)) -> dict[str, float]:
    values = finite(values)
    if values.size == 0:
        return {f"p{q}": math.nan for q in qs}
    return {f"p{q}": float(np.percentile(values, q)) for q in qs}
