"""Reading plant data into :class:`engine.types.Loop` (CONTRACT section 2).

The only module that parses CSV or historian JSON. Everything a plant export
can get wrong is handled here, once, so that the engine sees uniform, finite
or NaN, time-gridded series:

* wide CSV, one loop per file: a time column (``t`` seconds, or ``timestamp``
  as ISO 8601, PI style ``dd-MMM-yyyy HH:mm:ss.fff`` or Excel serial days)
  and ``sp``, ``pv``, ``op``, ``mv`` | ``pos`` matched case-insensitively;
* wide CSV with several loops: ``<TAG>.SP|PV|OP|POS`` (``<TAG>.MV`` is read as
  the valve position; map it with ``--map`` where MV means the output);
* long historian exports ``timestamp,tag,value[,quality]``, read in chunks;
* an explicit mapping of roles to columns (or tags) that overrides defaults;
* PI Web API ``streamsets/recorded`` responses, and rows appended to a loop.

Non-numeric states (``I/O Timeout``, ``Bad``, ...), blanks, infinities and
bad-quality values become NaN (gaps); unsorted or duplicate time stamps are
sorted and merged; irregular sampling is resampled to a uniform grid. Each such
repair leaves a sentence in ``Loop.notes`` which the data-quality report shows.
"""

from __future__ import annotations

import codecs
import csv
import io
import json
import os
import re
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from app.settings import DEFAULT_MAX_INTERP_GAP_S, DEFAULT_MAX_LOOP_SAMPLES, DEFAULT_MAX_PI_STREAMS
from engine.errors import InputError
from engine.types import LOOP_TYPES, MIN_SAMPLES, IngestFlags, Loop

if TYPE_CHECKING:
    import pandas as pd
else:

    class _LazyPandas:
        """pandas, imported at first use: a plain numeric file (:func:`_numeric_table`) never
        needs it, and its import is about a third of a second of every command's start."""

        def __getattr__(self, attr: str) -> Any:
            import pandas

            globals()["pd"] = pandas  # later uses go straight to the module
            return getattr(pandas, attr)

    pd = _LazyPandas()

__all__ = [
    "IngestError",
    "NoLoopColumns",
    "TooManySamples",
    "UploadTooLarge",
    "LoopReadError",
    "ReadResult",
    "RowBatch",
    "read_loops",
    "read_rows",
    "read_pi_webapi",
    "append_rows",
    "loop_from_series",
    "loop_type_from_tag",
    "parse_mapping",
    "check_loop_name",
]

#: Signal roles of a loop, in report order.
ROLES = ("sp", "pv", "op", "mv")
_ROLE_ALIASES = {"sp": "sp", "pv": "pv", "op": "op", "mv": "mv", "pos": "mv"}
_TIME_ROLES = ("t", "time", "timestamp")
_TIME_NAMES = {"t", "time", "timestamp", "datetime", "date", "date_time", "date time",
               "time_stamp", "time stamp", "date/time", "zeit"}
#: Time column names in order of preference ('date' and 'time' may come as a pair).
_TIME_PRIORITY = ("t", "timestamp", "datetime", "date_time", "date time", "time_stamp", "time stamp", "date/time",
                  "time", "zeit", "date")
_TAG_NAMES = {"tag", "tagname", "tag_name", "tag name", "point", "pointname"}
_VALUE_NAMES = {"value", "val"}
_QUALITY_NAMES = {"quality", "status", "qualitaet"}
_TAGGED = re.compile(r"^(?P<tag>.+)\.(?P<role>sp|pv|op|mv|pos)$", re.IGNORECASE)
_GOOD_QUALITY = {"good", "g", "ok", "true", "valid", "normal", "gut", ""}

#: Header line longer than this is not a CSV header.
MAX_HEADER_BYTES = 4 * 1024 * 1024
#: Rows per chunk when reading; bounds memory on 200 MB files.
CHUNK_ROWS = 100_000
#: Tolerance on the spacing of regular samples (fraction of ts).
_REGULAR_TOL = 0.05
#: In wide files a time step longer than this many ts is a gap, not filled.
_WIDE_MAX_GAP = 3.0
#: Largest file read whole by numpy (:func:`_numeric_table`); larger ones go through the
#: chunked reader, which bounds memory.
MAX_NUMERIC_TABLE_BYTES = 32 * 1024 * 1024


class IngestError(ValueError):
    """A file is wholly unusable; the message names the file, the fault and the fix."""


class NoLoopColumns(IngestError):
    """A file without a single loop column (no PV/OP/SP/MV, no <TAG>.PV...): not loop data at
    all (a labels or notes file beside the loops), which a multi-file run skips."""


class TooManySamples(InputError):
    """A loop's grid would hold more samples than allowed (``n`` of them); nothing was built."""

    def __init__(self, message: str, n: int) -> None:
        super().__init__(message)
        self.n = n


class UploadTooLarge(IngestError):
    """A file's loops together need more samples than the caller allows (checked before gridding)."""

    def __init__(self, message: str, n: int) -> None:
        super().__init__(message)
        self.n = n


@dataclass(frozen=True)
class _Limits:
    """What one read may create: samples per loop, samples over all loops of the file, and the
    longest step bridged by interpolation (settings max_loop_samples, max_upload_samples,
    max_interp_gap_s)."""

    max_samples: int = DEFAULT_MAX_LOOP_SAMPLES
    max_total_samples: int | None = None
    max_gap_s: float = DEFAULT_MAX_INTERP_GAP_S

    def check_total(self, label: str, n: int) -> None:
        if self.max_total_samples is not None and n > self.max_total_samples:
            raise UploadTooLarge(f"file {label!r}: its loops would hold {n} samples, over the limit of "
                                 f"{self.max_total_samples} samples for this upload (LOOPSCOPE_MAX_UPLOAD_SAMPLES); "
                                 "export a shorter time range or fewer loops per file", n)


@dataclass(frozen=True)
class LoopReadError:
    """One loop of a readable file that could not be built.

    Attributes
    ----------
    file : str
        File name as given (or ``"<upload>"``).
    loop : str
        Loop tag or file stem.
    message : str
        What is wrong and what to do.
    """

    file: str
    loop: str
    message: str


@dataclass(frozen=True)
class ReadResult:
    """What :func:`read_loops` found in one file.

    Attributes
    ----------
    loops : list of Loop
        Every loop that could be built, in column order.
    errors : list of LoopReadError
        Loops found but unusable (each with the reason).
    notes : tuple of str
        Remarks on the file's format (encoding, delimiter, decimal comma, ...)
        followed by those on its data. Only the data remarks (repaired values,
        resampling, empty SP, ...) are copied into each loop's ``notes``, which
        the report shows as data-quality warnings.
    """

    loops: list[Loop]
    errors: list[LoopReadError]
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class RowBatch:
    """Raw time-value series of one loop, as parsed, before gridding.

    Attributes
    ----------
    loop : str or None
        Tag the rows belong to (None when the rows name no tag).
    series : dict
        role -> (t, values): t in seconds (epoch seconds for calendar time
        stamps), sorted and without duplicates; values float with NaN gaps.
    notes : tuple of str
        Repairs made while parsing.
    """

    loop: str | None
    series: dict[str, tuple[np.ndarray, np.ndarray]]
    notes: tuple[str, ...] = ()


# --------------------------------------------------------------------------- sniffing


@dataclass(frozen=True)
class _Dialect:
    encoding: str
    sep: str
    decimal: str
    skiprows: int  # lines before the header
    header: list[str]
    sample: list[list[str]]  # first data rows, split
    notes: tuple[str, ...]


def _label(src: Any) -> str:
    if isinstance(src, (str, os.PathLike)):
        return os.path.basename(os.fspath(src))
    return os.path.basename(str(getattr(src, "name", "<upload>")))


def _stem(label: str) -> str:
    stem = Path(label).stem
    return stem or "loop"


def _head_bytes(src: Any, limit: int) -> bytes:
    if isinstance(src, (str, os.PathLike)):
        try:
            with open(src, "rb") as fh:
                return fh.read(limit)
        except OSError as exc:
            raise IngestError(f"file {_label(src)!r}: cannot be opened ({exc.strerror}); check the path") from None
    pos = src.tell() if hasattr(src, "tell") else None
    data = src.read(limit)
    if pos is not None:
        src.seek(pos)
    if isinstance(data, str):
        return data.encode("utf-8")
    return bytes(data)


def _split_lines(text: str) -> list[str]:
    return text.splitlines()


