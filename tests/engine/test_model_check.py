"""Tests of engine.model_check: hide one effect in a simulated loop, require it named.

The loops come from a closed-loop generator written here, per sample in plain
Python (independent of the code under test): PI controller in velocity form,
a Choudhury valve written here from the thesis's description (section 3.4.2,
eq. 3.4; not engine.valves' kernel, the one the check fits; one sample at a
time, so the band may drift), an installed characteristic, a
process (FOPDT, the thesis's
G(z) = (1.45z - 1)/(z^4 - 0.8z^3), or an integrator), a sinusoidal load,
measurement noise, quantization and historian compression. No MV is given to
the check. Expected answers are the hidden effects, never read from the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.errors import InputError, InsufficientData
from engine.model_check import CAUSES, ModelCheckConfig, check_model
from engine.types import Loop

N = 4000

#: process name -> (num, den, delay); y[k] = -den[1:] y + num u[k-delay-j]
PROCESSES = {
    "thesis": ([1.45, -1.0], [1.0, -0.8], 3),
    "fopdt": ([1.5 * (1 - math.exp(-1 / 8.0))], [1.0, -math.exp(-1 / 8.0)], 4),
    "fopdt_slow": ([0.8 * (1 - math.exp(-1 / 20.0))], [1.0, -math.exp(-1 / 20.0)], 6),
    "integrating": ([0.02], [1.0, -1.0], 3),
}

#: (Kc, Ti) tunings per process
TUNINGS = {
    "thesis": [(0.15, 1.0), (0.1, 1.0)],
    "fopdt": [(0.4, 10.0), (0.25, 6.0)],
    "fopdt_slow": [(0.5, 20.0)],
    "integrating": [(3.0, 80.0), (2.0, 60.0)],
}


class ChoudhuryValve:
    """Choudhury et al. (2005) stiction model as the thesis describes it (3.4.2, eq. 3.4).

    The input x is clipped to 0-100 %. Where the sign of its slope changes
    (+1 <-> -1, or to or from 0) or stays 0, the valve holds; a moving valve
    that meets one sticks and keeps the input it stuck at, ``x_ss``, "in memory
    until the valve gets stuck again", with the direction it last moved. A
    stuck valve slips when the cumulative change ``x - x_ss`` exceeds S against
    that direction (it reverses) or J along it (it restarts); moving, it
    follows ``y = x - sign(slope) (S - J) / 2``, its slope the slip's direction
    from the slip on. Starts stuck at ``x0``.
    """

    def __init__(self, x0: float) -> None:
        self.y = self.x_prev = self.x_ss = float(x0)
        self.sign_prev = 0.0
        self.stuck = True
        self.d_last = 0.0

    def step(self, x: float, S: float, J: float) -> float:
        x = min(max(x, 0.0), 100.0)
        sgn = float(np.sign(x - self.x_prev))
        if sgn != self.sign_prev or sgn == 0.0:
            if not self.stuck:
                self.stuck, self.x_ss, self.d_last = True, self.x_prev, self.sign_prev
        elif self.stuck:
            dev = x - self.x_ss
            reverses = self.d_last != 0.0 and dev * self.d_last < 0.0
            if abs(dev) > (S if reverses else J):
                # it slips the way the input pushed, and moves that way: an input
                # slope against it at the next sample is a reversal (it sticks)
                self.stuck, sgn = False, float(np.sign(dev))
                self.y = min(max(x - sgn * (S - J) / 2.0, 0.0), 100.0)
        else:
            self.y = min(max(x - sgn * (S - J) / 2.0, 0.0), 100.0)
        self.x_prev, self.sign_prev = x, sgn
        return self.y


def test_the_generators_valve_sticks_and_slips_as_the_thesis_says():
    """Thesis Fig. 3.1 on ramps of 0.5 % per sample with pauses (S = 6, J = 2):
    moving, the valve follows (S - J) / 2 = 2 behind the input; after a stop it
    restarts the same way once the input has gone J past where it stuck, and
    reverses once it has gone S back; each slip jumps J (plus the last step)."""
    v = ChoudhuryValve(50.0)

    def ramp(x0: float, dx: float, n: int) -> list[float]:
        return [v.step(x0 + dx * k, 6.0, 2.0) for k in range(1, n + 1)]

    first = ramp(50.0, 0.5, 10)                     # 50.5 .. 55 from rest at 50
    assert first[:4] == [50.0] * 4                  # stuck while x - x_ss <= J
    assert first[-1] == pytest.approx(55.0 - 2.0)   # moving: x - (S - J) / 2
    assert ramp(55.0, 0.0, 3) == [53.0] * 3         # the input stops: stuck at x_ss = 55
    again = ramp(55.0, 0.5, 6)                      # 55.5 .. 58: the same direction
    assert again[:4] == [53.0] * 4                  # until x - x_ss > J (x = 57.5)
    assert again[4] - 53.0 == pytest.approx(2.0 + 0.5)
    ramp(58.0, 0.0, 2)                              # stuck again at 56, x_ss = 58
    back = ramp(58.0, -0.5, 14)                     # 57.5 .. 51: a reversal
    assert back[:12] == [56.0] * 12                 # needs x_ss - x > S (x = 51.5)
    assert 56.0 - back[12] == pytest.approx(2.0 + 0.5)
    assert back[13] == pytest.approx(51.0 + 2.0)    # moving down: x + (S - J) / 2


def _char(mv: float, kind: str) -> float:
    if kind == "equal_percentage":
        return 100.0 * 30.0 ** (mv / 100.0 - 1.0)
    if kind == "quick_opening":
        return 100.0 * math.sqrt(max(mv, 0.0) / 100.0)
    return mv


def _swinging_door(x: np.ndarray, E: float) -> np.ndarray:
    """Swinging-door compression (Bristol 1990) read back interpolated, one door per stored point.

    From stored point a the door's upper and lower slopes to ``x +- E`` narrow
    sample by sample (a running min and max); at the first sample where they
    cross, the sample before it is stored and the next door opens there.
    """
    n = x.size
    stored = [0]
    while True:
        a = stored[-1]
        dt = np.arange(1, n - a)
        upper = np.minimum.accumulate((x[a + 1:] + E - x[a]) / dt)
        lower = np.maximum.accumulate((x[a + 1:] - E - x[a]) / dt)
        shut = np.flatnonzero(lower > upper)
        if shut.size == 0:
            break
        stored.append(a + int(shut[0]))
    idx = np.unique(np.r_[stored, n - 1])
    return np.interp(np.arange(n), idx, x[idx])


def setpoint_steps(n: int, lo: float, hi: float, every: int, seed: int) -> np.ndarray:
    """Random setpoint levels in [lo, hi], held for ``every`` samples."""
    rng = np.random.default_rng(seed)
    return np.repeat(rng.uniform(lo, hi, n // every + 1), every)[:n]


def closed_loop(n: int = N, *, process: str = "fopdt", tuning: int = 0, S: float = 4.0,
                J: float = 0.0, S_end: float | None = None, noise: float = 0.02, seed: int = 0,
                sp: np.ndarray | None = None, characteristic: str = "linear",
                dist_amp: float = 0.0, dist_period: float = 97.0, q: float = 0.0,
                compress: str | None = None, E: float = 0.0, op0: float = 50.0,
                warmup: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Simulate PI + Choudhury valve + process; returns (op, pv, mv) after a warm-up."""
    num, den, delay = PROCESSES[process]
    Kc, Ti = TUNINGS[process][tuning]
    rng = np.random.default_rng(seed)
    sp = np.zeros(n) if sp is None else np.asarray(sp, float)
    sp = np.r_[np.full(warmup, sp[0]), sp]
    m = n + warmup
    u_hist = [0.0] * (delay + len(num) + 2)
    y_hist = [0.0] * len(den)
    op_prev, e_prev = op0, 0.0
    valve = ChoudhuryValve(op0)
    ops, pvs, mvs = np.empty(m), np.empty(m), np.empty(m)
    noise_v = noise * rng.standard_normal(m)
    for k in range(m):
        y = sum(b * u_hist[-(delay + j)] for j, b in enumerate(num))
        y -= sum(den[i] * y_hist[-i] for i in range(1, len(den)))
        y_hist.append(y)
        y_hist.pop(0)
        pv = y + dist_amp * math.sin(2 * math.pi * k / dist_period + 0.7) + noise_v[k]
        if q > 0:
            pv = q * round(pv / q)
        e = sp[k] - pv
        op = min(max(op_prev + Kc * (e - e_prev) + Kc / Ti * e, 0.0), 100.0)
        op_prev, e_prev = op, e
        # the band drifts linearly from S to S_end over the record
        S_k = S if S_end is None else S + (S_end - S) * max(k - warmup, 0) / (n - 1)
        mv = valve.step(op, S_k, J)
        u_hist.append(_char(mv, characteristic) - _char(op0, characteristic))
        u_hist.pop(0)
        ops[k], pvs[k], mvs[k] = op, pv, mv
    ops, pvs, mvs = ops[warmup:], pvs[warmup:], mvs[warmup:]
    if compress == "deadband":
        held = pvs[0]
        out = np.empty(n)
        for k in range(n):
            if abs(pvs[k] - held) > E:
                held = pvs[k]
            out[k] = held
        pvs = out
    elif compress == "swinging_door":
        pvs = _swinging_door(pvs, E)
    return ops, pvs, mvs


