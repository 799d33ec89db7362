"""Bounded resources under hostile data (issue 20, findings 2, 3, 4), against one real server.

One ``loopscope serve`` with the default limits takes the adversarial inputs of the
issue one after the other while a thread samples its resident memory; the last test
requires that it never reached 1.5 GB:

* a multipart upload cut before its closing boundary, mid-row: 400, nothing stored;
* a 16-loop long-format CSV whose few rows span 4.9 M s: 413 (LOOPSCOPE_MAX_UPLOAD_SAMPLES),
  nothing stored; a one-loop file with a 28 h hole: accepted, the hole stays a gap;
* appends: a row 2 M samples ahead is refused (413) and the loop is unchanged; a 10 h hole
  stays a gap; appends of 1 M samples each grow a loop to LOOPSCOPE_MAX_LOOP_SAMPLES, the
  next one is refused and the loop is unchanged; the whole series and the HTML export of that
  10 M-sample loop are read window by window;
* a PI Web API body of 300,000 duplicate streams: 422 at once (LOOPSCOPE_MAX_PI_STREAMS).
"""

from __future__ import annotations

import io
import json
import threading
import time
import uuid
from collections.abc import Iterator

import numpy as np
import psutil
import pytest

from tests.app.conftest import ADMIN, Server, noise_csv, wait_job

pytestmark = pytest.mark.slow

RSS_LIMIT_MB = 1500.0
CSV = {"Content-Type": "text/csv"}


class RssSampler:
    """The largest resident set of a process, sampled every 50 ms in a thread."""

    def __init__(self, pid: int) -> None:
        self.proc = psutil.Process(pid)
        self.max_mb = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.max_mb = max(self.max_mb, self.proc.memory_info().rss / 1e6)
            except psutil.Error:
                return
            self._stop.wait(0.05)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(5)
        return self.max_mb


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, RssSampler]]:
    tmp = tmp_path_factory.mktemp("limits")
    srv = Server(tmp, f"sqlite:///{tmp / 'var' / 'loopscope.db'}").start()
    sampler = RssSampler(srv.proc.pid)
    try:
        yield srv, sampler
    finally:
        sampler.stop()
        srv.stop()


def total_loops(c) -> int:  # noqa: ANN001 - httpx.Client
    return c.get("/api/v1/loops", params={"limit": 1}).json()["total"]


def upload_loop(c, name: str, n: int = 3000) -> None:  # noqa: ANN001
    r = c.post("/api/v1/datasets", files=[("files", (f"{name}.csv", noise_csv(1, n), "text/csv"))])
    assert r.status_code == 202, r.text
    assert wait_job(c, r.json()["job_id"], 120)["state"] == "done"


def series(c, loop: str, **params: float) -> dict:  # noqa: ANN001
    r = c.get(f"/api/v1/loops/{loop}/series", params={"max_points": 2000, **params})
    assert r.status_code == 200, r.text
    return r.json()


def stored_dirs(srv: Server) -> set[str]:
    root = srv.tmp / "data" / "loops"
    return {str(p.relative_to(root)) for p in root.glob("*/*")} if root.is_dir() else set()


