"""The REST API through TestClient, on SQLite and on PostgreSQL (CONTRACT section 5)."""

from __future__ import annotations

import errno
import importlib.util
import json
import os
import pathlib

import pytest

from tests.app.conftest import ADMIN, _csv, app_client, noise_csv, stiction_csv, wait_job

REPORT_KEYS = ("loop", "n", "ts", "verdict", "cause", "data_quality", "oscillation", "nonlinearity",
               "yamashita", "quantification", "compensation", "model_check")


def _upload(c, *files: tuple[str, bytes], **data: str):  # noqa: ANN001, ANN202
    return c.post("/api/v1/datasets", files=[("files", (n, b, "text/csv")) for n, b in files], data=data)


def test_upload_job_list_report_history_series(tmp_path: pathlib.Path, db_url: str) -> None:
    with app_client(tmp_path, db_url) as c:
        r = _upload(c, ("FC101.csv", stiction_csv(1)), ("FC102.csv", noise_csv(2)), loop_type="flow")
        assert r.status_code == 202, r.text
        body = r.json()
        assert sorted(body["loops"]) == ["FC101", "FC102"] and body["dataset_id"] and body["job_id"]
        job = wait_job(c, body["job_id"])
        assert job["state"] == "done", job
        assert job["progress"] == 1.0 and job["error"] is None
        assert {x["loop"]: x["state"] for x in job["loops"]} == {"FC101": "done", "FC102": "done"}

        tri = c.get("/api/v1/loops").json()
        assert tri["total"] == 2
        row = {x["loop"]: x for x in tri["loops"]}
        assert set(row["FC101"]) == {"loop", "verdict", "cause", "S", "period", "probability", "warnings",
                                     "marginal", "marginal_reasons", "analysed_at"}
        # The hidden effect: the simulated sticky valve is found and sorts first (severity).
        assert row["FC101"]["verdict"] == "stiction" and tri["loops"][0]["loop"] == "FC101"
        assert row["FC101"]["S"] is not None and row["FC101"]["S"] > 1.0
        assert row["FC101"]["probability"] > row["FC102"]["probability"]

        r = c.get("/api/v1/loops/FC101/report")
        rep = r.json()
        for k in REPORT_KEYS:
            assert k in rep, k
        assert rep["loop"] == "FC101" and rep["n"] == 2000
        # The plot arrays are not in the report by default: they come from /plots or ?plots=1,
        # the same analysis's, and are most of the bytes.
        assert "plots" not in rep and len(r.content) < 16_000
        full = c.get("/api/v1/loops/FC101/report", params={"plots": 1})
        pl = c.get("/api/v1/loops/FC101/plots", params={"analysis_id": r.headers["X-Analysis-Id"]})
        assert pl.status_code == 200 and pl.headers["X-Analysis-Id"] == r.headers["X-Analysis-Id"]
        assert full.json()["plots"] == pl.json() and {k: v for k, v in full.json().items() if k != "plots"} == rep
        assert {"phase", "bicoherence", "yamashita", "model_check", "evidence", "stickslip"} <= set(pl.json())
        assert len(pl.content) > 5 * len(r.content)
        assert c.get("/api/v1/loops/NOPE/plots").status_code == 404
        assert c.get("/api/v1/loops/FC101/plots", params={"analysis_id": 999999}).status_code == 404

        hist = c.get("/api/v1/loops/FC101/history").json()
        assert len(hist["history"]) == 1 and hist["history"][0]["verdict"] == rep["verdict"]

        s = c.get("/api/v1/loops/FC101/series", params={"max_points": 200}).json()
        assert s["n"] == 2000 and s["downsampled"] and 0 < len(s["t"]) <= 200
        assert len(s["pv"]) == len(s["t"]) == len(s["op"])
        s2 = c.get("/api/v1/loops/FC101/series", params={"start": 100, "end": 199}).json()
        assert s2["n"] == 100 and s2["t"][0] == 100.0

        # Filters and paging of the triage list.
        assert c.get("/api/v1/loops", params={"q": "102"}).json()["total"] == 1
        assert c.get("/api/v1/loops", params={"verdict": "stiction"}).json()["loops"][0]["loop"] == "FC101"
        assert len(c.get("/api/v1/loops", params={"limit": 1, "offset": 1, "sort": "loop"}).json()["loops"]) == 1
        assert c.get("/api/v1/loops", params={"sort": "nonsense"}).status_code == 422
        assert c.get("/api/v1/loops/NOPE/report").status_code == 404


