"""decide(): every branch of the decision rule on hand-built evidence.

Each case writes the evidence table a loop would give (the votes, their
weights) and the loop's state, and asserts the verdict the documented rule
(engine.diagnose.decide, Notes) requires; the scores are the hand-computed
sums of weight x vote.
"""

from __future__ import annotations

import dataclasses

import pytest

from engine.diagnose import Decision, DiagnoseConfig, LoopState
from engine.diagnose import decide as _decide
from engine.evidence import Evidence
from engine.probability import ProbabilityModel

#: The rules alone: a probability model without coefficients (the verdict of the
#: calibrated model is tested in test_probability.py; these rules still give its reasons).
RULES = ProbabilityModel(intercept=0.0)


def decide(ev: tuple[Evidence, ...], cfg: DiagnoseConfig, state: LoopState) -> Decision:
    return _decide(ev, cfg, state, RULES)

CFG = DiagnoseConfig()
NAN = float("nan")
OSC = LoopState(oscillating=True)
QUIET = LoopState(oscillating=False)


def row(test: str, says: str, weight: float = 1.0, value: float = NAN, reason: str = "") -> Evidence:
    return Evidence(test=test, value=value, threshold=0.0, says=says, weight=weight, reason=reason or test)


def test_score_is_the_weighted_vote():
    ev = (row("bicoherence", "stiction"), row("yamashita", "no_stiction", 0.4),
          row("area_ratio", "n/a"), row("horch_xcorr", "no_stiction", 0.5))
    assert decide(ev, CFG, OSC).score == pytest.approx(1.0 - 0.4 - 0.5)


def test_two_independent_witnesses_say_stiction():
    ev = (row("bicoherence", "stiction"), row("area_ratio", "stiction"), row("horch_xcorr", "no_stiction"))
    dec = decide(ev + (row("op_curve_fit", "stiction"),), CFG, OSC)
    assert dec.verdict == "stiction" and dec.score == pytest.approx(2.0)
    assert "bicoherence" in dec.reason and "area_ratio" in dec.reason


def test_one_test_alone_is_never_enough_however_heavy():
    # Yamashita on OP-MV at full trust weighs 2 (>= stiction_score), but it is one test
    dec = decide((row("yamashita", "stiction", 2.0),), CFG, OSC)
    assert dec.score == pytest.approx(2.0)
    assert dec.verdict == "inconclusive"


def test_half_weight_tests_add_to_the_score_but_are_no_witnesses():
    # score 2.0 >= 1.5, but only one test of full weight (witness_weight 0.75)
    ev = (row("area_ratio", "stiction"), row("yamashita", "stiction", 0.5), row("bicoherence", "stiction", 0.5))
    dec = decide(ev, CFG, OSC)
    assert dec.score == pytest.approx(2.0)
    assert dec.verdict == "inconclusive"


def test_two_witnesses_need_the_score_too():
    ev = (row("area_ratio", "stiction"), row("curve_fit_index", "stiction"), row("bicoherence", "no_stiction", 0.5))
    dec = decide(ev, CFG, OSC)
    assert dec.score == pytest.approx(1.5)
    assert dec.verdict == "stiction"  # exactly on stiction_score counts (>=)
    ev = ev + (row("horch_xcorr", "no_stiction", 0.25),)
    assert decide(ev, CFG, OSC).verdict == "inconclusive"  # 1.25 < 1.5


@pytest.mark.parametrize("direct", ["stickslip_mv", "stickslip_ramp"])
def test_a_direct_test_alone_suffices(direct):
    dec = decide((row(direct, "stiction", 2.0), row("bicoherence", "n/a")), CFG, QUIET)
    assert dec.verdict == "stiction"


def test_the_config_sets_the_thresholds():
    ev = (row("bicoherence", "stiction"), row("area_ratio", "stiction"))
    assert decide(ev, CFG, OSC).verdict == "stiction"
    assert decide(ev, dataclasses.replace(CFG, stiction_score=2.5), OSC).verdict == "inconclusive"
    assert decide(ev, dataclasses.replace(CFG, min_stiction_tests=3), OSC).verdict == "inconclusive"


def test_oscillating_loop_with_the_evidence_against_is_no_stiction():
    ev = (row("bicoherence", "no_stiction", 0.5), row("horch_xcorr", "no_stiction"), row("area_ratio", "n/a"))
    dec = decide(ev, CFG, OSC)
    assert dec.verdict == "no_stiction" and dec.score == pytest.approx(-1.5)
    assert "bicoherence" in dec.reason and "horch_xcorr" in dec.reason


