"""The baseline's valve is re-identified on the fit part where the prior band is far off (issue 16).

Without a valve position quantification's S is a prior, on the development
test family often 30-100 % off (or 0: no band found on a sticky loop). The
contract baseline's linear part then absorbs the valve's error and no single
extension can gain on it. The check re-tunes the band on the fit part and keeps
it where it predicts the validation part better (``baseline_valve``, off by
default: these tests switch it on).
"""

from __future__ import annotations

import numpy as np
import pytest

from engine.model_check import ModelCheckConfig, check_model
from tests.engine.test_model_check import _loop

CONTRACT = ModelCheckConfig(baseline_valve=False)
RETUNED = ModelCheckConfig(baseline_valve=True)


# (the thesis loop given 1.8 S is not re-identified: with the contract
# baseline's linear part fixed no band of the grid fits its fit part better)
@pytest.mark.parametrize("kw, factor", [(dict(process="fopdt", S=5.0, seed=0), 0.45),
                                        (dict(process="fopdt", S=5.0, seed=0), 1.8),
                                        (dict(process="thesis", S=4.0, seed=4), 0.45)],
                         ids=["fopdt-0.45", "fopdt-1.8", "thesis-0.45"])
def test_a_band_far_off_is_re_identified_on_the_fit_part(kw, factor):
    loop = _loop(**kw)
    S_true = kw["S"]
    mc = check_model(loop, S_true * factor, config=RETUNED)
    contract = check_model(loop, S_true * factor, config=CONTRACT)
    # the re-identified baseline predicts the parts it was not fitted on better
    assert mc.baseline.nrmse_validation < contract.baseline.nrmse_validation
    assert mc.baseline.nrmse < 0.5 * contract.baseline.nrmse
    # and nothing is hidden in these loops: the band alone names no cause
    assert mc.findings == (), [(f.cause, round(f.gain_validation, 3)) for f in mc.findings]
    assert abs(mc.S - S_true) <= 0.3 * S_true, mc.S


@pytest.mark.parametrize("kw", [dict(process="fopdt", S=5.0, seed=0), dict(process="thesis", S=4.0, seed=4)],
                         ids=["fopdt", "thesis"])
def test_no_band_on_a_sticky_loop_gets_one_from_ops_swing(kw):
    """S = 0 (diagnose found no band): a band read off OP's swing predicts better than a linear valve."""
    loop = _loop(**kw)
    mc = check_model(loop, 0.0, config=RETUNED)
    contract = check_model(loop, 0.0, config=CONTRACT)
    assert mc.baseline.nrmse_validation < contract.baseline.nrmse_validation
    assert mc.baseline.nrmse < contract.baseline.nrmse
    assert mc.S > 0


def test_a_band_near_the_truth_keeps_the_contract_baseline():
    loop = _loop(process="fopdt", seed=0, S=4.0)
    mc = check_model(loop, 4.0, config=RETUNED)
    contract = check_model(loop, 4.0, config=CONTRACT)
    assert mc.baseline.nrmse_validation <= contract.baseline.nrmse_validation
    assert np.isfinite(mc.baseline.nrmse)

