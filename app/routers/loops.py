"""Loops (CONTRACT section 5): triage list, report, trend series, history, historian appends, delete.

Loop names may hold slashes: the routes take ``{loop:path}``, so ``FIC-101%2FA`` and ``FIC-101/A``
both reach loop ``FIC-101/A`` (names no URL can address are refused at ingest, app.ingest).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import re
import shutil
import threading
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response

from app.auth import Admin, Reader
from app.jobs import DataLimits, TooLarge, UnusableData, append_samples, delete_loop
from app.routers import API_PREFIX, ERRORS, FilesDep, SettingsDep, StoreDep
from app.routers.datasets import (
    APPEND_MAPPING,
    Refused,
    api_words,
    json_object_param,
    new_tmp_dir,
    stream_body_to,
)
from app.schemas import (
    History,
    HistoryPoint,
    Problem,
    Report,
    SamplesAccepted,
    Series,
    TriageList,
    TriageRow,
    clock_of,
    instant,
    iso,
)

router = APIRouter(prefix=f"{API_PREFIX}/loops", tags=["loops"], responses=ERRORS)
log = logging.getLogger("loopscope")

#: The triage search: no control characters (SQLite's LIKE stops at a NUL: '%\0%' matched every loop).
Q_PATTERN = r"^[^\x00-\x1f\x7f]*$"
Q_HELP = "substring of the loop name (case-insensitive; no control characters)"

Sort = Literal["severity", "-severity", "verdict", "-verdict", "loop", "-loop", "S", "-S", "period", "-period",
               "analysed_at", "-analysed_at"]
SORT_HELP = ("severity: stiction (larger S first), inconclusive, no_stiction, then loops not analysed yet; "
             "verdict: the same groups, by name within each; '-severity', '-verdict': healthiest first "
             "(not analysed still last); a column (loop, S, period, analysed_at) ascending, '-' descending; "
             "ties by loop name")
#: The report's causes (CONTRACT section 3).
Cause = Literal["stiction", "external_disturbance", "tuning", "none", "unknown", "stuck_valve_or_dead_instrument"]

_REPORT_EXAMPLE = {
    "loop": "CHEM1", "n": 1625, "ts": 1.0, "verdict": "stiction", "cause": "stiction",
    "data_quality": {"warnings": []}, "oscillation": {"detected": True, "period": 87.0},
    "nonlinearity": {"ngi": 0.12, "nli": 0.41, "nonlinear": True},
    "yamashita": {"rho1": 0.41, "rho3": 0.02, "pair": "op-pv"},
    "quantification": {"S_ellipse": 3.1, "S_cluster": 3.3, "S": 3.2, "J": 0.4},
    "compensation": {"backlash_inverse": {"d_plus": 1.6, "d_minus": 1.6},
                     "knocker": {"a": 1.0, "tau": 2.0, "hk": 10.0}, "predicted": {}},
    "model_check": {"baseline": {"model": "choudhury(S, J=0) + FOPDT", "nrmse": 0.52}, "findings": [],
                    "final": {"model": "choudhury(S, J) + FOPDT", "nrmse": 0.41}},
}


@router.get("", response_model=TriageList, summary="The triage list")
async def list_loops(
    store: StoreDep, _who: Reader,
    sort: Annotated[Sort, Query(description=SORT_HELP)] = "severity",
    verdict: Annotated[Literal["stiction", "no_stiction", "inconclusive"] | None, Query()] = None,
    cause: Annotated[Cause | None, Query(description="the report's cause, e.g. stuck_valve_or_dead_instrument")] = None,
    q: Annotated[str | None, Query(max_length=200, pattern=Q_PATTERN, description=Q_HELP)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> TriageList:
    """Every loop with its latest analysis: ``{loops: [{loop, verdict, cause, S, period, warnings,
    analysed_at}], total}``; loops not analysed yet have null fields. ``cause`` filters by the
    report's cause (``stuck_valve_or_dead_instrument``: PV never moves while OP travels)."""
    rows, total = await run_in_threadpool(store.triage, verdict=verdict, q=q, sort=sort, limit=limit,
                                          offset=offset, cause=cause)
    return TriageList(loops=[TriageRow(**{**r, "analysed_at": iso(r["analysed_at"])}) for r in rows],
                      total=total)


