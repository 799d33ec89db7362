"""The loop page an engineer can trust (issue 18 deliverables 4, 5 and finding 9), read off
the rendered page in Chromium: each test's reason beside its figure, the deciding test named,
one S and J with their sources, no word broken in two, legends clear of the axis titles,
peak labels apart, a failed what-if leaving nothing of the previous one, the what-if in the
plant's units, an unknown loop told plainly, the verdict colours explained."""

from __future__ import annotations

import json
import urllib.request

import numpy as np
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.timeout(900)]

LOOP = "FIC_TRUST"
JOB_TIMEOUT_S = 420


def _get(server, path: str) -> dict:
    req = urllib.request.Request(server.url + path, headers={"Authorization": f"Bearer {server.admin}"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())


def _sticky_csv() -> str:
    from engine.simulate import PI, simulate_loop, thesis_process
    from engine.valves import Choudhury

    s = simulate_loop(thesis_process(), PI(0.15, 1.0, 1.0), Choudhury(6.0, 4.0), 2200, noise_var=0.0025, rng=3)
    # a plant setpoint of 60 (PV units): the simulated loop runs about 0
    rows = ["t,sp,pv,op"] + [f"{t:.1f},{a + 60:.5f},{b + 60:.5f},{c:.5f}"
                             for t, a, b, c in zip(s.t[200:], s.sp[200:], s.pv[200:], s.op[200:], strict=True)]
    return "\n".join(rows) + "\n"


def analysed_sp() -> list[str]:
    return [row.split(",")[1] for row in _sticky_csv().splitlines()[1:]]


@pytest.fixture(scope="module")
def analysed(server) -> dict:
    import time

    import httpx

    r = httpx.post(f"{server.url}/api/v1/datasets", headers={"Authorization": f"Bearer {server.admin}"},
                   files=[("files", (f"{LOOP}.csv", _sticky_csv().encode(), "text/csv"))], timeout=60)
    assert r.status_code == 202, r.text
    job = r.json()["job_id"]
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while _get(server, f"/api/v1/jobs/{job}")["state"] not in ("done", "failed"):
        assert time.monotonic() < deadline, "analysis did not finish"
        time.sleep(0.5)
    return _get(server, f"/api/v1/loops/{LOOP}/report")


def _open(page, server, loop: str = LOOP) -> None:
    page.goto(f"{server.url}/loops/{loop}?token={server.admin}", timeout=180_000)
    page.wait_for_function("document.body.dataset.ready === '1'", timeout=120_000)


def _overlaps(a: dict, b: dict) -> bool:
    return not (a["right"] <= b["left"] or b["right"] <= a["left"] or a["bottom"] <= b["top"]
                or b["bottom"] <= a["top"])


def test_evidence_reasons_and_the_deciding_test_are_on_the_page(server, page, shot, analysed):
    r = analysed
    _open(page, server)
    rows = page.eval_on_selector_all("#evidence-table tbody tr", "rs => rs.map(r => r.innerText)")
    assert len(rows) == len(r["evidence"])
    for row, e in zip(rows, r["evidence"], strict=True):
        assert e["reason"] in row, (e["test"], row)  # n/a rows too: the reason says why
    rule = page.inner_text("#evidence-rule")
    assert "P(stiction)" in rule and f"{r['probability']:.2f}" in rule
    decision = page.inner_text("#bic-decision")
    nl = r["nonlinearity"]
    if nl["nonlinear"]:
        want = {"quadratic": "quadratic coupling", "cubic": "3 f0 coupling",
                "quadratic+cubic": "quadratic and 3 f0"}[nl["decided_by"]]
        assert want in decision, decision
    if r["stickslip"]["reason"]:
        assert r["stickslip"]["reason"] in page.inner_text("#stickslip-table")
    shot(page.locator("#evidence"), "evidence")


@pytest.mark.parametrize("width", [1280, 768])
def test_one_S_and_J_with_their_source_and_no_word_broken(server, browser, shot, analysed, width):
    r = analysed
    ctx = browser.new_context(viewport={"width": width, "height": 900}, bypass_csp=True)  # as conftest's page
    pg = ctx.new_page()
    try:
        _open(pg, server)
        facts = pg.inner_text("#facts")
        q = r["quantification"]
        assert "S (% of OP span)" in facts and f"{q['S']:.2f}" in facts
        assert f"{q['J']:.2f}" in facts and "J (% of OP span)" in facts
        # every word of every figure box sits on one line (a word split over two lines has two rects)
        split = pg.evaluate("""() => {
            const bad = [];
            for (const box of document.querySelectorAll('.fact .v')) {
              const walker = document.createTreeWalker(box, NodeFilter.SHOW_TEXT);
              for (let n = walker.nextNode(); n; n = walker.nextNode()) {
                const re = /\\S+/g; let m;
                while ((m = re.exec(n.data))) {
                  const rg = document.createRange(); rg.setStart(n, m.index); rg.setEnd(n, m.index + m[0].length);
                  const lines = new Set(Array.from(rg.getClientRects()).map(x => Math.round(x.top)));
                  if (lines.size > 1) bad.push(m[0]);
                }
              }
            }
            return bad; }""")
        assert split == [], split
        src = pg.inner_text("#phase-figs")
        assert "band drawn" in src
        shot(pg.locator("#summary"), f"facts-{width}")
    finally:
        ctx.close()


def test_legends_clear_of_axis_titles_and_peak_labels_apart(server, page, shot, analysed):
    _open(page, server)
    for pid in ("mc-plot", "mc-spectrum", "mc-residual", "mc-phase", "phase-plot"):
        boxes = page.evaluate("""(id) => {
            const n = document.getElementById(id);
            const r = (q) => { const e = n.querySelector(q); if (!e) return null;
                               const b = e.getBoundingClientRect(); return {left: b.left, right: b.right, top: b.top, bottom: b.bottom}; };
            return {legend: r('.legend'), xtitle: r('.xtitle')}; }""", pid)
        if boxes["legend"] and boxes["xtitle"]:
            assert not _overlaps(boxes["legend"], boxes["xtitle"]), (pid, boxes)
    # peak labels of a residual spectrum with peaks close together, drawn by the page's own module
    rects = page.evaluate("""async () => {
        const P = await import('/static/js/plots.js');
        const period_s = Array.from({length: 200}, (_, i) => 10 * Math.pow(1000, i / 199));
        const power = period_s.map((p) => 1 + Math.exp(-Math.pow(Math.log(p / 300), 2) * 20));
        const fig = P.spectrumFigure({spectrum: {period_s, power, peaks_s: [290, 300, 310, 330, 35, 1000]}});
        const div = document.createElement('div'); div.style.cssText = 'width:640px;height:360px';
        document.body.append(div);
        await Plotly.newPlot(div, fig.data, fig.layout);
        const out = Array.from(div.querySelectorAll('.textpoint text')).filter(t => t.textContent)
            .map(t => { const b = t.getBoundingClientRect(); return {left: b.left, right: b.right, top: b.top, bottom: b.bottom}; });
        div.remove();
        return out; }""")
    assert len(rects) >= 2
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            assert not _overlaps(rects[i], rects[j]), (rects[i], rects[j])
    shot(page.locator("#mc"), "model-check")


def test_a_failed_whatif_leaves_nothing_of_the_previous_and_runs_in_plant_units(server, page, shot, analysed):
    if analysed["quantification"]["S"] is None:
        pytest.skip("the generated loop got no S (nothing to compensate)")
    _open(page, server)
    page.click("#wi-run")
    page.wait_for_function("document.querySelector('#wi-plot .main-svg') !== null", timeout=120_000)
    assert page.inner_text("#wi-result").strip()
    layout = page.evaluate("() => document.getElementById('wi-plot').layout.yaxis.title.text")
    assert layout == "PV (plant units)"
    sp = page.evaluate("() => Array.from(document.getElementById('wi-plot').data.find(t => t.name === 'SP').y)")
    pv = page.evaluate("() => Array.from(document.getElementById('wi-plot').data.find(t => t.name === 'PV without').y)")
    # the model's operating point drawn at the plant's SP (60), before the scenario's setpoint step
    mean_sp = float(np.mean([float(x) for x in analysed_sp()]))
    assert sp[0] == pytest.approx(mean_sp, abs=1e-6) and abs(pv[0] - mean_sp) < 2.0, (sp[:3], pv[:3])
    shot(page.locator("#comp"), "whatif-ok")
    # a refused tuning: the previous result must not stay up as if it were this run's
    page.fill("#wi-kc", "-1")
    page.click("#wi-run")
    page.wait_for_function("document.getElementById('wi-msg').textContent.includes('Kc')")
    assert page.inner_text("#wi-result").strip() == ""
    assert page.query_selector("#wi-plot .main-svg") is None
    shot(page.locator("#comp"), "whatif-refused")


def test_an_unknown_loop_is_one_clear_message_not_empty_cards(server, page, shot):
    _open(page, server, "NO_SUCH_LOOP_42")
    assert page.evaluate("document.body.dataset.state") == "unknown"
    assert page.inner_text("#loop-title") == "No such loop"
    assert "NO_SUCH_LOOP_42" in page.inner_text("#loop-msg")
    visible = page.evaluate("""() => Array.from(document.querySelectorAll('#main > .card, #main > .grid2'))
        .filter(n => n.offsetParent !== null).map(n => n.id)""")
    assert visible == ["summary"], visible
    assert page.query_selector(".na:visible") is None
    shot(page, "unknown-loop")


def test_the_verdict_colours_have_a_legend(server, page, analysed):
    _open(page, server)
    items = page.eval_on_selector_all("#hist-legend li", "ls => ls.map(l => l.innerText.trim())")
    assert items == ["stiction, S ≥ 2 %", "stiction, S < 2 %", "oscillating, other cause", "inconclusive",
                     "no stiction"]
    colours = page.eval_on_selector_all("#hist-legend .swatch", "ss => ss.map(s => getComputedStyle(s).backgroundColor)")
    assert len(set(colours)) == 5 and "rgba(0, 0, 0, 0)" not in colours