def _loop(*, sp_range=(-3.0, 3.0), every=200, seed=0, **kw) -> Loop:
    sp = setpoint_steps(N, sp_range[0], sp_range[1], every, seed)
    op, pv, _ = closed_loop(sp=sp, seed=seed, **kw)
    return Loop(pv=pv, op=op, ts=1.0, name="sim")


# each hidden effect: several processes, tunings, noise levels and seeds
HIDDEN = [
    ("slip_jump", dict(process="thesis", S=5.0, J=3.0, sp_range=(0, 0.5), every=1000)),
    ("slip_jump", dict(process="fopdt", S=5.0, J=3.0, sp_range=(0, 0.5), every=1000, seed=1)),
    ("slip_jump", dict(process="fopdt", tuning=1, S=3.0, J=1.5, noise=0.05, sp_range=(0, 0.5),
                       every=1000, seed=9)),
    ("slip_jump", dict(process="fopdt_slow", S=5.0, J=3.0, sp_range=(0, 0.5), every=1000, seed=2)),
    ("external_disturbance", dict(process="thesis", dist_amp=1.0, seed=3)),
    ("external_disturbance", dict(process="fopdt", tuning=1, dist_amp=0.7, dist_period=150.0, seed=10)),
    ("external_disturbance", dict(process="thesis", tuning=1, dist_amp=0.5, dist_period=61.0,
                                  noise=0.05, seed=11)),
    ("integrating_process", dict(process="integrating", seed=0)),
    ("integrating_process", dict(process="integrating", tuning=1, seed=6)),
    ("integrating_process", dict(process="integrating", S=3.0, noise=0.05, seed=7)),
    ("valve_nonlinearity", dict(process="fopdt", characteristic="equal_percentage",
                                sp_range=(-10, 30), every=300, seed=4)),
    ("valve_nonlinearity", dict(process="fopdt", tuning=1, characteristic="equal_percentage",
                                sp_range=(-10, 30), every=300, seed=12)),
    ("valve_nonlinearity", dict(process="thesis", characteristic="quick_opening",
                                sp_range=(-20, 20), every=300, seed=13)),
    ("quantization", dict(process="fopdt", q=0.5, noise=0.01, seed=5)),
    ("quantization", dict(process="fopdt", tuning=1, q=0.3, noise=0.01, seed=14)),
    ("quantization", dict(process="thesis", tuning=1, q=0.5, seed=15)),
    ("historian_compression", dict(process="fopdt", compress="deadband", E=0.4, seed=0)),
    ("historian_compression", dict(process="fopdt", tuning=1, compress="deadband", E=0.2,
                                   noise=0.03, seed=16)),
    ("historian_compression", dict(process="thesis", compress="swinging_door", E=0.3, seed=1)),
    ("historian_compression", dict(process="fopdt_slow", compress="swinging_door", E=0.3, seed=2)),
    # S_given: the band at the fit part's centre (the record's first 52.5 % is the fit part),
    # where engine.diagnose's quantification measures the band it gives the check
    ("stiction_drift", dict(process="fopdt", S=2.0, S_end=7.0, S_given=3.3, seed=0)),
    ("stiction_drift", dict(process="fopdt", tuning=1, S=6.0, S_end=2.0, S_given=4.95, seed=18)),
    ("stiction_drift", dict(process="thesis", tuning=1, S=2.0, S_end=5.0, S_given=2.8, noise=0.05,
                            seed=19)),
]


