"""The numpy floor of issue 19: what one loop costs with nothing but numpy.

Per loop: read its CSV (``numpy.loadtxt``), a squared bicoherence of PV
(direct FFT estimator over segments, as in Choudhury et al. 2004, eq. 3.9 of the
thesis) and a least-squares conic fit of PV against OP (Fitzgibbon-style
algebraic fit, the smallest singular vector of the design matrix). The benches
print the product's cost as a multiple of this floor, measured in the same run
on the same files, so that the machine's load cancels out of the ratio.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Iterable

import numpy as np

__all__ = ["floor_loop", "floor_seconds", "bicoherence2", "conic_fit"]


def bicoherence2(x: np.ndarray, nfft: int = 128) -> np.ndarray:
    """Squared bicoherence b^2(f1, f2) on the principal triangle's square, segments of ``nfft``."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    k = x.size // nfft
    seg = x[: k * nfft].reshape(k, nfft)
    seg = (seg - seg.mean(axis=1, keepdims=True)) * np.hanning(nfft)
    X = np.fft.rfft(seg, axis=1)[:, : nfft // 4]
    m = X.shape[1]
    i = np.arange(m)
    s = i[:, None] + i[None, :]
    X12 = X[:, :, None] * X[:, None, :]
    X3 = np.fft.rfft(seg, axis=1)[:, s]
    B = np.abs((X12 * np.conj(X3)).sum(axis=0)) ** 2
    den = (np.abs(X12) ** 2).sum(axis=0) * (np.abs(X3) ** 2).sum(axis=0)
    return B / np.where(den > 0, den, np.inf)


def conic_fit(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Algebraic conic a x^2 + b xy + c y^2 + d x + e y + f = 0, unit-norm (least squares)."""
    x = (x - x.mean()) / (x.std() or 1.0)
    y = (y - y.mean()) / (y.std() or 1.0)
    D = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    return np.linalg.svd(D, full_matrices=False)[2][-1]


def floor_loop(path: pathlib.Path | str) -> float:
    """The floor's work on one wide CSV (t, sp, pv, op[, mv]); returns a checksum."""
    a = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(2, 3))
    pv, op = a[:, 0], a[:, 1]
    return float(bicoherence2(pv).max() + conic_fit(op, pv)[0])


def floor_seconds(paths: Iterable[pathlib.Path | str]) -> float:
    """Wall seconds of the floor over ``paths``, one core, in this process."""
    t = time.perf_counter()
    for p in paths:
        floor_loop(p)
    return time.perf_counter() - t
