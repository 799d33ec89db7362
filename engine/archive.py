"""How the historian stored a series: its quantization lattice and its compression.

Historian data lies in two well-known ways that can fake or hide stiction:
a coarse resolution (a lattice of levels; Horch's CHEM3 loop: quantization
limit cycles look like stiction) and compression (exception reporting with a
dead band holds the last stored value; a swinging-door archive, Bristol 1990,
is replayed by linear interpolation between stored points; Thornhill et al.
2004). :func:`detect_archive` decides both once, as structured flags that the
data-quality warnings (engine.quality) and the model check's quantization and
compression extensions (engine.model_check) both read, so the two can never
disagree on the same loop.

Public
------
detect_archive -- lattice step, offset and levels; archive kind and its figures
ArchiveFlags   -- its result
ArchiveConfig  -- the tolerances, documented

References
----------
Bristol, E.H. (1990). Swinging door trending: adaptive trend recording?
ISA National Conference Proceedings, 749-754.
Thornhill, N.F., Choudhury, M.A.A.S., Shah, S.L. (2004). The impact of
compression on data-driven process analyses. J. Process Control 14, 389-398.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.errors import InputError

__all__ = ["ARCHIVE_KINDS", "ArchiveConfig", "ArchiveFlags", "detect_archive"]

#: Values of :attr:`ArchiveFlags.kind`: no compression seen, a dead-band
#: (exception) archive read back held, a swinging-door archive read back
#: interpolated.
ARCHIVE_KINDS = ("none", "deadband", "swinging_door")


@dataclass(frozen=True)
class ArchiveConfig:
    """Tolerances of :func:`detect_archive` (the model check's, which set its figures).

    Attributes
    ----------
    min_samples : int
        Fewer finite samples than this: nothing is decided (50).
    step_quantile : float
        The lattice step is first guessed as this percentile of the nonzero
        steps (2: the smallest steps are one level, a few noise-free
        half-levels aside).
    step_near : float
        Steps below this multiple of the guess are single levels; their
        median is the step (1.5: halfway to two levels).
    max_offlattice : float
        The 95th percentile of the samples' distance from the lattice, in
        steps, must stay below this (0.05: a rounded record is exactly on it,
        a smooth signal spreads uniformly up to 0.5).
    min_levels : int
        Fewer levels is a two-state signal, not a resolution (3).
    max_level_share : float
        More levels than this share of the samples is a fine signal, not a
        lattice (0.25).
    hold_tol, line_tol : float
        A step (first difference) below ``hold_tol`` of the range is a held
        sample; a second difference below ``line_tol`` of the range a sample
        on a straight line (1e-7, 1e-6: the float rounding of archived values
        of six to seven significant digits).
    kind_share : float
        More held (or straight-line) samples than this share: a dead-band
        (or swinging-door) archive (0.3: a raw noisy record has none, a
        compressed one most of its samples).
    min_jumps : int
        A dead-band archive needs at least this many stored jumps (5); a
        lattice is tested from as many nonzero steps (a PV that jumps between
        a few coarse levels only a handful of times is a lattice whatever span
        of the record is read: the model check reads its fit part, data
        quality the whole record).
    coarse_levels, coarse_step_sigma : int, float
        A lattice is coarse (``ArchiveFlags.coarse``: the quality warning
        ``pv_quantized`` and the model check's quantization finding) with
        fewer levels than 20 or a step above 0.25 of the series' standard
        deviation (moved from engine.quality's QualityConfig with their values:
        one criterion for both readers).
    """

    min_samples: int = 50
    step_quantile: float = 2.0
    step_near: float = 1.5
    max_offlattice: float = 0.05
    min_levels: int = 3
    max_level_share: float = 0.25
    hold_tol: float = 1e-7
    line_tol: float = 1e-6
    kind_share: float = 0.3
    min_jumps: int = 5
    coarse_levels: int = 20
    coarse_step_sigma: float = 0.25

    def __post_init__(self) -> None:
        if self.min_samples < 3:
            raise InputError(f"min_samples must be >= 3, got {self.min_samples!r}")
        if not 0.0 < self.kind_share < 1.0:
            raise InputError(f"kind_share must be in (0, 1), got {self.kind_share!r}")
        if not 0.0 < self.max_offlattice < 0.5:
            raise InputError(f"max_offlattice must be in (0, 0.5), got {self.max_offlattice!r}")


@dataclass(frozen=True)
class ArchiveFlags:
    """What :func:`detect_archive` decided on one series.

    Attributes
    ----------
    step, offset : float
        The lattice ``offset + step * k`` the values sit on (NaN: none).
    levels : int
        Distinct lattice levels the series visits (0: no lattice).
    kind : str
        One of :data:`ARCHIVE_KINDS` (decided only where there is no lattice:
        a lattice's repeated levels are not an archive).
    deviation : float
        The archive's deviation: the smallest jumps of a dead-band archive
        (their 5th percentile), the median kink of a swinging-door one (NaN: none).
    share : float
        Share of held samples (dead band) or of samples on straight lines
        (swinging door) behind the kind (0 when none).
    hold_share : float
        Share of samples equal to the previous one (within ``hold_tol``).
    line_share : float
        Share of samples on a straight line with their neighbours (within ``line_tol``).
    coarse : bool
        A lattice of few levels or a step large against the series' spread
        (``ArchiveConfig.coarse_levels``, ``coarse_step_sigma``).
    """

    step: float
    offset: float
    levels: int
    kind: str
    deviation: float
    share: float
    hold_share: float
    line_share: float
    coarse: bool = False

    @property
    def quantized(self) -> bool:
        """The values sit on a lattice."""
        return self.levels > 0

    @property
    def compressed(self) -> bool:
        """A compressed archive (dead band or swinging door)."""
        return self.kind != "none"


def _lattice(x: np.ndarray, scale: float, cfg: ArchiveConfig) -> tuple[float, float, int] | None:
    nz = np.abs(np.diff(x))
    nz = nz[nz > 1e-9 * scale]
    if nz.size < cfg.min_jumps:
        return None
    q0 = float(np.percentile(nz, cfg.step_quantile))
    if q0 <= 1e-6 * scale:
        return None
    near = nz[nz < cfg.step_near * q0]
    q = float(np.median(near)) if near.size else q0
    r = (x - x[0]) / q
    frac = np.abs(r - np.round(r))
    levels = int(np.unique(np.round(r)).size)
    if np.percentile(frac, 95) > cfg.max_offlattice or levels > x.size * cfg.max_level_share \
            or levels < cfg.min_levels:
        return None
    return q, float(x[0] - q * np.round(x[0] / q)), levels


def detect_archive(x: np.ndarray, config: ArchiveConfig | None = None) -> ArchiveFlags:
    """Quantization lattice and compression of a stored series.

    Parameters
    ----------
    x : array_like
        1-D series as the historian gave it; non-finite samples are dropped.
    config : ArchiveConfig, optional

    Returns
    -------
    ArchiveFlags

    Raises
    ------
    InputError
        When x is not 1-D.

    Notes
    -----
    Lattice: the step q is the median of the steps below 1.5 times their 2nd
    percentile; the values sit on it when 95 % of them are within 0.05 q of
    ``x[0] + q k``. Dead band: more than ``kind_share`` of the steps are
    zero (the archive held the value); swinging door: more than
    ``kind_share`` of the second differences are zero (straight lines
    between stored points, replayed interpolated; Bristol 1990).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> f = detect_archive(np.round(np.cumsum(rng.normal(0, 1, 500))) * 0.5)
    >>> f.quantized, f.step, f.kind
    (True, 0.5, 'none')
    """
    cfg = config or ArchiveConfig()
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise InputError(f"x must be 1-D, got shape {a.shape}")
    x = a[np.isfinite(a)]
    nan = float("nan")
    none = ArchiveFlags(nan, nan, 0, "none", nan, 0.0, 0.0, 0.0)
    if x.size < cfg.min_samples:
        return none
    scale = float(np.ptp(x))
    if scale <= 0:
        return none
    d1 = np.diff(x)
    d2 = np.diff(x, 2)
    held = float(np.mean(np.abs(d1) <= cfg.hold_tol * scale))
    lin = float(np.mean(np.abs(d2) <= cfg.line_tol * scale))
    lat = _lattice(x, scale, cfg)
    if lat is not None:
        coarse = lat[2] < cfg.coarse_levels or lat[0] > cfg.coarse_step_sigma * float(np.std(x))
        return ArchiveFlags(lat[0], lat[1], lat[2], "none", nan, 0.0, held, lin, coarse)
    if held > cfg.kind_share:
        jumps = np.abs(d1[np.abs(d1) > cfg.hold_tol * scale])
        if jumps.size < cfg.min_jumps:
            return ArchiveFlags(nan, nan, 0, "none", nan, 0.0, held, lin)
        return ArchiveFlags(nan, nan, 0, "deadband", float(np.percentile(jumps, 5)), held, held, lin)
    if lin > cfg.kind_share:
        # the deviation is not in the data; start from the scale of the kinks
        kinks = np.abs(d2[np.abs(d2) > cfg.line_tol * scale])
        E0 = float(np.median(kinks)) if kinks.size else 0.01 * scale
        return ArchiveFlags(nan, nan, 0, "swinging_door", E0, lin, held, lin)
    return ArchiveFlags(nan, nan, 0, "none", nan, 0.0, held, lin)
