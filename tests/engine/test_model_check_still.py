"""A held-out part whose PV holds one value scores no model (issue 16, the baseline's numerics).

A coarsely quantized PV can rest on one lattice value for the whole validation
or test part while OP keeps moving. The NRMSE there divides by the part's std,
which is then floating-point rounding (~1e-14): the merged tree read baseline
NRMSE 6e7-1e14 on four such development loops and named causes from
residuals of 1e-7. The check must say it cannot score a model there.
"""

from __future__ import annotations

import numpy as np

from engine.model_check import check_model
from engine.types import Loop
from tests.engine.test_model_check import N, closed_loop, setpoint_steps


def _held_from(k0: int, *, offset: float = 47.3) -> Loop:
    """A sticky thesis-like loop whose PV, shifted by ``offset``, rests on one value from sample k0 on."""
    sp = setpoint_steps(N, -3.0, 3.0, 200, 5)
    op, pv, _ = closed_loop(sp=sp, seed=5)
    pv = pv + offset
    # one stored value repeated: the same float at every sample, whose mean and
    # std are rounding-sized, as a quantized PV resting on one lattice value
    pv[k0:] = pv[k0]
    return Loop(pv=pv, op=op, ts=1.0, name="held")


def test_a_validation_part_with_one_pv_value_names_no_cause_and_says_so():
    loop = _held_from(int(0.5 * N))
    mc = check_model(loop, S=4.0)
    assert not np.isfinite(mc.baseline.nrmse_validation)
    assert not np.isfinite(mc.baseline.nrmse)
    assert mc.findings == ()
    assert "PV holds one value over the validation and test parts" in mc.unexplained
    assert "names no cause" in mc.unexplained


def test_only_the_test_part_still_leaves_the_validation_score_and_says_the_test_one_is_undefined():
    loop = _held_from(int(0.7 * N))  # the test part: the last 30 %
    mc = check_model(loop, S=4.0)
    assert np.isfinite(mc.baseline.nrmse_validation) and mc.baseline.nrmse_validation < 5
    assert not np.isfinite(mc.baseline.nrmse)
    assert "PV holds one value over the test part" in mc.unexplained


def test_a_moving_pv_keeps_finite_scores_and_no_note():
    sp = setpoint_steps(N, -3.0, 3.0, 200, 5)
    op, pv, _ = closed_loop(sp=sp, seed=5)
    mc = check_model(Loop(pv=pv + 47.3, op=op, ts=1.0, name="moving"), S=4.0)
    assert np.isfinite(mc.baseline.nrmse) and np.isfinite(mc.baseline.nrmse_validation)
    assert "holds one value" not in mc.unexplained
