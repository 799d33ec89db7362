"""Bearer-token authentication (CONTRACT section 5).

Tokens are random strings shown once; the database keeps only their SHA-256
digest under a per-token id (the first 16 hex digits of the digest, used for
the lookup), and the full digest is compared in constant time
(:func:`hmac.compare_digest`). Two roles: ``admin`` (read and write) and
``read-only`` (GET only). Failed authentications are counted in a sliding
window per client address and per (address, credential): a credential that
keeps failing gets 429 without being looked up again, and an address past the
limit gets 429 instead of 401 for every credential that fails, but a valid
token is always served, so one misconfigured client behind a reverse proxy
(all clients share its address) locks out nobody else. Tokens never reach a
log: the access-log filter below redacts ``token=`` query values and the app
never logs headers.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import re
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status

__all__ = [
    "ROLES",
    "Principal",
    "TokenService",
    "AuthFailureLimiter",
    "RedactTokens",
    "require_reader",
    "require_admin",
    "Reader",
    "Admin",
    "token_digest",
]

ROLES = ("admin", "read-only")
TOKEN_PREFIX = "lsk_"


def token_digest(token: str) -> tuple[str, str]:
    """(token id, SHA-256 hex digest) of a token string."""
    digest = hashlib.sha256(token.encode("utf-8")).hexdigest()
    return digest[:16], digest


@dataclass(frozen=True)
class Principal:
    """Who made a request."""

    token_id: str
    role: str

    @property
    def can_write(self) -> bool:
        return self.role == "admin"


class TokenService:
    """Create and check tokens against the store."""

    #: A valid token is re-checked against the database at most this often (seconds), so a
    #: revocation takes effect within this time; saves one query per request under load.
    CACHE_S = 10.0

    def __init__(self, store) -> None:  # noqa: ANN001 - app.store.Store (import cycle-free)
        self.store = store
        self._cache: dict[str, tuple[Principal, float]] = {}
        self._lock = threading.Lock()

    def create(self, role: str, label: str = "") -> str:
        """A new random token with ``role``; only its digest is stored. Returns the token."""
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        token = TOKEN_PREFIX + secrets.token_urlsafe(32)
        self.register(token, role, label)
        return token

    def register(self, token: str, role: str, label: str = "") -> str:
        """Store the digest of a given token (the admin token from LOOPSCOPE_ADMIN_TOKEN)."""
        token_id, digest = token_digest(token)
        self.store.add_token(token_id, digest, role, label)
        return token_id

    def check(self, token: str) -> Principal | None:
        """The principal of a valid token, else None."""
        if not token or len(token) > 512:
            return None
        token_id, digest = token_digest(token)
        t = time.monotonic()
        with self._lock:
            hit = self._cache.get(digest)
        if hit is not None and hit[1] > t:
            return hit[0]
        row = self.store.get_token(token_id)
        if row is None:
            # Compare anyway so a miss costs the same as a wrong digest.
            hmac.compare_digest(digest, "0" * 64)
            return None
        stored, role = row
        if not hmac.compare_digest(digest, stored):
            return None
        p = Principal(token_id=token_id, role=role)
        with self._lock:
            if len(self._cache) > 10000:
                self._cache.clear()
            self._cache[digest] = (p, t + self.CACHE_S)
        return p


class AuthFailureLimiter:
    """At most ``limit`` failed authentications per key (an address, or an address and a
    credential digest) within ``window_s`` seconds."""

    def __init__(self, limit: int, window_s: float) -> None:
        self.limit = limit
        self.window_s = window_s
        self._fails: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _trim(self, q: deque[float], t: float) -> None:
        while q and q[0] <= t - self.window_s:
            q.popleft()

    def blocked(self, client: str) -> float:
        """Seconds until ``client`` may try again (0 = not blocked)."""
        t = time.monotonic()
        with self._lock:
            q = self._fails.get(client)
            if not q:
                return 0.0
            self._trim(q, t)
            if len(q) < self.limit:
                return 0.0
            return max(0.0, q[0] + self.window_s - t)

    #: Most keys kept; past it expired keys go, then the least recently failing half.
    MAX_KEYS = 10000

    def fail(self, client: str) -> None:
        t = time.monotonic()
        with self._lock:
            q = self._fails.setdefault(client, deque())
            self._trim(q, t)
            q.append(t)
            if len(self._fails) > self.MAX_KEYS:  # bound memory under a spray of addresses or credentials
                for k, v in list(self._fails.items()):
                    self._trim(v, t)
                    if not v:
                        del self._fails[k]
                if len(self._fails) > self.MAX_KEYS:
                    by_age = sorted(self._fails, key=lambda k: self._fails[k][-1])
                    for k in by_age[: len(by_age) // 2]:
                        del self._fails[k]


_TOKEN_RE = re.compile(r"(token=)[^&\s\"']+", re.IGNORECASE)
_BEARER_RE = re.compile(r"(bearer\s+)[^\s\"']+", re.IGNORECASE)


def redact(text: str) -> str:
    """``text`` with token query values and bearer credentials replaced by ``***``."""
    return _BEARER_RE.sub(r"\1***", _TOKEN_RE.sub(r"\1***", text))


class RedactTokens(logging.Filter):
    """A logging filter that removes tokens from messages and arguments (uvicorn's access log)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if record.args:
            if isinstance(record.args, tuple):
                record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
            elif isinstance(record.args, dict):
                record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True


def _client(request: Request) -> str:
    return request.client.host if request.client else "unknown"


def _too_many(wait: float) -> HTTPException:
    return HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                         detail="too many failed authentications from this address; retry later "
                                "(a valid token is always accepted)",
                         headers={"Retry-After": str(int(wait) + 1)})


def _authenticate(request: Request) -> Principal:
    state = request.app.state
    limiter: AuthFailureLimiter = state.auth_limiter
    client = _client(request)
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    token = token.strip() if scheme.lower() == "bearer" else ""
    # The credential's key: a digest (never the token itself), "" for a missing or other scheme.
    credential = f"{client} {token_digest(token)[0] if token else ''}"
    wait = limiter.blocked(credential)
    if wait > 0:  # this very credential keeps failing: not even looked up again
        raise _too_many(wait)
    principal = state.tokens.check(token) if token else None
    if principal is not None:
        return principal  # a valid token is never refused, whatever else its address sent
    wait = limiter.blocked(client)
    if wait > 0:  # guessing from this address: told to wait (not counted: bounded memory)
        raise _too_many(wait)
    limiter.fail(credential)
    limiter.fail(client)
    if not token:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            detail="missing bearer token: send 'Authorization: Bearer <token>' "
                                   "(create one with `loopscope token create`)",
                            headers={"WWW-Authenticate": "Bearer"})
    raise HTTPException(status.HTTP_401_UNAUTHORIZED, detail="invalid or revoked token",
                        headers={"WWW-Authenticate": 'Bearer error="invalid_token"'})


def require_reader(request: Request) -> Principal:
    """Dependency: any valid token."""
    return _authenticate(request)


def require_admin(request: Request) -> Principal:
    """Dependency: a token allowed to write (admin); read-only tokens get 403."""
    p = _authenticate(request)
    if not p.can_write:
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            detail="this token is read-only; writes need an admin token")
    return p


Reader = Annotated[Principal, Depends(require_reader)]
Admin = Annotated[Principal, Depends(require_admin)]
