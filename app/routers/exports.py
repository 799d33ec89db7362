"""Exports: a loop's report as one self-contained HTML file, the triage list as CSV.

``GET /api/v1/loops/{loop}/export.html`` is a file that can be mailed: the
report's tables and figures with plotly.js inlined, nothing fetched from the
network (plant networks are often air-gapped). ``GET /api/v1/loops.csv`` is
the triage list with the filters of ``GET /api/v1/loops``, every row, streamed.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterator
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, StreamingResponse

from app import figures
from app.auth import Reader
from app.routers import API_PREFIX, ERRORS, FilesDep, StoreDep
from app.routers.loops import Q_HELP, Q_PATTERN, Cause, Sort, read_downsampled
from app.schemas import Problem, clock_of, iso

router = APIRouter(prefix=API_PREFIX, tags=["exports"], responses=ERRORS)

#: Points of the trend in the HTML export (the same budget as the dashboard's first view).
EXPORT_TREND_POINTS = 2000
#: Rows fetched per page while streaming the CSV (bounded memory for thousands of loops).
CSV_PAGE = 500
CSV_COLUMNS = ("loop", "verdict", "cause", "S", "period", "warnings", "analysed_at", "data_from", "data_to")


def plant_text(t: float | None) -> str:
    """A time of the loop's data as its reader knows it: ISO 8601 UTC on a plant clock, else s."""
    if t is None:
        return ""
    return (iso(t) or "") if clock_of(t) == "plant" else f"{t:.6g}"


def _filename(loop: str, ext: str) -> str:
    return (re.sub(r"[^A-Za-z0-9._-]+", "_", loop).strip("._") or "loop") + ext


#: First characters that make a spreadsheet read a cell as a formula (OWASP "CSV injection").
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_text(cell: str) -> str:
    """A text cell that a spreadsheet shows as text: a leading quote before a formula character
    (OWASP CSV injection); numbers are written separately and never prefixed."""
    return "'" + cell if cell.startswith(_FORMULA_START) else cell


def _list(x: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in x]


# The HTML is declared on the 200 only: the route's default class stays JSON so the
# 404/409 problem bodies are documented as the application/json they are.
@router.get("/loops/{loop:path}/export.html",
            summary="The loop's report as one self-contained HTML file (plots included)",
            responses={200: {"content": {"text/html": {"schema": {"type": "string"}}},
                             "description": "the self-contained report page"},
                       404: {"model": Problem}, 409: {"model": Problem, "description": "not analysed yet"}})
async def export_html(loop: str, store: StoreDep, files: FilesDep, _who: Reader) -> HTMLResponse:
    """Summary, trends, phase plot, bicoherence, Yamashita, evidence, model check, compensation
    and history of the latest analysis, with plotly.js inlined from the installed package."""
    rec = await run_in_threadpool(store.get_loop, loop)
    if rec is None:
        raise HTTPException(404, detail=f"no loop {loop!r}; upload it with POST /api/v1/datasets")
    got = await run_in_threadpool(store.report, loop)
    if got is None:
        raise HTTPException(409, detail=f"loop {loop!r} has no analysis yet; export it when its job is done")

    def build() -> str:
        n, td, cd = read_downsampled(files, rec, None, None, EXPORT_TREND_POINTS)
        series = None
        if n:
            series = {"t": [float(v) for v in td], "clock": clock_of(rec.t0),
                      **{c: _list(v) for c, v in cd.items()}}
        history = [{"analysed_at": iso(h["analysed_at"]), "S": h["S"], "verdict": h["verdict"]}
                   for h in store.history(loop)]
        return figures.export_html(got["report"], series=series, history=history,
                                   analysed_at=iso(got["analysed_at"]))

    body = await run_in_threadpool(build)
    return HTMLResponse(body, headers={
        "Content-Disposition": f'attachment; filename="{_filename(loop, ".html")}"'})


@router.get("/loops.csv", response_class=StreamingResponse,
            summary="The triage list as CSV (same filters as GET /api/v1/loops, every row)",
            responses={200: {"content": {"text/csv": {}}}})
async def triage_csv(
    store: StoreDep, _who: Reader,
    sort: Annotated[Sort, Query(description="as GET /api/v1/loops")] = "severity",
    verdict: Annotated[Literal["stiction", "no_stiction", "inconclusive"] | None, Query()] = None,
    q: Annotated[str | None, Query(max_length=200, pattern=Q_PATTERN, description=Q_HELP)] = None,
    cause: Annotated[Cause | None, Query(description="as GET /api/v1/loops")] = None,
) -> StreamingResponse:
    """Columns loop, verdict, cause, S, period, warnings (joined by "; "), analysed_at (ISO 8601 UTC),
    data_from, data_to (the analysed record: ISO 8601 UTC for loops with calendar time stamps, else s).
    A text cell starting with =, +, -, @, tab or CR gets a leading ' so spreadsheets show it as text."""

    def rows() -> Iterator[str]:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(CSV_COLUMNS)
        offset = 0
        while True:
            page, total = store.triage(verdict=verdict, q=q, sort=sort, limit=CSV_PAGE, offset=offset,
                                        cause=cause)
            for r in page:
                w.writerow([csv_text(r["loop"]), csv_text(r["verdict"] or ""), csv_text(r["cause"] or ""),
                            "" if r["S"] is None else f"{r['S']:.6g}",
                            "" if r["period"] is None else f"{r['period']:.6g}",
                            csv_text("; ".join(r["warnings"] or [])), iso(r["analysed_at"]) or "",
                            plant_text(r["t_start"]), plant_text(r["t_end"])])
            yield buf.getvalue()
            buf.seek(0)
            buf.truncate()
            offset += len(page)
            if not page or offset >= total:
                break

    return StreamingResponse(rows(), media_type="text/csv; charset=utf-8",
                             headers={"Content-Disposition": 'attachment; filename="loopscope-triage.csv"'})
