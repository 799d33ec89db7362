"""What-if (issue 5 item 5): the loop model simulated without and with a compensator.

``POST /api/v1/loops/{loop}/whatif`` takes ``{compensator, settings?, n?}`` and
answers the simulated series of the loop model without and with that
compensator, plus their variances and IAE, for the dashboard.

The loop model is the one the latest report's compensation advice simulated,
stored with the report (``compensation.loop_model``, engine.advise.LoopModel):
its identified process and PI tuning, S, J and noise level. Nothing is
identified here, so the run without compensation is the report's
``compensation.predicted.none`` (same length, same seed). A ``tuning``
``{Kc, Ti, action}`` in the request replaces the model's PI for this run; the
reply's ``withheld`` then says whether the model with it reproduces the
measured loop (``compensation.measured``).

The loop's controller tuning (issue 18): ``POST /api/v1/loops/{loop}/tuning``
stores ``{Kc, Ti, action}`` with the loop and queues its analysis, whose
compensation advice simulates that tuning (``controller_source: "supplied"``)
instead of the one identified from the data; ``GET`` reads it back,
``DELETE`` forgets it (and analyses again).
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from app.auth import Admin, Reader
from app.routers import API_PREFIX, ERRORS, StoreDep
from app.schemas import iso

router = APIRouter(prefix=API_PREFIX, tags=["whatif"], responses=ERRORS)

#: Points per series in the reply (the dashboard plots at most this many).
MAX_POINTS = 2000


class Tuning(BaseModel):
    """A PI controller's tuning as its faceplate states it."""

    model_config = ConfigDict(extra="forbid")

    Kc: float = Field(gt=0, le=1e6, description="proportional gain > 0, % of OP per PV unit (the "
                                                 "dimensionless gain when PV is in % of its span)")
    Ti: float | None = Field(default=None, gt=0, le=1e9, description="integral time, seconds; null for P only")
    action: Literal["reverse", "direct"] = Field(
        default="reverse", description="reverse: OP falls when PV rises (the usual action for a process "
                                       "whose PV rises with OP); direct: OP rises with PV")


class StoredTuning(BaseModel):
    """A loop's stored tuning and the analysis queued with it."""

    loop: str
    tuning: Tuning | None
    updated_at: str | None = None
    job_id: str | None = Field(default=None, description="the analysis queued by this change")


class WhatIfRequest(BaseModel):
    """The compensator to try on the loop model."""

    model_config = ConfigDict(extra="forbid")

    compensator: Literal["none", "backlash_inverse", "knocker", "adaptive_inverse"]
    settings: dict[str, float | str] | None = Field(
        default=None, description="d_plus, d_minus, m (backlash_inverse); a, tau, hk in % and seconds "
                                  "(knocker); algorithm, length, mu, delay, target (adaptive_inverse)")
    n: int | None = Field(default=None, ge=100, le=20000, description="samples to simulate")
    tuning: Tuning | None = Field(default=None, description="simulate the loop model with this PI tuning "
                                                            "instead of the stored model's")


class Run(BaseModel):
    """One simulated run (downsampled to at most MAX_POINTS points)."""

    pv: list[float]
    op: list[float]
    mv: list[float]
    u_valve: list[float] | None = None


class Performance(BaseModel):
    """Variances and IAE after the start-up quarter (thesis Table 5.1 style)."""

    var_pv: float
    var_op: float
    var_mv: float
    iae: float


class WhatIfReply(BaseModel):
    """Series of the loop model without (``without``) and with (``with``) the compensator."""

    model_config = ConfigDict(populate_by_name=True)

    loop: str
    compensator: str
    settings: dict[str, Any]
    S: float
    J: float
    ts: float
    n: int
    t: list[float]
    sp: list[float]
    without: Run
    with_: Run = Field(alias="with")
    predicted: dict[str, Performance]
    controller: dict[str, Any] = Field(description="the PI simulated: Kc (signed), Ti (s, null: none), source "
                                                   "('identified' from the data or 'supplied')")
    withheld: str | None = Field(default=None, description="why this model does not reproduce the measured "
                                                           "loop (null: it does, or nothing measured is stored)")
    warnings: list[str]


