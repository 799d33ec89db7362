"""Plant time on the loop page and /docs offline (issue 18, deliverables 2 and 3).

A real ``loopscope serve`` and headless Chromium. A sticky loop with ISO 8601 stamps is
dropped on the dashboard; its trend must show the plant's wall clock (a date axis whose
ticks read the stamps' day and hours) and its stick-slip episodes must be listed in that
time and be found on the trend. /docs must render Swagger UI's operations with every
request that leaves the machine refused, under the Content-Security-Policy.
"""

from __future__ import annotations

import datetime as dt
import re
import urllib.parse

import pytest

from tests.browser.test_dashboard import (
    JOB_TIMEOUT_MS,
    _drop_files,
    _plot_data,
    _sign_in_with_form,
    _trace,
)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(900)]

LOOP = "FIC_ISO"
T0 = dt.datetime(2026, 3, 1, 8, 0, tzinfo=dt.UTC)
N = 2000


def _iso_sticky_csv() -> str:
    """A simulated sticky loop (Choudhury S 6, J 3) stamped 1 s apart from 2026-03-01 08:00 UTC."""
    from tests.app.conftest import stiction_csv

    lines = stiction_csv(5, n=N, S=6.0, J=3.0).decode().strip().splitlines()
    rows = ["timestamp,sp,pv,op"]
    for ln in lines[1:]:
        t, rest = ln.split(",", 1)
        rows.append((T0 + dt.timedelta(seconds=float(t))).strftime("%Y-%m-%dT%H:%M:%SZ") + "," + rest)
    return "\n".join(rows) + "\n"


def _utc(text: str) -> dt.datetime:
    return dt.datetime.fromisoformat(text.strip()).replace(tzinfo=dt.UTC)


def _axis_time(v: str | float) -> dt.datetime:
    """A date axis's range value: Plotly's date string (UTC) or ms since the epoch."""
    return dt.datetime.fromtimestamp(v / 1000, tz=dt.UTC) if isinstance(v, int | float) else _utc(v)


def test_trend_ticks_and_episodes_read_in_plant_time(server, page, shot):
    _sign_in_with_form(page, server)
    _drop_files(page, "#dropzone", {f"{LOOP}.csv": _iso_sticky_csv()})
    page.wait_for_selector(f"#preview-files tr[data-loop='{LOOP}']")
    assert page.locator(f"#preview-files tr[data-loop='{LOOP}'] select[data-role='t']").input_value() == "timestamp"
    page.click("#up-send")
    page.wait_for_function("document.getElementById('up-bar-label').textContent === 'Analysis finished'",
                           timeout=JOB_TIMEOUT_MS, polling=500)
    assert not page.locator("#up-msg .msg-error").count(), page.inner_text("#up-msg")

    page.goto(server.url + "/loops/" + urllib.parse.quote(LOOP, safe=""))
    page.wait_for_selector("body[data-ready='1']", timeout=60_000)
    page.wait_for_function("(document.getElementById('trend-plot').data || []).length > 0", timeout=60_000)
    shot(page.locator("#trends"), "trend")

    # the axis is the plant's clock: a date axis, PV's first point at the first stamp
    layout = page.evaluate("(() => { const x = document.getElementById('trend-plot').layout.xaxis; "
                           "return {type: x.type, title: x.title.text}; })()")
    assert layout == {"type": "date", "title": "time (UTC)"}
    pv = _trace(_plot_data(page, "trend-plot"), "PV")["x"]
    assert pv[0] == T0.timestamp() * 1000 and pv[-1] == (T0.timestamp() + N - 1) * 1000
    # what the reader sees: tick labels in hours and minutes of that morning, and the day
    # (SVG text: its lines are tspans, read whole with textContent)
    ticks = [t.strip() for t in page.evaluate(
        "Array.from(document.querySelectorAll('#trend-plot .xtick text')).map((e) => e.textContent || '')")
        if t.strip()]
    assert ticks, "no tick labels on the trend"
    times = [re.search(r"(\d\d):(\d\d)", t) for t in ticks]
    assert all(times), ticks
    assert all(8 <= int(m.group(1)) <= 8 + (N // 3600) for m in times if m), ticks
    assert any("Mar 1, 2026" in t for t in ticks), ticks
    assert not any(re.search(r"\d\.\d+B|1\.7\d+e", t) for t in ticks), "epoch seconds on the axis"

    # the episodes are listed in plant time, inside the record
    table = page.locator("#stickslip-table table")
    table.wait_for()
    heads = table.locator("thead th").all_inner_texts()
    assert heads[:3] == ["start (UTC)", "stop (UTC)", "lasted"], heads
    first = table.locator("tbody tr").first
    cells = first.locator("th, td")  # the first cell is the row's header
    start, stop = (_utc(cells.nth(i).inner_text()) for i in (0, 1))
    assert T0 <= start <= stop <= T0 + dt.timedelta(seconds=N - 1), (start, stop)
    assert re.fullmatch(r"[\d.]+ (s|min)", cells.nth(2).inner_text().strip())
    shot(page.locator("#stickslip-table"), "episodes")

    # ... and found on the trend: "show on trend" zooms onto it, the window refined from /series
    before = page.evaluate("document.getElementById('trend-plot').dataset.refined || ''")
    first.get_by_role("button", name="show on trend").click()
    page.wait_for_function(f"(document.getElementById('trend-plot').dataset.refined || '') !== '{before}'",
                           timeout=30_000)
    r0, r1 = map(_axis_time, page.evaluate("document.getElementById('trend-plot').layout.xaxis.range"))
    assert r0 <= start and stop <= r1, (r0, r1, start, stop)
    assert (r1 - r0).total_seconds() < N / 2, "the zoom shows the episode, not the record"
    shot(page.locator("#trends"), "episode-on-trend")


def test_docs_render_with_the_network_blocked(server, strict_page, shot):
    page = strict_page
    host = urllib.parse.urlsplit(server.url).hostname
    outside: list[str] = []

    def route(r) -> None:  # noqa: ANN001 - a playwright Route
        if urllib.parse.urlsplit(r.request.url).hostname in (host, "localhost", "127.0.0.1"):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    page.context.route("**/*", route)
    resp = page.goto(server.url + "/docs")
    assert resp.status == 200 and "script-src 'self'" in resp.headers.get("content-security-policy", "")
    page.wait_for_selector(".swagger-ui .opblock", timeout=60_000)
    ops = page.locator(".swagger-ui .opblock-summary-path").all_inner_texts()
    shot(page, "docs")
    assert any("/api/v1/loops/{loop}/series" in o.replace("\u200b", "") for o in ops), ops[:10]
    assert len(ops) >= 15, ops
    assert page.locator(".swagger-ui .info .title").inner_text().startswith("LoopScope")
    assert outside == [], f"/docs asked the network for {outside}"