def _stuck_csv(seed: int = 0, n: int = 2000) -> bytes:
    """A valve stuck for good, no MV: PV only noise below SP while the PI's integral winds OP up."""
    import numpy as np

    rng = np.random.default_rng(seed)
    pv = 50 + 0.4 * rng.standard_normal(n)
    e = 51.0 - pv
    op = np.clip(40.0 + np.cumsum(0.02 * e) + 0.15 * e, 0.0, 100.0)
    return _csv(np.arange(n, dtype=float), np.full(n, 51.0), pv, op)


def test_triage_filters_and_counts_stuck_valves(tmp_path: pathlib.Path, db_url: str) -> None:
    with app_client(tmp_path, db_url) as c:
        r = _upload(c, ("FC201.csv", _stuck_csv(3)), ("FC202.csv", noise_csv(4)))
        assert wait_job(c, r.json()["job_id"])["state"] == "done"
        stuck = c.get("/api/v1/loops", params={"cause": "stuck_valve_or_dead_instrument"}).json()
        assert stuck["total"] == 1 and stuck["loops"][0]["loop"] == "FC201"
        assert stuck["loops"][0]["verdict"] == "inconclusive"
        assert c.get("/api/v1/loops", params={"cause": "none"}).json()["loops"][0]["loop"] == "FC202"
        assert c.get("/api/v1/loops", params={"cause": "nonsense"}).status_code == 422
        csv_rows = c.get("/api/v1/loops.csv", params={"cause": "stuck_valve_or_dead_instrument"}).text.splitlines()
        assert len(csv_rows) == 2 and csv_rows[1].startswith("FC201,")
        rep = c.get("/api/v1/loops/FC201/report").json()
        assert rep["cause"] == "stuck_valve_or_dead_instrument" and "check the instrument" in rep["reason"]


def test_append_csv_and_pi_webapi_requeue_rolling_analysis(tmp_path: pathlib.Path, db_url: str) -> None:
    with app_client(tmp_path, db_url, rolling_window_s=1500.0) as c:
        r = _upload(c, ("FC7.csv", stiction_csv(7)))
        wait_job(c, r.json()["job_id"])
        more = stiction_csv(8, n=600, t0=2000.0).decode().splitlines()
        body = "\n".join(more) + "\n"
        r = c.post("/api/v1/loops/FC7/samples", content=body, headers={"Content-Type": "text/csv"})
        assert r.status_code == 202, r.text
        assert r.json()["appended"] == 600 and r.json()["n"] == 2600
        job = wait_job(c, r.json()["job_id"])
        assert job["state"] == "done" and job["kind"] == "rolling"
        hist = c.get("/api/v1/loops/FC7/history").json()["history"]
        assert [h["kind"] for h in hist] == ["upload", "rolling"]
        # The rolling analysis covers the latest window only.
        assert hist[1]["t_end"] == 2599.0 and hist[1]["t_start"] >= 2599.0 - 1500.0 - 1
        # A retried push of the same rows adds nothing and queues nothing.
        again = c.post("/api/v1/loops/FC7/samples", content=body, headers={"Content-Type": "text/csv"})
        assert again.status_code == 202 and again.json()["appended"] == 0 and again.json()["job_id"] is None

        # PI Web API streamsets/recorded body, as-is; a bad value is missing, not fatal.
        def stream(role: str, v0: float) -> dict:
            items = [{"Timestamp": f"1970-01-01T00:{(2600 + k) // 60:02d}:{(2600 + k) % 60:02d}Z",
                      "Value": v0 + (k % 7), "Good": True} for k in range(120)]
            items[5] = {"Timestamp": items[5]["Timestamp"], "Value": {"Name": "I/O Timeout"}, "Good": False}
            return {"Name": f"FC7.{role}", "WebId": f"w-{role}", "Items": items}

        pi = {"Items": [stream("PV", 50.0), stream("OP", 40.0), stream("SP", 50.0)]}
        r = c.post("/api/v1/loops/FC7/samples", content=json.dumps(pi), headers={"Content-Type": "application/json"})
        assert r.status_code == 202, r.text
        assert r.json()["appended"] == 120 and r.json()["n"] == 2720
        s = c.get("/api/v1/loops/FC7/series", params={"start": 2600, "max_points": 10000}).json()
        assert s["n"] == 120
        assert c.post("/api/v1/loops/FC7/samples", content=b"{not json",
                      headers={"Content-Type": "application/json"}).status_code == 422
        assert c.post("/api/v1/loops/NOPE/samples", content=body).status_code == 404