async def _known(store: Any, loop: str) -> Any:
    rec = await run_in_threadpool(store.get_loop, loop)
    if rec is None:
        raise HTTPException(404, detail=f"no loop {loop!r}; upload it with POST /api/v1/datasets")
    return rec


async def _analysis(store: Any, loop: str, analysis_id: int | None, *,
                    raw: bool = False) -> tuple[dict[str, Any], dict[str, str]]:
    """The stored analysis (latest or ``analysis_id``) and its headers; 404/409 where there is none."""
    await _known(store, loop)
    got = await run_in_threadpool(functools.partial(store.report, loop, analysis_id, raw=raw))
    if got is None:
        if analysis_id is not None:
            raise HTTPException(404, detail=f"loop {loop!r} has no analysis {analysis_id}")
        state = await run_in_threadpool(store.pending_loop_state, loop)
        raise HTTPException(409, detail=f"loop {loop!r} has no analysis yet (its job is {state or 'not queued'})")
    headers = {"X-Analysis-Id": str(got["analysis_id"]), "X-Analysed-At": iso(got["analysed_at"]) or ""}
    return got, headers


@router.get("/{loop:path}/report", summary="The loop's report (CONTRACT section 3)",
            response_model=Report,
            responses={200: {"content": {"application/json": {"example": _REPORT_EXAMPLE}}},
                       404: {"model": Problem}, 409: {"model": Problem, "description": "not analysed yet"}})
async def get_report(
    loop: str, store: StoreDep, _who: Reader,
    analysis_id: Annotated[int | None, Query(ge=1, le=2**31 - 1, description="an older analysis (see /history)")] = None,
    plots: Annotated[bool, Query(description="include report['plots'] (the dashboard's plot arrays, 98 % of "
                                             "the bytes; also GET /loops/{loop}/plots)")] = False,
) -> Response:
    """The latest (or the given) analysis of the loop: the CONTRACT section 3 keys (a few KB);
    ``plots=1`` adds ``plots``."""
    got, headers = await _analysis(store, loop, analysis_id, raw=plots)
    if plots:  # the stored strict JSON as-is
        return Response(got["report"], media_type="application/json", headers=headers)
    report = got["report"]
    report.pop("plots", None)
    return JSONResponse(report, headers=headers)


@router.get("/{loop:path}/plots", summary="The plot data of the loop's report (what the dashboard draws)",
            response_model=dict[str, Any],
            responses={404: {"model": Problem}, 409: {"model": Problem, "description": "not analysed yet"}})
async def get_plots(
    loop: str, store: StoreDep, _who: Reader,
    analysis_id: Annotated[int | None, Query(ge=1, le=2**31 - 1, description="an older analysis (see /history)")] = None,
) -> Response:
    """``report['plots']`` of the latest (or the given) analysis: ``{phase, bicoherence, yamashita,
    model_check, evidence, stickslip}`` (each may be null), with the analysis id in X-Analysis-Id."""
    got, headers = await _analysis(store, loop, analysis_id)
    return JSONResponse(got["report"].get("plots") or {}, headers=headers)


@router.get("/{loop:path}/history", response_model=History, summary="S and verdict over time",
            responses={404: {"model": Problem}})
async def get_history(loop: str, store: StoreDep, _who: Reader) -> History:
    """Every analysis of the loop, oldest first (uploads and rolling analyses of appended data)."""
    await _known(store, loop)
    rows = await run_in_threadpool(store.history, loop)
    return History(loop=loop, history=[HistoryPoint(**{**r, "analysed_at": iso(r["analysed_at"])}) for r in rows])


