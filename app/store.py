"""Persistence: the only module with SQL (SQLAlchemy 2 Core) and the Parquet loop files.

Two halves:

* :class:`Store` — tokens, datasets, loops, the persisted job queue (jobs and
  one item per loop) and every analysis ever made (a loop's history). SQLite
  file by default (WAL, busy timeout), PostgreSQL through the URL; the schema
  is created and upgraded by Alembic (``app/migrations``) at start.
* :class:`LoopFiles` — loop samples as Parquet under ``LOOPSCOPE_DATA_DIR``:
  ``loops/<key>/<version>/part-*.parquet``. An upload starts a new version
  (named by its dataset id); an append adds a part. Every file is written to a temporary name,
  fsync'd and renamed (and the directory fsync'd), so a crash leaves either the
  whole part or nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import re
import time
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from sqlalchemy import (
    Column,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
    and_,
    case,
    create_engine,
    event,
    func,
    or_,
    select,
    text,
    update,
)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import IntegrityError

from engine.types import IngestFlags

__all__ = [
    "Store",
    "LoopFiles",
    "analysis_columns",
    "LoopRecord",
    "metadata",
    "fsync_dir",
    "new_id",
    "now",
    "to_json",
]

metadata = MetaData()

# Every table the service keeps. app/migrations/versions/0001_initial.py creates the same
# schema; tests/app/test_api.py checks that the two agree.
tokens = Table(
    "tokens",
    metadata,
    Column("id", String(32), primary_key=True),
    Column("digest", String(64), nullable=False),
    Column("role", String(16), nullable=False),
    Column("label", String(100), nullable=False, default=""),
    Column("created_at", Float, nullable=False),
    Column("revoked_at", Float, nullable=True),
)

meta_kv = Table(
    "meta",
    metadata,
    Column("key", String(100), primary_key=True),
    Column("value", Text, nullable=False),
)

datasets = Table(
    "datasets",
    metadata,
    Column("id", String(32), primary_key=True),
    Column("created_at", Float, nullable=False),
    Column("files", Text, nullable=False),
    Column("n_loops", Integer, nullable=False),
)

loops = Table(
    "loops",
    metadata,
    Column("name", String(200), primary_key=True),
    Column("key", String(120), nullable=False),
    Column("dataset_id", String(32), nullable=True),
    Column("ts", Float, nullable=False),
    Column("loop_type", String(16), nullable=False),
    Column("t0", Float, nullable=False),
    Column("t_end", Float, nullable=False),
    Column("n", Integer, nullable=False),
    Column("version", String(32), nullable=False),
    Column("parts", Integer, nullable=False),
    Column("notes", Text, nullable=False, default="[]"),
    Column("updated_at", Float, nullable=False),
    # engine.types.IngestFlags as a JSON object of its fields (migration 0005)
    Column("ingest", Text, nullable=False, default="{}"),
)

jobs = Table(
    "jobs",
    metadata,
    Column("id", String(32), primary_key=True),
    Column("kind", String(16), nullable=False),
    Column("state", String(16), nullable=False),
    Column("progress", Float, nullable=False, default=0.0),
    Column("error", Text, nullable=True),
    Column("created_at", Float, nullable=False),
    Column("updated_at", Float, nullable=False),
    Column("not_before", Float, nullable=False),
    Column("started_at", Float, nullable=True),
    Column("finished_at", Float, nullable=True),
    Column("n_items", Integer, nullable=False),
    Column("n_done", Integer, nullable=False, default=0),
    Index("ix_jobs_state_not_before", "state", "not_before"),
)

job_items = Table(
    "job_items",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("job_id", String(32), ForeignKey("jobs.id"), nullable=False, index=True),
    Column("loop", String(200), nullable=False),
    Column("state", String(16), nullable=False),
    Column("error", Text, nullable=True),
    Column("window_s", Float, nullable=True),
    Column("analysis_id", Integer, nullable=True),
    UniqueConstraint("job_id", "loop", name="uq_job_items_job_loop"),
)

analyses = Table(
    "analyses",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("loop", String(200), nullable=False, index=True),
    Column("job_id", String(32), nullable=True),
    Column("kind", String(16), nullable=False),
    Column("created_at", Float, nullable=False),
    Column("verdict", String(16), nullable=True),
    Column("cause", String(32), nullable=True),
    Column("S", Float, nullable=True),
    Column("J", Float, nullable=True),
    Column("period", Float, nullable=True),
    Column("warnings", Text, nullable=False, default="[]"),
    # JSON list: why the verdict is marginal (report key marginal_reasons); "[]" or NULL: it is not
    Column("marginal_reasons", Text, nullable=True),
    Column("probability", Float, nullable=True),
    Column("t_start", Float, nullable=True),
    Column("t_end", Float, nullable=True),
    Column("n", Integer, nullable=True),
    Column("elapsed_s", Float, nullable=True),
    Column("report", Text, nullable=False),
)

# The controller tuning a user supplied for a loop (kc > 0, ti in s or NULL for P only, action
# 'reverse' | 'direct'); kept across re-uploads of the loop's data (migration 0002).
tunings = Table(
    "tunings",
    metadata,
    Column("loop", String(200), primary_key=True),
    Column("kc", Float, nullable=False),
    Column("ti", Float, nullable=True),
    Column("action", String(16), nullable=False),
    Column("updated_at", Float, nullable=False),
)

#: Job and item states (CONTRACT section 5).
JOB_STATES = ("queued", "running", "done", "failed")


def now() -> float:
    """Wall-clock time, seconds since the epoch (stored as a float: portable across databases)."""
    return time.time()


def new_id() -> str:
    """A random 32-hex-digit identifier."""
    return uuid.uuid4().hex


def _clean(x: Any) -> Any:
    """Make engine output JSON-safe: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.generic):
        return _clean(x.item())
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    return x


