"""``POST /api/v1/loops/{loop}/whatif`` (issue 5 item 5) through TestClient."""

from __future__ import annotations

import pathlib
from types import SimpleNamespace

import numpy as np
import pytest

from tests.app.conftest import app_client, stiction_csv, wait_job


def quick_report(loop):  # noqa: ANN001, ANN201 - the analyse hook of create_app
    """A stand-in analysis that states the simulated valve's S and J and the thesis process
    (the engine's identification is tested elsewhere); the advice stores its loop model."""
    return {"report": _report(loop), "error": None, "elapsed_s": 0.0}


def _report(loop, *, with_model: bool = True):  # noqa: ANN001, ANN202
    from engine.advise import advise
    from engine.simulate import thesis_process

    adv = advise(loop, SimpleNamespace(S=10.0, J=7.0, process=thesis_process()))
    comp = {"predicted": {k: p.as_dict() for k, p in adv.predicted.items()}}
    if with_model:
        comp["loop_model"] = adv.loop_model.to_dict()
    return {"loop": loop.name, "n": loop.n, "ts": loop.ts, "verdict": "stiction", "cause": "stiction",
            "data_quality": {"warnings": []}, "oscillation": {"detected": True, "period": 20.0},
            "quantification": {"S_ellipse": 10.0, "S_cluster": 10.0, "S": 10.0, "J": 7.0},
            "compensation": comp, "model_check": {}}


def old_report(loop):  # noqa: ANN001, ANN201
    """A report written before reports stored their loop model."""
    return {"report": _report(loop, with_model=False), "error": None, "elapsed_s": 0.0}


def no_stiction_report(loop):  # noqa: ANN001, ANN201
    rep = _report(loop)
    rep["verdict"] = "no_stiction"
    rep["quantification"] = {"S_ellipse": None, "S_cluster": None, "S": None, "J": None}
    return {"report": rep, "error": None, "elapsed_s": 0.0}


def _upload(c, name: str, body: bytes) -> None:  # noqa: ANN001
    r = c.post("/api/v1/datasets", files=[("files", (name, body, "text/csv"))])
    assert r.status_code == 202, r.text
    assert wait_job(c, r.json()["job_id"])["state"] == "done"


@pytest.fixture
def sqlite_url(tmp_path: pathlib.Path) -> str:
    return f"sqlite:///{tmp_path / 'db' / 'loopscope.db'}"


def test_whatif_backlash_inverse_cuts_op_variance(tmp_path: pathlib.Path, sqlite_url: str) -> None:
    with app_client(tmp_path, sqlite_url, analyse=quick_report) as c:
        _upload(c, "FC201.csv", stiction_csv(3, n=3000, S=10.0, J=7.0))
        r = c.post("/api/v1/loops/FC201/whatif", json={"compensator": "backlash_inverse", "n": 3000})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["loop"] == "FC201" and body["S"] == 10.0 and body["J"] == 7.0
        # d+- = +-S/2 by default (thesis eq. 5.1)
        assert body["settings"]["d_plus"] == 5.0 and body["settings"]["d_minus"] == -5.0
        assert len(body["t"]) == len(body["without"]["pv"]) == len(body["with"]["op"]) <= 2000
        assert body["without"]["u_valve"] is None and len(body["with"]["u_valve"]) == len(body["t"])
        p = body["predicted"]
        assert set(p["none"]) == {"var_pv", "var_op", "var_mv", "iae"}
        assert p["with"]["var_op"] < p["none"]["var_op"] / 2

        # a knocker with its settings; read-only tokens may ask (nothing is written)
        r = c.post("/api/v1/loops/FC201/whatif",
                   json={"compensator": "knocker", "settings": {"a": 3.0, "hk": 4.0}, "n": 1000})
        assert r.status_code == 200, r.text
        assert r.json()["settings"] == {"a": 3.0, "tau": 1.0, "hk": 4.0}
        pulse = np.array(r.json()["with"]["u_valve"]) - np.array(r.json()["with"]["op"])
        assert set(np.round(np.abs(pulse[pulse != 0]), 9)) == {3.0}