def _ids(case):
    cause, kw = case
    return f"{cause}-{kw['process']}-{kw.get('seed', 0)}"


#: Hidden effects the check no longer finds since its gates read the validation
#: part only (issue 15): kept, marked, so that a fix shows.
MISSED: dict[str, str] = {}


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason=MISSED[_ids(c)]))
                                  if _ids(c) in MISSED else c for c in HIDDEN], ids=[_ids(c) for c in HIDDEN])
def test_hidden_effect_is_the_top_finding(case):
    cause, kw = case
    kw = dict(kw)
    S_given = kw.pop("S_given", kw.get("S", 4.0))
    mc = check_model(_loop(**kw), S_given)
    assert mc.findings, f"nothing found; baseline {mc.baseline.nrmse:.3f}"
    top = mc.findings[0]
    assert top.cause == cause, [(f.cause, round(f.gain, 3)) for f in mc.findings]
    assert top.gain > 0.05
    assert mc.final.nrmse < mc.baseline.nrmse


CLEAN = [
    dict(process="thesis", seed=0),
    dict(process="thesis", tuning=1, noise=0.01, seed=4),
    dict(process="fopdt", seed=0),
    dict(process="fopdt", tuning=1, noise=0.05, seed=3),
    dict(process="fopdt_slow", seed=0),
    dict(process="fopdt_slow", S=2.0, seed=5),
]


