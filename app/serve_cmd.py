"""``loopscope serve`` and ``loopscope token create`` (CONTRACT section 1)."""

from __future__ import annotations

import argparse
import sys
import threading
import time

__all__ = ["run", "run_token", "guarded_protocol", "port_in_use"]


def _settings(args: argparse.Namespace, **extra: object):  # noqa: ANN202 - app.settings.Settings
    from app.settings import Settings

    return Settings.from_env(
        db_url=getattr(args, "db", None), host=getattr(args, "host", None), port=getattr(args, "port", None),
        scheduler=getattr(args, "scheduler", None),
        examples=False if getattr(args, "no_examples", False) else None, **extra)


def _announce(app, host: str, port: int, listening) -> None:  # noqa: ANN001 - FastAPI, callable
    """Print the dashboard URL (with the one-time admin token) once the server listens and the
    queued loops (the examples at first start) are analysed."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    base = f"http://{shown}:{port}/"
    token = app.state.startup_token
    store = app.state.store

    def wait_and_print() -> None:
        deadline = time.monotonic() + 180
        while not listening():
            if time.monotonic() > deadline:
                return
            time.sleep(0.1)
        announced = False
        while time.monotonic() < deadline:
            try:
                if not store.any_unfinished():
                    break
            except Exception:  # noqa: BLE001 - the URL matters more than the wait
                break
            if not announced:
                print("loopscope: analysing the queued loops (the example loops at first start)...",
                      file=sys.stderr, flush=True)
                announced = True
            time.sleep(0.5)
        if token:
            print(f"LoopScope is ready: {base}?token={token}", flush=True)
            print("(a one-time admin token; a new one is printed at each start. "
                  "Set LOOPSCOPE_ADMIN_TOKEN to keep one.)", flush=True)
        else:
            print(f"LoopScope is ready: {base} (sign in with LOOPSCOPE_ADMIN_TOKEN: {base}?token=...)",
                  flush=True)

    threading.Thread(target=wait_and_print, name="loopscope-announce", daemon=True).start()


def guarded_protocol(header_timeout_s: float, body_timeout_s: float, per_client: int) -> type:
    """uvicorn's h11 protocol with the timeouts and the per-address cap uvicorn lacks.

    uvicorn has no header timeout (``timeout_keep_alive`` only runs between requests) and
    counts every open connection against ``limit_concurrency``: a client that opens ~1000
    connections and sends half a request line makes every request answer 503 (slowloris).
    This class drops (1) a connection whose request head is not complete ``header_timeout_s``
    after it began (a 408 is written first; a connection that sent nothing at all is closed
    silently, as uvicorn closes idle keep-alive ones, since browsers open spare connections), (2) a connection whose request body stalls for
    ``body_timeout_s`` between two reads (not while the server itself paused reading), and
    (3) at once, any connection beyond ``per_client`` open ones from the same address, so one
    client can never hold the server's connection slots.
    """
    import asyncio
    import time

    from uvicorn.protocols.http.h11_impl import H11Protocol

    open_per_client: dict[str, int] = {}
    tick = max(0.05, min(header_timeout_s, body_timeout_s) / 4)

    class GuardedH11Protocol(H11Protocol):
        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._addr = self.client[0] if self.client else ""
            n = open_per_client.get(self._addr, 0) + 1
            open_per_client[self._addr] = n
            self._head_deadline: float | None = time.monotonic() + header_timeout_s
            self._head_bytes = False  # some bytes of the pending request head have arrived
            self._body_deadline: float | None = None
            self._watch: asyncio.TimerHandle | None = None
            if n > per_client:
                self.logger.warning("refused a connection from %s: %d open (LOOPSCOPE_MAX_CONNECTIONS_PER_CLIENT)",
                                    self._addr, n - 1)
                transport.abort()
                return
            self._watch = self.loop.call_later(tick, self._check)

        def connection_lost(self, exc: Exception | None) -> None:
            n = open_per_client.get(self._addr, 1) - 1
            if n > 0:
                open_per_client[self._addr] = n
            else:
                open_per_client.pop(self._addr, None)
            if self._watch is not None:
                self._watch.cancel()
                self._watch = None
            super().connection_lost(exc)

        def data_received(self, data: bytes) -> None:
            now = time.monotonic()
            before = self.cycle
            idle = before is None or before.response_complete
            if idle:
                if self._head_deadline is None:  # the first bytes of the next request
                    self._head_deadline = now + header_timeout_s
                self._head_bytes = True
            super().data_received(data)
            cycle = self.cycle
            if cycle is not None and cycle is not before:  # a request head was read
                self._head_deadline, self._head_bytes = None, False
            if cycle is not None and not cycle.response_complete and cycle.more_body:
                self._body_deadline = now + body_timeout_s
            else:
                self._body_deadline = None

        def on_response_complete(self) -> None:
            self._body_deadline = None
            super().on_response_complete()
            if self.cycle is not None and self.cycle.response_complete:
                self._head_deadline = None  # keep-alive: uvicorn's own timer until the next bytes

        def _check(self) -> None:
            self._watch = None
            if self.transport.is_closing():
                return
            now = time.monotonic()
            cycle = self.cycle
            if self._head_deadline is not None and now > self._head_deadline and (
                    cycle is None or cycle.response_complete):
                if self._head_bytes:
                    self.transport.write(b"HTTP/1.1 408 Request Timeout\r\ncontent-length: 0\r\n"
                                         b"connection: close\r\n\r\n")
                self.transport.close()
                return
            if (self._body_deadline is not None and now > self._body_deadline and cycle is not None
                    and cycle.more_body and not cycle.response_started and not self.flow.read_paused):
                self.logger.info("dropped a connection from %s: the request body stalled for %g s",
                                 self._addr, body_timeout_s)
                self.transport.close()
                return
            if self.flow.read_paused and self._body_deadline is not None:
                self._body_deadline = now + body_timeout_s  # the server is behind, not the client
            self._watch = self.loop.call_later(tick, self._check)

    return GuardedH11Protocol


def port_in_use(host: str, port: int) -> str | None:
    """Why ``host:port`` cannot be listened on (a one-line message naming the port and the
    way to choose another), or None when it can. Checked before the app starts its
    executor: a busy port found by uvicorn after start-up printed Dask tracebacks and took
    a minute to give up (issue 18)."""
    import errno
    import socket

    if port == 0:
        return None
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as e:
        return f"cannot listen on {host}:{port}: {e.strerror}; pass --host with a local address"
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as sock:
        # as uvicorn binds: SO_REUSEADDR, so only a live listener (not TIME_WAIT) counts as busy
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(addr)
        except OSError as e:
            what = "is in use (another LoopScope or program listens there)" if e.errno == errno.EADDRINUSE \
                else f"cannot be opened ({e.strerror})"
            return (f"port {port} on {host} {what}; choose another port: loopscope serve --port {port + 1} "
                    f"(make run PORT={port + 1}), or LOOPSCOPE_PORT")
    return None


def run(args: argparse.Namespace) -> int:
    """Serve the API and dashboard until interrupted; 2 on bad settings or a busy port."""
    from app.settings import SettingsError

    try:
        settings = _settings(args)
    except SettingsError as e:
        print(f"loopscope serve: {e}", file=sys.stderr)
        return 2
    busy = port_in_use(settings.host, settings.port)
    if busy:
        print(f"loopscope serve: {busy}", file=sys.stderr)
        return 2
    import uvicorn

    from app.auth import RedactTokens
    from app.main import create_app

    holder: list = []
    app = create_app(settings, on_ready=lambda a: _announce(
        a, settings.host, settings.port, lambda: bool(holder) and holder[0].started))
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level="info",
                            access_log=True, proxy_headers=False, timeout_graceful_shutdown=10,
                            limit_concurrency=settings.max_connections, timeout_keep_alive=5,
                            http=guarded_protocol(settings.header_timeout_s, settings.body_timeout_s,
                                                  settings.max_connections_per_client))
    import logging

    # uvicorn configures its loggers in Config(); filter after that so no token reaches a log.
    for name in ("uvicorn.access", "uvicorn.error"):
        logging.getLogger(name).addFilter(RedactTokens())
    server = uvicorn.Server(config)
    holder.append(server)
    try:
        server.run()
    except KeyboardInterrupt:  # pragma: no cover - interactive stop
        pass
    except SystemExit as e:  # uvicorn exits 1 when it cannot bind the port
        return int(e.code or 1)
    return 0 if server.started else 1


def run_token(args: argparse.Namespace) -> int:
    """Create a token in the configured database and print it (once; only its digest is kept)."""
    from app.settings import SettingsError

    try:
        settings = _settings(args)
    except SettingsError as e:
        print(f"loopscope token: {e}", file=sys.stderr)
        return 2
    from app.auth import TokenService
    from app.store import Store

    store = Store(settings.db_url)
    try:
        store.migrate()
        role = "read-only" if getattr(args, "read_only", False) else "admin"
        token = TokenService(store).create(role, label="cli")
    finally:
        store.dispose()
    print(token)
    print(f"(a {role} token; keep it: only its hash is stored)", file=sys.stderr)
    return 0
