"""One value per quantity per report, its source named, null where it does not apply, units
from the data; each test's reason beside its figure (issue 18 deliverables 4 and 5)."""

from __future__ import annotations

import html

import numpy as np
import pytest

from app import figures
from app.report import report_from_diagnosis
from engine.diagnose import DiagnoseConfig, diagnose
from engine.simulate import PI, simulate_loop, thesis_process
from engine.types import Loop
from engine.valves import Choudhury, Linear

FAST = DiagnoseConfig(model_check=False, compensation=False)


def _sticky(op_offset: float = 0.0, seed: int = 0) -> tuple:
    s = simulate_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), 1700, noise_var=0.0025, rng=seed)
    loop = Loop(pv=s.pv[200:], op=s.op[200:] + op_offset, sp=s.sp[200:], ts=1.0, name="FIC7")
    d = diagnose(loop)
    return d, report_from_diagnosis(d, plots=True)


@pytest.fixture(scope="module")
def sticky():
    return _sticky()


@pytest.fixture(scope="module")
def healthy():
    """A healthy valve under a random load: no regular oscillation."""
    s = simulate_loop(thesis_process(), PI(0.15, 1.0), Linear(), 2200, noise_var=0.05, rng=4)
    loop = Loop(pv=s.pv[200:], op=s.op[200:], sp=s.sp[200:], ts=1.0, name="FIC8")
    d = diagnose(loop, FAST)
    return d, report_from_diagnosis(d, plots=True)


def test_no_period_without_a_regular_oscillation(healthy):
    d, r = healthy
    assert d.oscillation is not None and not d.oscillation.detected
    assert r["oscillation"]["detected"] is False and r["oscillation"]["period"] is None


def test_no_stick_band_on_a_loop_judged_free_of_stiction(healthy):
    d, r = healthy
    assert r["verdict"] == "no_stiction"
    q = r["quantification"]
    assert q["S"] is None and q["J"] is None and q["S_source"] is None and q["J_source"] is None
    assert r["plots"]["phase"]["S_band"] is None
    # the ellipse's own width is still its named estimate
    assert "S_ellipse" in q


def test_sticky_loop_one_S_one_J_sources_named_band_is_S(sticky):
    d, r = sticky
    assert r["verdict"] == "stiction"
    q = r["quantification"]
    assert q["S"] == pytest.approx(d.S) and q["S_source"] == d.S_source
    assert q["J"] is not None and q["J_source"] in ("identification", "model_check")
    assert q["unit"] == "%"
    ph = r["plots"]["phase"]
    lo, hi = ph["S_band"]
    assert hi - lo == pytest.approx(q["S"], rel=1e-9)
    assert ph["S_band_S"] == pytest.approx(q["S"]) and ph["S_band_source"] == q["S_source"]
    assert r["oscillation"]["detected"] and r["oscillation"]["period"] > 0


def test_unit_of_S_follows_the_data_not_a_fixed_percent():
    """OP stored about 0 (mean removed) is not % of span: S's unit says so."""
    s = simulate_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), 1700, noise_var=0.0025, rng=0)
    op = s.op[200:] - np.mean(s.op[200:])
    d = diagnose(Loop(pv=s.pv[200:], op=op, sp=s.sp[200:], ts=1.0, name="FIC9"), FAST)
    r = report_from_diagnosis(d)
    assert any("op's units" in w for w in r["data_quality"]["warnings"])
    assert r["quantification"]["unit"] == "op_units"


def test_the_nonlinearity_names_the_test_that_decided(sticky, healthy):
    for d, r in (sticky, healthy):
        nl = r["nonlinearity"]
        b = d.bicoherence
        assert nl["nonlinear"] == bool(b.nonlinear)
        assert (nl["decided_by"] is not None) == nl["nonlinear"]
        if nl["decided_by"] == "cubic":
            assert nl["quadratic"] is False and nl["cubic"] is True
            assert nl["tricoherence"] > nl["tricoherence_threshold"]
        if nl["decided_by"] == "quadratic":
            assert nl["ngi"] > 0 and nl["nli"] > 0
        if nl["cubic"] is None:
            assert nl["tricoherence"] is None


def test_every_evidence_row_carries_its_reason_also_in_the_plots_and_the_export(sticky):
    d, r = sticky
    assert r["evidence"] and all(e["reason"] for e in r["evidence"])
    assert [e["reason"] for e in r["plots"]["evidence"]] == [e["reason"] for e in r["evidence"]]
    page = figures.export_html(r)
    for e in r["evidence"]:
        assert html.escape(e["reason"]) in page, e["test"]
    assert "The verdict follows from P(stiction)" in page
    if r["quantification"]["S_source"] == "identification":
        assert "(Hammerstein fit)" in page


def test_a_n_a_row_says_why(healthy):
    d, r = healthy
    na_rows = [e for e in r["evidence"] if e["says"] == "n/a"]
    assert na_rows and all(e["reason"].strip() for e in na_rows)
