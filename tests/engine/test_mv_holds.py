"""A valve-position episode is a hold only where the position moved under half of OP's
travel (issue 17: healthy valves whose position follows OP within its noise band)."""

from __future__ import annotations

import numpy as np

from engine.evidence import DiagnoseConfig, mv_holds, stickslip_mv_evidence
from engine.stickslip import Episode, StickSlipResult


def _result(episodes):
    return StickSlipResult(tuple(episodes), len(episodes), 1.0, 1, False, 10.0, 0.01, "test episodes")


def _ramps(follow: float, rng):
    """OP ramps 1 % over each of three 200-sample phases; MV moves ``follow`` of it, plus noise."""
    op = np.concatenate([np.linspace(50.0 + i, 51.0 + i, 200) for i in range(3)])
    mv = np.concatenate([50.0 + i + follow * (np.linspace(50.0 + i, 51.0 + i, 200) - 50.0 - i) for i in range(3)])
    mv = mv + 0.05 * rng.normal(size=mv.size)
    eps = [Episode(200 * i, 200 * i + 199, 1.0, 1.0) for i in range(3)]
    return op, mv, _result(eps)


def test_a_position_that_follows_op_is_no_hold():
    op, mv, ss = _ramps(0.9, np.random.default_rng(0))
    cfg = DiagnoseConfig()
    assert mv_holds(op, mv, ss, cfg) == 0
    assert stickslip_mv_evidence(ss, cfg, 0).says == "n/a"


def test_a_position_that_stays_while_op_travels_is_a_hold():
    op, mv, ss = _ramps(0.0, np.random.default_rng(1))
    cfg = DiagnoseConfig()
    held = mv_holds(op, mv, ss, cfg)
    assert held == 3
    assert stickslip_mv_evidence(ss, cfg, held).says == "stiction"


def test_holds_are_counted_over_phases_of_many_lengths():
    # phases of 7 lengths (their end windows differ); MV holds in the even ones and
    # follows OP in the odd ones; a last phase where OP stays put is no hold either
    rng = np.random.default_rng(2)
    op_parts, mv_parts, eps, at = [], [], [], 0
    lengths = [12, 40, 97, 150, 203, 260, 333] * 3
    for j, n in enumerate(lengths):
        ramp = np.linspace(0.0, 1.0 + 0.1 * j, n)
        op_parts.append(50.0 + ramp)
        mv_parts.append(50.0 + (0.0 if j % 2 == 0 else 0.95) * ramp + 0.002 * rng.normal(size=n))
        eps.append(Episode(at, at + n - 1, float(ramp[-1]), 1.0))
        at += n
    op_parts.append(np.full(120, 50.0))
    mv_parts.append(50.0 + 0.002 * rng.normal(size=120))
    eps.append(Episode(at, at + 119, 0.0, 1.0))
    op, mv = np.concatenate(op_parts), np.concatenate(mv_parts)
    assert mv_holds(op, mv, _result(eps), DiagnoseConfig()) == sum(j % 2 == 0 for j in range(len(lengths)))