def test_whatif_refusals(tmp_path: pathlib.Path, sqlite_url: str) -> None:
    with app_client(tmp_path, sqlite_url, analyse=quick_report) as c:
        _upload(c, "FC202.csv", stiction_csv(4, n=1500, S=10.0, J=7.0))
        url = "/api/v1/loops/FC202/whatif"
        assert c.post("/api/v1/loops/NOPE/whatif", json={"compensator": "knocker"}).status_code == 404
        assert c.post(url, json={"compensator": "magic"}).status_code == 422
        assert c.post(url, json={"compensator": "knocker", "n": 5}).status_code == 422
        r = c.post(url, json={"compensator": "knocker", "settings": {"d_plus": 1.0}})
        assert r.status_code == 422 and "takes settings" in r.text
        r = c.post(url, json={"compensator": "knocker", "settings": {"a": 2.0, "tau": 2.0, "hk": 2.0}})
        assert r.status_code == 422 and "hk must exceed tau" in r.text
        assert c.post(url, json={"compensator": "knocker"}, headers={"Authorization": ""}).status_code == 401


def test_whatif_needs_a_stiction_estimate(tmp_path: pathlib.Path, sqlite_url: str) -> None:
    with app_client(tmp_path, sqlite_url, analyse=no_stiction_report) as c:
        _upload(c, "FC203.csv", stiction_csv(5, n=1000))
        r = c.post("/api/v1/loops/FC203/whatif", json={"compensator": "backlash_inverse"})
        assert r.status_code == 409 and "no stiction estimate" in r.text


def test_whatif_needs_the_stored_loop_model(tmp_path: pathlib.Path, sqlite_url: str) -> None:
    with app_client(tmp_path, sqlite_url, analyse=old_report) as c:
        _upload(c, "FC204.csv", stiction_csv(5, n=1000, S=10.0, J=7.0))
        r = c.post("/api/v1/loops/FC204/whatif", json={"compensator": "backlash_inverse"})
        assert r.status_code == 409 and "re-analyse the loop" in r.text


