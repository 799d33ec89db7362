"""Where the service path's work runs (issue 19.3): the workers read and parse, the server schedules.

Workers that see the server's data directory (the in-process cluster of these tests does)
parse the uploaded files (all sizes here: ``PARSE_ON_WORKERS_BYTES`` set to 0) and read each
loop's samples themselves, and the server stores the
text and columns they return. Workers that do not see it (``app.jobs.sees_data`` patched to
say so) get the samples shipped, and the server parses the files: the same loops and
verdicts either way, and a worker that stops seeing the directory mid-job makes the server
ship that loop instead of failing it. ``GET /metrics`` says where the CPU went.
"""

from __future__ import annotations

import pathlib
import re

import pytest

from tests.app.conftest import app_client, noise_csv, stiction_csv, wait_job


def _cpu(c) -> dict[str, float]:  # noqa: ANN001 - TestClient
    text = c.get("/metrics").text
    return {f"{m[1]} {m[2]}": float(m[3]) for m in re.finditer(
        r'^loopscope_cpu_seconds_total\{process="([^"]+)",step="([^"]+)"\} (\S+)$', text, re.M)}


def _upload(c, *named: tuple[str, bytes]):  # noqa: ANN001, ANN202
    return c.post("/api/v1/datasets", files=[("files", (n, b, "text/csv")) for n, b in named])


def _ready(c) -> None:  # noqa: ANN001
    """Wait until the runner has asked its workers whether they see the data directory."""
    import time

    deadline = time.monotonic() + 60
    while c.app.state.runner.shared is None and time.monotonic() < deadline:
        time.sleep(0.05)


@pytest.mark.parametrize("shared", [True, False], ids=["workers-see-the-data", "samples-shipped"])
def test_a_sticky_valve_is_found_whoever_reads_the_data(tmp_path: pathlib.Path, db_url: str,
                                                        monkeypatch: pytest.MonkeyPatch, shared: bool) -> None:
    monkeypatch.setattr("app.jobs.PARSE_ON_WORKERS_BYTES", 0)  # these small files too
    if not shared:
        monkeypatch.setattr("app.jobs.sees_data", lambda *_a: False)
    with app_client(tmp_path, db_url) as c:
        _ready(c)
        assert c.app.state.runner.shared is shared
        r = _upload(c, ("FIC1.csv", stiction_csv(5)), ("FIC2.csv", noise_csv(6)))
        assert r.status_code == 202, r.text
        assert r.json()["loops"] == ["FIC1", "FIC2"]
        job = wait_job(c, r.json()["job_id"])
        assert job["state"] == "done", job
        assert c.get("/api/v1/loops/FIC1/report").json()["verdict"] == "stiction"
        assert c.get("/api/v1/loops/FIC2/report").json()["verdict"] != "stiction"
        rows = {x["loop"]: x for x in c.get("/api/v1/loops").json()["loops"]}
        assert rows["FIC1"]["verdict"] == "stiction" and rows["FIC1"]["S"] > 0  # the columns the worker made
        cpu = _cpu(c)
    here, there = ("worker", "server") if shared else ("server", "worker")
    assert cpu.get(f"{here} parse", 0) > 0 and cpu.get(f"{there} parse", 0) == 0, cpu
    assert cpu.get(f"{here} load", 0) > 0 and cpu.get(f"{there} load", 0) == 0, cpu
    assert cpu["worker analyse"] > 0 and cpu["server store"] > 0 and cpu["server receive"] > 0, cpu


def test_a_worker_that_stops_seeing_the_data_gets_the_samples(tmp_path: pathlib.Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    from app.jobs import JobRunner

    with app_client(tmp_path, f"sqlite:///{tmp_path / 'f.db'}") as c:
        old = c.app.state.runner
        old.stop()  # nothing is analysed until the runner below starts
        r = _upload(c, ("FIC3.csv", stiction_csv(7)))
        assert r.status_code == 202, r.text
        # the probe passed, then the volume went away from the workers
        monkeypatch.setattr(JobRunner, "_probe_share", lambda self: None)
        monkeypatch.setattr("app.jobs.sees_data", lambda *_a: False)
        runner = JobRunner(old.store, old.files, scheduler=None, threads=2, metrics=c.app.state.metrics,
                           poll_s=0.05)
        runner.shared = True
        before = _cpu(c).get("server load", 0.0)
        runner.start()
        try:
            job = wait_job(c, r.json()["job_id"])
        finally:
            runner.stop()
        assert job["state"] == "done", job
        assert runner.shared is False
        assert _cpu(c).get("server load", 0.0) > before  # the server read and shipped the samples
        assert c.get("/api/v1/loops/FIC3/report").json()["verdict"] == "stiction"


def test_files_parsed_on_the_workers_share_one_samples_limit(tmp_path: pathlib.Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # each file alone fits LOOPSCOPE_MAX_UPLOAD_SAMPLES, the two together do not: 413 naming the
    # second file, and nothing of the upload is kept
    monkeypatch.setattr("app.jobs.PARSE_ON_WORKERS_BYTES", 0)
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'l.db'}", max_upload_samples=3000) as c:
        _ready(c)
        assert c.app.state.runner.shared is True
        r = _upload(c, ("A1.csv", noise_csv(1, 2000)), ("A2.csv", noise_csv(2, 2000)))
        assert r.status_code == 413, r.text
        detail = r.json()["detail"]
        assert "A2.csv" in detail and "LOOPSCOPE_MAX_UPLOAD_SAMPLES" in detail and "1000 samples left" in detail
        assert c.get("/api/v1/loops").json()["total"] == 0
        assert not list((tmp_path / "data" / "loops").glob("*/*"))
        assert _upload(c, ("A1.csv", noise_csv(1, 2000))).status_code == 202
