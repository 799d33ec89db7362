"""The dashboard under its Content-Security-Policy, with markup in loop names (issue 20 findings 7, 11).

A real ``loopscope serve`` and headless Chromium: the pages carry the CSP and
the usual headers, draw every figure without one CSP violation (no inline
script or style), show loop names such as ``<b>x</b>`` as text in the table,
the treemap and the loop page, and delete a loop from its page after a
confirmation.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.parse
import urllib.request

import pytest

pytestmark = [pytest.mark.browser, pytest.mark.timeout(900)]

BOLD = "<b>x</b>"
LINK = "<a href='http://example.com/'>y</a>"
JOB_TIMEOUT_S = 420
#: Records CSP violations in the page (they are console errors too, which the page fixture fails on).
WATCH_CSP = """window.__csp = [];
document.addEventListener('securitypolicyviolation',
  (e) => window.__csp.push(e.violatedDirective + ' ' + e.blockedURI + ' ' + (e.sourceFile || '')));"""


def _api(server, path: str, *, method: str = "GET", body: bytes | None = None, ctype: str | None = None):  # noqa: ANN202
    req = urllib.request.Request(server.url + "/api/v1" + path, data=body, method=method,
                                 headers={"Authorization": f"Bearer {server.admin}",
                                          **({"Content-Type": ctype} if ctype else {})})
    with urllib.request.urlopen(req, timeout=60) as r:
        raw = r.read()
        return r.status, (json.loads(raw) if raw and "json" in r.headers.get("content-type", "") else raw)


def _sticky_csv() -> bytes:
    """Two simulated sticky loops whose tags are markup (a multi-loop wide file)."""
    from tests.app.conftest import stiction_csv

    lines = stiction_csv(5, n=2000, S=6.0, J=3.0).decode().strip().splitlines()
    head = ["t"] + [f"{tag}.{r}" for tag in (BOLD, LINK) for r in ("SP", "PV", "OP")]
    rows = [ln.split(",") for ln in lines[1:]]
    return ("\n".join([",".join(head)] + [",".join([r[0], *r[1:], *r[1:]]) for r in rows]) + "\n").encode()


@pytest.fixture(scope="module")
def markup_loops(server):  # noqa: ANN001, ANN201
    boundary = "csp-test-boundary"
    body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"files\"; filename=\"markup.csv\"\r\n"
            f"Content-Type: text/csv\r\n\r\n").encode() + _sticky_csv() + f"\r\n--{boundary}--\r\n".encode()
    status, acc = _api(server, "/datasets", method="POST", body=body,
                       ctype=f"multipart/form-data; boundary={boundary}")
    assert status == 202 and sorted(acc["loops"]) == sorted([BOLD, LINK]), acc
    import time

    deadline = time.monotonic() + JOB_TIMEOUT_S
    while _api(server, f"/jobs/{acc['job_id']}")[1]["state"] not in ("done", "failed"):
        assert time.monotonic() < deadline, "analysis did not finish"
        time.sleep(0.5)
    yield acc["loops"]
    for name in (BOLD, LINK):  # leave the shared server as the other browser tests expect it
        try:
            _api(server, "/loops/" + urllib.parse.quote(name, safe=""), method="DELETE")
        except urllib.error.HTTPError:
            pass


def test_pages_carry_the_csp_and_headers(server) -> None:  # noqa: ANN001
    for path in ("/", "/loops/" + urllib.parse.quote(BOLD, safe=""), "/static/js/triage.js"):
        with urllib.request.urlopen(server.url + path, timeout=30) as r:
            h = r.headers
            csp = h["Content-Security-Policy"]
            rules = dict(r.strip().split(" ", 1) for r in csp.split(";"))
            assert rules["script-src"] == "'self'" and rules["style-src"] == "'self'", csp  # nothing inline
            assert rules["frame-ancestors"] == "'none'" and rules["object-src"] == "'none'", csp
            assert h["X-Content-Type-Options"] == "nosniff" and h["X-Frame-Options"] == "DENY"
            assert h["Referrer-Policy"] == "no-referrer"


def test_markup_in_names_is_text_and_nothing_violates_the_csp(server, strict_page, shot, markup_loops) -> None:  # noqa: ANN001
    page = strict_page
    page.add_init_script(WATCH_CSP)
    page.goto(f"{server.url}/?token={server.admin}")
    row = page.locator("#loops-body tr", has=page.locator("a.loop-link", has_text=BOLD))
    row.wait_for()
    assert row.locator("a.loop-link").inner_text() == BOLD
    assert row.locator("b").count() == 0
    # The treemap of the worst loops shows both names as text: no bold tspan, no live link.
    page.wait_for_selector("#fleet-plot .treemaplayer text.slicetext")
    texts = page.eval_on_selector_all("#fleet-plot .treemaplayer text.slicetext", "ts => ts.map(t => t.textContent)")
    assert any(BOLD in t for t in texts) and any(LINK in t for t in texts), texts
    assert page.locator("#fleet-plot svg a").count() == 0
    assert page.locator("#fleet-plot tspan[style*='bold']").count() == 0
    shot(page, "markup-names")
    assert page.evaluate("window.__csp") == []
    # The loop page draws every figure under the same policy.
    page.goto(f"{server.url}/loops/{urllib.parse.quote(BOLD, safe='')}")
    page.wait_for_selector("body[data-ready='1']", timeout=120_000)
    assert page.inner_text("#loop-title") == BOLD and page.locator("#loop-title b").count() == 0
    page.wait_for_selector("#phase-plot .main-svg")
    shot(page, "loop-page")
    assert page.evaluate("window.__csp") == []


def test_delete_from_the_loop_page_asks_first(server, strict_page, shot, markup_loops) -> None:  # noqa: ANN001
    page = strict_page
    page.goto(f"{server.url}/loops/{urllib.parse.quote(LINK, safe='')}?token={server.admin}")
    page.wait_for_selector("body[data-ready='1']", timeout=120_000)
    asked: list[str] = []

    def dismiss(d) -> None:  # noqa: ANN001 - playwright Dialog
        asked.append(d.message)
        d.dismiss()

    page.once("dialog", dismiss)
    page.click("#delete-loop")
    page.wait_for_timeout(300)
    assert asked and LINK in asked[0]
    names = [r["loop"] for r in _api(server, "/loops?limit=1000")[1]["loops"]]
    assert LINK in names  # dismissed: nothing deleted
    page.once("dialog", lambda d: d.accept())
    with page.expect_navigation():
        page.click("#delete-loop")
    page.wait_for_selector("#loops-body tr")
    names = [r["loop"] for r in _api(server, "/loops?limit=1000")[1]["loops"]]
    assert LINK not in names and BOLD in names
    shot(page, "after-delete")
