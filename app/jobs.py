"""Accepting data and the persisted job queue, executed on Dask ``distributed``.

Accepting data (:func:`accept_files`, :func:`append_samples`): uploaded files
already on disk are read by ``app.ingest`` into loops, each loop is written as
a durable Parquet part (``app.store.LoopFiles``), and only then the dataset,
its loops and a job with one item per loop are committed in one database
transaction. A file larger than ``PARSE_IN_CHILD_BYTES`` is read in a
short-lived child process, so that parsing a 200 MB CSV does not grow the
server process (its memory is returned to the OS when the child exits).

The queue (:class:`JobRunner`): job and item rows in the database are the
truth; the runner thread picks due queued items and submits :func:`run_analysis`
(which calls :func:`analyse_loop`) to a Dask client (the server's own worker
processes by default, or the scheduler at ``LOOPSCOPE_SCHEDULER``). Each
finished loop is stored as an analysis and advances the job's progress; a loop
that fails records its error and fails alone. At start, items a crash left
'running' go back to 'queued', so restarts resume. Dask retries a task whose
worker died.

Where the workers see the server's data directory (its own worker processes
always; a separate cluster's workers when they mount it: checked with a marker
file, :func:`sees_data`), the server ships no samples: each task carries a
:class:`LoopRef` and the worker reads the Parquet itself, the uploads' files are
parsed on the workers too (``JobRunner.parse_files``, ahead of queued analyses),
and the worker returns the report's stored text and its table columns, not the
report. The server, one process for every worker, then only receives bodies,
commits rows and schedules (issue 19.3). Elsewhere the server reads the loop and
ships it with the task, as a cluster without the volume needs.
"""

from __future__ import annotations

import concurrent.futures
import json
import logging
import multiprocessing
import pathlib
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.metrics import thread_cpu
from app.schemas import clock_of, duration, iso, with_plant_time
from app.settings import (
    DEFAULT_MAX_APPEND_SAMPLES,
    DEFAULT_MAX_INTERP_GAP_S,
    DEFAULT_MAX_LOOP_SAMPLES,
    DEFAULT_MAX_PI_STREAMS,
    DEFAULT_MAX_UPLOAD_SAMPLES,
)
from app.store import (
    LoopFiles,
    LoopRecord,
    Store,
    _clean,
    analysis_columns,
    fsync_dir,
    loop_key,
    new_id,
    to_json,
)

__all__ = [
    "analyse_loop",
    "run_analysis",
    "sees_data",
    "LoopRef",
    "accept_files",
    "append_samples",
    "delete_loop",
    "parse_file",
    "AcceptedFiles",
    "JobRunner",
    "PARSE_IN_CHILD_BYTES",
    "UnusableData",
    "TooLarge",
    "DataLimits",
]

log = logging.getLogger("loopscope.jobs")

#: Files larger than this are parsed in a child process (see module notes).
PARSE_IN_CHILD_BYTES = 16 * 1024 * 1024
#: A smaller file whose loops need more samples than this is parsed again in a child: the
#: server process never grids more (a few sparse rows may stand for millions of samples).
PARSE_IN_PROCESS_SAMPLES = 2_000_000
#: Files from this size up are parsed on the workers (when they see the data directory): a day of
#: 1 s samples is 2.5 MB and 0.2 s of parsing; a smaller file costs the server milliseconds, less
#: than the round trip to a worker and the wait behind a running analysis.
PARSE_ON_WORKERS_BYTES = 512 * 1024
#: How long an upload waits for the workers to parse its files before the server reads the rest
#: itself (they run ahead of queued analyses, so a free worker takes them within one analysis).
PARSE_ON_WORKERS_WAIT_S = 60.0
#: The file in the data directory whose text (a random token per server start) tells a worker
#: that it sees the server's data directory (:func:`sees_data`).
SHARE_MARKER = ".loopscope-share"
#: Dask priority of a parse task: ahead of every queued analysis (default priority 0).
PARSE_PRIORITY = 10
#: Dask settings of the server's own cluster (scheduler and nannies in the server process, the
#: workers in theirs). distributed's defaults cost an idle server and its two workers 3 s of CPU
#: per 30 s (5 % of a core in the server), 0.8 s with these (bench/bench_fleet.py accounts for it):
#: no statistical profiler (it samples every task's stack every 10 ms, for a dashboard on a random
#: port nobody opens); the blocked-event-loop watchdog every 1 s, not 20 ms (it still warns past 3 s);
#: the dashboard's resource plots every 5 s, not 0.5 s; the nannies' memory-limit check every
#: 0.5 s, not 0.1 s (an analysis is bounded by LOOPSCOPE_MAX_ANALYSIS_SAMPLES, a worker grows slowly).
#: And the worker processes start without distributed's MALLOC_TRIM_THRESHOLD_=65536 (a user's own
#: setting in the server's environment still reaches them): setting glibc's trim threshold turns off
#: its adaptive mmap threshold, so every array over 128 KB (a day's series is 691 KB) is mapped
#: afresh and its pages faulted in and zeroed on every allocation. Measured (bench_fleet
#: --in-process, 6 day loops, loaded 2-core machine, side by side): engine CPU per loop-day 0.70 s
#: with it, 0.48 s without; the service's workers had spent 0.78-0.82 s where the same analyses
#: cost 0.42-0.50 s in one process.
OWN_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "500ms",
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}


class UnusableData(ValueError):
    """Nothing usable in what was sent (the message says why, per file); a 422."""


class TooLarge(UnusableData):
    """What was sent would create more samples than the limits allow; a 413."""


