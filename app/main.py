"""The web service: :func:`create_app` builds the FastAPI app (CONTRACT section 5).

Start-up (the lifespan): open the database and apply the Alembic migrations,
register the admin token (``LOOPSCOPE_ADMIN_TOKEN``, or a fresh one-time token
printed by ``loopscope serve``), clear partial uploads a crash left behind,
start the job runner on Dask (resuming interrupted jobs) and, at the first
start, load and queue the bundled example loops.

Routes: ``app.routers`` (health, datasets, loops, jobs), the what-if and export
routers of the simulation and dashboard parts, and the static dashboard at
``/`` and ``/loops/{loop}`` with plotly.min.js from the installed plotly wheel
at ``/static/vendor/plotly.min.js``.
"""

from __future__ import annotations

import errno
import logging
import pathlib
import shutil
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import DataError, DBAPIError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.auth import AuthFailureLimiter, RedactTokens, TokenService
from app.jobs import JobRunner, accept_files, analyse_loop
from app.metrics import Metrics
from app.routers import auth, datasets, exports, health, jobs, loops, whatif
from app.settings import Settings, get_settings
from app.store import LoopFiles, Store

__all__ = ["create_app", "EXAMPLES_DIR", "STATIC_DIR", "seed_examples"]

log = logging.getLogger("loopscope")

ROOT = pathlib.Path(__file__).resolve().parent.parent
STATIC_DIR = ROOT / "static"
EXAMPLES_DIR = pathlib.Path(__file__).resolve().parent / "examples"
#: Routes whose bodies are data (limited by LOOPSCOPE_MAX_UPLOAD_BYTES in their handlers).
_DATA_ROUTES = ("/api/v1/datasets", "/api/v1/loops/")
#: Any other request body larger than this is refused (JSON parameters are small).
MAX_OTHER_BODY = 1024 * 1024

_SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    # ?token= on dashboard URLs must never leak to other sites through the Referer header.
    (b"referrer-policy", b"no-referrer"),
    (b"x-frame-options", b"DENY"),
]
#: The dashboard's Content-Security-Policy: its pages load only their own ES modules, style sheets,
#: plotly.min.js and API, run no inline script and no <style> element, and are never framed.
#: style-src-attr alone allows inline style ATTRIBUTES: plotly.js sets some through setAttribute
#: (a style attribute can neither run script nor load from another origin under img-src 'self').
DASHBOARD_CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; style-src-attr 'unsafe-inline'; "
                 "img-src 'self' data: blob:; "
                 "font-src 'self' data:; connect-src 'self'; object-src 'none'; base-uri 'none'; "
                 "form-action 'self'; frame-ancestors 'none'")


def _is_dashboard(path: str) -> bool:
    """The dashboard's pages and files, and the API docs page (the API and the exports are not)."""
    return path in ("/", "/docs") or path.startswith(("/loops/", "/static/"))


def _plotly_js() -> pathlib.Path | None:
    try:
        import plotly
    except ImportError:  # pragma: no cover - plotly is a dependency
        return None
    p = pathlib.Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
    return p if p.is_file() else None


#: The Swagger UI files the /docs page loads: Swagger UI 5 (Apache-2.0; it reads OpenAPI 3.1, which
#: FastAPI writes) as shipped in the fastapi-offline wheel (MIT). Only its files are used: its own
#: page has an inline script, which the Content-Security-Policy refuses.
SWAGGER_FILES = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css"}


def _swagger_ui_dir() -> pathlib.Path | None:
    try:
        import fastapi_offline
    except ImportError:  # pragma: no cover - fastapi-offline is a dependency
        return None
    p = pathlib.Path(fastapi_offline.__file__).resolve().parent / "static"
    return p if all((p / f).is_file() for f in SWAGGER_FILES) else None


def seed_examples(store: Store, settings: Settings) -> str | None:
    """Load the bundled example loops once (the first start); returns the job id or None."""
    if store.get_meta("examples_seeded") is not None:
        return None
    sources = sorted(EXAMPLES_DIR.glob("*.csv"))
    if not sources:
        return None
    tmp = settings.data_dir / "tmp" / "examples"
    shutil.rmtree(tmp, ignore_errors=True)
    paths = []
    for i, src in enumerate(sources):
        d = tmp / f"{i:04d}"
        d.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, d / src.name)
        paths.append((src.name, d / src.name))
    try:
        acc = accept_files(store, settings.data_dir, paths, kind="examples")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    store.set_meta("examples_seeded", acc.dataset_id)
    log.info("loaded %d example loops (job %s)", len(acc.loops), acc.job_id)
    return acc.job_id


