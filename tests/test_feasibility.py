"""The scenario is feasible (docs/scenario.md, constraints 1-2) with the placement in `scenario.py`.

(a) AV 2 collision-free in >= 99 % of jittered starts in every case, AV 1 held on the ramp.
    CI runs the first CI_STARTS = 5 of the 200 starts per case that `scripts/feasibility.py`
    reports (the same seed, so the same starts); `-m slow` runs all 200.
(b) The intent matters, over the open-loop receiver plans of `feasibility.receiver_plans` from
    the nominal start: each case's best plan merges as the paper's Figure 2 describes; the
    best plan of a receiver told the intent differs between intents (pair by pair; the pairs
    measured to share a best plan are strict xfails, with the numbers); and the best single
    plan for all intents scores below the per-intent best. CI checks the four middle-trigger
    cases with 3 speed steps; `-m slow` checks all ten cases with 4 (the figures of
    docs/scenario.md).
Also the machinery: the search's jitter is `Scenario.sample`'s, the plan trie equals plain
rollouts, and the value arithmetic on a hand-made table.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from jaxmerge import scenario as sc
from jaxmerge.planning import feasibility as fz

SEED = 0  # scripts/feasibility.py's default: CI's starts are the first of the reported 200
CI_STARTS = 5
FULL_STARTS = 200
MIN_COLLISION_FREE = 0.99  # docs/scenario.md, constraint 1
CI_CASES = (("IDLE", None), ("LANE_LEFT", 250.0), ("FASTER", 220.0), ("SLOWER", 190.0))


def same_outcome(a: fz.Outcome, b: fz.Outcome) -> bool:
    nan_a, nan_b = math.isnan(a.lead), math.isnan(b.lead)
    fields = ("score", "steps", "crashed", "merge_step", "sender_step", "sender_crashed")
    return all(getattr(a, f) == getattr(b, f) for f in fields) and (
        nan_a == nan_b and (nan_a or a.lead == b.lead))


# ------------------------------------------------------------------------------ machinery
def test_placement_jitter_is_scenario_sample():
    placement = fz.Placement.current()
    for k, case in enumerate(sc.CASES):
        ours = placement.jittered(*case, np.random.default_rng([SEED, k]))
        theirs = sc.Scenario.sample(np.random.default_rng([SEED, k]), intent=case[0],
                                    trigger=case[1])
        assert ours == theirs
    assert placement.nominal("IDLE", None) == sc.Scenario.nominal("IDLE")
    assert min(placement.margins()) >= sc.HUMAN_S_JITTER


def test_receiver_plans_structure():
    speed_steps, horizon = 3, sc.MAX_EPISODE_STEPS
    plans = fz.receiver_plans(speed_steps)
    assert len(plans) == len(set(plans)) == 3 ** speed_steps * (horizon - speed_steps + 1)
    for plan in plans:
        assert len(plan) == horizon
        assert set(plan[:speed_steps]) <= set(fz.SPEED_ACTIONS)
        assert set(plan[speed_steps:]) <= {fz.IDLE, fz.MERGE_ACTION}
        assert plan.count(fz.MERGE_ACTION) <= 1
    # Among equal scores `intent_value` picks the first: the plan with the fewest speed changes.
    changes = [sum(a != fz.IDLE for a in plan[:speed_steps]) for plan in plans]
    assert changes == sorted(changes) and changes[0] == 0
    assert fz.describe_plan(plans[0]) == "LANE_LEFT@4"
    assert fz.describe_plan(plans[0], steps=3) == "IDLE"
    faster_merge = (3, 3, 1, 1, 1, 1, 0) + (1,) * 13
    assert fz.describe_plan(faster_merge) == "FASTER@1 FASTER@2 LANE_LEFT@7"


def test_plan_trie_equals_rollouts():
    scenario = fz.Placement.current().nominal("SLOWER", 190.0)
    plans = fz.receiver_plans(2)
    outcomes = fz.plan_scores(scenario, plans)
    # One plan of each distinct score (the trie's shared and merged branches), up to 12, and a
    # few at random, each re-run plainly.
    first_of_score = list({o.score: i for i, o in reversed(list(enumerate(outcomes)))}.values())
    rng = np.random.default_rng(1)
    picked = first_of_score[:12] + list(rng.choice(len(plans), 4, replace=False))
    for i in picked:
        assert same_outcome(outcomes[i], fz.rollout(scenario, plans[i])), fz.describe_plan(
            plans[i])
    # The table holds more than one kind of outcome (merges and obstacle crashes at least).
    assert len({(o.merge_step, o.crashed) for o in outcomes}) > 2
    assert any(o.crashed for o in outcomes) and any(o.merge_step > 0 for o in outcomes)


def test_value_arithmetic():
    cases = (("IDLE", None), ("FASTER", 190.0), ("FASTER", 220.0), ("SLOWER", 160.0))
    scores = np.array([[3.0, 1.0, 2.0],   # IDLE: plan 0 best
                       [1.0, 4.0, 2.0],   # FASTER@190: plan 1 best
                       [1.0, 2.0, 2.0],   # FASTER@220: plans 1 and 2 equal best
                       [1.0, 1.0, 3.0]])  # SLOWER@160: plan 2 best
    per_case = fz.case_value(scores, cases)
    np.testing.assert_allclose(per_case.weights, [0.5, 1 / 6, 1 / 6, 1 / 6])  # 1/4 : 1/12 each
    np.testing.assert_array_equal(per_case.best, [0, 1, 1, 2])  # the first of equals
    # Weighted means of the plans: 2.0, 1.5/3 + 7/6, 1.0 + 7/6: plan 2 is the best single plan.
    assert per_case.common == 2
    assert per_case.informed == pytest.approx(1.5 + (4 + 2 + 3) / 6)
    assert per_case.uninformed == pytest.approx(1.0 + 7 / 6)
    # Plan 2 is also best in FASTER@220, a case of another intent than SLOWER@160's.
    assert fz.min_cross_intent_regret(per_case, cases) == 0.0

    per_intent = fz.intent_value(scores, cases)
    assert per_intent.labels == ("IDLE", "FASTER", "SLOWER")
    np.testing.assert_allclose(per_intent.weights, [0.5, 1 / 3, 1 / 6])
    np.testing.assert_allclose(per_intent.scores[1], [1.0, 3.0, 2.0])  # FASTER's mean
    np.testing.assert_array_equal(per_intent.best, [0, 1, 2])
    assert per_intent.common == 2
    assert per_intent.value == pytest.approx(3.0 - (1.0 + 2 / 3 + 0.5))
    np.testing.assert_allclose(per_intent.regret(), [[0, 2, 2], [2, 0, 2], [1, 1, 0]])
    assert per_intent.pair_regrets() == pytest.approx(
        {("IDLE", "FASTER"): 2.0, ("IDLE", "SLOWER"): 1.0, ("FASTER", "SLOWER"): 1.0})


def test_figure2_behaviour():
    def outcome(lead, merge_step=9, sender_step=8, crashed=False):
        return fz.Outcome(score=0.0, steps=12, crashed=crashed, merge_step=merge_step,
                          lead=lead, sender_step=sender_step, sender_crashed=False)

    assert fz.figure2_behaviour(("IDLE", None), outcome(-5.0, sender_step=-1))
    assert not fz.figure2_behaviour(("IDLE", None), outcome(+5.0, sender_step=-1))
    assert fz.figure2_behaviour(("FASTER", 220.0), outcome(-5.0))
    assert fz.figure2_behaviour(("SLOWER", 190.0), outcome(+5.0))
    assert not fz.figure2_behaviour(("SLOWER", 190.0), outcome(-5.0))
    assert fz.figure2_behaviour(("LANE_LEFT", 250.0), outcome(-2.0, merge_step=9, sender_step=9))
    assert not fz.figure2_behaviour(("LANE_LEFT", 250.0), outcome(+9.0, merge_step=8,
                                                                  sender_step=9))
    assert not fz.figure2_behaviour(("LANE_LEFT", 250.0), outcome(-30.0, merge_step=9,
                                                                  sender_step=9))
    assert not fz.figure2_behaviour(("SLOWER", 190.0), outcome(+5.0, crashed=True))
    assert not fz.figure2_behaviour(("IDLE", None), outcome(math.nan, merge_step=-1))


# ------------------------------------------------------------------------------ (a)
def check_sender_safety(starts: int) -> None:
    results = fz.sender_safety(fz.Placement.current(), starts, SEED)
    assert [r.case for r in results] == list(sc.CASES)
    rates = {fz.case_name(r.case): r.collision_free_rate for r in results}
    assert min(rates.values()) >= MIN_COLLISION_FREE, rates


def test_sender_safety_ci():
    # 5 starts per case: with >= 99 % required, any collision fails (as it would in 200 only
    # if it were one of 2); these are the first 5 of the slow test's 200.
    check_sender_safety(CI_STARTS)


@pytest.mark.slow
def test_sender_safety_full():
    check_sender_safety(FULL_STARTS)


def test_sender_crash_is_detected():
    # The check can fail: a human parked in lane 1 just ahead of AV 2, slower, is rear-ended
    # (AV 2 never brakes).
    placement = fz.Placement.current()
    humans = ((sc.LANE_ID[("a", "b", 1)], 60.0, 20.0),) + placement.humans[1:]
    assert fz.sender_crashes(fz.Placement(placement.av1_s, humans).nominal("IDLE", None))


# ------------------------------------------------------------------------------ (b)
@dataclasses.dataclass(frozen=True)
class PlanTable:
    cases: tuple
    plans: tuple
    outcomes: list  # [case][plan] Outcome

    @property
    def scores(self) -> np.ndarray:
        return np.array([[o.score for o in row] for row in self.outcomes])

    def best_outcomes(self) -> list:
        value = fz.case_value(self.scores, self.cases)
        return [self.outcomes[c][b] for c, b in enumerate(value.best)]

    def report(self) -> dict:
        """Each case's best plan, score, lead and merge / sender steps: the assertion message."""
        value = fz.case_value(self.scores, self.cases)
        return {fz.case_name(c): (fz.describe_plan(self.plans[b], o.steps), round(o.score, 3),
                                  round(o.lead, 1), o.merge_step, o.sender_step)
                for c, b, o in zip(self.cases, value.best, self.best_outcomes(), strict=True)}