@dataclass(frozen=True)
class DataLimits:
    """How much data one upload or append may create (the settings of the same names)."""

    max_loop_samples: int = DEFAULT_MAX_LOOP_SAMPLES
    max_upload_samples: int = DEFAULT_MAX_UPLOAD_SAMPLES
    max_append_samples: int = DEFAULT_MAX_APPEND_SAMPLES
    max_interp_gap_s: float = DEFAULT_MAX_INTERP_GAP_S
    max_pi_streams: int = DEFAULT_MAX_PI_STREAMS

    @classmethod
    def from_settings(cls, settings: Any) -> DataLimits:
        return cls(**{f: getattr(settings, f) for f in cls.__dataclass_fields__})


def analyse_loop(loop: Any, tuning: dict | None = None) -> dict:
    """Analyse one loop: ``engine.diagnose.diagnose`` then ``app.report.report_from_diagnosis``.

    Runs on a Dask worker. Errors are returned, not raised, so that Dask's retries are
    spent only on lost workers, never on a loop whose data the engine rejects. ``tuning``
    is the loop's stored controller tuning ``{Kc, Ti, action}`` (``Store.get_tuning``), which
    the compensation advice then simulates instead of the one identified from the data.

    Returns
    -------
    dict
        ``{"report": dict | None, "report_json": str, "error": str | None, "elapsed_s": float,
        "cpu": {"analyse": s, "encode": s}}`` (thread CPU seconds of the engine with the report's
        assembly, and of the text).
    """
    from app.report import report_from_diagnosis
    from engine.diagnose import diagnose

    t = time.perf_counter()
    cpu: dict[str, float] = {}
    try:
        with thread_cpu(cpu, "analyse"):
            controller = None
            if tuning is not None:
                from engine.advise import controller_from_tuning

                controller = controller_from_tuning(loop, tuning["Kc"], tuning["Ti"], action=tuning["action"])
            # stored for the dashboard
            report = _clean(report_from_diagnosis(diagnose(loop, controller=controller), plots=True))
        with thread_cpu(cpu, "encode"):
            # the loop's own clock (the engine counts samples), before the text is encoded
            report = with_plant_time(report, float(loop.t0), float(loop.t0 + loop.ts * (loop.n - 1)))
            # encoded here, on the worker, so that the server (one process for all workers)
            # only stores the text: about a third of its CPU per loop-day otherwise
            text = json.dumps(report, allow_nan=False, separators=(",", ":"))
        return {"report": report, "report_json": text, "error": None, "elapsed_s": time.perf_counter() - t,
                "cpu": cpu}
    except Exception as e:  # noqa: BLE001 - one loop's failure is recorded, never fatal
        msg = str(e).strip() or type(e).__name__
        return {"report": None, "error": f"{type(e).__name__}: {msg}"[:2000],
                "elapsed_s": time.perf_counter() - t}


@dataclass(frozen=True)
class LoopRef:
    """A loop's stored samples as a worker that sees the server's data directory reads them:
    the directory, the server's share token (:func:`sees_data`), the loop's record, and the
    window (``start``, None = from the first sample; ``end`` = the recorded end)."""

    data_dir: str
    token: str
    rec: LoopRecord
    start: float | None
    end: float


def sees_data(data_dir: str, token: str) -> bool:
    """True where this process sees the server's data directory: its marker holds ``token``."""
    try:
        return (pathlib.Path(data_dir) / SHARE_MARKER).read_text() == token
    except OSError:
        return False


def run_analysis(analyse: Callable[..., dict], source: Any, tuning: dict | None = None,
                 note: str | None = None) -> dict:
    """One job item on a Dask worker: the loop (read here from a :class:`LoopRef`, or the
    ``engine.types.Loop`` shipped), ``analyse(loop[, tuning=])``, then what the server stores.

    The report gets the analysed record's plant time (when the analyse hook did not add it) and
    the server's ``note`` among its data-quality warnings; then its text and table columns are
    made here, so that no report crosses back to the server.

    Returns
    -------
    dict
        ``{"report_json", "columns", "error", "elapsed_s", "t_start", "t_end", "cpu"}``, or
        ``{"need_data": True}`` when this worker does not see the data directory.
    """
    cpu: dict[str, float] = {}
    if isinstance(source, LoopRef):
        if not sees_data(source.data_dir, source.token):
            return {"need_data": True}
        try:
            with thread_cpu(cpu, "load"):
                loop = LoopFiles(pathlib.Path(source.data_dir)).loop(source.rec, start=source.start, end=source.end)
        except Exception as e:  # noqa: BLE001 - the loop's data cannot be read: it fails alone
            return {"report_json": None, "columns": None, "error": f"{type(e).__name__}: {e}"[:2000],
                    "elapsed_s": 0.0, "t_start": None, "t_end": None, "cpu": cpu}
    else:
        loop = source
    t_start, t_end = float(loop.t0), float(loop.t0 + loop.ts * (loop.n - 1))
    out = analyse(loop, **({} if tuning is None else {"tuning": tuning}))
    for step, s in (out.get("cpu") or {}).items():
        cpu[step] = cpu.get(step, 0.0) + s
    report, text, error = out.get("report"), out.get("report_json"), out.get("error")
    columns = None
    with thread_cpu(cpu, "encode"):
        if isinstance(report, dict):
            if "time" not in report:  # an analyse hook other than analyse_loop: the loop's clock added here
                report, text = with_plant_time(report, t_start, t_end), None
            if note:
                dq = report.setdefault("data_quality", {})
                if isinstance(dq, dict):
                    dq["warnings"] = [*list(dq.get("warnings") or []), note]
                    text = None  # the text lacks the note
            try:
                text = text if text is not None else to_json(report)
                columns = analysis_columns(report)
            except (TypeError, ValueError) as e:  # a report that is no JSON: the loop fails alone
                text, error = None, f"the report cannot be stored: {type(e).__name__}: {e}"[:2000]
        else:
            text = None
    return {"report_json": text, "columns": columns, "error": error, "elapsed_s": float(out.get("elapsed_s") or 0.0),
            "t_start": t_start, "t_end": t_end, "cpu": cpu}


