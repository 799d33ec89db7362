"""The resource limits of issue 20 are settings: read from LOOPSCOPE_..., nonsense refused at start."""

from __future__ import annotations

import pathlib

import pytest

from app.settings import _LIMIT_ENV, Settings, SettingsError


def test_every_limit_is_read_from_its_environment_variable(tmp_path: pathlib.Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LOOPSCOPE_DATA_DIR", str(tmp_path / "d"))
    want = {}
    for i, (name, env) in enumerate(sorted(_LIMIT_ENV.items())):
        default = getattr(Settings, name)
        value = type(default)(default * 2 + i) if name != "max_connections" else 5000
        want[name] = value
        monkeypatch.setenv(env, str(value))
    s = Settings.from_env()
    assert {n: getattr(s, n) for n in want} == want


@pytest.mark.parametrize("env, value, match", [
    ("LOOPSCOPE_HEADER_TIMEOUT_S", "0", "LOOPSCOPE_HEADER_TIMEOUT_S must be a positive number"),
    ("LOOPSCOPE_BODY_TIMEOUT_S", "-3", "LOOPSCOPE_BODY_TIMEOUT_S must be a positive number"),
    ("LOOPSCOPE_BODY_TIMEOUT_S", "inf", "LOOPSCOPE_BODY_TIMEOUT_S must be a positive number"),
    ("LOOPSCOPE_MAX_LOOP_SAMPLES", "10", "LOOPSCOPE_MAX_LOOP_SAMPLES must be >= 1000"),
    ("LOOPSCOPE_MAX_UPLOAD_SAMPLES", "-1", "LOOPSCOPE_MAX_UPLOAD_SAMPLES must be a positive number"),
    ("LOOPSCOPE_MAX_INTERP_GAP_S", "0", "LOOPSCOPE_MAX_INTERP_GAP_S must be a positive number"),
    ("LOOPSCOPE_MAX_PI_STREAMS", "ten", "LOOPSCOPE_MAX_PI_STREAMS must be an integer"),
    ("LOOPSCOPE_MAX_CONNECTIONS_PER_CLIENT", "2000", "must not exceed LOOPSCOPE_MAX_CONNECTIONS"),
])
def test_nonsense_limits_are_refused(tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, env: str,
                                     value: str, match: str) -> None:
    monkeypatch.setenv("LOOPSCOPE_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv(env, value)
    with pytest.raises(SettingsError, match=match):
        Settings.from_env()


def test_a_pi_json_body_has_its_own_smaller_limit(tmp_path: pathlib.Path) -> None:
    import json

    from tests.app.conftest import app_client, noise_csv, wait_job

    with app_client(tmp_path, f"sqlite:///{tmp_path / 'db' / 'ls.db'}", max_pi_body_bytes=4096) as c:
        r = c.post("/api/v1/datasets", files=[("files", ("PB1.csv", noise_csv(1, 500), "text/csv"))])
        assert wait_job(c, r.json()["job_id"])["state"] == "done"
        items = [{"Timestamp": f"1970-01-01T00:{500 // 60 + m:02d}:{s:02d}Z", "Value": 1.0}
                 for m in range(2) for s in range(60)]
        body = json.dumps({"Items": [{"Name": "PB1.PV", "Items": items}]}).encode()
        assert len(body) > 4096
        r = c.post("/api/v1/loops/PB1/samples", content=body, headers={"Content-Type": "application/json"})
        assert r.status_code == 413 and "4096 bytes" in r.json()["detail"], r.text
        rows = b"t,pv,op\n" + b"".join(f"{500 + i},1,2\n".encode() for i in range(600))
        assert len(rows) > 4096
        r = c.post("/api/v1/loops/PB1/samples", content=rows, headers={"Content-Type": "text/csv"})
        assert r.status_code == 202 and r.json()["appended"] == 600, r.text
