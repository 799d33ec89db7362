"""A sticky valve behind an integrating process not declared as one (loop type "other"):
its cycle is half-wave symmetric (PV a triangle, odd harmonics only), so the readings
whose "no" claims a sinusoid (quadratic bicoherence, area ratio, Horch) stay silent there
(engine.evidence.silence_symmetric); a linear loop under a sinusoidal load keeps them."""

from __future__ import annotations

import numpy as np

from engine.diagnose import diagnose
from engine.simulate import PI, Sinusoid, integrating, simulate_loop
from engine.types import Loop
from engine.valves import Kano

SILENCED = ("bicoherence", "area_ratio", "horch_xcorr")


def test_triangle_cycle_of_an_undeclared_integrator_is_not_read_as_a_sinusoid():
    sim = simulate_loop(integrating(0.02, 3.0), PI(3.0, 60.0, 1.0), Kano(4.0, 2.0), 6000, noise_var=0.02**2, rng=0)
    d = diagnose(Loop(pv=sim.pv + 50.0, op=sim.op, ts=1.0))
    rows = {e.test: e for e in d.evidence}
    assert rows["bicoherence_cubic"].says == "stiction", rows["bicoherence_cubic"].reason
    assert not [t for t in SILENCED if t in rows and rows[t].says == "no_stiction"], d.evidence
    assert d.verdict == "stiction", d.reason


def test_sinusoidal_load_on_a_healthy_integrating_loop_keeps_its_readings():
    sim = simulate_loop(integrating(0.02, 3.0), PI(3.0, 60.0, 1.0), None, 6000, noise_var=0.02**2, rng=0,
                        disturbances=[Sinusoid(1.0, 150.0)])
    d = diagnose(Loop(pv=sim.pv + 50.0, op=sim.op, ts=1.0))
    rows = {e.test: e for e in d.evidence}
    assert not any("third harmonic (a half" in e.reason for e in d.evidence), d.evidence
    assert d.verdict != "stiction", d.reason
    assert np.isfinite(d.probability) and d.probability < 0.5
    assert rows["bicoherence"].says in ("no_stiction", "n/a")