def test_whatif_simulates_the_stored_model_and_never_identifies(tmp_path: pathlib.Path, sqlite_url: str,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    def no_identification(*a, **k):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("the what-if route identified the loop")

    with app_client(tmp_path, sqlite_url, analyse=quick_report) as c:
        _upload(c, "FC203.csv", stiction_csv(5, n=1500, S=10.0, J=7.0))
        url = "/api/v1/loops/FC203/whatif"
        stored = c.get("/api/v1/loops/FC203/report").json()["compensation"]
        advise_module = importlib.import_module("engine.advise")  # engine.advise is also the function
        for module, name in ((importlib.import_module("engine.identify"), "identify_hammerstein"),
                             (advise_module, "identify_hammerstein"), (advise_module, "identify_controller")):
            monkeypatch.setattr(module, name, no_identification)
        first = c.post(url, json={"compensator": "backlash_inverse"})
        again = c.post(url, json={"compensator": "none"})
        assert first.status_code == again.status_code == 200, first.text
        assert first.json()["without"] == again.json()["without"]  # the same loop model
        # its full-length run without compensation is the report's predicted row
        assert first.json()["n"] == stored["loop_model"]["n"]
        assert again.json()["predicted"]["none"] == stored["predicted"]["none"]
        assert first.json()["predicted"]["with"] == stored["predicted"]["backlash_inverse"]
        monkeypatch.undo()
        _upload(c, "FC203.csv", stiction_csv(6, n=1600, S=10.0, J=7.0))  # new data: a new report, a new model
        new = c.post(url, json={"compensator": "none"})
        assert new.status_code == 200 and new.json()["without"] != first.json()["without"]


def test_whatif_repeats_the_real_reports_prediction(tmp_path: pathlib.Path, sqlite_url: str) -> None:
    # the real analysis (diagnose, identification, advice) stores the model it simulated;
    # the what-if's run without compensation, same seed and length, is the report's row
    with app_client(tmp_path, sqlite_url) as c:
        _upload(c, "FC205.csv", stiction_csv(3, n=3000, S=10.0, J=7.0))
        rep = c.get("/api/v1/loops/FC205/report").json()
        assert rep["verdict"] == "stiction", rep["reason"]
        comp = rep["compensation"]
        model = comp["loop_model"]
        assert model["process_source"] in ("fit", "identified") and model["controller_source"] == "identified"
        r = c.post("/api/v1/loops/FC205/whatif", json={"compensator": "knocker", "settings": {"a": 2.0}})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["n"] == model["n"] and (body["S"], body["J"]) == (model["S"], model["J"])
        assert body["predicted"]["none"] == comp["predicted"]["none"]


# ----------------------------------------------------------------------------- the loop's tuning (issue 18)


def _hidden_tuning_csv() -> bytes:
    """A sticky slow loop run by PI(0.3, 20 s) whose recorded PV is much noisier than what the
    controller saw (another transmitter): the PI identified from the record is wrong."""
    from engine.simulate import PI, fopdt, simulate_loop
    from engine.valves import Kano
    from tests.app.conftest import _csv

    sim = simulate_loop(fopdt(1.5, 20.0, 4.0), PI(0.3, 20.0, 1.0), Kano(6.0, 3.0), 4000, noise_var=0.01, rng=0)
    pv = sim.pv + np.random.default_rng(1).standard_normal(sim.pv.size)
    return _csv(sim.t, sim.sp + 50, pv + 50, sim.op)


def advice_report(loop, tuning=None):  # noqa: ANN001, ANN201 - the analyse hook of create_app
    """The real advice on the true process (the identification is tested elsewhere), with the
    stored tuning when the runner passes one, as app.jobs.analyse_loop does."""
    from engine.advise import advise, controller_from_tuning
    from engine.simulate import fopdt

    ctrl = None if tuning is None else controller_from_tuning(loop, tuning["Kc"], tuning["Ti"],
                                                              action=tuning["action"])
    adv = advise(loop, SimpleNamespace(S=6.0, J=3.0, process=fopdt(1.5, 20.0, 4.0)), ctrl)
    rep = _report(loop)
    rep["quantification"] = {"S_ellipse": 6.0, "S_cluster": 6.0, "S": 6.0, "J": 3.0}
    rep["compensation"] = adv.report_dict()
    return {"report": rep, "error": None, "elapsed_s": 0.0}


def test_a_stored_tuning_is_used_by_the_next_analysis(tmp_path: pathlib.Path, sqlite_url: str) -> None:
    from app.auth import TokenService

    with app_client(tmp_path, sqlite_url, analyse=advice_report) as c:
        _upload(c, "TC301.csv", _hidden_tuning_csv())
        url = "/api/v1/loops/TC301/tuning"
        first = c.get("/api/v1/loops/TC301/report").json()["compensation"]
        assert first["controller_source"] == "identified" and first["predicted"] == {}
        assert "supply the controller tuning" in first["withheld"]
        assert c.get(url).json() == {"loop": "TC301", "tuning": None, "updated_at": None, "job_id": None}

        # writing needs a token that may write; reading does not
        ro = {"Authorization": f"Bearer {TokenService(c.app.state.store).create('read-only', 'test')}"}
        assert c.post(url, json={"Kc": 0.3, "Ti": 20.0}, headers=ro).status_code == 403
        assert c.delete(url, headers=ro).status_code == 403
        assert c.post(url, json={"Kc": 0.3}, headers={"Authorization": ""}).status_code == 401
        assert c.get(url, headers=ro).status_code == 200
        for bad in ({"Kc": -0.3, "Ti": 20.0}, {"Kc": 0.3, "Ti": 0.0}, {"Kc": 0.3, "action": "inverse"},
                    {"Ti": 20.0}, {"Kc": 0.3, "Td": 1.0}):
            assert c.post(url, json=bad).status_code == 422, bad
        assert c.post("/api/v1/loops/NOPE/tuning", json={"Kc": 0.3}).status_code == 404

        r = c.post(url, json={"Kc": 0.3, "Ti": 20.0, "action": "reverse"})
        assert r.status_code == 202, r.text
        assert r.json()["tuning"] == {"Kc": 0.3, "Ti": 20.0, "action": "reverse"}
        assert wait_job(c, r.json()["job_id"])["state"] == "done"
        comp = c.get("/api/v1/loops/TC301/report").json()["compensation"]
        assert comp["controller_source"] == "supplied" and comp["withheld"] is None
        assert comp["loop_model"]["controller"]["Kc"] == 0.3 and comp["loop_model"]["controller"]["Ti"] == 20.0
        assert 0.5 <= comp["predicted"]["none"]["var_pv"] / comp["measured"]["var_pv"] <= 2.0

        # kept across a re-upload of the loop's data; forgotten on DELETE (analysed again without it)
        _upload(c, "TC301.csv", _hidden_tuning_csv())
        assert c.get("/api/v1/loops/TC301/report").json()["compensation"]["controller_source"] == "supplied"
        gone = c.delete(url)
        assert gone.status_code == 202 and wait_job(c, gone.json()["job_id"])["state"] == "done"
        assert c.get(url).json()["tuning"] is None
        assert c.get("/api/v1/loops/TC301/report").json()["compensation"]["controller_source"] == "identified"
        assert c.delete(url).json()["job_id"] is None

        # deleting the loop (DELETE /loops/{loop}, not shadowed by the tuning's route) forgets its tuning
        assert wait_job(c, c.post(url, json={"Kc": 0.3, "Ti": 20.0}).json()["job_id"])["state"] == "done"
        assert c.delete("/api/v1/loops/TC301").status_code == 204
        _upload(c, "TC301.csv", _hidden_tuning_csv())
        assert c.get(url).json()["tuning"] is None


def test_whatif_with_a_tuning_says_whether_the_model_reproduces_the_loop(tmp_path: pathlib.Path,
                                                                          sqlite_url: str) -> None:
    with app_client(tmp_path, sqlite_url, analyse=advice_report) as c:
        _upload(c, "TC302.csv", _hidden_tuning_csv())
        url = "/api/v1/loops/TC302/whatif"
        plain = c.post(url, json={"compensator": "none"})
        assert plain.status_code == 200, plain.text
        assert plain.json()["controller"]["source"] == "identified"
        assert "does not reproduce the measured loop" in plain.json()["withheld"]
        tuned = c.post(url, json={"compensator": "backlash_inverse", "tuning": {"Kc": 0.3, "Ti": 20.0}})
        assert tuned.status_code == 200, tuned.text
        body = tuned.json()
        assert body["withheld"] is None
        assert body["controller"] == {"Kc": 0.3, "Ti": 20.0, "source": "supplied"}
        # trying a tuning stores nothing
        assert c.get("/api/v1/loops/TC302/tuning").json()["tuning"] is None
        bad = c.post(url, json={"compensator": "none", "tuning": {"Kc": 0.0}})
        assert bad.status_code == 422


def test_the_real_analysis_carries_the_measured_loop_and_uses_a_stored_tuning(tmp_path: pathlib.Path,
                                                                              sqlite_url: str) -> None:
    # app.jobs.analyse_loop: diagnose with the stored tuning, the report's compensation section
    with app_client(tmp_path, sqlite_url) as c:
        _upload(c, "FC206.csv", stiction_csv(3, n=3000, S=10.0, J=7.0))
        comp = c.get("/api/v1/loops/FC206/report").json()["compensation"]
        assert comp["controller_source"] == "identified"
        m = comp["measured"]
        assert set(m) == {"var_pv", "var_op", "pv_amplitude", "op_amplitude", "period"} and m["var_pv"] > 0
        # predicted only with the measured variance reproduced, else withheld with the reason
        if comp["withheld"] is None:
            assert 0.5 <= comp["predicted"]["none"]["var_pv"] / m["var_pv"] <= 2.0
        else:
            assert comp["predicted"] == {}
        r = c.post("/api/v1/loops/FC206/tuning", json={"Kc": 0.15, "Ti": 1.0})
        assert r.status_code == 202 and wait_job(c, r.json()["job_id"])["state"] == "done"
        comp = c.get("/api/v1/loops/FC206/report").json()["compensation"]
        assert comp["controller_source"] == "supplied"
        assert (comp["loop_model"]["controller"]["Kc"], comp["loop_model"]["controller"]["Ti"]) == (0.15, 1.0)
