"""Confidence intervals for per-episode metrics: Wilson for rates, bootstrap for the rest.

Every function takes plain arrays of per-episode values, so the statistics
know nothing of policies, envs or metrics.  Intervals are two-sided at level
``confidence`` (0.95 by default).  Bootstrap resampling uses a seeded
generator, so a summary computed twice from the same episodes is identical.

Non-finite values (``nan`` for "not defined in this episode", e.g. the time to
goal of a failed episode) are dropped before a mean is taken; the returned
``n`` counts the values that entered.  ``inf`` (an exactly singular Jacobian)
is kept out of the mean as well and counted in ``n_infinite``, because a
single infinite sample would make mean and interval meaningless.
"""

from __future__ import annotations

import functools
import math
from statistics import NormalDist
from typing import Any

import numpy as np

#: Default two-sided confidence level of every interval.
CONFIDENCE = 0.95
#: Bootstrap resamples per interval.
BOOTSTRAP_RESAMPLES = 2000
#: Seed of the bootstrap generator (intervals are reproducible).
BOOTSTRAP_SEED = 20140601


def _check_confidence(confidence: float) -> float:
    confidence = float(confidence)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    return confidence


def normal_quantile(confidence: float) -> float:
    """Two-sided standard-normal quantile ``z`` with ``P(|Z| <= z) = confidence``."""
    confidence = _check_confidence(confidence)
    return NormalDist().inv_cdf(0.5 + 0.5 * confidence)


def wilson_interval(successes: int, trials: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    Parameters
    ----------
    successes, trials:
        Counts, ``0 <= successes <= trials``.  ``trials == 0`` gives ``(nan, nan)``.
    confidence:
        Two-sided level in ``(0, 1)``.

    Returns
    -------
    (low, high) : tuple of float
        Bounds in ``[0, 1]``.
    """
    successes, trials = int(successes), int(trials)
    if trials < 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials, got successes={successes!r}, trials={trials!r}")
    if trials == 0:
        return math.nan, math.nan
    z = normal_quantile(confidence)
    p = successes / trials
    z2n = z * z / trials
    centre = (p + 0.5 * z2n) / (1.0 + z2n)
    half = z * math.sqrt(p * (1.0 - p) / trials + 0.25 * z2n / trials) / (1.0 + z2n)
    # the exact edges: at p = 0 (p = 1) the lower (upper) bound is 0 (1)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def rate_summary(values: np.ndarray, confidence: float = CONFIDENCE) -> dict[str, Any]:
    """Rate of a boolean per-episode outcome with its Wilson interval.

    Parameters
    ----------
    values:
        Shape ``(episodes,)``; truthy means the outcome occurred.

    Returns
    -------
    dict
        ``value`` (the rate), ``ci_low``, ``ci_high``, ``successes``, ``n``,
        ``method = "wilson"``.
    """
    array = np.asarray(values, dtype=bool).reshape(-1)
    n, k = int(array.size), int(array.sum())
    low, high = wilson_interval(k, n, confidence)
    return {
        "value": k / n if n else math.nan,
        "ci_low": low,
        "ci_high": high,
        "successes": k,
        "n": n,
        "method": "wilson",
    }


def bootstrap_mean_interval(
    values: np.ndarray,
    confidence: float = CONFIDENCE,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of finite ``values``, shape ``(n,)``.

    One value gives a zero-width interval at it; none gives ``(nan, nan)``.
    """
    confidence = _check_confidence(confidence)
    if int(resamples) < 1:
        raise ValueError(f"resamples must be >= 1, got {resamples!r}")
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.size == 0:
        return math.nan, math.nan
    if array.size == 1 or np.all(array == array[0]):
        return float(array[0]), float(array[0])
    means = np.empty(int(resamples))
    for start, index in _resample_blocks(array.size, int(resamples), seed):
        means[start : start + index.shape[0]] = array[index].mean(axis=1)
    alpha = 0.5 * (1.0 - confidence)
    low, high = np.quantile(means, (alpha, 1.0 - alpha))
    return float(low), float(high)


#: Largest resample-index matrix kept for reuse (entries): every metric of a suite resamples the same
#: episode indices (same seed, same count), so a summary draws them once.
_KEPT_INDICES = 4_000_000


def _resample_blocks(size: int, resamples: int, seed: int):
    """``(first resample, indices (k, size))`` blocks of the bootstrap's draws, in the generator's order."""
    if size * resamples <= _KEPT_INDICES:
        return _kept_blocks(size, resamples, seed)
    return _drawn_blocks(size, resamples, seed)


@functools.lru_cache(maxsize=4)
def _kept_blocks(size: int, resamples: int, seed: int) -> tuple[tuple[int, np.ndarray], ...]:
    blocks = tuple(_drawn_blocks(size, resamples, seed))
    for _, index in blocks:
        index.flags.writeable = False
    return blocks


def _drawn_blocks(size: int, resamples: int, seed: int):
    rng = np.random.default_rng(seed)
    # resample in blocks so memory stays bounded for thousands of episodes
    block = max(1, 2_000_000 // size)
    for start in range(0, resamples, block):
        stop = min(resamples, start + block)
        yield start, rng.integers(0, size, size=(stop - start, size))


def mean_summary(
    values: np.ndarray, confidence: float = CONFIDENCE, resamples: int = BOOTSTRAP_RESAMPLES
) -> dict[str, Any]:
    """Mean of a per-episode metric with a bootstrap interval.

    Returns
    -------
    dict
        ``mean``, ``ci_low``, ``ci_high``, ``median``, ``min``, ``max`` (over
        finite values), ``n`` (finite values), ``n_missing`` (``nan``),
        ``n_infinite`` and ``method = "bootstrap"``.
    """
    array = np.asarray(values, dtype=float).reshape(-1)
    missing = np.isnan(array)
    infinite = np.isinf(array)
    finite = array[~(missing | infinite)]
    low, high = bootstrap_mean_interval(finite, confidence, resamples)
    empty = finite.size == 0
    return {
        "mean": math.nan if empty else float(finite.mean()),
        "ci_low": low,
        "ci_high": high,
        "median": math.nan if empty else float(np.median(finite)),
        "min": math.nan if empty else float(finite.min()),
        "max": math.nan if empty else float(finite.max()),
        "n": int(finite.size),
        "n_missing": int(missing.sum()),
        "n_infinite": int(infinite.sum()),
        "method": "bootstrap",
    }


def paired_difference(
    values: np.ndarray,
    reference: np.ndarray,
    confidence: float = CONFIDENCE,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> dict[str, Any]:
    """Mean of ``values - reference`` over episodes where both are finite, with a bootstrap interval.

    Parameters
    ----------
    values, reference:
        Shape ``(episodes,)``, aligned: entry ``i`` of both comes from the same
        initial condition.  Booleans are compared as 0/1.

    Returns
    -------
    dict
        ``mean_difference``, ``ci_low``, ``ci_high``, ``n_pairs``,
        ``method = "paired-bootstrap"``.
    """
    a = np.asarray(values, dtype=float).reshape(-1)
    b = np.asarray(reference, dtype=float).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"values and reference must be aligned, got shapes {a.shape} and {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    difference = a[keep] - b[keep]
    low, high = bootstrap_mean_interval(difference, confidence, resamples)
    return {
        "mean_difference": float(difference.mean()) if difference.size else math.nan,
        "ci_low": low,
        "ci_high": high,
        "n_pairs": int(difference.size),
        "method": "paired-bootstrap",
    }
