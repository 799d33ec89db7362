"""Hostile names and inputs through the API (issue 20 findings 5 to 8, 12; TestClient, SQLite).

* Loop names: every name the ingest accepts is reachable on every loop route
  (slashes, markup, quotes, spaces, formulas, non-ASCII are encoded into the
  URL); names no route can address (empty, ``.``, ``..``, control characters,
  over 200 characters) are refused at upload with a 422 naming the file, the
  loop and the fix. ``DELETE /api/v1/loops/{loop}`` removes a loop for admins.
* The triage CSV neutralises cells a spreadsheet would run as a formula.
* The auth limiter is keyed on the failing credential and address: a valid
  token is never refused, however many bad ones the same address sent.
* Inputs that used to raise inside the server (RecursionError, csv.Error,
  OverflowError, TypeError) answer 4xx with a message saying what to fix.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import pathlib
import urllib.parse
from collections.abc import Iterator

import numpy as np
import pytest

from tests.app.conftest import ADMIN, app_client, wait_job

N = 120


def quick_report(loop):  # noqa: ANN001, ANN201 - the analyse hook of create_app
    """A stand-in analysis with S > 0 (the engine is tested elsewhere; here the names matter)."""
    rep = {"loop": loop.name, "n": loop.n, "ts": loop.ts, "verdict": "stiction", "cause": "stiction",
           "data_quality": {"warnings": [f"=HYPERLINK(\"http://x\") from {loop.name}"]},
           "oscillation": {"detected": True, "period": 20.0},
           "quantification": {"S_ellipse": 3.0, "S_cluster": 3.0, "S": 3.0, "J": 1.0},
           "compensation": {}, "model_check": {}}
    return {"report": rep, "error": None, "elapsed_s": 0.0}


def long_csv(tag: str, n: int = N, t0: float = 0.0) -> bytes:
    """A long-format file (timestamp, tag, value) of one loop whose tag is ``tag``, properly quoted."""
    rng = np.random.default_rng(0)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["timestamp", "tag", "value"])
    for k in range(n):
        w.writerow([t0 + k, f"{tag}.PV", f"{50 + np.sin(k / 5) + 0.1 * rng.standard_normal():.4f}"])
        w.writerow([t0 + k, f"{tag}.OP", f"{40 + 3 * np.sin((k - 2) / 5):.4f}"])
    return buf.getvalue().encode()


def wide_csv(n: int = N, t0: float = 0.0) -> bytes:
    rows = ["t,sp,pv,op"] + [f"{t0 + k},50,{50 + np.sin(k / 5):.4f},{40 + 3 * np.sin((k - 2) / 5):.4f}"
                             for k in range(n)]
    return ("\n".join(rows) + "\n").encode()


def seg(name: str) -> str:
    """A loop name as one URL path segment (what the dashboard's encodeURIComponent sends)."""
    return urllib.parse.quote(name, safe="")


def upload(c, name: str, body: bytes, **data: str):  # noqa: ANN001, ANN201
    return c.post("/api/v1/datasets", files=[("files", (name, body, "text/csv"))], data=data or None)


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    tmp = tmp_path_factory.mktemp("hostile")
    with app_client(tmp, f"sqlite:///{tmp / 'db' / 'ls.db'}", analyse=quick_report,
                    auth_fail_limit=10_000) as c:
        yield c


@pytest.fixture
def ro_token(client) -> str:  # noqa: ANN001
    from app.auth import TokenService

    return TokenService(client.app.state.store).create("read-only", "test")


# --------------------------------------------------------------------------- loop names (finding 7)

#: Names a plant tag or a hostile user may use; each must work on every route.
GOOD_NAMES = ["a/b", "FIC-101/A", "/lead", "trail/", "a//b", "x/report", "a..b", "<b>x</b>",
              '<a href="http://evil">y</a>', "=1+2", "+SUM(A1)", "-3+4", "@cmd", "'; DROP TABLE loops;--",
              "%2F", "%00", "a?b=c", "a#frag", "a\\b", "a b", "a+b", "a;b", "~", "Kessel \u00c4", "\u540d\u524d",
              "CON", "x" * 200, "...", ".hidden"]
#: Names no URL can address safely: refused at ingest (422), never stored.
BAD_NAMES = {"..": "'..'", ".": "'.'", "a/../b": "'..'", "x/.": "'.'", "a\x00b": "control character",
             "tab\there": "control character", "x" * 201: "200 characters"}


def test_every_accepted_name_is_reachable_on_every_route(client, ro_token) -> None:  # noqa: ANN001
    # Starlette's TestClient decodes the path twice ('%252F' arrives as '/'): names holding '%'
    # are tested against a real server below.
    for name in [n for n in GOOD_NAMES if "%" not in n]:
        r = upload(client, "tags.csv", long_csv(name))
        assert r.status_code == 202, (name, r.text)
        assert r.json()["loops"] == [name]
        assert wait_job(client, r.json()["job_id"])["state"] == "done", name
    for name in [n for n in GOOD_NAMES if "%" not in n]:
        base = f"/api/v1/loops/{seg(name)}"
        rep = client.get(f"{base}/report")
        assert rep.status_code == 200, (name, rep.text)
        assert rep.json()["loop"] == name
        s = client.get(f"{base}/series")
        assert s.status_code == 200 and s.json()["loop"] == name and s.json()["n"] == N, (name, s.text)
        assert client.get(f"{base}/history").json()["loop"] == name
        assert client.get(f"{base}/export.html").status_code == 200, name
        assert client.get(f"/loops/{seg(name)}").status_code == 200, name  # the dashboard page
        ap = client.post(f"{base}/samples", content=wide_csv(5, t0=N), headers={"Content-Type": "text/csv"})
        assert ap.status_code == 202 and ap.json()["appended"] == 5, (name, ap.text)
        q = client.get("/api/v1/loops", params={"q": name, "limit": 1000}).json()
        assert name in [row["loop"] for row in q["loops"]], name
        wi = client.post(f"{base}/whatif", json={"compensator": "knocker", "n": 200},
                         headers={"Authorization": f"Bearer {ro_token}"})
        assert wi.status_code in (200, 409, 422), (name, wi.status_code, wi.text)  # reached the loop, not 404
        d = client.delete(base)
        assert d.status_code == 204, (name, d.text)
        assert client.get(f"{base}/report").status_code == 404, name


def test_names_with_slashes_and_percent_signs_on_a_real_server(server_factory) -> None:  # noqa: ANN001
    names = ["%2F", "%00", "a/b", "<b>x</b>", "x/series"]
    srv = server_factory()
    srv.start(timeout=90)
    with srv.client() as c:
        for name in names:
            r = upload(c, "tags.csv", long_csv(name))
            assert r.status_code == 202 and r.json()["loops"] == [name], r.text
        for name in names:
            base = f"/api/v1/loops/{seg(name)}"
            s = c.get(f"{base}/series")
            assert s.status_code == 200 and s.json()["loop"] == name, (name, s.text)
            assert c.get(f"{base}/history").json()["loop"] == name
            assert c.get(f"/loops/{seg(name)}").status_code == 200
        for name in names:
            assert c.delete(f"/api/v1/loops/{seg(name)}").status_code == 204, name
        assert c.get("/api/v1/loops").json()["total"] == 0


@pytest.mark.parametrize("name", sorted(BAD_NAMES))
def test_names_no_route_can_address_are_refused_at_upload(client, name: str) -> None:  # noqa: ANN001
    # A nested mapping names the loop: any text, control characters included, gets this far.
    mapping = json.dumps({name: {"pv": "K.PV", "op": "K.OP"}})
    r = upload(client, "named.csv", long_csv("K"), mapping=mapping)
    assert r.status_code == 422, (name, r.text)
    msg = r.json()["detail"]
    assert "'named.csv'" in msg and repr(name)[:30] in msg and BAD_NAMES[name] in msg, msg
    assert "mapping" in msg  # the fix: rename the loop with a mapping
    assert name not in [row["loop"] for row in client.get("/api/v1/loops", params={"limit": 1000}).json()["loops"]]


def test_a_bad_tag_in_a_multi_loop_file_skips_that_loop_only(client) -> None:  # noqa: ANN001
    body = long_csv("..").decode() + long_csv("GOOD7").decode().split("\n", 1)[1]
    r = upload(client, "two.csv", body.encode())
    assert r.status_code == 202, r.text
    assert r.json()["loops"] == ["GOOD7"]
    notes = " ".join(r.json()["files"][0]["notes"])
    assert "skipped" in notes and "'..'" in notes


def test_an_append_to_a_name_with_nul_is_a_clear_4xx(client) -> None:  # noqa: ANN001
    r = upload(client, "nul.csv", long_csv("K"), mapping=json.dumps({"N\x00L": {"pv": "K.PV", "op": "K.OP"}}))
    assert r.status_code == 422
    ap = client.post("/api/v1/loops/N%00L/samples", content=wide_csv(5), headers={"Content-Type": "text/csv"})
    assert ap.status_code in (404, 422) and "loop" in ap.json()["detail"]


def test_names_search_and_delete_on_each_database(tmp_path: pathlib.Path, db_url: str) -> None:
    names = ["a/b", "<b>x</b>", "Kessel \u00c4", "x" * 200]
    with app_client(tmp_path, db_url, analyse=quick_report) as c:
        for name in names:
            r = upload(c, "tags.csv", long_csv(name))
            assert r.status_code == 202, (name, r.text)
            assert wait_job(c, r.json()["job_id"])["state"] == "done"
        r = upload(c, "nul.csv", long_csv("K"), mapping=json.dumps({"N\x00L": {"pv": "K.PV", "op": "K.OP"}}))
        assert r.status_code == 422 and "control character" in r.json()["detail"]
        assert [x["loop"] for x in c.get("/api/v1/loops", params={"q": "kessel \u00c4"}).json()["loops"]] == [names[2]]
        for name in names:
            assert c.get(f"/api/v1/loops/{seg(name)}/report").json()["loop"] == name
            assert c.delete(f"/api/v1/loops/{seg(name)}").status_code == 204
        assert c.get("/api/v1/loops").json()["total"] == 0


# --------------------------------------------------------------------------- delete (finding 7)

def test_delete_removes_loop_data_and_reports_and_is_logged(client, ro_token, caplog) -> None:  # noqa: ANN001
    r = upload(client, "DEL1.csv", wide_csv())
    assert wait_job(client, r.json()["job_id"])["state"] == "done"
    rec = client.app.state.store.get_loop("DEL1")
    loop_dir = client.app.state.files.root / rec.key
    assert loop_dir.is_dir()
    ro = {"Authorization": f"Bearer {ro_token}"}
    assert client.delete("/api/v1/loops/DEL1", headers=ro).status_code == 403
    assert client.delete("/api/v1/loops/NO_SUCH_LOOP").status_code == 404
    with caplog.at_level(logging.INFO, logger="loopscope"):
        d = client.delete("/api/v1/loops/DEL1")
    assert d.status_code == 204, d.text
    assert any("DEL1" in m and "deleted" in m for m in caplog.messages), caplog.messages
    assert ADMIN not in caplog.text
    assert not loop_dir.exists()
    assert client.get("/api/v1/loops/DEL1/report").status_code == 404
    assert "DEL1" not in [x["loop"] for x in client.get("/api/v1/loops", params={"limit": 1000}).json()["loops"]]
    assert client.delete("/api/v1/loops/DEL1").status_code == 404
    # The same name uploaded again starts afresh: no history of the deleted loop.
    r = upload(client, "DEL1.csv", wide_csv())
    assert wait_job(client, r.json()["job_id"])["state"] == "done"
    assert len(client.get("/api/v1/loops/DEL1/history").json()["history"]) == 1


def test_delete_of_a_queued_loop_settles_its_job(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'db' / 'q.db'}", analyse=quick_report) as c:
        c.app.state.runner.stop()  # nothing runs: the loop stays queued
        r = upload(c, "QD.csv", wide_csv())
        assert r.status_code == 202
        assert c.delete("/api/v1/loops/QD").status_code == 204
        job = c.get(f"/api/v1/jobs/{r.json()['job_id']}").json()
        assert job["state"] in ("done", "failed") and job["progress"] == 1.0, job


# --------------------------------------------------------------------------- CSV export (finding 5)

def test_triage_csv_neutralises_formula_cells(client) -> None:  # noqa: ANN001
    names = ["=1+2", "+SUM(A1)", "-3+4", "@cmd", "FORMULA_OK"]
    for name in names:
        r = upload(client, "f.csv", long_csv(name))
        assert r.status_code == 202, r.text
        assert wait_job(client, r.json()["job_id"])["state"] == "done"
    text = client.get("/api/v1/loops.csv").text
    rows = list(csv.DictReader(io.StringIO(text)))
    by_loop = {row["loop"]: row for row in rows}
    for name in names[:-1]:
        assert "'" + name in by_loop, (name, sorted(by_loop))  # OWASP: a leading quote, shown as text
        assert by_loop["'" + name]["warnings"].startswith("'=HYPERLINK")
    assert "FORMULA_OK" in by_loop
    for row in rows:
        for col in ("loop", "verdict", "cause", "warnings"):
            assert not row[col].startswith(("=", "+", "-", "@", "\t", "\r")), row
    for name in names:
        client.delete(f"/api/v1/loops/{seg(name)}")


# --------------------------------------------------------------------------- limiter (finding 6)

def test_a_valid_token_is_never_refused_by_the_limiter(tmp_path: pathlib.Path) -> None:
    from app.auth import TokenService

    with app_client(tmp_path, f"sqlite:///{tmp_path / 'db' / 'l.db'}", auth_fail_limit=5,
                    auth_fail_window_s=60) as c:
        ro = TokenService(c.app.state.store).create("read-only", "test")
        # One client behind the shared proxy address keeps sending a stale token ...
        stale = [c.get("/api/v1/loops", headers={"Authorization": "Bearer stale"}).status_code for _ in range(25)]
        assert stale[:5] == [401] * 5 and set(stale[5:]) == {429}, stale
        # ... and guesses from that address are slowed as well ...
        guesses = [c.get("/api/v1/loops", headers={"Authorization": f"Bearer g{i}"}).status_code for i in range(5)]
        assert set(guesses) == {429}, guesses
        r = c.get("/api/v1/loops", headers={"Authorization": "Bearer another"})
        assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1
        # ... while every valid token from the same address is served.
        for _ in range(5):
            assert c.get("/api/v1/loops").status_code == 200
            assert c.get("/api/v1/loops", headers={"Authorization": f"Bearer {ro}"}).status_code == 200
        assert c.post("/api/v1/datasets", files=[("files", ("ok.csv", wide_csv(), "text/csv"))]).status_code == 202


# --------------------------------------------------------------------------- 500s that must be 4xx (finding 8)

def _deep(n: int) -> str:
    return '{"a":' * n + "1" + "}" * n


def test_deeply_nested_mapping_and_tag_roles_are_422(client) -> None:  # noqa: ANN001
    r = upload(client, "m.csv", wide_csv(), mapping="[" * 3000 + "]" * 3000)
    assert r.status_code == 422 and "mapping" in r.json()["detail"], r.text
    r = upload(client, "m.csv", wide_csv(), mapping=_deep(600))
    assert r.status_code == 422 and "mapping" in r.json()["detail"], r.text
    upload(client, "APP1.csv", wide_csv())
    for param in ("mapping", "tag_roles"):
        r = client.post("/api/v1/loops/APP1/samples", params={param: "[" * 2000 + "]" * 2000},
                        content=wide_csv(5, t0=N), headers={"Content-Type": "text/csv"})
        assert r.status_code == 422 and param in r.json()["detail"], (param, r.text)
    r = client.post("/api/v1/loops/APP1/samples", params={"mapping": _deep(500)},
                    content=wide_csv(5, t0=N), headers={"Content-Type": "text/csv"})
    assert r.status_code == 422 and "mapping" in r.json()["detail"], r.text


def _pi(items, value=50.0) -> bytes:  # noqa: ANN001
    return json.dumps({"Items": [{"Name": "APP2.PV", "Items": items},
                                 {"Name": "APP2.OP", "Items": [{"Timestamp": "1970-01-01T00:10:00Z",
                                                                "Value": value}]}]}).encode()


@pytest.mark.parametrize("body, fragment", [
    (("[" * 100_000 + "]" * 100_000).encode(), "nest"),
    (_pi(7), "'Items'"),
    (_pi({"Timestamp": "1970-01-01T00:10:00Z", "Value": 1.0}), "'Items'"),
    (_pi("1970-01-01T00:10:00Z"), "'Items'"),
    (_pi([{"Timestamp": "1970-01-01T00:10:00Z", "Value": 1.0}], value=int("9" * 400)), "Value"),
    (_pi([{"Timestamp": "1970-01-01T00:10:00Z", "Value": 1.0}]).replace(b"1.0", b"9" * 5000), "Value"),
])
def test_bad_pi_bodies_are_422(client, body: bytes, fragment: str) -> None:  # noqa: ANN001
    if client.app.state.store.get_loop("APP2") is None:
        upload(client, "APP2.csv", wide_csv())
    r = client.post("/api/v1/loops/APP2/samples", content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert fragment in r.json()["detail"], r.text


def test_a_header_field_over_the_csv_limit_is_422(client) -> None:  # noqa: ANN001
    body = ("t,sp,pv," + "op" * 70_000 + "\n" + "".join(f"{i},1,2,3\n" for i in range(100))).encode()
    r = upload(client, "wide_header.csv", body)
    assert r.status_code == 422, r.text
    assert "'wide_header.csv'" in r.json()["detail"] and "header" in r.json()["detail"]


def test_whatif_overflowing_setting_is_422_for_a_read_only_token(client, ro_token) -> None:  # noqa: ANN001
    r = upload(client, "WI1.csv", wide_csv(n=400))
    assert wait_job(client, r.json()["job_id"])["state"] == "done"
    for settings in ({"algorithm": "lms", "length": "1e400"}, {"length": "1e400"}, {"delay": "1e400"}):
        r = client.post("/api/v1/loops/WI1/whatif", json={"compensator": "adaptive_inverse", "settings": settings},
                        headers={"Authorization": f"Bearer {ro_token}"})
        assert r.status_code == 422, (settings, r.text)
        assert "WI1" in r.json()["detail"]


# --------------------------------------------------------------------------- finding 12

def test_a_file_under_another_field_name_is_422(client) -> None:  # noqa: ANN001
    for field in ("file", "mapping", "data", "ts"):
        r = client.post("/api/v1/datasets", files=[(field, ("x.csv", wide_csv(), "text/csv"))])
        assert r.status_code == 422, (field, r.text)
        assert f"'{field}'" in r.json()["detail"] and "'files'" in r.json()["detail"]
    # Beside a proper file as well: nothing is stored.
    before = client.get("/api/v1/loops").json()["total"]
    r = client.post("/api/v1/datasets", files=[("files", ("OK9.csv", wide_csv(), "text/csv")),
                                               ("other", ("EVIL.csv", wide_csv(), "text/csv"))])
    assert r.status_code == 422, r.text
    assert client.get("/api/v1/loops").json()["total"] == before


@pytest.mark.parametrize("route", ["/api/v1/loops", "/api/v1/loops.csv"])
def test_control_characters_in_q_are_422(client, route: str) -> None:  # noqa: ANN001
    upload(client, "QX1.csv", wide_csv())
    for q in ("\x00", "a\x00", "\x1f"):
        r = client.get(route, params={"q": q})
        assert r.status_code == 422, (q, r.text)
    assert client.get("/api/v1/loops", params={"q": "QX1"}).json()["total"] == 1