def _parse_on_worker(token: str, path: str, data_dir: str, version: str, part: str, **kwargs: Any) -> dict | None:
    """:func:`parse_file` on a Dask worker that sees the data directory (else None: the server
    reads the file); the result carries the parse's CPU seconds as ``cpu``."""
    if not sees_data(data_dir, token):
        return None
    cpu: dict[str, float] = {}
    with thread_cpu(cpu, "parse"):
        res = parse_file(path, data_dir, version, part, **kwargs)
    return {**res, "cpu": cpu}


def _warm_worker() -> None:
    """Ready a new worker process: the engine imported and its numba kernels loaded.

    Analyses the smallest bundled example once, so that numba's first-use set-up and
    the cache loads (a second or more of CPU) are not paid by the first upload's loops.
    """
    from app.ingest import read_loops

    example = pathlib.Path(__file__).parent / "examples" / "SIM_STICKY_FC101.csv"
    for lp in read_loops(str(example)).loops:
        analyse_loop(lp)


def parse_file(path: str, data_dir: str, version: str, part: str, *, name: str | None,
               mapping: Any, ts: float | None, loop_type: str | None, max_samples: int | None = None,
               max_total_samples: int | None = None, max_gap_s: float | None = None) -> dict:
    """Read one uploaded file with ``app.ingest.read_loops`` and write each loop as Parquet.

    Returns small metadata only (it may cross a process boundary):
    ``{"loops": [row, ...], "errors": [str, ...], "notes": [str, ...], "error": str | None,
    "too_large": int | None}`` (``too_large``: the samples the file needs, over ``max_total_samples``).
    """
    from app.ingest import IngestError, UploadTooLarge, read_loops

    limits: dict[str, Any] = {"max_total_samples": max_total_samples}
    if max_samples is not None:
        limits["max_samples"] = max_samples
    if max_gap_s is not None:
        limits["max_gap_s"] = max_gap_s
    try:
        res = read_loops(path, name=name, mapping=mapping, ts=ts, loop_type=loop_type, **limits)
    except UploadTooLarge as e:
        return {"loops": [], "errors": [], "notes": [], "error": str(e), "too_large": e.n}
    except (IngestError, ValueError) as e:
        return {"loops": [], "errors": [], "notes": [], "error": str(e), "too_large": None}
    files = LoopFiles(pathlib.Path(data_dir))
    rows = []
    for lp in res.loops:
        key = loop_key(lp.name)
        files.write_part(key, version, part, lp)
        rows.append({"name": lp.name, "key": key, "ts": float(lp.ts), "loop_type": lp.loop_type,
                     "t0": float(lp.t0), "t_end": float(lp.t0 + lp.ts * (lp.n - 1)), "n": int(lp.n),
                     "version": version, "notes": list(lp.notes), "ingest": lp.ingest})
    errors = [f"{e.loop}: {e.message}" if hasattr(e, "message") else str(e) for e in res.errors]
    return {"loops": rows, "errors": errors, "notes": [str(n) for n in res.notes], "error": None,
            "too_large": None}


_CHILD_CTX: Any = None


def _exit_with_server(server_alive: Any) -> None:
    """Initializer of a parse child: exit at once when the server process is gone.

    ``server_alive`` is the read end of a pipe whose only write end the server holds: it
    reads EOF when the server dies, even by kill -9. Without this the child outlived a
    killed server (blocked on its call queue, whose write end it holds itself), and with it
    the forkserver, which waits for all its children (they hold its "alive" pipe), and the
    resource tracker: three processes, ~210 MB, forever.
    """
    import os

    def watch() -> None:
        try:
            server_alive.poll(None)  # returns at EOF: nothing is ever written
        except (OSError, EOFError):
            pass
        os._exit(70)

    threading.Thread(target=watch, name="loopscope-server-watch", daemon=True).start()


def _parse_in_child(*args: Any, **kwargs: Any) -> dict:
    """:func:`parse_file` in a fresh child process, whose memory goes back to the OS when it exits.

    Children fork from a forkserver that has imported pandas and the readers once, so each
    big upload pays milliseconds, not an interpreter start (and nothing forks the threaded
    server process itself). The child exits when the server dies (:func:`_exit_with_server`).
    """
    global _CHILD_CTX
    if _CHILD_CTX is None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["app.jobs", "app.ingest"])
        _CHILD_CTX = ctx
    alive_r, alive_w = _CHILD_CTX.Pipe(duplex=False)
    try:
        with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=_CHILD_CTX,
                                                    initializer=_exit_with_server, initargs=(alive_r,)) as ex:
            return ex.submit(parse_file, *args, **kwargs).result()
    finally:
        alive_r.close()
        alive_w.close()


@dataclass(frozen=True)
class AcceptedFiles:
    """An accepted upload (``cpu``: the server's CPU seconds by step, and the workers' as
    ``worker <step>``, for ``app.metrics``)."""

    dataset_id: str
    job_id: str
    loops: list[str]
    files: list[dict]
    replaced: list[str] = field(default_factory=list)
    cpu: dict[str, float] = field(default_factory=dict)


