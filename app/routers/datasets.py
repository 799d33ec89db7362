"""Uploads (CONTRACT section 5): ``POST /api/v1/datasets``.

The multipart body is parsed as it arrives with python-multipart's streaming
parser and each file part is written to a temporary file under
``LOOPSCOPE_DATA_DIR/tmp`` in the chunks the client sends: the body is never
held whole in memory (FastAPI's ``UploadFile`` is not used; it would spool).
Limits are enforced while streaming, so an oversized body, an oversized form
field, too many parts or an overlong part header is refused early (413) without
reading the rest. The files are then read by ``app.ingest`` and the loops
stored durably (``app.jobs.accept_files``) before the 202 reply.
"""

from __future__ import annotations

import functools
import json
import os
import pathlib
import re
import shutil
import uuid
from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.concurrency import run_in_threadpool
from python_multipart.multipart import MultipartParser, parse_options_header

from app.auth import Admin
from app.jobs import DataLimits, TooLarge, UnusableData, accept_files
from app.metrics import thread_cpu
from app.routers import API_PREFIX, ERRORS, SettingsDep, StoreDep
from app.schemas import DatasetAccepted, FileOutcome, Problem

router = APIRouter(prefix=f"{API_PREFIX}/datasets", tags=["datasets"], responses=ERRORS)

#: Longest kept file name; longer ones are cut (absurd lengths are an attack, not a name).
MAX_NAME = 100
#: Largest header block of one part.
MAX_PART_HEADER = 16 * 1024
#: Multipart framing allowance on top of the file-size limit.
FRAMING_SLACK = 1024 * 1024

_UPLOAD_SCHEMA = {
    "required": True,
    "content": {"multipart/form-data": {"schema": {
        "type": "object", "required": ["files"],
        "properties": {
            "files": {"type": "array", "items": {"type": "string", "format": "binary"},
                      "description": "one or more CSV files (repeat the field)"},
            "mapping": {"type": "string", "description": 'column roles as JSON, e.g. {"op": "FIC101.MV"}'},
            "ts": {"type": "number", "exclusiveMinimum": 0, "description": "sampling time, s"},
            "loop_type": {"type": "string", "enum": ["flow", "level", "pressure", "temperature", "other"]},
        }}}},
}


class Refused(Exception):
    """Stop reading the body and answer ``status`` with ``detail``."""

    def __init__(self, status_code: int, detail: str) -> None:
        super().__init__(detail)
        self.status_code = status_code
        self.detail = detail


def safe_filename(raw: str, index: int) -> str:
    """A harmless file name: no directories, NULs or control characters, at most MAX_NAME chars."""
    name = raw.replace("\\", "/").split("/")[-1]
    name = re.sub(r"[\x00-\x1f\x7f]", "", name)
    name = re.sub(r"[^A-Za-z0-9._ -]", "_", name).strip(" .")
    if len(name) > MAX_NAME:
        stem, dot, ext = name.rpartition(".")
        name = (stem[: MAX_NAME - len(ext) - 1] + "." + ext) if dot and len(ext) <= 10 else name[:MAX_NAME]
    return name or f"upload-{index}.csv"


def check_length(request: Request, limit: int) -> None:
    """413 at once when the declared body is over ``limit`` (before reading any of it)."""
    raw = request.headers.get("content-length")
    if raw is not None:
        try:
            declared = int(raw)
        except ValueError:
            raise Refused(400, "Content-Length is not a number") from None
        if declared > limit:
            raise Refused(413, f"request body of {declared} bytes is over the limit of {limit} bytes "
                               "(LOOPSCOPE_MAX_UPLOAD_BYTES)")


