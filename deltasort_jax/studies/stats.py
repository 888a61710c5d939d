"""Statistics of the studies: means with Student-t intervals, paired gains with a
delta-method interval, Wilson intervals of success rates, the Pitman-Morgan test of
equal variances, and a test of a paper's 10-beat mean against our distribution.

Computed once, when a study runs; the report only renders what these wrote.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

LEVEL = 0.95


def t_quantile(df: int, level: float = LEVEL) -> float:
    return float(stats.t.ppf(0.5 + level / 2.0, df)) if df >= 1 else math.nan


def mean_ci(x, level: float = LEVEL) -> dict[str, float]:
    """Mean, SD (ddof 1) and Student-t interval of the mean of a 1-D sample."""
    x = np.asarray(x, dtype=np.float64).ravel()
    n = x.size
    if n == 0:
        return {"n": 0, "mean": math.nan, "sd": math.nan, "lo": math.nan, "hi": math.nan}
    mean = float(x.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "sd": math.nan, "lo": math.nan, "hi": math.nan}
    sd = float(x.std(ddof=1))
    half = t_quantile(n - 1, level) * sd / math.sqrt(n)
    return {"n": n, "mean": mean, "sd": sd, "lo": mean - half, "hi": mean + half}


def ratio_gain(fs, x, level: float = LEVEL) -> dict[str, float]:
    """Gain of X over FS on the same layouts, ``P = 100 (mean(fs) - mean(x)) / mean(fs)``.

    The interval is the paired delta-method (linearisation) interval of the ratio
    ``r = mean(x) / mean(fs)``: ``z_i = (x_i - r fs_i) / mean(fs)``, ``se = sd(z) /
    sqrt(n)``, ``P in 100 (1 - r -+ t se)``; it accounts for the uncertainty of both
    means and their correlation (same layouts).
    """
    fs = np.asarray(fs, dtype=np.float64).ravel()
    x = np.asarray(x, dtype=np.float64).ravel()
    if fs.shape != x.shape:
        raise ValueError(f"paired samples must have the same length, got {fs.size} and {x.size}")
    n = fs.size
    if n == 0:
        return {"n": 0, "gain": math.nan, "lo": math.nan, "hi": math.nan}
    mf = fs.mean()
    r = x.mean() / mf
    gain = 100.0 * (1.0 - r)
    if n < 2:
        return {"n": 1, "gain": float(gain), "lo": math.nan, "hi": math.nan}
    z = (x - r * fs) / mf
    half = t_quantile(n - 1, level) * z.std(ddof=1) / math.sqrt(n)
    return {"n": n, "gain": float(gain), "lo": float(100.0 * (1.0 - r - half)),
            "hi": float(100.0 * (1.0 - r + half))}


def wilson(k: int, n: int, level: float = LEVEL) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n."""
    if n == 0:
        return math.nan, math.nan
    z = float(stats.norm.ppf(0.5 + level / 2.0))
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def paired_sd_ratio(a, b, level: float = LEVEL) -> dict[str, float]:
    """SD(b) / SD(a) for paired samples, with the Pitman-Morgan test of equal variances.

    Pitman-Morgan: var(a) = var(b) iff corr(a + b, a - b) = 0; ``t = r sqrt((n - 2) / (1 - r^2))``
    with n - 2 degrees of freedom. ``p`` is the two-sided p-value.
    """
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    n = a.size
    if n < 3 or a.std() == 0:
        return {"ratio": math.nan, "p": math.nan}
    ratio = float(b.std(ddof=1) / a.std(ddof=1))
    s, d = a + b, a - b
    if s.std() == 0 or d.std() == 0:
        return {"ratio": ratio, "p": math.nan}
    r = float(np.corrcoef(s, d)[0, 1])
    t = r * math.sqrt((n - 2) / max(1.0 - r * r, 1e-300))
    return {"ratio": ratio, "p": float(2 * stats.t.sf(abs(t), n - 2))}


def consistent_with_mean_of(paper_value: float, ours, m: int = 10, level: float = LEVEL):
    """Is a mean of ``m`` draws equal to ``paper_value`` plausible under our distribution?

    Two-sided test of ``paper - mean(ours)`` against its standard error
    ``sd(ours) sqrt(1/m + 1/n)`` with a t quantile at ``m - 1`` degrees of freedom
    (the paper's tables are means over 10 beats). Returns (consistent, z).
    """
    ours = np.asarray(ours, dtype=np.float64).ravel()
    if not math.isfinite(paper_value) or ours.size < 2:
        return None, math.nan
    se = ours.std(ddof=1) * math.sqrt(1.0 / m + 1.0 / ours.size)
    diff = paper_value - ours.mean()
    if se == 0:
        return bool(diff == 0), math.inf if diff else 0.0
    z = diff / se
    return bool(abs(z) <= t_quantile(m - 1, level)), float(z)
