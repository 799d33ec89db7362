"""The marginal flag (issue 15) reaches the report and the triage list through the API."""

from __future__ import annotations

import dataclasses
import pathlib
import time

from tests.app.conftest import app_client, noise_csv, stiction_csv, wait_job


def _on_the_threshold(loop):  # noqa: ANN001, ANN202 - an engine.types.Loop
    """The real analysis by the score rule alone (no calibrated probability), with
    stiction_score set to the sticky loop's own score: its verdict then sits exactly
    on a threshold, which a 10 % move flips."""
    import importlib

    from app.jobs import _clean
    from app.report import report_from_diagnosis
    from engine.probability import ProbabilityModel

    dg = importlib.import_module("engine.diagnose")  # the module (engine.diagnose the name is the function)

    t = time.perf_counter()
    cfg = dg.DiagnoseConfig(compensation=False)
    calibrated, dg.STICTION_MODEL = dg.STICTION_MODEL, ProbabilityModel(intercept=0.0)
    try:
        d = dg.diagnose(loop, cfg)
        if d.verdict == "stiction":
            d = dg.diagnose(loop, dataclasses.replace(cfg, stiction_score=d.score))
    finally:
        dg.STICTION_MODEL = calibrated
    return {"report": _clean(report_from_diagnosis(d)), "error": None, "elapsed_s": time.perf_counter() - t}


def test_a_verdict_on_its_threshold_is_marginal_in_report_and_triage(tmp_path: pathlib.Path, db_url: str) -> None:
    with app_client(tmp_path, db_url, analyse=_on_the_threshold) as c:
        r = c.post("/api/v1/datasets", files=[("files", (n, b, "text/csv")) for n, b in
                                              (("FC1.csv", stiction_csv(1)), ("FC2.csv", noise_csv(2)))])
        assert r.status_code == 202, r.text
        assert wait_job(c, r.json()["job_id"])["state"] == "done"
        rep = c.get("/api/v1/loops/FC1/report").json()
        assert rep["verdict"] == "stiction" and rep["marginal"] is True
        assert any("stiction_score" in x for x in rep["marginal_reasons"])
        quiet = c.get("/api/v1/loops/FC2/report").json()
        assert quiet["verdict"] == "no_stiction" and quiet["marginal"] is False and quiet["marginal_reasons"] == []
        rows = {x["loop"]: x for x in c.get("/api/v1/loops").json()["loops"]}
        assert rows["FC1"]["marginal"] is True and rows["FC1"]["marginal_reasons"] == rep["marginal_reasons"]
        assert rows["FC2"]["marginal"] is False
