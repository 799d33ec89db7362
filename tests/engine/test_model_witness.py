"""The model-based witness (issue 17 deliverables 1 and 2): a Hammerstein model with a
stiction valve against a linear OP -> PV model on the split's validation part, on loops
that never limit-cycle (setpoint steps under slow integral action)."""

from __future__ import annotations

import numpy as np

from engine.discriminators import model_witness
from engine.simulate import PI, fopdt, setpoint_sequence, simulate_loop
from engine.split import make_split
from engine.valves import Choudhury


def _series(valve, seed: int, n: int = 8000):
    """A flow loop with setpoint steps of mixed size and sign every 800 samples, the
    integral 20x slower than the process (no limit cycle), no MV."""
    rng = np.random.default_rng(seed)
    values = np.cumsum(rng.choice([-1.0, 1.0], n // 800) * rng.uniform(1.0, 4.0, n // 800))
    sp = setpoint_sequence(n, [(800.0 * (i + 1), float(v)) for i, v in enumerate(values)], initial=0.0)
    sim = simulate_loop(fopdt(1.0, 3.0, 1.0), PI(0.6, 60.0, 1.0), valve, n, sp=sp, noise_var=0.02**2, rng=seed)
    return sim.op, sim.pv + 50.0


def test_sticky_valve_without_a_cycle_is_witnessed_and_sized():
    op, pv = _series(Choudhury(2.0, 0.5), seed=5)
    w = model_witness(op, pv, 1.0, make_split(op.size))
    assert w.says == "stiction", w.reason
    assert w.nrmse_stiction < w.nrmse_linear
    assert 1.0 < w.S < 3.0, w.reason  # the hidden band is 2 %


def test_healthy_valve_is_one_linear_dynamic_relation():
    op, pv = _series(None, seed=5)
    w = model_witness(op, pv, 1.0, make_split(op.size))
    assert w.says == "no_stiction", w.reason


def test_the_witness_reads_nothing_of_the_test_part():
    op, pv = _series(Choudhury(2.0, 0.5), seed=6)
    split = make_split(op.size)
    a = model_witness(op, pv, 1.0, split)
    rng = np.random.default_rng(0)
    op2, pv2 = op.copy(), pv.copy()
    op2[split.test] = 50.0 + rng.normal(size=op2[split.test].size)
    pv2[split.test] = 50.0 + rng.normal(size=pv2[split.test].size)
    b = model_witness(op2, pv2, 1.0, split)
    assert (a.says, round(a.value, 9), round(a.S, 9)) == (b.says, round(b.value, 9), round(b.S, 9))


def test_op_inside_its_noise_is_not_judged():
    rng = np.random.default_rng(1)
    op = 50.0 + 0.1 * rng.normal(size=4000)
    pv = 20.0 + rng.normal(size=4000)
    w = model_witness(op, pv, 1.0, make_split(op.size))
    assert w.says == "n/a" and "not driven enough" in w.reason


def test_diagnose_carries_the_witness_as_its_own_row():
    from dataclasses import replace

    from engine.diagnose import diagnose
    from engine.probability import stiction_probability
    from engine.types import Loop

    op, pv = _series(Choudhury(2.0, 0.5), seed=7)
    d = diagnose(Loop(pv=pv, op=op, ts=1.0, name="w"))
    row = next(e for e in d.evidence if e.test == "model_witness")
    assert row.says == "stiction", row.reason
    # one witness is not a verdict alone (its calibrated weight), but it is never cleared
    assert d.verdict != "no_stiction", d.reason
    silenced = tuple(replace(e, says="n/a") if e.test == "model_witness" else e for e in d.evidence)
    osc = d.oscillation
    swing = bool(osc is not None and not osc.detected and np.isfinite(osc.swing_period_samples))
    assert d.probability > stiction_probability(silenced, oscillating=bool(osc and osc.detected), swing=swing)
    assert np.isfinite(d.S) and 1.0 < d.S < 3.0, (d.S, d.S_source)
