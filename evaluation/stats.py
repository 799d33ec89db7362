"""Rates with 95 % Wilson score intervals (Wilson 1927)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Rate", "wilson", "rate", "balanced_accuracy"]

Z95 = 1.959963984540054


@dataclass(frozen=True)
class Rate:
    """k of n, the rate and its 95 % interval (NaN where n = 0)."""

    k: int
    n: int
    value: float
    lo: float
    hi: float

    def __str__(self) -> str:
        if self.n == 0:
            return "   -   (n=0)"
        return f"{self.value:5.3f} [{self.lo:4.2f},{self.hi:4.2f}] n={self.n}"


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)."""
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def rate(k: int, n: int) -> Rate:
    lo, hi = wilson(k, n)
    return Rate(int(k), int(n), k / n if n else float("nan"), lo, hi)


def balanced_accuracy(tp: int, n_pos: int, tn: int, n_neg: int) -> Rate:
    """Mean of sensitivity and specificity (the one present where a class has one label).

    The interval is the mean of the two Wilson intervals' bounds (the bounds of
    a sum of two independent rates are not exactly this; it is a plain,
    slightly conservative summary). ``k`` and ``n`` are the right and the total.
    """
    parts = [rate(tp, n_pos)] if n_pos else []
    if n_neg:
        parts.append(rate(tn, n_neg))
    if not parts:
        return Rate(0, 0, float("nan"), float("nan"), float("nan"))
    m = len(parts)
    return Rate(tp + tn, n_pos + n_neg, sum(p.value for p in parts) / m,
                sum(p.lo for p in parts) / m, sum(p.hi for p in parts) / m)
