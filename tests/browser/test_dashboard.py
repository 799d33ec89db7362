"""The dashboard in a real browser against a real ``loopscope serve`` (issue 7).

Sign in, drop two loops (a sticky valve and a healthy one, simulated), watch
the job, find the sticky loop on top of the triage list, open it, check that
the phase plot and the fitted ellipse are drawn with the report's numbers,
zoom the trend, download the exports; then a read-only token, a rejected file
and the tablet layout. Every step leaves a screenshot in test-output/screenshots/.
"""

from __future__ import annotations

import csv
import io
import json
import math
import pathlib
import re
import urllib.request

import numpy as np
import pytest

from app.schemas import duration

pytestmark = [pytest.mark.browser, pytest.mark.timeout(900)]

STICKY = "VALVE_STICKY"
CLEAN = "VALVE_CLEAN"
N = 2000
#: An upload of two loops must be analysed well within this (numba compiles on first use).
JOB_TIMEOUT_MS = 420_000


def _simulated_csv(sticky: bool, seed: int) -> str:
    """A wide CSV (t, sp, pv, op) of a PI loop on the thesis process, with or without stiction."""
    try:
        from engine.simulate import PI, simulate_loop, thesis_process
        from engine.valves import Choudhury, Linear
    except ImportError:  # the simulator is another part's; a plain generator keeps the test usable
        return _numpy_csv(sticky, seed)
    valve = Choudhury(6.0, 4.0) if sticky else Linear()
    s = simulate_loop(thesis_process(), PI(0.15, 1.0, 1.0), valve, N, noise_var=0.0025, rng=seed)
    sp = np.asarray(s.sp, dtype=float) if s.sp is not None else np.zeros(N)
    rows = ["t,sp,pv,op"] + [f"{t:.1f},{a:.5f},{b:.5f},{c:.5f}" for t, a, b, c in zip(s.t, sp, s.pv, s.op, strict=True)]
    return "\n".join(rows) + "\n"


def _numpy_csv(sticky: bool, seed: int) -> str:
    """Fallback: PI control of a first-order process through a stick-slip valve
    (two-parameter model: stuck until OP has moved S from where it stuck, then a jump of J)."""
    rng = np.random.default_rng(seed)
    S, J, kp, ki = 6.0, 4.0, 0.15, 0.15
    op, pv = np.full(N, 50.0), np.zeros(N)
    mv, stuck_at, integ, x = 50.0, 50.0, 50.0, 0.0
    for k in range(1, N):
        e = 0.0 - pv[k - 1]
        integ += ki * e
        op[k] = integ + kp * e
        if not sticky:
            mv = op[k]
        elif abs(op[k] - stuck_at) > S:
            mv = op[k] - np.sign(op[k] - stuck_at) * (S - J) / 2
            stuck_at = op[k]
        x = 0.8 * x + 0.2 * (mv - 50.0)
        pv[k] = x + 0.05 * rng.standard_normal()
    rows = ["t,sp,pv,op"] + [f"{k:.1f},0,{b:.5f},{c:.5f}" for k, b, c in zip(range(N), pv, op, strict=True)]
    return "\n".join(rows) + "\n"