#: ``JobRunner.parse_files``: parse_file's keyword arguments per file -> each result, or None
#: where the server reads that file itself.
ParseOnWorkers = Callable[[list[dict]], list[dict | None]]


def _too_large(shown: str, n: int, left: int, limit: int) -> str:
    """The 413 of an upload whose files together pass LOOPSCOPE_MAX_UPLOAD_SAMPLES."""
    left_of = f"the {left} samples left of the limit of {limit}" if left < limit else f"the limit of {limit}"
    return (f"file {shown!r}: its loops would hold {n} samples, over {left_of} samples for this upload "
            "(LOOPSCOPE_MAX_UPLOAD_SAMPLES); export a shorter time range or fewer loops per file")


def accept_files(store: Store, data_dir: pathlib.Path, paths: Sequence[tuple[str, pathlib.Path]], *,
                 mapping: Any = None, ts: float | None = None, loop_type: str | None = None,
                 kind: str = "upload", dataset_id: str | None = None,
                 limits: DataLimits = DataLimits(), parse_on_workers: ParseOnWorkers | None = None) -> AcceptedFiles:
    """Ingest uploaded files (already fsync'd on disk), store their loops, queue their analysis.

    Parameters
    ----------
    paths : sequence of (display name, path)
        The files in upload order; they are deleted once read.
    parse_on_workers : callable, optional
        ``JobRunner.parse_files``: files of ``PARSE_ON_WORKERS_BYTES`` up to ``PARSE_IN_CHILD_BYTES``
        are read on the Dask workers, all at once; the server reads those it returns None for, and the larger ones
        (in a child process). The samples limit is then checked over the files in order.

    Raises
    ------
    TooLarge
        The files' loops would hold more than ``limits.max_upload_samples`` samples; nothing
        of the upload is kept.
    UnusableData
        No file held a usable loop (the message lists each file's reason).
    """
    fresh = dataset_id is None
    dataset_id = dataset_id or new_id()
    outcomes: list[dict] = []
    rows: dict[str, dict] = {}
    budget = limits.max_upload_samples
    cpu: dict[str, float] = {}
    kwargs = {"name": None, "mapping": mapping, "ts": ts, "loop_type": loop_type,
              "max_samples": limits.max_loop_samples, "max_gap_s": limits.max_interp_gap_s}
    try:
        remote: list[dict | None] = [None] * len(paths)
        if parse_on_workers is not None:
            small = [i for i, (_, path) in enumerate(paths)
                     if PARSE_ON_WORKERS_BYTES <= path.stat().st_size <= PARSE_IN_CHILD_BYTES]
            if small:
                # each file within the whole upload's budget; their sum is checked below, in order
                got = parse_on_workers([{"path": str(paths[i][1]), "data_dir": str(data_dir), "version": dataset_id,
                                         "part": f"part-{i:06d}", **kwargs,
                                         "max_total_samples": min(budget, PARSE_IN_PROCESS_SAMPLES)} for i in small])
                for i, res in zip(small, got, strict=True):
                    remote[i] = res
        for i, (shown, path) in enumerate(paths):
            part = f"part-{i:06d}"
            try:
                res = remote[i]
                if res is not None:
                    for step, s in res.pop("cpu", {}).items():
                        cpu[f"worker {step}"] = cpu.get(f"worker {step}", 0.0) + s
                    n = sum(r["n"] for r in res["loops"])
                    if n > budget:
                        raise TooLarge(f"{shown}: {_too_large(shown, n, budget, limits.max_upload_samples)}")
                    if res["too_large"] is not None:
                        if res["too_large"] > budget:
                            raise TooLarge(f"{shown}: {_too_large(shown, res['too_large'], budget, limits.max_upload_samples)}")
                        res = _parse_in_child(str(path), str(data_dir), dataset_id, part, max_total_samples=budget,
                                              **kwargs)
                elif path.stat().st_size > PARSE_IN_CHILD_BYTES:
                    res = _parse_in_child(str(path), str(data_dir), dataset_id, part, max_total_samples=budget,
                                          **kwargs)
                else:
                    with thread_cpu(cpu, "parse"):
                        res = parse_file(str(path), str(data_dir), dataset_id, part,
                                         max_total_samples=min(budget, PARSE_IN_PROCESS_SAMPLES), **kwargs)
                    if res["too_large"] is not None and res["too_large"] <= budget:
                        res = _parse_in_child(str(path), str(data_dir), dataset_id, part,
                                              max_total_samples=budget, **kwargs)
            finally:
                path.unlink(missing_ok=True)
            if res["too_large"] is not None:
                raise TooLarge(f"{shown}: {res['error']}")
            budget -= sum(r["n"] for r in res["loops"])
            _account(outcomes, rows, shown, res)
    except BaseException:
        if fresh:  # nothing of a refused upload stays on disk
            LoopFiles(data_dir).remove_version(dataset_id)
        raise
    if not rows:
        raise UnusableData("; ".join(f"{o['file']}: {o['error']}" for o in outcomes) or "no files in the upload")
    with thread_cpu(cpu, "accept"):
        # A loop of a stored name is replaced (its earlier analyses stay in its history): say so.
        replaced = [name for name in rows if store.get_loop(name) is not None]
        for o in outcomes:
            o["notes"] += [f"loop {name!r} already existed: its data were replaced by this file's (earlier analyses "
                           "stay in its history)" for name in o["loops"] if name in replaced]
        job_id = store.accept_dataset(dataset_id, outcomes, list(rows.values()), kind=kind)
    return AcceptedFiles(dataset_id=dataset_id, job_id=job_id, loops=list(rows), files=outcomes, replaced=replaced,
                         cpu=cpu)


