"""Statistics over seeds: means, differences, probabilities of improvement and shares, each
with a 95 % confidence interval, for Table 1 (`train.reproduce`).

A sample is one value per seed (a run's nominal reward in a case, or its mean over the cases;
whether it crashed), so every interval here is over seeds: it says how far the figure could
move with other seeds of the same training, not how noisy one policy's episodes are.

Everything is `scipy.stats`:

- `mean_ci`, `difference_ci`: `scipy.stats.bootstrap`, BCa (bias-corrected and accelerated)
  by default. Why BCa and not the percentile interval: the returns over seeds are bimodal and
  skewed (a run ends good, ~3, or crashes, -1 to -4) and have ties (the nominal episode is
  deterministic, so seeds whose policies act alike give the same return). In a simulation of
  such samples (a 30 % mode at -3 beside a 70 % mode at 2.8, 300 repeats of 2,000 resamples)
  the percentile interval of the mean covered the true mean 86 / 92 / 93 % of the time at
  10 / 20 / 30 seeds, BCa 97 / 95 / 96 %; for a normal sample both were within the
  simulation's noise of each other. Neither is trustworthy at 5 seeds (~78 % for both; a
  t-interval 87 %): five seeds cannot carry a claim whatever the interval.
  BCa is undefined when the sample is constant (its acceleration is 0 / 0); such samples get
  [v, v] directly (no resampling, no warning), and where BCa still degenerates (a warning or a
  NaN bound) the percentile interval is used instead; `Interval.method` says which.
- `probability_of_improvement`: the statistic from `scipy.stats.mannwhitneyu` (U / (n m)),
  its interval the percentile bootstrap (as rliable's): the statistic is bounded in [0, 1] and
  mostly ties at 0 or 1 when the samples barely overlap, where BCa's bias correction is
  infinite (its NaN rate was 6 % at 5 seeds per side); the percentile interval covered 95-96 %
  at 10-30 seeds in the same simulation. Where the samples do not overlap at all every
  resample gives 1 (or 0) and the interval is [1, 1]: read it as "no overlap among these
  seeds", not as certainty (with 5 seeds per side that happens by chance more often than with
  20).
- `proportion_ci`: `scipy.stats.binomtest(...).proportion_ci`, Wilson score by default: its
  coverage is close to nominal on average and, unlike the normal (Wald) interval, it does not
  collapse to [0, 0] when no seed crashes (0 of 20: [0, 16.1 %]). Clopper-Pearson
  (`method="exact"`, coverage >= 95 % for every true rate, so wider: 0 of 20: [0, 16.8 %]) is
  there for a claim that must hold at the stated level whatever the rate.

The resamples are few (`N_RESAMPLES` = 2,000: a bound's standard deviation over generator
seeds is then 1-4 % of the interval's width, measured at 5 and 20 seeds) so that the whole
Table 1 (10 cases x 2 scenarios, the effects, the aggregate) takes well under a second. Every
bootstrap draws from `numpy.random.default_rng(seed)`: the same data and seed give the same
interval (every call with the default seed resamples the same indices for samples of the
same sizes, which correlates the Monte-Carlo error across cases but biases none).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Sequence

import numpy as np
import scipy.stats

N_RESAMPLES = 2000
CONFIDENCE = 0.95
SEED = 0

__all__ = ["CONFIDENCE", "N_RESAMPLES", "SEED", "Interval", "difference_ci", "mean_ci",
           "probability_of_improvement", "proportion_ci"]


@dataclasses.dataclass(frozen=True)
class Interval:
    """A point estimate and its confidence interval.

    Attributes:
        estimate: the statistic on the data.
        low, high: the interval's bounds; NaN where it is undefined (a sample of one seed).
        method: how the bounds were found: "BCa" or "percentile" (bootstrap), "constant"
            (every sample constant: [estimate, estimate] with no resampling), "wilson" or
            "exact" (binomial), "undefined" (fewer than 2 values in a sample).
    """

    estimate: float
    low: float
    high: float
    method: str

    def side(self, reference: float = 0.0) -> int:
        """+1 if the whole interval lies above `reference`, -1 if below, 0 if it contains it
        (or is undefined)."""
        if self.low > reference:
            return 1
        if self.high < reference:
            return -1
        return 0

    def as_dict(self, prefix: str = "", scale: float = 1.0) -> dict[str, float | str]:
        """{prefix: estimate, prefix_ci_low, prefix_ci_high} (times `scale`), for CSV/JSON."""
        return {prefix: scale * self.estimate, f"{prefix}_ci_low": scale * self.low,
                f"{prefix}_ci_high": scale * self.high}


def _sample(values, name: str) -> np.ndarray:
    sample = np.asarray(values, np.float64)
    if sample.ndim != 1 or sample.size == 0:
        raise ValueError(f"{name}: a non-empty 1-D sample (one value per seed), got shape "
                         f"{sample.shape}")
    if not np.all(np.isfinite(sample)):
        raise ValueError(f"{name}: non-finite values")
    return sample


def _bootstrap(samples: Sequence[np.ndarray], statistic: Callable, estimate: float, *,
               confidence: float, n_resamples: int, seed: int | None,
               method: str) -> Interval:
    """`scipy.stats.bootstrap` of independent samples, with the degenerate cases handled."""
    if min(s.size for s in samples) < 2:
        return Interval(estimate, math.nan, math.nan, "undefined")
    if all(np.ptp(s) == 0 for s in samples):
        return Interval(estimate, estimate, estimate, "constant")

    def run(m: str):
        result = scipy.stats.bootstrap(
            tuple(samples), statistic, n_resamples=n_resamples, vectorized=True,
            paired=False, confidence_level=confidence, method=m,
            rng=np.random.default_rng(seed))
        return float(result.confidence_interval.low), float(result.confidence_interval.high)

    if method == "BCa":
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            low, high = run("BCa")
        if not caught and math.isfinite(low) and math.isfinite(high):
            return Interval(estimate, low, high, "BCa")
        method = "percentile"  # BCa degenerate (e.g. ties everywhere): fall back
    low, high = run(method)
    return Interval(estimate, low, high, method)


def _mean(x, axis=-1):
    return np.mean(x, axis=axis)


def _difference(x, y, axis=-1):
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def _probability_of_improvement(x, y, axis=-1):
    u = scipy.stats.mannwhitneyu(x, y, axis=axis, method="asymptotic").statistic
    return u / (x.shape[axis] * y.shape[axis])


def mean_ci(values, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
            seed: int | None = SEED, method: str = "BCa") -> Interval:
    """The mean over seeds and its bootstrap confidence interval.

    Args:
        values: (n,) one value per seed (e.g. each seed's nominal reward in one case).
        confidence: the interval's level.
        n_resamples: bootstrap resamples.
        seed: seed of the resampling (`numpy.random.default_rng`); None: fresh entropy.
        method: "BCa" (default; falls back to "percentile" where BCa degenerates) or any
            other `scipy.stats.bootstrap` method.

    Returns:
        Interval(mean, low, high, method); [v, v] for a constant sample, NaN bounds for n = 1.
    """
    x = _sample(values, "values")
    estimate = float(x[0]) if np.ptp(x) == 0 else float(np.mean(x))
    return _bootstrap([x], _mean, estimate, confidence=confidence, n_resamples=n_resamples,
                      seed=seed, method=method)


def difference_ci(a, b, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                  seed: int | None = SEED, method: str = "BCa") -> Interval:
    """mean(a) - mean(b) for two independent samples of seeds, and its bootstrap interval.

    Each sample is resampled on its own (`scipy.stats.bootstrap(..., paired=False)`), as for
    runs trained independently (with-sharing runs minus without-sharing runs); the samples'
    sizes may differ.

    Args:
        a: (n,) one value per seed, e.g. with sharing.
        b: (m,) one value per seed, e.g. without sharing.
        confidence, n_resamples, seed, method: as `mean_ci`.

    Returns:
        Interval(mean(a) - mean(b), low, high, method): [d, d] if both samples are constant,
        NaN bounds if either has one value.
    """
    x, y = _sample(a, "a"), _sample(b, "b")
    estimate = float(_difference(x, y))
    return _bootstrap([x, y], _difference, estimate, confidence=confidence,
                      n_resamples=n_resamples, seed=seed, method=method)


def probability_of_improvement(a, b, confidence: float = CONFIDENCE,
                               n_resamples: int = N_RESAMPLES, seed: int | None = SEED,
                               method: str = "percentile") -> Interval:
    """P(X > Y) + P(X = Y) / 2 for X drawn from a and Y from b, and its bootstrap interval.

    rliable's probability of improvement (Agarwal et al., "Deep RL at the Edge of the
    Statistical Precipice", NeurIPS 2021): the Mann-Whitney U statistic of a against b over
    n m, i.e. the share of the n m pairs (x, y) with x > y, ties counting one half
    (`scipy.stats.mannwhitneyu(a, b).statistic / (n m)`). 0.5: neither tends to be larger;
    1: every value of a exceeds every value of b. It reads "how often a seed of a beats a seed
    of b", not by how much (that is `difference_ci`).

    Args:
        a: (n,) one value per seed, e.g. with sharing.
        b: (m,) one value per seed, e.g. without sharing.
        confidence, n_resamples, seed: as `mean_ci`.
        method: "percentile" (default; see the module's docstring) or another
            `scipy.stats.bootstrap` method.

    Returns:
        Interval(probability, low, high, method), the samples resampled independently.
    """
    x, y = _sample(a, "a"), _sample(b, "b")
    estimate = float(_probability_of_improvement(x, y))
    return _bootstrap([x, y], _probability_of_improvement, estimate, confidence=confidence,
                      n_resamples=n_resamples, seed=seed, method=method)


def proportion_ci(successes: int, n: int, confidence: float = CONFIDENCE,
                  method: str = "wilson") -> Interval:
    """A share of seeds (e.g. those whose policy crashes in a case) and its binomial interval.

    Args:
        successes: how many of the n seeds (0 <= successes <= n).
        n: seeds, >= 1.
        confidence: the interval's level.
        method: "wilson" (default, Wilson score) or "exact" (Clopper-Pearson) or "wilsoncc",
            as `scipy.stats.binomtest(...).proportion_ci`.

    Returns:
        Interval(successes / n, low, high, method), bounds in [0, 1].
    """
    k, m = int(successes), int(n)
    if k != successes or m != n or m < 1 or not 0 <= k <= m:
        raise ValueError(f"need integers 0 <= successes <= n, n >= 1; got {successes}, {n}")
    ci = scipy.stats.binomtest(k, m).proportion_ci(confidence_level=confidence, method=method)
    return Interval(k / m, float(ci.low), float(ci.high), method)