def _sniff(src: Any, label: str) -> _Dialect:
    head = _head_bytes(src, MAX_HEADER_BYTES + 1)
    notes: list[str] = []
    if not head.strip():
        raise IngestError(f"file {label!r}: the file is empty; export the loop's data with a header row "
                          "(t or timestamp, sp, pv, op)")
    if head.startswith(codecs.BOM_UTF8):
        encoding, text = "utf-8-sig", head[3:].decode("utf-8", errors="replace")
        notes.append("the file starts with a UTF-8 byte-order mark (ignored)")
    elif head.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        encoding = "utf-16"
        text = codecs.getincrementaldecoder("utf-16")(errors="replace").decode(head, final=False)
        notes.append("the file is UTF-16 encoded")
    else:
        sample = head[:65536]
        ctrl = sum(sample.count(bytes([c])) for c in (*range(0, 9), 11, 12, *range(14, 32), 127))
        if b"\x00" in sample or ctrl > 0.01 * len(sample):
            raise IngestError(f"file {label!r}: this is binary data, not a text CSV; export the historian "
                              "data as CSV (comma, semicolon or tab separated)")
        try:
            text = codecs.getincrementaldecoder("utf-8")().decode(head, final=False)
            encoding = "utf-8"
        except UnicodeDecodeError:
            encoding, text = "latin-1", head.decode("latin-1")
            notes.append("the file is not UTF-8; read as Latin-1")
    lines = _split_lines(text)
    if len(head) > MAX_HEADER_BYTES and len(lines) <= 1:
        raise IngestError(f"file {label!r}: no line break in the first {MAX_HEADER_BYTES // 2**20} MiB; "
                          "this is not a CSV file with a header row and one row per sample")
    skip = 0
    while skip < len(lines) and (not lines[skip].strip() or lines[skip].lstrip().startswith("#")):
        skip += 1
    if skip >= len(lines):
        raise IngestError(f"file {label!r}: the file holds no header row; export the loop's data with a header "
                          "row (t or timestamp, sp, pv, op)")
    # title lines above the header (report name, export date) have no delimiter at all
    titles = 0
    while skip + titles < min(len(lines) - 1, 10) and not any(c in lines[skip + titles] for c in ",;\t|"):
        titles += 1
    cand = lines[skip + titles] if skip + titles < len(lines) else ""
    if titles and any(c in cand for c in ",;\t|") and re.search(r"[A-Za-z]", cand):
        skip += titles
        notes.append(f"{titles} title line{'s' if titles > 1 else ''} above the header skipped")
    body = [ln for ln in lines[skip + 1: skip + 21] if ln.strip()]
    if len(head) > MAX_HEADER_BYTES and body:
        body = body[:-1]  # the last line read may be cut
    try:
        return _sniff_columns(lines, skip, body, notes, encoding, label)
    except csv.Error as exc:  # e.g. a field over csv.field_size_limit() (131,072 characters)
        raise IngestError(f"file {label!r}: the header or first rows cannot be split into columns ({exc}); "
                          "this is not a CSV export with one header row (t or timestamp, sp, pv, op)") from None


def _sniff_columns(lines: list[str], skip: int, body: list[str], notes: list[str], encoding: str,
                   label: str) -> _Dialect:
    """The delimiter, header and decimal mark of the header line ``lines[skip]`` and the ``body`` rows."""
    best: tuple[float, str] | None = None
    for sep in (",", ";", "\t", "|"):
        hdr = next(csv.reader([lines[skip]], delimiter=sep))
        if len(hdr) < 2:
            continue
        rows = list(csv.reader(body, delimiter=sep))
        agree = sum(len(r) == len(hdr) for r in rows) / len(rows) if rows else 1.0
        score = agree * 1000 + min(len(hdr), 999)
        if best is None or score > best[0]:
            best = (score, sep)
    if best is None:
        raise IngestError(f"file {label!r}: the header {lines[skip][:80]!r} has a single column; separate "
                          "columns with a comma, semicolon or tab")
    sep = best[1]
    header = [h.strip().strip('"').strip() for h in next(csv.reader([lines[skip]], delimiter=sep))]
    sample = list(csv.reader(body, delimiter=sep))
    decimal = "."
    if sep != ",":
        cells = [c.strip() for r in sample for c in r]
        comma = sum(bool(re.fullmatch(r"[-+]?\d+,\d+([eE][-+]?\d+)?", c)) for c in cells)
        dot = sum(bool(re.fullmatch(r"[-+]?\d*\.\d+([eE][-+]?\d+)?", c)) for c in cells)
        if comma > dot:
            decimal = ","
            notes.append("numbers use decimal commas")
    if sep != ",":
        notes.append({";": "columns are separated by semicolons", "\t": "columns are separated by tabs",
                      "|": "columns are separated by '|'"}[sep])
    return _Dialect(encoding, sep, decimal, skip, header, sample, tuple(notes))


# --------------------------------------------------------------------------- values


class _Tally:
    """Counts of repaired values per column over all chunks, with a few examples."""

    def __init__(self) -> None:
        self.text: dict[str, tuple[int, list[str]]] = {}
        self.inf: dict[str, int] = {}

    def notes(self) -> list[str]:
        out = []
        for what, (n, ex) in self.text.items():
            out.append(f"{what}: {n} values are not numbers ({', '.join(ex)}); treated as missing")
        for what, n in self.inf.items():
            out.append(f"{what}: {n} infinite values; treated as missing")
        return out


def _to_float(col: pd.Series | np.ndarray, what: str, tally: _Tally, decimal: str = ".") -> np.ndarray:
    """Numbers from a column; states, blanks and +-inf become NaN (counted in tally)."""
    if isinstance(col, np.ndarray):  # a column of :func:`_numeric_table`: floats already
        values = np.array(col, dtype=float)
    elif pd.api.types.is_bool_dtype(col.dtype):
        values = np.array(col.to_numpy(dtype=float))
    elif pd.api.types.is_numeric_dtype(col.dtype):
        values = np.array(col.to_numpy(dtype=float, na_value=np.nan))
    else:
        # a text column (states among the numbers): the C parser left decimal commas alone
        num = pd.to_numeric(col.str.replace(",", ".", regex=False) if decimal == "," else col, errors="coerce")
        values = np.array(num.to_numpy(dtype=float, na_value=np.nan))
        text = col[num.isna() & col.notna()]
        if len(text):
            text = text.astype(str).str.strip()
            text = text[text != ""]
        if len(text):
            n, ex = tally.text.get(what, (0, []))
            for v in pd.unique(text)[:3]:
                if len(ex) < 3 and repr(v) not in ex:
                    ex.append(repr(v))
            tally.text[what] = (n + len(text), ex)
    bad = np.isinf(values)
    if bad.any():
        tally.inf[what] = tally.inf.get(what, 0) + int(bad.sum())
        values[bad] = np.nan
    return values


_PI_RE = re.compile(r"^\d{1,2}-[A-Za-z]{3}-\d{2,4}\s+\d{1,2}:\d{2}(:\d{2}(\.\d+)?)?$")


_DOT_RE = re.compile(r"^\d{1,2}\.\d{1,2}\.\d{4}(\s+\d{1,2}:\d{2}(:\d{2}(\.\d+)?)?)?$")
_FAMILIES = (
    (_PI_RE, "PI (dd-MMM-yyyy HH:mm:ss.fff)",
     ("%d-%b-%Y %H:%M:%S.%f", "%d-%b-%Y %H:%M:%S", "%d-%b-%Y %H:%M", "%d-%b-%y %H:%M:%S.%f", "%d-%b-%y %H:%M:%S")),
    # dotted dates are day first wherever they are used
    (_DOT_RE, "dd.mm.yyyy HH:mm:ss", ("%d.%m.%Y %H:%M:%S.%f", "%d.%m.%Y %H:%M:%S", "%d.%m.%Y %H:%M", "%d.%m.%Y")),
)