def test_auth_401_403_and_rate_limit(tmp_path: pathlib.Path, db_url: str) -> None:
    from app.auth import TokenService

    with app_client(tmp_path, db_url, auth_fail_limit=8) as c:
        ro = TokenService(c.app.state.store).create("read-only", "test")
        anon = {"Authorization": ""}
        for method, path in [("get", "/api/v1/loops"), ("get", "/api/v1/loops/X/report"),
                             ("get", "/api/v1/jobs/abc"), ("post", "/api/v1/datasets"),
                             ("post", "/api/v1/loops/X/samples")]:
            assert getattr(c, method)(path, headers=anon).status_code == 401, path
        rh = {"Authorization": f"Bearer {ro}"}
        assert c.get("/api/v1/loops", headers=rh).status_code == 200
        assert c.post("/api/v1/datasets", headers=rh, files=[("files", ("a.csv", noise_csv(), "text/csv"))]
                      ).status_code == 403
        assert c.post("/api/v1/loops/X/samples", headers=rh, content=b"t,pv\n").status_code == 403
        # Liveness and the dashboard need no token.
        assert c.get("/healthz", headers=anon).status_code == 200
        # Repeated bad tokens from one address: 429 for failing credentials, never for a good token.
        codes = [c.get("/api/v1/loops", headers={"Authorization": "Bearer wrong"}).status_code for _ in range(6)]
        assert codes[:3] == [401] * 3 and codes[-1] == 429
        blocked = c.get("/api/v1/loops", headers={"Authorization": "Bearer other"})
        assert blocked.status_code == 429 and int(blocked.headers["Retry-After"]) >= 1
        assert c.get("/api/v1/loops").status_code == 200


def test_size_limits_and_bad_files(tmp_path: pathlib.Path, db_url: str) -> None:
    with app_client(tmp_path, db_url, max_upload_bytes=100_000, max_parts=5) as c:
        big = noise_csv(n=6000)
        assert len(big) > 100_000
        r = _upload(c, ("big.csv", big))
        assert r.status_code == 413 and "limit" in r.json()["detail"]
        r = _upload(c, *[(f"f{i}.csv", b"t,pv,op\n") for i in range(6)])
        assert r.status_code == 413 and "too many parts" in r.json()["detail"]
        r = _upload(c, ("empty.csv", b""), ("bin.csv", b"\x00\x01\x02garbage"))
        assert r.status_code == 422
        detail = r.json()["detail"]
        assert "empty.csv" in detail and "bin.csv" in detail
        # One bad file does not sink the good one.
        r = _upload(c, ("good.csv", noise_csv(3)), ("bad.csv", b"a;b\n1;2\n"))
        assert r.status_code == 202 and r.json()["loops"] == ["good"]
        outcome = {f["file"]: f for f in r.json()["files"]}
        assert outcome["bad.csv"]["error"] and outcome["good.csv"]["error"] is None
        r = c.post("/api/v1/loops/good/samples", content=big, headers={"Content-Type": "text/csv"})
        assert r.status_code == 413
        assert _upload(c, ("x.csv", noise_csv()), mapping="{nope").status_code == 422
        assert _upload(c, ("x.csv", noise_csv()), ts="-1").status_code == 422
        assert _upload(c, ("x.csv", noise_csv()), loop_type="gas").status_code == 422
        assert c.post("/api/v1/datasets", json={"files": []}).status_code == 415
        assert c.post("/api/v1/datasets", data={"ts": "1"}).status_code in (415, 422)