def downsample(t: np.ndarray, cols: dict[str, np.ndarray], max_points: int) -> tuple[np.ndarray, dict]:
    """Min/max per bucket (keeps every peak of a stick-slip trend), at most ``max_points`` points.

    Each bucket contributes the samples of PV's minimum and maximum (in time order), and the
    other signals at those same instants, so the signals stay aligned.
    """
    n = t.shape[0]
    if n <= max_points:
        return t, cols
    k = max(1, max_points // 2)
    edges = np.linspace(0, n, k + 1).astype(np.int64)
    pv = cols["pv"]
    filled = np.where(np.isfinite(pv), pv, np.nan)
    starts = edges[:-1]
    width = int(np.max(np.diff(edges)))
    # One vectorised pass: pad every bucket to the same width and reduce along it.
    grid = starts[:, None] + np.arange(width)[None, :]
    valid = grid < edges[1:, None]
    grid = np.minimum(grid, n - 1)
    vals = filled[grid]
    lo = np.where(valid & np.isfinite(vals), vals, np.inf)
    hi = np.where(valid & np.isfinite(vals), vals, -np.inf)
    lo_idx = grid[np.arange(k), np.argmin(lo, axis=1)]
    hi_idx = grid[np.arange(k), np.argmax(hi, axis=1)]
    idx = np.unique(np.concatenate([lo_idx, hi_idx]))
    return t[idx], {c: v[idx] for c, v in cols.items()}


#: A series read longer than this many samples waits for a slot in _BIG_READS.
BIG_READ_SAMPLES = 500_000
_BIG_READS = threading.BoundedSemaphore(2)
#: Samples read at a time for a long range: memory stays bounded whatever the loop's length.
READ_WINDOW_SAMPLES = 500_000


def read_downsampled(files: Any, rec: Any, start: float | None, end: float | None,
                     max_points: int) -> tuple[int, np.ndarray, dict[str, np.ndarray]]:
    """The loop's samples between ``start`` and ``end`` (s), downsampled to ``max_points``.

    Returns ``(n, t, cols)``: how many samples the range holds, and the kept instants and
    signals (pv, op, sp, mv). Only the range is read, and a long range window by window
    (each whole min/max buckets of :func:`downsample`), so a 10 M-sample loop costs the
    memory of ``READ_WINDOW_SAMPLES`` samples, not of the loop.
    """
    roles = ("pv", "op", "sp", "mv")
    lo = rec.t0 if start is None else max(start, rec.t0)
    hi = rec.t_end if end is None else min(end, rec.t_end)
    n = int(np.floor((hi - lo) / rec.ts + 1e-9)) + 1 if hi >= lo else 0

    def window(a: float | None, b: float | None, points: int) -> tuple[int, np.ndarray, dict]:
        s = files.read(rec, start=a, end=b)
        m = int(s["pv"].shape[0])
        t = s["t0"] + rec.ts * np.arange(m)
        td, cd = downsample(t, {c: s[c] for c in roles}, points)
        return m, td, cd

    if n <= READ_WINDOW_SAMPLES:
        return window(start, end, max_points)
    k = max(1, max_points // 2)
    edges = np.linspace(0, n, k + 1).astype(np.int64)
    per = max(1, READ_WINDOW_SAMPLES // max(1, n // k))  # whole buckets per window
    total, ts_out, cols_out = 0, [], {c: [] for c in roles}
    for i in range(0, k, per):
        j = min(k, i + per)
        m, td, cd = window(lo + edges[i] * rec.ts, lo + (edges[j] - 1) * rec.ts, 2 * (j - i))
        total += m
        ts_out.append(td)
        for c in roles:
            cols_out[c].append(cd[c])
    return total, np.concatenate(ts_out), {c: np.concatenate(v) for c, v in cols_out.items()}


def _list(x: np.ndarray | None) -> list[float | None] | None:
    if x is None:
        return None
    return [None if not np.isfinite(v) else float(v) for v in x]


def _query_time(loop: str, rec: Any, value: str | None, name: str) -> float | None:
    """``start``/``end`` as the loop's seconds; 422 in FastAPI's own shape, naming the parameter."""
    if value is None:
        return None
    try:
        t = instant(value, name)
        if clock_of(rec.t0) == "relative" and not _is_number(value):
            raise ValueError(f"{name}: loop {loop!r} has no calendar time stamps (its t column counts seconds "
                             f"from the record's start, {rec.t0:g} to {rec.t_end:g}); give {name} in seconds")
    except ValueError as e:
        raise HTTPException(422, detail=[{"loc": ["query", name], "type": "value_error", "msg": str(e)}]) from None
    return t


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


_TIME_HELP = ("s on the loop's axis (the t of this reply: Unix epoch seconds for a loop with calendar time "
              "stamps), or an ISO 8601 time stamp such as 2026-01-01T08:00:00Z (no zone: UTC)")


@router.get("/{loop:path}/series", response_model=Series, summary="Trend data, downsampled for plotting",
            responses={404: {"model": Problem}, 422: {"model": Problem, "description": "bad range or parameters"}})
async def get_series(
    loop: str, store: StoreDep, files: FilesDep, _who: Reader,
    start: Annotated[str | None, Query(max_length=64, description="first time (default: the start), " + _TIME_HELP)
                     ] = None,
    end: Annotated[str | None, Query(max_length=64, description="last time (default: the end), " + _TIME_HELP)
                   ] = None,
    max_points: Annotated[int, Query(ge=10, le=100_000)] = 2000,
) -> Series:
    """SP, PV, OP, MV between ``start`` and ``end``, at most ``max_points`` points. ``clock`` says
    whether ``t`` is the plant's calendar time (epoch seconds) or seconds from the record's start."""
    rec = await _known(store, loop)
    t_lo, t_hi = _query_time(loop, rec, start, "start"), _query_time(loop, rec, end, "end")
    if t_lo is not None and t_hi is not None and t_hi < t_lo:
        # The shape of FastAPI's own 422 (HTTPValidationError), as the OpenAPI document says.
        raise HTTPException(422, detail=[{"loc": ["query", "end"], "type": "value_error",
                                          "msg": f"end ({end}) must not be before start ({start})"}])

    def load() -> Series:
        n, td, cd = read_downsampled(files, rec, t_lo, t_hi, max_points)
        has = {c: bool(np.isfinite(cd[c]).any()) for c in ("sp", "mv")}
        return Series(loop=loop, ts=rec.ts, clock=clock_of(rec.t0), n=n, downsampled=td.shape[0] < n,
                      t=[float(v) for v in td],
                      pv=_list(cd["pv"]), op=_list(cd["op"]), sp=_list(cd["sp"]) if has["sp"] else None,
                      mv=_list(cd["mv"]) if has["mv"] else None)

    def bounded() -> Series:
        lo = rec.t0 if t_lo is None else max(t_lo, rec.t0)
        hi = rec.t_end if t_hi is None else min(t_hi, rec.t_end)
        # Long ranges of long loops are read a couple at a time: bounded memory under load.
        with _BIG_READS if (hi - lo) / rec.ts > BIG_READ_SAMPLES else contextlib.nullcontext():
            return load()

    return await run_in_threadpool(bounded)


@router.post(
    "/{loop:path}/samples", status_code=status.HTTP_202_ACCEPTED, response_model=SamplesAccepted,
    summary="Append historian rows (CSV, or a PI Web API streamsets/recorded body)",
    openapi_extra={"requestBody": {"required": True, "content": {
        "text/csv": {"schema": {"type": "string"},
                     "example": "timestamp,FIC101.SP,FIC101.PV,FIC101.OP\n2026-01-01T00:00:00Z,50,49.8,41.2\n"},
        "application/json": {"schema": {"type": "object"}, "example": {"Items": [{"Name": "FIC101.PV", "Items": [
            {"Timestamp": "2026-01-01T00:00:00Z", "Value": 49.8, "Good": True}]}]}}}}},
    responses={403: {"model": Problem}, 404: {"model": Problem}, 413: {"model": Problem},
               422: {"model": Problem}, 507: {"model": Problem}})
async def append(
    loop: str, request: Request, store: StoreDep, files: FilesDep, settings: SettingsDep, _who: Admin,
    mapping: Annotated[str | None, Query(max_length=4096, description="column roles as JSON (CSV bodies)")] = None,
    tag_roles: Annotated[str | None, Query(max_length=4096, description="PI stream name/path/WebId -> role as "
                                           "JSON (default: <loop>.SP/PV/OP/POS)")] = None,
    allow_gap: Annotated[bool, Query(description="store a gap longer than LOOPSCOPE_MAX_INTERP_GAP_S before the "
                                     "first new row as missing samples (default: refuse it with 422)")] = False,
) -> SamplesAccepted:
    """Append rows to a stored loop and (re)queue its rolling analysis of the latest window.

    CSV bodies (``text/csv``): a header row with a time column and the loop's roles, wide or
    long. JSON bodies (``application/json``): a PI Web API ``streamsets/recorded`` response
    as-is; values that are not good or not numbers are missing. Rows already stored are
    ignored. Appends within the debounce interval share one rolling analysis.

    A first new row more than one sample after the loop's last is said in ``notes`` (the samples
    between are interpolated); one more than the gap limit (``LOOPSCOPE_MAX_INTERP_GAP_S``) after
    it is refused with 422 and nothing is stored, unless ``allow_gap=true``: then the samples
    between are stored as missing and counted in ``missing``.
    """
    await _known(store, loop)
    ctype = request.headers.get("content-type", "text/csv").lower()
    try:
        roles = json_object_param(tag_roles, "tag_roles") if tag_roles else None
        maps = json_object_param(mapping, "mapping") if mapping else None
    except Refused as r:
        raise HTTPException(r.status_code, detail=r.detail) from None
    tmp = None
    try:
        tmp = new_tmp_dir(settings.data_dir)
        # The file's name shows in the reader's messages: the loop's, without NUL, '/' or control bytes.
        label = re.sub(r"[\x00-\x1f\x7f/]", "_", loop[:60]).strip(".") or "rows"
        path = tmp / ("body.json" if "json" in ctype else f"{label}.csv")
        # JSON is parsed whole (about ten times its size in memory): a smaller limit than CSV's.
        limit = min(settings.max_upload_bytes, settings.max_pi_body_bytes) if "json" in ctype \
            else settings.max_upload_bytes
        n = await stream_body_to(request, path, limit)
        if n == 0:
            raise Refused(422, "empty body: send CSV rows with a header, or a PI Web API JSON response")
        request.app.state.metrics.upload_bytes.inc(n)
        try:
            out = await run_in_threadpool(
                append_samples, store, files, loop, path, content_type=ctype, mapping=maps, tag_roles=roles,
                window_s=settings.rolling_window_s, debounce_s=settings.rolling_debounce_s,
                limits=DataLimits.from_settings(settings), allow_gap=allow_gap)
        except TooLarge as e:
            raise Refused(413, str(e)) from None
        except UnusableData as e:
            raise Refused(422, api_words(str(e), APPEND_MAPPING)) from None
        except KeyError:
            raise Refused(404, f"no loop {loop!r}") from None
    except Refused as r:
        raise HTTPException(r.status_code, detail=r.detail) from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if out["job_id"] is not None:  # else every row was already stored: a retried push is harmless
        request.app.state.metrics.jobs.labels("rolling").inc()
        request.app.state.runner.wake()
    return SamplesAccepted(loop=loop, appended=out["appended"], n=out["n"], job_id=out["job_id"],
                           not_before=iso(out["not_before"]), notes=out["notes"], missing=out["missing"])


@router.delete("/{loop:path}", status_code=status.HTTP_204_NO_CONTENT, response_class=Response,
               summary="Remove a loop, its data and its reports (admin)",
               responses={204: {"description": "removed"}, 403: {"model": Problem}, 404: {"model": Problem}})
async def delete(loop: str, files: FilesDep, store: StoreDep, who: Admin) -> Response:
    """Delete the loop's row, every analysis of it and its stored samples; queued analyses of it
    fail with "loop deleted". The deletion is written to the server log with the token's id."""
    gone = await run_in_threadpool(delete_loop, store, files, loop)
    if gone is None:
        raise HTTPException(404, detail=f"no loop {loop!r}; GET /api/v1/loops lists the stored loops")
    log.info("loop %r deleted by token %s (%d analyses, data directory %s removed)", loop, who.token_id,
             gone["analyses"], gone["key"])
    return Response(status_code=status.HTTP_204_NO_CONTENT)
