"""The planner on a layout with several receivers (`jaxmerge.planning.search` over joint actions).

One compiled search (`two_by_two`, width 8, one mover per step) of 8 of its 40 cases from the
nominal start (the first sender IDLE or SLOWER@160, the second IDLE or one of its FASTER
triggers) serves the tests:
- the information: the partition holds on every searched node, every split is observable,
  and cases the partition joins get the same joint action;
- the policies replay: in the JAX env to the searched team returns exactly, in highway-env
  within the paper planner's tolerance;
- more information is worth at least as much (V_case >= V_intent >= V_none on these cases);
- a joint-action guide is kept within reach by a narrower search;
- `plan_each` (each state searched alone, the case known) finds the case level's plans.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxmerge import planning
from jaxmerge.layout import TWO_BY_TWO

# Cases of `TWO_BY_TWO.cases`: the first sender IDLE (0-3) or SLOWER@160 (28-31), the second
# sender IDLE or FASTER at each of its triggers.
CASES = (0, 1, 2, 3, 28, 29, 30, 31)
# The paper planner's float32-against-float64 bound per receiver (tests/test_planning.py), for
# the team return of two: `train.yardstick --layout two_by_two` measured up to 1.1e-5 over the
# nominal start's 120 episodes.
REFERENCE_TOLERANCE = 2e-5


@pytest.fixture(scope="module")
def planner():
    return planning.Planner(TWO_BY_TWO, planning.SearchConfig(width=8, reserve=4), CASES,
                            movers=1)


@pytest.fixture(scope="module")
def states(planner):
    return planning.start_states(planner.env, planning.jittered_starts(0, layout=TWO_BY_TWO),
                                 planner.cases)


@pytest.fixture(scope="module")
def results(planner, states):
    return {level: planner.search(level, states) for level in planning.LEVELS}


def test_cases_are_the_layouts():
    names = [tuple(name for name, _ in TWO_BY_TWO.cases[c]) for c in CASES]
    assert names[:4] == [("IDLE", "IDLE")] + [("IDLE", "FASTER")] * 3
    assert names[4:] == [("SLOWER", "IDLE")] + [("SLOWER", "FASTER")] * 3
    assert planning.joint_actions(2, movers=1).shape == (9, 2)


def test_policies_respect_the_information(results):
    for level, result in results.items():
        assert result.partition_violations == 0.0, level
        if level != "case":
            assert result.split_margin > 0.0, level
        actions = result.actions[0]  # (C, H) joint action indices
        for t in range(actions.shape[1]):
            for c in range(len(CASES)):
                k = result.partition[t, c]
                both = (actions[c, t] >= 0) & (actions[k, t] >= 0)
                assert not both or actions[c, t] == actions[k, t], (level, t, c, k)
    # Without sharing the first sender's SLOWER is told apart only once it slows.
    none = results["none"].partition
    assert none[0, 4] == none[0, 0] and none[-1, 4] != none[-1, 0]
    assert results["intent"].partition[0, 4] != results["intent"].partition[0, 0]


def test_replays_give_the_searched_returns(planner, states, results):
    flat = jax.tree.map(lambda x: x[0], states)
    for level, result in results.items():
        actions = result.receiver_actions[0]  # (C, H, K)
        assert actions.shape == (len(CASES), 20, 2)
        replayed = planning.replay(planner.env, flat, actions)
        np.testing.assert_array_equal(np.asarray(replayed["return"]), result.returns[0], level)
    # highway-env: the "none" level's episodes of the first two cases and the first SLOWER's.
    result, picked = results["none"], [0, 1, 4]
    episodes = planning.case_episodes(TWO_BY_TWO, planning.jittered_starts(0, layout=TWO_BY_TWO)[0],
                                      [CASES[i] for i in picked])
    reference = planning.reference_replay(TWO_BY_TWO, episodes, result.receiver_actions[0][picked])
    np.testing.assert_allclose(reference["return"], result.returns[0][picked], rtol=0,
                               atol=REFERENCE_TOLERANCE)


def test_more_information_is_worth_more(results):
    values = {level: result.value[0] for level, result in results.items()}
    assert values["case"] >= values["intent"] >= values["none"], values


def test_a_joint_guide_is_kept_within_reach(states, results):
    narrow = planning.Planner(TWO_BY_TWO, planning.SearchConfig(width=2, reserve=1), CASES,
                              movers=1)
    guide = results["intent"].actions[0]
    result = narrow.search("intent", states, guides=guide[None])
    assert result.value[0] >= results["intent"].value[0] - 1e-6
    with pytest.raises(ValueError, match="joint actions 0..8"):
        narrow.search("intent", states, guides=np.full_like(guide, 9)[None])


def test_plan_each_finds_the_case_levels_plans(planner, states, results):
    """The case level plans each case alone, so searching each case's state on its own (a batch
    that could mix placements) gives the same plans; replayed, they merge every receiver
    crash-free where `feasibility.planned_merges` says so."""
    flat = jax.tree.map(lambda x: x[0], states)
    alone = planning.plan_each(TWO_BY_TWO, flat, planner.config, movers=1)
    assert alone.returns.shape == (len(CASES), 1)
    np.testing.assert_array_equal(alone.returns[:, 0], results["case"].returns[0])
    np.testing.assert_array_equal(alone.actions[:, 0], results["case"].actions[0])
    replayed = planning.replay(planner.env, flat, alone.receiver_actions[:, 0])
    np.testing.assert_array_equal(np.asarray(replayed["return"]), alone.value)
    assert np.all(np.asarray(replayed["merged"]) & ~np.asarray(replayed["crashed"]))


def test_bad_input():
    with pytest.raises(ValueError, match="case index 40"):
        planning.Planner(TWO_BY_TWO, cases=(0, 40))
    with pytest.raises(ValueError, match="layout must be"):
        planning.Planner("nowhere")
    with pytest.raises(ValueError, match="movers"):
        planning.joint_actions(2, movers=0)
    with pytest.raises(ValueError, match="movers must be a positive int or 'all'"):
        planning.movers_arg("none")
    assert planning.movers_arg("all") is None and planning.movers_arg("2") == 2
    one = planning.joint_actions(6, movers=1)
    assert one.shape == (1 + 4 * 6, 6) and np.all(np.sum(one != 1, axis=1) <= 1)
