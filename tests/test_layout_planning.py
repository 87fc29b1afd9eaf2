"""The joint planner of a layout's receivers (`jaxmerge.planning.joint`): few cases, small
widths, so that each test compiles and runs in well under a minute."""

from __future__ import annotations

import numpy as np
import pytest

from jaxmerge.layout import LAYOUTS
from jaxmerge.planning import LayoutPlanner, joint_actions, movers_arg
from jaxmerge.planning.feasibility import receivers_can_merge
from train.layout_yardstick import reference_replay, replay_plans


def plan(name: str, width: int, cases: int):
    planner = LayoutPlanner(LAYOUTS[name], width)
    intents, triggers = LAYOUTS[name].case_arrays()
    states = planner.start_states(intents[:cases], triggers[:cases])
    return planner, states, planner.search(states)


def test_joint_actions_count_the_movers():
    assert joint_actions(3).shape == (125, 3)
    one = joint_actions(6, movers=1)
    assert one.shape == (1 + 4 * 6, 6) and np.all(joint_actions(1)[:, 0] == np.arange(5))
    assert np.all(np.sum(one != 1, axis=1) <= 1)
    assert movers_arg("all") is None and movers_arg("2") == 2


def test_plans_replay_exactly_in_the_evaluator_and_in_highway_env():
    planner, states, plans = plan("two_by_two", width=4, cases=2)
    replayed = replay_plans(planner.env, states, plans.actions)
    np.testing.assert_array_equal(replayed["return"], plans.returns)
    np.testing.assert_array_equal(replayed["actions"], plans.actions)
    np.testing.assert_array_equal(replayed["merged"], plans.merged)
    np.testing.assert_array_equal(replayed["vehicle_crashed"], plans.vehicle_crashed)
    np.testing.assert_allclose(plans.return_per_receiver, plans.returns.sum(axis=1) / 2,
                               rtol=1e-6)
    ref = reference_replay(LAYOUTS["two_by_two"], LAYOUTS["two_by_two"].cases[0],
                           plans.actions[0])
    np.testing.assert_array_equal(ref["actions"], plans.actions[0])
    np.testing.assert_allclose(ref["return"], plans.returns[0], atol=1e-4)


def test_the_planner_merges_where_random_plans_do():
    random = receivers_can_merge(LAYOUTS["paper"], plans=16, seed=1)
    _, _, plans = plan("paper", width=8, cases=3)
    for label, found in zip(random, plans.merged_crash_free, strict=False):
        if random[label]["merging_crash_free"]:
            assert found, label


@pytest.mark.parametrize("make, message", [
    (lambda: LayoutPlanner(LAYOUTS["paper"], width=0), "width must be an int >= 1"),
    (lambda: LayoutPlanner("nowhere"), "unknown layout 'nowhere'"),
    (lambda: LayoutPlanner(3), "needs a jaxmerge Layout"),
    (lambda: joint_actions(2, movers=0), "movers must be a positive int"),
    (lambda: movers_arg("none"), "movers must be a positive int or 'all'"),
])
def test_bad_input_is_a_one_line_value_error(make, message):
    with pytest.raises(ValueError, match=message) as error:
        make()
    assert "\n" not in str(error.value)
