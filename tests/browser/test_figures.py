"""app.figures and the HTML export, without a browser (fast; runs everywhere)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app import figures


def _report(**plots) -> dict:
    return {"loop": "FIC101", "n": 1000, "ts": 1.0, "verdict": "stiction", "cause": "stiction",
            "data_quality": {"warnings": ["pv quantized"]}, "oscillation": {"detected": True, "period": 80.0},
            "nonlinearity": {"ngi": 0.1, "nli": 0.3, "nonlinear": True},
            "yamashita": {"rho1": 0.5, "rho3": 0.4, "pair": "op-pv"},
            "quantification": {"S_ellipse": 3.0, "S_cluster": 3.2, "S": 3.1, "J": None},
            "compensation": {"backlash_inverse": {"d_plus": 1.5, "d_minus": 1.5},
                             "knocker": {"a": 1.0, "tau": 2.0, "hk": 10.0}, "predicted": {}},
            "model_check": {"baseline": {"model": "m0", "nrmse": 0.5}, "findings": [],
                            "final": {"model": "m1", "nrmse": 0.4}},
            "plots": plots}


@settings(max_examples=40, deadline=None)
@given(xc=st.floats(-100, 100), yc=st.floats(-100, 100), a=st.floats(0.1, 50), b=st.floats(0.1, 50),
       alpha=st.floats(-math.pi, math.pi))
def test_ellipse_points_lie_on_the_ellipse(xc, yc, a, b, alpha):
    xs, ys = (np.array(v) for v in figures.ellipse_points(xc, yc, a, b, alpha))
    # Rotate back by -alpha: every point satisfies (u/a)^2 + (v/b)^2 = 1.
    u = (xs - xc) * math.cos(alpha) + (ys - yc) * math.sin(alpha)
    v = -(xs - xc) * math.sin(alpha) + (ys - yc) * math.cos(alpha)
    assert np.allclose((u / a) ** 2 + (v / b) ** 2, 1.0)
    assert xs[0] == pytest.approx(xs[-1]) and ys[0] == pytest.approx(ys[-1])  # closed


def test_phase_figure_draws_ellipse_axes_clusters_and_band():
    rng = np.random.default_rng(0)
    op = list(50 + 5 * np.sin(np.linspace(0, 20, 400)))
    pv = list(rng.normal(0, 1, 400))
    e = {"xc": 50.0, "yc": 0.0, "a": 5.0, "b": 1.0, "alpha": 0.3}
    fig = figures.phase_figure({"op": op, "pv": pv, "ellipse": e, "clusters": [[47, -1], [53, 1]],
                                "S_band": [48.0, 52.0]})
    names = [t["name"] for t in fig["data"]]
    # the band names the S it draws (issue 18: one S, its source said)
    assert names[0] == "apparent stiction band: S 4.00"
    names[0] = "apparent stiction"
    assert names == ["apparent stiction", "PV vs OP", "fitted ellipse", "major axis", "minor axis", "cluster centres"]
    major = fig["data"][3]
    assert math.dist((major["x"][0], major["y"][0]), (major["x"][1], major["y"][1])) == pytest.approx(10.0)
    assert math.atan2(major["y"][1] - major["y"][0], major["x"][1] - major["x"][0]) == pytest.approx(0.3)
    band = fig["data"][0]
    assert (min(band["x"]), max(band["x"])) == (48.0, 52.0)


@pytest.mark.parametrize("block", [None, {}, {"op": [], "pv": []}])
def test_missing_blocks_give_no_figure(block):
    assert figures.phase_figure(block) is None
    assert figures.bicoherence_figure(block) is None
    assert figures.yamashita_figure(block) is None
    assert figures.model_check_figure(block) is None
    assert figures.spectrum_figure(block) is None


def test_bicoherence_map_is_transposed_so_f1_is_on_x():
    m = [[0.0, None], [0.9, 0.1]]  # map[i][j] at (freqs[i], freqs[j]); the peak at f1=0.2, f2=0.1
    fig = figures.bicoherence_figure({"freqs": [0.1, 0.2], "map": m, "peak": {"f1": 0.1, "f2": 0.2}})
    z = fig["data"][0]["z"]
    assert z[0][1] == 0.9  # row = f2 index 0, column = f1 index 1
    assert fig["data"][1]["x"] == [0.2] and fig["data"][1]["y"] == [0.1]


def test_export_html_is_self_contained_and_script_safe():
    rep = _report(phase={"op": [1.0, 2.0, float("nan")], "pv": [0.0, 1.0, 2.0],
                         "ellipse": {"xc": 1.5, "yc": 1.0, "a": 1.0, "b": 0.5, "alpha": 0.0},
                         "clusters": [], "S_band": None}, bicoherence=None)
    rep["loop"] = "X</script><script>alert(1)</script>"
    html = figures.export_html(rep, series={"t": [0.0, 1.0], "pv": [1.0, None], "op": [2.0, 3.0]})
    assert len(html) > 1_000_000  # plotly.js inlined
    assert not re.search(r"<script[^>]*\bsrc=", html)
    assert "<script>alert(1)" not in html
    # the embedded report parses back, NaN as null
    m = re.search(r'<script id="loopscope-report" type="application/json">(.*?)</script>', html, re.S)
    back = json.loads(m.group(1))
    assert back["loop"] == rep["loop"]
    assert back["plots"]["phase"]["op"][2] is None
    assert "not available" in html  # the bicoherence block is missing
    figs = re.search(r"const FIGS = (\{.*?\});\n", html, re.S).group(1)
    assert set(json.loads(figs)) == {"trends", "phase"}


def test_export_html_says_why_and_shows_a_slow_swing():
    rep = _report()
    rep.update(verdict="inconclusive", cause="unknown",
               reason="PV swings with a period of about 640 samples <too slow>: analyse at least 3 cycles")
    rep["oscillation"] = {"detected": False, "period": None, "swing_period": 640.0}
    html = figures.export_html(rep)
    assert "analyse at least 3 cycles" in html and "&lt;too slow&gt;" in html  # said, and escaped
    row = re.search(r"<tr><td>slow swing, unconfirmed \(s\)</td><td>([^<]*)</td></tr>", html)
    assert row and float(row.group(1)) == pytest.approx(640.0)


def test_the_band_names_its_S_and_source_and_legends_sit_above_the_axis_title():
    fig = figures.phase_figure({"op": [1.0, 2.0, 3.0], "pv": [0.0, 1.0, 0.0], "S_band": [40.0, 66.95],
                                "S_band_S": 26.95, "S_band_source": "identification"})
    assert fig["data"][0]["name"] == "apparent stiction band: S 26.95 (Hammerstein fit)"
    legend = fig["layout"]["legend"]
    assert legend["y"] >= 1.0 and legend["yanchor"] == "bottom"  # not on the x-axis title below