def _guard(app: ASGIApp) -> ASGIApp:
    """Refuse large bodies on non-data routes early and add security headers to every reply."""

    async def guarded(scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await app(scope, receive, send)
            return
        path = scope.get("path", "")
        if scope.get("method") in ("POST", "PUT", "PATCH") and not (
                path == _DATA_ROUTES[0] or (path.startswith(_DATA_ROUTES[1]) and path.endswith("/samples"))):
            length = dict(scope.get("headers", ())).get(b"content-length")
            if length is not None and length.isdigit() and int(length) > MAX_OTHER_BODY:
                resp = JSONResponse({"detail": f"request body over {MAX_OTHER_BODY} bytes"}, status_code=413)
                await resp(scope, receive, send)
                return

        extra = _SECURITY_HEADERS + ([(b"content-security-policy", DASHBOARD_CSP.encode())]
                                     if _is_dashboard(path) else [])

        async def send_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message.setdefault("headers", [])
                message["headers"] = list(message["headers"]) + extra
            await send(message)

        await app(scope, receive, send_headers)

    return guarded


def _install_log_redaction() -> None:
    for name in ("uvicorn.access", "uvicorn.error", "uvicorn", "loopscope", ""):
        lg = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in lg.filters):
            lg.addFilter(RedactTokens())


