"""marginal(): a verdict one threshold's 10 % move flips is flagged, one far from every threshold is not.

The evidence tables are hand-built; which verdict a moved threshold gives is
worked out by hand from the documented rule (engine.diagnose.decide, Notes).
"""

from __future__ import annotations

from engine.diagnose import DiagnoseConfig, LoopState, decide, marginal
from engine.evidence import Evidence
from engine.probability import STICTION_MODEL, ProbabilityModel

CFG = DiagnoseConfig()
#: The score rule alone (a model without coefficients): these tables test the rule's thresholds.
RULES = ProbabilityModel(intercept=0.0)
OSC = LoopState(oscillating=True)
NAN = float("nan")


def row(test: str, says: str, weight: float = 1.0, value: float = NAN, threshold: float = NAN) -> Evidence:
    return Evidence(test=test, value=value, threshold=threshold, says=says, weight=weight, reason=test)


def test_a_score_exactly_on_stiction_score_is_marginal():
    # two witnesses and a half-weight vote against: 1 + 1 - 0.5 = 1.5, exactly stiction_score;
    # at 1.65 the same table is inconclusive
    ev = (row("area_ratio", "stiction"), row("curve_fit_index", "stiction"), row("bicoherence", "no_stiction", 0.5))
    assert decide(ev, CFG, OSC, RULES).verdict == "stiction"
    reasons = marginal(ev, CFG, OSC, model=RULES)
    assert len(reasons) == 1 and "stiction_score" in reasons[0] and "10%" in reasons[0]


def test_a_score_far_from_every_threshold_is_not_marginal():
    ev = (row("area_ratio", "stiction"), row("curve_fit_index", "stiction"), row("op_curve_fit", "stiction"),
          row("bicoherence", "stiction"))
    assert decide(ev, CFG, OSC, RULES).verdict == "stiction"
    assert marginal(ev, CFG, OSC, model=RULES) == ()


def test_a_deciding_row_within_10_percent_of_its_threshold_is_marginal_far_from_it_not():
    # three witnesses, score 3; area_ratio's R is 1.33 against its 1.3 (2 % away): were it on the
    # other side, score 1 with two witnesses -> inconclusive
    def table(r: float) -> tuple[Evidence, ...]:
        return (row("area_ratio", "stiction", value=r, threshold=1.3), row("curve_fit_index", "stiction"),
                row("op_curve_fit", "stiction"))

    near = marginal(table(1.33), CFG, OSC, model=RULES)
    assert len(near) == 1 and "area_ratio" in near[0]
    assert marginal(table(5.6), CFG, OSC, model=RULES) == ()


def test_a_near_row_whose_vote_does_not_decide_is_not_marginal():
    # area_ratio 1.33 vs 1.3 again, but four other witnesses carry the verdict whatever it says
    ev = (row("area_ratio", "stiction", value=1.33, threshold=1.3), row("curve_fit_index", "stiction"),
          row("op_curve_fit", "stiction"), row("bicoherence", "stiction"), row("horch_xcorr", "stiction"))
    assert marginal(ev, CFG, OSC, model=RULES) == ()


def test_a_builder_threshold_is_moved_through_the_rebuilt_table():
    # a clean OP ramp of 0.52 % with PV held against ramp_travel = 0.5: at 0.55 there is no
    # ramp reading, and one witness is left (inconclusive)
    def rebuild(cfg: DiagnoseConfig) -> tuple[Evidence, ...]:
        ramp = (row("stickslip_ramp", "stiction", cfg.direct_weight),) if 0.52 >= cfg.ramp_travel else ()
        return ramp + (row("area_ratio", "stiction"),)

    ev = rebuild(CFG)
    assert decide(ev, CFG, OSC, RULES).verdict == "stiction"
    reasons = marginal(ev, CFG, OSC, rebuild=rebuild)
    assert len(reasons) == 1 and "ramp_travel" in reasons[0]
    assert not marginal(ev, CFG, OSC, model=RULES)  # without the rebuild only decide's own thresholds move


def test_a_count_moves_by_whole_steps_only():
    # exactly two witnesses against min_stiction_tests = 2: 10 % of 2 is no step, so not marginal
    ev = (row("area_ratio", "stiction"), row("curve_fit_index", "stiction"), row("op_curve_fit", "stiction", 0.5),
          row("bicoherence", "stiction", 0.5))
    assert decide(ev, CFG, OSC, RULES).verdict == "stiction"
    assert marginal(ev, CFG, OSC, model=RULES) == ()


def test_a_probability_near_its_verdict_threshold_is_marginal():
    # a calibrated model whose P for this table sits just above p_hi (within 10 %): marginal;
    # the same table far above p_hi is not
    ev = (row("area_ratio", "stiction"),)
    def model(p: float) -> ProbabilityModel:  # one coefficient gives P = p on this table
        import math
        return ProbabilityModel(intercept=math.log(p / (1 - p)) - 1.0, coef={"area_ratio:stiction": 1.0},
                                p_lo=STICTION_MODEL.p_lo, p_hi=STICTION_MODEL.p_hi)
    near, far = model(STICTION_MODEL.p_hi * 1.03), model(0.99)
    assert decide(ev, CFG, OSC, near).verdict == "stiction"
    assert any("p_hi" in r for r in marginal(ev, CFG, OSC, model=near))
    assert not any("p_hi" in r for r in marginal(ev, CFG, OSC, model=far))