def _seconds(text: pd.Series, **kw: Any) -> np.ndarray:
    """Epoch seconds of the stamps pandas can parse with ``kw``; NaN elsewhere (never raises)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # 'could not infer format' for free-form dates
            dt = pd.to_datetime(text, errors="coerce", **kw)
            if dt.dt.tz is None:
                dt = dt.dt.tz_localize("UTC")
            epoch = pd.Timestamp(0, tz="UTC")
            return np.array(((dt - epoch) / pd.Timedelta(seconds=1)).to_numpy(dtype=float, na_value=np.nan))
    except (ValueError, TypeError, OverflowError, pd.errors.OutOfBoundsDatetime):
        return np.full(len(text), np.nan)  # years out of range and the like: unreadable stamps


def _datetime_seconds(text: pd.Series) -> tuple[np.ndarray, str]:
    """Epoch seconds from time-stamp strings, and the format recognised."""
    if text.isna().any():  # blanks must stay strings: pattern tests below expect str
        text = text.astype(object).where(text.notna(), "")
    text = text.astype(str).str.strip()
    probe = text[text != ""].head(50)
    for regex, family, formats in _FAMILIES:
        if len(probe) and probe.map(lambda s, r=regex: bool(r.match(s))).mean() > 0.5:
            out = np.full(len(text), np.nan)
            for fmt in formats:
                todo = np.isnan(out)
                if not todo.any():
                    break
                out[todo] = _seconds(text[todo], format=fmt)
            return out, family
    secs = _seconds(text, format="ISO8601", utc=True)
    if np.isfinite(secs).sum() >= 0.5 * max(1, (text != "").sum()):
        return secs, "ISO 8601"
    return _seconds(text, format="mixed", utc=True), "free-form date"


class _TimeParser:
    """Turns a time column, chunk by chunk, into seconds (one format per file)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.kind: str | None = None
        self.bad = 0
        self.bad_examples: list[str] = []

    def __call__(self, col: pd.Series | np.ndarray) -> np.ndarray:
        if isinstance(col, np.ndarray):  # a column of :func:`_numeric_table`: finite floats
            t = np.array(col, dtype=float)
        elif pd.api.types.is_numeric_dtype(col.dtype) and not pd.api.types.is_bool_dtype(col.dtype):
            t = np.array(col.to_numpy(dtype=float, na_value=np.nan))
        else:
            if self.kind is None:
                # decide the format once, on a sample: numbers (seconds, Excel days) or dates
                probe = col.dropna().head(200)
                numeric = pd.to_numeric(probe, errors="coerce").notna().mean() >= 0.9 if len(probe) else False
                if not numeric:
                    t, fmt = _datetime_seconds(col)
                    self.kind = fmt
                    self._count_bad(col, t)
                    return t
            elif self.kind not in ("seconds", "excel", "epoch ms"):
                t, _ = _datetime_seconds(col)
                self._count_bad(col, t)
                return t
            t = np.array(pd.to_numeric(col, errors="coerce").to_numpy(dtype=float, na_value=np.nan))
        if self.kind is None:
            finite = t[np.isfinite(t)]
            self.kind = "seconds"
            if finite.size:
                med = float(np.median(finite))
                steps = np.diff(finite[:1000])
                if (self.name.lower() != "t" and 1e4 <= med <= 1e5
                        and (steps.size == 0 or np.median(np.abs(steps)) < 0.01)):
                    self.kind = "excel"
                elif med > 1e11:
                    # Unix milliseconds (a t column of seconds would span 3000 years): the upload
                    # reads them as the append path does, and says so
                    self.kind = "epoch ms"
        if self.kind == "excel":
            t = (t - 25569.0) * 86400.0  # Excel day 25569 is 1970-01-01
        elif self.kind == "epoch ms":
            t = t / 1000.0
        self._count_bad(col, t)
        return t

    def _count_bad(self, col: pd.Series, t: np.ndarray) -> None:
        bad = ~np.isfinite(t)
        if bad.any():
            raw = col[bad]
            raw = raw[raw.notna()].astype(str).str.strip()
            raw = raw[raw != ""]
            self.bad += int(bad.sum())
            if len(self.bad_examples) < 3:
                self.bad_examples.extend(repr(v) for v in pd.unique(raw)[: 3 - len(self.bad_examples)])

    def notes(self) -> list[str]:
        out = []
        if self.kind == "excel":
            out.append(f"time column {self.name!r} read as Excel serial days")
        elif self.kind == "epoch ms":
            out.append(f"time column {self.name!r} read as Unix milliseconds (values over 1e11, "
                       "epoch-ms magnitudes): divided by 1000 to seconds; send seconds or ISO 8601 stamps to avoid this")
        if self.bad:
            ex = f" ({', '.join(self.bad_examples)})" if self.bad_examples else " (blank)"
            out.append(f"{self.bad} rows with an unreadable time stamp{ex} were dropped")
        return out


# --------------------------------------------------------------------------- series -> Loop


