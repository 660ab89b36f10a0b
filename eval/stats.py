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
from collections.abc import Mapping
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
    array = np.asarray(values, dtype=float).reshape(-1, 1)
    low, high = bootstrap_mean_intervals(array, confidence, resamples, seed)[0]
    return float(low), float(high)


def bootstrap_mean_intervals(
    matrix: np.ndarray,
    confidence: float = CONFIDENCE,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> np.ndarray:
    """:func:`bootstrap_mean_interval` of each column of a finite ``(n, m)`` matrix, shape ``(m, 2)``.

    Every column is resampled with the same draws (the seeded generator's),
    so the resamples' means of all columns are one product of the draw
    counts with the matrix: a summary's metrics cost about one of them.
    """
    confidence = _check_confidence(confidence)
    if int(resamples) < 1:
        raise ValueError(f"resamples must be >= 1, got {resamples!r}")
    matrix = np.asarray(matrix, dtype=float)
    size, width = matrix.shape
    out = np.full((width, 2), math.nan)
    if size == 0:
        return out
    constant = np.all(matrix == matrix[0], axis=0)  # one value, or all equal: a zero-width interval at it
    out[constant] = matrix[0, constant, None]
    varying = matrix[:, ~constant]
    if varying.shape[1] == 0:
        return out
    means = np.empty((int(resamples), varying.shape[1]))
    for start, counts in _resample_blocks(size, int(resamples), seed):
        # counts[r, i]: how often resample r drew episode i, so the resamples' means are one product
        means[start : start + counts.shape[0]] = counts @ varying / size
    alpha = 0.5 * (1.0 - confidence)
    out[~constant] = np.quantile(means, (alpha, 1.0 - alpha), axis=0).T
    return out


#: Largest block of draw counts kept for reuse (entries): every metric of a suite resamples the same
#: episodes (same seed, same count), so a summary draws them once.
_KEPT_COUNTS = 4_000_000


def _resample_blocks(size: int, resamples: int, seed: int):
    """``(first resample, counts (k, size))`` blocks of the bootstrap's draws, in the generator's order."""
    if size * resamples <= _KEPT_COUNTS:
        return _kept_blocks(size, resamples, seed)
    return _drawn_blocks(size, resamples, seed)


@functools.lru_cache(maxsize=4)
def _kept_blocks(size: int, resamples: int, seed: int) -> tuple[tuple[int, np.ndarray], ...]:
    blocks = tuple(_drawn_blocks(size, resamples, seed))
    for _, counts in blocks:
        counts.flags.writeable = False
    return blocks


def _drawn_blocks(size: int, resamples: int, seed: int):
    rng = np.random.default_rng(seed)
    # resample in blocks so memory stays bounded for thousands of episodes
    block = max(1, 2_000_000 // size)
    for start in range(0, resamples, block):
        rows = min(resamples, start + block) - start
        index = rng.integers(0, size, size=(rows, size))
        index += size * np.arange(rows)[:, None]  # row r's draws, counted in its own slice
        yield start, np.bincount(index.reshape(-1), minlength=rows * size).reshape(rows, size).astype(float)


def _finite(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(finite values, nan mask, inf mask)`` of a per-episode metric."""
    array = np.asarray(values, dtype=float).reshape(-1)
    missing = np.isnan(array)
    infinite = np.isinf(array)
    return array[~(missing | infinite)], missing, infinite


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
    return mean_summaries({"": values}, confidence, resamples)[""]


def mean_summaries(
    columns: Mapping[str, np.ndarray], confidence: float = CONFIDENCE, resamples: int = BOOTSTRAP_RESAMPLES
) -> dict[str, dict[str, Any]]:
    """:func:`mean_summary` of each per-episode metric of ``columns`` (name: values).

    Metrics finite in the same episodes are resampled together
    (:func:`bootstrap_mean_intervals`).
    """
    parts = {name: _finite(values) for name, values in columns.items()}
    kept = {name: (~(missing | infinite), finite) for name, (finite, missing, infinite) in parts.items()}
    intervals = _intervals_by_episodes(kept, confidence, resamples)
    out = {}
    for name, (finite, missing, infinite) in parts.items():
        empty = finite.size == 0
        out[name] = {
            "mean": math.nan if empty else float(finite.mean()),
            "ci_low": float(intervals[name][0]),
            "ci_high": float(intervals[name][1]),
            "median": math.nan if empty else float(np.median(finite)),
            "min": math.nan if empty else float(finite.min()),
            "max": math.nan if empty else float(finite.max()),
            "n": int(finite.size),
            "n_missing": int(missing.sum()),
            "n_infinite": int(infinite.sum()),
            "method": "bootstrap",
        }
    return out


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
    return paired_differences({"": (values, reference)}, confidence, resamples)[""]


def paired_differences(
    pairs: Mapping[str, tuple[np.ndarray, np.ndarray]],
    confidence: float = CONFIDENCE,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> dict[str, dict[str, Any]]:
    """:func:`paired_difference` of each ``name: (values, reference)``; pairs finite in the same episodes are
    resampled together (:func:`bootstrap_mean_intervals`)."""
    kept: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, (values, reference) in pairs.items():
        a = np.asarray(values, dtype=float).reshape(-1)
        b = np.asarray(reference, dtype=float).reshape(-1)
        if a.shape != b.shape:
            raise ValueError(f"values and reference must be aligned, got shapes {a.shape} and {b.shape}")
        keep = np.isfinite(a) & np.isfinite(b)
        kept[name] = (keep, a[keep] - b[keep])
    intervals = _intervals_by_episodes(kept, confidence, resamples)
    out: dict[str, dict[str, Any]] = {}
    for name, (_, difference) in kept.items():
        out[name] = {
            "mean_difference": float(difference.mean()) if difference.size else math.nan,
            "ci_low": float(intervals[name][0]),
            "ci_high": float(intervals[name][1]),
            "n_pairs": int(difference.size),
            "method": "paired-bootstrap",
        }
    return out


def _intervals_by_episodes(
    kept: Mapping[str, tuple[np.ndarray, np.ndarray]], confidence: float, resamples: int
) -> dict[str, np.ndarray]:
    """Bootstrap interval of each ``name: (mask of the episodes kept, their values)``.

    The metrics kept in the same episodes are resampled together, as the
    columns of one matrix (:func:`bootstrap_mean_intervals`).
    """
    groups: dict[bytes, list[str]] = {}
    for name, (mask, _) in kept.items():
        groups.setdefault(mask.tobytes(), []).append(name)
    intervals: dict[str, np.ndarray] = {}
    for names in groups.values():
        matrix = np.column_stack([kept[name][1] for name in names])
        intervals.update(zip(names, bootstrap_mean_intervals(matrix, confidence, resamples)))
    return intervals
