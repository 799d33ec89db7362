"""diagnose on loops with setpoint steps and no limit cycle (issue 17, classes 1 and 4):
a sticky valve under slow integral action is found from the steps answered late, a valve
stuck for good is named ``stuck_valve_or_dead_instrument``."""

from __future__ import annotations

import numpy as np

from engine.diagnose import diagnose
from engine.simulate import PI, fopdt, setpoint_sequence, simulate_loop
from engine.types import Loop
from engine.valves import Choudhury


def _loop(valve, seed: int) -> Loop:
    """A fast flow loop, PI with the integral 20x slower than the process, setpoint
    steps of mixed size and sign every 1200 samples, no MV recorded."""
    n = 12000
    rng = np.random.default_rng(seed)
    values = np.cumsum(rng.choice([-1.0, 1.0], 9) * rng.uniform(0.5, 3.0, 9))
    sp = setpoint_sequence(n, [(1200.0 * (i + 1), float(v)) for i, v in enumerate(values)], initial=0.0)
    sim = simulate_loop(fopdt(1.0, 3.0, 1.0), PI(0.6, 60.0, 1.0), valve, n, sp=sp, noise_var=0.02**2, rng=seed)
    return Loop(pv=sim.pv + 50.0, op=sim.op, sp=sim.sp + 50.0, ts=1.0, name=f"step{seed}")


def test_sticky_valve_found_from_setpoint_steps_without_a_cycle():
    d = diagnose(_loop(Choudhury(2.0, 0.2), seed=1))
    row = next(e for e in d.evidence if e.test == "sp_step_response")
    assert row.says == "stiction", row.reason
    assert d.verdict == "stiction", d.reason


def test_healthy_loop_with_setpoint_steps_not_called_sticky():
    d = diagnose(_loop(None, seed=1))
    assert d.verdict != "stiction", d.reason
    assert all(e.says != "stiction" for e in d.evidence), d.evidence


def test_stuck_valve_under_setpoint_steps_is_named():
    d = diagnose(_loop(Choudhury(400.0, 0.0), seed=3))
    assert d.cause == "stuck_valve_or_dead_instrument", d.reason
    assert d.verdict == "inconclusive"
