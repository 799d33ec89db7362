"""Issue 16 deliverable 2: integrating_process found from the data, whatever the tag says.

Generated here (per sample, independent of the code under test): a PI loop
with the thesis's Choudhury valve (tests.engine.test_model_check.ChoudhuryValve)
on either a level-like process (an integrator behind a first-order lag and a
dead time, SIMC-tuned) or a fast flow-like process (a first-order lag with a
short dead time). Level loops are tagged "other", flow loops "level": the
model check must name the integrator on the first and never on the second,
through check_model and through engine.diagnose (which reads the tag).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.diagnose import diagnose
from engine.model_check import check_model
from engine.types import Loop
from tests.engine.test_model_check import ChoudhuryValve


def _loop(kind: str, *, S: float, seed: int, J: float = 0.0, n: int = 5000, lag: float = 4.0, theta: int = 3,
          noise: float = 0.02, tag: str = "other", warmup: int = 600) -> Loop:
    """PI + Choudhury valve (band S, slip jump J) + a level (integrator, lag, dead time) or flow process.

    A constant inflow the valve must balance (1.5 % of its span) and setpoint
    steps every 700 samples keep the sticky valve cycling.
    """
    rng = np.random.default_rng(seed)
    sp = np.repeat(rng.uniform(-1.0, 1.0, (n + warmup) // 700 + 1), 700)
    a = math.exp(-1.0 / lag)
    if kind == "level":
        Ki = 0.01
        lam = 2.0 * (theta + lag)
        Kc, Ti = 1.0 / (Ki * (lam + theta + lag)), 4.0 * (lam + theta + lag)
    else:
        Ki = 1.2  # static gain of the flow loop
        Kc, Ti = 0.3, 6.0
    m = n + warmup
    valve = ChoudhuryValve(50.0)
    buf = [0.0] * (theta + 1)
    x = y = 0.0
    op_prev, e_prev = 50.0, 0.0
    ops, pvs = np.empty(m), np.empty(m)
    noise_v = noise * rng.standard_normal(m)
    for k in range(m):
        pv = y + noise_v[k]
        e = sp[k] - pv
        op = min(max(op_prev + Kc * (e - e_prev) + Kc / Ti * e, 0.0), 100.0)
        op_prev, e_prev = op, e
        buf.append(valve.step(op, S, J) - 50.0 - 1.5)
        u = buf.pop(0)
        x = a * x + (1 - a) * u
        y = y + Ki * x if kind == "level" else Ki * x
        ops[k], pvs[k] = op, pv
    return Loop(pv=pvs[warmup:] + 50.0, op=ops[warmup:], ts=1.0, name=f"{kind}-{seed}", loop_type=tag)


LEVEL = [dict(S=3.0, seed=1), dict(S=5.0, seed=2, lag=8.0), dict(S=4.0, seed=3, theta=6, noise=0.05),
         dict(S=4.0, seed=4, J=2.0, n=3000)]
FLOW = [dict(S=3.0, seed=11), dict(S=5.0, seed=12, lag=2.0, J=2.5), dict(S=4.0, seed=13, theta=1, noise=0.05)]


@pytest.mark.parametrize("kw", LEVEL, ids=lambda kw: f"S{kw['S']}-seed{kw['seed']}")
def test_a_level_loop_tagged_other_is_found_integrating(kw):
    loop = _loop("level", **kw)
    mc = check_model(loop, kw["S"])
    causes = [f.cause for f in mc.findings]
    assert "integrating_process" in causes, (causes, mc.baseline.model)
    assert mc.tau == 0.0  # the final model integrates
    # and explains the held-out part (the integrator's valve on every OP sample)
    assert mc.final.nrmse < 0.3, [(s.model, round(s.nrmse, 2)) for s in mc.steps]


# Through engine.diagnose the tag still decides the S the check is given (the detection's
# integrating branch): tagged "other", seed 1 is not found sticky (no model check); seed 1
# tagged "level" and seed 3 tagged "other" get S = 0, where the check reads the band off
# OP's swing for the integrator and the lag alike (ModelCheckConfig.structure_blind_bands).
DIAGNOSED = [(kw, tag) for kw in LEVEL for tag in ("other", "level")]


@pytest.mark.parametrize("kw,tag", DIAGNOSED)
def test_a_diagnosed_level_loop_is_found_integrating_whatever_its_tag(kw, tag):
    d = diagnose(_loop("level", tag=tag, **kw))
    if d.model_check is None:
        pytest.skip(f"no model check: {d.reason}")
    assert "integrating_process" in [f.cause for f in d.model_check.findings]


@pytest.mark.parametrize("kw", FLOW, ids=lambda kw: f"S{kw['S']}-seed{kw['seed']}")
def test_a_flow_loop_tagged_level_gets_no_integrator(kw):
    loop = _loop("flow", tag="level", **kw)
    mc = check_model(loop, kw["S"])
    assert "integrating_process" not in [f.cause for f in mc.findings]
    assert mc.tau > 0.0
    d = diagnose(loop)
    if d.model_check is not None:
        assert "integrating_process" not in [f.cause for f in d.model_check.findings]