def _get_json(server, path: str) -> dict:
    req = urllib.request.Request(server.url + path, headers={"Authorization": f"Bearer {server.admin}"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())


def _drop_files(page, selector: str, files: dict[str, str]) -> None:
    """Drop files on an element as a user would (a DataTransfer with File objects)."""
    dt = page.evaluate_handle(
        """(files) => { const dt = new DataTransfer();
             for (const [name, text] of Object.entries(files)) dt.items.add(new File([text], name, {type: "text/csv"}));
             return dt; }""", files)
    page.dispatch_event(selector, "dragenter", {"dataTransfer": dt})
    page.dispatch_event(selector, "drop", {"dataTransfer": dt})


def _sign_in_with_form(page, server) -> None:
    page.goto(server.url + "/")
    page.wait_for_selector("#signin:not([hidden])")
    page.fill("#signin-token", server.admin)
    page.click("#signin-form button[type=submit]")
    page.wait_for_selector("#main:not([hidden])")


def _trace(data: list[dict], name: str) -> dict:
    found = [t for t in data if t.get("name") == name]
    assert found, f"no trace named {name!r} in {[t.get('name') for t in data]}"
    return found[0]


def _plot_data(page, node_id: str) -> list[dict]:
    return page.evaluate(
        """(id) => (document.getElementById(id).data || []).map(t => ({
              name: t.name, type: t.type,
              x: t.x ? Array.from(t.x) : [], y: t.y ? Array.from(t.y) : [] }))""", node_id)


def _close(a, b, tol: float) -> bool:
    return a is not None and b is not None and abs(float(a) - float(b)) <= tol


@pytest.fixture(scope="module")
def uploaded() -> dict:
    """What the first test made (the HTML export), for the tests after it."""
    return {}


def test_upload_triage_loop_page_and_exports(server, page, shot, downloads_dir, uploaded):
    # --- sign in with the form ------------------------------------------------------------
    page.goto(server.url + "/")
    page.wait_for_selector("#signin:not([hidden])")
    shot(page, "signin")
    _sign_in_with_form(page, server)
    assert page.evaluate("sessionStorage.getItem('loopscope.token')") == server.admin
    page.wait_for_selector("#loops-body tr")
    shot(page, "empty-list")

    # --- drop two CSVs; the preview shows loops and column roles ---------------------------
    files = {f"{STICKY}.csv": _simulated_csv(True, 1), f"{CLEAN}.csv": _simulated_csv(False, 2)}
    _drop_files(page, "#dropzone", files)
    page.wait_for_selector("#preview:not([hidden]) .pfile >> nth=1")
    for loop in (STICKY, CLEAN):
        row = page.locator(f"#preview-files tr[data-loop='{loop}']")
        assert row.count() == 1
        assert row.locator("select[data-role='pv']").input_value() == "pv"
        assert row.locator("select[data-role='op']").input_value() == "op"
        assert row.locator("select[data-role='t']").input_value() == "t"
    shot(page, "preview")

    # --- upload, progress bar to the end ---------------------------------------------------
    page.click("#up-send")
    page.wait_for_selector("#up-progress:not([hidden])", timeout=60_000)
    shot(page, "progress")
    page.wait_for_function("document.getElementById('up-bar-label').textContent === 'Analysis finished'",
                           timeout=JOB_TIMEOUT_MS, polling=500)
    assert page.evaluate("document.getElementById('up-bar').value") == pytest.approx(1.0)
    page.wait_for_selector("#up-msg .msg-ok")
    assert not page.locator("#up-msg .msg-error").count(), page.inner_text("#up-msg")
    page.wait_for_selector(f"#loops-body tr[data-loop='{CLEAN}']")
    shot(page, "analysed")

    # --- the sticky loop is on top ---------------------------------------------------------
    first = page.locator("#loops-body tr").first
    assert first.get_attribute("data-loop") == STICKY, page.inner_text("#loops-body")
    report = _get_json(server, f"/api/v1/loops/{STICKY}/report?plots=1")
    assert report["verdict"] == "stiction"
    assert "stiction" in first.inner_text()
    assert first.get_attribute("data-severity") in ("severe", "stiction")
    # the fleet view counts both loops
    page.wait_for_function("document.getElementById('fleet-total').textContent.startsWith('2 loop')")

    # --- the triage CSV --------------------------------------------------------------------
    with page.expect_download() as dl:
        page.click("#export-csv")
    csv_path = downloads_dir / "triage.csv"
    dl.value.save_as(csv_path)
    rows = list(csv.DictReader(io.StringIO(csv_path.read_text())))
    assert [r["loop"] for r in rows][0] == STICKY
    assert {r["loop"] for r in rows} == {STICKY, CLEAN}
    assert float(rows[0]["S"]) == pytest.approx(report["quantification"]["S"], rel=1e-5)

    # --- open the sticky loop --------------------------------------------------------------
    first.locator("a.loop-link").click()
    page.wait_for_url(re.compile(rf"/loops/{STICKY}$"))
    page.wait_for_selector("body[data-ready='1']", timeout=60_000)
    assert not page.locator("#loop-msg .msg-error").count(), page.inner_text("#loop-msg")
    shot(page, "loop-page")

    # --- the phase plot and the ellipse carry the reported numbers ------------------------
    ph = report["plots"]["phase"]
    data = _plot_data(page, "phase-plot")
    cloud = _trace(data, "PV vs OP")
    assert len(cloud["x"]) == len(ph["op"])
    assert all(_close(a, b, 1e-9) for a, b in zip(cloud["x"], ph["op"], strict=True) if b is not None)
    assert all(_close(a, b, 1e-9) for a, b in zip(cloud["y"], ph["pv"], strict=True) if b is not None)
    e = ph["ellipse"]
    assert e is not None, "the sticky loop's report has no fitted ellipse"
    ell = _trace(data, "fitted ellipse")
    xs, ys = np.array(ell["x"][:-1]), np.array(ell["y"][:-1])  # the last point closes the curve
    assert xs.mean() == pytest.approx(e["xc"], abs=1e-6 * max(1, abs(e["xc"])))
    assert ys.mean() == pytest.approx(e["yc"], abs=1e-6 * max(1, abs(e["yc"])))
    r = np.hypot(xs - e["xc"], ys - e["yc"])
    assert r.max() == pytest.approx(max(e["a"], e["b"]), rel=1e-3)
    assert r.min() == pytest.approx(min(e["a"], e["b"]), rel=1e-3)
    i = int(np.argmax(r))
    if e["a"] > e["b"] * 1.01:  # the direction of the major axis is alpha (mod pi)
        ang = math.atan2(ys[i] - e["yc"], xs[i] - e["xc"])
        d = (ang - e["alpha"]) % math.pi
        assert min(d, math.pi - d) < 0.05
    for axis, length in (("major axis", e["a"]), ("minor axis", e["b"])):
        tr = _trace(data, axis)
        assert math.dist((tr["x"][0], tr["y"][0]), (tr["x"][1], tr["y"][1])) == pytest.approx(2 * length, rel=1e-6)
    if ph.get("clusters"):
        cl = _trace(data, "cluster centres")
        assert cl["x"] == pytest.approx([c[0] for c in ph["clusters"]])
        assert cl["y"] == pytest.approx([c[1] for c in ph["clusters"]])
    if ph.get("S_band"):
        band = next(t for t in data if t["name"].startswith("apparent stiction band: S "))
        assert min(band["x"]) == pytest.approx(min(ph["S_band"]))
        assert max(band["x"]) == pytest.approx(max(ph["S_band"]))
    S = report["quantification"]["S"]
    assert f"{S:.2f}" in page.inner_text("#facts")
    shot(page.locator("#phase"), "phase-plot")

    # --- the other sections drew something or said "not available" ------------------------
    for sec in ("bic-plot", "yam-plot", "mc-plot", "mc-spectrum", "mc-residual", "mc-phase", "hist-plot"):
        drawn = page.evaluate(f"!!document.getElementById('{sec}').data || !!document.querySelector('#{sec} .na')")
        assert drawn, sec

    # --- the model check: simulated phase plot over the measured one, residual against OP --
    mcp = report["plots"]["model_check"]
    assert mcp and mcp["op"], "the sticky loop has a model check"
    mph = _plot_data(page, "mc-phase")
    assert _trace(mph, "measured PV vs OP")["x"] == pytest.approx(mcp["op"])
    assert _trace(mph, "measured PV vs OP")["y"] == pytest.approx(mcp["pv"])
    assert _trace(mph, "final model")["y"] == pytest.approx(mcp["final"])
    res = _plot_data(page, "mc-residual")
    pts = [(x, y) for tr in res if tr["name"] in ("fit part", "held-out part") for x, y in zip(tr["x"], tr["y"], strict=True)]
    want = sorted(zip(mcp["op"], mcp["residual"], strict=True))
    assert len(pts) == len(want)
    assert [c for xy in sorted(pts) for c in xy] == pytest.approx([c for xy in want for c in xy])
    assert _trace(res, "held-out part")["x"], "the held-out part is marked"
    shot(page.locator("#mc"), "model-check")

    # --- the trend refines on zoom ---------------------------------------------------------
    trend = _plot_data(page, "trend-plot")
    assert {t["name"] for t in trend} >= {"PV", "OP"}
    t_all = _trace(trend, "PV")["x"]
    lo, hi = t_all[0] + 0.40 * (t_all[-1] - t_all[0]), t_all[0] + 0.45 * (t_all[-1] - t_all[0])
    page.evaluate("([lo, hi]) => Plotly.relayout('trend-plot', {'xaxis.range': [lo, hi]})", [lo, hi])
    page.wait_for_function("!!document.getElementById('trend-plot').dataset.refined", timeout=30_000)
    zoomed = [x for x in _trace(_plot_data(page, "trend-plot"), "PV")["x"] if lo <= x <= hi]
    assert len(zoomed) >= int(0.9 * (hi - lo) / report["ts"]), "the zoomed window was not fetched at full detail"
    shot(page.locator("#trends"), "trend-zoomed")
    # the same from the keyboard: "later" moves the window and refines it again
    before = page.evaluate("document.getElementById('trend-plot').dataset.refined")
    page.focus("button[data-zoom='later']")
    page.keyboard.press("Enter")
    page.wait_for_function(f"document.getElementById('trend-plot').dataset.refined !== '{before}'", timeout=30_000)
    r0, r1 = page.evaluate("document.getElementById('trend-plot').layout.xaxis.range")
    assert r0 > lo and r1 - r0 == pytest.approx(hi - lo, rel=1e-6)

    # --- what-if of the suggested compensator (when the service has the route) --------------
    if "/api/v1/loops/{loop}/whatif" in _get_json(server, "/openapi.json").get("paths", {}):
        _what_if(page, shot)

    # --- exports: report JSON and the self-contained HTML ----------------------------------
    with page.expect_download() as dl:
        page.click("#exp-json")
    jpath = downloads_dir / f"{STICKY}.json"
    dl.value.save_as(jpath)
    assert json.loads(jpath.read_text())["quantification"]["S"] == pytest.approx(S)
    with page.expect_download() as dl:
        page.click("#exp-html")
    hpath = downloads_dir / f"{STICKY}.html"
    dl.value.save_as(hpath)
    html = hpath.read_text()
    assert len(html) > 1_000_000, "plotly.js is not inlined"
    assert not re.search(r"""<script[^>]+src=|<link[^>]+href=["']?https?:""", html), "the export loads something"
    assert STICKY in html
    shot(page, "loop-page-final")
    uploaded["html"] = hpath


def _what_if(page, shot) -> None:
    page.click("#wi-run")
    page.wait_for_function("!!document.getElementById('wi-plot').data || !!document.querySelector('#wi-plot .na')",
                           timeout=120_000)
    assert not page.locator("#wi-msg .msg-error").count(), page.inner_text("#wi-msg")
    names = [t["name"] for t in _plot_data(page, "wi-plot")]
    assert "PV without" in names and "PV with" in names, names
    shot(page.locator("#comp"), "what-if")
    # the measured loop beside the model's own run, and either predictions or why they are withheld
    comp = page.inner_text("#comp-predicted")
    assert "measured" in comp and "model, no compensation" in comp, comp
    # the what-if with the loop's true tuning (the thesis PI), then stored for the analysis
    page.fill("#wi-kc", "0.15")
    page.fill("#wi-ti", "1")
    page.select_option("#wi-action", "reverse")
    page.click("#wi-run")
    page.wait_for_function("(document.getElementById('wi-controller') || {}).textContent?.includes('supplied')",
                           timeout=120_000)
    assert "Kc 0.15" in page.inner_text("#wi-controller"), page.inner_text("#wi-controller")
    assert page.locator("#wi-withheld").count() == 1
    shot(page.locator("#comp"), "what-if-tuning")
    page.click("#wi-store")
    page.wait_for_function("document.getElementById('comp-predicted').textContent.includes('tuning: supplied')",
                           timeout=JOB_TIMEOUT_MS)
    # the page reads the stored tuning back once the analysis with it is loaded; the report can show
    # "tuning: supplied" a moment before that read-back has written its note
    page.wait_for_function("document.getElementById('wi-tuning-note').textContent.includes('Stored tuning')",
                           timeout=JOB_TIMEOUT_MS)
    assert page.input_value("#wi-kc") == "0.15"


def test_html_export_opens_offline(browser, uploaded, shot):
    """The exported file draws its figures from file:// with no network request at all."""
    hpath = uploaded.get("html")
    if hpath is None:
        pytest.skip("the export of the first test is missing (it failed)")
    ctx = browser.new_context(viewport={"width": 1280, "height": 900})
    pg = ctx.new_page()
    errors, requests = [], []
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.on("request", lambda r: requests.append(r.url) if not r.url.startswith(("file:", "data:", "blob:")) else None)
    pg.goto(hpath.resolve().as_uri())
    pg.wait_for_selector("#fig-phase .main-svg")
    names = pg.evaluate("document.getElementById('fig-phase').data.map(t => t.name)")
    assert "fitted ellipse" in names
    shot(pg, "html-export")
    ctx.close()
    assert errors == [] and requests == []


def test_read_only_token_sees_no_write_controls(server, page, shot, uploaded):
    token = server.token(read_only=True)
    page.goto(f"{server.url}/?verdict=stiction&token={token}")
    page.wait_for_selector("#main:not([hidden])")
    assert "token=" not in page.url, "the token stayed in the address bar"
    assert "verdict=stiction" in page.url, "other query parameters must survive"
    assert page.evaluate("sessionStorage.getItem('loopscope.token')") == token
    page.wait_for_selector("#loops-body tr")
    # GET /api/v1/auth/me tells the role: the upload card goes without any write attempt
    page.wait_for_selector("#upload", state="hidden")
    page.wait_for_selector("#role-msg:not([hidden])")
    assert "read-only" in page.inner_text("#role-msg")
    assert page.evaluate("document.body.classList.contains('read-only')")
    shot(page, "read-only")
    if uploaded.get("html"):  # reading still works, and the loop page has no write control either
        page.goto(f"{server.url}/loops/{STICKY}")
        page.wait_for_selector("body[data-ready='1']", timeout=60_000)
        assert page.locator("#role-msg").is_visible()
        assert page.locator("#wi-store").is_hidden(), "a read-only token cannot store a tuning"
        shot(page, "read-only-loop")


def test_rejected_file_gets_a_clear_message(server, page, shot):
    page.console_watch.allow("422")
    page.goto(f"{server.url}/?token={server.admin}")
    page.wait_for_selector("#main:not([hidden])")
    _drop_files(page, "#dropzone", {"nonsense.csv": "a,b,c\nx,y,z\n1,2,3\n"})
    page.wait_for_selector("#preview:not([hidden]) .notes li")
    page.click("#up-send")
    page.wait_for_selector("#up-msg .msg-error", timeout=60_000)
    text = page.inner_text("#up-msg")
    assert "nonsense.csv" in text and "rejected" in text
    shot(page, "rejected")


@pytest.mark.parametrize("width", [768, 1280])
def test_layout_fits_and_is_keyboard_reachable(server, page, shot, width, uploaded):
    page.set_viewport_size({"width": width, "height": 1024})
    page.goto(f"{server.url}/?token={server.admin}")
    page.wait_for_selector("#loops-body tr")
    assert page.evaluate("document.documentElement.scrollWidth") <= width + 1, "the page scrolls sideways"
    shot(page, f"index-{width}")
    # Tab through the page: the drop zone, the filters and a loop link are reachable.
    seen = set()
    page.focus("body")
    for _ in range(40):
        page.keyboard.press("Tab")
        seen.add(page.evaluate("document.activeElement.id || document.activeElement.className || document.activeElement.tagName"))
    assert {"dropzone", "f-q", "f-verdict"} <= seen, seen
    assert "loop-link" in seen or page.locator("a.loop-link").count() == 0, seen
    if page.locator("a.loop-link").count():
        page.goto(f"{server.url}/loops/{STICKY}")
        page.wait_for_selector("body[data-ready='1']", timeout=60_000)
        assert page.evaluate("document.documentElement.scrollWidth") <= width + 1, "the loop page scrolls sideways"
        shot(page, f"loop-{width}")
        # a healthy loop: no ellipse, no what-if (nothing to compensate), still no console error
        page.goto(f"{server.url}/loops/{CLEAN}")
        page.wait_for_selector("body[data-ready='1']", timeout=60_000)
        assert page.locator("#wi-controls").is_hidden()
        names = [t["name"] for t in _plot_data(page, "phase-plot")]
        assert "fitted ellipse" not in names
        shot(page, f"clean-loop-{width}")


def test_export_routes_answer_for_unknown_loops_and_filter_the_csv(server, uploaded):
    """The exports router's own replies (the browser test above covers the happy path)."""
    import urllib.error

    def status(path: str, token: str | None = server.admin) -> int:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        try:
            with urllib.request.urlopen(urllib.request.Request(server.url + path, headers=headers), timeout=60) as r:
                return r.status
        except urllib.error.HTTPError as e:
            return e.code

    assert status("/api/v1/loops/NO_SUCH_LOOP/export.html") == 404
    assert status("/api/v1/loops.csv", token=None) == 401
    assert status(f"/api/v1/loops/{STICKY}/export.html", token="wrong") == 401
    req = urllib.request.Request(server.url + "/api/v1/loops.csv?verdict=no_stiction",
                                 headers={"Authorization": f"Bearer {server.admin}"})
    with urllib.request.urlopen(req, timeout=60) as r:
        assert r.headers["content-type"].startswith("text/csv")
        rows = list(csv.DictReader(io.StringIO(r.read().decode())))
    assert all(r["verdict"] == "no_stiction" for r in rows)
    if uploaded.get("html"):
        assert [r["loop"] for r in rows] == [CLEAN]


def test_triage_search_filter_sort_and_fleet_click(server, page, shot, uploaded):
    if not uploaded.get("html"):
        pytest.skip("needs the loops of the first test")
    page.goto(f"{server.url}/?token={server.admin}")
    page.wait_for_selector(f"#loops-body tr[data-loop='{CLEAN}']")
    loops = lambda: page.eval_on_selector_all("#loops-body tr[data-loop]", "rs => rs.map(r => r.dataset.loop)")  # noqa: E731
    # search by tag (server-side q), reflected in the address bar
    page.fill("#f-q", "clean")
    page.wait_for_function(f"document.querySelectorAll('#loops-body tr[data-loop]').length === 1 && "
                           f"document.querySelector('#loops-body tr').dataset.loop === '{CLEAN}'")
    assert "q=clean" in page.url
    page.fill("#f-q", "")
    page.wait_for_function("document.querySelectorAll('#loops-body tr[data-loop]').length === 2")
    # filter by verdict
    page.select_option("#f-verdict", "stiction")
    page.wait_for_function("document.querySelectorAll('#loops-body tr[data-loop]').length === 1")
    assert loops() == [STICKY]
    page.select_option("#f-verdict", "")
    page.wait_for_function("document.querySelectorAll('#loops-body tr[data-loop]').length === 2")
    # filter by cause (the stuck-valve option carries its count)
    page.select_option("#f-cause", "stiction")
    page.wait_for_function("document.querySelectorAll('#loops-body tr[data-loop]').length === 1")
    assert loops() == [STICKY] and "cause=stiction" in page.url
    assert page.locator("#f-cause option[value='stuck_valve_or_dead_instrument']").inner_text().endswith("(0)")
    page.select_option("#f-cause", "")
    page.wait_for_function("document.querySelectorAll('#loops-body tr[data-loop]').length === 2")
    # sort by name, both ways (keyboard: the header buttons)
    page.focus("th button[data-sort='loop']")
    page.keyboard.press("Enter")
    page.wait_for_function("document.querySelector(\"th button[data-sort='loop']\").closest('th').getAttribute('aria-sort') === 'ascending'")
    page.wait_for_function(f"document.querySelector('#loops-body tr').dataset.loop === '{CLEAN}'")
    page.keyboard.press("Enter")
    page.wait_for_function(f"document.querySelector('#loops-body tr').dataset.loop === '{STICKY}'")
    assert "sort=-loop" in page.url
    # one loop per page: paging
    page.goto(f"{server.url}/?limit=1")
    page.wait_for_selector("#loops-body tr[data-loop]")
    assert loops() == [STICKY] and page.inner_text("#pg-info") == "1–1 of 2"
    page.click("#pg-next")
    page.wait_for_function(f"document.querySelector('#loops-body tr').dataset.loop === '{CLEAN}'")
    # the fleet bar of 'no stiction' filters the list
    page.goto(server.url + "/")
    page.wait_for_selector("#fleet-plot .bars path")
    page.evaluate("""() => { const gd = document.getElementById('fleet-plot');
        gd.emit('plotly_click', {points: [{data: gd.data[0], customdata: 'no_stiction'}]}); }""")
    page.wait_for_function("document.getElementById('f-verdict').value === 'no_stiction'")
    page.wait_for_function("document.querySelectorAll('#loops-body tr[data-loop]').length === 1")
    assert loops() == [CLEAN]
    shot(page, "filtered")


def test_upload_preview_reads_the_three_csv_shapes(server, page):
    """The client-side header parse: one loop per file, TAG.ROLE columns, a long historian export."""
    page.goto(f"{server.url}/?token={server.admin}")
    page.wait_for_selector("#main:not([hidden])")
    got = page.evaluate("""async () => {
        const m = await import('/static/js/upload.js');
        return [
          m.inspectHead('FIC1.csv', 'timestamp,SP,PV,OP,POS\\n2026-01-01T00:00:00Z,1,2,3,4\\n', true),
          m.inspectHead('plant.csv', 't,FIC1.SP,FIC1.PV,FIC1.OP,"LIC2.PV",LIC2.OP\\n0,1,2,3,4,5\\n', true),
          m.inspectHead('hist.csv', 'timestamp,tag,value,quality\\n0,TIC3.PV,1,Good\\n0,TIC3.OP,2,Good\\n0,TIC3.SP,3,Good\\n0,TIC', false),
          m.inspectHead('bad.csv', 'a,b\\n1,2\\n', true),
        ]; }""")
    one, wide, long_, bad = got
    assert one["loops"] == [{"loop": "FIC1", "editable": True, "roles": {"t": "timestamp", "sp": "SP", "pv": "PV", "op": "OP", "mv": "POS"},
                             "defaults": {"t": "timestamp", "sp": "SP", "pv": "PV", "op": "OP", "mv": "POS"}}]
    assert [lp["loop"] for lp in wide["loops"]] == ["FIC1", "LIC2"]
    assert wide["loops"][1]["roles"] == {"t": "t", "pv": "LIC2.PV", "op": "LIC2.OP"}
    assert long_["format"] == "long" and [lp["loop"] for lp in long_["loops"]] == ["TIC3"]
    assert long_["loops"][0]["roles"] == {"t": "timestamp", "pv": "TIC3.PV", "op": "TIC3.OP", "sp": "TIC3.SP"}
    assert any("no PV" in n for n in bad["notes"])


def test_edited_mapping_is_sent_and_used(server, page, shot):
    """A DCS export whose "MV" column is the controller output: map OP to it in the preview.

    Runs after the tests that count loops: it adds one they do not expect.
    """
    rows = _simulated_csv(True, 4).splitlines()
    text = "\n".join(["t,sp,pv,mv"] + rows[1:]) + "\n"  # the op column named "mv"
    page.goto(f"{server.url}/?token={server.admin}")
    page.wait_for_selector("#main:not([hidden])")
    _drop_files(page, "#dropzone", {"DCS_MV_IS_OP.csv": text})
    row = page.locator("#preview-files tr[data-loop='DCS_MV_IS_OP']")
    row.wait_for()
    assert row.locator("select[data-role='op']").input_value() == ""
    assert row.locator("select[data-role='mv']").input_value() == "mv"
    row.locator("select[data-role='op']").select_option("mv")
    row.locator("select[data-role='mv']").select_option("")
    shot(page, "mapping-edited")
    # Without the mapping the file has no OP column and the server would refuse it (422):
    # accepted and analysed means the edited mapping travelled and was used.
    page.click("#up-send")
    page.wait_for_function("document.getElementById('up-bar-label').textContent === 'Analysis finished'",
                           timeout=JOB_TIMEOUT_MS, polling=500)
    assert not page.locator("#up-msg .msg-error").count(), page.inner_text("#up-msg")
    page.wait_for_selector("#loops-body tr[data-loop='DCS_MV_IS_OP']")
    series = _get_json(server, f"/api/v1/loops/DCS_MV_IS_OP/series?max_points={N}")
    sent_op = [float(r.split(",")[3]) for r in rows[1:]]
    assert series["op"] == pytest.approx(sent_op, abs=1e-4)


def test_wrong_token_and_oversized_upload_are_told_plainly(server, page, shot):
    # a wrong token: the sign-in form comes back with the reason (the 401s are expected)
    page.console_watch.allow("401")
    page.goto(f"{server.url}/?token=not-a-token")
    page.wait_for_selector("#signin:not([hidden]) #signin-msg .msg-error")
    assert "401" in page.inner_text("#signin-msg")
    assert page.evaluate("sessionStorage.getItem('loopscope.token')") is None
    shot(page, "wrong-token")
    # an upload over the size limit (the server's 413 reply, staged so no 200 MB file is needed)
    page.console_watch.allow("413")
    page.route("**/api/v1/datasets", lambda route: route.fulfill(
        status=413, content_type="application/json", body=json.dumps({"detail": "request body over 209715200 bytes"})))
    _sign_in_with_form(page, server)
    _drop_files(page, "#dropzone", {"huge.csv": _simulated_csv(False, 5)})
    page.wait_for_selector("#preview:not([hidden])")
    page.click("#up-send")
    page.wait_for_selector("#up-msg .msg-error")
    text = page.inner_text("#up-msg")
    assert "huge.csv" in text and "upload limit" in text
    shot(page, "too-large")


def test_a_slow_swing_is_shown_as_unconfirmed_not_as_a_period(server, page, shot):
    """A level loop swinging once every 600 s in a 900 s record: no period, a slow swing.

    Runs after the tests that count loops: it adds one they do not expect.
    """
    t = np.arange(900)
    rng = np.random.default_rng(0)
    pv = 50 + 3 * np.sin(2 * np.pi * t / 600) + 0.1 * rng.standard_normal(t.size)
    op = 40 - 2 * np.sin(2 * np.pi * (t - 40) / 600) + 0.1 * rng.standard_normal(t.size)
    text = "t,sp,pv,op\n" + "".join(f"{k},50,{a:.4f},{b:.4f}\n" for k, a, b in zip(t, pv, op, strict=True))
    page.goto(f"{server.url}/?token={server.admin}")
    page.wait_for_selector("#main:not([hidden])")
    _drop_files(page, "#dropzone", {"LIC_SLOW.csv": text})
    page.wait_for_selector("#preview:not([hidden])")
    page.click("#up-send")
    page.wait_for_function("document.getElementById('up-bar-label').textContent === 'Analysis finished'",
                           timeout=JOB_TIMEOUT_MS, polling=500)
    report = _get_json(server, "/api/v1/loops/LIC_SLOW/report")
    assert report["oscillation"]["period"] is None
    swing = report["oscillation"]["swing_period"]
    assert swing == pytest.approx(600.0, rel=0.15)
    assert report["verdict"] == "inconclusive" and "at least 3 cycles" in report["reason"]
    page.goto(f"{server.url}/loops/LIC_SLOW")
    page.wait_for_selector("#facts .fact")
    facts = page.inner_text("#facts")
    # in readable units (600 s -> "10.0 min"), as app.schemas.duration writes durations
    assert f"~{duration(swing)} (slow swing, unconfirmed)" in facts, facts
    # the page says why the loop is undecided and what it needs
    assert page.inner_text("#verdict-reason") == f"Why: {report['reason']}"
    shot(page.locator("#summary"), "slow-swing")


def test_a_marginal_verdict_is_said_on_the_loop_page_and_the_triage_list(server, page, shot):
    """A real loop whose verdict one threshold's 10 % move flips: the report flags it
    marginal and both pages say which threshold flips it.

    Which ISDB loop (development data) sits near a threshold moves whenever the
    probability is refitted, so the loop is found by analysing them with the
    ``loopscope analyze`` command first (the same engine the server runs); the pages
    are then held to what the server's own report says.

    Runs after the tests that count loops: it adds one they do not expect.
    """
    import subprocess
    import sys

    folder = pathlib.Path(__file__).resolve().parents[2] / ".." / "shared" / "realdata" / "isdb"
    files = sorted(folder.glob("*.csv")) if folder.exists() else []
    if not files:
        pytest.skip(f"{folder} not present")
    out = subprocess.run([sys.executable, "-m", "app.cli", "analyze", "--json", *map(str, files)],
                         capture_output=True, text=True, timeout=600, check=True).stdout
    marginal = [r for r in json.loads(out)["loops"] if r.get("marginal")]
    if not marginal:
        pytest.skip("no ISDB loop is marginal with this engine: nothing near a threshold to show")
    name = marginal[0]["loop"]
    path = next(f for f in files if f.stem == name)
    import httpx

    auth = {"Authorization": f"Bearer {server.admin}"}
    r = httpx.post(f"{server.url}/api/v1/datasets", headers=auth, timeout=60,
                   files=[("files", (path.name, path.read_bytes(), "text/csv"))])
    assert r.status_code == 202, r.text
    job = r.json()["job_id"]
    for _ in range(JOB_TIMEOUT_MS // 500):
        if _get_json(server, f"/api/v1/jobs/{job}")["state"] in ("done", "failed"):
            break
        page.wait_for_timeout(500)
    report = _get_json(server, f"/api/v1/loops/{name}/report")
    assert report["marginal"] is True, report["marginal_reasons"]
    assert report["marginal_reasons"] and all("flips if" in r for r in report["marginal_reasons"])
    page.goto(f"{server.url}/loops/{name}?token={server.admin}")
    page.wait_for_selector("#verdict-marginal:not([hidden])")
    said = page.inner_text("#verdict-marginal")
    assert said == "marginal: " + "; ".join(report["marginal_reasons"]), said
    page.goto(f"{server.url}/")
    page.wait_for_selector(f'#loops-body tr[data-loop="{name}"]')
    assert "marginal" in page.inner_text(f'#loops-body tr[data-loop="{name}"]')
    shot(page.locator("#loops-body"), "marginal")
