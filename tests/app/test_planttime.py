"""Issue 18, plant time and the data-path findings: /series in the loop's own time stamps,
the report's and episodes' times, gaps in appends, replaced loops, t in milliseconds,
the typed report schema, triage sorting and mapping hints in the API's terms."""

from __future__ import annotations

import datetime as dt
import pathlib

import numpy as np
import pytest

from tests.app.conftest import app_client, stiction_csv, wait_job

T0 = dt.datetime(2026, 3, 1, 8, 0, tzinfo=dt.UTC)


def _iso_csv(n: int = 600, ts: float = 1.0, start: dt.datetime = T0) -> bytes:
    """A wide CSV with ISO 8601 stamps: PV and OP swing (what the quick analysis needs)."""
    k = np.arange(n)
    stamps = [(start + dt.timedelta(seconds=float(ts * i))).strftime("%Y-%m-%dT%H:%M:%SZ") for i in k]
    rows = ["timestamp,sp,pv,op"] + [f"{s},50,{50 + np.sin(i / 9):.4f},{40 + 3 * np.sin((i - 2) / 9):.4f}"
                                     for s, i in zip(stamps, k, strict=True)]
    return ("\n".join(rows) + "\n").encode()


def _rel_csv(n: int = 120, t0: float = 0.0) -> bytes:
    rows = ["t,sp,pv,op"] + [f"{t0 + i},50,{50 + np.sin(i / 5):.4f},{40 + 3 * np.sin((i - 2) / 5):.4f}"
                             for i in range(n)]
    return ("\n".join(rows) + "\n").encode()


#: Where the stand-in analysis puts its one stick-slip episode (sample indices of the analysed loop).
EPISODE = (100, 130)


def quick(loop):  # noqa: ANN001, ANN201 - the analyse hook of create_app
    """A stand-in analysis (the engine is tested elsewhere): the verdict from the loop's name
    (S<digits> = stiction with S digits, H = healthy, I = inconclusive), one episode."""
    name = loop.name
    verdict = {"S": "stiction", "H": "no_stiction", "I": "inconclusive"}.get(name[:1], "stiction")
    S = float(name[1:]) if name[:1] == "S" and name[1:].isdigit() else 1.0
    rep = {"loop": name, "n": loop.n, "ts": loop.ts, "verdict": verdict, "cause": "stiction",
           "data_quality": {"warnings": []}, "oscillation": {"detected": True, "period": 20.0},
           "quantification": {"S_ellipse": S, "S_cluster": S, "S": S, "J": 1.0}, "compensation": {},
           "model_check": {}, "plots": {"stickslip": {"episodes": [
               {"start": EPISODE[0], "stop": EPISODE[1], "op_travel": 2.0, "pv_jump": 0.5}]}}}
    return {"report": rep, "error": None, "elapsed_s": 0.0}


def _upload(c, *files: tuple[str, bytes], **data: str):  # noqa: ANN001, ANN202
    return c.post("/api/v1/datasets", files=[("files", (n, b, "text/csv")) for n, b in files], data=data)


def test_series_takes_iso_start_and_end_and_says_its_clock(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}", analyse=quick) as c:
        r = _upload(c, ("FIC7.csv", _iso_csv()), ("REL1.csv", _rel_csv()))
        assert r.status_code == 202, r.text
        wait_job(c, r.json()["job_id"])
        whole = c.get("/api/v1/loops/FIC7/series").json()
        assert whole["clock"] == "plant" and whole["t"][0] == T0.timestamp()
        a, b = T0 + dt.timedelta(minutes=2), T0 + dt.timedelta(minutes=3, seconds=59)
        s = c.get("/api/v1/loops/FIC7/series", params={"start": a.isoformat().replace("+00:00", "Z"),
                                                        "end": b.isoformat()})
        assert s.status_code == 200, s.text
        assert s.json()["n"] == 120 and s.json()["t"][0] == a.timestamp() and s.json()["t"][-1] == b.timestamp()
        # a stamp without a zone is UTC (as the upload read the file's stamps); seconds still work
        naive = c.get("/api/v1/loops/FIC7/series", params={"start": "2026-03-01 08:02:00",
                                                            "end": str(b.timestamp())}).json()
        assert naive["n"] == 120 and naive["t"] == s.json()["t"]
        rel = c.get("/api/v1/loops/REL1/series", params={"start": 10, "end": 19}).json()
        assert rel["clock"] == "relative" and rel["n"] == 10

        bad = c.get("/api/v1/loops/FIC7/series", params={"start": "yesterday noon"})
        assert bad.status_code == 422
        err = bad.json()["detail"][0]
        assert err["loc"] == ["query", "start"] and "ISO 8601" in err["msg"] and "'yesterday noon'" in err["msg"]
        assert c.get("/api/v1/loops/FIC7/series", params={"end": "nan"}).json()["detail"][0]["loc"] == ["query", "end"]
        # ISO on a loop without calendar time: told, not an empty answer
        r = c.get("/api/v1/loops/REL1/series", params={"start": "2026-03-01T08:00:00Z"})
        assert r.status_code == 422 and "no calendar time stamps" in r.json()["detail"][0]["msg"]
        late = c.get("/api/v1/loops/FIC7/series", params={"start": b.isoformat(), "end": a.isoformat()})
        assert late.status_code == 422 and late.json()["detail"][0]["loc"] == ["query", "end"]


