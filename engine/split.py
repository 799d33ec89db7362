"""The one split of a loop record into fit, validation and test parts.

CONTRACT section 4: nothing is fitted, detected or chosen on the held-out
part. :func:`make_split` is the one rule, :class:`Split` its result;
``engine.diagnose`` makes it once per loop and passes it to everything that
fits a model or chooses between models (the Hammerstein identification, the
model check, the compensation advice's fallback identification).

Public
------
Split       -- index ranges of the fit, validation and test parts of n samples
make_split  -- the rule: first 70 % fit + validation (validation its last quarter), last 30 % test
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.errors import InputError, InsufficientData

__all__ = ["Split", "make_split"]

#: Share of the record that is fitted on and validated on (CONTRACT section 4: 70 %).
TRAIN_FRACTION = 0.7

#: Share of that first part that is the validation part (its last quarter).
VALIDATION_FRACTION = 0.25


@dataclass(frozen=True)
class Split:
    """Index ranges of the fit, validation and test parts of a record of ``n`` samples.

    The parts are contiguous and in time order: fit ``[0, fit_stop)``,
    validation ``[fit_stop, validation_stop)``, test ``[validation_stop, n)``.

    Attributes
    ----------
    n : int
        Samples of the record.
    fit_stop, validation_stop : int
        Ends (exclusive) of the fit and validation parts.

    Notes
    -----
    What may use which part (CONTRACT section 4):

    - fit: every estimated parameter (S, J, the process, the lattice, the
      archive kind, the period, a disturbance's frequency);
    - validation: every choice between fitted models (which cause, the
      ``min_gain`` gate, the information criterion, a model order);
    - test: the reported NRMSE and gain, and nothing else.
    """

    n: int
    fit_stop: int
    validation_stop: int

    def __post_init__(self) -> None:
        if not 0 < self.fit_stop < self.validation_stop < self.n:
            raise InputError(
                "a split needs 0 < fit_stop < validation_stop < n, got "
                f"fit_stop={self.fit_stop}, validation_stop={self.validation_stop}, n={self.n}")

    @property
    def fit(self) -> slice:
        """The fit part's index range."""
        return slice(0, self.fit_stop)

    @property
    def validation(self) -> slice:
        """The validation part's index range."""
        return slice(self.fit_stop, self.validation_stop)

    @property
    def test(self) -> slice:
        """The test (held-out) part's index range."""
        return slice(self.validation_stop, self.n)

    @property
    def train(self) -> slice:
        """Fit and validation together: the first 70 %, all that is not test."""
        return slice(0, self.validation_stop)

    def _check(self, x: np.ndarray) -> np.ndarray:
        a = np.asarray(x)
        if a.shape[-1] != self.n:
            raise InputError(f"the split is over {self.n} samples, the array has {a.shape[-1]}")
        return a

    def fit_of(self, x: np.ndarray) -> np.ndarray:
        """``x``'s fit part (the last axis is time)."""
        return self._check(x)[..., self.fit]

    def validation_of(self, x: np.ndarray) -> np.ndarray:
        """``x``'s validation part."""
        return self._check(x)[..., self.validation]

    def test_of(self, x: np.ndarray) -> np.ndarray:
        """``x``'s test part."""
        return self._check(x)[..., self.test]

    def train_of(self, x: np.ndarray) -> np.ndarray:
        """``x`` without its test part."""
        return self._check(x)[..., self.train]

    def decimated(self, q: int) -> Split:
        """The same split on every ``q``-th sample (``x[::q]``).

        Decimated sample i is sample ``i q`` and stays in that sample's part,
        so nothing of the test part enters the fit part by decimation.
        """
        if q < 1:
            raise InputError(f"decimation factor must be >= 1, got {q!r}")
        return Split(n=math.ceil(self.n / q), fit_stop=math.ceil(self.fit_stop / q),
                     validation_stop=math.ceil(self.validation_stop / q))


def make_split(n: int, *, train_fraction: float = TRAIN_FRACTION,
               validation_fraction: float = VALIDATION_FRACTION) -> Split:
    """The split of a record of ``n`` samples (the one rule of the project).

    Parameters
    ----------
    n : int
        Samples of the record.
    train_fraction : float
        Share that is fit + validation (0.7, CONTRACT section 4); the rest,
        the end of the record, is the test part.
    validation_fraction : float
        Share of the first part that is validation: its last
        ``validation_fraction`` (0.25: 17.5 % of the record; the fit part is
        the first 52.5 %).

    Returns
    -------
    Split

    Notes
    -----
    A **fixed** validation part, not a blocked cross-validation: the parts
    must stay in time order (a simulation started on the fit part runs on
    into the validation and test parts, so a model is always judged on what it
    forecasts), and every candidate the model check weighs costs a refit, so
    k folds would cost k times the check. A quarter of the 70 % keeps the fit
    part at half the record (tens of cycles on an oscillating loop) and the
    validation part at several cycles for the gates.

    Examples
    --------
    >>> s = make_split(1000)
    >>> (s.fit_stop, s.validation_stop, s.n)
    (525, 700, 1000)
    """
    if not 0.0 < train_fraction < 1.0:
        raise InputError(f"train_fraction must be in (0, 1), got {train_fraction!r}")
    if not 0.0 < validation_fraction < 1.0:
        raise InputError(f"validation_fraction must be in (0, 1), got {validation_fraction!r}")
    n = int(n)
    validation_stop = int(round(train_fraction * n))
    fit_stop = int(round((1.0 - validation_fraction) * validation_stop))
    if not 0 < fit_stop < validation_stop < n:
        raise InsufficientData(f"a record of {n} samples is too short to split into fit, validation and test parts")
    return Split(n=n, fit_stop=fit_stop, validation_stop=validation_stop)
