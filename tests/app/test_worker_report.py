"""The service's per-loop task (app.jobs.analyse_loop): the worker encodes the stored text."""

from __future__ import annotations

import json

from app.jobs import analyse_loop
from app.store import to_json
from engine.simulate import PI, fopdt, simulate_loop
from engine.valves import Choudhury


def test_the_worker_encodes_the_report_the_server_stores() -> None:
    # a sticky valve hidden in simulated data: the report must say so, and its text is the
    # one the server would have written itself (to_json), so storing it unchanged is safe
    s = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Choudhury(4.0, 1.0), 3000, noise_var=0.01, rng=3)
    out = analyse_loop(s.to_loop(name="FIC7"))
    assert out["error"] is None
    assert out["report"]["verdict"] == "stiction"
    assert out["report_json"] == to_json(out["report"])
    assert json.loads(out["report_json"])["plots"]  # the dashboard's plots are stored with it