def _merge_times(t: np.ndarray, v: np.ndarray, what: str, notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Sorted, unique time stamps; duplicates averaged (NaN ignored)."""
    keep = np.isfinite(t)
    if not keep.all():
        t, v = t[keep], v[keep]
    steps = np.diff(t)
    if t.size > 1 and np.any(steps < 0):
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        notes.append(f"{what}: time stamps were not in order; sorted")
        steps = np.diff(t)
    if t.size > 1 and np.any(steps == 0):
        uniq, inv = np.unique(t, return_inverse=True)
        good = np.isfinite(v)
        sums = np.bincount(inv, weights=np.where(good, v, 0.0), minlength=uniq.size)
        cnt = np.bincount(inv, weights=good.astype(float), minlength=uniq.size)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.where(cnt > 0, sums / np.maximum(cnt, 1), np.nan)
        notes.append(f"{what}: {t.size - uniq.size} duplicate time stamps; their values were averaged")
        t = uniq
    return t, v


def _resample(t: np.ndarray, v: np.ndarray, grid: np.ndarray, max_gap: float) -> np.ndarray:
    """Linear interpolation onto grid; NaN where a neighbour is NaN, outside, or across long gaps."""
    out = np.full(grid.shape, np.nan)
    if t.size == 0:
        return out
    i = np.searchsorted(t, grid, side="right") - 1
    inside = (i >= 0) & (grid <= t[-1])
    i = np.clip(i, 0, t.size - 1)
    j = np.minimum(i + 1, t.size - 1)
    span = t[j] - t[i]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(span > 0, (grid - t[i]) / np.where(span > 0, span, 1.0), 0.0)
    exact = w <= 1e-9
    val = np.where(exact, v[i], v[i] + w * (v[j] - v[i]))
    val[~exact & (span > max_gap)] = np.nan
    out[inside] = val[inside]
    return out


def _grid_of(times: np.ndarray, ts: float | None) -> tuple[float, int]:
    """Sampling time (the median step unless given) and length of the uniform grid over sorted
    unique ``times``: the one computation of a loop's grid size (checked before it is built)."""
    steps = np.diff(times)
    if ts is None:
        ts = _nice_ts(float(np.median(steps))) if steps.size else 1.0
    n = int(np.floor((float(times[-1]) - float(times[0])) / ts + 1e-9)) + 1 if times.size else 0
    return ts, n


def _nice_ts(ts: float) -> float:
    """Round a median spacing to 6 significant digits (jittered clocks)."""
    if not np.isfinite(ts) or ts <= 0:
        return 1.0
    return float(f"{ts:.6g}")


def loop_from_series(
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    name: str,
    ts: float | None = None,
    loop_type: str | None = "other",
    notes: Iterable[str] = (),
    max_gap: float | None = None,
    max_gap_s: float | None = DEFAULT_MAX_INTERP_GAP_S,
    max_samples: int | None = DEFAULT_MAX_LOOP_SAMPLES,
) -> Loop:
    """Grid per-role time-value series into a :class:`Loop`.

    Parameters
    ----------
    series : mapping
        role ('sp', 'pv', 'op', 'mv') -> (t seconds, values). Each sorted or
        not, with or without duplicates; NaN values are gaps.
    name : str
        Loop tag.
    ts : float, optional
        Sampling time of the grid. Default: the median spacing of all time
        stamps (union over roles).
    loop_type : str or None
        One of :data:`engine.types.LOOP_TYPES`; None reads it from an ISA-5.1
        tag (:func:`loop_type_from_tag`), else 'other'.
    notes : iterable of str
        Remarks carried into ``Loop.notes``.
    max_gap : float, optional
        Steps longer than this many sampling times are left as gaps instead
        of being interpolated. Default: no limit in samples (compressed archives
        store long straight segments as two points).
    max_gap_s : float, optional
        Steps longer than this many seconds are always left as gaps (NaN), never
        interpolated (default 8 h, ``LOOPSCOPE_MAX_INTERP_GAP_S``); None: no limit.
    max_samples : int, optional
        Most samples the loop's grid may hold (``LOOPSCOPE_MAX_LOOP_SAMPLES``);
        checked before the grid is built. None: no limit.

    Returns
    -------
    Loop

    Raises
    ------
    engine.errors.InputError
        No PV or OP, or too few samples; :class:`TooManySamples` when the grid
        would hold more than ``max_samples``.
    """
    check_loop_name(name)
    out_notes = list(notes)
    if loop_type is None:
        loop_type, tag_note = loop_type_from_tag(name)
        if tag_note:
            out_notes.append(tag_note)
    merged: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    per_role: list[list[str]] = []
    for role, (t, v) in series.items():
        role_notes: list[str] = []
        merged[role] = _merge_times(np.asarray(t, float), np.asarray(v, float), role, role_notes)
        per_role.append(role_notes)
    stripped = [[m.split(": ", 1)[1] for m in rn] for rn in per_role]
    if stripped and all(s == stripped[0] for s in stripped):
        out_notes.extend(stripped[0])  # all roles share the rows (wide file): say it once
    else:
        out_notes.extend(m for rn in per_role for m in rn)
    for role in ("pv", "op"):
        if role not in merged or not np.isfinite(merged[role][1]).any():
            raise InputError(f"loop {name!r}: {role} has no numeric values")
    stamps = [merged[r][0] for r in merged]
    if all(a.size == stamps[0].size and np.array_equal(a, stamps[0]) for a in stamps[1:]):
        times = stamps[0]  # wide files: every role on the same rows, no need to sort a union
    else:
        times = np.unique(np.concatenate(stamps))
    if times.size == 0:
        raise InputError(f"loop {name!r}: no samples with a readable time stamp")
    steps = np.diff(times)
    regular = True
    resampled = False  # interpolated from irregular time stamps (IngestFlags)
    ts_given = ts is not None
    ts, n = _grid_of(times, ts)
    if steps.size:
        regular = bool(np.all(np.abs(steps - ts) <= _REGULAR_TOL * ts))
    t0, t1 = float(times[0]), float(times[-1])
    if max_samples is not None and n > max_samples:
        raise TooManySamples(
            f"loop {name!r}: its time stamps span {t1 - t0:.6g} s, {n} samples at ts = {ts:g} s, over the limit "
            f"of {max_samples} samples per loop (LOOPSCOPE_MAX_LOOP_SAMPLES); export a shorter time range or "
            "give a coarser sampling time (--ts, the ts field)", n)
    if regular and all(merged[r][0].size == times.size for r in merged):
        # every role on every (regular) time stamp: keep the samples as they are
        values = {r: merged[r][1] for r in merged}
    else:
        grid = t0 + ts * np.arange(n)
        gap = min(np.inf if max_gap is None else max_gap * ts, np.inf if max_gap_s is None else max_gap_s)
        values = {r: _resample(merged[r][0], merged[r][1], grid, gap) for r in merged}
        if steps.size and float(steps.max()) > gap and (max_gap is None or gap < max_gap * ts):
            out_notes.append(f"steps between time stamps longer than {gap:g} s (the longest {float(steps.max()):g} s) "
                             "are left as gaps, not interpolated (LOOPSCOPE_MAX_INTERP_GAP_S)")
        if not regular:
            lo, hi = float(steps.min()), float(steps.max())
            mult = steps / ts
            if ts_given:
                resampled = True
                out_notes.append(f"time stamps (steps from {lo:g} to {hi:g} s) resampled to the requested grid "
                                 f"of {ts:g} s by linear interpolation")
            elif np.all(np.abs(mult - np.round(mult)) <= _REGULAR_TOL) and max_gap is not None:
                missing = int(np.round(mult).sum() - steps.size)
                out_notes.append(f"{missing} time stamps are missing (longest step {hi:g} s); steps longer than "
                                 f"{max_gap:g} samples are left as gaps")
            else:
                resampled = True
                out_notes.append(f"irregular sampling (steps from {lo:g} to {hi:g} s): resampled to a uniform "
                                 f"grid of {ts:g} s by linear interpolation")
    sp = values.get("sp")
    if sp is not None and not np.isfinite(sp).any():
        out_notes.append("sp is empty: PV is analysed about its mean")
        sp = None
    mv = values.get("mv")
    if mv is not None and not np.isfinite(mv).any():
        out_notes.append("mv (valve position) is empty: ignored")
        mv = None
    if loop_type not in LOOP_TYPES:
        raise InputError(f"loop {name!r}: loop_type must be one of {', '.join(LOOP_TYPES)}, got {loop_type!r}")
    n_pv = int(np.isfinite(values["pv"]).sum())
    n_op = int(np.isfinite(values["op"]).sum())
    if values["pv"].size < MIN_SAMPLES:
        n_have = values["pv"].size
        raise InputError(f"loop {name!r}: only {n_have} sample{'' if n_have == 1 else 's'}; at least "
                         f"{MIN_SAMPLES} are needed (export a longer time range)")
    if min(n_pv, n_op) < MIN_SAMPLES:
        role = "pv" if n_pv < n_op else "op"
        raise InputError(f"loop {name!r}: {role} has only {min(n_pv, n_op)} numeric samples of "
                         f"{values['pv'].size}; at least {MIN_SAMPLES} are needed")
    return Loop(pv=values["pv"], op=values["op"], sp=sp, mv=mv, ts=float(ts), name=name,
                loop_type=loop_type, t0=t0, notes=tuple(dict.fromkeys(out_notes)),
                ingest=IngestFlags(resampled_from_irregular=resampled))


# --------------------------------------------------------------------------- loop names

#: Longest loop name (the database column's width).
MAX_LOOP_NAME = 200
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def check_loop_name(name: str) -> None:
    """Refuse a loop name that no URL can address.

    Any tag text is a loop name (slashes, quotes, markup and non-ASCII included:
    the service encodes it into one path segment), except: an empty name, a
    ``.`` or ``..`` segment between slashes (clients and proxies resolve those
    as directories), control characters (NUL ends strings in C libraries and
    databases) and more than :data:`MAX_LOOP_NAME` characters.

    Raises
    ------
    engine.errors.InputError
        The message names the loop and says how to rename it.
    """
    fix = ("rename the tag in the export, or name the loop with a mapping "
           "'{\"NEWNAME\": {\"pv\": \"<pv column>\", \"op\": \"<op column>\"}}' (CLI --map, API field mapping)")
    shown = repr(name[:60]) + ("..." if len(name) > 60 else "")
    if not name.strip():
        why = "is empty"
    elif _CONTROL.search(name):
        why = "holds a control character"
    elif any(part in (".", "..") for part in name.split("/")):
        why = "has a '.' or '..' part between slashes, which URLs resolve as directories"
    elif len(name) > MAX_LOOP_NAME:
        why = f"is longer than {MAX_LOOP_NAME} characters ({len(name)})"
    else:
        return
    raise InputError(f"loop {shown}: the name {why}; {fix}")


# --------------------------------------------------------------------------- mapping


def parse_mapping(mapping: str | Mapping[str, Any] | None) -> dict[str, Any] | None:
    """Normalise a column mapping (JSON text or dict) to ``{role: column}``.

    Keys are roles (``t``/``time``/``timestamp``, ``sp``, ``pv``, ``op``,
    ``mv``/``pos``), case-insensitive; a value may also be a nested mapping
    ``{TAG: {role: column}}`` for several loops.

    Raises
    ------
    IngestError
        Unparseable JSON or unknown roles.
    """
    if mapping is None or mapping == "" or mapping == {}:
        return None
    if isinstance(mapping, str):
        try:
            mapping = json.loads(mapping)
        except json.JSONDecodeError as exc:
            raise IngestError(f"mapping is not valid JSON ({exc.msg}); write it as "
                              "'{\"op\": \"FIC101.MV\", \"pv\": \"FIC101.PV\"}'") from None
        except RecursionError:  # the C decoder's depth guard: a hostile, not a plant, mapping
            raise IngestError("mapping nests too deeply; write it as role -> column, or "
                              "{TAG: {role: column}} for several loops") from None
    if not isinstance(mapping, Mapping):
        raise IngestError(f"mapping must be a JSON object of role -> column, got {type(mapping).__name__}")
    out: dict[str, Any] = {}
    for key, val in mapping.items():
        k = str(key).strip().lower()
        if isinstance(val, Mapping):
            if any(isinstance(v, Mapping | list) for v in val.values()):
                raise IngestError(f"mapping: {str(key)[:60]!r} nests too deeply; a loop's entry is "
                                  "{role: column}, e.g. {\"FIC101\": {\"pv\": \"FIC101.PV\"}}")
            sub = parse_mapping(val)
            if sub:
                out[str(key)] = sub
            continue
        col = None if val is None or str(val).strip() == "" else str(val)  # null: leave this role out
        if k in _TIME_ROLES:
            out["t"] = col
        elif k in _ROLE_ALIASES:
            out[_ROLE_ALIASES[k]] = col
        else:
            raise IngestError(f"mapping: unknown role {key!r}; use t, timestamp, sp, pv, op or mv")
    return out or None


_UNITS = re.compile(r"\s*[\(\[][^\)\]]*[\)\]]")


def _norm(h: str) -> str:
    """Header name for matching: lower case, units in brackets dropped ('PV [m3/h]' -> 'pv')."""
    return _UNITS.sub("", h).strip().lower()


def _find(header: list[str], col: str, label: str) -> int:
    for i, h in enumerate(header):
        if h == col:
            return i
    low = [h.lower() for h in header]
    if col.lower() in low:
        return low.index(col.lower())
    raise IngestError(f"file {label!r}: mapping names column {col!r}, which is not in the file; "
                      f"columns are {_cols(header)}")


def _cols(header: list[str]) -> str:
    if len(header) > 12:
        return "[" + ", ".join(repr(h) for h in header[:12]) + f", ... ({len(header)} columns)]"
    return "[" + ", ".join(repr(h) for h in header) + "]"


# --------------------------------------------------------------------------- public readers


def _validate_args(ts: float | None, loop_type: str | None) -> str | None:
    """Check the caller's ts and loop type; None (not given): each loop's type comes from its tag."""
    if ts is not None and not (np.isfinite(ts) and ts > 0):
        raise IngestError(f"ts must be a positive number of seconds, got {ts!r}")
    if loop_type and loop_type not in LOOP_TYPES:
        raise IngestError(f"loop_type must be one of {', '.join(LOOP_TYPES)}, got {loop_type!r}")
    return loop_type or None


#: ISA-5.1 controller tags: an optional area prefix, the measured variable's
#: letter, up to two modifiers (indicating, recording, differential, ...), the
#: controller letter C, then the loop number (LIC101, 10-FIC-2001, 5FC_TP_2004).
_ISA_TAG = re.compile(r"^(?:[0-9]+[-_ ]?|[A-Z]{1,3}[0-9]+[-_ ])?([FLPT])[IRDQ]{0,2}C(?=[-_ .0-9])", re.I)
_ISA_TYPES = {"F": "flow", "L": "level", "P": "pressure", "T": "temperature"}


def loop_type_from_tag(name: str) -> tuple[str, str | None]:
    """The loop type an ISA-5.1 controller tag names, and the note saying so.

    ``("level", "loop type 'level' read from the tag LIC101 ...")`` for an LIC
    tag; ``("other", None)`` for a tag that is no ISA controller tag (then
    nothing is assumed).
    """
    m = _ISA_TAG.match(name.strip())
    if not m:
        return "other", None
    lt = _ISA_TYPES[m.group(1).upper()]
    return lt, (f"loop type '{lt}' read from the tag {name} (ISA-5.1 first letter {m.group(1).upper()}); "
                "give --loop-type (or the loop_type field) to override")


def _reader(src: Any, d: _Dialect, usecols: list[int], str_cols: Iterable[int] = ()) -> Iterable[pd.DataFrame]:
    if not isinstance(src, (str, os.PathLike)) and hasattr(src, "seek"):
        src.seek(0)
    kw: dict[str, Any] = {"encoding": d.encoding, "encoding_errors": "replace"}
    if not isinstance(src, (str, os.PathLike)) and isinstance(src.read(0), str):
        kw = {}  # a text stream is already decoded
    return pd.read_csv(
        # names fix the column count from the header: short rows are padded, long rows skipped
        src, sep=d.sep, decimal=d.decimal, header=None, names=list(range(len(d.header))),
        skiprows=d.skiprows + 1, usecols=sorted(set(usecols)),
        dtype={i: str for i in str_cols}, chunksize=CHUNK_ROWS, skip_blank_lines=True, on_bad_lines="skip",
        engine="c", quotechar='"', **kw,
    )


def _numeric_table(src: Any, d: _Dialect, time_cols: list[int]) -> np.ndarray | None:
    """The whole table as floats (rows x header columns) when the file is plain numbers, else None.

    A file on disk of at most :data:`MAX_NUMERIC_TABLE_BYTES` whose every row has the header's
    fields, each a number or blank (NaN), with finite time columns, and a decimal point: what
    :func:`_reader` would make of it, read by numpy's C parser without importing pandas. Anything
    else (text states, quotes, ragged rows, decimal commas, unreadable stamps) returns None and
    goes through :func:`_reader`, which words every repair.
    """
    if not isinstance(src, (str, os.PathLike)) or d.decimal != ".":
        return None
    try:
        if os.path.getsize(src) > MAX_NUMERIC_TABLE_BYTES:
            return None
        with open(src, encoding=d.encoding, errors="replace", newline=None) as fh:
            text = fh.read()
    except (OSError, UnicodeError):
        return None
    s = d.sep
    if s + s in text or "\n" + s in text or s + "\n" in text or text.startswith(s) or text.endswith(s):
        # blank fields are NaN in the pandas reader: spell them out for numpy (blank lines stay
        # blank); the regexes cost as much as the parse, so only where a blank field is
        sep = re.escape(s)
        text = re.sub(rf"(?m)(^|{sep})(?={sep})", r"\1nan", text)
        text = re.sub(rf"(?m){sep}$", f"{s}nan", text)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # 'input contained no data': a header-only file
            table = np.loadtxt(io.StringIO(text), delimiter=d.sep, skiprows=d.skiprows + 1, comments=None,
                               dtype=float, ndmin=2, encoding=None)
    except ValueError:
        return None
    if table.shape[0] == 0 or table.shape[1] != len(d.header):
        return None
    if time_cols and not np.isfinite(table[:, time_cols]).all():
        return None
    return table


def read_loops(
    path_or_file: str | os.PathLike[str] | IO[bytes] | IO[str],
    *,
    name: str | None = None,
    mapping: str | Mapping[str, Any] | None = None,
    ts: float | None = None,
    loop_type: str | None = None,
    max_samples: int | None = DEFAULT_MAX_LOOP_SAMPLES,
    max_total_samples: int | None = None,
    max_gap_s: float | None = DEFAULT_MAX_INTERP_GAP_S,
) -> ReadResult:
    """Read every loop of one CSV file (wide, multi-loop wide or long).

    Parameters
    ----------
    path_or_file : path or file object
        The CSV file (on disk preferably: it is read in chunks).
    name : str, optional
        Loop name for a one-loop file (default: the file stem).
    mapping : str or dict, optional
        Roles to columns (wide) or to tags (long), see :func:`parse_mapping`;
        overrides the default column names.
    ts : float, optional
        Sampling time in seconds. In a wide file it replaces the time column
        (rows are taken in file order); in a long file it sets the grid.
    loop_type : str, optional
        One of :data:`engine.types.LOOP_TYPES`. Default: read from each loop's
        ISA-5.1 tag (LIC101 is a level loop, with a note saying so), else ``'other'``.
    max_samples : int, optional
        Most samples per loop (a longer loop is an error of that loop, see
        :func:`loop_from_series`).
    max_total_samples : int, optional
        Most samples over all loops of the file: checked before any loop is
        gridded (:class:`UploadTooLarge`), so a few sparse rows cannot make
        millions of samples.
    max_gap_s : float, optional
        Longest step bridged by interpolation; longer steps stay gaps.

    Returns
    -------
    ReadResult
        The loops, the loops that could not be built with their reasons, and
        file-level notes.

    Raises
    ------
    IngestError
        The file is unusable as a whole (empty, binary, no PV/OP columns, no
        loop could be built); the message names the file and the fix.
        :class:`UploadTooLarge` (a subclass) when over ``max_total_samples``.
    """
    label = _label(path_or_file)
    lt = _validate_args(ts, loop_type)
    limits = _Limits(max_samples, max_total_samples, np.inf if max_gap_s is None else max_gap_s)
    roles_map = parse_mapping(mapping)
    d = _sniff(path_or_file, label)
    low = [_norm(h) for h in d.header]
    has_tag = any(h in _TAG_NAMES for h in low)
    has_value = any(h in _VALUE_NAMES for h in low)
    if has_tag and has_value:
        result = _read_long(path_or_file, d, label, name, roles_map, ts, lt, limits)
    else:
        result = _read_wide(path_or_file, d, label, name, roles_map, ts, lt, limits)
    if not result.loops:
        if len(result.errors) == 1:
            raise IngestError(f"file {label!r}: {result.errors[0].message}")
        msgs = "; ".join(f"{e.loop}: {e.message}" for e in result.errors)
        raise IngestError(f"file {label!r}: no usable loop ({msgs})")
    return result


def _wide_specs(d: _Dialect, label: str, name: str | None, roles_map: dict[str, Any] | None
                ) -> tuple[int | None, list[tuple[str, dict[str, int]]], list[LoopReadError]]:
    """Time column index and, per loop, role -> column index."""
    header = d.header
    low = [_norm(h) for h in header]
    stem = name or _stem(label)
    time_idx: int | None = None
    specs: list[tuple[str, dict[str, int]]] = []
    errors: list[LoopReadError] = []
    if roles_map and "t" in roles_map:
        time_idx = _find(header, roles_map["t"], label) if roles_map["t"] is not None else None
    else:
        for want in _TIME_PRIORITY:
            if want in low:
                time_idx = low.index(want)
                break
        if "date" in low and "time" in low and (time_idx is None or low[time_idx] in ("date", "time")):
            # a date column plus a time-of-day column, or a 'time' column holding full stamps
            time_idx = low.index("date") if _clock_column(d, low.index("date")) is not None else low.index("time")
        if time_idx is None and d.sample and d.sample[0]:
            first = d.sample[0][0].strip()
            if not _TAGGED.match(header[0]) and low[0] not in _ROLE_ALIASES and first:
                try:
                    float(first.replace(",", ".") if d.decimal == "," else first)
                except ValueError:
                    secs, _ = _datetime_seconds(pd.Series([r[0] for r in d.sample if r]))
                    if np.isfinite(secs).mean() > 0.5:
                        time_idx = 0
    flat = {k: v for k, v in (roles_map or {}).items() if not isinstance(v, Mapping) and k != "t"}
    nested = {k: v for k, v in (roles_map or {}).items() if isinstance(v, Mapping)}
    plain = {_ROLE_ALIASES[h]: i for i, h in reversed(list(enumerate(low))) if h in _ROLE_ALIASES}
    tagged: dict[str, dict[str, int]] = {}
    for i, h in enumerate(header):
        m = _TAGGED.match(_UNITS.sub("", h).strip())
        if m:
            tagged.setdefault(m.group("tag"), {}).setdefault(_ROLE_ALIASES[m.group("role").lower()], i)
    if flat:
        cols = {r: _find(header, c, label) for r, c in flat.items() if c is not None}
        prefixes = {m.group("tag") for c in flat.values() if c is not None and (m := _TAGGED.match(c))}
        tag = next(iter(prefixes)) if len(prefixes) == 1 else None
        defaults = tagged.get(tag, {}) if tag else plain
        for r, i in defaults.items():
            if r not in flat and i not in cols.values():
                cols[r] = i
        specs.append((name or tag or stem, cols))
    for tag, sub in nested.items():
        specs.append((tag, {r: _find(header, c, label) for r, c in sub.items() if r != "t" and c is not None}))
    if not specs:
        if plain:
            specs.append((stem, plain))
        for tag, cols in tagged.items():
            specs.append((tag, cols))
    if not specs:
        raise NoLoopColumns(f"file {label!r}: no column named op/OP or <TAG>.OP found; columns are "
                          f"{_cols(header)}; name the columns t, sp, pv, op (or <TAG>.PV, <TAG>.OP) or pass "
                          "--map '{\"pv\": \"...\", \"op\": \"...\"}'")
    good: list[tuple[str, dict[str, int]]] = []
    for loop_name, cols in specs:
        missing = [r for r in ("pv", "op") if r not in cols]
        if missing:
            role = missing[0]
            hint = ""
            if role == "op" and "mv" in cols:
                hint = (f" If {header[cols['mv']]!r} is the controller output (as 'MV' is in Yokogawa and GE "
                        f"exports), pass --map '{{\"op\": \"{header[cols['mv']]}\"}}'.")
            want = f"{loop_name}.{role.upper()}" if loop_name in tagged else role
            errors.append(LoopReadError(label, loop_name, f"loop {loop_name!r}: no {role.upper()} column "
                                        f"({want}) found; both PV and OP are needed to judge the valve; "
                                        f"columns are {_cols(header)}; pass --map '{{\"{role}\": \"...\"}}'."
                                        + hint))
        else:
            good.append((loop_name, cols))
    return time_idx, good, errors


_CLOCK_RE = re.compile(r"^\d{1,2}:\d{2}(:\d{2}([.,]\d+)?)?$")


def _clock_column(d: _Dialect, time_idx: int | None) -> int | None:
    """A time-of-day column that completes a date column (spreadsheet exports split them)."""
    if time_idx is None or d.header[time_idx].lower() != "date":
        return None
    for i, h in enumerate(d.header):
        if h.lower() == "time" and i != time_idx:
            vals = [r[i].strip() for r in d.sample if len(r) > i and r[i].strip()]
            if vals and all(_CLOCK_RE.match(v) for v in vals):
                return i
    return None


def _read_wide(src: Any, d: _Dialect, label: str, name: str | None, roles_map: dict[str, Any] | None,
               ts: float | None, lt: str, limits: _Limits = _Limits()) -> ReadResult:
    time_idx, specs, errors = _wide_specs(d, label, name, roles_map)
    file_notes: list[str] = []  # about the data: copied into each loop's notes
    info = list(d.notes)  # about the file's format: in ReadResult.notes only
    if ts is not None and time_idx is not None:
        file_notes.append(f"sampling time {ts:g} s given; the time column {d.header[time_idx]!r} is not used")
        time_idx = None
    clock = _clock_column(d, time_idx) if not (roles_map and "t" in roles_map) else None
    time_cols = [c for c in (time_idx, clock) if c is not None]
    if not specs:
        return ReadResult([], errors, tuple(info + file_notes))
    use = sorted({i for _, cols in specs for i in cols.values()} | set(time_cols))
    tname = " + ".join(d.header[c] for c in time_cols)
    tparse = _TimeParser(tname) if time_idx is not None else None
    if clock is not None:
        info.append(f"date and time of day are read from the columns {d.header[time_idx]!r} and "
                          f"{d.header[clock]!r}")
    parts: dict[int, list[np.ndarray]] = {i: [] for i in use if i not in time_cols}
    t_parts: list[np.ndarray] = []
    tally = _Tally()
    nrows = 0
    table = _numeric_table(src, d, time_cols)
    try:
        chunks: Iterable[Any] = (_reader(src, d, use, str_cols=time_cols) if table is None
                                 else [{i: table[:, i] for i in use}])
        for chunk in chunks:
            nrows += len(chunk[use[0]])
            if tparse is not None:
                tcol = chunk[time_idx] if clock is None else chunk[time_idx].str.cat(chunk[clock], sep=" ")
                t_parts.append(tparse(tcol))
            for i in parts:
                parts[i].append(_to_float(chunk[i], d.header[i], tally, d.decimal))
    except pd.errors.EmptyDataError:
        nrows = 0
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError, IndexError, TypeError, OverflowError) as exc:
        raise IngestError(f"file {label!r}: cannot be parsed as CSV ({str(exc).splitlines()[0][:200]}); "
                          "check that every row has the header's columns") from None
    if nrows == 0:
        raise IngestError(f"file {label!r}: header only, no data rows; export a time range with samples")
    if tparse is not None:
        file_notes.extend(tparse.notes())
        t = np.concatenate(t_parts)
        t_parts.clear()
        if not np.isfinite(t).any():
            raise IngestError(f"file {label!r}: the time column {d.header[time_idx]!r} holds no readable time "
                              f"stamp; use seconds, ISO 8601, dd-MMM-yyyy HH:mm:ss.fff or Excel serial days, "
                              "or pass --ts SECONDS")
        step = None
    else:
        if ts is None:
            file_notes.append("no time column (t or timestamp): 1 s sampling assumed; pass --ts SECONDS")
        step = ts or 1.0
        t = step * np.arange(nrows, dtype=float)
    cols_data = {}
    for i in list(parts):
        chunks = parts.pop(i)  # free each column's chunks as soon as it is joined
        if chunks:
            cols_data[i] = np.concatenate(chunks)
        del chunks
    if limits.max_total_samples is not None:
        finite = t[np.isfinite(t)]
        limits.check_total(label, len(specs) * _grid_of(np.unique(finite), step)[1])
    loops: list[Loop] = []
    for loop_name, cols in specs:
        names = {d.header[i] for i in cols.values()}
        notes = list(file_notes) + [n for n in tally.notes() if n.split(":")[0] in names]
        series = {r: (t, cols_data[i]) for r, i in cols.items()}
        try:
            # all roles share the rows: merge times once, through the pv series' notes
            loops.append(loop_from_series(series, name=loop_name, ts=step if step else None, loop_type=lt,
                                          notes=notes, max_gap=_WIDE_MAX_GAP, max_gap_s=limits.max_gap_s,
                                          max_samples=limits.max_samples))
        except InputError as exc:
            errors.append(LoopReadError(label, loop_name, str(exc)))
    return ReadResult(loops, errors, tuple(dict.fromkeys(info + file_notes)))