@pytest.mark.parametrize("factor", [0.85, 1.08])
@pytest.mark.parametrize("kw", CLEAN, ids=[f"{c['process']}-{c['seed']}" for c in CLEAN])
def test_a_band_given_off_names_no_cause(kw, factor):
    """Quantification's S is a prior: given 15 % low or 8 % high on a loop with
    nothing hidden, no cause is named (the slip jump, whose band is re-tuned
    around its J, once won by moving the band, not by its jump)."""
    mc = check_model(_loop(**kw), kw.get("S", 4.0) * factor)
    assert mc.findings == (), [(f.cause, round(f.gain_validation, 3), f.extension) for f in mc.findings]


@pytest.mark.parametrize("kw", CLEAN, ids=[f"{c['process']}-{c['seed']}" for c in CLEAN])
def test_loop_the_baseline_explains_gets_no_finding(kw):
    mc = check_model(_loop(**kw), kw.get("S", 4.0))
    assert mc.findings == (), [(f.cause, round(f.gain, 3)) for f in mc.findings]
    assert mc.final == mc.baseline
    assert mc.baseline.nrmse < 0.2


def test_report_fields_are_consistent():
    loop = _loop(process="fopdt", dist_amp=1.0, seed=3)
    mc = check_model(loop, 4.0)
    gains = [f.gain for f in mc.findings]
    assert gains == sorted(gains, reverse=True)
    for f in mc.findings:
        assert f.cause in CAUSES
        assert f.gain == pytest.approx(1 - f.nrmse_after / f.nrmse_before)
        assert any(ch.isdigit() for ch in f.evidence) and any(ch.isdigit() for ch in f.extension)
        assert "->" in f.extension
    assert mc.steps[0] == mc.baseline and mc.steps[-1] == mc.final
    n = mc.t.size
    for a in (mc.pv, mc.op, mc.baseline_sim, mc.final_sim, mc.residual, mc.valve):
        assert a.shape == (n,)
    assert mc.t[0] < mc.t_split < mc.t[-1]
    assert mc.period_s.shape == mc.power.shape
    # the residual's strongest peak is the hidden 97 s load
    assert any(abs(p - 97.0) < 8.0 for p in mc.peaks_s[:2])
    assert np.allclose(mc.residual, mc.pv - mc.baseline_sim, equal_nan=True)


def test_long_record_is_decimated_and_still_checked():
    n = 16000
    sp = setpoint_steps(n, -3, 3, 800, 0)
    op, pv, _ = closed_loop(n, process="fopdt_slow", S=4.0, sp=sp, dist_amp=1.0,
                            dist_period=400.0, seed=2)
    mc = check_model(Loop(pv=pv, op=op, ts=0.25), 4.0)
    assert mc.decimation > 1 and mc.t.size <= ModelCheckConfig().max_samples
    assert mc.findings and mc.findings[0].cause == "external_disturbance"


def test_gaps_in_pv_are_tolerated():
    loop = _loop(process="fopdt", seed=0)
    pv = loop.pv.copy()
    pv[1000:1040] = np.nan
    mc = check_model(Loop(pv=pv, op=loop.op, ts=1.0), 4.0)
    assert np.isfinite(mc.baseline.nrmse)


@settings(max_examples=5, deadline=None)
@given(S=st.floats(0.0, 8.0), seed=st.integers(0, 2**16))
def test_any_band_gives_finite_scores(S, seed):
    rng = np.random.default_rng(seed)
    op = 50 + np.cumsum(rng.normal(0, 0.5, 1500))
    pv = np.convolve(op - 50, np.full(10, 0.1), mode="full")[:1500] + rng.normal(0, 0.1, 1500)
    mc = check_model(Loop(pv=pv, op=np.clip(op, 0, 100)), S)
    assert np.isfinite(mc.baseline.nrmse) and np.isfinite(mc.final.nrmse)
    # extensions are kept by the validation part (the test part only reports)
    assert mc.final.nrmse_validation <= mc.baseline.nrmse_validation + 1e-12
    assert len({f.cause for f in mc.findings}) == len(mc.findings)


def test_invalid_input_names_the_problem():
    loop = _loop(process="fopdt", seed=0)
    with pytest.raises(InputError, match="S must be"):
        check_model(loop, -1.0)
    with pytest.raises(InputError, match="fit_fraction"):
        ModelCheckConfig(fit_fraction=0.99)
    with pytest.raises(InsufficientData, match="200 samples"):
        check_model(Loop(pv=np.zeros(150), op=np.linspace(0, 1, 150)), 1.0)
    with pytest.raises(InputError, match="op is constant"):
        check_model(Loop(pv=np.arange(500.0), op=np.full(500, 3.0)), 1.0)
    with pytest.raises(InputError, match="Loop"):
        check_model({"pv": [1, 2]}, 1.0)