def to_json(x: Any) -> str:
    """Strict JSON (no NaN) of an engine report or list."""
    return json.dumps(_clean(x), allow_nan=False, separators=(",", ":"))


def fsync_dir(path: pathlib.Path) -> None:
    """fsync a directory so that a rename inside it survives a crash."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _num(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def analysis_columns(report: dict) -> dict:
    """The ``analyses`` columns the triage list and the history read, from a report (JSON-safe
    values: the worker computes them beside the report's text)."""
    n = _get(report, "n")
    return {"verdict": _get(report, "verdict"), "cause": _get(report, "cause"),
            "S": _num(_get(report, "quantification", "S")), "J": _num(_get(report, "quantification", "J")),
            "period": _num(_get(report, "oscillation", "period")), "probability": _num(_get(report, "probability")),
            "warnings": to_json(_get(report, "data_quality", "warnings") or []),
            "marginal_reasons": to_json(_get(report, "marginal_reasons") or []),
            "n": int(n) if isinstance(n, int | float) and np.isfinite(n) else None}


@dataclass(frozen=True)
class LoopRecord:
    """A loop's metadata row."""

    name: str
    key: str
    dataset_id: str | None
    ts: float
    loop_type: str
    t0: float
    t_end: float
    n: int
    version: str
    parts: int
    notes: tuple[str, ...]
    updated_at: float
    #: What the reader did to the record, as the engine reads it (``Loop.ingest``).
    ingest: IngestFlags = IngestFlags()


def _ingest_json(flags: IngestFlags) -> str:
    """The ``loops.ingest`` column's text of a loop's :class:`engine.types.IngestFlags`."""
    return json.dumps(asdict(flags), sort_keys=True)


def _loop_record(row: Any) -> LoopRecord:
    m = row._mapping
    return LoopRecord(
        name=m["name"], key=m["key"], dataset_id=m["dataset_id"], ts=m["ts"], loop_type=m["loop_type"],
        t0=m["t0"], t_end=m["t_end"], n=m["n"], version=m["version"], parts=m["parts"],
        notes=tuple(json.loads(m["notes"] or "[]")), updated_at=m["updated_at"],
        ingest=IngestFlags(**json.loads(m["ingest"] or "{}")),
    )


#: Parts written by an append (app.jobs): part-<time ns, 20 digits>-<8 hex>.
_APPEND_PART = re.compile(r"part-\d{20}-[0-9a-f]{8}")


def loop_key(name: str) -> str:
    """A file-system-safe directory name for a loop (any tag text is allowed as a loop name)."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", name)[:80].strip(".") or "loop"
    return f"{safe}-{hashlib.sha256(name.encode()).hexdigest()[:10]}"


class Store:
    """The database of the service.

    Parameters
    ----------
    url : str
        SQLAlchemy URL. SQLite gets WAL journalling and a 15 s busy timeout so that
        concurrent uploads and the job runner wait for each other instead of failing.
    """

    def __init__(self, url: str) -> None:
        self.url = url
        u = make_url(url)
        kwargs: dict[str, Any] = {"pool_pre_ping": True, "future": True}
        if u.get_backend_name() == "sqlite":
            if u.database not in (None, "", ":memory:"):
                pathlib.Path(u.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
            kwargs["connect_args"] = {"timeout": 15, "check_same_thread": False}
        else:
            kwargs.update(pool_size=10, max_overflow=20, pool_timeout=10)
        self.engine: Engine = create_engine(url, **kwargs)
        if u.get_backend_name() == "sqlite":

            @event.listens_for(self.engine, "connect")
            def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:  # pragma: no cover - trivial
                cur = dbapi_conn.cursor()
                cur.execute("PRAGMA journal_mode=WAL")
                cur.execute("PRAGMA synchronous=FULL")
                cur.execute("PRAGMA busy_timeout=15000")
                cur.execute("PRAGMA foreign_keys=ON")
                cur.close()

    # -- schema -------------------------------------------------------------------------------
    def migrate(self, revision: str = "head") -> None:
        """Create or upgrade the schema to the newest Alembic revision (or to ``revision``)."""
        from alembic import command
        from alembic.config import Config

        here = pathlib.Path(__file__).resolve().parent
        cfg = Config(str(here / "alembic.ini"))
        cfg.set_main_option("script_location", str(here / "migrations"))
        cfg.set_main_option("sqlalchemy.url", self.url.replace("%", "%%"))
        with self.engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)

    def ping(self) -> None:
        """Raise when the database does not answer."""
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    def dispose(self) -> None:
        """Close the connection pool."""
        self.engine.dispose()

    # -- meta ---------------------------------------------------------------------------------
    def get_meta(self, key: str) -> str | None:
        with self.engine.connect() as conn:
            return conn.execute(select(meta_kv.c.value).where(meta_kv.c.key == key)).scalar()

    def set_meta(self, key: str, value: str) -> None:
        with self.engine.begin() as conn:
            n = conn.execute(update(meta_kv).where(meta_kv.c.key == key).values(value=value)).rowcount
            if not n:
                conn.execute(meta_kv.insert().values(key=key, value=value))

    # -- tokens -------------------------------------------------------------------------------
    def add_token(self, token_id: str, digest: str, role: str, label: str = "") -> None:
        with self.engine.begin() as conn:
            existing = conn.execute(select(tokens.c.id).where(tokens.c.id == token_id)).scalar()
            if existing is None:
                conn.execute(tokens.insert().values(
                    id=token_id, digest=digest, role=role, label=label, created_at=now()))
            else:
                conn.execute(update(tokens).where(tokens.c.id == token_id).values(
                    digest=digest, role=role, label=label, revoked_at=None))

    def get_token(self, token_id: str) -> tuple[str, str] | None:
        """(digest, role) of a live token, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(select(tokens.c.digest, tokens.c.role).where(
                tokens.c.id == token_id, tokens.c.revoked_at.is_(None))).first()
        return (row[0], row[1]) if row else None

    def revoke_label(self, label: str, keep: str | None = None) -> None:
        """Revoke every live token with ``label`` except ``keep``."""
        with self.engine.begin() as conn:
            q = update(tokens).where(tokens.c.label == label, tokens.c.revoked_at.is_(None))
            if keep is not None:
                q = q.where(tokens.c.id != keep)
            conn.execute(q.values(revoked_at=now()))

    # -- datasets, loops, jobs ------------------------------------------------------------------
    def accept_dataset(self, dataset_id: str, files: Sequence[dict], loop_meta: Sequence[dict],
                       kind: str = "upload") -> str:
        """Record an upload and queue its analysis, in ONE transaction; returns the job id.

        ``loop_meta`` rows carry name, key, ts, loop_type, t0, t_end, n, version, notes and
        ingest (the loop's :class:`engine.types.IngestFlags`).
        """
        job_id = new_id()
        t = now()
        for attempt in range(3):
            try:
                with self.engine.begin() as conn:
                    conn.execute(datasets.insert().values(
                        id=dataset_id, created_at=t, files=json.dumps(list(files)), n_loops=len(loop_meta)))
                    for m in loop_meta:
                        self._upsert_loop(conn, {**m, "dataset_id": dataset_id, "parts": 1, "updated_at": t})
                    self._insert_job(conn, job_id, kind, [m["name"] for m in loop_meta], t, t, None)
                return job_id
            except IntegrityError:  # two uploads created the same new loop at once: retry as update
                if attempt == 2:
                    raise
        raise AssertionError("unreachable")  # pragma: no cover

    @staticmethod
    def _upsert_loop(conn: Any, values: dict) -> None:
        values = {**values, "notes": json.dumps(list(values.get("notes", ()))),
                  "ingest": _ingest_json(values.get("ingest", IngestFlags()))}
        n = conn.execute(update(loops).where(loops.c.name == values["name"]).values(**values)).rowcount
        if not n:
            conn.execute(loops.insert().values(**values))

    @staticmethod
    def _insert_job(conn: Any, job_id: str, kind: str, names: Sequence[str], t: float,
                    not_before: float, window_s: float | None) -> None:
        conn.execute(jobs.insert().values(
            id=job_id, kind=kind, state="queued" if names else "done", progress=0.0 if names else 1.0,
            error=None, created_at=t, updated_at=t, not_before=not_before, n_items=len(names), n_done=0,
            finished_at=None if names else t))
        if names:
            conn.execute(job_items.insert(), [
                {"job_id": job_id, "loop": nm, "state": "queued", "error": None, "window_s": window_s}
                for nm in names])

    def get_loop(self, name: str) -> LoopRecord | None:
        with self.engine.connect() as conn:
            row = conn.execute(select(loops).where(loops.c.name == name)).first()
        return _loop_record(row) if row else None

    def record_append(self, name: str, n_new: int, t_end: float, window_s: float,
                      debounce_s: float) -> str:
        """Count an appended part and (re)queue the loop's debounced rolling analysis.

        Appends within ``debounce_s`` of each other share one queued rolling job (its start
        is pushed back); returns that job's id.
        """
        t = now()
        with self.engine.begin() as conn:
            conn.execute(update(loops).where(loops.c.name == name).values(
                parts=loops.c.parts + 1, n=loops.c.n + n_new,
                t_end=case((loops.c.t_end < t_end, t_end), else_=loops.c.t_end), updated_at=t))
            row = conn.execute(
                select(jobs.c.id).select_from(jobs.join(job_items, job_items.c.job_id == jobs.c.id))
                .where(jobs.c.kind == "rolling", jobs.c.state == "queued", job_items.c.loop == name)
                .limit(1)).first()
            if row is not None:
                conn.execute(update(jobs).where(jobs.c.id == row[0]).values(
                    not_before=t + debounce_s, updated_at=t))
                return row[0]
            job_id = new_id()
            self._insert_job(conn, job_id, "rolling", [name], t, t + debounce_s, window_s)
            return job_id

    def set_tuning(self, name: str, kc: float, ti: float | None, action: str) -> tuple[float, str]:
        """Store a loop's supplied controller tuning and queue its analysis with it, in ONE
        transaction; returns (updated_at, job id)."""
        t = now()
        job_id = new_id()
        with self.engine.begin() as conn:
            values = {"kc": float(kc), "ti": None if ti is None else float(ti), "action": action, "updated_at": t}
            if not conn.execute(update(tunings).where(tunings.c.loop == name).values(**values)).rowcount:
                conn.execute(tunings.insert().values(loop=name, **values))
            self._insert_job(conn, job_id, "tuning", [name], t, t, None)
        return t, job_id

    def get_tuning(self, name: str) -> dict | None:
        """``{Kc, Ti, action, updated_at}`` of a loop's supplied tuning, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(select(tunings).where(tunings.c.loop == name)).first()
        if row is None:
            return None
        m = row._mapping
        return {"Kc": m["kc"], "Ti": m["ti"], "action": m["action"], "updated_at": m["updated_at"]}

    def delete_tuning(self, name: str) -> str | None:
        """Forget a loop's supplied tuning and queue its analysis without it; the job id, or None
        when there was none."""
        t = now()
        with self.engine.begin() as conn:
            if not conn.execute(tunings.delete().where(tunings.c.loop == name)).rowcount:
                return None
            job_id = new_id()
            self._insert_job(conn, job_id, "tuning", [name], t, t, None)
        return job_id

    def dataset_ids(self) -> set[str]:
        with self.engine.connect() as conn:
            return {r[0] for r in conn.execute(select(datasets.c.id))}

    def loop_records(self) -> list[LoopRecord]:
        """Every loop's metadata row (start-up reconciliation of the loop files)."""
        with self.engine.connect() as conn:
            return [_loop_record(r) for r in conn.execute(select(loops).order_by(loops.c.name))]

    def loop_names(self) -> list[str]:
        with self.engine.connect() as conn:
            return [r[0] for r in conn.execute(select(loops.c.name).order_by(loops.c.name))]

    # -- job runner side --------------------------------------------------------------------------
    def requeue_interrupted(self) -> int:
        """At start: items left 'running' by a crash go back to 'queued'; returns how many."""
        with self.engine.begin() as conn:
            return conn.execute(update(job_items).where(job_items.c.state == "running")
                                .values(state="queued")).rowcount

    def requeue_item(self, item_id: int) -> None:
        """Put one running item back in the queue (its task was lost, not failed)."""
        with self.engine.begin() as conn:
            conn.execute(update(job_items).where(job_items.c.id == item_id, job_items.c.state == "running")
                         .values(state="queued"))

    def due_items(self, limit: int, exclude: Iterable[int] = ()) -> list[dict]:
        """Queued items of jobs that are due (oldest job first)."""
        ex = list(exclude)
        with self.engine.connect() as conn:
            q = (select(job_items.c.id, job_items.c.job_id, job_items.c.loop, job_items.c.window_s,
                        jobs.c.kind)
                 .select_from(job_items.join(jobs, jobs.c.id == job_items.c.job_id))
                 .where(job_items.c.state == "queued", jobs.c.state.in_(("queued", "running")),
                        jobs.c.not_before <= now())
                 .order_by(jobs.c.created_at, job_items.c.id).limit(limit))
            if ex:
                q = q.where(job_items.c.id.not_in(ex))
            return [dict(r._mapping) for r in conn.execute(q)]

    def start_item(self, item_id: int, job_id: str) -> None:
        t = now()
        with self.engine.begin() as conn:
            conn.execute(update(job_items).where(job_items.c.id == item_id).values(state="running"))
            conn.execute(update(jobs).where(jobs.c.id == job_id, jobs.c.state == "queued")
                         .values(state="running", started_at=t, updated_at=t))

    def finish_item(self, item_id: int, job_id: str, loop: str, kind: str, *,
                    report_json: str | None, columns: dict | None, error: str | None, elapsed_s: float,
                    t_start: float | None = None, t_end: float | None = None) -> int | None:
        """Store one loop's analysis (or its error) and advance the job; returns the analysis id.

        ``report_json`` is the report's stored text (``to_json``) and ``columns`` its
        :func:`analysis_columns`, both made where the report was (on the Dask worker), so
        that the server never decodes or re-encodes a report; None with ``error``.
        """
        t = now()
        with self.engine.begin() as conn:
            analysis_id = None
            if report_json is not None and conn.execute(
                    select(loops.c.name).where(loops.c.name == loop)).first() is None:
                report_json, error = None, "the loop was deleted during its analysis"  # keep no orphan report
            if report_json is not None:
                res = conn.execute(analyses.insert().values(
                    loop=loop, job_id=job_id, kind=kind, created_at=t, **(columns or analysis_columns({})),
                    t_start=t_start, t_end=t_end, elapsed_s=elapsed_s, report=report_json))
                analysis_id = int(res.inserted_primary_key[0])
            conn.execute(update(job_items).where(job_items.c.id == item_id).values(
                state="failed" if error else "done", error=error, analysis_id=analysis_id))
            self._settle_job(conn, job_id, t)
            return analysis_id

    @staticmethod
    def _settle_job(conn: Any, job_id: str, t: float) -> None:
        """Recount a job's items: its progress, and its end state once every item is finished."""
        counts = dict(conn.execute(
            select(job_items.c.state, func.count()).where(job_items.c.job_id == job_id)
            .group_by(job_items.c.state)).all())
        total = sum(counts.values())
        finished = counts.get("done", 0) + counts.get("failed", 0)
        values: dict[str, Any] = {"n_done": finished, "progress": finished / total if total else 1.0,
                                  "updated_at": t}
        if finished == total:
            errs = conn.execute(select(job_items.c.loop, job_items.c.error).where(
                job_items.c.job_id == job_id, job_items.c.state == "failed")).all()
            values["state"] = "failed" if counts.get("done", 0) == 0 else "done"
            values["error"] = "; ".join(f"{lp}: {e}" for lp, e in errs) or None
            values["finished_at"] = t
        conn.execute(update(jobs).where(jobs.c.id == job_id).values(**values))

    def delete_loop(self, name: str) -> dict | None:
        """Remove a loop's row and every analysis of it, in one transaction; None if unknown.

        Its queued or running job items fail with "loop deleted" (their jobs settle as if the
        loop had failed). Returns ``{"key", "analyses"}``: the caller removes the loop's files.
        """
        t = now()
        with self.engine.begin() as conn:
            row = conn.execute(select(loops.c.key).where(loops.c.name == name)).first()
            if row is None:
                return None
            n = conn.execute(analyses.delete().where(analyses.c.loop == name)).rowcount
            open_jobs = [r[0] for r in conn.execute(select(job_items.c.job_id).where(
                job_items.c.loop == name, job_items.c.state.in_(("queued", "running"))).distinct())]
            conn.execute(update(job_items).where(job_items.c.loop == name,
                                                 job_items.c.state.in_(("queued", "running")))
                         .values(state="failed", error="loop deleted"))
            for job_id in open_jobs:
                self._settle_job(conn, job_id, t)
            conn.execute(tunings.delete().where(tunings.c.loop == name))  # a new loop of that name starts untuned
            conn.execute(loops.delete().where(loops.c.name == name))
        return {"key": row[0], "analyses": int(n)}

    def job_counts(self) -> dict[str, int]:
        with self.engine.connect() as conn:
            return dict(conn.execute(select(jobs.c.state, func.count()).group_by(jobs.c.state)).all())

    def get_job(self, job_id: str) -> dict | None:
        with self.engine.connect() as conn:
            row = conn.execute(select(jobs).where(jobs.c.id == job_id)).first()
            if row is None:
                return None
            items = conn.execute(select(job_items.c.loop, job_items.c.state, job_items.c.error)
                                 .where(job_items.c.job_id == job_id).order_by(job_items.c.id)).all()
        job = dict(row._mapping)
        job["items"] = [dict(i._mapping) for i in items]
        return job

    # -- analyses -------------------------------------------------------------------------------
    def _latest_ids(self):  # noqa: ANN202 - a SQL subquery
        return select(analyses.c.loop, func.max(analyses.c.id).label("aid")).group_by(analyses.c.loop).subquery()

    def triage(self, *, verdict: str | None, q: str | None, sort: str, limit: int,
               offset: int, cause: str | None = None) -> tuple[list[dict], int]:
        """The triage list: every loop with its latest analysis (None fields when not analysed yet)."""
        latest = self._latest_ids()
        j = loops.outerjoin(latest, latest.c.loop == loops.c.name).outerjoin(
            analyses, analyses.c.id == latest.c.aid)
        cols = [loops.c.name.label("loop"), analyses.c.verdict, analyses.c.cause, analyses.c.S,
                analyses.c.period, analyses.c.probability, analyses.c.warnings, analyses.c.marginal_reasons,
                analyses.c.created_at.label("analysed_at"), analyses.c.t_start, analyses.c.t_end]
        conds = []
        if verdict:
            conds.append(analyses.c.verdict == verdict)
        if cause:
            conds.append(analyses.c.cause == cause)
        if q:
            esc = q.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
            # SQLite's lower() folds ASCII only: the exact text matches too ('Kessel Ä').
            conds.append(or_(func.lower(loops.c.name).like(f"%{esc.lower()}%", escape="\\"),
                             loops.c.name.like(f"%{esc}%", escape="\\")))
        where = and_(*conds) if conds else None
        # Severity first: stiction, then inconclusive, then the rest; larger S first.
        rank = case((analyses.c.verdict == "stiction", 0), (analyses.c.verdict == "inconclusive", 1),
                    (analyses.c.verdict == "no_stiction", 2), else_=3)
        # '-': healthiest first; loops not analysed yet stay last either way
        back = case((analyses.c.verdict == "no_stiction", 0), (analyses.c.verdict == "inconclusive", 1),
                    (analyses.c.verdict == "stiction", 2), else_=3)
        orders = {
            "severity": [rank, analyses.c.S.desc().nulls_last(), loops.c.name],
            "-severity": [back, analyses.c.S.asc().nulls_last(), loops.c.name],
            "verdict": [rank, loops.c.name], "-verdict": [back, loops.c.name],
            "loop": [loops.c.name], "-loop": [loops.c.name.desc()],
            "S": [analyses.c.S.asc().nulls_last(), loops.c.name], "-S": [analyses.c.S.desc().nulls_last(), loops.c.name],
            "period": [analyses.c.period.asc().nulls_last(), loops.c.name],
            "-period": [analyses.c.period.desc().nulls_last(), loops.c.name],
            "analysed_at": [analyses.c.created_at.asc().nulls_last(), loops.c.name],
            "-analysed_at": [analyses.c.created_at.desc().nulls_last(), loops.c.name],
        }
        with self.engine.connect() as conn:
            qsel = select(*cols).select_from(j)
            qcount = select(func.count()).select_from(j)
            if where is not None:
                qsel, qcount = qsel.where(where), qcount.where(where)
            rows = conn.execute(qsel.order_by(*orders[sort]).limit(limit).offset(offset)).all()
            total = int(conn.execute(qcount).scalar() or 0)
        out = []
        for r in rows:
            d = dict(r._mapping)
            d["warnings"] = json.loads(d["warnings"]) if d["warnings"] else []
            d["marginal_reasons"] = json.loads(d["marginal_reasons"]) if d["marginal_reasons"] else []
            d["marginal"] = bool(d["marginal_reasons"])
            out.append(d)
        return out, total

    def report(self, loop: str, analysis_id: int | None = None, *, raw: bool = False) -> dict | None:
        """The stored report of the latest (or the given) analysis of ``loop``.

        ``{"report": dict, "analysis_id", "analysed_at"}``; with ``raw`` the report is its JSON
        text (served as stored, without a parse and a re-serialisation).
        """
        with self.engine.connect() as conn:
            q = select(analyses.c.report, analyses.c.id, analyses.c.created_at).where(analyses.c.loop == loop)
            q = q.where(analyses.c.id == analysis_id) if analysis_id is not None else q.order_by(
                analyses.c.id.desc()).limit(1)
            row = conn.execute(q).first()
        if row is None:
            return None
        return {"report": row[0] if raw else json.loads(row[0]), "analysis_id": row[1], "analysed_at": row[2]}

    def history(self, loop: str) -> list[dict]:
        with self.engine.connect() as conn:
            rows = conn.execute(select(
                analyses.c.id.label("analysis_id"), analyses.c.created_at.label("analysed_at"),
                analyses.c.kind, analyses.c.job_id, analyses.c.verdict, analyses.c.cause, analyses.c.S,
                analyses.c.J, analyses.c.period, analyses.c.t_start, analyses.c.t_end, analyses.c.n)
                .where(analyses.c.loop == loop).order_by(analyses.c.id)).all()
        return [dict(r._mapping) for r in rows]

    def pending_loop_state(self, loop: str) -> str | None:
        """'queued'/'running'/'failed' for a loop's most recent job item, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(select(job_items.c.state, job_items.c.error).where(
                job_items.c.loop == loop).order_by(job_items.c.id.desc()).limit(1)).first()
        if row is None:
            return None
        return row[0] if row[0] != "failed" else f"failed: {row[1]}"

    def any_unfinished(self) -> bool:
        with self.engine.connect() as conn:
            return conn.execute(select(func.count()).select_from(jobs).where(
                or_(jobs.c.state == "queued", jobs.c.state == "running"))).scalar() > 0


class LoopFiles:
    """Loop samples as Parquet files under ``data_dir/loops`` (see module notes).

    Columns: ``t`` (s), ``pv``, ``op``, ``sp``, ``mv`` (float64; NaN = missing; an all-NaN
    ``sp``/``mv`` column means the loop has none).
    """

    COLUMNS = ("t", "pv", "op", "sp", "mv")

    def __init__(self, data_dir: pathlib.Path) -> None:
        self.root = pathlib.Path(data_dir) / "loops"
        self.root.mkdir(parents=True, exist_ok=True)

    def _dir(self, key: str, version: str) -> pathlib.Path:
        return self.root / key / version

    def sweep(self, committed_versions: set[str]) -> int:
        """Remove data a crash left uncommitted: version directories no dataset row names, and
        temporary part files. Returns how many directories were removed. Run at start only."""
        import shutil

        removed = 0
        for loop_dir in self.root.iterdir() if self.root.is_dir() else ():
            for vdir in loop_dir.iterdir() if loop_dir.is_dir() else ():
                if vdir.is_dir() and vdir.name not in committed_versions:
                    shutil.rmtree(vdir, ignore_errors=True)
                    removed += 1
                elif vdir.is_dir():
                    for tmp in vdir.glob(".tmp-*"):
                        tmp.unlink(missing_ok=True)
            if loop_dir.is_dir() and not any(loop_dir.iterdir()):
                loop_dir.rmdir()
        return removed

    def remove(self, key: str) -> None:
        """Delete every version of a loop's data (after its database rows are gone)."""
        import shutil

        d = self.root / key
        if d.is_dir():
            shutil.rmtree(d)
            fsync_dir(self.root)

    def remove_version(self, version: str) -> None:
        """Delete every loop's files of one (uncommitted) version: a refused upload's parts."""
        import shutil

        for loop_dir in self.root.iterdir() if self.root.is_dir() else ():
            vdir = loop_dir / version
            if vdir.is_dir():
                shutil.rmtree(vdir, ignore_errors=True)
                if not any(loop_dir.iterdir()):
                    loop_dir.rmdir()

    def reconcile(self, records: Iterable[LoopRecord]) -> int:
        """Remove appended parts the database never recorded; returns how many. Run at start only.

        An append writes its part (durably) and then commits the loop's new length and end; a
        crash between the two leaves a part whose samples all lie after the loop's recorded
        end. Left in place it would double the series and make a retried append a no-op
        ("appended: 0"). Upload parts belong to committed versions and are kept.
        """
        import pyarrow.parquet as pq

        removed = 0
        for rec in records:
            d = self._dir(rec.key, rec.version)
            before = removed
            for f in d.glob("part-*.parquet") if d.is_dir() else ():
                if not _APPEND_PART.fullmatch(f.stem):
                    continue
                try:
                    t = pq.read_table(f, columns=["t"])["t"].to_numpy()
                    first = float(np.nanmin(t)) if t.size else np.inf
                except Exception:  # noqa: BLE001 - an unreadable part is as good as absent
                    first = np.inf
                if first > rec.t_end + 0.5 * rec.ts:
                    f.unlink(missing_ok=True)
                    removed += 1
            if removed > before:
                fsync_dir(d)
        return removed

    def write_part(self, key: str, version: str, part: str, loop: Any) -> pathlib.Path:
        """Write one ``engine.types.Loop`` (or any object with t, pv, op, sp, mv) as a durable part."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        n = int(np.asarray(loop.pv).shape[0])
        nan = np.full(n, np.nan)
        cols = {
            "t": np.asarray(loop.t, dtype=float),
            "pv": np.asarray(loop.pv, dtype=float),
            "op": np.asarray(loop.op, dtype=float),
            "sp": nan if loop.sp is None else np.asarray(loop.sp, dtype=float),
            "mv": nan if loop.mv is None else np.asarray(loop.mv, dtype=float),
        }
        d = self._dir(key, version)
        d.mkdir(parents=True, exist_ok=True)
        final = d / f"{part}.parquet"
        tmp = d / f".tmp-{uuid.uuid4().hex}.parquet"
        table = pa.table(cols)
        with open(tmp, "wb") as fh:
            # Small row groups: a window read (rolling analysis, series) skips the others.
            # zstd level 1 without dictionary pages: plant samples rarely repeat, so the dictionary
            # attempt only cost CPU (a day at 1 s: 43 -> 16 ms to write, 17 -> 8 ms to read, 12 %
            # smaller); any Parquet reader reads either.
            pq.write_table(table, fh, compression="zstd", compression_level=1, use_dictionary=False,
                           row_group_size=65536)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
        fsync_dir(d)
        return final

    def read(self, rec: LoopRecord, *, start: float | None = None, end: float | None = None) -> dict:
        """The loop's samples on its uniform grid, between ``start`` and ``end`` seconds.

        Parts are concatenated; appended rows that repeat a time stamp replace the older
        sample; missing grid points are NaN gaps.
        """
        import pyarrow.parquet as pq

        d = self._dir(rec.key, rec.version)
        files = sorted(d.glob("part-*.parquet"))
        chunks: dict[str, list[np.ndarray]] = {c: [] for c in self.COLUMNS}
        filters = []
        if start is not None:
            filters.append(("t", ">=", start - 0.5 * rec.ts))
        if end is not None:
            filters.append(("t", "<=", end + 0.5 * rec.ts))
        for f in files:
            # a whole part is read without filters: pyarrow's filtered read costs more than the mask
            tbl = pq.read_table(f, filters=filters if start is not None else None)
            keep = None
            if end is not None and start is None:
                t = tbl["t"].to_numpy(zero_copy_only=False)
                if t.size and float(np.nanmax(t)) > end + 0.5 * rec.ts:
                    keep = t <= end + 0.5 * rec.ts
            for c in self.COLUMNS:
                x = tbl[c].to_numpy(zero_copy_only=False).astype(float, copy=False)
                chunks[c].append(x if keep is None else x[keep])
        if not files or not any(len(x) for x in chunks["t"]):
            empty = np.zeros(0)
            return {"t0": rec.t0 if start is None else start, "ts": rec.ts,
                    **{c: empty for c in self.COLUMNS if c != "t"}}
        t = np.concatenate(chunks["t"])
        t0 = float(np.nanmin(t))
        idx = np.rint((t - t0) / rec.ts).astype(np.int64)
        m = int(idx.max()) + 1
        out: dict[str, Any] = {"t0": t0, "ts": rec.ts}
        for c in ("pv", "op", "sp", "mv"):
            v = np.full(m, np.nan)
            # Later parts come later in the concatenation; numpy's fancy assignment keeps the
            # last write for a repeated index, so an appended row replaces the older sample.
            v[idx] = np.concatenate(chunks[c])
            out[c] = v
        return out

    def loop(self, rec: LoopRecord, *, window_s: float | None = None, start: float | None = None,
             end: float | None = None) -> Any:
        """An ``engine.types.Loop`` of the stored data: the latest ``window_s`` seconds if given, else
        from ``start``; up to ``end`` if given (the recorded end: not a part appended since)."""
        from engine.types import Loop

        if window_s is not None:
            start = rec.t_end - window_s
        s = self.read(rec, start=start, end=end)
        sp = s["sp"] if np.isfinite(s["sp"]).any() else None
        mv = s["mv"] if np.isfinite(s["mv"]).any() else None
        return Loop(pv=s["pv"], op=s["op"], sp=sp, mv=mv, ts=rec.ts, name=rec.name,
                    loop_type=rec.loop_type, t0=s["t0"], notes=rec.notes, ingest=rec.ingest)