def _account(outcomes: list[dict], rows: dict[str, dict], shown: str, res: dict) -> None:
    """Record one parsed file's outcome and loop rows (the same loop in two files: read together)."""
    names = [r["name"] for r in res["loops"]]
    for r in res["loops"]:
        if r["name"] in rows:  # the same loop in two files: the parts are read together
            prev = rows[r["name"]]
            r = {**r, "t0": min(prev["t0"], r["t0"]), "t_end": max(prev["t_end"], r["t_end"]),
                 "n": prev["n"] + r["n"]}
        rows[r["name"]] = r
    err = res["error"]
    if err is None and res["errors"]:
        err = "; ".join(res["errors"]) if not names else None
    outcomes.append({"file": shown, "loops": names, "error": err,
                     "notes": res["notes"] + ([f"skipped: {e}" for e in res["errors"]] if names else [])})


def append_samples(store: Store, files: LoopFiles, loop: str, path: pathlib.Path, *, content_type: str,
                   mapping: Any = None, tag_roles: dict | None = None, window_s: float,
                   debounce_s: float, limits: DataLimits = DataLimits(), allow_gap: bool = False) -> dict:
    """Append a historian's rows (CSV, or a PI Web API streamsets/recorded body) to ``loop``.

    The rows continue the loop's grid (``app.ingest.append_rows``); the new samples are
    written as a durable Parquet part before the loop's row count is committed and its
    rolling analysis (re)queued. The body is parsed before the loop's append lock is
    taken (a slow body never holds up the loop's other appends). Returns
    ``{appended, n, job_id, not_before, notes, missing}``. A first new row more than one sample
    after the loop's last is said in ``notes``; more than ``limits.max_interp_gap_s`` after it,
    the append is refused unless ``allow_gap`` (then the samples between are stored as missing
    and counted in ``missing``): a wrong clock must not leave the record a gap nobody asked for.

    Raises
    ------
    KeyError
        Unknown loop.
    TooLarge
        More than ``limits.max_append_samples`` new samples, or the loop would pass
        ``limits.max_loop_samples``; the loop is left as it was.
    UnusableData
        Unparseable body; a gap over the limit without ``allow_gap``.
    """
    from app.ingest import IngestError, read_pi_webapi, read_rows

    try:
        if "json" in content_type:
            roles = tag_roles or {f"{loop}.{r}": r.lower() for r in ("SP", "PV", "OP", "MV", "POS")}
            roles = {k: ("mv" if str(v).lower() == "pos" else v) for k, v in roles.items()}
            batch = read_pi_webapi(path.read_bytes(), roles, max_streams=limits.max_pi_streams)
        else:
            batch = read_rows(str(path), loop=loop, mapping=mapping)
    except (IngestError, ValueError) as e:
        raise UnusableData(str(e)) from None
    finally:
        path.unlink(missing_ok=True)
    with _append_lock(loop):
        return _append_locked(store, files, loop, batch, window_s=window_s, debounce_s=debounce_s,
                              limits=limits, allow_gap=allow_gap)


def delete_loop(store: Store, files: LoopFiles, loop: str) -> dict | None:
    """Remove a loop: its database rows and analyses first, then its Parquet data.

    Holds the loop's append lock, so no append writes a part into a loop being removed.
    Returns ``{"key", "analyses"}``, or None for an unknown loop.
    """
    with _append_lock(loop):
        gone = store.delete_loop(loop)
        if gone is not None:
            files.remove(gone["key"])
    return gone


_APPEND_LOCKS: dict[str, threading.Lock] = {}
_APPEND_LOCKS_GUARD = threading.Lock()


def _append_lock(loop: str) -> threading.Lock:
    """One lock per loop: two appends to one loop must not both extend the same last sample."""
    with _APPEND_LOCKS_GUARD:
        if len(_APPEND_LOCKS) > 10000:
            _APPEND_LOCKS.clear()
        return _APPEND_LOCKS.setdefault(loop, threading.Lock())