def plan_table(cases, speed_steps: int) -> PlanTable:
    plans = fz.receiver_plans(speed_steps)
    return PlanTable(tuple(cases), plans, fz.score_table(fz.Placement.current(), plans, cases))


@pytest.fixture(scope="module")
def ci_table() -> PlanTable:
    return plan_table(CI_CASES, speed_steps=3)


@pytest.fixture(scope="module")
def full_table() -> PlanTable:
    return plan_table(sc.CASES, speed_steps=4)


def check_figure2(table: PlanTable) -> None:
    # How the intent changes the best merge, as the paper's Figure 2 describes the trained AV 1:
    # behind AV 2 under IDLE / FASTER, in front under SLOWER, alongside it at its lane change
    # under LANE_LEFT; and no best plan crashes.
    behaviours = [fz.figure2_behaviour(c, o) for c, o in zip(table.cases, table.best_outcomes(),
                                                             strict=True)]
    assert all(behaviours), table.report()


# The value of knowing the intent, in reward (per-intent best minus the best single plan, as
# training weights the intents). Measured: 0.290 on the CI set (4 cases, 3 speed steps), 0.613
# on all 10 cases with 4 (docs/scenario.md); about half the smaller is asked, so a small
# change in the dynamics passes but an intent that stops mattering fails.
MIN_VALUE = 0.15
# Two intents' best plans differ when each one's best plan loses reward in the other's cases.
# The smallest measured loss among differing pairs is 0.025 (IDLE / FASTER, all cases); float
# noise is ~1e-12. So "differ" is asked as a loss above 0.01.
MIN_PAIR_REGRET = 0.01
INTENT_PAIRS = tuple((a, b) for i, a in enumerate(sc.INTENTS) for b in sc.INTENTS[i + 1:])
# Pairs whose best plans are the same in the measured figures (strict xfail: if they come to
# differ, the test says so and docs/scenario.md must be updated).
SHARED_BEST = {
    "ci": {("LANE_LEFT", "SLOWER"): "LANE_LEFT@250 and SLOWER@190 both best with "
                                    "FASTER@1 FASTER@2 LANE_LEFT@9 (loss 0.000)"},
    "full": {("LANE_LEFT", "FASTER"): "LANE_LEFT and FASTER both best with "
                                      "FASTER@2 FASTER@3 LANE_LEFT@10 (loss 0.000)"},
}


