"""Every pydantic wire model of the REST API (CONTRACT section 5), with examples."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "Problem",
    "Health",
    "Ready",
    "DatasetAccepted",
    "FileOutcome",
    "SamplesAccepted",
    "JobLoop",
    "JobStatus",
    "TriageRow",
    "TriageList",
    "HistoryPoint",
    "History",
    "Series",
    "iso",
]

Verdict = Literal["stiction", "no_stiction", "inconclusive"]
JobState = Literal["queued", "running", "done", "failed"]


def iso(t: float | None) -> str | None:
    """Epoch seconds as an ISO 8601 UTC string (None stays None)."""
    if t is None:
        return None
    return dt.datetime.fromtimestamp(t, tz=dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class Problem(BaseModel):
    """An error reply: what went wrong and what to do."""

    detail: str | list[Any] = Field(examples=["CHEM1.csv: no column named pv or <TAG>.PV; map one with `mapping`"])


class Me(BaseModel):
    """The calling token's role."""

    role: str = Field(examples=["admin"], description="admin or read-only")
    can_write: bool = Field(examples=[True], description="whether uploads and appends are allowed")


class Health(BaseModel):
    """Liveness."""

    status: Literal["ok"] = "ok"


class Ready(BaseModel):
    """Readiness: the database and the Dask scheduler answer."""

    status: Literal["ready", "not_ready"]
    database: str = Field(examples=["ok"])
    scheduler: str = Field(examples=["ok: inproc://10.0.0.2/1234/1 (1 worker)"])


class FileOutcome(BaseModel):
    """What became of one uploaded file."""

    file: str = Field(examples=["CHEM1.csv"])
    loops: list[str] = Field(examples=[["CHEM1"]])
    error: str | None = Field(default=None, examples=[None])
    notes: list[str] = Field(default_factory=list, examples=[["resampled irregular time stamps to 1 s"]])


class DatasetAccepted(BaseModel):
    """An accepted upload: its data is on disk and its analysis queued."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "dataset_id": "5f0c6c3f9e3b4c45a0a1f7d1c2b3a4e5", "loops": ["CHEM1", "PAP2"],
        "job_id": "0d9a3c4b2e1f4a5b8c7d6e5f4a3b2c1d",
        "files": [{"file": "CHEM1.csv", "loops": ["CHEM1"], "error": None, "notes": []}]}]})

    dataset_id: str
    loops: list[str]
    job_id: str
    files: list[FileOutcome] = Field(default_factory=list)


class SamplesAccepted(BaseModel):
    """Rows appended to a loop; its rolling analysis is queued (debounced)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "loop": "FIC101", "appended": 600, "n": 86400, "job_id": "0d9a3c4b2e1f4a5b8c7d6e5f4a3b2c1d",
        "not_before": "2026-01-01T00:00:30.000Z", "notes": []}]})

    loop: str
    appended: int
    n: int
    job_id: str | None = Field(description="the rolling analysis; null when no row was new")
    not_before: str | None = None
    notes: list[str] = Field(default_factory=list)


class JobLoop(BaseModel):
    """One loop of a job."""

    loop: str
    state: JobState
    error: str | None = None


class JobStatus(BaseModel):
    """A job's state and progress (0..1 as its loops complete)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "job_id": "0d9a3c4b2e1f4a5b8c7d6e5f4a3b2c1d", "kind": "upload", "state": "running",
        "progress": 0.5, "error": None, "created_at": "2026-01-01T00:00:00.000Z",
        "finished_at": None, "loops": [{"loop": "CHEM1", "state": "done", "error": None},
                                       {"loop": "PAP2", "state": "running", "error": None}]}]})

    job_id: str
    kind: str
    state: JobState
    progress: float = Field(ge=0.0, le=1.0)
    error: str | None
    created_at: str
    finished_at: str | None = None
    loops: list[JobLoop] = Field(default_factory=list)


class TriageRow(BaseModel):
    """One loop in the triage list (None fields: not analysed yet)."""

    loop: str = Field(examples=["CHEM1"])
    verdict: Verdict | None = Field(examples=["stiction"])
    cause: str | None = Field(examples=["stiction"])
    S: float | None = Field(examples=[3.2], description="stiction band, % of OP span")
    period: float | None = Field(examples=[87.0], description="oscillation period, s")
    probability: float | None = Field(default=None, examples=[0.93], description="P(stiction), calibrated")
    warnings: list[str] = Field(default_factory=list)
    marginal: bool = Field(False, description="the verdict flips when one threshold moves by 10 %")
    marginal_reasons: list[str] = Field(default_factory=list)
    analysed_at: str | None = Field(examples=["2026-01-01T00:00:05.000Z"])


class TriageList(BaseModel):
    """The triage list (CONTRACT section 5)."""

    loops: list[TriageRow]
    total: int = Field(examples=[14])


class HistoryPoint(BaseModel):
    """One analysis of a loop."""

    analysis_id: int
    analysed_at: str
    kind: str = Field(examples=["upload"], description="upload | rolling | examples")
    job_id: str | None
    verdict: Verdict | None
    cause: str | None
    S: float | None
    J: float | None
    period: float | None
    t_start: float | None = Field(default=None, description="first sample analysed, s")
    t_end: float | None = Field(default=None, description="last sample analysed, s")
    n: int | None = None


class History(BaseModel):
    """S and verdict over time (e.g. before and after a valve repair)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"loop": "CHEM1", "history": [{
        "analysis_id": 1, "analysed_at": "2026-01-01T00:00:05.000Z", "kind": "upload", "job_id": "0d9a",
        "verdict": "stiction", "cause": "stiction", "S": 3.2, "J": 0.4, "period": 87.0,
        "t_start": 0.0, "t_end": 1624.0, "n": 1625}]}]})

    loop: str
    history: list[HistoryPoint]


class Series(BaseModel):
    """Trend data for plotting, downsampled (min/max per bucket keeps the peaks)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "loop": "CHEM1", "ts": 1.0, "n": 1625, "downsampled": False,
        "t": [0.0, 1.0], "sp": None, "pv": [57.2, 57.2], "op": [36.4, 36.4], "mv": None}]})

    loop: str
    ts: float
    n: int = Field(description="samples in the requested range before downsampling")
    downsampled: bool
    t: list[float]
    sp: list[float | None] | None
    pv: list[float | None]
    op: list[float | None]
    mv: list[float | None] | None
