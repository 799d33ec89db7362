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
    "clock_of",
    "duration",
    "instant",
    "with_plant_time",
    "Report",
]

Verdict = Literal["stiction", "no_stiction", "inconclusive"]
JobState = Literal["queued", "running", "done", "failed"]


def iso(t: float | None) -> str | None:
    """Epoch seconds as an ISO 8601 UTC string (None stays None)."""
    if t is None:
        return None
    return dt.datetime.fromtimestamp(t, tz=dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


#: Time stamps at or after 1973-03-03 (1e8 s after the Unix epoch) are calendar time: ISO, PI,
#: Excel and epoch stamps are read as epoch seconds (app.ingest), while a ``t`` column of seconds
#: from the record's start would need three years of samples to get there.
PLANT_CLOCK_FROM = 1e8
Clock = Literal["plant", "relative"]


def clock_of(t0: float) -> Clock:
    """``"plant"`` when a loop's times are calendar time (epoch seconds), else ``"relative"``."""
    return "plant" if t0 >= PLANT_CLOCK_FROM else "relative"


def duration(seconds: float) -> str:
    """A duration in the unit a reader takes in at once: "45 s", "12.5 min", "3.2 h", "5.0 d"."""
    s = abs(float(seconds))
    for unit, size, above in (("d", 86400.0, 2 * 86400.0), ("h", 3600.0, 2 * 3600.0), ("min", 60.0, 120.0)):
        if s >= above:
            return f"{seconds / size:.1f} {unit}"
    return f"{seconds:.3g} s"


def instant(value: str, name: str) -> float:
    """A query parameter's time: seconds (the loop's own axis, epoch seconds for calendar time)
    or an ISO 8601 stamp (a stamp without a zone is UTC, as app.ingest reads them).

    Raises ``ValueError`` with a message naming ``name`` and the forms accepted.
    """
    text = value.strip()
    try:
        t = float(text)
    except ValueError:
        try:
            d = dt.datetime.fromisoformat(text.replace("Z", "+00:00").replace("z", "+00:00"))
        except ValueError:
            raise ValueError(f"{name} must be seconds (e.g. 3600) or an ISO 8601 time stamp "
                             f"(e.g. 2026-01-01T08:00:00Z), got {value[:60]!r}") from None
        if d.tzinfo is None:
            d = d.replace(tzinfo=dt.UTC)
        return d.timestamp()
    if t != t or t in (float("inf"), float("-inf")):
        raise ValueError(f"{name} must be a finite number of seconds or an ISO 8601 time stamp, got {value[:60]!r}")
    return t


def with_plant_time(report: dict, t_start: float, t_end: float) -> dict:
    """The report with the analysed record's times on the loop's own clock (the engine counts
    samples from the record's start; the app knows where that start is).

    Adds ``time = {clock, t_start, t_end, start_at, end_at, span}`` and, to each stick-slip
    episode of ``plots.stickslip.episodes`` (sample indices ``start``/``stop``), ``t_start``,
    ``t_stop`` (s, the axis of ``/series``), ``start_at``/``stop_at`` (ISO 8601 UTC on a plant
    clock, else null) and ``lasted`` (a readable duration).
    """
    clock = clock_of(t_start)
    ts = float(report["ts"]) if isinstance(report.get("ts"), int | float) and report["ts"] > 0 else 1.0

    def at(t: float) -> str | None:
        return iso(t) if clock == "plant" else None

    report["time"] = {"clock": clock, "t_start": t_start, "t_end": t_end, "start_at": at(t_start),
                      "end_at": at(t_end), "span": duration(t_end - t_start + ts)}
    plots = report.get("plots")
    eps = plots.get("stickslip", {}).get("episodes") if isinstance(plots, dict) and isinstance(
        plots.get("stickslip"), dict) else None
    for ep in eps if isinstance(eps, list) else []:
        if isinstance(ep, dict) and isinstance(ep.get("start"), int) and isinstance(ep.get("stop"), int):
            a, b = t_start + ts * ep["start"], t_start + ts * ep["stop"]
            ep.update(t_start=a, t_stop=b, start_at=at(a), stop_at=at(b), lasted=duration(b - a + ts))
    return report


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
        "files": [{"file": "CHEM1.csv", "loops": ["CHEM1"], "error": None, "notes": []}], "replaced": []}]})

    dataset_id: str
    loops: list[str]
    job_id: str
    files: list[FileOutcome] = Field(default_factory=list)
    replaced: list[str] = Field(default_factory=list, description="loops that already existed: their data were "
                                "replaced by this upload's (their earlier analyses stay in /history)")


