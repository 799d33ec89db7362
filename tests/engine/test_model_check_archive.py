"""The model check on compressed archives with the band given off (issue 16).

The hidden effect is a historian's compression on a sticky valve with J = 0
and a constant band; quantification's S is a prior, given here 15 % low or
high. A slip jump or a drifting band found after the compression finding
would be the band re-tuned, not a cause: every round's extensions must beat
the current model with its band re-tuned (engine.model_check._band_reference).
"""

from __future__ import annotations

import pytest

from engine.model_check import check_model
from tests.engine.test_model_check import HIDDEN, _loop

COMPRESSED = [kw for cause, kw in HIDDEN if cause == "historian_compression"]


@pytest.mark.parametrize("factor", [0.85, 1.15])
@pytest.mark.parametrize("kw", COMPRESSED, ids=[f"{k['process']}-{k['compress']}-{k.get('seed', 0)}" for k in COMPRESSED])
def test_a_compressed_loop_with_the_band_off_names_no_band_cause(kw, factor):
    mc = check_model(_loop(**kw), kw.get("S", 4.0) * factor)
    named = [(f.cause, round(f.gain_validation, 3), round(f.gain, 3)) for f in mc.findings]
    assert not {"slip_jump", "stiction_drift"} & {f.cause for f in mc.findings}, named