def test_hostile_file_names_are_neutralised(tmp_path: pathlib.Path, db_url: str) -> None:
    with app_client(tmp_path, db_url) as c:
        names = ["../../../../tmp/evil.csv", "a\x00b.csv", "x" * 5000 + ".csv", "..\\..\\win.csv"]
        r = _upload(c, *[(n, noise_csv(i)) for i, n in enumerate(names)])
        assert r.status_code == 202, r.text
        shown = [f["file"] for f in r.json()["files"]]
        assert all("/" not in s and "\\" not in s and "\x00" not in s and len(s) <= 100 for s in shown)
        assert not (tmp_path / "evil.csv").exists() and not pathlib.Path("/tmp/evil.csv").exists()
        wait_job(c, r.json()["job_id"])


def test_a_failing_loop_fails_alone(tmp_path: pathlib.Path, db_url: str) -> None:
    from app.jobs import analyse_loop

    def flaky(loop):  # noqa: ANN001, ANN202 - the engine failing on one loop
        if loop.name.startswith("BAD"):
            raise RuntimeError("engine exploded on purpose")
        return analyse_loop(loop)

    with app_client(tmp_path, db_url, analyse=flaky) as c:
        r = _upload(c, ("BAD1.csv", noise_csv(1)), ("OK1.csv", noise_csv(2)))
        job = wait_job(c, r.json()["job_id"])
        assert job["state"] == "done" and job["progress"] == 1.0
        assert "BAD1" in job["error"] and "exploded" in job["error"]
        states = {x["loop"]: x["state"] for x in job["loops"]}
        assert states == {"BAD1": "failed", "OK1": "done"}
        assert c.get("/api/v1/loops/OK1/report").status_code == 200
        assert c.get("/api/v1/loops/BAD1/report").status_code == 409


def test_disk_full_gives_507_and_stores_nothing(tmp_path: pathlib.Path, db_url: str,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from app.store import LoopFiles

    with app_client(tmp_path, db_url) as c:
        def full(*_a, **_k):  # noqa: ANN002, ANN003, ANN202
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(LoopFiles, "write_part", full)
        r = _upload(c, ("FULL.csv", noise_csv()))
        assert r.status_code == 507 and "full" in r.json()["detail"]
        monkeypatch.undo()
        assert c.get("/api/v1/loops").json()["total"] == 0
        assert _upload(c, ("FULL.csv", noise_csv())).status_code == 202


def test_database_gone_gives_503_and_recovers(tmp_path: pathlib.Path) -> None:
    db = tmp_path / "db" / "loopscope.db"
    with app_client(tmp_path, f"sqlite:///{db}") as c:
        assert c.get("/api/v1/loops").status_code == 200
        moved = tmp_path / "moved"
        moved.mkdir()
        for p in db.parent.iterdir():
            p.rename(moved / p.name)
        c.app.state.store.engine.dispose()
        db.parent.chmod(0o500)  # the database cannot even be re-created
        try:
            r = c.get("/api/v1/loops")
            assert r.status_code in (401, 503)  # the token lookup itself hits the database
            if r.status_code == 401:
                pytest.fail("a database outage must not look like a bad token")
        finally:
            db.parent.chmod(0o700)
        for p in moved.iterdir():
            p.rename(db.parent / p.name)
        c.app.state.store.engine.dispose()
        assert c.get("/api/v1/loops").status_code == 200
        assert c.get("/readyz").json()["database"] == "ok"


def test_health_ready_metrics_openapi(tmp_path: pathlib.Path, db_url: str) -> None:
    with app_client(tmp_path, db_url) as c:
        assert c.get("/healthz").json() == {"status": "ok"}
        rd = c.get("/readyz")
        assert rd.status_code == 200 and rd.json()["status"] == "ready"
        c.get("/api/v1/loops")
        m = c.get("/metrics").text
        assert 'loopscope_http_requests_total{method="GET",route="/api/v1/loops",status="200"}' in m
        assert "loopscope_analysis_seconds" in m and "loopscope_jobs_by_state" in m
        spec = c.get("/openapi.json").json()
        for path in ("/api/v1/datasets", "/api/v1/loops/{loop}/samples", "/api/v1/jobs/{job_id}",
                     "/api/v1/loops", "/api/v1/loops/{loop}/report", "/api/v1/loops/{loop}/plots", "/api/v1/loops/{loop}/series",
                     "/api/v1/loops/{loop}/history", "/healthz", "/readyz"):
            assert path in spec["paths"], path
        assert "multipart/form-data" in spec["paths"]["/api/v1/datasets"]["post"]["requestBody"]["content"]
        # No CORS by default, and a token in the URL never leaks through Referer.
        r = c.get("/api/v1/loops", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in r.headers
        assert r.headers["referrer-policy"] == "no-referrer"
        assert c.get("/static/vendor/plotly.min.js").status_code == 200
        # The dashboard: triage list at /, deep-linkable loop pages (the page reads ?token= itself).
        for page in ("/", "/?token=abc", "/loops/FC101", "/loops/FC101?token=abc"):
            r = c.get(page, headers={"Authorization": ""})
            assert r.status_code == 200 and r.headers["content-type"].startswith("text/html"), page
        # The other parts' routers are mounted when their modules exist.
        for mod, path in (("app.routers.whatif", "/api/v1/loops/{loop}/whatif"),
                          ("app.routers.exports", "/api/v1/loops.csv")):
            if importlib.util.find_spec(mod) is not None:
                assert path in spec["paths"], path
        assert c.post("/api/v1/loops/X/whatif", content=b"x" * 2_000_000,
                      headers={"Content-Type": "application/json"}).status_code == 413


def test_schema_matches_migrations_and_settings_refuse_nonsense(tmp_path: pathlib.Path, db_url: str) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from app.settings import Settings, SettingsError
    from app.store import Store, metadata

    store = Store(db_url)
    store.migrate()
    with store.engine.connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn), metadata) == []
    store.dispose()
    base = {"db_url": db_url, "data_dir": tmp_path / "d"}
    for bad in ({"max_upload_bytes": -1}, {"port": 0}, {"db_url": "not a url"}, {"admin_token": "short"},
                {"rolling_window_s": 0.0}, {"scheduler": "nonsense"}):
        with pytest.raises(SettingsError):
            Settings(**{**base, **bad}).validate()
    if os.geteuid() == 0:  # root writes anywhere: the check cannot be provoked
        return
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(SettingsError, match="not writable"):
            Settings(**{**base, "data_dir": ro}).validate()
    finally:
        ro.chmod(0o700)


