"""Statistics of the benchmark tables: seeded bootstrap intervals and paired tests.

* :func:`bootstrap_mean`: the mean of per-episode values with a percentile-bootstrap interval
  (resampling episodes with replacement, ``numpy.random.default_rng(seed)``, so the same values
  always give the same interval).
* :func:`proportion_interval`: a rate of events (late cycles) with its Clopper-Pearson
  (exact binomial) interval.
* :func:`paired_test`: two planners on the same episodes (paired by episode key): the mean
  difference, how many episodes each was lower on, and the two-sided Wilcoxon signed-rank test
  of the differences (``scipy.stats.wilcoxon``; zero differences dropped; the exact null
  distribution when no two nonzero differences tie in size and at most 50 remain, the normal
  approximation with tie correction otherwise, chosen here so the p-value does not depend on
  scipy's default).
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "Interval",
    "PairedTest",
    "bootstrap_mean",
    "bootstrap_median",
    "paired_test",
    "proportion_interval",
]

BOOTSTRAP_RESAMPLES = 10_000
"""Bootstrap resamples per interval."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Interval:
    """A mean with its bootstrap interval.

    Attributes
    ----------
    mean : float
        Mean of the values.
    low, high : float
        Percentile-bootstrap interval of the mean at ``level``.
    count : int
        Number of values.
    level : float
        Coverage of the interval, e.g. 0.95.
    """

    mean: float
    low: float
    high: float
    count: int
    level: float


def _finite(values: Iterable[float | None]) -> np.ndarray:
    data = np.array([v for v in values if v is not None], dtype=np.float64)
    return data[np.isfinite(data)]


def proportion_interval(events: int, trials: int, *, level: float = 0.95) -> Interval:
    """``events / trials`` with its Clopper-Pearson interval (exact, conservative).

    ``Interval.mean`` holds the observed proportion; with no events the low end is 0 and the
    high end ``1 - ((1 - level) / 2) ** (1 / trials)``.
    """
    from scipy.stats import beta

    if trials < 1 or not 0 <= events <= trials:
        raise ValueError(f"expected 0 <= events <= trials, trials >= 1; got {events}/{trials}")
    tail = (1.0 - level) / 2.0
    low = 0.0 if events == 0 else float(beta.ppf(tail, events, trials - events + 1))
    high = 1.0 if events == trials else float(beta.ppf(1.0 - tail, events + 1, trials - events))
    return Interval(mean=events / trials, low=low, high=high, count=trials, level=level)


def bootstrap_mean(
    values: Iterable[float | None],
    *,
    level: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> Interval | None:
    """Mean and percentile-bootstrap interval of ``values`` (None and non-finite dropped).

    Returns None when no value is left.
    """
    return _bootstrap(values, np.mean, level=level, resamples=resamples, seed=seed)


def bootstrap_median(
    values: Iterable[float | None],
    *,
    level: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> Interval | None:
    """Median and percentile-bootstrap interval of ``values`` (``Interval.mean`` holds the median).

    Returns None when no value is left.
    """
    return _bootstrap(values, np.median, level=level, resamples=resamples, seed=seed)


def _bootstrap(
    values: Iterable[float | None], statistic, *, level: float, resamples: int, seed: int
) -> Interval | None:
    data = _finite(values)
    if data.size == 0:
        return None
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, data.size, size=(resamples, data.size))
    estimates = statistic(data[draws], axis=1)
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(estimates, [tail, 1.0 - tail])
    return Interval(
        mean=float(statistic(data)), low=float(low), high=float(high), count=int(data.size),
        level=level,
    )  # fmt: skip


@dataclass(frozen=True, slots=True, kw_only=True)
class PairedTest:
    """A paired comparison of planner A with planner B on the same episodes.

    Attributes
    ----------
    pairs : int
        Episodes both ran (with a value for both).
    mean_difference : float
        Mean of A - B over the pairs.
    lower, higher, ties : int
        Episodes on which A was below, above, equal to B.
    p_value : float or None
        Two-sided Wilcoxon signed-rank p-value; None when every pair ties.
    method : str
        ``"exact"`` or ``"approx"`` (see the module docstring), ``""`` without a test.
    """

    pairs: int
    mean_difference: float
    lower: int
    higher: int
    ties: int
    p_value: float | None
    method: str


def paired_test(
    a: Mapping[Hashable, float | None], b: Mapping[Hashable, float | None]
) -> PairedTest | None:
    """Compare per-episode values of A and B (keyed by episode); None without a common pair."""
    from scipy import stats

    keys = [k for k in a if k in b and a[k] is not None and b[k] is not None]
    if not keys:
        return None
    difference = np.array([float(a[k]) - float(b[k]) for k in keys])
    nonzero = difference[difference != 0.0]
    p_value, method = None, ""
    if nonzero.size:
        ties = np.unique(np.abs(nonzero)).size < nonzero.size
        method = "approx" if ties or nonzero.size > 50 else "exact"
        result = stats.wilcoxon(nonzero, zero_method="wilcox", method=method)
        p_value = float(result.pvalue)
    return PairedTest(
        pairs=len(keys),
        mean_difference=float(difference.mean()),
        lower=int((difference < 0).sum()),
        higher=int((difference > 0).sum()),
        ties=int((difference == 0).sum()),
        p_value=p_value,
        method=method,
    )