def _floats(x: np.ndarray, step: int) -> list[float]:
    return [float(v) for v in np.asarray(x)[::step]]


def _simulate(model: Any, req: WhatIfRequest, measured: Any) -> dict[str, Any]:
    """Simulate the loop model (an engine.advise.LoopModel) without and with the compensator
    (in a worker thread), with the request's tuning if it has one."""
    from engine.advise import whatif
    from engine.compensators import compensator_from_name

    if req.tuning is not None:
        model = model.with_tuning(req.tuning.Kc, req.tuning.Ti, req.tuning.action)
    comp = compensator_from_name(req.compensator, ts=model.ts, S=model.S, **(req.settings or {}))
    res = whatif(model, comp, n=req.n, measured=measured)
    c = model.controller
    step = max(1, -(-res.t.size // MAX_POINTS))
    runs = {}
    for key, sim in (("without", res.without), ("with", res.with_)):
        runs[key] = Run(pv=_floats(sim.pv, step), op=_floats(sim.op, step), mv=_floats(sim.mv, step),
                        u_valve=None if sim.u_valve is None else _floats(sim.u_valve, step))
    settings = dataclasses.asdict(comp) if comp is not None else {}
    settings = {k: (float(v) if isinstance(v, int | float | np.floating) else v) for k, v in settings.items()}
    return {"compensator": req.compensator, "settings": settings, "S": res.S, "J": res.J, "ts": model.ts,
            "n": int(res.t.size), "t": _floats(res.t, step), "sp": _floats(res.sp, step), **runs,
            "predicted": {"none": Performance(**res.predicted["none"].as_dict()),
                          "with": Performance(**res.predicted["with"].as_dict())},
            "controller": {"Kc": c.Kc, "Ti": c.Ti if np.isfinite(c.Ti) else None,
                           "source": model.controller_source},
            "withheld": res.withheld, "warnings": list(res.warnings)}


@router.post("/loops/{loop:path}/whatif", response_model=WhatIfReply, response_model_by_alias=True,
             summary="Simulate the loop model without and with a compensator",
             responses={404: {"description": "no such loop"},
                        409: {"description": "the loop's report has no stiction estimate or no stored "
                                             "loop model yet (analyse it again)"},
                        422: {"description": "unusable settings"}})
async def post_whatif(loop: str, store: StoreDep, _who: Reader,
                      req: Annotated[WhatIfRequest, Body()]) -> WhatIfReply:
    """What the compensator would do: the loop model the latest report simulated (its
    identified process and PI tuning, S, J and noise, stored with the report) simulated
    without and with it, same noise, plus var PV/OP/MV and IAE of both runs."""
    rec = await run_in_threadpool(store.get_loop, loop)
    if rec is None:
        raise HTTPException(404, detail=f"no loop {loop!r}; upload it with POST /api/v1/datasets")
    got = await run_in_threadpool(store.report, loop)
    report = (got or {}).get("report") or {}
    S = (report.get("quantification") or {}).get("S")
    if S is None or not np.isfinite(S) or S <= 0:
        raise HTTPException(409, detail=f"loop {loop!r} has no stiction estimate S > 0 yet "
                                        "(analyse it first; a loop without stiction has nothing to compensate)")
    _check_settings(loop, req, float(rec.ts), float(S))  # a bad setting is the request's fault: 422 first
    stored = (report.get("compensation") or {}).get("loop_model")
    if not isinstance(stored, dict):
        raise HTTPException(409, detail=f"loop {loop!r}: its report stores no loop model (analysed before "
                                        "reports kept one, or the compensation advice did not run); re-analyse "
                                        "the loop (upload its data again with POST /api/v1/datasets)")
    from engine.advise import CycleStats, LoopModel

    measured_d = (report.get("compensation") or {}).get("measured")
    try:
        model = LoopModel.from_dict(stored)
        measured = CycleStats.from_dict(measured_d) if isinstance(measured_d, dict) else None
    except ValueError as exc:  # engine.errors.InputError: a stored model this version cannot read
        raise HTTPException(409, detail=f"loop {loop!r}: {exc}") from None
    try:
        out = await run_in_threadpool(_simulate, model, req, measured)
    except ValueError as exc:  # engine.errors.InputError: settings unusable at the model's sampling time
        raise HTTPException(422, detail=f"what-if for loop {loop!r}: {exc}") from None
    return WhatIfReply(loop=loop, **out)


def _check_settings(loop: str, req: WhatIfRequest, ts: float, S: float) -> None:
    """422 for compensator settings the engine refuses (before any model is looked at)."""
    from engine.compensators import compensator_from_name

    try:
        compensator_from_name(req.compensator, ts=ts, S=S, **(req.settings or {}))
    except ValueError as exc:  # engine.errors.InputError: unusable settings
        raise HTTPException(422, detail=f"what-if for loop {loop!r}: {exc}") from None
    except OverflowError:  # an integer setting given as e.g. "1e400" (int(inf))
        raise HTTPException(422, detail=f"what-if for loop {loop!r}: a setting is beyond the range of numbers; "
                                        f"give finite values ({req.settings})"[:500]) from None


async def _known(store: Any, loop: str) -> None:
    if await run_in_threadpool(store.get_loop, loop) is None:
        raise HTTPException(404, detail=f"no loop {loop!r}; upload it with POST /api/v1/datasets")


def _stored(loop: str, got: dict | None, job_id: str | None = None) -> StoredTuning:
    if got is None:
        return StoredTuning(loop=loop, tuning=None, job_id=job_id)
    return StoredTuning(loop=loop, tuning=Tuning(Kc=got["Kc"], Ti=got["Ti"], action=got["action"]),
                        updated_at=iso(got["updated_at"]), job_id=job_id)


@router.get("/loops/{loop:path}/tuning", response_model=StoredTuning, summary="The loop's supplied controller tuning",
            responses={404: {"description": "no such loop"}})
async def get_tuning(loop: str, store: StoreDep, _who: Reader) -> StoredTuning:
    """The tuning stored with the loop (``tuning: null`` when none was supplied: the analysis
    then identifies the PI from the data)."""
    await _known(store, loop)
    return _stored(loop, await run_in_threadpool(store.get_tuning, loop))


@router.post("/loops/{loop:path}/tuning", response_model=StoredTuning, status_code=202,
             summary="Store the loop's controller tuning and analyse the loop with it",
             responses={403: {"description": "read-only token"}, 404: {"description": "no such loop"},
                        422: {"description": "Kc not > 0, Ti not > 0, or an unknown action"}})
async def post_tuning(loop: str, request: Request, store: StoreDep, _who: Admin,
                     tuning: Annotated[Tuning, Body()]) -> StoredTuning:
    """Store ``{Kc, Ti, action}`` with the loop (it survives re-uploads of the loop's data) and
    queue its analysis: the compensation advice then simulates this PI (``compensation.controller_source``
    ``"supplied"``) instead of the one identified from the data. Needs a token that may write."""
    await _known(store, loop)
    _, job_id = await run_in_threadpool(store.set_tuning, loop, tuning.Kc, tuning.Ti, tuning.action)
    request.app.state.runner.wake()
    return _stored(loop, await run_in_threadpool(store.get_tuning, loop), job_id)


@router.delete("/loops/{loop:path}/tuning", response_model=StoredTuning, status_code=202,
               summary="Forget the loop's controller tuning (analyse it with the identified one)",
               responses={403: {"description": "read-only token"}, 404: {"description": "no such loop"}})
async def delete_tuning(loop: str, request: Request, store: StoreDep, _who: Admin) -> StoredTuning:
    """Forget the stored tuning and queue the loop's analysis without it (``job_id`` null when
    there was none to forget)."""
    await _known(store, loop)
    job_id = await run_in_threadpool(store.delete_tuning, loop)
    if job_id is not None:
        request.app.state.runner.wake()
    return StoredTuning(loop=loop, tuning=None, job_id=job_id)