def test_token_create_command(tmp_path: pathlib.Path, db_url: str, capsys: pytest.CaptureFixture) -> None:
    import argparse

    from app.serve_cmd import run_token

    assert run_token(argparse.Namespace(db=db_url, read_only=True)) == 0
    token = capsys.readouterr().out.strip().splitlines()[0]
    with app_client(tmp_path, db_url) as c:
        h = {"Authorization": f"Bearer {token}"}
        assert c.get("/api/v1/loops", headers=h).status_code == 200
        assert _upload(c, ("a.csv", noise_csv())).status_code == 202  # the admin still can
        assert c.post("/api/v1/datasets", headers=h, files=[("files", ("a.csv", noise_csv(), "text/csv"))]
                      ).status_code == 403
        # Only the digest is stored.
        from sqlalchemy import text

        with c.app.state.store.engine.connect() as conn:
            stored = [r[0] for r in conn.execute(text("SELECT digest FROM tokens"))]
        assert token not in stored and ADMIN not in stored


def test_long_loops_are_analysed_on_their_latest_window(tmp_path: pathlib.Path, db_url: str) -> None:
    with app_client(tmp_path, db_url, max_analysis_samples=1500) as c:
        r = _upload(c, ("LONG.csv", stiction_csv(5, n=4000)))
        assert wait_job(c, r.json()["job_id"])["state"] == "done"
        rep = c.get("/api/v1/loops/LONG/report").json()
        assert rep["n"] == 1500
        assert any("latest 1500" in w for w in rep["data_quality"]["warnings"])
        h = c.get("/api/v1/loops/LONG/history").json()["history"][0]
        assert (h["t_start"], h["t_end"]) == (2500.0, 3999.0)
        assert c.get("/api/v1/loops/LONG/series", params={"max_points": 100000}).json()["n"] == 4000
