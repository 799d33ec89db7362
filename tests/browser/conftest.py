"""Browser tests: a real ``loopscope serve`` process and Debian's headless Chromium.

Chromium comes from apt (``.ci/run`` installs it; point ``LOOPSCOPE_CHROMIUM``
elsewhere if needed). Without it the browser tests fail under CI (``CI=true``)
and are skipped with the reason otherwise. Screenshots of every step go to
``test-output/screenshots/`` (gitignored).
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import secrets
import shutil

import pytest

from tests.serverproc import Server  # the one launcher of real server processes

ROOT = pathlib.Path(__file__).resolve().parents[2]
OUTPUT = ROOT / "test-output"
SHOTS = OUTPUT / "screenshots"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]


def _chromium() -> str:
    path = os.environ.get("LOOPSCOPE_CHROMIUM", "/usr/bin/chromium")
    if os.path.isfile(path) and os.access(path, os.X_OK):
        return path
    reason = (f"chromium not found at {path!r}: install it with `apt-get install -y chromium` "
              "or set LOOPSCOPE_CHROMIUM")
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture(scope="session", autouse=True)
def _fresh_screenshots() -> None:
    """Screenshots of this run only (stale ones from an earlier run would mislead)."""
    shutil.rmtree(SHOTS, ignore_errors=True)


@pytest.fixture(scope="session")
def chromium_path() -> str:
    return _chromium()


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory, chromium_path: str) -> Server:  # noqa: ARG001
    """``loopscope serve --no-examples`` on a free loopback port, temp data dir and SQLite db."""
    tmp = tmp_path_factory.mktemp("loopscope-browser")
    OUTPUT.mkdir(exist_ok=True)
    env = dict(os.environ)
    env.pop("LOOPSCOPE_SCHEDULER", None)
    srv = Server(tmp, f"sqlite:///{tmp / 'loopscope.db'}", env=env,
                 admin="lsk_test_" + secrets.token_urlsafe(24), log_dir=OUTPUT)
    try:
        srv.start(timeout=90)
    except RuntimeError as e:
        pytest.fail(str(e))
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def browser(chromium_path: str):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        yield b
        b.close()


class ConsoleWatch:
    """Every console error and uncaught page error of a page; tests may allow named ones."""

    def __init__(self) -> None:
        self.errors: list[str] = []
        self.allowed: list[str] = []

    def allow(self, fragment: str) -> None:
        """Tolerate console errors containing ``fragment`` (an expected 4xx of the test)."""
        self.allowed.append(fragment)

    def unexpected(self) -> list[str]:
        return [e for e in self.errors if not any(a in e for a in self.allowed)]


@pytest.fixture
def page(browser, request: pytest.FixtureRequest):
    """A fresh 1280x900 page; the test fails on any console error or page error it did not allow.

    The dashboard's Content-Security-Policy is bypassed here: Playwright's ``wait_for_function``
    compiles its predicate with eval, which the policy forbids. ``strict_page`` keeps the policy
    (tests/browser/test_csp.py drives both pages under it).
    """
    yield from _watched_page(browser, request, bypass_csp=True)


@pytest.fixture
def strict_page(browser, request: pytest.FixtureRequest):
    """As ``page``, under the dashboard's Content-Security-Policy."""
    yield from _watched_page(browser, request, bypass_csp=False)


def _watched_page(browser, request: pytest.FixtureRequest, *, bypass_csp: bool):  # noqa: ANN001, ANN202
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True,
                              bypass_csp=bypass_csp)
    pg = ctx.new_page()
    watch = ConsoleWatch()

    def on_console(msg) -> None:  # noqa: ANN001 - playwright ConsoleMessage
        if msg.type == "error":
            loc = msg.location or {}
            watch.errors.append(f"console: {msg.text} ({loc.get('url', '')})")

    pg.on("console", on_console)
    pg.on("pageerror", lambda exc: watch.errors.append(f"pageerror: {exc}"))
    pg.on("response", lambda r: watch.errors.append(f"http {r.status}: {r.url}") if r.status >= 400 else None)
    pg.console_watch = watch
    yield pg
    ctx.close()
    bad = watch.unexpected()
    if bad and not (hasattr(request.node, "rep_call") and request.node.rep_call.failed):
        pytest.fail("console or page errors:\n" + "\n".join(bad))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):  # noqa: ANN001
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)


@pytest.fixture
def shot(request: pytest.FixtureRequest):
    """``shot(page_or_locator, "name")`` saves test-output/screenshots/<test>-<nn>-<name>.png."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    test = request.node.name.replace("[", "-").replace("]", "")
    counter = iter(range(1, 100))

    def take(target, name: str) -> pathlib.Path:  # noqa: ANN001 - a playwright Page or Locator
        p = SHOTS / f"{test}-{next(counter):02d}-{name}.png"
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
        if hasattr(target, "goto"):
            target.screenshot(path=str(p), full_page=True)
        else:
            target.screenshot(path=str(p))
        return p

    return take


@pytest.fixture(scope="session")
def downloads_dir() -> pathlib.Path:
    d = OUTPUT / "downloads"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    return d