def test_split_evidence_of_an_oscillating_loop_is_inconclusive():
    ev = (row("bicoherence", "stiction"), row("horch_xcorr", "no_stiction"), row("area_ratio", "no_stiction"))
    dec = decide(ev, CFG, OSC)  # score -1 reaches no_stiction_score: cleared
    assert dec.verdict == "no_stiction"
    dec = decide(ev + (row("op_curve_fit", "stiction", 0.5),), CFG, OSC)
    assert dec.verdict == "inconclusive" and dec.score == pytest.approx(-0.5)
    assert "for: bicoherence" in dec.reason and "against: horch_xcorr, area_ratio" in dec.reason


def test_no_oscillation_and_no_episode_is_no_stiction():
    dec = decide((row("yamashita", "no_stiction", 2.0),), CFG, QUIET)
    assert dec.verdict == "no_stiction"
    assert dec.reason == "no regular oscillation and no stuck-then-slip episode"
    # one shape vote for stiction is no limit cycle: nothing a valve fault would explain
    assert decide((row("area_ratio", "stiction"),), CFG, QUIET).verdict == "no_stiction"


def test_chance_holds_without_oscillation_are_named():
    ev = (row("stickslip", "n/a", value=3.0),)
    dec = decide(ev, CFG, QUIET)
    assert dec.verdict == "no_stiction"
    assert "3 stuck-then-slip episode(s)" in dec.reason and "chance holds" in dec.reason


def test_episodes_without_oscillation_keep_the_loop_open():
    # episodes say stiction but one test is not enough: not cleared either
    dec = decide((row("stickslip", "stiction", value=4.0),), CFG, QUIET)
    assert dec.verdict == "inconclusive"


def test_a_slow_swing_asks_for_a_longer_record():
    dec = decide((), CFG, LoopState(oscillating=False, swing_period=800.0))
    assert dec.verdict == "inconclusive"
    assert "800 samples" in dec.reason and "2400 samples" in dec.reason


def test_a_slow_swing_with_direct_evidence_is_still_stiction():
    dec = decide((row("stickslip_ramp", "stiction", 2.0),), CFG, LoopState(oscillating=False, swing_period=800.0))
    assert dec.verdict == "stiction"


def test_pv_frozen_is_a_stuck_valve_or_a_dead_instrument():
    ev = (row("bicoherence", "stiction"), row("area_ratio", "stiction"), row("curve_fit_index", "stiction"))
    dec = decide(ev, CFG, LoopState(oscillating=True, pv_frozen=True))
    assert dec.verdict == "inconclusive"
    assert "stuck valve or a dead instrument" in dec.reason


def test_a_stuck_valve_position_is_stiction_whatever_else_says():
    stuck = row("valve_stuck", "stiction", 2.0, value=20.0, reason="the valve is stuck: ...")
    ev = (row("yamashita", "no_stiction", 2.0), row("stickslip_mv", "n/a", 2.0), stuck)
    for state in (LoopState(oscillating=False, pv_frozen=True), QUIET, OSC):
        dec = decide(ev, CFG, state)
        assert dec.verdict == "stiction" and dec.reason == "the valve is stuck: ..."
        assert dec.score == pytest.approx(0.0)  # -2 + 2: the row counts in the score


def test_without_the_oscillation_test_no_stiction_is_unknown():
    failed = LoopState(oscillating=False, oscillation_failure="InsufficientData: too short")
    dec = decide((), CFG, failed)
    assert dec.verdict == "inconclusive" and "InsufficientData: too short" in dec.reason
    # a verdict of stiction does not rest on the oscillation test
    dec = decide((row("stickslip_mv", "stiction", 2.0),), CFG, failed)
    assert dec.verdict == "stiction"


def test_level_loop_shape_tests_are_witnesses():
    # a level loop: bicoherence of the symmetric triangle says n/a, PV's
    # trapezoids and kinks say stiction
    ev = (row("bicoherence", "n/a", 0.5), row("level_curve_fit", "stiction"),
          row("level_kink_kurtosis", "stiction"), row("op_curve_fit", "n/a"))
    assert decide(ev, CFG, OSC).verdict == "stiction"


def test_level_loop_with_a_sinusoidal_pv_is_cleared():
    ev = (row("bicoherence", "n/a", 0.5), row("level_curve_fit", "no_stiction"),
          row("level_kink_kurtosis", "no_stiction"), row("stickslip", "n/a", value=5.0))
    dec = decide(ev, CFG, OSC)
    assert dec.verdict == "no_stiction" and dec.score == pytest.approx(-2.0)


def test_na_rows_never_vote():
    ev = tuple(row(t, "n/a", 2.0) for t in ("bicoherence", "yamashita", "stickslip_mv", "area_ratio"))
    dec = decide(ev, CFG, OSC)
    assert dec.score == 0.0 and dec.verdict == "inconclusive"
