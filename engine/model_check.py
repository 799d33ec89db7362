"""The model check: what the engine's simulation of a loop gets wrong, and why.

CONTRACT section 4. The **baseline** is the two-parameter Choudhury stiction
model (thesis 3.4.2, engine.valves' kernel) with S from quantification and
J = 0, driven by the measured OP, followed by a first-order-plus-dead-time
process fitted by least squares (two numerator taps of one sign: a
fractional dead time, never a differentiator); with ``baseline_valve`` (off
by default) the baseline takes S re-tuned on the fit part where that predicts
the validation part better (:func:`_baseline`). The record is split once
(:func:`engine.split.make_split`, made by ``engine.diagnose``): every
parameter (S, J, the process, the lattice, the archive kind, the period, a
load's frequency) is estimated on the fit part, every choice (which cause,
the ``min_gain`` gate, BIC) is made on the validation part, and the test part
(the last 30 %) gives the reported ``nrmse = RMS(pv - pv_sim) / std(pv)`` and
gain, and nothing else. Where the simulation disagrees
with the data, seven causes are tried as model extensions, each with the
evidence that points to it and its own refit:

=======================  ==============================================================
cause                    extension
=======================  ==============================================================
slip_jump                J freed (searched on a grid, then refined)
external_disturbance     a sinusoidal load at the residual's spectral peak (3 parameters)
integrating_process      an integrator (plus input offset) in place of the first-order lag
valve_nonlinearity       an installed characteristic (one shape parameter) before the process
quantization             the simulated PV quantized at the resolution found in the data
historian_compression    the process fitted on the archive's stored points only and the
                         simulated PV read back through the archive's time stamps
                         (held for a dead-band archive, interpolated for swinging door)
stiction_drift           S moving linearly with time
=======================  ==============================================================

Each extension's gain ``1 - nrmse_after / nrmse_before`` is measured on the
validation part; it is kept only where it is at least ``min_gain``, lowers BIC
computed with the residual's effective sample size (the residuals of a
simulation are strongly autocorrelated; counting every sample as independent
would reward any extra parameter), is significant by the Diebold-Mariano test
of the paired squared errors (:func:`_dm_z`), and in every round also beats
the current J = 0 model with its band re-tuned (:func:`_band_reference`: a
better band is no cause). Quantization and compression, which the archive detector
(engine.archive) shows in the data, are kept on its flag where the read-back
gains ``evidenced_min_gain`` (:func:`_evidenced`). The search repeats on the
extended model.
The findings report the gain on the test part. Before the search the process's
structure is chosen (:func:`_integrating_structure`): where an integrator explains
the validation part better than the baseline's lag (the loop's tag is never read),
``integrating_process`` is named and the search extends the integrating model.

Public
------
check_model       -- the model check of one loop
ModelCheck        -- its result (baseline, findings, final, series for the dashboard)
ModelStep         -- one fitted model (description, nrmse, simulated PV)
Finding           -- one named cause with its evidence, extension and gain
ModelCheckConfig  -- settings, documented defaults
CAUSES            -- the seven cause names (CONTRACT section 4)
unexplained_note  -- the sentence for a loop the searched model does not explain

References
----------
The separable least squares of Jelali (2008) and the valve of Choudhury et al.
(2008): cited in full in engine.linear_fit and engine.identify, whose fits the
check calls.
Bristol, E.H. (1990). Swinging door trending: adaptive trend recording?
ISA National Conference Proceedings, 749-754.
Thornhill, N.F., Choudhury, M.A.A.S., Shah, S.L. (2004). The impact of
compression on data-driven process analyses. J. Process Control 14, 389-398.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from engine.archive import ArchiveConfig, ArchiveFlags, detect_archive
from engine.errors import InputError, InsufficientData
from engine.identify import op_to_span, valve_burn_in
from engine.linear_fit import (
    LINEAR_FIT,
    LinearFit,
    decimation_factor,
    fit_and_simulate,
    fit_process,
    search_grids,
    tau_grid,
)
from engine.series import (
    dominant_period,
    fill_gaps,
    find_peaks,
    lsq_detrend,
    peak_frequency,
    welch_spectra,
)
from engine.split import Split, make_split
from engine.types import Loop
from engine.valves import KERNEL_CHOUDHURY, KERNEL_KANO, KERNEL_TLBT

__all__ = ["CAUSES", "UNEXPLAINED_NRMSE", "Finding", "ModelCheck", "ModelCheckConfig", "ModelStep", "check_model",
           "unexplained_note"]

#: The vocabulary of ``findings[].cause`` (CONTRACT section 4), in the order tried.
CAUSES = (
    "slip_jump",
    "external_disturbance",
    "integrating_process",
    "valve_nonlinearity",
    "quantization",
    "historian_compression",
    "stiction_drift",
)

#: Extra parameters each extension adds (the information criterion's price).
_EXTRA_PARAMS = {
    "slip_jump": 2,  # J, and the band re-tuned around the prior
    "external_disturbance": 3,
    "integrating_process": 1,
    "valve_nonlinearity": 1,
    "quantization": 1,
    "historian_compression": 1,
    "stiction_drift": 1,
}


#: A drifting band's mid-record value is kept above this share of the prior
#: (a band re-centred below zero is no band).
_MIN_BAND = 0.1

#: A simulated valve step larger than this (% of span) is a move: the valve
#: kernel holds its position exactly while stuck, so any rounding-sized
#: threshold separates rest from motion.
_MOVING = 1e-9


@dataclass(frozen=True)
class ModelCheckConfig:
    """Settings of :func:`check_model`.

    Attributes
    ----------
    fit_fraction : float
        Share of the record that is not held out (0.7: CONTRACT section 4),
        where :func:`check_model` is given no split: ``make_split(n,
        train_fraction=fit_fraction)``.
    min_gain : float
        Smallest validation gain for which an extension is kept (0.10): a gain below
        that on a loop with nothing hidden is within what refitting noise gives.
    max_steps : int
        Most extensions stacked on the baseline (3).
    max_samples : int
        Longer records are decimated (every q-th sample) to at most this many
        samples (4000), where the dominant period keeps at least
        ``min_period_samples`` (20) samples: the models have a first-order lag
        and a dead time, which 20 samples per oscillation still resolve, and
        the check then costs the same for any record length.
    max_delay : int or None
        Largest dead time searched, samples of the analysed grid (None: a third
        of the dominant period, 3..40).
    harmonic_tol : float
        A residual peak within this relative distance of a harmonic (or
        sub-harmonic) of the limit cycle counts as caused by it (0.08).
    slip_band_factors : tuple of float
        With J freed, the band S is also tried at these multiples of the prior
        at the chosen J ((0.92, 0.96, 1.04, 1.08): with J > 0 the fit is very
        sensitive to S, a band a few per cent too wide freezes the valve on
        cycles that barely pass it; b3e6e9f measured the J-sweep model-check J
        within 40 % on 100 -> 114 of 160 loops, ISDB 9/12, thesis 21/21, short
        39/39 unchanged).
    slip_j_grid : (float, float, int)
        The slip jump's grid, ``numpy.linspace(lo, hi, n) * S`` ((0.1, 1.6, 16):
        from a jump too small to matter to the overshoot pattern J > S of
        Choudhury et al. 2005, thesis 3.3; no measurement recorded, set with
        the model check in 613679e).
    min_operating_range : float
        The installed-characteristic extension is tried only where the valve
        travels at least this much between its 5th and 95th percentile (8 %
        of span: over a narrower range any characteristic is locally linear;
        set at 20 in 70dd0a9 without a measurement, where 11 of 15 development
        loops with a hidden characteristic (class h, seeds 300000-300159)
        travelled 9-16 % and the extension was never tried; at 8: named 1 -> 2
        of 15, controls with a finding unchanged, held-out cases 5 -> 6 of 6).
    peak_band : float
        The residual's spectral peak is refined within ``1 -+ peak_band`` of
        its Welch frequency on a ``peak_pad``-fold zero-padded periodogram (0.3: wider
        than the Welch bin at the shortest segment, narrower than the next
        harmonic).

    The search's grids and neighbourhoods below were none of them tuned:
    each is kept from the commit that introduced it (named), with which the
    bench_model_check and bench_isdb figures of the README were measured.

    min_samples, min_fit_samples : int
        Samples with finite OP and PV the check needs in the record (200) and
        in its fit part (100): fewer carry too few valve moves for a baseline
        and an extension to be told apart (613679e, 2e424d5).
    max_fit_rows : int
        Longest fit part whose every row enters the normal equations (3000);
        longer ones use every stride-th row (the simulation still runs at every
        sample): neighbouring rows are nearly redundant (324e4ad).
    local_delays, wide_delays, integrating_delays : int
        Delays within this many samples of the current model's are refitted by
        the "local" (1), "wide" (3) and integrating (2) refits (613679e, 70dd0a9).
    local_pole_powers, wide_pole_powers : tuple of float
        Poles ``a ** p`` tried around the current pole by the local refit
        ((1.0, 0.8, 1.25): a time constant 20-25 % either side) and the wide one
        ((0.4 .. 2.5): 0.4 to 2.5 times it, the bias an extension's missing
        effect leaves in the baseline's lag) (613679e, 70dd0a9).
    max_pole : float
        Poles are clipped below 1 at 0.99999 (a time constant of 10^5 samples:
        still a lag, not an integrator) (613679e).
    welch_segment : int
        Welch segment of the residual spectrum (1024 samples; records shorter
        than two segments use one segment of their own length) (613679e).
    peak_prominence, max_peaks : float, int
        The residual's peaks are those of at least 5 % of its largest peak's
        power in prominence (0.05), the strongest 5 (613679e).
    peak_pad : int
        Zero padding of the periodogram a peak is refined on (8) (613679e).
    harmonic_orders : int
        A residual period within ``harmonic_tol`` of the limit cycle's period
        times or divided by 1..3 (3) is the cycle's own: higher orders are
        dense enough to match any period (70dd0a9).
    min_slips, slip_window_divisor, slip_window_min : int, float, int
        The slip-jump evidence averages the residual over a window from the
        dead time on, an eighth of the period long (8.0), at least 3 samples,
        after each of at least 3 slips (1b8bd94).
    slip_j_fine : (float, float, int)
        The fine J grid around the coarse best: ``J + step * S *
        numpy.linspace(-w, w, n)`` with (step, w, n) = (0.1, 0.8, 9): 8 % of S
        either side, finer than the coarse grid's 10 % (0b846e8).
    drift_grid, drift_fine : (float, int), (float, int)
        The drift of S over the record: ``S * linspace(-r, r, n)`` with (1.2,
        9), 0 left out, then ``+- step * S`` in n points around the best with
        (0.15, 5) (324e4ad).
    load_peaks, min_load_period, load_record_divisor, loads_tried : int, float, float, int
        Sinusoidal-load candidates: the 3 strongest residual peaks with periods
        over 4 samples and under a third of the fit part (the fit must see three
        cycles of it), the first 2 after sorting non-harmonics first (613679e, d56b40d).
    load_freq_step, load_freq_steps : float, int
        A load frequency is tried at ``f0 + k load_freq_step / n``, k = -2..2
        (0.25 cycle over the record, 2): it must be right to a fraction of a
        cycle over the held-out part (324e4ad).
    load_share_band : float
        The evidence's share of residual power within +-10 % (0.1) of the load
        frequency (855d045).
    min_corr_samples : int
        The integrator's evidence correlation needs over 10 finite samples (613679e).
    min_nonlinearity_samples, operating_percentiles : int, (float, float)
        The characteristic's evidence needs 20 finite residual samples; the
        operating range is between the 5th and 95th percentile of the valve
        position (70dd0a9).
    beta_grid, beta_fine, max_beta : tuple, tuple, float
        The characteristic's shape is searched on beta_grid (-4 .. 4: a gain
        ratio of up to e^4 = 55 across the span, past any installed valve's),
        then at the best times beta_fine (0.7 .. 1.3), clipped to +-4.5 (70dd0a9).
    drift_evidence_parts : int
        The drift's evidence compares OP's oscillation in the first and last
        third (3) of the fit part (9e6f657).
    n_eff_min_samples, n_eff_lag_divisor, n_eff_max_lags, n_eff_floor : int, int, int, float
        The effective sample count of the information criterion: residuals of
        fewer than 20 samples are taken as independent; the Bartlett window
        has min(n // 5, 200) lags; the count is at least 10 (1da1a91).
    min_dm_z : float
        An extension is kept only where its validation-part improvement is
        significant: the Diebold-Mariano statistic of the squared-error
        differences (mean over its standard error with the effective sample
        count above) is at least this (2.0: one-sided ~2 %). The search tries
        seven extensions on every loop; on a loop the model does not explain
        the validation error swings with any refit, and a gain of 0.2 there
        is noise (issue 16: 6 of 18 development controls got a finding).
    band_factors : tuple of float
        The prior S re-tuned at J = 0 at these multiples ((0.5 .. 2.0):
        quantification's band is a prior, 10-30 % off on a Kano or He valve,
        twice the truth on some quantized development loops):
        the best of these J = 0 models is the reference every extension of
        the baseline must beat. A better band is no cause; without it the
        slip jump's own band re-tuning (``slip_band_factors``) was credited to
        J on controls (development: J 0.1-0.2 with S moved 4-8 %).
    band_fine : (float, int)
        Then ``S_best (1 + step i)``, i = -n..n, with (0.02, 2): +-4 %, the
        grid's gaps (tests/engine/test_model_check.py's clean loops with the
        band given 8-15 % off: a J of 0.1-0.2 with the band re-tuned at it
        beat the grid's nearest band on 5 of 24).
    quant_sigma_grid : tuple of float
        The quantization extension reads the simulated PV through the lattice
        as the expected reading of a model that errs by sigma, sigma on this
        grid in lattice steps ((0 .. 0.75): 0 the plain rounding; past a step
        the staircase is smoothed away), chosen on the fit part.
    structure_kernels, structure_bands, structure_blind_bands : tuple
        The integrating structure (:func:`_integrating_structure`) gives the
        integrator and the lag the valve of the lowest fit-part RSS among these
        friction models (engine.valves' Choudhury and Kano kernels) and bands:
        the prior times (0.8, 1.0, 1.2), or, with no prior band (S = 0), a
        linear valve and (0.25, 0.5) times OP's 5-95 percentile swing on the
        fit part (development, class h offsets 11000-13000, the loops diagnose
        checks: integrating named 7 -> 25 of 50, controls with a finding 4 -> 3
        of 52;
        tests/engine/test_model_check_integrating.py's two diagnosed level
        loops given S = 0 are named).
    evidenced_min_gain : float
        Smallest validation gain of a quantization (coarse lattice) or
        compression finding that the archive detector shows
        (:func:`_evidenced`): its flag stands for ``min_gain``'s noise margin,
        the DM significance and BIC, and the gain only has to say the read-back
        matters (0.05; development, class h seeds 300000-300159: the four
        compressions named gain 0.09-0.57 on validation, the three dropped
        0.00-0.05 and under 0.05 on the test part).
    still_pv_rel : float
        A part (validation or test) whose PV spans at most this share of its
        own magnitude holds one value: its NRMSE is undefined (NaN) and no
        model is chosen or scored there (1e-9: a quantized PV resting on one
        lattice value spreads only by floating-point rounding, ~1e-14, while
        any measured movement is orders above). Development, class h seeds
        300000-300159: four quantized loops with one value over the
        validation part read baseline NRMSE 6e7-1e14 (RMS over a rounding-sized
        std) and two of them named integrating_process on residuals of 1e-7.
    baseline_valve, baseline_blind, baseline_kernels : bool, bool, tuple of int
        The baseline's valve re-identified on the fit part (:func:`_baseline`):
        the prior band times ``band_factors`` (no prior: OP's swing times
        ``structure_blind_bands``) on these friction models (Choudhury's alone),
        kept where it predicts the validation part better than the prior band.
        Off (False) by default: development, class h offsets 12000/13000 (the
        loops diagnose checks, 145/141), it lowers the baseline's validation
        NRMSE (median 0.65/0.73 -> 0.48/0.54, above 1 on 35/36 -> 20/25 loops)
        but names the hidden cause on 28/27 -> 33/26 loops only, and on 6 of
        tests/engine/test_model_check*.py's cases the re-tuned band absorbs
        the hidden effect (slip jump, integrator, characteristic) or leaves a
        band given 15 % low a finding. ``baseline_blind`` (off) does it only
        where no band is given (S = 0: 33-47 of the 136-145 loops per offset):
        12000/13000 named 28/27 -> 28/28, controls with a finding 2/25 -> 3/25
        and 0/14 -> 0/14, baseline validation NRMSE above 1 on 35/36 -> 30/29.
    max_explained_nrmse : float
        An extension kept by the gate (not on the archive detector's evidence)
        must predict the validation part with NRMSE at most this (1.0): a
        model that misses it by more than PV's own spread explains nothing
        there, and its "gain" is a refit's swing (development, offset 13000: a
        control whose validation PV barely moved got slip_jump at validation
        NRMSE 2.6, test gain -35).
    """

    fit_fraction: float = 0.7
    min_gain: float = 0.10
    max_steps: int = 3
    max_samples: int = 4000
    min_period_samples: float = 20.0
    max_delay: int | None = None
    harmonic_tol: float = 0.08
    slip_band_factors: tuple[float, ...] = (0.92, 0.96, 1.04, 1.08)
    slip_j_grid: tuple[float, float, int] = (0.1, 1.6, 16)
    min_operating_range: float = 8.0
    peak_band: float = 0.3
    min_samples: int = 200
    min_fit_samples: int = 100
    max_fit_rows: int = 3000
    local_delays: int = 1
    wide_delays: int = 3
    integrating_delays: int = 2
    local_pole_powers: tuple[float, ...] = (1.0, 0.8, 1.25)
    wide_pole_powers: tuple[float, ...] = (0.4, 0.6, 0.8, 1.0, 1.25, 1.6, 2.5)
    max_pole: float = 0.99999
    welch_segment: int = 1024
    peak_prominence: float = 0.05
    max_peaks: int = 5
    peak_pad: int = 8
    harmonic_orders: int = 3
    min_slips: int = 3
    slip_window_divisor: float = 8.0
    slip_window_min: int = 3
    slip_j_fine: tuple[float, float, int] = (0.1, 0.8, 9)
    drift_grid: tuple[float, int] = (1.2, 9)
    drift_fine: tuple[float, int] = (0.15, 5)
    load_peaks: int = 3
    min_load_period: float = 4.0
    load_record_divisor: float = 3.0
    loads_tried: int = 2
    load_freq_step: float = 0.25
    load_freq_steps: int = 2
    load_share_band: float = 0.1
    min_corr_samples: int = 10
    min_nonlinearity_samples: int = 20
    operating_percentiles: tuple[float, float] = (5.0, 95.0)
    beta_grid: tuple[float, ...] = (-4.0, -2.5, -1.5, -0.75, 0.75, 1.5, 2.5, 4.0)
    beta_fine: tuple[float, ...] = (0.7, 0.85, 1.15, 1.3)
    max_beta: float = 4.5
    drift_evidence_parts: int = 3
    n_eff_min_samples: int = 20
    n_eff_lag_divisor: int = 5
    n_eff_max_lags: int = 200
    n_eff_floor: float = 10.0
    min_dm_z: float = 2.0
    band_factors: tuple[float, ...] = (0.5, 0.7, 0.85, 0.93, 1.07, 1.15, 1.4, 2.0)
    band_fine: tuple[float, int] = (0.02, 2)
    structure_kernels: tuple[int, ...] = (KERNEL_CHOUDHURY, KERNEL_KANO)
    structure_bands: tuple[float, ...] = (0.8, 1.0, 1.2)
    structure_blind_bands: tuple[float, ...] = (0.25, 0.5)
    quant_sigma_grid: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.5, 0.75)
    evidenced_min_gain: float = 0.05
    still_pv_rel: float = 1e-9
    baseline_valve: bool = False
    max_explained_nrmse: float = 1.0
    baseline_blind: bool = False
    baseline_kernels: tuple[int, ...] = (KERNEL_CHOUDHURY,)

    def __post_init__(self) -> None:
        if not 0.3 <= self.fit_fraction <= 0.9:
            raise InputError(f"fit_fraction must be in [0.3, 0.9], got {self.fit_fraction!r}")
        if not 0.0 <= self.min_gain < 1.0:
            raise InputError(f"min_gain must be in [0, 1), got {self.min_gain!r}")
        if self.max_steps < 0:
            raise InputError(f"max_steps must be >= 0, got {self.max_steps!r}")
        if self.max_samples < 500:
            raise InputError(f"max_samples must be >= 500, got {self.max_samples!r}")


@dataclass(frozen=True)
class ModelStep:
    """One fitted model of the search.

    Attributes
    ----------
    model : str
        What the model is, in words and numbers.
    nrmse : float
        RMS(pv - pv_sim) / std(pv) on the test part (reported only).
    pv_sim : ndarray
        Simulated PV over the analysed grid.
    nrmse_validation : float
        The same on the validation part (what the search chose by).
    """

    model: str
    nrmse: float
    pv_sim: np.ndarray
    nrmse_validation: float = float("nan")


@dataclass(frozen=True)
class Finding:
    """One cause the model check names (CONTRACT section 3 ``model_check.findings[]``).

    ``nrmse_before``, ``nrmse_after`` and ``gain`` are on the test part (the
    reported figures); ``gain_validation`` is the gain the cause was kept by,
    and what any later choice (a vote, the top cause) must read.
    """

    cause: str
    evidence: str
    extension: str
    nrmse_before: float
    nrmse_after: float
    gain: float
    gain_validation: float


@dataclass(frozen=True)
class ModelCheck:
    """Result of :func:`check_model`.

    Attributes
    ----------
    baseline, final : ModelStep
        The contract's baseline and the kept (extended) model.
    findings : tuple of Finding
        Kept extensions, best gain first (empty: the baseline explains the loop).
    steps : tuple of ModelStep
        Baseline, then each kept model in the order the search added them.
    t : ndarray
        Time of the analysed samples, seconds (decimated when ``decimation`` > 1).
    t_split : float
        Time where the held-out (test) part starts.
    pv, op : ndarray
        Measured PV and OP on the analysed grid.
    baseline_sim, final_sim : ndarray
        Simulated PV of the baseline and of the final model.
    residual : ndarray
        ``pv - baseline_sim`` (the disagreement).
    valve : ndarray
        The baseline's simulated valve position (operating point for the
        residual-against-operating-point plot; ``op`` against ``baseline_sim`` is
        the simulated phase plot).
    period_s, power : ndarray
        Periodogram of the residual (period in seconds, power density).
    peaks_s : tuple of float
        Periods of the residual spectrum's main peaks, strongest first.
    limit_cycle_s : float
        Dominant period of the measured PV, seconds (NaN: none).
    decimation : int
        Samples merged per analysed sample.
    S, J : float
        The final model's valve band and slip jump (OP units).
    K, tau, theta : float
        The final model's process gain (PV per % valve), time constant and
        dead time (s); tau is 0 for an integrating process, whose K is per second.
    process : tuple
        ``(num, den, delay, ts)`` of the final model's linear part at the
        loop's sampling time, for ``engine.simulate.DiscreteProcess``.
    t_validation : float
        Time where the validation part starts (the fit part ends).
    unexplained : str
        Where the final model's test NRMSE stays above ``UNEXPLAINED_NRMSE``
        after the search, the sentence that says so, with the final residual's
        spectral peak on the fit and validation parts (:func:`unexplained_note`);
        where PV holds one value over the validation or test part
        (``still_pv_rel``), the sentence that says no model is scored there;
        "" otherwise.
    """

    baseline: ModelStep
    findings: tuple[Finding, ...]
    final: ModelStep
    steps: tuple[ModelStep, ...]
    t: np.ndarray
    t_split: float
    pv: np.ndarray
    op: np.ndarray
    baseline_sim: np.ndarray
    final_sim: np.ndarray
    residual: np.ndarray
    valve: np.ndarray
    period_s: np.ndarray
    power: np.ndarray
    peaks_s: tuple[float, ...]
    limit_cycle_s: float
    decimation: int
    S: float
    J: float
    K: float
    tau: float
    theta: float
    process: tuple
    t_validation: float = float("nan")
    unexplained: str = ""


# --------------------------------------------------------------------------- output maps


def _readback(x: np.ndarray, pts: np.ndarray, kind: str) -> np.ndarray:
    """x as the archive would give it back, stored at the archive's own time stamps.

    ``pts`` marks the samples the historian stored. A dead-band (exception)
    archive holds the last stored value (step read-back); a swinging-door
    archive is read back by linear interpolation between stored points
    (Bristol 1990; Thornhill et al. 2004).
    """
    idx = np.flatnonzero(pts)
    if kind == "deadband":
        last = np.maximum.accumulate(np.where(pts, np.arange(x.size), 0))
        return x[last]
    return np.interp(np.arange(x.size, dtype=float), idx.astype(float), x[idx])


def _quantize(x: np.ndarray, q: float, offset: float, sigma: float = 0.0) -> np.ndarray:
    """x read through the lattice ``offset + q k``: the expected reading where the model errs by sigma.

    ``E[Q(x + e)]``, ``e ~ N(0, sigma^2)``: ``offset + q sum_k k (Phi((k + 1/2 - z) / s) -
    Phi((k - 1/2 - z) / s))`` with ``z = (x - offset) / q``, ``s = sigma / q``. At
    sigma = 0 the rounding itself; a model that misses the PV by more than a
    step predicts the reading best by a smoothed staircase (the hard rounding
    then adds the lattice's error to the model's own).
    """
    z = (x - offset) / q
    if sigma <= 0:
        return offset + q * np.round(z)
    from scipy.special import ndtr
    s = sigma / q
    k0 = np.round(z)
    T = int(np.ceil(4 * s)) + 1
    # round(z) = k0 + (number of half-integers k0 + j - 1/2 below z, j >= 1) - (those above, j <= 0)
    j = np.arange(1, T + 1, dtype=float)[:, None]
    up = ndtr((z - k0 - j + 0.5) / s).sum(axis=0)
    down = ndtr((k0 - j + 0.5 - z) / s).sum(axis=0)
    return offset + q * (k0 + up - down)


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class _Spec:
    """A model of the search: valve, linear part, load and output map."""

    S: float
    J: float = 0.0
    dS: float = 0.0
    beta: float = 0.0                    # installed characteristic shape (0: linear)
    integrating: bool = False
    f_dist: float | None = None          # cycles per analysed sample
    quant: tuple[float, float, float] | None = None     # (resolution, lattice offset, model error)
    comp: tuple[str, float] | None = None        # ("swinging_door" | "deadband", E)
    a: float = 0.5
    d: int = 1
    nb: int = 2
    kid: int = KERNEL_CHOUDHURY          # friction model (engine.valves kernel id)


@dataclass(frozen=True)
class _Context:
    """What every extension reads: the period, the settings, OP's span factor, the archive, the prior band."""

    per: float
    cfg: ModelCheckConfig
    g: float
    archive: ArchiveFlags
    S0: float = 0.0          # the prior band (span units)


@dataclass(frozen=True)
class _Fitted:
    spec: _Spec
    lin: LinearFit
    v: np.ndarray
    sim: np.ndarray
    rss_fit: float
    nrmse: float
    nrmse_val: float


def _moving_std(x: np.ndarray, rel: float) -> float:
    """std of a part's PV, the NRMSE's denominator; NaN where PV holds one value.

    A part whose PV spans at most ``rel`` of its magnitude (or has no finite
    sample) carries no movement to score a model against: an RMS over its
    rounding-sized std would read 1e7-1e14, so its NRMSE is NaN.
    """
    x = x[np.isfinite(x)]
    if x.size < 2 or float(np.ptp(x)) <= rel * float(np.max(np.abs(x))):
        return float("nan")
    return float(np.std(x))


class _Data:
    """The analysed record, split into fit, validation and test parts."""

    def __init__(self, op: np.ndarray, pv: np.ndarray, ts: float, split: Split,
                 delays: np.ndarray, poles: np.ndarray, cfg: ModelCheckConfig) -> None:
        self.cfg = cfg
        self.op = op
        self.pv = pv
        self.ts = ts
        self.n = op.size
        self.split = split
        self.n_fit = split.fit_stop
        n_fit = self.n_fit
        self.delays = delays
        self.poles = poles
        self.std_val = _moving_std(split.validation_of(pv), cfg.still_pv_rel)
        self.std_test = _moving_std(split.test_of(pv), cfg.still_pv_rel)
        self.k = np.arange(self.n, dtype=float)
        # normal equations from every stride-th row where the period forbids
        # decimating further: the simulation still runs at every sample
        self.stride = max(1, int(np.ceil(n_fit / cfg.max_fit_rows)))
        self.valves: dict[tuple[float, float, float, int], tuple[np.ndarray, int]] = {}
        self.loads: dict[float, np.ndarray] = {}
        self.no_loads = np.zeros((0, self.n))
        self.pv_archived: np.ndarray | None = None
        self.archived_pts: np.ndarray | None = None
        # OP at the loop's own sampling (the integrator's valve, _valve_full_rate)
        self.op_full = op
        self.q = 1
        self.valves_full: dict[tuple[float, float, float, int], tuple[np.ndarray, int]] = {}

    def set_archive(self, kind: str, cfg: ArchiveConfig) -> None:
        """Mark the stored points of a compressed PV (NaN elsewhere) for fitting.

        A stored point is where the archive's read-back is not held
        (``cfg.hold_tol``) or not on a straight line (``cfg.line_tol``), the
        tolerances :func:`engine.archive.detect_archive` decided the kind with.
        """
        x = self.pv
        x_fit = self.split.fit_of(x)
        scale = float(np.nanmax(x_fit) - np.nanmin(x_fit)) or 1.0
        if kind == "deadband":
            pts = np.r_[True, np.abs(np.diff(x)) > cfg.hold_tol * scale]
        else:
            pts = np.r_[True, np.abs(np.diff(x, 2)) > cfg.line_tol * scale, True]
        # each part ends on a stored point, as a record does: the read-back of
        # one part never interpolates towards a point of the next
        pts[[self.split.fit_stop - 1, self.split.validation_stop - 1]] = True
        self.pv_archived = np.where(pts, x, np.nan)
        self.archived_pts = pts


def _characteristic(v: np.ndarray, beta: float) -> np.ndarray:
    """Installed characteristic, flow in % of span from valve position in %.

    ``f(x) = 100 (exp(beta x / 100) - 1) / (exp(beta) - 1)``: beta > 0 is
    equal-percentage-like (gain grows with opening), beta < 0 quick-opening,
    beta = 0 linear. One shape parameter; the process gain stays linear.
    """
    if beta == 0.0:
        return v
    return 100.0 * np.expm1(beta * v / 100.0) / np.expm1(beta)


def _loads(spec: _Spec, data: _Data) -> np.ndarray:
    if spec.f_dist is None:
        return data.no_loads
    if spec.f_dist not in data.loads:
        w = 2 * np.pi * spec.f_dist * data.k
        data.loads[spec.f_dist] = np.ascontiguousarray(np.vstack([np.sin(w), np.cos(w)]))
    return data.loads[spec.f_dist]


def _output_map(spec: _Spec, x: np.ndarray, pts: np.ndarray | None) -> np.ndarray:
    if spec.quant is not None:
        return _quantize(x, *spec.quant)
    if spec.comp is not None and pts is not None:
        return _readback(x, pts, spec.comp[0])
    return x


def _nrmse_on(sim: np.ndarray, data: _Data, part: slice, std: float) -> float:
    r = (data.pv - sim)[part]
    r = r[np.isfinite(r)]
    return float(np.sqrt(np.mean(r * r)) / std) if r.size else float("nan")


def _valve_and_burn_in(spec: _Spec, data: _Data) -> tuple[np.ndarray, int]:
    """First sample from which the valve's unknown initial state no longer matters.

    :func:`engine.identify.valve_burn_in` over the fit part (capped at half
    of it), cached per (S, J, dS). Returns the valve path and that sample.
    """
    if spec.integrating and data.q > 1:
        return _valve_full_rate(spec, data)
    key = (spec.S, spec.J, spec.dS, spec.kid)
    if key in data.valves:
        return data.valves[key]
    data.valves[key] = valve_burn_in(data.op, spec.S, spec.J, spec.dS, cap=data.n_fit // 2, kid=spec.kid)
    return data.valves[key]


def _valve_full_rate(spec: _Spec, data: _Data) -> tuple[np.ndarray, int]:
    """The valve run on every sample of OP and averaged over each analysed sample.

    For an integrating model on a decimated record: a valve run on every q-th
    OP sample slips up to q samples late, and an integrator keeps each late
    slip as a lasting offset (a random walk in the simulated PV, which a lag
    forgets). Measured (development, the three level loops of
    tests/engine/test_model_check_integrating.py, 5000 samples, q = 2): the
    integrator's validation NRMSE 0.89, 0.61, 1.06 with the valve run on every
    second OP sample, 0.08, 0.04, 0.08 with this. Cached per (S, J, dS).
    """
    key = (spec.S, spec.J, spec.dS, spec.kid)
    if key in data.valves_full:
        return data.valves_full[key]
    q, n = data.q, data.n
    v, lo = valve_burn_in(data.op_full, spec.S, spec.J, spec.dS, cap=(data.n_fit * q) // 2, kid=spec.kid)
    v = np.r_[v, np.full(n * q - v.size, v[-1])] if v.size < n * q else v[: n * q]
    data.valves_full[key] = (np.ascontiguousarray(v.reshape(n, q).mean(axis=1)), -(-lo // q))
    return data.valves_full[key]


def _fit(spec: _Spec, data: _Data, *, search: str = "local", held: bool = True) -> _Fitted:
    """Fit the linear coefficients of ``spec`` on the fit part and simulate.

    ``held=False`` simulates the fit part only (a parameter search compares
    fit-part errors; its candidates are never scored on the other parts).

    search: "fixed" keeps (a, d), "local" tries neighbouring poles and delays,
    "wide" a broader neighbourhood (each extension's final refit: the
    baseline's linear part is biased by whatever the baseline misses), "full"
    the whole grid (baseline, integrator).
    """
    # the valve's state at the start of the record is unknown: fit from the
    # sample where it no longer matters
    v, lo = _valve_and_burn_in(spec, data)
    V = _characteristic(v, spec.beta)[None, :]
    Z = _loads(spec, data)
    pts = data.archived_pts
    if not held:
        V, Z = V[:, : data.n_fit], Z[:, : data.n_fit]
        pts = pts[: data.n_fit] if pts is not None else None
    # an archive's stored points are exact samples of the true PV: with a
    # compression model the linear part is fitted on those points only
    y_fit = data.pv_archived if (spec.comp is not None and data.pv_archived is not None) else data.pv
    cfg = data.cfg
    if spec.integrating:
        delays = data.delays if search == "full" else data.delays[np.abs(data.delays - spec.d) <= cfg.integrating_delays]
        lin, sim = fit_and_simulate(V, y_fit, lo, data.n_fit, Z=Z, delays=delays, poles=data.poles,
                                    integrating=True, nb=spec.nb, stride=data.stride)
    elif search == "fixed":
        lin, sim = fit_and_simulate(V, y_fit, lo, data.n_fit, Z=Z, delays=np.array([spec.d]), poles=np.array([spec.a]),
                                    refine=False, nb=spec.nb, stride=data.stride)
    else:
        if search == "full":
            delays, poles = data.delays, data.poles
        elif search == "wide":
            delays = data.delays[np.abs(data.delays - spec.d) <= cfg.wide_delays]
            poles = np.clip(spec.a ** np.array(cfg.wide_pole_powers), 0.0, cfg.max_pole)
        else:
            delays = data.delays[np.abs(data.delays - spec.d) <= cfg.local_delays]
            poles = np.clip(spec.a ** np.array(cfg.local_pole_powers), 0.0, cfg.max_pole)
        lin, sim = fit_and_simulate(V, y_fit, lo, data.n_fit, Z=Z, delays=delays, poles=poles,
                                    refine=(search in ("full", "wide")), nb=spec.nb, stride=data.stride)
    sim = _output_map(spec, sim, pts)
    r = (data.pv[: data.n_fit] - sim[: data.n_fit])[lo:]
    rss_fit = float(np.nansum(r * r)) * data.n_fit / max(data.n_fit - lo, 1)
    spec = replace(spec, a=lin.a, d=lin.d)
    nan = float("nan")
    nrmse = _nrmse_on(sim, data, data.split.test, data.std_test) if held else nan
    nrmse_val = _nrmse_on(sim, data, data.split.validation, data.std_val) if held else nan
    return _Fitted(spec, lin, v, sim, rss_fit, nrmse, nrmse_val)


# --------------------------------------------------------------------------- evidence


def _spectrum(r: np.ndarray, ts: float,
              cfg: ModelCheckConfig) -> tuple[np.ndarray, np.ndarray, tuple[float, ...]]:
    """Periodogram of the residual (Welch, Hann) with its main peaks' periods (s)."""
    x = fill_gaps(r)
    x = lsq_detrend(x)
    seg = cfg.welch_segment
    nper = int(min(x.size, seg if x.size >= 2 * seg else x.size))
    f, p = welch_spectra(x, nperseg=nper)  # scipy.signal.welch's numbers, vectorised
    ok = f > 0
    f, p = f[ok], p[ok]
    if p.size < 3 or not np.any(p > 0):
        return ts / f, p, ()
    pk, _ = find_peaks(p, prominence=cfg.peak_prominence * p.max())
    order = np.argsort(p[pk])[::-1][: cfg.max_peaks]
    peaks = tuple(float(ts / f[pk[i]]) for i in order)
    return ts / f, p, peaks


def _peak_frequency(r: np.ndarray, f0: float, cfg: ModelCheckConfig) -> float:
    """Refine a spectral peak near f0 (cycles/sample) on a zero-padded periodogram."""
    band = cfg.peak_band
    f = peak_frequency(r, (f0 * (1.0 - band), f0 * (1.0 + band)), pad=cfg.peak_pad)
    return f if np.isfinite(f) else f0


def _harmonic_of(p: float, p_lc: float, cfg: ModelCheckConfig) -> bool:
    if not (np.isfinite(p) and np.isfinite(p_lc)) or p_lc <= 0:
        return False
    # the valve's limit cycle leaves residual at its period and its low
    # harmonics; higher orders are dense enough to match any period
    for r in (p_lc / p, p / p_lc):
        k = round(r)
        if 1 <= k <= cfg.harmonic_orders and abs(r / k - 1.0) <= cfg.harmonic_tol:
            return True
    return False


def _slips(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples where the simulated valve starts to move after rest, and the direction."""
    dv = np.diff(v)
    moving = np.abs(dv) > _MOVING
    start = np.flatnonzero(moving[1:] & ~moving[:-1]) + 2
    return start, np.sign(dv[start - 1])


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "n/a"
    ax = abs(x)
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 10:
        return f"{x:.1f}"
    if ax >= 0.1:
        return f"{x:.2f}"
    return f"{x:.3g}"


#: The friction models' names in the model descriptions.
_VALVE_NAMES = {KERNEL_CHOUDHURY: "Choudhury", KERNEL_KANO: "Kano", KERNEL_TLBT: "He"}


def _describe(spec: _Spec, lin: LinearFit, ts: float, g: float) -> str:
    S = spec.S / g
    J = spec.J / g
    parts = [f"{_VALVE_NAMES[spec.kid]} valve S={_fmt(S)}, J={_fmt(J)}"]
    if spec.dS:
        parts[0] += f" (S drifting {_fmt((spec.S - spec.dS / 2) / g)} -> {_fmt((spec.S + spec.dS / 2) / g)})"
    if spec.beta:
        parts.append(f"installed characteristic beta={_fmt(spec.beta)}")
    K = float(np.sum(lin.coef[: lin.nb])) * g
    if lin.integrating:
        parts.append(f"integrator K={_fmt(K / ts)}/s, theta={_fmt((lin.d - 1) * ts)} s")
    else:
        tau = -ts / np.log(lin.a) if 0 < lin.a < 1 else 0.0
        b = lin.coef[: lin.nb]
        # the taps share a sign (engine.identify's fits): the zero-order hold
        # of a fractional dead time
        th = (lin.d - 1 + (b[-1] / K * g if (K and lin.nb > 1) else 0.0)) * ts
        parts.append(f"FOPDT K={_fmt(K)}, tau={_fmt(tau)} s, theta={_fmt(th)} s")
    if spec.f_dist is not None:
        parts.append(f"sinusoidal load {_fmt(ts / spec.f_dist)} s")
    if spec.quant is not None:
        parts.append(f"PV quantized at {_fmt(spec.quant[0])}")
    if spec.comp is not None:
        kind = "swinging-door" if spec.comp[0] == "swinging_door" else "dead-band"
        parts.append(f"{kind} archive, deviation {_fmt(spec.comp[1])}")
    return " + ".join(parts)


# --------------------------------------------------------------------------- extensions


def _best_of(cands: list[_Spec], data: _Data, search: str = "fixed") -> _Fitted | None:
    """The candidate of the lowest fit-part RSS (None for no candidate)."""
    best = None
    for sp in cands:
        f = _fit(sp, data, search=search, held=False)
        if best is None or f.rss_fit < best.rss_fit:
            best = f
    return best


def _best(first: _Spec, rest: list[_Spec], data: _Data) -> _Fitted:
    """:func:`_best_of` of a candidate list that is never empty."""
    best = _fit(first, data, search="fixed", held=False)
    other = _best_of(rest, data)
    return other if other is not None and other.rss_fit < best.rss_fit else best


def _ext_slip_jump(cur: _Fitted, data: _Data, ctx: _Context) -> tuple[str, _Fitted] | None:
    if cur.spec.J > 0 or cur.spec.S <= 0:
        return None
    S = cur.spec.S
    r = data.pv - cur.sim
    st, sg = _slips(cur.v)
    sg = sg[st < data.n_fit]
    st = st[st < data.n_fit]
    cfg = ctx.cfg
    ev = ""
    if st.size >= cfg.min_slips:
        K = float(cur.lin.coef[0])
        w_min = cfg.slip_window_min
        w = np.arange(cur.spec.d, cur.spec.d + max(w_min, int(ctx.per / cfg.slip_window_divisor)
                                                   if np.isfinite(ctx.per) else w_min))
        idx = np.clip(st[:, None] + w[None, :], 0, data.n_fit - 1)
        lead = np.nanmean(r[idx] * (sg * np.sign(K or 1.0))[:, None])
        ev = (f"after the {st.size} valve slips of the J=0 simulation the measured PV runs "
              f"{'ahead of' if lead > 0 else 'behind'} it by {_fmt(abs(lead) / (np.nanstd(r) or 1))} "
              f"residual std in the slip direction")
    else:
        ev = "the J=0 valve barely moves while the loop oscillates"
    # J and the linear part trade off (a larger jump with a smaller gain, a
    # slower lag): the J = 0 baseline's lag is biased by the jump it misses, so
    # every J of the coarse grid is fitted with the whole linear grid, then J is
    # refined with the best one's linear part fixed (development, class h seed
    # 8013110, the model's own valve with J = 0.9 S: pole 0.85 at J = 0, 0.96 at
    # the truth; with the J = 0 pole no J of the grid fits better than J = 0)
    step, w_fine, n_fine = cfg.slip_j_fine
    # a valve read as Kano's at J = 0 (the integrating structure's choice) is
    # also tried as Choudhury's at the prior band: a Choudhury valve that jumps
    # is nearer Kano's without the jump than its own
    bases = [cur.spec] + ([replace(cur.spec, kid=KERNEL_CHOUDHURY, S=ctx.S0)]
                          if cur.spec.kid != KERNEL_CHOUDHURY and ctx.S0 > 0 else [])
    # (an integrator has no pole to be biased: its delay is refitted nearby)
    search = "local" if cur.spec.integrating else "full"
    best = min((_fit(replace(b, J=float(b.S * r)), data, search=search, held=False)
                for b in bases for r in np.linspace(*cfg.slip_j_grid)), key=lambda f: f.rss_fit)
    S = best.spec.S
    fine = best.spec.J + step * S * np.linspace(-w_fine, w_fine, n_fine)
    best = _best_of([best.spec] + [replace(best.spec, J=float(j)) for j in fine if j > 0], data) or best
    out = _fit(best.spec, data, search="full")
    # the band is a prior (an ellipse or cluster estimate) and with J > 0 the
    # fit is very sensitive to it (a band a few per cent too wide freezes the
    # valve on cycles that barely pass it): try it either side at the chosen J
    alt = _best_of([replace(out.spec, S=float(S * f)) for f in cfg.slip_band_factors], data)
    if alt is not None and alt.rss_fit < out.rss_fit:
        fine = alt.spec.J + step * S * np.linspace(-w_fine, w_fine, n_fine)
        alt = _best_of([replace(alt.spec, J=float(j)) for j in fine if j > 0], data) or alt
        full = _fit(alt.spec, data, search="full")
        if full.rss_fit < out.rss_fit:
            out = full
    return ev, out


def _ext_drift(cur: _Fitted, data: _Data, ctx: _Context) -> tuple[str, _Fitted] | None:
    if cur.spec.dS != 0 or cur.spec.S <= 0:
        return None
    op = data.op[: data.n_fit]
    th = op.size // ctx.cfg.drift_evidence_parts
    a1 = float(np.nanstd(lsq_detrend(op[:th])))
    a3 = float(np.nanstd(lsq_detrend(op[-th:])))
    ev = (f"the OP oscillation changes over the fit part: std {_fmt(a1 / ctx.g)} in its first third, "
          f"{_fmt(a3 / ctx.g)} in the last")
    S = cur.spec.S
    # the band is a mid-record value (S - dS/2 at the first sample, S + dS/2 at
    # the last); the prior is the band where quantification measured it, over
    # the fit part (engine.diagnose): the drift keeps it at the fit part's centre
    def drifting(dS: float, c: float) -> _Spec:
        return replace(cur.spec, dS=dS, S=float(max(S + dS * c, _MIN_BAND * S)))

    reach, n_grid = ctx.cfg.drift_grid
    grid = S * np.linspace(-reach, reach, n_grid)
    grid = grid[grid != 0]
    c = 0.5 - 0.5 * data.n_fit / data.n
    cands = [drifting(float(x), c) for x in grid]
    best = _best(cands[0], cands[1:], data)
    step, n_fine = ctx.cfg.drift_fine
    fine = best.spec.dS + S * step * np.linspace(-1, 1, n_fine)
    best = _best_of([drifting(float(x), c) for x in fine if x], data) or best
    return ev, _fit(best.spec, data, search="full")


def _ext_disturbance(cur: _Fitted, data: _Data, ctx: _Context) -> tuple[str, _Fitted] | None:
    if cur.spec.f_dist is not None:
        return None
    cfg = ctx.cfg
    r = (data.pv - cur.sim)[: data.n_fit]
    _, p, peaks = _spectrum(r, 1.0, cfg)
    if not peaks:
        return None
    # the limit cycle is the simulation's own oscillation (the measured PV may
    # be dominated by the very load being looked for)
    p_lc = dominant_period(cur.sim[: data.n_fit])
    cand = [pk for pk in peaks[: cfg.load_peaks]
            if cfg.min_load_period < pk < data.n_fit / cfg.load_record_divisor]
    if not cand:
        return None
    # peaks unrelated to the simulated oscillation first; a harmonic one is
    # still tried (a load can drive the loop at its own period), and the
    # validation gain decides
    cand.sort(key=lambda pk: _harmonic_of(pk, p_lc, cfg))
    ts = data.ts
    best = None
    k_f = cfg.load_freq_steps
    for P in cand[: cfg.loads_tried]:
        f0 = _peak_frequency(r, 1.0 / P, cfg)
        # the frequency must be right to a fraction of a cycle over the held-out part
        fs = f0 + (cfg.load_freq_step / data.n) * np.arange(-k_f, k_f + 1)
        b = _best_of([replace(cur.spec, f_dist=float(f)) for f in fs if f > 0], data)
        if b is not None and (best is None or b.rss_fit < best.rss_fit):
            best = b
    if best is None or best.spec.f_dist is None:
        return None
    f0 = best.spec.f_dist
    # share of the residual's power within +-10 % of the peak frequency
    rd = lsq_detrend(fill_gaps(r))
    fr, pr = welch_spectra(rd, nperseg=rd.size, window="boxcar", noverlap=0)  # scipy.signal.periodogram's
    band = (fr > (1.0 - cfg.load_share_band) * f0) & (fr < (1.0 + cfg.load_share_band) * f0)
    share = float(pr[band].sum() / pr.sum()) if pr.sum() > 0 else 0.0
    ev = (f"residual has a {_fmt(ts / f0)} s peak ({100 * share:.0f} % of its power) that the valve "
          "model driven by the measured OP does not produce")
    if np.isfinite(p_lc):
        if _harmonic_of(1.0 / f0, p_lc, cfg):
            ev += (f"; the simulation swings at {_fmt(p_lc * ts)} s as well: the controller follows a "
                   "load rather than the valve making the cycle")
        else:
            ev += f", not harmonically related to the {_fmt(p_lc * ts)} s oscillation of the simulation"
    return ev, _fit(best.spec, data, search="wide")


def _integrating_evidence(cur: _Fitted, data: _Data, ctx: _Context) -> str:
    """The integrator's evidence: the residual's correlation with the running integral of the valve."""
    r = (data.pv - cur.sim)[: data.n_fit]
    v = cur.v[: data.n_fit]
    iv = np.cumsum(v - np.mean(v))
    ok = np.isfinite(r)
    c = float(np.corrcoef(r[ok], iv[ok])[0, 1]) if ok.sum() > ctx.cfg.min_corr_samples and np.std(iv) > 0 else 0.0
    return (f"the residual follows the running integral of the valve position (r = {_fmt(abs(c))}): "
            "PV keeps moving while the valve rests off its mean")


def _ext_integrating(cur: _Fitted, data: _Data, ctx: _Context) -> tuple[str, _Fitted] | None:
    if cur.spec.integrating:
        return None
    return _integrating_evidence(cur, data, ctx), _fit(replace(cur.spec, integrating=True), data, search="full")


def _ext_nonlinearity(cur: _Fitted, data: _Data, ctx: _Context) -> tuple[str, _Fitted] | None:
    if cur.spec.beta != 0.0:
        return None
    r = (data.pv - cur.sim)[: data.n_fit]
    v = cur.v[: data.n_fit]
    ok = np.isfinite(r)
    cfg = ctx.cfg
    if np.ptp(v) <= 0 or ok.sum() < cfg.min_nonlinearity_samples:
        return None
    X = np.vstack([np.ones(ok.sum()), v[ok], v[ok] ** 2]).T
    beta, *_ = np.linalg.lstsq(X, r[ok], rcond=None)
    r2 = 1 - np.var(r[ok] - X @ beta) / (np.var(r[ok]) or 1.0)
    lo, hi = np.percentile(v, list(cfg.operating_percentiles))
    if hi - lo < cfg.min_operating_range:
        # over a narrow operating range any characteristic is locally linear
        return None
    g = ctx.g
    ev = (f"the residual depends on the operating point: a quadratic in the valve position "
          f"({_fmt(lo / g)} to {_fmt(hi / g)}) explains {100 * r2:.0f} % of it")
    betas = np.array(cfg.beta_grid)
    cands = [replace(cur.spec, beta=float(b)) for b in betas]
    best = _best(cands[0], cands[1:], data)
    fine = np.clip(best.spec.beta * np.array(cfg.beta_fine), -cfg.max_beta, cfg.max_beta)
    best = _best_of([best.spec] + [replace(cur.spec, beta=float(b)) for b in fine], data) or best
    return ev, _fit(best.spec, data, search="full")


def _ext_quantization(cur: _Fitted, data: _Data, ctx: _Context) -> tuple[str, _Fitted] | None:
    arc = ctx.archive
    if cur.spec.quant is not None or cur.spec.comp is not None or not arc.quantized:
        return None
    q, off, levels = arc.step, arc.offset, arc.levels
    ev = (f"PV takes only {levels} levels spaced {_fmt(q)} "
          f"({_fmt(q / (np.nanstd(data.pv[: data.n_fit]) or 1))} of its std)")
    # the linear part does not depend on the read-back: the model's error is
    # chosen on the fit part from the current simulation
    _, lo = _valve_and_burn_in(cur.spec, data)
    y, x = data.pv[lo: data.n_fit], cur.sim[lo: data.n_fit]
    rss = [float(np.nansum((y - _quantize(x, q, off, f * q)) ** 2)) for f in ctx.cfg.quant_sigma_grid]
    sigma = ctx.cfg.quant_sigma_grid[int(np.argmin(rss))] * q
    return ev, _fit(replace(cur.spec, quant=(q, off, sigma)), data, search="fixed")


def _ext_compression(cur: _Fitted, data: _Data, ctx: _Context) -> tuple[str, _Fitted] | None:
    arc = ctx.archive
    if cur.spec.comp is not None or cur.spec.quant is not None or not arc.compressed:
        return None
    kind, E0, share = arc.kind, arc.deviation, arc.share
    n_pts = int(data.archived_pts.sum()) if data.archived_pts is not None else 0
    if kind == "deadband":
        ev = (f"{100 * share:.0f} % of PV samples repeat the previous value although PV is not on a "
              f"lattice; it moves in jumps of at least {_fmt(E0)} ({n_pts} stored points): "
              "a dead-band archive")
    else:
        ev = (f"{100 * share:.0f} % of PV samples lie on straight lines between {n_pts} stored "
              "points: a swinging-door archive read back interpolated")
    return ev, _fit(replace(cur.spec, comp=(kind, float(E0))), data, search="full")


_EXTENSIONS = {
    "slip_jump": _ext_slip_jump,
    "external_disturbance": _ext_disturbance,
    "integrating_process": _ext_integrating,
    "valve_nonlinearity": _ext_nonlinearity,
    "quantization": _ext_quantization,
    "historian_compression": _ext_compression,
    "stiction_drift": _ext_drift,
}


def _extension_sentence(cause: str, spec: _Spec, before: float, after: float, ts: float,
                        g: float) -> str:
    nan = float("nan")
    what = {
        "slip_jump": lambda: f"freed the slip jump: J = {_fmt(spec.J / g)} (S = {_fmt(spec.S / g)})",
        "external_disturbance": lambda: f"added a sinusoidal load of period {_fmt(ts / (spec.f_dist or nan))} s",
        "integrating_process": lambda: ("replaced the first-order lag by an integrator with dead time"
                                        + (f" ({_VALVE_NAMES[spec.kid]} valve, S = {_fmt(spec.S / g)})"
                                           if spec.kid != KERNEL_CHOUDHURY else "")),
        "valve_nonlinearity": lambda: (
            f"added an installed characteristic ({'equal-percentage' if spec.beta > 0 else 'quick-opening'}"
            f"-like, beta = {_fmt(spec.beta)}: gain x{_fmt(np.exp(abs(spec.beta)) if spec.beta else 1.0)} "
            f"across the span)"),
        "quantization": lambda: f"quantized the simulated PV at {_fmt(spec.quant[0] if spec.quant else nan)}",
        "historian_compression": lambda: (
            f"fitted the process on the stored points only and read the simulated PV back "
            f"through the archive ({'held between' if spec.comp and spec.comp[0] == 'deadband' else 'interpolated between'} "
            f"its time stamps)"),
        "stiction_drift": lambda: (f"let S drift linearly from {_fmt((spec.S - spec.dS / 2) / g)} "
                                   f"to {_fmt((spec.S + spec.dS / 2) / g)}"),
    }[cause]()
    return f"{what}, test NRMSE {before:.2f} -> {after:.2f}"


def _as_finding(cause: str, ev: str, fitted: _Fitted, cur: _Fitted, ts: float, g: float) -> Finding:
    """The finding of ``fitted`` extending ``cur``: gains on the test part (reported) and validation."""
    return Finding(
        cause=cause, evidence=ev,
        extension=_extension_sentence(cause, fitted.spec, cur.nrmse, fitted.nrmse, ts, g),
        nrmse_before=float(cur.nrmse), nrmse_after=float(fitted.nrmse),
        gain=float(1 - fitted.nrmse / cur.nrmse),
        gain_validation=float(1 - fitted.nrmse_val / cur.nrmse_val))


def _integrating_structure(base: _Fitted, data: _Data,
                           ctx: _Context) -> list[tuple[str, str, _Fitted]]:
    """The integrating process where the data choose it over the self-regulating baseline.

    Issue 16 deliverable 2: whatever the loop's tag says, the integrator (running
    sum, input offset, dead time; :func:`engine.linear_fit.fit_linear`) and the
    baseline's first-order lag are both fitted on the fit part and compared on
    the validation part. The two have as many parameters (the integrator's
    input offset in place of the lag's pole), so the structure is a choice
    between equals, made before any extension competes with it (a slow lag,
    tau of several cycles, and an integrator fit a few cycles almost alike;
    another cause's extension on the lag would win the first round and leave
    the integrator a model it no longer improves).

    Both structures get the same valve: the friction model (``structure_kernels``:
    Choudhury's and Kano's) and the band (the prior times ``structure_bands``)
    of the lowest fit-part RSS for each. An integrator keeps every valve error
    as a lasting offset, so it predicts only with the valve model that fits
    (development, class h seed 8013003, a He valve on a level loop: validation
    NRMSE of the integrator 0.97 on Choudhury's valve, 0.10 on Kano's or the
    true valve position; the lag 0.32 and 0.14). The
    gate is the search's own ``min_gain`` (0.10) over the better of the
    baseline and the lag with that valve: at 0.05 ISDB PAP7, an external
    disturbance by the database's description, was called integrating
    (validation gain 0.08, test -1.00).

    Returns ``[(cause, evidence, fitted)]``, empty where the self-regulating
    baseline explains the validation part about as well.
    """
    cfg = ctx.cfg
    S = base.spec.S
    if S > 0:
        bands = [S * f for f in cfg.structure_bands]
    else:
        # no prior band: a linear valve, and bands read off OP's swing
        lo, hi = np.nanpercentile(data.op[: data.n_fit], list(cfg.operating_percentiles))
        bands = [0.0] + [float(hi - lo) * f for f in cfg.structure_blind_bands]
    specs = [replace(base.spec, S=float(b), kid=k) for k in cfg.structure_kernels for b in bands]

    def best(integrating: bool) -> _Fitted:
        # the lag's valve is chosen on the baseline's linear part (its pole and
        # delay move little with the valve), the integrator's over its delays
        search = "full" if integrating else "fixed"
        fits = (_fit(replace(sp, integrating=integrating), data, search=search, held=False) for sp in specs)
        return _fit(min(fits, key=lambda f: f.rss_fit).spec, data, search="full")

    integ, lag = best(True), best(False)
    b = min(base.nrmse_val, lag.nrmse_val)
    a = integ.nrmse_val
    if not (np.isfinite(a) and np.isfinite(b)) or b <= 0 or 1 - a / b < cfg.min_gain:
        return []
    return [("integrating_process", _integrating_evidence(base, data, ctx), integ)]


def _n_eff(r: np.ndarray, cfg: ModelCheckConfig) -> float:
    """Effective number of independent samples of a residual.

    ``n / (1 + 2 sum_k (1 - k/M) rho_k)`` with a Bartlett window of M lags: the
    residual of a simulation is strongly autocorrelated; an oscillatory one
    less so than its lag-1 correlation suggests.
    """
    r = r[np.isfinite(r)]
    n = r.size
    if n < cfg.n_eff_min_samples:
        return float(max(n, 1))
    r = r - r.mean()
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    R = np.fft.irfft(np.abs(np.fft.rfft(r, nfft)) ** 2)[:n]
    if R[0] <= 0:
        return float(n)
    rho = R / R[0]
    M = int(min(n // cfg.n_eff_lag_divisor, cfg.n_eff_max_lags))
    k = np.arange(1, M + 1)
    tau = 1.0 + 2.0 * float(np.sum((1 - k / (M + 1)) * rho[1:M + 1]))
    return float(np.clip(n / max(tau, 1.0), cfg.n_eff_floor, n))


def _dm_z(before: _Fitted, after: _Fitted, data: _Data) -> float:
    """Diebold-Mariano statistic of ``after``'s improvement on the validation part.

    ``mean(d) / sqrt(var(d) / n_eff(d))`` with ``d = r_before^2 - r_after^2``
    (Diebold & Mariano 1995, J. Business & Economic Statistics 13, 253-263):
    both models are out of sample there, so the paired loss differential tests
    whether the improvement is more than the validation part's own noise;
    its autocorrelation is counted by :func:`_n_eff` (Bartlett window).
    """
    d = data.split.validation_of((data.pv - before.sim) ** 2 - (data.pv - after.sim) ** 2)
    d = d[np.isfinite(d)]
    sd = float(np.std(d)) if d.size > 1 else 0.0
    if sd <= 0:
        return 0.0
    return float(np.mean(d) / (sd / np.sqrt(_n_eff(d, data.cfg))))


def _evidenced(cause: str, arc: ArchiveFlags) -> bool:
    """The archive detector (engine.archive) itself shows the cause: a coarse lattice or a compressed archive.

    A lattice the values sit on exactly, or samples held or on straight lines
    between stored points, is a fact of the stored series that no refit and
    no noise produces; the data-quality warnings read the same flags
    (``pv_quantized``, ``compressed``). Such a cause is named on the
    detector's evidence where the read-back model fits the validation part
    better by ``evidenced_min_gain``: the quantized or read-back simulation gains little where
    the rest of the model misses more than a lattice step (development: 0 of
    22 quantized loops named with the gate of the other causes).
    """
    return (cause == "quantization" and arc.coarse) or (cause == "historian_compression" and arc.compressed)


def _keep(before: _Fitted, after: _Fitted, cause: str, data: _Data, *, evidenced: bool = False) -> bool:
    """The gate, the significance and the information criterion, on the validation part only.

    ``evidenced`` (:func:`_evidenced`): the detector's flag stands for the gate,
    the significance and the criterion; the validation gain must be positive.
    """
    b, a = before.nrmse_val, after.nrmse_val
    if not (np.isfinite(a) and np.isfinite(b)) or b <= 0:
        return False
    gain = 1 - a / b
    if evidenced:
        return gain >= data.cfg.evidenced_min_gain
    if gain < data.cfg.min_gain or a > data.cfg.max_explained_nrmse:
        return False
    n_eff = _n_eff(data.split.validation_of(data.pv - before.sim), data.cfg)
    dbic = n_eff * 2 * np.log(a / b) + _EXTRA_PARAMS[cause] * np.log(n_eff)
    return bool(dbic < 0) and _dm_z(before, after, data) >= data.cfg.min_dm_z


def _band_reference(cur: _Fitted, data: _Data, cfg: ModelCheckConfig) -> _Fitted:
    """The J = 0 model with the prior band re-tuned (``band_factors``): what an extension must beat.

    The band is quantification's estimate, a prior; a model that fits better
    only because its band moved names no cause (the slip jump re-tunes the band
    around its J, the drift moves it over the record). Candidates are compared
    on the fit part (linear part fixed), the best refitted in full; the baseline
    itself where no band does better on the fit part.
    """
    if cur.spec.S <= 0 or cur.spec.J or cur.spec.dS:
        return cur
    S = cur.spec.S
    alt = _best_of([replace(cur.spec, S=float(S * f)) for f in cfg.band_factors], data)
    if alt is None or alt.rss_fit >= cur.rss_fit:
        return cur
    # the fit is very sensitive to the band (8 % too wide: NRMSE 0.02 -> 0.13 on a
    # clean thesis loop): refine between the grid's points
    step, k = cfg.band_fine
    fine = [alt.spec.S * (1 + step * i) for i in range(-k, k + 1) if i]
    alt = _best_of([alt.spec] + [replace(cur.spec, S=float(x)) for x in fine], data) or alt
    full = _fit(alt.spec, data, search="full")
    return full if full.nrmse_val < cur.nrmse_val else cur


def _baseline(contract: _Fitted, data: _Data, cfg: ModelCheckConfig) -> _Fitted:
    """The baseline's valve re-identified on the fit part where the prior band's simulation misses the data.

    The prior band (quantification's S; 0 where diagnose found none) is a
    prior, and without a valve position it is often far off on a Kano or He
    valve: the contract baseline's linear part then absorbs the valve's error
    (a lag of thousands of seconds, a dead time of half the period) and no
    single extension can gain on it. The friction models
    ``structure_kernels`` at the prior times ``band_factors`` (or, with no
    prior, OP's 5-95 percentile swing times ``structure_blind_bands``) are
    compared on the fit part's RSS with the contract baseline's linear part
    fixed, the best refined as in :func:`_band_reference` and refitted in full;
    it replaces the contract baseline only where it predicts the validation
    part better (the test part never chooses).
    """
    S = contract.spec.S
    if S > 0:
        bands = [S] + [S * f for f in cfg.band_factors]
    else:
        lo, hi = np.nanpercentile(data.op[: data.n_fit], list(cfg.operating_percentiles))
        bands = [0.0] + [float(hi - lo) * f for f in cfg.structure_blind_bands]
    cands = [replace(contract.spec, S=float(b), kid=k) for k in cfg.baseline_kernels for b in bands
             if not (b == S and k == contract.spec.kid)]
    alt = _best_of(cands, data)
    if alt is None or alt.rss_fit >= contract.rss_fit:
        return contract
    if alt.spec.S > 0:
        step, k = cfg.band_fine
        fine = [alt.spec.S * (1 + step * i) for i in range(-k, k + 1) if i]
        alt = _best_of([alt.spec] + [replace(alt.spec, S=float(x)) for x in fine], data) or alt
    full = _fit(alt.spec, data, search="full")
    return full if full.nrmse_val < contract.nrmse_val else contract


# --------------------------------------------------------------------------- what stays unexplained

#: Test NRMSE of the final model above which the report says the model does not
#: explain the loop (issue 16 deliverable 6: the simulation then misses half
#: the PV's spread or more; no measurement chose it).
UNEXPLAINED_NRMSE = 0.5


def unexplained_note(nrmse: float, r: np.ndarray, ts: float, limit_cycle_s: float = float("nan"),
                     *, threshold: float = UNEXPLAINED_NRMSE, cfg: ModelCheckConfig | None = None) -> str:
    """The sentence for a loop the searched model does not explain, or "".

    Parameters
    ----------
    nrmse : float
        The final model's test-part NRMSE (the reported figure the sentence is about).
    r : ndarray
        The final model's residual ``pv - pv_sim`` on the fit and validation
        parts (the test part only reports; it never shapes the sentence's numbers).
    ts : float
        Sampling time of ``r``, seconds.
    limit_cycle_s : float
        The loop's dominant period (s), to say whether the residual's peak is it.
    threshold : float
        ``UNEXPLAINED_NRMSE``.
    cfg : ModelCheckConfig, optional
        Its Welch segment and harmonic tolerance (default settings if omitted).

    Returns
    -------
    str
        ``"the model does not explain this loop: residual peak at 65 s, 40 %
        of its power ..."``: the Welch periodogram's strongest peak of the
        residual and its share of the residual's power within +-10 % of the
        peak's frequency (at least the bins either side), or "" where the
        final NRMSE is at most ``threshold`` (or not finite).
    """
    if not (np.isfinite(nrmse) and nrmse > threshold):
        return ""
    cfg = ModelCheckConfig() if cfg is None else cfg
    head = f"the model does not explain this loop (test NRMSE {nrmse:.2f} after the search)"
    r = r[np.isfinite(r)] if np.isfinite(r).sum() >= 20 else r
    if r.size < 20:
        return head
    period_s, p, peaks = _spectrum(r, ts, cfg)
    if not peaks or not np.any(p > 0):
        return head + ": its residual has no spectral peak"
    f = 1.0 / period_s
    f0 = 1.0 / peaks[0]
    df = float(np.median(np.diff(f))) if f.size > 1 else 0.0
    band = np.abs(f - f0) <= max(0.1 * f0, 1.5 * df)
    share = float(p[band].sum() / p.sum())
    out = f"{head}: residual peak at {_fmt(peaks[0])} s, {100 * share:.0f} % of its power"
    if _harmonic_of(peaks[0], limit_cycle_s, cfg):
        out += f", at the loop's {_fmt(limit_cycle_s)} s oscillation or its harmonic"
    elif np.isfinite(limit_cycle_s):
        out += f", unrelated to the loop's {_fmt(limit_cycle_s)} s oscillation"
    return out + " (fit and validation parts)"


# --------------------------------------------------------------------------- public


def check_model(loop: Loop, S: float, *, config: ModelCheckConfig | None = None,
                split: Split | None = None) -> ModelCheck:
    """Fit the contract's baseline, find where it disagrees with the data, and why.

    Parameters
    ----------
    loop : Loop
        The loop (pv, op, ts; NaN gaps allowed). MV is not used: the check
        works from OP and PV as the historian gives them.
    S : float
        Stiction band from quantification, OP units (% of span). 0 means no
        stiction (a linear valve).
    config : ModelCheckConfig, optional
    split : Split, optional
        The loop's fit / validation / test split over its ``loop.n`` samples
        (``engine.diagnose`` makes it once per loop); default
        ``make_split(loop.n, train_fraction=config.fit_fraction)``.

    Returns
    -------
    ModelCheck

    Notes
    -----
    The simulation is output-error: the measured OP drives the valve model and
    the process, and the simulated PV is never corrected by the measured one,
    so the held-out score is what the model alone predicts. For a given pole
    and dead time the simulated PV is linear in the process gain, the bias and
    any load amplitudes, so those are exact least-squares estimates on the fit
    part; the pole and dead time are searched (grid, then Brent). The bias
    absorbs the unknown operating point of PV (it is fitted on the fit part
    only, so an offset that drifts into the held-out part counts against the
    model, as it should). The period (and with it the decimation and the
    delay grid), OP's span mapping and the archive's lattice and kind are read
    from the fit part too: replacing the test part changes the reported
    NRMSE and gains and nothing else.

    Examples
    --------
    >>> import numpy as np
    >>> from engine.types import Loop
    >>> rng = np.random.default_rng(0)
    >>> op = 50 + np.cumsum(rng.normal(0, 0.3, 3000))
    >>> pv = 0.5 * np.convolve(op - 50, np.ones(5) / 5, mode="full")[:3000]
    >>> mc = check_model(Loop(pv=pv + rng.normal(0, 0.01, 3000), op=op), S=0.0)
    >>> mc.findings
    ()
    """
    cfg = config or ModelCheckConfig()
    if not isinstance(loop, Loop):
        raise InputError(f"loop must be an engine.types.Loop, got {type(loop).__name__}")
    if S is None or not np.isfinite(S) or S < 0:
        raise InputError(f"loop {loop.name!r}: S must be a finite band >= 0 in OP units, got {S!r}")
    ok = np.isfinite(loop.op) & np.isfinite(loop.pv)
    if ok.sum() < cfg.min_samples:
        raise InsufficientData(
            f"loop {loop.name!r}: the model check needs >= {cfg.min_samples} samples with finite op and pv, "
            f"got {int(ok.sum())}")
    if not np.isfinite(loop.op).any() or np.nanstd(loop.op) == 0:
        raise InputError(f"loop {loop.name!r}: op is constant; a manual or stuck loop has no model to check")

    split = split if split is not None else make_split(loop.n, train_fraction=cfg.fit_fraction)
    if split.n != loop.n:
        raise InputError(f"loop {loop.name!r}: the split is over {split.n} samples, the loop has {loop.n}")
    n_ok_fit = int(split.fit_of(ok).sum())
    if n_ok_fit < cfg.min_fit_samples:
        raise InsufficientData(
            f"loop {loop.name!r}: the model check fits on the first {split.fit_stop} samples, which hold "
            f"{n_ok_fit} with finite op and pv (>= {cfg.min_fit_samples} needed); supply a record with fewer "
            "gaps at its start")
    op_filled = fill_gaps(loop.op)
    _, c_op, g = op_to_span(split.fit_of(op_filled))
    op_full = op_filled if (c_op, g) == (50.0, 1.0) else (op_filled - c_op) * g + 50.0
    pv_full = np.asarray(loop.pv, float)
    per_full = dominant_period(split.fit_of(pv_full))
    q = decimation_factor(loop.n, per_full, max_samples=cfg.max_samples,
                          min_period_samples=cfg.min_period_samples)
    op = np.ascontiguousarray(op_full[::q])
    pv = np.ascontiguousarray(pv_full[::q])
    ts = loop.ts * q
    n = op.size
    sq = split.decimated(q)
    n_fit = sq.fit_stop
    per = per_full / q if np.isfinite(per_full) else float("nan")
    default_delay, tau_max = search_grids(n_fit, per)
    max_delay = default_delay if cfg.max_delay is None else cfg.max_delay
    max_delay = int(min(max_delay, n_fit // LINEAR_FIT.delay_record_divisor))
    delays = np.arange(1, max_delay + 1)
    poles = tau_grid(tau_max, LINEAR_FIT.n_poles)
    data = _Data(op, pv, ts, sq, delays, poles, cfg)
    data.op_full, data.q = np.ascontiguousarray(op_full), q
    ctx = _Context(per=per, cfg=cfg, g=g, archive=detect_archive(split.fit_of(pv_full)), S0=float(S) * g)
    if ctx.archive.compressed:
        data.set_archive(ctx.archive.kind, ArchiveConfig())

    base = _fit(_Spec(S=float(S) * g), data, search="full")
    if cfg.baseline_valve or (cfg.baseline_blind and S == 0):
        base = _baseline(base, data, cfg)
    base_step = ModelStep(_describe(base.spec, base.lin, ts, g), base.nrmse, base.sim, base.nrmse_val)
    cur = base
    steps = [base_step]
    findings: list[Finding] = []
    used: set[str] = set()
    live = set(CAUSES)
    # the process's structure is chosen first: every other extension is then
    # tried on the process the data say it is
    for cause, ev, fitted in (_integrating_structure(base, data, ctx) if cfg.max_steps > 0 else []):
        findings.append(_as_finding(cause, ev, fitted, cur, ts, g))
        cur = fitted
        used.add(cause)
        steps.append(ModelStep(_describe(cur.spec, cur.lin, ts, g), cur.nrmse, cur.sim, cur.nrmse_val))
    # each round's extensions must also beat the current model with its band
    # re-tuned (fitted where one first beats the current model)
    ref: _Fitted | None = None
    for _ in range(cfg.max_steps - len(findings)):
        best = None
        gained = set()
        for cause in CAUSES:
            if cause in used or cause not in live:
                continue
            out = _EXTENSIONS[cause](cur, data, ctx)
            if out is None:
                continue
            ev, fitted = out
            if fitted.nrmse_val < cur.nrmse_val:
                gained.add(cause)
            evidenced = _evidenced(cause, ctx.archive)
            if not _keep(cur, fitted, cause, data, evidenced=evidenced):
                continue
            if not evidenced:
                ref = _band_reference(cur, data, cfg) if ref is None else ref
                if ref is not cur and not _keep(ref, fitted, cause, data):
                    continue
            if best is None or fitted.nrmse_val < best[2].nrmse_val:
                best = (cause, ev, fitted)
        if best is None:
            break
        # the next round retries only the extensions that improved on this
        # model at all: one that made the validation fit worse here will not
        # pay for its parameter on top of a better model
        live = gained
        cause, ev, fitted = best
        # every round's extensions must beat the new model with its band
        # re-tuned too (a slip jump after a compression finding re-tunes the
        # band around its J: credited to J without this)
        ref = None
        used.add(cause)
        findings.append(_as_finding(cause, ev, fitted, cur, ts, g))
        cur = fitted
        steps.append(ModelStep(_describe(cur.spec, cur.lin, ts, g), cur.nrmse, cur.sim, cur.nrmse_val))

    findings.sort(key=lambda f: -f.gain)
    residual = pv - base.sim
    period_s, power, peaks = _spectrum(residual, ts, cfg)
    t = loop.t0 + loop.ts * q * np.arange(n)
    # the final linear part in the loop's own sampling time and OP units
    proc = fit_process(cur.lin, q, loop.ts)
    unexplained = unexplained_note(cur.nrmse, sq.train_of(pv - cur.sim)[_valve_and_burn_in(cur.spec, data)[1]:],
                                   ts, per * ts if np.isfinite(per) else float("nan"),
                                   cfg=cfg)
    still = [name for name, std in (("validation", data.std_val), ("test", data.std_test)) if not np.isfinite(std)]
    if still:
        # where LoopScope cannot tell it says so: a part with one PV value scores no model
        unexplained = (f"PV holds one value over the {' and '.join(still)} part"
                       f"{'s' if len(still) > 1 else ''}: no model can be scored there"
                       + (", so the check names no cause" if "validation" in still else
                          ", so the test NRMSE is undefined")
                       + (f"; {unexplained}" if unexplained else ""))
    return ModelCheck(
        baseline=base_step, findings=tuple(findings), final=steps[-1], steps=tuple(steps),
        t=t, t_split=float(t[sq.validation_stop]), t_validation=float(t[n_fit]), pv=pv,
        op=np.asarray(loop.op, float)[::q],
        baseline_sim=base.sim, final_sim=cur.sim, residual=residual,
        valve=(base.v - 50.0) / g + c_op, period_s=period_s, power=power,
        peaks_s=peaks, limit_cycle_s=float(per * ts) if np.isfinite(per) else float("nan"),
        decimation=q, S=float(cur.spec.S / g), J=float(cur.spec.J / g),
        K=proc.K * g, tau=proc.tau, theta=proc.theta,
        process=(tuple(x * g for x in proc.num), proc.den, proc.delay, proc.ts),
        unexplained=unexplained,
    )
