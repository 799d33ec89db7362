"""Tests of engine.archive: the one quantization-lattice and compression detector."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.archive import ARCHIVE_KINDS, ArchiveConfig, detect_archive
from engine.errors import InputError
from engine.quality import assess_quality
from engine.types import Loop


def _walk(n: int = 2000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    return 50 + 5 * np.sin(2 * np.pi * k / 97) + np.cumsum(rng.normal(0, 0.05, n))


def test_hidden_lattice_is_found_with_its_step_and_offset():
    x = 0.25 + 0.4 * np.round((_walk() - 0.25) / 0.4)
    f = detect_archive(x)
    assert f.quantized and f.kind == "none"
    assert f.step == pytest.approx(0.4, rel=1e-9)
    assert (f.offset - 0.25) / 0.4 == pytest.approx(round((f.offset - 0.25) / 0.4), abs=1e-9)
    assert f.levels == np.unique(x).size


def test_raw_signal_is_neither_quantized_nor_compressed():
    f = detect_archive(_walk() + np.random.default_rng(1).normal(0, 0.01, 2000))
    assert not f.quantized and not f.compressed and f.kind == "none"


def test_deadband_archive_is_read_as_held():
    x = _walk()
    held = x.copy()
    last = x[0]
    for i in range(x.size):  # exception reporting: store only moves beyond the dead band
        if abs(x[i] - last) > 0.3:
            last = x[i]
        held[i] = last
    f = detect_archive(held)
    assert f.kind == "deadband" and f.share > 0.5 and f.share == f.hold_share
    assert 0.3 <= f.deviation < 0.6


def test_swinging_door_archive_is_read_as_interpolated():
    x = _walk()
    k = np.arange(x.size)
    f = detect_archive(np.interp(k, k[::12], x[::12]))
    assert f.kind == "swinging_door" and f.share > 0.8 and f.share == f.line_share


def test_quality_and_model_check_read_the_same_flags():
    """A lattice the detector finds is what the quality warning reports, never a compression."""
    x = 2.0 * np.round(_walk() / 2.0)  # a coarse lattice: a few levels
    loop = Loop(pv=x, op=_walk(seed=3))
    q = assess_quality(loop)
    assert "pv_quantized" in q.flags and "compressed" not in q.flags
    assert q.hold_share == pytest.approx(detect_archive(x).hold_share)


def test_short_constant_and_invalid_input():
    assert not detect_archive(np.round(_walk(40))).quantized  # too few samples
    assert detect_archive(np.ones(500)).kind == "none"
    assert detect_archive(np.full(500, np.nan)).levels == 0
    with pytest.raises(InputError, match="1-D"):
        detect_archive(np.zeros((10, 10)))
    with pytest.raises(InputError, match="kind_share"):
        ArchiveConfig(kind_share=1.5)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 2.0), st.floats(-100.0, 100.0), st.integers(0, 50))
def test_lattice_step_is_scale_free(step, shift, seed):
    x = step * np.round(_walk(seed=seed) / step)
    f1, f2 = detect_archive(x), detect_archive(3.0 * x + shift)
    assert f1.kind in ARCHIVE_KINDS
    assert f1.quantized == f2.quantized
    if f1.quantized:
        assert f2.step == pytest.approx(3.0 * f1.step, rel=1e-6)


def test_a_coarse_lattice_with_few_jumps_is_a_lattice_on_any_span():
    """A PV that jumps between a few coarse levels only a handful of times (a
    quantized loop that barely moves) is a lattice on the fit part as on the
    whole record, never a dead-band archive on one and a lattice on the other."""
    levels = np.repeat([3.0, 4.5, 3.0, 1.5, 3.0, 4.5, 6.0, 4.5, 3.0, 1.5, 3.0, 4.5], 250)
    for x in (levels[:1800], levels):
        f = detect_archive(x + 0.25)
        assert f.quantized and f.coarse and f.kind == "none"
        assert f.step == pytest.approx(1.5)


def test_quality_warns_of_quantization_exactly_where_the_detector_calls_the_lattice_coarse():
    base = _walk()
    sd = float(np.std(base))
    for q in (0.02 * sd, 0.1 * sd, 0.4 * sd, 1.0 * sd):
        x = q * np.round(base / q)
        f = detect_archive(x)
        flags = assess_quality(Loop(pv=x, op=_walk(seed=3))).flags
        assert f.quantized
        assert ("pv_quantized" in flags) == f.coarse, (q / sd, f.levels)
    assert not detect_archive(0.02 * sd * np.round(base / (0.02 * sd))).coarse
    assert detect_archive(sd * np.round(base / sd)).coarse


def test_quality_reports_the_lattice_step_of_a_series_that_skips_levels():
    # a PV on a 0.5 lattice that visits 0, 0.5, 1.5, 3 and 4.5 only: its distinct values are
    # 0.5-1.5 apart (median 1.25), the lattice the model check reads it through is 0.5
    rng = np.random.default_rng(3)
    values = np.array([0.0, 0.5, 1.5, 3.0, 4.5])
    idx = np.clip(np.cumsum(rng.integers(-1, 2, 3000)) // 40 + 2, 0, 4)
    pv = 20 + values[idx]
    op = 50 + rng.normal(0, 1, pv.size)
    f = detect_archive(pv)
    assert f.coarse and f.step == pytest.approx(0.5, rel=1e-9)
    q = assess_quality(Loop(pv=pv, op=op, ts=1.0))
    warn = [w for w in q.warnings if w.startswith("pv is coarsely quantized")]
    assert warn and f"{f.levels} distinct values, step 0.5 " in warn[0], q.warnings