def _is_good_quality(q: pd.Series) -> np.ndarray:
    """True where a quality flag means good (or is blank); evaluated once per distinct flag."""
    codes, uniq = pd.factorize(q, use_na_sentinel=True)
    u = pd.Series(uniq, dtype=object)
    num = pd.to_numeric(u, errors="coerce")
    txt = u.astype(str).str.strip().str.lower()
    good_u = (txt.isin(_GOOD_QUALITY) | txt.str.startswith("good") | ((num >= 192) & (num < 256))).to_numpy(bool)
    good = np.ones(codes.size, dtype=bool)  # blank quality (NaN, code -1) counts as good
    has = codes >= 0
    good[has] = good_u[codes[has]]
    return good


def _long_groups(src: Any, d: _Dialect, label: str, name: str | None, roles_map: dict[str, Any] | None
                 ) -> tuple[dict[str, dict[str, tuple[np.ndarray, np.ndarray]]], list[LoopReadError], list[str]]:
    """Long rows, read in chunks, grouped as loop -> role -> (t, v) (not yet gridded)."""
    low = [_norm(h) for h in d.header]
    tag_i = next(i for i, h in enumerate(low) if h in _TAG_NAMES)
    val_i = next(i for i, h in enumerate(low) if h in _VALUE_NAMES)
    q_i = next((i for i, h in enumerate(low) if h in _QUALITY_NAMES), None)
    if roles_map and "t" in roles_map:
        t_i = _find(d.header, roles_map["t"], label)
    else:
        t_i = next((i for i, h in enumerate(low) if h in _TIME_NAMES), None)
    if t_i is None:
        raise IngestError(f"file {label!r}: long format (tag, value) without a time column; columns are "
                          f"{_cols(d.header)}; name it timestamp")
    flat = {k: v for k, v in (roles_map or {}).items() if not isinstance(v, Mapping) and k != "t"}
    nested = {k: v for k, v in (roles_map or {}).items() if isinstance(v, Mapping)}
    wanted: dict[str, tuple[str, str]] = {}  # tag -> (loop, role)
    for r, tag in flat.items():
        if tag is not None:
            wanted[tag] = ("", r)
    for lp, sub in nested.items():
        for r, tag in sub.items():
            if tag is not None and r != "t":
                wanted[tag] = (lp, r)
    use = [t_i, tag_i, val_i] + ([q_i] if q_i is not None else [])
    tparse = _TimeParser(d.header[t_i])
    acc: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    tally = _Tally()
    n_bad_q = 0
    nrows = 0
    try:
        for chunk in _reader(src, d, use, str_cols=[tag_i] + ([q_i] if q_i is not None else [])):
            nrows += len(chunk)
            t = tparse(chunk[t_i])
            v = _to_float(chunk[val_i], "value", tally, d.decimal)
            if q_i is not None:
                bad = ~_is_good_quality(chunk[q_i]) & np.isfinite(v)
                n_bad_q += int(bad.sum())
                v[bad] = np.nan
            codes, uniq = pd.factorize(chunk[tag_i])  # few distinct tags: strip those, not every row
            order = np.argsort(codes, kind="stable")
            bounds = np.searchsorted(codes[order], np.arange(len(uniq) + 1))
            for k, raw_tag in enumerate(uniq):
                tag = str(raw_tag).strip()
                if tag not in wanted and not _TAGGED.match(tag):
                    continue
                idx = order[bounds[k]: bounds[k + 1]]
                acc.setdefault(tag, []).append((t[idx], v[idx]))
    except pd.errors.EmptyDataError:
        nrows = 0
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError, IndexError, TypeError, OverflowError) as exc:
        raise IngestError(f"file {label!r}: cannot be parsed as CSV ({str(exc).splitlines()[0][:200]}); "
                          "check that every row has timestamp, tag, value") from None
    if nrows == 0:
        raise IngestError(f"file {label!r}: header only, no data rows; export a time range with samples")
    notes = tparse.notes()
    notes.extend(tally.notes())
    if n_bad_q:
        notes.append(f"{n_bad_q} values with bad quality treated as missing")
    groups: dict[str, dict[str, str]] = {}
    if wanted:
        for tag, (lp, r) in wanted.items():
            if tag not in acc:
                raise IngestError(f"file {label!r}: mapping names tag {tag!r}, which is not in the file")
            lp = lp or name or _common_tag([v for v in flat.values() if v is not None]) or _stem(label)
            groups.setdefault(lp, {})[r] = tag
        # fill roles the mapping left out from <TAG>.ROLE tags
        for lp, sub in groups.items():
            for tag in acc:
                m = _TAGGED.match(tag)
                role = _ROLE_ALIASES[m.group("role").lower()] if m else ""
                if m and m.group("tag") == lp and role not in flat and role not in nested.get(lp, {}):
                    sub.setdefault(role, tag)
    else:
        for tag in acc:
            m = _TAGGED.match(tag)
            if m:
                groups.setdefault(m.group("tag"), {}).setdefault(_ROLE_ALIASES[m.group("role").lower()], tag)
    if not groups:
        raise IngestError(f"file {label!r}: no tag named <TAG>.PV / <TAG>.OP found in the tag column; "
                          "name the tags <TAG>.SP|PV|OP|POS or pass --map '{\"pv\": \"<tag>\", \"op\": \"<tag>\"}'")
    errors: list[LoopReadError] = []
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for lp, sub in groups.items():
        missing = [r for r in ("pv", "op") if r not in sub]
        if missing:
            r = missing[0]
            errors.append(LoopReadError(label, lp, f"loop {lp!r}: no {lp}.{r.upper()} tag found; both PV and OP "
                                        f"are needed; tags of this loop are {sorted(sub.values())}; pass "
                                        f"--map '{{\"{r}\": \"<tag>\"}}'"))
            continue
        out[lp] = {}
        for r, tag in sub.items():
            parts = acc[tag]
            out[lp][r] = (np.concatenate([a for a, _ in parts]), np.concatenate([b for _, b in parts]))
    return out, errors, notes