def _append_locked(store: Store, files: LoopFiles, loop: str, batch: Any, *, window_s: float,
                   debounce_s: float, limits: DataLimits, allow_gap: bool = False) -> dict:
    from app.ingest import append_rows

    rec = store.get_loop(loop)
    if rec is None:
        raise KeyError(loop)
    last = max((float(t[-1]) for t, _ in batch.series.values() if len(t)), default=rec.t_end)
    new = (last - rec.t_end) / rec.ts if np.isfinite(last) else np.inf
    if new > limits.max_append_samples:
        raise TooLarge(
            f"the appended rows end at t = {last:g} s, {new:.3g} samples after loop {loop!r}'s last sample "
            f"(t = {rec.t_end:g} s, ts = {rec.ts:g} s); at most {limits.max_append_samples} new samples per "
            "append (LOOPSCOPE_MAX_APPEND_SAMPLES): check the time column (seconds vs. milliseconds, time "
            "zone), or send the rows in several appends; nothing was appended")
    if new >= 1 and rec.n + int(new) > limits.max_loop_samples:
        raise TooLarge(
            f"loop {loop!r} holds {rec.n} samples; {int(new)} more would pass the limit of "
            f"{limits.max_loop_samples} samples per loop (LOOPSCOPE_MAX_LOOP_SAMPLES); nothing was appended")
    notes = list(batch.notes)
    first = min((float(t[t > rec.t_end][0]) for t, _ in batch.series.values() if np.any(t > rec.t_end)),
                default=None)
    gap = 0.0 if first is None else first - rec.t_end
    between = int(np.floor(gap / rec.ts + 1e-9)) - 1
    if first is not None and between > 0:
        said = (f"the first new row (t = {_plant(first)}) is {duration(gap)} after the last sample of loop "
                f"{loop!r} (t = {_plant(rec.t_end)})")
        if gap > limits.max_interp_gap_s and not allow_gap:
            raise UnusableData(
                f"{said}, longer than the gap limit of {duration(limits.max_interp_gap_s)} "
                "(LOOPSCOPE_MAX_INTERP_GAP_S); nothing was appended. Send the rows from the last sample on, "
                "or, where the historian has no data for that interval, repeat with ?allow_gap=true to store "
                f"the {between} samples between as missing")
        notes.append(f"{said}: the {between} samples between are stored as missing (gap over "
                     f"{duration(limits.max_interp_gap_s)})" if gap > limits.max_interp_gap_s else
                     f"{said}: the {between} samples between are interpolated linearly")
    # append_rows only needs the loop's grid and its last samples: read a short tail.
    tail = files.loop(rec, window_s=100 * rec.ts)
    try:
        longer = append_rows(tail, batch, max_gap_s=limits.max_interp_gap_s)
    except ValueError as e:  # engine InputError and friends: the rows do not fit the loop
        raise UnusableData(f"the appended rows do not fit loop {loop!r}: {e}") from None
    k = longer.n - tail.n
    if k <= 0:
        return {"appended": 0, "n": rec.n, "job_id": None, "not_before": None, "notes": notes, "missing": 0}

    @dataclass(frozen=True)
    class _Part:
        t: np.ndarray
        pv: np.ndarray
        op: np.ndarray
        sp: np.ndarray | None
        mv: np.ndarray | None

    part = _Part(t=longer.t[tail.n:], pv=longer.pv[tail.n:], op=longer.op[tail.n:],
                 sp=None if longer.sp is None else longer.sp[tail.n:],
                 mv=None if longer.mv is None else longer.mv[tail.n:])
    files.write_part(rec.key, rec.version, f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}", part)
    job_id = store.record_append(loop, k, float(part.t[-1]), window_s, debounce_s)
    missing = int(np.sum(~np.isfinite(part.pv) & ~np.isfinite(part.op)))
    return {"appended": k, "n": rec.n + k, "job_id": job_id, "not_before": time.time() + debounce_s,
            "notes": notes, "missing": missing}


def _plant(t: float) -> str:
    """A time of a loop in its reader's terms: ISO 8601 UTC on a plant clock, else seconds."""
    return (iso(t) or "") if clock_of(t) == "plant" else f"{t:g} s"


