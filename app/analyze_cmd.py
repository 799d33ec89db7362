"""``loopscope analyze FILE... [--ts] [--loop-type] [--map JSON] [--json] [--jobs]`` (CONTRACT section 1).

Reads every file with :func:`app.ingest.read_loops`, analyses every loop with
:func:`engine.diagnose.diagnose` and :func:`app.report.report_from_diagnosis`,
files and loops in parallel on all cores (a process pool; serial for a single
loop). With ``--json`` stdout carries exactly one JSON document
``{"loops": [REPORT, ...]}``; logs and progress go to stderr. A loop that
cannot be read or analysed still appears, as ``inconclusive`` with the reason
in ``data_quality.warnings``.

Exit status: 0 when every file and loop was read; 2 when some input was
unusable (one line per bad file or loop on stderr; the rest is still analysed
and printed). In a run over several files, a file without a single loop column
(``labels.csv`` beside the loops of a ``*.csv``) is skipped with a one-line note
naming it: it is not loop data, so it is neither reported as a loop nor an error.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

from app.ingest import IngestError, NoLoopColumns, ReadResult, parse_mapping, read_loops
from engine.types import Loop

if TYPE_CHECKING:  # imported where a pool is made: one file's command needs neither (~50 ms of its start)
    from concurrent.futures import Executor, ProcessPoolExecutor

__all__ = ["run", "analyse_loop", "failed_report", "jsonable"]

#: Keys the CLI leaves out of each report (plot data belongs to the dashboard).
_DASHBOARD_ONLY = ("plots",)


@contextlib.contextmanager
def _numpy_without_dev_tools() -> Iterator[None]:
    """numpy's f2py, testing and ctypeslib left out of ``dir(numpy)`` and ``numpy.__all__`` meanwhile.

    scipy's vendored array-API namespace copies every name of numpy (``import *`` and
    ``dir``), which imports the Fortran wrapper generator and the test tools numpy loads
    lazily: about 80 ms of a command's start for modules no analysis uses. The namespace
    then lacks those three names; an explicit ``import numpy.testing`` works as ever.
    """
    import numpy

    skip = {"f2py", "testing", "ctypeslib"} - set(vars(numpy))  # lazy ones not yet imported
    names, listing = getattr(numpy, "__all__", None), vars(numpy).get("__dir__")
    if not skip or names is None or listing is None:  # pragma: no cover - another numpy
        yield
        return
    numpy.__all__ = [n for n in names if n not in skip]
    numpy.__dir__ = lambda: [n for n in listing() if n not in skip]
    try:
        yield
    finally:
        numpy.__all__, numpy.__dir__ = names, listing


def _skip_scipy_doc_notes() -> None:
    """Leave scipy's docstrings as written: saves about half of ``import scipy.signal``
    (and the numpy tools of :func:`_numpy_without_dev_tools`).

    scipy 1.16+ parses and rewrites, at import, the docstring of every function its
    ``xp_capabilities``, ``axis_nan_policy``, ``_apply_over_batch`` and deprecation
    decorators wrap and of its new distribution classes (about 800 when engine.diagnose imported scipy.signal,
    which pulls in scipy.stats; the engine now imports neither, but scipy.optimize, scipy.interpolate and
    scipy.linalg still carry such decorators), and fills the docstring templates of
    every distribution (``doccer.docformat``), only to add notes and parameters for the
    HTML docs; a short-lived command pays that at each start. Here the parser is a
    stand-in that keeps each docstring as written and the filling is skipped: ``help()``
    in this process lacks those notes (and shows the templates' placeholders); nothing
    else changes. Must run before scipy.fft is imported (engine.oscillation imports it);
    without those scipy internals, nothing happens.
    """
    try:
        with _numpy_without_dev_tools():
            from scipy._lib import _array_api, _docscrape, _util, deprecation, doccer
    except ImportError:  # pragma: no cover - a scipy without them
        return

    class _AsWritten(dict[str, list[Any]]):
        """What the decorators use of ``FunctionDoc``: sections to append to, the text unchanged."""

        def __init__(self, f: Any, *args: Any, **kwargs: Any) -> None:
            super().__init__()
            self._doc = getattr(f, "__doc__", None) or ""

        def __missing__(self, key: str) -> list[Any]:
            return self.setdefault(key, [])  # appended to, never printed

        def __str__(self) -> str:
            return "\n" + self._doc  # the caller drops the first line (a signature)

    # the modules imported so far hold their own reference; later importers take _docscrape's
    for mod in (_docscrape, _array_api, _util, deprecation):
        if hasattr(mod, "FunctionDoc"):
            mod.FunctionDoc = _AsWritten
    if hasattr(_docscrape, "ClassDoc"):  # the new distributions' docs (scipy.stats)
        _docscrape.ClassDoc = _AsWritten

    def _as_written(docstring: str, docdict: Any = None) -> str:
        return docstring

    if hasattr(doccer, "docformat"):
        doccer.docformat = _as_written


_skip_scipy_doc_notes()


def _log(msg: str) -> None:
    print(f"loopscope: {msg}", file=sys.stderr, flush=True)


def jsonable(x: Any) -> Any:
    """Plain JSON types from a report: numpy scalars and arrays, tuples; NaN and inf -> None."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return x
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    tolist = getattr(x, "tolist", None)  # numpy scalars and arrays
    if callable(tolist):
        return jsonable(tolist())
    if isinstance(x, (set, frozenset)):
        return [jsonable(v) for v in sorted(x, key=str)]
    return str(x)


def failed_report(loop: str, reason: str, *, file: str | None = None, n: int = 0, ts: float | None = None,
                  warnings: Iterable[str] = ()) -> dict[str, Any]:
    """The CONTRACT section 3 report of a loop that could not be read or analysed.

    Every stable key is present (null where nothing is known), the verdict is
    ``inconclusive`` and the reason is the last data-quality warning.
    """
    rep: dict[str, Any] = {
        "loop": loop,
        "n": int(n),
        "ts": ts,
        "verdict": "inconclusive",
        "cause": "unknown",
        "data_quality": {"warnings": [*warnings, reason]},
        "oscillation": {"detected": None, "period": None, "swing_period": None},
        "nonlinearity": {"ngi": None, "nli": None, "nonlinear": None},
        "yamashita": {"rho1": None, "rho3": None, "pair": None},
        "quantification": {"S_ellipse": None, "S_cluster": None, "S": None, "J": None},
        "compensation": {
            "backlash_inverse": {"d_plus": None, "d_minus": None},
            "knocker": {"a": None, "tau": None, "hk": None},
            "predicted": {},
        },
        "model_check": {
            "baseline": {"model": None, "nrmse": None},
            "findings": [],
            "final": {"model": None, "nrmse": None},
        },
    }
    if file is not None:
        rep["file"] = file
    return rep


def analyse_loop(loop: Loop, file: str | None = None) -> dict[str, Any]:
    """One loop's JSON-ready report; never raises (a failure gives an inconclusive report)."""
    try:
        from app.report import report_from_diagnosis
        from engine.diagnose import diagnose

        rep = dict(report_from_diagnosis(diagnose(loop)))
    except Exception as exc:  # one loop's failure must not lose the others
        print(f"loopscope: loop {loop.name!r}: analysis failed:\n{traceback.format_exc()}", file=sys.stderr)
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        rep = failed_report(loop.name, f"analysis failed ({type(exc).__name__}: {msg}); the loop was not judged",
                            file=file, n=loop.n, ts=loop.ts, warnings=loop.notes)
    for key in _DASHBOARD_ONLY:
        rep.pop(key, None)
    if file is not None:
        rep.setdefault("file", file)
    return jsonable(rep)


def _read(path: str, mapping: dict[str, Any] | None, ts: float | None,
          loop_type: str | None) -> tuple[ReadResult | None, str | None, bool]:
    """(result, error, no loop columns at all) of one file."""
    try:
        return read_loops(path, mapping=mapping, ts=ts, loop_type=loop_type), None, False
    except NoLoopColumns as exc:
        return None, str(exc), True
    except IngestError as exc:
        return None, str(exc), False
    except Exception as exc:  # a reader bug must not kill the run either
        return None, f"file {os.path.basename(path)!r}: could not be read ({type(exc).__name__}: {exc})", False


def _warm_engine() -> None:
    """Import the engine and load its numba kernels here, by analysing the smallest bundled example."""
    example = os.path.join(os.path.dirname(__file__), "examples", "SIM_STICKY_FC101.csv")
    for lp in read_loops(example).loops:
        analyse_loop(lp)


def _pool(jobs: int) -> ProcessPoolExecutor:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    if sys.platform.startswith("linux"):
        # Workers fork from this process once it has imported the engine and loaded its
        # kernels (numba's first-use set-up and cache loads, the larger part of a worker's
        # start), so each starts ready; they are this process's children, so their CPU
        # time shows in its rusage. (This process runs no threads of its own yet.)
        _warm_engine()
        ctx = mp.get_context("fork")
    else:  # pragma: no cover - macOS, Windows: fork is unsafe or absent there
        ctx = mp.get_context("spawn")
    return ProcessPoolExecutor(max_workers=jobs, mp_context=ctx)


def _map(ex: Executor | None, fn: Callable[..., Any], args: Sequence[tuple[Any, ...]],
         done: Callable[[int, Any], None], lost: Callable[[int, BaseException], Any]) -> list[Any]:
    """Apply fn to each argument tuple (in ex, or inline), calling done(i, result) as results arrive.

    A task whose worker died (killed, out of memory) gets ``lost(i, exc)`` as its result.
    """
    out: list[Any] = [None] * len(args)
    if ex is None:
        for i, a in enumerate(args):
            out[i] = fn(*a)
            done(i, out[i])
        return out
    from concurrent.futures import as_completed

    futs = {ex.submit(fn, *a): i for i, a in enumerate(args)}
    for fut in as_completed(futs):
        i = futs[fut]
        try:
            out[i] = fut.result()
        except Exception as exc:  # BrokenProcessPool and friends: keep the slot, say why
            out[i] = lost(i, exc)
        done(i, out[i])
    return out


def _fmt(x: Any, spec: str = ".3g") -> str:
    return "-" if x is None else format(x, spec) if isinstance(x, (int, float)) else str(x)


def _table(reports: list[dict[str, Any]]) -> str:
    rows = [("loop", "n", "ts", "verdict", "cause", "S", "period", "warnings")]
    for r in reports:
        q = r.get("quantification") or {}
        o = r.get("oscillation") or {}
        w = (r.get("data_quality") or {}).get("warnings") or []
        rows.append((str(r.get("loop")), _fmt(r.get("n"), "d"), _fmt(r.get("ts")), str(r.get("verdict")),
                     str(r.get("cause")), _fmt(q.get("S")), _fmt(o.get("period")), str(len(w))))
    widths = [max(len(row[k]) for row in rows) for k in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(wd) for c, wd in zip(row, widths, strict=True)).rstrip() for row in rows]
    for r in reports:
        for w in (r.get("data_quality") or {}).get("warnings") or []:
            lines.append(f"  {r.get('loop')}: {w}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``loopscope analyze``; returns the exit status (0 all read, 2 some input unusable)."""
    files: list[str] = list(args.files)
    t_start = time.perf_counter()
    try:
        mapping = parse_mapping(getattr(args, "mapping", None))
    except IngestError as exc:
        _log(f"--map: {exc}")
        return 2
    ts = getattr(args, "ts", None)
    if ts is not None and not (math.isfinite(ts) and ts > 0):
        _log(f"--ts must be a positive number of seconds, got {ts}")
        return 2
    loop_type = getattr(args, "loop_type", None)
    jobs = getattr(args, "jobs", None) or os.cpu_count() or 1
    if jobs < 1:
        _log(f"--jobs must be >= 1, got {jobs}")
        return 2
    status = 0
    ex: ProcessPoolExecutor | None = None
    try:
        if len(files) > 1 and jobs > 1:
            ex = _pool(jobs)
        n_files = len(files)

        n_read = [0]

        def read_done(i: int, res: tuple[ReadResult | None, str | None, bool]) -> None:
            n_read[0] += 1
            if n_files > 1:
                _log(f"read [{n_read[0]}/{n_files}] {files[i]}")

        def read_lost(i: int, exc: BaseException) -> tuple[None, str, bool]:
            return None, (f"file {os.path.basename(files[i])!r}: the reading process died "
                          f"({type(exc).__name__}); is the file too large for the memory?"), False

        read = _map(ex, _read, [(f, mapping, ts, loop_type) for f in files], read_done, read_lost)
        # the plan: one slot per loop, file order then loop order; failures fill their slot directly
        slots: list[dict[str, Any] | None] = []
        todo: list[tuple[int, Loop, str]] = []
        skipped = 0
        for path, (res, err, not_loops) in zip(files, read, strict=True):
            label = os.path.basename(path)
            if res is None and not_loops and n_files > 1:
                # not loop data (a labels or notes file matched by the glob): a note, not a loop
                skipped += 1
                _log(f"skipped {path}: no loop columns (no PV/OP or <TAG>.PV/<TAG>.OP), not loop data")
                continue
            if res is None:
                status = 2
                _log(str(err))
                stem = os.path.splitext(label)[0] or label
                slots.append(jsonable(failed_report(stem, str(err), file=path)))
                continue
            for e in res.errors:
                status = 2
                _log(f"file {e.file!r}: {e.message}")  # the message names the loop
                slots.append(jsonable(failed_report(e.loop, e.message, file=path, warnings=res.notes)))
            for lp in res.loops:
                todo.append((len(slots), lp, path))
                slots.append(None)
        if skipped == n_files:
            status = 2  # nothing but non-loop files: no input was usable
        n_loops = len(todo)
        if n_loops > 1 and jobs > 1:
            if ex is None:
                ex = _pool(min(jobs, n_loops))
        elif ex is not None:
            ex.shutdown()
            ex = None

        finished = [0]

        def loop_done(k: int, rep: dict[str, Any]) -> None:
            finished[0] += 1
            _log(f"[{finished[0]}/{n_loops}] {todo[k][2]}: {rep.get('loop')} -> {rep.get('verdict')}")

        def loop_lost(k: int, exc: BaseException) -> dict[str, Any]:
            _, lp, path = todo[k]
            return jsonable(failed_report(lp.name, f"the analysis process died ({type(exc).__name__}); the loop "
                                          "was not judged", file=path, n=lp.n, ts=lp.ts, warnings=lp.notes))

        reports = _map(ex, analyse_loop, [(lp, path) for _, lp, path in todo], loop_done, loop_lost)
        for (slot, _, _), rep in zip(todo, reports, strict=True):
            slots[slot] = rep
    finally:
        if ex is not None:
            ex.shutdown()
    final = [s for s in slots if s is not None]
    if getattr(args, "json", False):
        sys.stdout.write(json.dumps({"loops": final}, allow_nan=False))
        sys.stdout.write("\n")
    else:
        print(_table(final))
    sys.stdout.flush()
    _log(f"{len(final)} loops from {len(files)} files in {time.perf_counter() - t_start:.1f} s")
    return status