def _read_long(src: Any, d: _Dialect, label: str, name: str | None, roles_map: dict[str, Any] | None,
               ts: float | None, lt: str, limits: _Limits = _Limits()) -> ReadResult:
    groups, errors, notes = _long_groups(src, d, label, name, roles_map)
    if limits.max_total_samples is not None:
        total = 0
        for series in groups.values():
            stamps = np.concatenate([t for t, _ in series.values()])
            total += _grid_of(np.unique(stamps[np.isfinite(stamps)]), ts)[1]
        limits.check_total(label, total)
    loops: list[Loop] = []
    for lp, series in groups.items():
        try:
            loops.append(loop_from_series(series, name=lp, ts=ts, loop_type=lt, notes=notes,
                                          max_gap_s=limits.max_gap_s, max_samples=limits.max_samples))
        except InputError as exc:
            errors.append(LoopReadError(label, lp, str(exc)))
    return ReadResult(loops, errors, tuple(dict.fromkeys(list(d.notes) + notes)))


def _common_tag(tags: list[str]) -> str | None:
    prefixes = {m.group("tag") for t in tags if (m := _TAGGED.match(t))}
    return next(iter(prefixes)) if len(prefixes) == 1 else None


# --------------------------------------------------------------------------- appends


def read_rows(
    path_or_file: str | os.PathLike[str] | IO[bytes] | IO[str],
    *,
    loop: str | None = None,
    mapping: str | Mapping[str, Any] | None = None,
) -> RowBatch:
    """Parse CSV rows a historian appends to a loop, without gridding them.

    The body is a wide CSV (time column plus roles, plain or ``<TAG>.ROLE``)
    or a long one (``timestamp,tag,value[,quality]``), with a header row.

    Parameters
    ----------
    path_or_file : path or file object
        The rows (the service streams the body to disk first).
    loop : str, optional
        Which loop's rows to take when the body holds several tags.
    mapping : str or dict, optional
        As for :func:`read_loops`.

    Returns
    -------
    RowBatch
        Sorted, de-duplicated raw series per role; use :func:`append_rows`
        to extend a stored :class:`Loop`.

    Raises
    ------
    IngestError
        Unusable body (no time column, no known role, no rows).
    """
    label = _label(path_or_file)
    roles_map = parse_mapping(mapping)
    d = _sniff(path_or_file, label)
    low = [_norm(h) for h in d.header]
    notes: list[str] = []
    if any(h in _TAG_NAMES for h in low) and any(h in _VALUE_NAMES for h in low):
        res = _read_long_raw(path_or_file, d, label, roles_map, loop)
        return res
    time_idx, specs, _errors = _wide_specs(d, label, loop, roles_map)
    if time_idx is None:
        raise IngestError(f"file {label!r}: appended rows need a time column (t or timestamp); columns are "
                          f"{_cols(d.header)}")
    chosen = [s for s in specs if s[0] == loop] if loop is not None else specs[:1]
    if loop is not None and not chosen and specs:
        raise IngestError(f"file {label!r}: the rows hold loops {[s[0] for s in specs]}, not {loop!r}; name the "
                          f"columns {loop}.PV, {loop}.OP, ... or plain pv, op")
    if not chosen:
        cols = {_ROLE_ALIASES[h]: i for i, h in enumerate(low) if h in _ROLE_ALIASES}
        if not cols:
            raise IngestError(f"file {label!r}: no sp/pv/op/mv column in the appended rows; columns are "
                              f"{_cols(d.header)}")
        chosen = [(loop or _stem(label), cols)]
    loop_name, cols = chosen[0]
    use = sorted(set(cols.values()) | {time_idx})
    tparse = _TimeParser(d.header[time_idx])
    t_parts: list[np.ndarray] = []
    parts: dict[str, list[np.ndarray]] = {r: [] for r in cols}
    tally = _Tally()
    try:
        for chunk in _reader(path_or_file, d, use, str_cols=[time_idx]):
            t_parts.append(tparse(chunk[time_idx]))
            for r, i in cols.items():
                parts[r].append(_to_float(chunk[i], r, tally, d.decimal))
    except pd.errors.EmptyDataError:
        pass
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError, IndexError, TypeError, OverflowError) as exc:
        raise IngestError(f"file {label!r}: cannot be parsed as CSV ({str(exc).splitlines()[0][:200]})") from None
    if not t_parts or sum(a.size for a in t_parts) == 0:
        raise IngestError(f"file {label!r}: header only, no data rows")
    notes.extend(tparse.notes() + tally.notes())
    t = np.concatenate(t_parts)
    series = {}
    for r in cols:
        series[r] = _merge_times(t, np.concatenate(parts[r]), r, notes)
    return RowBatch(loop_name, series, tuple(dict.fromkeys(notes)))


