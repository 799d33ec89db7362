"""schemathesis against the served OpenAPI document of ``create_app`` (issue 8.3), stateless and stateful.

A bounded run: every operation of ``/openapi.json`` gets a few generated requests
(valid and invalid parameters, generated multipart bodies) with an admin token;
no reply may be a 5xx, and every reply must match its documented status codes,
content type, headers and schema. Loop routes are pointed every other call at a
real, analysed loop so that the 200 replies (reports, series, history, what-if,
exports) are checked against their schemas too, not only the 404s.

The app runs in-process (ASGI) with its lifespan started once for the module.
"""

from __future__ import annotations

import pathlib
import warnings
from collections.abc import Iterator

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import checks as sc

from tests.app.conftest import ADMIN, make_settings, stiction_csv, wait_job

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

AUTH = {"Authorization": f"Bearer {ADMIN}"}
LOOP = "FUZZ1"
#: Findings of this run reported to the owner of the route, tolerated only with exactly this
#: failure (any other failure of the same operation still fails the test):
#: export.html declares response_class=HTMLResponse, so FastAPI documents its 404/409
#: Problem replies as text/html while they are sent as application/json.
KNOWN: dict[str, str] = {}
CHECKS = [sc.not_a_server_error, sc.status_code_conformance, sc.content_type_conformance,
          sc.response_headers_conformance, sc.response_schema_conformance]


@pytest.fixture(scope="module")
def api_schema(tmp_path_factory: pytest.TempPathFactory) -> Iterator[schemathesis.BaseSchema]:
    from app.main import create_app

    tmp: pathlib.Path = tmp_path_factory.mktemp("fuzz")
    # A high auth-failure limit: generated requests must not lock the fuzzer out.
    app = create_app(make_settings(tmp, f"sqlite:///{tmp / 'db' / 'fuzz.db'}", auth_fail_limit=10_000,
                                   max_upload_bytes=2_000_000))
    with TestClient(app) as client:  # runs the lifespan: store, tokens, job runner
        client.headers.update(AUTH)
        r = client.post("/api/v1/datasets", files=[("files", (f"{LOOP}.csv", stiction_csv(3), "text/csv"))])
        assert r.status_code == 202, r.text
        assert wait_job(client, r.json()["job_id"], timeout=120)["state"] == "done"
        yield schemathesis.openapi.from_asgi("/openapi.json", app)


def _fuzz(operation, seen: dict[str, set[int]]) -> None:  # noqa: ANN001 - APIOperation
    calls: list[int] = []

    @given(case=operation.as_strategy())
    @settings(max_examples=25, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    def run(case: schemathesis.Case) -> None:
        params = case.path_parameters or {}
        calls.append(1)
        # DELETE keeps its generated names: the real loop must outlive the run (the routes after it).
        # So do the tuning's writes: each queues an analysis, whose Dask scheduler draws from the
        # random module while Hypothesis draws the next case (it fails such a run as flaky).
        queues = operation.path.endswith("/tuning") and operation.method.upper() != "GET"
        if "loop" in params and len(calls) % 2 and operation.method.upper() != "DELETE" and not queues:
            params["loop"] = LOOP
        r = case.call_and_validate(headers=AUTH, checks=CHECKS)
        seen.setdefault(operation.label, set()).add(r.status_code)

    run()


def test_no_server_error_and_replies_match_the_schema(api_schema: schemathesis.BaseSchema) -> None:
    """Every operation; failures are collected so that one report names all of them."""
    failures: dict[str, str] = {}
    ran = []
    seen: dict[str, set[int]] = {}
    for result in api_schema.get_all_operations():
        operation = result.ok()
        ran.append(operation.label)
        try:
            _fuzz(operation, seen)
        except BaseException as e:  # noqa: BLE001 - hypothesis re-raises the minimal case (a group)
            if isinstance(e, KeyboardInterrupt):
                raise
            text = f"{type(e).__name__}: {e}"
            known = KNOWN.get(operation.label)
            if known and known in text and "1 distinct failure" in text:
                continue
            failures[operation.label] = text[:3000]
    assert len(ran) >= 10, ran
    print({k: sorted(v) for k, v in seen.items()})
    # The real loop was reached: its report and series replies were checked as 200s.
    assert 200 in seen["GET /api/v1/loops/{loop}/report"] and 200 in seen["GET /api/v1/loops/{loop}/series"]
    assert not failures, "\n\n".join(f"{k}:\n{v}" for k, v in failures.items())


def test_stateful_links_between_operations(api_schema: schemathesis.BaseSchema) -> None:
    """Sequences along the links schemathesis infers (triage row -> report/series/history/
    samples of that loop, job -> its loops' export and what-if), same checks."""
    base = api_schema.as_state_machine()
    visited: dict[str, int] = {}

    class Machine(base):  # type: ignore[misc, valid-type]
        def get_call_kwargs(self, case: schemathesis.Case) -> dict:
            visited[case.operation.label] = visited.get(case.operation.label, 0) + 1
            return {"headers": AUTH}

        def validate_response(self, response, case, additional_checks=None, **kwargs) -> None:  # noqa: ANN001
            known = KNOWN.get(case.operation.label)
            try:
                case.validate_response(response, checks=CHECKS, headers=AUTH)
            except BaseException as e:  # noqa: BLE001
                if not (known and known in f"{e}" and "1 distinct failure" in f"{e}"):
                    raise

    Machine.run(settings=settings(max_examples=15, stateful_step_count=4, deadline=None, derandomize=True,
                                  database=None, suppress_health_check=list(HealthCheck)))
    print(visited)
    # The links were followed: from the triage list into a loop's own routes.
    assert visited.get("GET /api/v1/loops", 0) > 0
    assert sum(v for k, v in visited.items() if "{loop}" in k) > 0, visited
