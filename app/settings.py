"""The service's settings: flags, else environment, else defaults (CONTRACT section 1).

One frozen :class:`Settings` object is built at start and refuses nonsense
(negative limits, an unwritable data directory, a URL SQLAlchemy cannot parse)
before anything listens on a port, as full-stack-fastapi-template's
``core/config.py`` refuses default secrets. :func:`get_settings` is cached so
that routers can depend on it and tests can override it.
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache

__all__ = ["Settings", "SettingsError", "get_settings", "DEFAULT_MAX_UPLOAD_BYTES"]

#: CONTRACT section 1: 200 MB upload limit by default.
DEFAULT_MAX_UPLOAD_BYTES = 200 * 1024 * 1024
#: Defaults shared with app.ingest (the CLI reads with the service's limits).
DEFAULT_MAX_LOOP_SAMPLES = 10_000_000
DEFAULT_MAX_INTERP_GAP_S = 8 * 3600.0
DEFAULT_MAX_PI_STREAMS = 1000
DEFAULT_MAX_UPLOAD_SAMPLES = 20_000_000
DEFAULT_MAX_APPEND_SAMPLES = 1_000_000


#: The resource limits (README "Limits"): setting -> environment variable.
_LIMIT_ENV = {
    "header_timeout_s": "LOOPSCOPE_HEADER_TIMEOUT_S",
    "body_timeout_s": "LOOPSCOPE_BODY_TIMEOUT_S",
    "max_connections": "LOOPSCOPE_MAX_CONNECTIONS",
    "max_connections_per_client": "LOOPSCOPE_MAX_CONNECTIONS_PER_CLIENT",
    "max_loop_samples": "LOOPSCOPE_MAX_LOOP_SAMPLES",
    "max_upload_samples": "LOOPSCOPE_MAX_UPLOAD_SAMPLES",
    "max_append_samples": "LOOPSCOPE_MAX_APPEND_SAMPLES",
    "max_interp_gap_s": "LOOPSCOPE_MAX_INTERP_GAP_S",
    "max_pi_streams": "LOOPSCOPE_MAX_PI_STREAMS",
    "max_pi_body_bytes": "LOOPSCOPE_MAX_PI_BODY_BYTES",
}


class SettingsError(ValueError):
    """A setting has a value the service cannot run with (the message names it)."""


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        return int(float(raw))
    except ValueError:
        raise SettingsError(f"{name} must be an integer, got {raw!r}") from None


def _env_float(name: str, default: float) -> float:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        return float(raw)
    except ValueError:
        raise SettingsError(f"{name} must be a number, got {raw!r}") from None


def _env_bool(name: str, default: bool) -> bool:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    v = raw.strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise SettingsError(f"{name} must be true or false, got {raw!r}")


@dataclass(frozen=True)
class Settings:
    """Everything the service is configured with.

    Parameters
    ----------
    db_url : str
        SQLAlchemy URL (``LOOPSCOPE_DB``); default a SQLite file ``./var/loopscope.db``.
    data_dir : pathlib.Path
        Uploaded and appended data, Parquet loop stores (``LOOPSCOPE_DATA_DIR``,
        default ``./var/data``).
    scheduler : str or None
        Dask scheduler address (``LOOPSCOPE_SCHEDULER``); None = in-process LocalCluster.
    admin_token : str or None
        The admin token (``LOOPSCOPE_ADMIN_TOKEN``); None = generate one at start and print it.
    max_upload_bytes : int
        Largest accepted request body of an upload or append (``LOOPSCOPE_MAX_UPLOAD_BYTES``).
    host, port : str, int
        Where ``loopscope serve`` listens (default 127.0.0.1:8000).
    examples : bool
        Load and analyse the bundled example loops at first start.
    workers_threads : int
        Threads of the in-process Dask worker (``LOOPSCOPE_THREADS``, default 2).
    rolling_window_s : float
        Length in seconds of the latest window analysed after an append
        (``LOOPSCOPE_ROLLING_WINDOW_S``, default 6 h).
    rolling_debounce_s : float
        Appends closer together than this share one rolling analysis
        (``LOOPSCOPE_ROLLING_DEBOUNCE_S``, default 30 s).
    max_parts : int
        Most multipart parts (files and fields) one upload may have.
    max_field_bytes : int
        Largest non-file form field (``mapping``, ``ts``, ``loop_type``).
    auth_fail_limit, auth_fail_window_s : int, float
        At most this many failed authentications per client IP within the window; then 429.
    cors_origins : tuple of str
        Allowed CORS origins (``LOOPSCOPE_CORS_ORIGINS``, comma separated); empty = closed.
    job_poll_s : float
        How often the job runner looks for due work.
    max_analysis_samples : int
        Longest record one analysis takes (``LOOPSCOPE_MAX_ANALYSIS_SAMPLES``, default 100,000):
        a longer loop is analysed on its latest samples, so one huge upload cannot exhaust
        the server's memory.
    header_timeout_s, body_timeout_s : float
        A request head not complete this long after its first byte (``LOOPSCOPE_HEADER_TIMEOUT_S``,
        default 10 s; 408), or a request body with no byte for this long (``LOOPSCOPE_BODY_TIMEOUT_S``,
        default 30 s), drops the connection: stalled clients cannot hold connection slots.
    max_connections : int
        Open connections before new requests get 503 (``LOOPSCOPE_MAX_CONNECTIONS``, default 1000).
    max_connections_per_client : int
        Open connections from one address; more are closed at once
        (``LOOPSCOPE_MAX_CONNECTIONS_PER_CLIENT``, default 256; raise it behind a reverse proxy).
    max_loop_samples : int
        Most samples one stored loop may hold (``LOOPSCOPE_MAX_LOOP_SAMPLES``, default 10 M: a
        200 MB upload at 1 s fits); an upload or append that would pass it is refused (422/413).
    max_upload_samples : int
        Most samples one upload may create over all its loops (``LOOPSCOPE_MAX_UPLOAD_SAMPLES``,
        default 20 M).
    max_append_samples : int
        Most new samples one append may add (``LOOPSCOPE_MAX_APPEND_SAMPLES``, default 1 M,
        11.6 days at 1 s).
    max_interp_gap_s : float
        Longest step between stored time stamps that is bridged by linear interpolation when
        data are put on the loop's grid (``LOOPSCOPE_MAX_INTERP_GAP_S``, default 8 h, PI's
        default CompMax); longer steps stay gaps (NaN).
    max_pi_streams : int
        Most streams in one PI Web API body (``LOOPSCOPE_MAX_PI_STREAMS``, default 1000).
    max_pi_body_bytes : int
        Largest PI Web API (JSON) append body (``LOOPSCOPE_MAX_PI_BODY_BYTES``, default 64 MB):
        JSON is parsed whole, at about ten times its size in memory; CSV bodies are streamed
        and have LOOPSCOPE_MAX_UPLOAD_BYTES.
    """

    db_url: str = "sqlite:///./var/loopscope.db"
    data_dir: pathlib.Path = field(default_factory=lambda: pathlib.Path("./var/data"))
    scheduler: str | None = None
    admin_token: str | None = None
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES
    host: str = "127.0.0.1"
    port: int = 8000
    examples: bool = True
    workers_threads: int = 2
    rolling_window_s: float = 6 * 3600.0
    rolling_debounce_s: float = 30.0
    max_parts: int = 64
    max_field_bytes: int = 64 * 1024
    auth_fail_limit: int = 20
    auth_fail_window_s: float = 60.0
    cors_origins: tuple[str, ...] = ()
    job_poll_s: float = 0.25
    max_analysis_samples: int = 100_000
    header_timeout_s: float = 10.0
    body_timeout_s: float = 30.0
    max_connections: int = 1000
    max_connections_per_client: int = 256
    max_loop_samples: int = DEFAULT_MAX_LOOP_SAMPLES
    max_upload_samples: int = DEFAULT_MAX_UPLOAD_SAMPLES
    max_append_samples: int = DEFAULT_MAX_APPEND_SAMPLES
    max_interp_gap_s: float = DEFAULT_MAX_INTERP_GAP_S
    max_pi_streams: int = DEFAULT_MAX_PI_STREAMS
    max_pi_body_bytes: int = 64 * 1024 * 1024

    @classmethod
    def from_env(cls, **overrides: object) -> Settings:
        """Build settings from the environment, with explicit ``overrides`` (flags) winning.

        ``None`` overrides are ignored, so argparse namespaces can be passed as-is.
        """
        env = os.environ
        values: dict[str, object] = {
            "db_url": env.get("LOOPSCOPE_DB") or cls.db_url,
            "data_dir": pathlib.Path(env.get("LOOPSCOPE_DATA_DIR") or "./var/data"),
            "scheduler": env.get("LOOPSCOPE_SCHEDULER") or None,
            "admin_token": env.get("LOOPSCOPE_ADMIN_TOKEN") or None,
            "max_upload_bytes": _env_int("LOOPSCOPE_MAX_UPLOAD_BYTES", DEFAULT_MAX_UPLOAD_BYTES),
            "host": env.get("LOOPSCOPE_HOST") or cls.host,
            "port": _env_int("LOOPSCOPE_PORT", cls.port),
            "examples": _env_bool("LOOPSCOPE_EXAMPLES", True),
            "workers_threads": _env_int("LOOPSCOPE_THREADS", cls.workers_threads),
            "rolling_window_s": _env_float("LOOPSCOPE_ROLLING_WINDOW_S", cls.rolling_window_s),
            "rolling_debounce_s": _env_float("LOOPSCOPE_ROLLING_DEBOUNCE_S", cls.rolling_debounce_s),
            "max_analysis_samples": _env_int("LOOPSCOPE_MAX_ANALYSIS_SAMPLES", cls.max_analysis_samples),
            "auth_fail_limit": _env_int("LOOPSCOPE_AUTH_FAIL_LIMIT", cls.auth_fail_limit),
            **{name: (_env_float if isinstance(getattr(cls, name), float) else _env_int)(
                _LIMIT_ENV[name], getattr(cls, name)) for name in _LIMIT_ENV},
            "cors_origins": tuple(
                o.strip() for o in (env.get("LOOPSCOPE_CORS_ORIGINS") or "").split(",") if o.strip()
            ),
        }
        known = {f.name for f in fields(cls)}
        for k, v in overrides.items():
            if k not in known:
                raise SettingsError(f"unknown setting {k!r}")
            if v is not None:
                values[k] = pathlib.Path(v) if k == "data_dir" else v
        s = cls(**values)  # type: ignore[arg-type]
        s.validate()
        return s

    def with_(self, **changes: object) -> Settings:
        """A validated copy with some settings changed (tests use this)."""
        s = replace(self, **changes)  # type: ignore[arg-type]
        s.validate()
        return s

    def validate(self) -> None:
        """Refuse settings the service cannot run with; create the data directory.

        Raises
        ------
        SettingsError
            Naming the setting, the value got and what is expected.
        """
        from sqlalchemy.engine import make_url
        from sqlalchemy.exc import ArgumentError

        try:
            make_url(self.db_url)
        except ArgumentError:
            raise SettingsError(
                f"LOOPSCOPE_DB / --db must be a SQLAlchemy URL such as "
                f"sqlite:///./var/loopscope.db or postgresql+psycopg://user@host/db, got {self.db_url!r}"
            ) from None
        if self.max_upload_bytes <= 0:
            raise SettingsError(
                f"LOOPSCOPE_MAX_UPLOAD_BYTES must be a positive number of bytes, got {self.max_upload_bytes}"
            )
        if not (0 < self.port < 65536):
            raise SettingsError(f"--port must be 1..65535, got {self.port}")
        if self.workers_threads < 1:
            raise SettingsError(f"LOOPSCOPE_THREADS must be >= 1, got {self.workers_threads}")
        if not self.rolling_window_s > 0:
            raise SettingsError(f"LOOPSCOPE_ROLLING_WINDOW_S must be > 0 s, got {self.rolling_window_s}")
        if self.rolling_debounce_s < 0:
            raise SettingsError(f"LOOPSCOPE_ROLLING_DEBOUNCE_S must be >= 0 s, got {self.rolling_debounce_s}")
        if self.max_analysis_samples < 1000:
            raise SettingsError(f"LOOPSCOPE_MAX_ANALYSIS_SAMPLES must be >= 1000, got {self.max_analysis_samples}")
        if self.max_parts < 1 or self.max_field_bytes < 1:
            raise SettingsError("max_parts and max_field_bytes must be >= 1")
        if self.auth_fail_limit < 1 or not self.auth_fail_window_s > 0:
            raise SettingsError(f"LOOPSCOPE_AUTH_FAIL_LIMIT must be >= 1, got {self.auth_fail_limit}")
        for name, env_name in _LIMIT_ENV.items():
            v = getattr(self, name)
            if not (v > 0 and v < float("inf")):
                raise SettingsError(f"{env_name} must be a positive number, got {v}")
        if self.max_loop_samples < 1000:
            raise SettingsError(f"LOOPSCOPE_MAX_LOOP_SAMPLES must be >= 1000, got {self.max_loop_samples}")
        if self.max_connections_per_client > self.max_connections:
            raise SettingsError(f"LOOPSCOPE_MAX_CONNECTIONS_PER_CLIENT ({self.max_connections_per_client}) must "
                                f"not exceed LOOPSCOPE_MAX_CONNECTIONS ({self.max_connections})")
        if self.admin_token is not None and len(self.admin_token) < 16:
            raise SettingsError(
                "LOOPSCOPE_ADMIN_TOKEN must be at least 16 characters (use `python -c "
                "\"import secrets; print(secrets.token_urlsafe(32))\"`), got a shorter one"
            )
        if self.scheduler is not None and "://" not in self.scheduler and ":" not in self.scheduler:
            raise SettingsError(
                f"LOOPSCOPE_SCHEDULER / --scheduler must be an address like tcp://host:8786, got {self.scheduler!r}"
            )
        try:
            self.data_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise SettingsError(f"LOOPSCOPE_DATA_DIR {str(self.data_dir)!r} cannot be created: {e}") from None
        if not os.access(self.data_dir, os.W_OK | os.X_OK):
            raise SettingsError(f"LOOPSCOPE_DATA_DIR {str(self.data_dir)!r} is not writable by this user")
        url = make_url(self.db_url)
        if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
            parent = pathlib.Path(url.database).expanduser().resolve().parent
            try:
                parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise SettingsError(f"the SQLite directory {str(parent)!r} cannot be created: {e}") from None


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings from the environment (cached; tests override the dependency)."""
    return Settings.from_env()
