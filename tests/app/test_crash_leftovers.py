"""What a crash must not leave behind (issue 20, findings 9 and 10).

* kill -9 of the server while a large upload is parsed in its child process: the
  helper processes (the parse child, the forkserver, the resource tracker) exit too,
  instead of living on blocked (they held each other's pipes).
* An appended part written just before a crash, never recorded in the database: at the
  next start it is removed, so the series has the samples the database counts and the
  historian's retry appends them (it got ``appended: 0`` before).
"""

from __future__ import annotations

import pathlib
import threading
import time

import httpx
import numpy as np
import psutil
import pytest

from tests.app.conftest import app_client, noise_csv, wait_job


def big_csv(path: pathlib.Path, rows: int) -> None:
    rng = np.random.default_rng(3)
    t = np.arange(rows, dtype=float)
    block = np.column_stack([t, np.full(rows, 50.0), 50 + rng.standard_normal(rows), 40 + rng.standard_normal(rows)])
    with open(path, "w") as fh:
        fh.write("t,sp,pv,op\n")
        np.savetxt(fh, block, delimiter=",", fmt=["%.0f", "%.1f", "%.6f", "%.6f"])


@pytest.mark.slow
def test_kill9_during_a_large_parse_leaves_no_helper_process(server_factory, tmp_path: pathlib.Path) -> None:  # noqa: ANN001
    src = tmp_path / "big.csv"
    big_csv(src, 1_200_000)  # ~40 MB: parsed in a child process (over 16 MB)
    srv = server_factory().start()
    server = psutil.Process(srv.proc.pid)

    def upload() -> None:
        with open(src, "rb") as fh, httpx.Client(base_url=srv.url, timeout=120,
                                                 headers={"Authorization": f"Bearer {srv.admin}"}) as c:
            try:
                c.post("/api/v1/datasets", files=[("files", ("big.csv", fh, "text/csv"))])
            except httpx.HTTPError:
                pass  # the server dies under it

    th = threading.Thread(target=upload, daemon=True)
    th.start()
    # Wait until the parse runs in a child (the forkserver and its child exist).
    deadline = time.monotonic() + 120
    helpers: list[psutil.Process] = []
    while time.monotonic() < deadline:
        helpers = server.children(recursive=True)
        if len(helpers) >= 3:  # resource tracker, forkserver, parse child
            break
        time.sleep(0.05)
    assert len(helpers) >= 3, [p.cmdline()[:3] for p in helpers]
    time.sleep(0.3)
    srv.kill9()
    th.join(30)
    gone, alive = psutil.wait_procs(helpers, timeout=10)
    assert not alive, [(p.pid, p.cmdline()[:4]) for p in alive]


def test_an_unrecorded_append_is_removed_at_restart(tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from app.store import Store

    db = f"sqlite:///{tmp_path / 'db' / 'ls.db'}"
    first = noise_csv(4, 3000)
    more = b"t,sp,pv,op\n" + b"".join(f"{3000 + i},50,{50 + np.sin(i):.4f},40\n".encode() for i in range(3000))
    with app_client(tmp_path, db) as c:
        r = c.post("/api/v1/datasets", files=[("files", ("CR1.csv", first, "text/csv"))])
        assert r.status_code == 202
        assert wait_job(c, r.json()["job_id"])["state"] == "done"

        # The crash window: the part is written and fsync'd, the database commit never happens.
        def crash(*_a: object, **_k: object) -> str:
            raise RuntimeError("killed between the part and the commit")

        monkeypatch.setattr(Store, "record_append", crash)
        with pytest.raises(RuntimeError, match="killed"):
            c.post("/api/v1/loops/CR1/samples", content=more, headers={"Content-Type": "text/csv"})
        monkeypatch.undo()
    with app_client(tmp_path, db) as c:  # the restart
        s = c.get("/api/v1/loops/CR1/series", params={"max_points": 100_000}).json()
        assert s["n"] == 3000, s["n"]
        r = c.post("/api/v1/loops/CR1/samples", content=more, headers={"Content-Type": "text/csv"})
        assert r.status_code == 202, r.text
        assert r.json()["appended"] == 3000 and r.json()["n"] == 6000
        assert c.get("/api/v1/loops/CR1/series", params={"max_points": 100_000}).json()["n"] == 6000