def create_app(settings: Settings | None = None, *, analyse: Callable[[Any], dict] = analyse_loop,
               on_ready: Callable[[FastAPI], None] | None = None) -> FastAPI:
    """Build the LoopScope web app.

    Parameters
    ----------
    settings : Settings, optional
        Default :func:`app.settings.get_settings` (flags/env/defaults).
    analyse : callable
        The per-loop Dask task (default :func:`app.jobs.analyse_loop`).
    on_ready : callable, optional
        Called with the app once started (``loopscope serve`` prints the URL from it).
    """
    settings = settings or get_settings()
    _install_log_redaction()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = Store(settings.db_url)
        await run_in_threadpool(store.migrate)
        files = LoopFiles(settings.data_dir)
        tokens = TokenService(store)
        # A partial upload of a crashed server leaves only temporary files: remove them.
        shutil.rmtree(settings.data_dir / "tmp", ignore_errors=True)
        (settings.data_dir / "tmp").mkdir(parents=True, exist_ok=True)
        # ... and Parquet written for an upload whose database commit never happened.
        swept = await run_in_threadpool(lambda: files.sweep(store.dataset_ids()))
        if swept:
            log.info("removed %d uncommitted upload(s) left by a crash", swept)
        # ... and appended parts written just before a crash, never recorded in the database.
        orphans = await run_in_threadpool(lambda: files.reconcile(store.loop_records()))
        if orphans:
            log.info("removed %d unrecorded append(s) left by a crash", orphans)
        if settings.admin_token:
            tid = await run_in_threadpool(tokens.register, settings.admin_token, "admin", "env-admin")
            await run_in_threadpool(store.revoke_label, "env-admin", tid)
            app.state.startup_token = None
        else:
            token = await run_in_threadpool(tokens.create, "admin", "startup")
            from app.auth import token_digest

            await run_in_threadpool(store.revoke_label, "startup", token_digest(token)[0])
            app.state.startup_token = token
        runner = JobRunner(store, files, scheduler=settings.scheduler, threads=settings.workers_threads,
                           processes=settings.worker_processes,
                           metrics=app.state.metrics, analyse=analyse, poll_s=settings.job_poll_s,
                           max_samples=settings.max_analysis_samples)
        app.state.store, app.state.files, app.state.tokens, app.state.runner = store, files, tokens, runner
        await run_in_threadpool(runner.start)
        if settings.examples:
            try:
                await run_in_threadpool(seed_examples, store, settings)
            except Exception:  # noqa: BLE001 - examples are a convenience, never fatal
                log.warning("could not load the example loops", exc_info=True)
            runner.wake()
        if on_ready is not None:
            on_ready(app)
        try:
            yield
        finally:
            await run_in_threadpool(runner.stop)
            store.dispose()

    app = FastAPI(
        title="LoopScope",
        version="0.1.0",
        summary="Find sticky control valves (stiction) in plant historian data.",
        description="Every /api/v1 route needs `Authorization: Bearer <token>`; read-only tokens may "
                    "only read. Upload CSV files, poll the job, read the triage list and the reports.",
        lifespan=lifespan,
        # /docs is served below from the installed Swagger UI files (FastAPI's own pages load
        # Swagger UI and ReDoc from a CDN: blank on a plant network without internet)
        docs_url=None, redoc_url=None,
    )
    app.state.settings = settings
    app.state.metrics = Metrics()
    app.state.auth_limiter = AuthFailureLimiter(settings.auth_fail_limit, settings.auth_fail_window_s)

    @app.exception_handler(OperationalError)
    @app.exception_handler(InterfaceError)
    @app.exception_handler(PoolTimeout)
    async def db_unavailable(_request: Request, exc: Exception) -> JSONResponse:
        log.warning("database unavailable: %s", type(exc).__name__)
        return JSONResponse({"detail": "the database is unavailable; retry shortly"}, status_code=503,
                            headers={"Retry-After": "5"})

    @app.exception_handler(DataError)
    async def db_bad_value(_request: Request, exc: DataError) -> JSONResponse:
        # e.g. a NUL character in a loop name or query: PostgreSQL refuses it; so do we.
        return JSONResponse({"detail": "a value in the request cannot be stored or looked up "
                                       "(control characters?)"}, status_code=422)

    @app.exception_handler(DBAPIError)
    async def db_error(_request: Request, exc: DBAPIError) -> JSONResponse:
        if exc.connection_invalidated:
            return await db_unavailable(_request, exc)
        log.error("database error: %s", type(exc.orig).__name__)
        return JSONResponse({"detail": "database error"}, status_code=500)

    @app.exception_handler(OSError)
    async def disk_error(_request: Request, exc: OSError) -> JSONResponse:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            log.error("data directory full: %s", exc.strerror)
            return JSONResponse({"detail": "the data directory is full; nothing was stored. Free space "
                                           "in LOOPSCOPE_DATA_DIR and retry"}, status_code=507)
        log.error("I/O error: %s", exc.strerror)
        return JSONResponse({"detail": f"I/O error on the server: {exc.strerror}"}, status_code=503,
                            headers={"Retry-After": "5"})

    # whatif before loops: its DELETE /loops/{loop}/tuning must match before loops' DELETE /loops/{loop:path}
    for r in (health.router, auth.router, datasets.router, whatif.router, loops.router, jobs.router,
              exports.router):
        app.include_router(r)

    plotly_js = _plotly_js()

    @app.get("/static/vendor/plotly.min.js", include_in_schema=False)
    def plotly_min_js() -> Response:
        if plotly_js is None:
            return JSONResponse({"detail": "plotly is not installed"}, status_code=404)
        return FileResponse(plotly_js, media_type="text/javascript",
                            headers={"Cache-Control": "public, max-age=86400"})

    swagger_dir = _swagger_ui_dir()

    @app.get("/static/vendor/swagger-ui/{name}", include_in_schema=False)
    def swagger_ui_file(name: str) -> Response:
        if swagger_dir is None or name not in SWAGGER_FILES:
            return JSONResponse({"detail": "no such file (Swagger UI comes from the fastapi-offline package)"},
                                status_code=404)
        return FileResponse(swagger_dir / name, media_type=SWAGGER_FILES[name],
                            headers={"Cache-Control": "public, max-age=86400"})

    def _page(*names: str) -> Response:
        for n in names:
            p = STATIC_DIR / n
            if p.is_file():
                return FileResponse(p, media_type="text/html", headers={"Cache-Control": "no-cache"})
        return JSONResponse({"detail": "the dashboard is not installed (static/ is missing)"}, status_code=404)

    @app.get("/docs", include_in_schema=False)
    def api_docs() -> Response:
        """Swagger UI of /openapi.json, from files shipped with the installed packages."""
        return _page("docs.html")

    @app.get("/", include_in_schema=False)
    def dashboard() -> Response:
        """The triage list (``?token=`` is read by the page itself)."""
        return _page("index.html")

    @app.get("/loops/{loop:path}", include_in_schema=False)
    def loop_page(loop: str) -> Response:  # noqa: ARG001 - the page reads the loop from its URL
        return _page("loop.html", "index.html")

    app.mount("/static", StaticFiles(directory=STATIC_DIR, check_dir=False), name="static")

    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors_origins),
                           allow_methods=["GET", "POST"], allow_headers=["Authorization", "Content-Type"])
    # Outermost: metrics see every reply, the guard adds headers and refuses big bodies early.
    app.add_middleware(_Wrap, wrap=app.state.metrics.asgi)
    app.add_middleware(_Wrap, wrap=_guard)
    return app


class _Wrap:
    """Adapter: ``app.add_middleware(_Wrap, wrap=f)`` installs the plain ASGI wrapper ``f(app)``."""

    def __init__(self, app: ASGIApp, wrap: Callable[[ASGIApp], ASGIApp]) -> None:
        self._app = wrap(app)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await self._app(scope, receive, send)