def _read_long_raw(src: Any, d: _Dialect, label: str, roles_map: dict[str, Any] | None,
                   loop: str | None) -> RowBatch:
    groups, errors, notes = _long_groups(src, d, label, None, roles_map)
    if not groups:
        why = f" ({errors[0].message})" if errors else ""
        raise IngestError(f"file {label!r}: no loop with <TAG>.PV and <TAG>.OP tags in the appended rows{why}")
    if loop is not None and loop not in groups:
        raise IngestError(f"file {label!r}: the rows hold tags of loops {sorted(groups)}, not {loop!r}")
    lp = loop if loop is not None else next(iter(groups))
    out_notes = list(notes)
    series = {r: _merge_times(t, v, r, out_notes) for r, (t, v) in groups[lp].items()}
    return RowBatch(lp, series, tuple(dict.fromkeys(out_notes)))


def append_rows(loop: Loop, batch: RowBatch, *, max_gap_s: float | None = DEFAULT_MAX_INTERP_GAP_S) -> Loop:
    """Extend a loop with appended rows on its own grid.

    Rows at or before the loop's last sample are ignored (they are already
    stored); the new samples continue the loop's grid (``t0 + k ts``) by
    linear interpolation, except across steps longer than ``max_gap_s``
    seconds, which stay gaps (NaN). Roles missing from the batch continue as NaN.

    Parameters
    ----------
    loop : Loop
        The stored loop.
    batch : RowBatch
        From :func:`read_rows` or :func:`read_pi_webapi`.

    Returns
    -------
    Loop
        A new loop, longer by the number of new grid points.
    """
    t_end = loop.t0 + loop.ts * (loop.n - 1)
    notes = list(loop.notes)
    last = max((float(t[-1]) for t, _ in batch.series.values() if t.size), default=t_end)
    k = int(np.floor((last - t_end) / loop.ts + 1e-9))
    if k <= 0:
        return loop
    grid = t_end + loop.ts * np.arange(1, k + 1)
    new: dict[str, np.ndarray] = {}
    for role in ROLES:
        old = getattr(loop, role)
        if role in batch.series:
            t, v = batch.series[role]
            # start the interpolation from the loop's last stored sample
            if old is not None:
                t = np.concatenate([[t_end], t[t > t_end]])
                v = np.concatenate([[old[-1]], v[batch.series[role][0] > t_end]])
            add = _resample(t, v, grid, np.inf if max_gap_s is None else max_gap_s)
        else:
            add = np.full(k, np.nan)
        if old is None:
            if role in ("sp", "mv") and not np.isfinite(add).any():
                new[role] = None  # type: ignore[assignment]
                continue
            old = np.full(loop.n, np.nan)
        new[role] = np.concatenate([old, add])
    notes.extend(n for n in batch.notes if n not in notes)
    return Loop(pv=new["pv"], op=new["op"], sp=new.get("sp"), mv=new.get("mv"), ts=loop.ts, name=loop.name,
                loop_type=loop.loop_type, t0=loop.t0, notes=tuple(notes), ingest=loop.ingest)