def pair_params(kind: str):
    return [pytest.param(a, b, marks=pytest.mark.xfail(reason=SHARED_BEST[kind][(a, b)],
                                                       strict=True))
            if (a, b) in SHARED_BEST[kind] else (a, b) for a, b in INTENT_PAIRS]


def check_value(table: PlanTable) -> None:
    value = fz.intent_value(table.scores, table.cases)
    # The best single plan for all intents scores below the per-intent best.
    assert value.value > MIN_VALUE, (value.informed, value.uninformed, table.report())


def check_pair(table: PlanTable, first: str, second: str) -> None:
    value = fz.intent_value(table.scores, table.cases)
    regret = value.pair_regrets()[(first, second)]
    assert regret > MIN_PAIR_REGRET, (regret, table.report())


def test_best_merges_follow_figure2_ci(ci_table):
    check_figure2(ci_table)


def test_knowing_the_intent_pays_ci(ci_table):
    check_value(ci_table)


@pytest.mark.parametrize(("first", "second"), pair_params("ci"))
def test_best_plan_differs_between_intents_ci(ci_table, first, second):
    check_pair(ci_table, first, second)


@pytest.mark.slow
def test_best_merges_follow_figure2_full(full_table):
    check_figure2(full_table)


@pytest.mark.slow
def test_knowing_the_intent_pays_full(full_table):
    check_value(full_table)


@pytest.mark.slow
@pytest.mark.parametrize(("first", "second"), pair_params("full"))
def test_best_plan_differs_between_intents_full(full_table, first, second):
    check_pair(full_table, first, second)