class JobRunner:
    """The thread that drains the persisted queue through a Dask client.

    Parameters
    ----------
    store, files : Store, LoopFiles
    scheduler : str or None
        Dask scheduler address; None starts an in-process LocalCluster.
    threads : int
        Threads of the in-process worker (``processes=0``).
    processes : int
        Without a scheduler: this many single-threaded worker processes, started (and their
        engine imported) once, with the runner; 0 = one in-process worker of ``threads``
        threads. Analyses are Python and numba holding the interpreter lock, so only
        processes keep more than one core busy.
    metrics : app.metrics.Metrics or None
    analyse : callable
        The per-loop analysis (:func:`analyse_loop`), run on the workers by :func:`run_analysis`.
    poll_s : float
        How often due work is looked for when nothing wakes the runner.
    max_samples : int
        Longest record analysed: a longer loop is analysed on its latest ``max_samples``
        samples (the report's data-quality warnings say so). Bounds the memory and time of
        one analysis whatever the size of the upload.
    """

    def __init__(self, store: Store, files: LoopFiles, *, scheduler: str | None, threads: int = 2,
                 processes: int = 0, metrics: Any = None, analyse: Callable[[Any], dict] = analyse_loop,
                 poll_s: float = 0.25, max_samples: int = 100_000) -> None:
        self.store = store
        self.files = files
        self.scheduler = scheduler
        self.threads = threads
        self.processes = processes
        self.metrics = metrics
        self.analyse = analyse
        self.poll_s = poll_s
        self.max_samples = max_samples
        self.client: Any = None
        self._cluster: Any = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._inflight: dict[Any, dict] = {}
        self._lost: dict[int, int] = {}
        self._gauged = 0.0
        self._slots_at = -1e9
        self._nslots = max(threads, processes, 1)
        self._warmups: list[Any] = []
        self.connect_error: str | None = None
        # Whether every worker sees the data directory (None: not known yet; then data are shipped)
        self.shared: bool | None = None
        self._share_token = new_id()
        self._probed_workers: frozenset[str] = frozenset()

    # -- life cycle ---------------------------------------------------------------------------
    def start(self, wait_s: float = 60.0) -> None:
        """Connect to Dask and start draining the queue (returns once connected or failed)."""
        self._write_marker()
        n = self.store.requeue_interrupted()
        if n:
            log.info("resuming %d loop analyses interrupted by a restart", n)
        self._thread = threading.Thread(target=self._run, name="loopscope-jobs", daemon=True)
        self._thread.start()
        # Own worker processes take seconds to start on a busy machine: the server answers
        # meanwhile (/readyz says 'starting'), and queued work waits for them.
        self._ready.wait(0.0 if self.scheduler is None and self.processes > 0 else wait_s)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        for fut in list(self._inflight):
            try:
                fut.cancel()
            except Exception:  # noqa: BLE001 - shutting down
                pass
        self._inflight.clear()
        self._warmups.clear()
        try:
            if self.client is not None:
                self.client.close(timeout=10)
            if self._cluster is not None:
                self._cluster.close(timeout=10)
        except Exception:  # noqa: BLE001 - shutting down
            log.debug("error closing the Dask client", exc_info=True)

    def wake(self) -> None:
        """Look for work now (after an upload) instead of at the next poll."""
        self._wake.set()

    # -- the shared data directory ----------------------------------------------------------------
    @property
    def data_dir(self) -> pathlib.Path:
        return self.files.root.parent

    def _write_marker(self) -> None:
        """Write this start's token to the data directory's marker (see :func:`sees_data`)."""
        marker = self.data_dir / SHARE_MARKER
        tmp = marker.with_name(f".tmp-{self._share_token}")
        tmp.write_text(self._share_token)
        tmp.replace(marker)
        fsync_dir(self.data_dir)

    def _probe_share(self) -> None:
        """Ask every worker whether it sees the data directory; ``shared`` = all of them do.

        Asked again whenever the set of workers changes (a worker that joins without the
        volume turns the shipping of samples back on)."""
        if self.client is None:
            return
        try:
            seen = self.client.run(sees_data, str(self.data_dir), self._share_token)
        except Exception:  # noqa: BLE001 - scheduler trouble: ask again later
            log.debug("share probe failed", exc_info=True)
            return
        self._probed_workers = frozenset(seen)
        was, self.shared = self.shared, bool(seen) and all(seen.values())
        if not seen:
            self.shared = None
        if self.shared != was:
            log.info("Dask workers %s the data directory %s: %s", "see" if self.shared else "do not all see",
                     self.data_dir, "they read the loops' samples themselves" if self.shared else
                     "the server ships each loop's samples with its task")

    def parse_files(self, calls: list[dict]) -> list[dict | None]:
        """``parse_file(**call)`` for each call on the Dask workers, all at once and ahead of queued
        analyses; a result is None where the server must read that file itself (the workers do not
        see the data directory, none took it within ``PARSE_ON_WORKERS_WAIT_S``, or it failed)."""
        if not self.shared or self.client is None or not calls:
            return [None] * len(calls)
        try:
            futs = [self.client.submit(_parse_on_worker, self._share_token, pure=False, retries=1,
                                       priority=PARSE_PRIORITY, key=f"parse-{uuid.uuid4().hex}", **call)
                    for call in calls]
        except Exception:  # noqa: BLE001 - scheduler trouble: the server reads the files
            log.warning("could not hand the upload's files to the workers; reading them here", exc_info=True)
            return [None] * len(calls)
        deadline = time.monotonic() + PARSE_ON_WORKERS_WAIT_S
        out: list[dict | None] = []
        for f in futs:
            res = None
            try:
                res = f.result(timeout=max(deadline - time.monotonic(), 0.001))
            except TimeoutError:  # no worker took it in time: the server reads that file
                f.cancel()
            except Exception:  # noqa: BLE001 - a lost worker, ...: the server reads that file
                log.warning("a worker failed to read an uploaded file; reading it here", exc_info=True)
            out.append(res)
        return out

    def _connect(self) -> None:
        import dask
        from distributed import Client, LocalCluster

        if self.scheduler:
            self.client = Client(self.scheduler, timeout="20s", set_as_default=False)
        elif self.processes > 0:
            with dask.config.set(OWN_CLUSTER_CONFIG):
                self._cluster = LocalCluster(n_workers=self.processes, threads_per_worker=1, processes=True,
                                             dashboard_address="127.0.0.1:0", silence_logs=logging.WARNING)
                self.client = Client(self._cluster, set_as_default=False)
            # import the engine on each worker now, not in the first upload's analyses (kept
            # referenced so that the scheduler does not forget them before they ran)
            self._warmups = [self.client.submit(_warm_worker, workers=[w], pure=False, key=f"warm-{w}")
                             for w in self.client.scheduler_info()["workers"]]
        else:
            with dask.config.set(OWN_CLUSTER_CONFIG):
                self._cluster = LocalCluster(n_workers=1, threads_per_worker=self.threads, processes=False,
                                             dashboard_address="127.0.0.1:0", silence_logs=logging.WARNING)
                self.client = Client(self._cluster, set_as_default=False)
        self._probe_share()

    def scheduler_status(self) -> str:
        """'ok: <address> (<k> workers)' or the reason the scheduler is not usable (a live round trip)."""
        if self.client is None:
            return f"not connected: {self.connect_error or 'starting'}"
        try:
            if self.client.status != "running":
                return f"unreachable: client {self.client.status}"
            info = self.client.sync(self.client.scheduler.identity, n_workers=-1, callback_timeout=3)
        except TypeError:  # older distributed: identity() takes no n_workers
            info = self.client.sync(self.client.scheduler.identity, callback_timeout=3)
        except Exception as e:  # noqa: BLE001 - reported by /readyz
            return f"unreachable: {type(e).__name__}: {e}"
        k = len(info.get("workers", {})) if isinstance(info.get("workers"), dict) else int(info.get("n_workers", 0))
        if k == 0:
            return f"no workers: {info.get('address')}"
        return f"ok: {info.get('address')} ({k} worker{'s' if k != 1 else ''})"

    # -- the loop -----------------------------------------------------------------------------
    def _run(self) -> None:
        backoff = 1.0
        while not self._stop.is_set() and self.client is None:
            try:
                self._connect()
                self.connect_error = None
            except Exception as e:  # noqa: BLE001 - keep trying; /readyz says why
                self.connect_error = f"{type(e).__name__}: {e}"
                log.warning("cannot reach the Dask scheduler (%s); retrying", self.connect_error)
                self._ready.set()
                self._stop.wait(backoff)
                backoff = min(backoff * 2, 30.0)
        self._ready.set()
        backoff = self.poll_s
        while not self._stop.is_set():
            try:
                busy = self._tick()
                backoff = self.poll_s
            except Exception:  # noqa: BLE001 - database or scheduler trouble: wait and retry
                log.warning("job runner: will retry", exc_info=True)
                busy = False
                backoff = min(max(backoff * 2, 0.5), 10.0)
            if not busy:
                self._wake.wait(backoff)
                self._wake.clear()

    def _tick(self) -> bool:
        """Harvest finished tasks and submit due ones; True when something happened."""
        busy = False
        for fut, item in list(self._inflight.items()):
            if fut.done():
                busy = True
                del self._inflight[fut]
                self._harvest(fut, item)
        capacity = max(2 * self._slots(), 4) - len(self._inflight)
        if capacity > 0:
            running_ids = [it["id"] for it in self._inflight.values()]
            for item in self.store.due_items(capacity, exclude=running_ids):
                busy = True
                self._submit(item)
        if self.metrics is not None and time.monotonic() - self._gauged > 2.0:
            self._gauged = time.monotonic()
            for state, k in self.store.job_counts().items():
                self.metrics.queue.labels(state).set(k)
        return busy

    def _slots(self) -> int:
        """Worker threads of the cluster (looked up every few seconds: workers come and go; a
        changed set of workers is asked again whether it sees the data directory)."""
        if time.monotonic() - self._slots_at > 5.0:
            self._slots_at = time.monotonic()
            try:
                nthreads = self.client.nthreads()
                self._nslots = max(1, sum(nthreads.values()))
                if frozenset(nthreads) != self._probed_workers:
                    self._probe_share()
            except Exception:  # noqa: BLE001 - scheduler trouble: keep the last count
                pass
        return self._nslots

    def _submit(self, item: dict) -> None:
        rec = self.store.get_loop(item["loop"])
        note = None
        cpu: dict[str, float] = {}
        try:
            if rec is None:
                raise LookupError(f"loop {item['loop']!r} is not stored")
            window_s = item["window_s"]
            longest = (self.max_samples - 1) * rec.ts
            if window_s is None or window_s > longest:
                if rec.t_end - rec.t0 > longest:
                    window_s = longest
                    note = (f"the loop has {rec.n} samples; the service analysed the latest {self.max_samples} "
                            "(LOOPSCOPE_MAX_ANALYSIS_SAMPLES); analyse the whole file with `loopscope analyze`")
            start = None if window_s is None else rec.t_end - window_s
            source: Any
            if self.shared:
                # the worker reads the samples itself: none pass through the server and the scheduler
                source = LoopRef(str(self.data_dir), self._share_token, rec, start, rec.t_end)
            else:
                with thread_cpu(cpu, "load"):
                    source = self.files.loop(rec, start=start, end=rec.t_end)
            tuning = self.store.get_tuning(rec.name)
        except Exception as e:  # noqa: BLE001 - the loop's data cannot be read: it fails alone
            self.store.finish_item(item["id"], item["job_id"], item["loop"], item["kind"], report_json=None,
                                   columns=None, error=f"{type(e).__name__}: {e}", elapsed_s=0.0)
            return
        self.store.start_item(item["id"], item["job_id"])
        try:
            # a supplied tuning only where there is one (analyse hooks take the loop alone)
            fut = self.client.submit(run_analysis, self.analyse, source,
                                     None if tuning is None else {k: tuning[k] for k in ("Kc", "Ti", "action")},
                                     note, pure=False, retries=2, key=f"analyse-{item['id']}-{uuid.uuid4().hex[:8]}")
        except Exception:
            self.store.requeue_item(item["id"])
            raise
        fut.add_done_callback(lambda _f: self._wake.set())  # harvest at once, not at the next poll
        self._inflight[fut] = item
        self._count_cpu("server", cpu)

    def _count_cpu(self, process: str, cpu: dict[str, float]) -> None:
        if self.metrics is not None and cpu:
            self.metrics.count_cpu(process, cpu)

    def _harvest(self, fut: Any, item: dict) -> None:
        try:
            out = fut.result()
        except Exception as e:  # noqa: BLE001 - workers lost beyond Dask's retries, scheduler restarted, ...
            tries = self._lost.get(item["id"], 0) + 1
            self._lost[item["id"]] = tries
            if tries < 3:  # the infrastructure failed, not the loop: queue it again
                log.warning("analysis of %r lost (%s); queued again", item["loop"], type(e).__name__)
                self.store.requeue_item(item["id"])
                return
            out = {"report_json": None, "columns": None, "error": f"{type(e).__name__}: {e} (after {tries} attempts)",
                   "elapsed_s": 0.0, "t_start": None, "t_end": None}
        if out.get("need_data"):  # a worker without the data directory: ship this loop's samples
            if self.shared:
                log.warning("a Dask worker does not see the data directory %s: the server ships the samples",
                            self.data_dir)
            self.shared = False
            self._probed_workers = frozenset()  # asked again at the next look-up of the workers
            self.store.requeue_item(item["id"])
            return
        self._count_cpu("worker", out.get("cpu") or {})
        cpu: dict[str, float] = {}
        with thread_cpu(cpu, "store"):
            self.store.finish_item(item["id"], item["job_id"], item["loop"], item["kind"],
                                   report_json=out["report_json"], columns=out["columns"], error=out["error"],
                                   elapsed_s=out["elapsed_s"], t_start=out["t_start"], t_end=out["t_end"])
        self._count_cpu("server", cpu)
        if self.metrics is not None:
            self.metrics.items.labels("failed" if out["error"] else "done").inc()
            if out["report_json"] is not None:
                self.metrics.analysis_seconds.observe(out["elapsed_s"])