class SamplesAccepted(BaseModel):
    """Rows appended to a loop; its rolling analysis is queued (debounced)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "loop": "FIC101", "appended": 600, "n": 86400, "job_id": "0d9a3c4b2e1f4a5b8c7d6e5f4a3b2c1d",
        "not_before": "2026-01-01T00:00:30.000Z", "notes": [], "missing": 0}]})

    loop: str
    appended: int
    n: int
    job_id: str | None = Field(description="the rolling analysis; null when no row was new")
    not_before: str | None = None
    notes: list[str] = Field(default_factory=list)
    missing: int = Field(0, description="appended samples stored as missing (a gap let through by allow_gap)")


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
        "loop": "CHEM1", "ts": 1.0, "clock": "relative", "n": 1625, "downsampled": False,
        "t": [0.0, 1.0], "sp": None, "pv": [57.2, 57.2], "op": [36.4, 36.4], "mv": None}]})

    loop: str
    ts: float
    clock: Clock = Field("relative", description="plant: t is the loop's calendar time (Unix epoch seconds, "
                         "from ISO/PI/epoch stamps); relative: t is seconds from the record's start")
    n: int = Field(description="samples in the requested range before downsampling")
    downsampled: bool
    t: list[float]
    sp: list[float | None] | None
    pv: list[float | None]
    op: list[float | None]
    mv: list[float | None] | None


# --------------------------------------------------------------------------- the report (CONTRACT section 3)
# Documentation of the stored report's shape (the route serves the stored JSON as-is): every
# block allows keys beyond these, as the contract lets reports grow.

class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class DataQuality(_Open):
    warnings: list[str] = Field(default_factory=list)


class Oscillation(_Open):
    detected: bool
    period: float | None = Field(None, description="s; null without a regular oscillation")
    swing_period: float | None = Field(None, description="a swing too slow for the record to confirm (s)")


class Nonlinearity(_Open):
    ngi: float | None = None
    nli: float | None = None
    nonlinear: bool | None = Field(None, description="the test's decision; null where it did not run")


class Yamashita(_Open):
    rho1: float | None = None
    rho3: float | None = None
    pair: Literal["op-mv", "op-pv"]


class Quantification(_Open):
    S_ellipse: float | None = None
    S_cluster: float | None = None
    S: float | None = Field(None, description="the stiction band, in OP's units (% of span unless the loop says)")
    J: float | None = Field(None, description="the slip jump; null where it cannot be identified")
    S_source: str | None = Field(None, description="which estimate S is (ellipse, cluster, Hammerstein fit, mv_reversals: OP travel at MV's reversals, ...)")


class BacklashInverse(_Open):
    d_plus: float | None = None
    d_minus: float | None = None


class Knocker(_Open):
    a: float | None = Field(None, description="pulse amplitude, %")
    tau: float | None = Field(None, description="pulse width, s")
    hk: float | None = Field(None, description="pulse period, s")


class Prediction(_Open):
    var_pv: float | None = None
    var_op: float | None = None
    var_mv: float | None = None
    iae: float | None = None


class Compensation(_Open):
    backlash_inverse: BacklashInverse | None = None
    knocker: Knocker | None = None
    predicted: dict[str, Prediction] = Field(default_factory=dict,
                                             description="none | backlash_inverse | knocker | adaptive_inverse")
    measured: dict[str, Any] | None = Field(None, description="the measured loop: var_pv, var_op, cycle amplitude")
    simulated: dict[str, Any] | None = None
    withheld: str | None = Field(None, description="why no prediction is given and what to supply, or null")
    controller_source: str | None = None
    loop_model: dict[str, Any] | None = None


class ModelStepOut(_Open):
    model: str | None = None
    nrmse: float | None = None


class FindingOut(_Open):
    cause: str
    evidence: str | None = None
    extension: str | None = None
    nrmse_before: float | None = None
    nrmse_after: float | None = None
    gain: float | None = None


class ModelCheckOut(_Open):
    baseline: ModelStepOut | None = None
    findings: list[FindingOut] = Field(default_factory=list)
    final: ModelStepOut | None = None


class EvidenceOut(_Open):
    test: str
    value: float | None = None
    threshold: float | None = None
    says: str
    weight: float | None = None
    agrees: bool
    reason: str | None = Field(None, description="why the test says what it says")


class StickSlipOut(_Open):
    count: int
    S: float | None = None
    pv_frozen: bool = False
    on: Literal["op-mv", "op-pv"] | None = None
    reason: str | None = None


class ReportTime(_Open):
    clock: Clock
    t_start: float = Field(description="first analysed sample, s on the loop's axis (epoch s on a plant clock)")
    t_end: float
    start_at: str | None = Field(None, description="ISO 8601 UTC on a plant clock, else null")
    end_at: str | None = None
    span: str = Field(description="the analysed record's length, readable (s, min, h, d)")


class Report(_Open):
    """The per-loop report (CONTRACT section 3); more keys may be added."""

    loop: str
    n: int
    ts: float = Field(description="sampling time, s")
    verdict: Verdict
    cause: str = Field(description="stiction | external_disturbance | tuning | none | unknown | "
                       "stuck_valve_or_dead_instrument")
    probability: float | None = Field(None, description="P(stiction), calibrated; the verdict follows from it")
    data_quality: DataQuality
    oscillation: Oscillation
    nonlinearity: Nonlinearity
    yamashita: Yamashita
    quantification: Quantification
    compensation: Compensation
    model_check: ModelCheckOut
    reason: str | None = Field(None, description="the verdict's reasoning in one sentence")
    score: float | None = None
    marginal: bool = Field(False, description="the verdict flips when one threshold moves by 10 %")
    marginal_reasons: list[str] = Field(default_factory=list)
    evidence: list[EvidenceOut] = Field(default_factory=list)
    stickslip: StickSlipOut | None = None
    failures: dict[str, str] = Field(default_factory=dict, description="parts of the analysis that could not run")
    time: ReportTime | None = Field(None, description="the analysed record on the loop's clock")
    plots: dict[str, Any] | None = Field(None, description="only with ?plots=1 (also GET /loops/{loop}/plots)")
