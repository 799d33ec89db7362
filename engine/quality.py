"""Data-quality checks of a loop's record, each a sentence an engineer reads.

Historian data lies in a few well-known ways, and each one can fake or hide
stiction: a frozen or flat signal, a saturated output, gaps, coarse
quantization (Horch's CHEM3 loop: quantisation limit cycles look like
stiction), compressed archives (swinging door: straight segments; exception
reporting: held values), and a "valve position" column that is really the
controller output. :func:`assess_quality` measures each and returns warnings
plus machine-readable flags that :func:`engine.diagnose.diagnose` uses to
declare a loop inconclusive when it cannot be judged.

Pure numpy, vectorised across time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.archive import detect_archive
from engine.types import Loop

__all__ = ["QualityConfig", "QualityReport", "assess_quality", "BLOCKING_FLAGS"]

#: Flags after which a loop cannot be judged (the verdict is inconclusive).
BLOCKING_FLAGS = frozenset({"too_few_samples", "pv_flat", "op_flat"})


@dataclass(frozen=True)
class QualityConfig:
    """Thresholds of the data-quality checks.

    Attributes
    ----------
    min_samples : int
        Fewer samples with both PV and OP finite than this: ``too_few_samples``
        (the stick-slip detector needs ~750, limit cycles need a few periods).
    flat_rel : float
        A signal whose range is below ``flat_rel * max(|median|, 1)`` is flat
        (also catches absurd scales such as 1e-60).
    frozen_share : float
        A run of one identical value covering this share of the record is a
        frozen signal (held last value, dead transmitter, manual mode).
    saturation_share : float
        OP at its limits (0/100 % or a clipped extreme) for more than this share.
    gap_share : float
        Missing samples above this share give a warning (any gap is noted).
    pi_r2 : float
        R^2 of the PI velocity-form fit above which MV behaves like an output
        (when it also fits better than OP itself).

    Notes
    -----
    Whether a value sits on a lattice, whether that lattice is coarse and how
    the archive compressed it are decided by :func:`engine.archive.detect_archive`
    (its :class:`~engine.archive.ArchiveConfig`), which the model check reads as
    well: the warning ``pv_quantized`` and the model check's quantization
    finding rest on the same flag.
    """

    min_samples: int = 256
    flat_rel: float = 1e-9
    frozen_share: float = 0.2
    saturation_share: float = 0.05
    gap_share: float = 0.05
    pi_r2: float = 0.97


@dataclass(frozen=True)
class QualityReport:
    """What :func:`assess_quality` found.

    Attributes
    ----------
    warnings : tuple of str
        Sentences for the report's ``data_quality.warnings`` (ingest notes first).
    flags : frozenset of str
        Machine-readable findings: ``too_few_samples``, ``pv_flat``, ``op_flat``,
        ``pv_frozen``, ``op_frozen``, ``pv_frozen_op_moving``, ``op_saturated``,
        ``gaps``, ``pv_quantized``, ``op_quantized``, ``compressed``, ``resampled``,
        ``mv_copies_op``, ``mv_like_output``, ``op_not_percent``.
    usable : bool
        False when a flag of :data:`BLOCKING_FLAGS` is set.
    n_usable : int
        Samples where PV and OP are both finite.
    gap_share : float
        Share of samples where PV or OP is missing.
    saturation_share : float
        Share of OP samples at a limit.
    pv_levels, op_levels : int
        Distinct finite values of PV and OP.
    pv_step : float
        PV's quantization step (median spacing of its distinct values).
    hold_share : float
        Share of PV samples equal to the previous one (engine.archive's tolerance).
    straight_share : float
        Share of PV samples on a straight line with their neighbours (engine.archive's tolerance).
    mv_pi_r2 : float
        R^2 of MV's increments on a PI velocity law of the error (NaN without MV).
    """

    warnings: tuple[str, ...]
    flags: frozenset[str]
    usable: bool
    n_usable: int
    gap_share: float
    saturation_share: float
    pv_levels: int
    op_levels: int
    pv_step: float
    hold_share: float
    straight_share: float
    mv_pi_r2: float


def _run_lengths(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a boolean array."""
    if mask.size == 0:
        return np.zeros(0, dtype=int)
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _is_flat(x: np.ndarray, rel: float) -> bool:
    f = x[np.isfinite(x)]
    if f.size < 2:
        return True
    return float(f.max() - f.min()) <= rel * max(abs(float(np.median(f))), 1.0)


def _levels_and_step(x: np.ndarray) -> tuple[int, float]:
    """Distinct finite values and their median spacing (the step the warning reports)."""
    u = np.unique(x[np.isfinite(x)])
    step = float(np.median(np.diff(u))) if u.size >= 2 else 0.0
    return int(u.size), step


def _longest_equal_run(x: np.ndarray) -> tuple[int, float]:
    """Longest run of one identical finite value, and that value."""
    if x.size < 2:
        return int(x.size), float(x[0]) if x.size else float("nan")
    same = (x[1:] == x[:-1]) & np.isfinite(x[1:])
    d = np.diff(np.concatenate(([0], same.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    if starts.size == 0:
        return 1, float(x[0])
    k = int(np.argmax(stops - starts))
    return int(stops[k] - starts[k] + 1), float(x[starts[k]])


def _pi_r2(u: np.ndarray, e: np.ndarray) -> float:
    """R^2 of du(k) = a de(k) + b e(k) + c (PI velocity form), NaN where it cannot be fitted."""
    du, de, ek = np.diff(u), np.diff(e), e[1:]
    ok = np.isfinite(du) & np.isfinite(de) & np.isfinite(ek)
    if ok.sum() < 20:
        return float("nan")
    y = du[ok]
    var = float(np.var(y))
    if var <= 0:
        return float("nan")
    A = np.column_stack([de[ok], ek[ok], np.ones(ok.sum())])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(1.0 - np.var(y - A @ coef) / var)


def _error(loop: Loop) -> np.ndarray:
    """Control error like ``Loop.error``, without a warning when PV has no finite sample."""
    if not np.isfinite(loop.pv).any():
        return np.full(loop.n, np.nan)
    return loop.error


def assess_quality(loop: Loop, config: QualityConfig | None = None) -> QualityReport:
    """Check a loop's record for the faults that fake or hide stiction.

    Parameters
    ----------
    loop : Loop
        The loop; its ``notes`` (left by the reader: resampling, repaired
        values, ...) open the warnings, its ``ingest`` flags say what the
        reader did (``resampled`` from irregular time stamps).
    config : QualityConfig, optional
        Thresholds; defaults documented on :class:`QualityConfig`.

    Returns
    -------
    QualityReport
        Warnings, flags and the figures behind them.

    Notes
    -----
    * Flat: range below ``flat_rel`` of the level. A PV that never moves while
      OP travels is a stuck valve or a dead instrument.
    * Quantization: few distinct values, or a step (median spacing of the
      distinct values) large against the signal's spread; limit cycles of a
      quantised loop mimic stiction (thesis 4.4, Horch's CHEM3).
    * Compression: values held (exception reporting with a deadband) or exact
      straight sloped segments (swinging-door archives replayed by linear
      interpolation, Bristol 1990).
    * MV like an output: MV's increments explained by the PI velocity law
      ``du = Kc (de + ts/Ti e)`` (R^2 >= ``pi_r2``) better than OP's own, or
      MV equal to OP sample by sample. A measured position of a sticky valve holds and jumps; the OP-MV
      tests of thesis 4.4.1 are meaningless on a copy of OP.

    Examples
    --------
    >>> import numpy as np
    >>> from engine.types import Loop
    >>> rng = np.random.default_rng(0)
    >>> q = assess_quality(Loop(pv=np.round(rng.normal(size=1000)), op=rng.normal(size=1000)))
    >>> "pv_quantized" in q.flags
    True
    """
    cfg = config or QualityConfig()
    warnings: list[str] = list(loop.notes)
    flags: set[str] = set()
    pv, op, n, ts = loop.pv, loop.op, loop.n, loop.ts
    both = np.isfinite(pv) & np.isfinite(op)
    n_usable = int(both.sum())
    gap_share = 1.0 - n_usable / n if n else 1.0
    if loop.ingest.resampled_from_irregular:
        flags.add("resampled")

    if n_usable < cfg.min_samples:
        flags.add("too_few_samples")
        warnings.append(f"only {n_usable} samples with both PV and OP; at least {cfg.min_samples} are needed to "
                        "judge the valve (export a longer time range)")

    # gaps
    for name, x in (("pv", pv), ("op", op)):
        miss = ~np.isfinite(x)
        if miss.any():
            runs = _run_lengths(miss)
            share = float(miss.mean())
            warnings.append(f"{name} has {int(miss.sum())} missing samples ({100 * share:.1f} %), longest gap "
                            f"{int(runs.max())} samples ({runs.max() * ts:g} s); gaps are skipped, not filled")
    if gap_share > 0:
        flags.add("gaps")
        if gap_share > cfg.gap_share:
            warnings.append(f"{100 * gap_share:.0f} % of the record is missing: results rest on the rest")

    # flat and frozen
    pv_flat = _is_flat(pv, cfg.flat_rel)
    op_flat = _is_flat(op, cfg.flat_rel)
    if pv_flat and not op_flat:
        flags.update({"pv_flat", "pv_frozen_op_moving"})
        f = op[np.isfinite(op)]
        warnings.append(f"pv never moves while op travels {_fmt(float(f.max() - f.min()))}: a stuck valve or a "
                        "dead instrument; check the transmitter and the valve")
    elif pv_flat:
        flags.add("pv_flat")
        warnings.append("pv is constant: nothing to analyse (is the loop shut down?)")
    if op_flat:
        flags.add("op_flat")
        warnings.append("op is constant: the controller is in manual or the output is not recorded")
    for name, x, flat in (("pv", pv, pv_flat), ("op", op, op_flat)):
        if flat:
            continue
        run, value = _longest_equal_run(x)
        if run >= max(50, cfg.frozen_share * n):
            flags.add(f"{name}_frozen")
            what = "(controller in manual?)" if name == "op" else "(held value or dead transmitter?)"
            warnings.append(f"{name} is frozen at {_fmt(value)} for {run} samples ({100 * run / n:.0f} % of the "
                            f"record) {what}")

    # saturation
    f_op = op[np.isfinite(op)]
    sat_share = 0.0
    if f_op.size and not op_flat:
        lo, hi = float(f_op.min()), float(f_op.max())
        # a clamped output piles up exactly on its limit (0 %, 100 % or its own extreme)
        at = np.zeros(f_op.size, bool)
        for v in (lo, hi):
            pile = f_op == v
            if pile.mean() > 0.01:
                at |= pile
        sat_share = float(at.mean())
        if sat_share > cfg.saturation_share:
            flags.add("op_saturated")
            warnings.append(f"op sits at a limit for {100 * sat_share:.0f} % of the record: the valve is "
                            "saturated there and stiction cannot show")
        # an archive that stores OP with its mean removed centres it on 0 while staying
        # inside -2..102; S is then still in OP's units but the operating point is lost
        centred = lo < 0.0 < hi and abs(float(np.mean(f_op))) < 0.1 * (hi - lo)
        if lo < -2.0 or hi > 102.0 or centred:
            flags.add("op_not_percent")
            how = "centred on 0 (mean removed?)" if centred else "not 0-100 % of span"
            warnings.append(f"op ranges from {_fmt(lo)} to {_fmt(hi)}, {how}: S is in op's units")

    # quantization and compression: engine.archive decides the lattice and the
    # archive kind (the model check reads the same flags)
    arc = {"pv": detect_archive(pv), "op": detect_archive(op)}
    pv_levels, pv_step = _levels_and_step(pv)
    op_levels, _ = _levels_and_step(op)
    for name, x, flat in (("pv", pv, pv_flat), ("op", op, op_flat)):
        if flat or not arc[name].coarse:
            continue
        sd = float(np.nanstd(x))
        flags.add(f"{name}_quantized")
        # the lattice's own levels and step: the numbers the model check's
        # quantization finding reports for the same series
        levels, step = arc[name].levels, arc[name].step
        warnings.append(f"{name} is coarsely quantized: {levels} distinct values, step {_fmt(step)} "
                        f"({step / sd:.2f} of its standard deviation); quantization can cause or mimic "
                        "limit cycles")

    a_pv = arc["pv"]
    hold, straight = (a_pv.hold_share, a_pv.line_share) if not pv_flat else (0.0, 0.0)
    if not pv_flat and a_pv.kind == "deadband":
        flags.add("compressed")
        warnings.append(f"pv repeats its previous value in {100 * a_pv.share:.0f} % of samples: the historian "
                        "probably stores it with a deadband (compression); small movements are lost")
    if not pv_flat and a_pv.kind == "swinging_door":
        flags.add("compressed")
        warnings.append(f"{100 * a_pv.share:.0f} % of pv lies on exactly straight segments: the archive is "
                        "probably swinging-door compressed and replayed by interpolation; export raw "
                        "(uncompressed) data if possible")
    if "resampled" in flags and "compressed" in flags:
        warnings.append("irregular time stamps together with straight or held segments: a compressed "
                        "archive; shapes in the PV-OP plot may be artefacts of compression")

    # mv that behaves like a controller output
    r2 = float("nan")
    if loop.mv is not None and np.isfinite(loop.mv).sum() >= 20:
        mv = loop.mv
        ok = np.isfinite(mv) & np.isfinite(op)
        span = float(np.ptp(op[ok])) if ok.any() else 0.0
        dm, do = np.diff(mv), np.diff(op)
        okd = np.isfinite(dm) & np.isfinite(do)
        copies = False
        if ok.sum() >= 20 and span > 0:
            if float(np.max(np.abs(mv[ok] - op[ok]))) <= 1e-6 * span:
                copies = True
            elif okd.sum() >= 20 and np.std(dm[okd]) > 0 and np.std(do[okd]) > 0:
                c = float(np.corrcoef(dm[okd], do[okd])[0, 1])
                ratio = float(np.std(dm[okd]) / np.std(do[okd]))
                copies = c >= 0.999 and 0.9 <= ratio <= 1.1
        if copies:
            flags.add("mv_copies_op")
            warnings.append("mv follows op sample by sample with no lag and no stick: either a perfect valve "
                            "or, more likely on a plant, a copy of the controller output rather than a measured "
                            "valve position; check the column (the OP-MV tests cannot see stiction in a copy)")
        e = _error(loop)
        r2 = _pi_r2(mv, e)
        r2_op = _pi_r2(op, e)
        # a real position can fit the PI law well (a healthy valve follows OP), but never
        # better than the output itself: lag, noise and friction all blur the fit
        more_like_output = not np.isfinite(r2_op) or r2 > r2_op + 0.01
        if np.isfinite(r2) and r2 >= cfg.pi_r2 and more_like_output and not copies:
            flags.add("mv_like_output")
            warnings.append(f"mv behaves like a PI controller output (its steps follow the control error, "
                            f"R^2 = {r2:.2f}): check it is the valve position; in Yokogawa and GE exports 'MV' "
                            "is the output (map it with --map '{\"op\": \"...\"}')")

    return QualityReport(
        warnings=tuple(dict.fromkeys(warnings)),
        flags=frozenset(flags),
        usable=not (flags & BLOCKING_FLAGS),
        n_usable=n_usable,
        gap_share=float(gap_share),
        saturation_share=sat_share,
        pv_levels=pv_levels,
        op_levels=op_levels,
        pv_step=pv_step,
        hold_share=hold,
        straight_share=straight,
        mv_pi_r2=r2,
    )
