"""The loop record the whole engine works on."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from engine.errors import InputError, InsufficientData

__all__ = ["IngestFlags", "Loop", "LOOP_TYPES", "MIN_SAMPLES"]

#: Loop types a user may declare; they select priors (e.g. integrating for level).
LOOP_TYPES = ("flow", "level", "pressure", "temperature", "other")

#: Fewer samples than this cannot carry even one stick-slip episode.
MIN_SAMPLES = 50


def _as_series(name: str, x: npt.ArrayLike, n: int | None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise InputError(f"{name} must be 1-D, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise InputError(f"{name} must have {n} samples like pv, got {a.shape[0]}")
    a = a.copy()
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class IngestFlags:
    """What the reader did to a record, as flags the engine acts on.

    ``Loop.notes`` keeps the reader's sentences for the report; the engine
    reads these flags and never parses the sentences.

    Attributes
    ----------
    resampled_from_irregular : bool
        The time stamps were irregular (or off the requested grid) and the
        samples were interpolated onto a uniform grid: straight segments may
        be the reader's interpolation, not the archive's.
    """

    resampled_from_irregular: bool = False


@dataclass(frozen=True)
class Loop:
    """One control loop's data on a uniform time grid.

    Parameters
    ----------
    pv, op : array_like
        Process variable and controller output, 1-D, same length. NaN marks a
        missing sample (a gap); the analyses treat NaN runs as gaps.
    sp : array_like or None
        Setpoint; ``None`` when the historian has none (PV is then analysed
        about its mean).
    mv : array_like or None
        Measured valve position (% of span), when available.
    ts : float
        Sampling time in seconds (> 0).
    name : str
        Tag or file stem, used in messages.
    loop_type : str
        One of :data:`LOOP_TYPES`.
    t0 : float
        Time of the first sample, seconds (only used for display).
    notes : tuple of str
        The reader's sentences on what it did to the record (shown in the report).
    ingest : IngestFlags
        The same as flags, which the engine reads.
    """

    pv: np.ndarray
    op: np.ndarray
    sp: np.ndarray | None = None
    mv: np.ndarray | None = None
    ts: float = 1.0
    name: str = "loop"
    loop_type: str = "other"
    t0: float = 0.0
    notes: tuple[str, ...] = field(default=())
    ingest: IngestFlags = field(default_factory=IngestFlags)

    def __post_init__(self) -> None:
        pv = _as_series("pv", self.pv, None)
        n = pv.shape[0]
        object.__setattr__(self, "pv", pv)
        object.__setattr__(self, "op", _as_series("op", self.op, n))
        if self.sp is not None:
            object.__setattr__(self, "sp", _as_series("sp", self.sp, n))
        if self.mv is not None:
            object.__setattr__(self, "mv", _as_series("mv", self.mv, n))
        if not (np.isfinite(self.ts) and self.ts > 0):
            raise InputError(f"ts must be a positive number of seconds, got {self.ts!r}")
        if self.loop_type not in LOOP_TYPES:
            raise InputError(f"loop_type must be one of {', '.join(LOOP_TYPES)}, got {self.loop_type!r}")
        if n < MIN_SAMPLES:
            raise InsufficientData(
                f"loop {self.name!r}: pv must have >= {MIN_SAMPLES} samples, got {n}"
            )

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.pv.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Sample times in seconds."""
        return self.t0 + self.ts * np.arange(self.n)

    @property
    def error(self) -> np.ndarray:
        """Control error sp - pv (pv about its mean when sp is missing)."""
        if self.sp is None or not np.isfinite(self.sp).any():
            return np.nanmean(self.pv) - self.pv
        return self.sp - self.pv