def test_report_and_episodes_carry_plant_time(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}", analyse=quick) as c:
        r = _upload(c, ("FIC7.csv", _iso_csv(ts=2.0)), ("REL1.csv", _rel_csv(n=300, t0=1000.0)))
        wait_job(c, r.json()["job_id"])
        rep = c.get("/api/v1/loops/FIC7/report").json()
        assert rep["time"]["clock"] == "plant" and rep["time"]["start_at"] == "2026-03-01T08:00:00.000Z"
        assert rep["time"]["end_at"] == "2026-03-01T08:19:58.000Z" and rep["time"]["span"] == "20.0 min"
        ep = c.get("/api/v1/loops/FIC7/plots").json()["stickslip"]["episodes"][0]
        start = T0 + dt.timedelta(seconds=2.0 * EPISODE[0])
        assert ep["start_at"] == start.strftime("%Y-%m-%dT%H:%M:%S.000Z") and ep["t_start"] == start.timestamp()
        assert ep["t_stop"] - ep["t_start"] == 2.0 * (EPISODE[1] - EPISODE[0]) and ep["lasted"] == "62 s"
        # the episode is on the trend: /series at its start holds the sample
        s = c.get("/api/v1/loops/FIC7/series", params={"start": ep["start_at"], "end": ep["stop_at"]}).json()
        assert s["t"][0] == ep["t_start"] and s["n"] == EPISODE[1] - EPISODE[0] + 1
        rel = c.get("/api/v1/loops/REL1/plots").json()["stickslip"]["episodes"][0]
        assert rel["start_at"] is None and rel["t_start"] == 1000.0 + EPISODE[0]
        assert c.get("/api/v1/loops/REL1/report").json()["time"]["span"] == "5.0 min"
        # the CSV export says where each loop's analysed data lie, in its own time
        rows = {ln.split(",")[0]: ln.split(",") for ln in c.get("/api/v1/loops.csv").text.splitlines()}
        assert rows["loop"][-2:] == ["data_from", "data_to"]
        assert rows["FIC7"][-2:] == ["2026-03-01T08:00:00.000Z", "2026-03-01T08:19:58.000Z"]
        assert rows["REL1"][-2:] == ["1000", "1299"]
        # the HTML export draws the trend on a date axis and lists the episode in plant time
        html = c.get("/api/v1/loops/FIC7/export.html").text
        assert "start (UTC)" in html and "2026-03-01T08:03:20.000Z" in html and "time (UTC)" in html


def test_an_append_after_a_long_gap_is_refused_or_stored_as_missing_when_asked(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}", analyse=quick, max_interp_gap_s=60.0) as c:
        wait_job(c, _upload(c, ("L1.csv", _rel_csv(n=1200))).json()["job_id"])
        body = "t,sp,pv,op\n5000,50,50.1,40.2\n"
        r = c.post("/api/v1/loops/L1/samples", content=body, headers={"Content-Type": "text/csv"})
        assert r.status_code == 422, r.text
        msg = r.json()["detail"]
        assert "t = 5000 s" in msg and "t = 1199 s" in msg and "63.4 min" in msg and "allow_gap=true" in msg
        assert c.get("/api/v1/loops/L1/series").json()["n"] == 1200, "nothing may be stored"
        r = c.post("/api/v1/loops/L1/samples", params={"allow_gap": "true"}, content=body,
                   headers={"Content-Type": "text/csv"})
        assert r.status_code == 202, r.text
        out = r.json()
        assert out["appended"] == 3801 and out["missing"] == 3800
        assert any("3800 samples between are stored as missing" in n for n in out["notes"])
        # a short step is filled, and said
        r = c.post("/api/v1/loops/L1/samples", content="t,sp,pv,op\n5030,50,50.0,40.0\n",
                   headers={"Content-Type": "text/csv"})
        assert r.status_code == 202 and r.json()["missing"] == 0
        assert any("29 samples between are interpolated" in n for n in r.json()["notes"])


