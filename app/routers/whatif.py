"""What-if (issue 5 item 5): the loop model simulated without and with a compensator.

``POST /api/v1/loops/{loop}/whatif`` takes ``{compensator, settings?, n?}`` and
answers the simulated series of the loop model without and with that
compensator, plus their variances and IAE, for the dashboard.

The loop model is the one the latest report's compensation advice simulated,
stored with the report (``compensation.loop_model``, engine.advise.LoopModel):
its identified process and PI tuning, S, J and noise level. Nothing is
identified here, so the run without compensation is the report's
``compensation.predicted.none`` (same length, same seed).
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, HTTPException
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from app.auth import Reader
from app.routers import API_PREFIX, ERRORS, StoreDep

router = APIRouter(prefix=API_PREFIX, tags=["whatif"], responses=ERRORS)

#: Points per series in the reply (the dashboard plots at most this many).
MAX_POINTS = 2000


class WhatIfRequest(BaseModel):
    """The compensator to try on the loop model."""

    model_config = ConfigDict(extra="forbid")

    compensator: Literal["none", "backlash_inverse", "knocker", "adaptive_inverse"]
    settings: dict[str, float | str] | None = Field(
        default=None, description="d_plus, d_minus, m (backlash_inverse); a, tau, hk in % and seconds "
                                  "(knocker); algorithm, length, mu, delay, target (adaptive_inverse)")
    n: int | None = Field(default=None, ge=100, le=20000, description="samples to simulate")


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
    warnings: list[str]


def _floats(x: np.ndarray, step: int) -> list[float]:
    return [float(v) for v in np.asarray(x)[::step]]


def _simulate(model: Any, req: WhatIfRequest) -> dict[str, Any]:
    """Simulate the loop model (an engine.advise.LoopModel) without and with the compensator
    (in a worker thread)."""
    from engine.advise import whatif
    from engine.compensators import compensator_from_name

    comp = compensator_from_name(req.compensator, ts=model.ts, S=model.S, **(req.settings or {}))
    res = whatif(model, comp, n=req.n)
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
            "warnings": list(res.warnings)}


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
    from engine.advise import LoopModel

    try:
        model = LoopModel.from_dict(stored)
    except ValueError as exc:  # engine.errors.InputError: a stored model this version cannot read
        raise HTTPException(409, detail=f"loop {loop!r}: {exc}") from None
    try:
        out = await run_in_threadpool(_simulate, model, req)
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