def test_a_multipart_upload_cut_mid_row_is_refused(hostile) -> None:  # noqa: ANN001
    srv, _ = hostile
    boundary = uuid.uuid4().hex
    body = (f'--{boundary}\r\nContent-Disposition: form-data; name="files"; filename="cut.csv"\r\n'
            "Content-Type: text/csv\r\n\r\n").encode() + noise_csv(2, 3000)
    body = body[: len(body) - 7]  # mid-row, no closing boundary
    with srv.client() as c:
        before = total_loops(c)
        r = c.post("/api/v1/datasets", content=body,
                   headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
        assert r.status_code == 400, r.text
        assert "closing boundary" in r.json()["detail"]
        assert total_loops(c) == before
    assert list((srv.tmp / "data" / "tmp").iterdir()) == []


def sparse_long_csv(loops: int, rows: int, span_s: float) -> bytes:
    """Long format: per tag ``rows`` samples at 1 s, then one more at ``span_s``."""
    out = io.StringIO()
    out.write("timestamp,tag,value\n")
    t = np.concatenate([np.arange(rows, dtype=float), [span_s]])
    for k in range(loops):
        for role in ("SP", "PV", "OP"):
            for ti in t:
                out.write(f"{ti:.0f},L{k:02d}.{role},{50 + np.sin(ti):.3f}\n")
    return out.getvalue().encode()


def test_a_few_rows_spanning_millions_of_seconds_are_refused(hostile) -> None:  # noqa: ANN001
    srv, _ = hostile
    body = sparse_long_csv(16, 20, 4.9e6)
    assert len(body) < 60_000
    with srv.client() as c:
        before, dirs = total_loops(c), stored_dirs(srv)
        r = c.post("/api/v1/datasets", files=[("files", ("sparse.csv", body, "text/csv"))])
        assert r.status_code == 413, r.text
        assert "LOOPSCOPE_MAX_UPLOAD_SAMPLES" in r.json()["detail"] and "sparse.csv" in r.json()["detail"]
        assert total_loops(c) == before
    assert stored_dirs(srv) == dirs


def test_a_long_hole_in_an_upload_stays_a_gap(hostile) -> None:  # noqa: ANN001
    srv, _ = hostile
    body = sparse_long_csv(1, 400, 100_000.0)  # 400 s of data, then one row 27.7 h later
    with srv.client() as c:
        r = c.post("/api/v1/datasets", files=[("files", ("holed.csv", body, "text/csv"))])
        assert r.status_code == 202, r.text
        s = series(c, "L00", start=1000, end=99_000)
        assert s["n"] > 90_000 and all(v is None for v in s["pv"]), "the 27.7 h hole was interpolated"
        whole = series(c, "L00")
        assert sum(v is not None for v in whole["pv"]) >= 2


def test_appends_that_jump_far_ahead_are_refused_and_gaps_stay_gaps(hostile) -> None:  # noqa: ANN001
    srv, _ = hostile
    with srv.client() as c:
        upload_loop(c, "JUMP")
        n0 = series(c, "JUMP")["n"]
        r = c.post("/api/v1/loops/JUMP/samples", content=b"t,pv,op\n2002999,1,2\n", headers=CSV)
        assert r.status_code == 413, r.text
        assert "LOOPSCOPE_MAX_APPEND_SAMPLES" in r.json()["detail"]
        assert series(c, "JUMP")["n"] == n0
        # A 10 h hole (over the 8 h interpolation limit) then 100 rows: refused unless the gap is
        # accepted (issue 18 finding 7); then appended, the hole NaN and counted as missing.
        t = 2999 + 36_000 + np.arange(100)
        rows = "".join(f"{ti},{50 + np.sin(ti):.3f},{40 + np.cos(ti):.3f}\n" for ti in t)
        r = c.post("/api/v1/loops/JUMP/samples", content=("t,pv,op\n" + rows).encode(), headers=CSV)
        assert r.status_code == 422 and "allow_gap=true" in r.json()["detail"], r.text
        assert series(c, "JUMP")["n"] == n0
        r = c.post("/api/v1/loops/JUMP/samples?allow_gap=true", content=("t,pv,op\n" + rows).encode(), headers=CSV)
        assert r.status_code == 202, r.text
        assert r.json()["appended"] == 36_099 and r.json()["missing"] == 35_999
        hole = series(c, "JUMP", start=3100, end=2999 + 35_900)
        assert all(v is None for v in hole["pv"]), "the 10 h hole was interpolated"
        tail = series(c, "JUMP", start=2999 + 36_000)
        assert sum(v is not None for v in tail["pv"]) == 100


def test_appends_grow_a_loop_to_the_cap_then_are_refused(hostile) -> None:  # noqa: ANN001
    srv, sampler = hostile
    with srv.client() as c:
        upload_loop(c, "GROW", n=1000)
        t_end, n, refused = 999.0, 1000, None
        for _ in range(12):
            t_end += 1_000_000
            r = c.post("/api/v1/loops/GROW/samples?allow_gap=true", content=f"t,pv,op\n{t_end:.0f},1,2\n".encode(),
                       headers=CSV)
            if r.status_code != 202:
                refused = r
                break
            n += r.json()["appended"]
        assert refused is not None and refused.status_code == 413, refused and refused.text
        assert "LOOPSCOPE_MAX_LOOP_SAMPLES" in refused.json()["detail"]
        assert n <= 10_000_000 and n > 9_000_000, n
        whole = series(c, "GROW")
        assert whole["n"] == n, (whole["n"], n)  # the refused append left the loop as it was
        assert len(whole["t"]) <= 2000
        r = c.get("/api/v1/loops/GROW/export.html")
        assert r.status_code in (200, 409), r.text[:300]
    print(f"server RSS peak so far: {sampler.max_mb:.0f} MB")


def test_a_pi_body_of_300000_duplicate_streams_is_refused_at_once(hostile) -> None:  # noqa: ANN001
    srv, _ = hostile
    item = {"Timestamp": "2026-01-01T00:00:00Z", "Value": 1.0, "Good": True}
    body = json.dumps({"Items": [{"Name": "PI1.PV", "Items": [item]}] * 300_000}).encode()
    with srv.client() as c:
        upload_loop(c, "PI1")
        t = time.monotonic()
        r = c.post("/api/v1/loops/PI1/samples", content=body, headers={"Content-Type": "application/json"})
        took = time.monotonic() - t
        assert r.status_code == 422, r.text
        assert "300000 streams" in r.json()["detail"] and "LOOPSCOPE_MAX_PI_STREAMS" in r.json()["detail"]
        # The loop's appends are not held up: a good one lands at once.
        ok = c.post("/api/v1/loops/PI1/samples", content=b"t,pv,op\n3000,1,2\n3001,1,2\n", headers=CSV)
        assert ok.status_code == 202 and ok.json()["appended"] == 2, ok.text
    print(f"300,000 duplicate PI streams ({len(body) / 1e6:.1f} MB): 422 in {took:.2f} s")


def test_server_memory_stayed_bounded(hostile) -> None:  # noqa: ANN001
    srv, sampler = hostile
    with srv.client() as c:
        assert c.get("/healthz").status_code == 200
    peak = sampler.max_mb
    print(f"server RSS peak through the adversarial tests: {peak:.0f} MB (limit {RSS_LIMIT_MB:.0f})")
    assert 0 < peak < RSS_LIMIT_MB, peak
    assert ADMIN  # the module's server uses the tests' admin token