def test_an_upload_says_which_loops_it_replaces(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}", analyse=quick) as c:
        first = _upload(c, ("CHEM1.csv", _rel_csv()))
        assert first.json()["replaced"] == [] and not first.json()["files"][0]["notes"]
        wait_job(c, first.json()["job_id"])
        again = _upload(c, ("CHEM1.csv", _rel_csv(n=200)), ("CHEM2.csv", _rel_csv()))
        assert again.json()["replaced"] == ["CHEM1"]
        notes = {f["file"]: f["notes"] for f in again.json()["files"]}
        assert any("'CHEM1' already existed" in n for n in notes["CHEM1.csv"]) and not notes["CHEM2.csv"]


def test_an_upload_with_t_in_milliseconds_is_read_as_seconds_and_says_so(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}", analyse=quick) as c:
        ms = 1_780_000_000_000 + 1000 * np.arange(300)
        rows = ["t,sp,pv,op"] + [f"{t},50,{50 + np.sin(i / 5):.4f},{40 + np.cos(i / 5):.4f}" for i, t in enumerate(ms)]
        r = _upload(c, ("MS1.csv", ("\n".join(rows) + "\n").encode()))
        assert r.status_code == 202, r.text
        assert any("Unix milliseconds" in n for n in r.json()["files"][0]["notes"])
        wait_job(c, r.json()["job_id"])
        s = c.get("/api/v1/loops/MS1/series").json()
        assert s["ts"] == 1.0 and s["clock"] == "plant" and s["t"][0] == 1_780_000_000.0


def test_openapi_types_the_report_and_documents_415(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}", analyse=quick) as c:
        doc = c.get("/openapi.json").json()
        ok = doc["paths"]["/api/v1/loops/{loop}/report"]["get"]["responses"]["200"]["content"]["application/json"]
        assert ok["schema"] == {"$ref": "#/components/schemas/Report"}
        sch = doc["components"]["schemas"]
        rep = sch["Report"]["properties"]
        for key in ("reason", "score", "evidence", "stickslip", "failures", "probability", "marginal", "time"):
            assert key in rep, key
        assert "S_source" in sch["Quantification"]["properties"]
        assert {"measured", "withheld", "predicted"} <= set(sch["Compensation"]["properties"])
        assert {"type": "null"} in sch["Quantification"]["properties"]["J"]["anyOf"]
        assert sch["Report"].get("additionalProperties") is True
        assert "415" in doc["paths"]["/api/v1/datasets"]["post"]["responses"]
        r = c.post("/api/v1/datasets", content=b"t,pv,op\n", headers={"Content-Type": "text/csv"})
        assert r.status_code == 415


def test_triage_sorts_by_severity_and_verdict_both_ways(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}", analyse=quick) as c:
        names = ["H1", "S2", "I1", "S9", "H0"]
        wait_job(c, _upload(c, *[(f"{n}.csv", _rel_csv()) for n in names]).json()["job_id"])

        def order(sort: str) -> list[str]:
            return [x["loop"] for x in c.get("/api/v1/loops", params={"sort": sort}).json()["loops"]]

        assert order("severity") == ["S9", "S2", "I1", "H0", "H1"]
        assert order("-severity") == ["H0", "H1", "I1", "S2", "S9"]
        assert order("verdict") == ["S2", "S9", "I1", "H0", "H1"]
        assert order("-verdict") == ["H0", "H1", "I1", "S2", "S9"]
        assert "healthiest first" in c.get("/openapi.json").text


def test_mapping_hints_name_the_api_field_not_the_cli_flag(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}", analyse=quick) as c:
        r = _upload(c, ("onlypv.csv", b"t,pv,x\n0,1,2\n1,2,3\n"))
        msg = r.json()["detail"]
        assert r.status_code == 422 and "--map" not in msg
        assert 'set the column mapping {"op": "..."} (the form field `mapping`; in the dashboard' in msg
        wait_job(c, _upload(c, ("L1.csv", _rel_csv())).json()["job_id"])
        r = c.post("/api/v1/loops/L1/samples", content="timestamp,tag,value\n2026-01-01T00:00:00Z,FOO,1\n",
                   headers={"Content-Type": "text/csv"})
        msg = r.json()["detail"]
        assert r.status_code == 422 and "--map" not in msg and "the query parameter `mapping`" in msg, msg


@pytest.mark.slow
def test_a_real_report_fits_the_documented_schema(tmp_path: pathlib.Path) -> None:
    from app.schemas import Report

    with app_client(tmp_path, f"sqlite:///{tmp_path / 'p.db'}") as c:
        wait_job(c, _upload(c, ("FC1.csv", stiction_csv(3, n=1500))).json()["job_id"], timeout=300)
        rep = c.get("/api/v1/loops/FC1/report", params={"plots": 1}).json()
        Report.model_validate(rep)
        assert rep["time"]["clock"] == "relative" and rep["time"]["span"] == "25.0 min"
