"""Issue 16 deliverable 6: a large disagreement no extension explains is said plainly.

Where the searched model's test NRMSE stays above 0.5, the model check says
"the model does not explain this loop: residual peak at P s, X % of its
power", read from the final residual's spectrum on the fit and validation
parts. The hidden effect here is a narrow-band load (a sinusoid whose phase
wanders) at a period the test chooses: a fixed-phase sinusoid, the check's
load extension, cannot follow it, so the residual keeps the load's period.
"""

from __future__ import annotations

import re

import numpy as np

from engine.model_check import UNEXPLAINED_NRMSE, check_model, unexplained_note
from engine.types import Loop
from tests.engine.test_model_check import _loop, closed_loop


def _share_and_peak(sentence: str) -> tuple[float, float]:
    m = re.search(r"residual peak at ([0-9.]+) s, ([0-9]+) % of its power", sentence)
    assert m, sentence
    return float(m.group(1)), float(m.group(2))


def test_the_note_reads_the_residuals_peak_and_its_share():
    rng = np.random.default_rng(3)
    n, ts, period, A, sd = 3000, 2.0, 65.0, 1.0, 0.5
    t = ts * np.arange(n)
    r = A * np.sin(2 * np.pi * t / period + 0.4) + sd * rng.standard_normal(n)
    note = unexplained_note(0.8, r, ts)
    assert note.startswith("the model does not explain this loop")
    peak, share = _share_and_peak(note)
    assert abs(peak - period) < 0.1 * period
    # the sinusoid's power A^2/2 against the white noise's sd^2 (a few per cent of
    # which falls within the +-10 % band around the peak)
    expected = 100 * (A * A / 2) / (A * A / 2 + sd * sd)
    assert expected - 5 < share < expected + 8
    # below the threshold there is nothing to say
    assert unexplained_note(UNEXPLAINED_NRMSE - 0.01, r, ts) == ""
    assert unexplained_note(float("nan"), r, ts) == ""


def test_the_note_names_the_loops_own_oscillation():
    rng = np.random.default_rng(4)
    t = np.arange(3000.0)
    r = np.sin(2 * np.pi * t / 120.0) + 0.3 * rng.standard_normal(t.size)
    assert "at the loop's 120 s oscillation" in unexplained_note(0.9, r, 1.0, 120.0)
    assert "unrelated to the loop's 300 s oscillation" in unexplained_note(0.9, r, 1.0, 300.0)


def _narrowband(n: int, period: float, amp: float, seed: int) -> np.ndarray:
    """A sinusoid of ``period`` samples whose phase random-walks (narrow-band load)."""
    rng = np.random.default_rng(seed)
    phase = np.cumsum(rng.normal(0.0, 0.06, n))
    return amp * np.sin(2 * np.pi * np.arange(n) / period + phase)


def test_a_loop_no_extension_explains_is_said_so_with_the_loads_period():
    op, pv, _ = closed_loop(process="fopdt", S=4.0, seed=21)
    pv = pv + _narrowband(pv.size, 65.0, 3.0 * np.std(pv), seed=21)
    mc = check_model(Loop(pv=pv, op=op, ts=1.0, name="sim"), 4.0)
    assert mc.final.nrmse > UNEXPLAINED_NRMSE
    assert mc.unexplained.startswith("the model does not explain this loop")
    peak, share = _share_and_peak(mc.unexplained)
    assert abs(peak - 65.0) < 0.15 * 65.0
    assert 10 <= share <= 100


def test_a_loop_the_model_explains_gets_no_note():
    mc = check_model(_loop(process="fopdt", seed=22), 4.0)
    assert mc.final.nrmse < UNEXPLAINED_NRMSE
    assert mc.unexplained == ""