def read_pi_webapi(json_obj: Mapping[str, Any] | str | bytes, tag_roles: Mapping[str, str], *,
                   max_streams: int = DEFAULT_MAX_PI_STREAMS) -> RowBatch:
    """Parse a PI Web API ``streamsets/recorded`` response.

    Parameters
    ----------
    json_obj : dict or JSON text
        ``{"Items": [{"Name": ..., "Path": ..., "WebId": ..., "Items":
        [{"Timestamp": ..., "Value": ..., "Good": ...}, ...]}, ...]}``.
    tag_roles : mapping
        Stream name, path or WebId -> role (``sp``, ``pv``, ``op``, ``mv``).
    max_streams : int
        Most streams the response may hold (``LOOPSCOPE_MAX_PI_STREAMS``).

    Returns
    -------
    RowBatch
        Values that are not ``Good`` or not numeric (digital states such as
        ``{"Name": "I/O Timeout"}``) are NaN. Several streams of one role are
        merged (a stamp given twice is averaged). Time stamps are parsed once
        per role, not per stream: linear time in the size of the response.

    Raises
    ------
    IngestError
        Not a streamset response, more than ``max_streams`` streams, or no
        stream matches ``tag_roles``.
    """
    if isinstance(json_obj, (str, bytes)):
        try:
            json_obj = json.loads(json_obj)
        except json.JSONDecodeError as exc:
            raise IngestError(f"PI Web API response is not valid JSON ({exc.msg})") from None
        except RecursionError:
            raise IngestError("PI Web API response nests too deeply to be a streamsets/recorded body; "
                              "send {\"Items\": [{\"Name\": ..., \"Items\": [...]}]}") from None
        except ValueError as exc:  # an integer of more than 4300 digits
            raise IngestError(f"PI Web API response holds a Value that is no float ({str(exc)[:80]}); "
                              "send values as JSON numbers within the double range") from None
    if not isinstance(json_obj, Mapping) or not isinstance(json_obj.get("Items"), list):
        raise IngestError("PI Web API response has no 'Items' list; query streamsets/recorded")
    if len(json_obj["Items"]) > max_streams:
        raise IngestError(f"PI Web API response holds {len(json_obj['Items'])} streams, over the limit of "
                          f"{max_streams} (LOOPSCOPE_MAX_PI_STREAMS); query only the loop's SP, PV, OP and MV "
                          "streams")
    roles = {}
    for key, r in tag_roles.items():
        rr = _ROLE_ALIASES.get(str(r).strip().lower())
        if rr is None:
            raise IngestError(f"tag_roles: unknown role {r!r} for {key!r}; use sp, pv, op or mv")
        roles[str(key)] = rr
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    notes: list[str] = []
    loop_name: str | None = None
    # Stamps and values gathered per role; parsed and merged once per role after the loop
    # (a pandas call per stream made 300,000 duplicate streams take 10 minutes).
    stamps_of: dict[str, list[str]] = {}
    vals_of: dict[str, list[np.ndarray]] = {}
    bad_of: dict[str, int] = {}
    for stream in json_obj["Items"]:
        if not isinstance(stream, Mapping):
            continue
        key = next((str(stream[k]) for k in ("Name", "Path", "WebId") if str(stream.get(k)) in roles), None)
        if key is None:
            continue
        role = roles[key]
        items = stream.get("Items")
        if items is None:
            items = []
        if not isinstance(items, list):
            raise IngestError(f"PI stream {key!r}: 'Items' must be a list of {{Timestamp, Value, Good}} objects, "
                              f"got {type(items).__name__}; send the streamsets/recorded response as-is")
        stamps = [str(it.get("Timestamp", "")) for it in items if isinstance(it, Mapping)]
        vals = np.full(len(stamps), np.nan)
        n_bad = 0
        for k, it in enumerate(x for x in items if isinstance(x, Mapping)):
            v = it.get("Value")
            good = it.get("Good", True) is not False
            if isinstance(v, int) and not isinstance(v, bool) and abs(v) > 1e300:
                raise IngestError(f"PI stream {key!r}: Value {str(v)[:20]}... ({len(str(v))} digits) at "
                                  f"{str(it.get('Timestamp', ''))[:40]!r} is beyond the double range; send "
                                  "the tag's values as they are archived")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not good or not np.isfinite(v):
                n_bad += 1
                continue
            vals[k] = float(v)
        stamps_of.setdefault(role, []).extend(stamps)
        vals_of.setdefault(role, []).append(vals)
        bad_of[role] = bad_of.get(role, 0) + n_bad
        m = _TAGGED.match(str(stream.get("Name", "")))
        loop_name = loop_name or (m.group("tag") if m else None)
    for role, stamps in stamps_of.items():
        t, _fmt = _datetime_seconds(pd.Series(stamps, dtype=object))
        if bad_of[role]:
            notes.append(f"{role}: {bad_of[role]} PI values not good or not numeric; treated as missing")
        series[role] = _merge_times(t, np.concatenate(vals_of[role]), role, notes)
    if not series:
        raise IngestError(f"PI Web API response: no stream named {sorted(roles)}; check tag_roles")
    return RowBatch(loop_name, series, tuple(dict.fromkeys(notes)))
