"""Which estimate the report's S comes from without MV (issue 16, item 4).

A sticky valve under setpoint steps without a regular cycle: PV's stuck-then-
slip episodes seed S, and the identification (Jelali 2008) refines it. The
episodes alone read the band short (PV's flat phase starts only once the
process has settled after the valve stuck); the report must carry the
identification's band, within 15 % of the hidden one.
"""

from __future__ import annotations

import pytest

from engine.diagnose import diagnose
from tests.engine.test_model_check import _loop

#: (process, tuning, hidden S, seed): no cycle, setpoint steps every 500 samples
CASES = [("thesis", 1, 3.0, 5), ("thesis", 1, 5.0, 10), ("fopdt", 0, 4.0, 7)]


@pytest.mark.parametrize("case", CASES, ids=[f"{p}-{s}" for p, _, _, s in CASES])
def test_stuck_phases_seed_the_identification_which_measures_the_band(case):
    process, tuning, S, seed = case
    d = diagnose(_loop(process=process, tuning=tuning, S=S, sp_range=(-5, 5), every=500, seed=seed))
    assert d.verdict == "stiction"
    assert d.S_source == "identification"
    assert abs(d.S - S) <= 0.15 * S, d.S