class _Sink:
    """python-multipart callbacks writing file parts to disk and keeping small fields."""

    def __init__(self, tmp: pathlib.Path, *, max_file_bytes: int, max_parts: int, max_field_bytes: int) -> None:
        self.tmp = tmp
        self.max_file_bytes = max_file_bytes
        self.max_parts = max_parts
        self.max_field_bytes = max_field_bytes
        self.files: list[tuple[str, pathlib.Path]] = []
        self.fields: dict[str, str] = {}
        self.file_bytes = 0
        self.parts = 0
        self._hname = bytearray()
        self._hval = bytearray()
        self._headers: dict[str, bytes] = {}
        self._hsize = 0
        self._fh: Any = None
        self._field: str | None = None
        self._buf = bytearray()
        self.ended = False  # the closing boundary was read

    def callbacks(self) -> dict:
        return {"on_part_begin": self.on_part_begin, "on_header_field": self.on_header_field,
                "on_header_value": self.on_header_value, "on_header_end": self.on_header_end,
                "on_headers_finished": self.on_headers_finished, "on_part_data": self.on_part_data,
                "on_part_end": self.on_part_end, "on_end": self.on_end}

    def on_end(self) -> None:
        self.ended = True

    def on_part_begin(self) -> None:
        self.parts += 1
        if self.parts > self.max_parts:
            raise Refused(413, f"too many parts in the upload: more than {self.max_parts}")
        self._headers, self._hsize = {}, 0
        self._fh, self._field = None, None
        self._buf = bytearray()

    def _count_header(self, n: int) -> None:
        self._hsize += n
        if self._hsize > MAX_PART_HEADER:
            raise Refused(413, f"a part's headers are over {MAX_PART_HEADER} bytes")

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._count_header(end - start)
        self._hname += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._count_header(end - start)
        self._hval += data[start:end]

    def on_header_end(self) -> None:
        self._headers[self._hname.decode("latin-1").strip().lower()] = bytes(self._hval)
        self._hname, self._hval = bytearray(), bytearray()

    def on_headers_finished(self) -> None:
        _, params = parse_options_header(self._headers.get("content-disposition", b""))
        name = params.get(b"name", b"").decode("utf-8", "replace")
        filename = params.get(b"filename")
        if filename is not None and name != "files":
            shown = filename.decode("utf-8", "replace")[:MAX_NAME]
            raise Refused(422, f"file {shown!r} was sent in the form field {name[:MAX_NAME]!r}; send every CSV "
                               "file in the field 'files' (mapping, ts and loop_type are text fields)")
        if name == "files":
            shown = safe_filename(filename.decode("utf-8", "replace") if filename else "", len(self.files))
            d = self.tmp / f"{len(self.files):04d}"
            d.mkdir(parents=True, exist_ok=True)
            path = d / shown
            self._fh = open(path, "wb")  # noqa: SIM115 - closed in on_part_end / cleanup
            self.files.append((shown, path))
        else:
            self._field = name

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        n = end - start
        if self._fh is not None:
            self.file_bytes += n
            if self.file_bytes > self.max_file_bytes:
                raise Refused(413, f"upload is over the limit of {self.max_file_bytes} bytes "
                                   "(LOOPSCOPE_MAX_UPLOAD_BYTES)")
            self._fh.write(data[start:end])
        elif self._field is not None:
            if len(self._buf) + n > self.max_field_bytes:
                raise Refused(413, f"form field {self._field!r} is over {self.max_field_bytes} bytes")
            self._buf += data[start:end]

    def on_part_end(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        elif self._field:
            self.fields[self._field] = self._buf.decode("utf-8", "replace")

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


#: app.ingest's messages name the CLI's flag; an API or dashboard user sets the mapping elsewhere.
_CLI_MAP = re.compile(r"(?:pass )?--map '([^']*)'")
UPLOAD_MAPPING = "the form field `mapping`; in the dashboard, the column choices of the upload preview"
APPEND_MAPPING = "the query parameter `mapping`"


def api_words(text: str, where: str = UPLOAD_MAPPING) -> str:
    """An ingest message in the API's terms: the column mapping as ``where`` says, not ``--map``."""
    text = text.replace(" (CLI --map, API field mapping)", f" ({where})")
    return _CLI_MAP.sub(lambda m: f"set the column mapping {m.group(1)} ({where})", text)


def json_object_param(text: str, what: str) -> dict:
    """A JSON object sent as a form field or query parameter (``mapping``, ``tag_roles``); 422 otherwise."""
    example = ('{"FIC101.PV": "pv", "FIC101.OP": "op"}' if what == "tag_roles"
               else '{"op": "FIC101.MV", "pv": "FIC101.PV"}')
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise Refused(422, f"{what} is not valid JSON ({e.msg}); send e.g. {example}") from None
    except (RecursionError, ValueError):  # the decoder's depth guard; integers of > 4300 digits
        raise Refused(422, f"{what} nests too deeply or holds an absurd number; send e.g. {example}") from None
    if not isinstance(value, dict):
        raise Refused(422, f"{what} must be a JSON object, e.g. {example}")
    return value


def _form_args(fields: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {"mapping": None, "ts": None, "loop_type": None}
    if fields.get("mapping", "").strip():
        out["mapping"] = json_object_param(fields["mapping"], "mapping")
    if fields.get("ts", "").strip():
        try:
            out["ts"] = float(fields["ts"])
        except ValueError:
            raise Refused(422, f"ts must be a number of seconds, got {fields['ts'][:40]!r}") from None
        if not (out["ts"] > 0 and out["ts"] < float("inf")):
            raise Refused(422, f"ts must be a positive number of seconds, got {fields['ts'][:40]!r}")
    if fields.get("loop_type", "").strip():
        lt = fields["loop_type"].strip()
        if lt not in ("flow", "level", "pressure", "temperature", "other"):
            raise Refused(422, f"loop_type must be flow, level, pressure, temperature or other, got {lt[:40]!r}")
        out["loop_type"] = lt
    return out


def new_tmp_dir(data_dir: pathlib.Path) -> pathlib.Path:
    d = data_dir / "tmp" / uuid.uuid4().hex
    d.mkdir(parents=True)
    return d


@router.post(
    "", status_code=status.HTTP_202_ACCEPTED, response_model=DatasetAccepted,
    summary="Upload CSV files (multipart, streamed to disk)", openapi_extra={"requestBody": _UPLOAD_SCHEMA},
    responses={403: {"model": Problem, "description": "read-only token"},
               415: {"model": Problem, "description": "the body is not multipart/form-data (with a boundary)"},
               413: {"model": Problem, "description": "over the size limit, too many parts, more samples "
                     "than LOOPSCOPE_MAX_UPLOAD_SAMPLES"},
               422: {"model": Problem, "description": "no usable loop in the files (the reason per file)"},
               507: {"model": Problem, "description": "the data directory is full"}})
async def upload(request: Request, store: StoreDep, settings: SettingsDep, _who: Admin) -> DatasetAccepted:
    """Store one or more CSV files (repeatable field ``files``; optional ``mapping``, ``ts``,
    ``loop_type``) and queue the analysis of every loop in them.

    The reply comes after the loops are committed to disk and database: an accepted upload
    survives a crash. Files that hold no usable loop are reported per file; when no file
    does, the reply is 422 with each file's reason.
    """
    ctype, params = parse_options_header(request.headers.get("content-type", ""))
    if ctype != b"multipart/form-data" or b"boundary" not in params:
        raise HTTPException(415, detail="send multipart/form-data with one or more 'files' fields")
    tmp = None
    try:
        check_length(request, settings.max_upload_bytes + FRAMING_SLACK)
        tmp = new_tmp_dir(settings.data_dir)
        sink = _Sink(tmp, max_file_bytes=settings.max_upload_bytes, max_parts=settings.max_parts,
                     max_field_bytes=settings.max_field_bytes)
        try:
            parser = MultipartParser(params[b"boundary"], sink.callbacks(), max_header_size=MAX_PART_HEADER)
        except Exception:
            raise Refused(400, "bad multipart boundary") from None
        total = 0
        cpu: dict[str, float] = {}
        try:
            async for chunk in request.stream():
                total += len(chunk)
                if total > settings.max_upload_bytes + FRAMING_SLACK:
                    raise Refused(413, f"request body is over the limit of {settings.max_upload_bytes} bytes")
                with thread_cpu(cpu, "receive"):
                    parser.write(chunk)
            parser.finalize()
        except (Refused, OSError):  # OSError: a full data disk is a 507 (app.main), not a bad body
            raise
        except Exception as e:  # python-multipart's FormParserError and friends
            raise Refused(400, f"malformed multipart body: {e}") from None
        finally:
            sink.close()
        if not sink.ended:  # python-multipart's finalize() does not check this
            raise Refused(400, "the upload ends before the multipart closing boundary (the body was cut: "
                               "connection lost or a client bug); nothing was stored; send it again")
        if not sink.files:
            raise Refused(422, "no 'files' field in the upload; send one or more CSV files as 'files'")
        args = _form_args(sink.fields)
        metrics = request.app.state.metrics
        metrics.upload_bytes.inc(sink.file_bytes)
        metrics.count_cpu("server", cpu)
        try:
            # files are parsed on the Dask workers where they see the data directory
            acc = await run_in_threadpool(functools.partial(
                accept_files, store, settings.data_dir, sink.files, limits=DataLimits.from_settings(settings),
                parse_on_workers=request.app.state.runner.parse_files, **args))
        except TooLarge as e:
            raise Refused(413, str(e)) from None
        except UnusableData as e:
            raise Refused(422, api_words(str(e))) from None
    except Refused as r:
        raise HTTPException(r.status_code, detail=r.detail) from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    request.app.state.runner.wake()
    metrics.jobs.labels("upload").inc()
    metrics.count_cpu("server", {k: v for k, v in acc.cpu.items() if not k.startswith("worker ")})
    metrics.count_cpu("worker", {k[len("worker "):]: v for k, v in acc.cpu.items() if k.startswith("worker ")})
    return DatasetAccepted(dataset_id=acc.dataset_id, loops=acc.loops, job_id=acc.job_id,
                           files=[FileOutcome(**{**f, "error": f["error"] and api_words(f["error"]),
                                                 "notes": [api_words(n) for n in f["notes"]]})
                                  for f in acc.files], replaced=acc.replaced)


async def stream_body_to(request: Request, path: pathlib.Path, limit: int) -> int:
    """Write the raw request body to ``path`` chunk by chunk; 413 past ``limit`` bytes."""
    check_length(request, limit)
    n = 0
    with open(path, "wb") as fh:
        async for chunk in request.stream():
            n += len(chunk)
            if n > limit:
                raise Refused(413, f"request body is over the limit of {limit} bytes")
            fh.write(chunk)
        fh.flush()
        os.fsync(fh.fileno())
    return n
