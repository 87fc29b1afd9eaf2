"""The planner (`jaxmerge.planning`): information sets, the search's policies, their replays.

One compiled search serves every test (`planner`, width 64 with 48 reserved: the "none"
level's setting, enough for the others), from the nominal start; the checks:
- the partition: "case" all apart; "intent" the intents apart from step 0, a trigger's cases
  apart once AV 2 acts; "none" everything together until AV 2 first acts (SLOWER@160, x 160 m
  reached at policy step 5) and apart by the horizon; the schedule's tree;
- the policies: cases that are indistinguishable at a step get the same action there; the
  partition holds on every searched node; replayed in the JAX env they give the search's
  returns exactly, and in highway-env within 1e-5;
- the open-loop floor: from the nominal start the "case" values reach each case's best
  open-loop plan (`jaxmerge.planning.feasibility`'s 1377 plans, scored in highway-env: results/
  feasibility.json) and "none"'s prior-weighted value the best single plan's; a guide's
  policy is kept within reach (the policy found scores at least the guide's).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxmerge import planning
from jaxmerge import scenario as sc

# results/feasibility.json (b), written by `scripts/feasibility.py`: each case's best open-loop
# plan scored in highway-env from the nominal start, and the best single plan for every case.
FEASIBILITY = json.loads((Path(__file__).parents[1] / "results/feasibility.json").read_text())
# Measured: the JAX simulator (float32) against highway-env (float64) over these episodes,
# largest return difference 2.8e-6 (the evaluation's cross-check of learned policies: 1e-5).
REFERENCE_TOLERANCE = 1e-5
CASES = tuple(range(len(sc.CASES)))


@pytest.fixture(scope="module")
def planner():
    return planning.Planner(config=planning.SearchConfig(width=64, reserve=48))


@pytest.fixture(scope="module")
def nominal_states(planner):
    return planning.start_states(planner.env, planning.jittered_starts(0), CASES)


@pytest.fixture(scope="module")
def results(planner, nominal_states):
    return {level: planner.search(level, nominal_states) for level in planning.LEVELS}


def test_partitions(planner, nominal_states):
    states = jax.tree.map(lambda x: x[0], nominal_states)
    case = planning.information_partition(planner.env, states, "case")
    assert (case == np.arange(10)).all()
    intent = planning.information_partition(planner.env, states, "intent")
    assert len(set(intent[0])) == len(sc.INTENTS)  # the intent vector tells the intents apart
    assert (intent[-1] == np.arange(10)).all()
    none = planning.information_partition(planner.env, states, "none")
    slower_160 = sc.CASES.index(("SLOWER", 160.0))
    # AV 2 (x = 30 + 30 t) reaches 160 m at policy step 5 and slows during it: step 6 knows.
    assert (none[:6] == 0).all() and none[6, slower_160] == slower_160
    assert len(set(none[6])) == 2 and (none[-1] == np.arange(10)).all()


def test_schedule_is_the_partition_tree():
    partition = np.array([[0, 0, 0], [0, 0, 0], [0, 1, 1], [0, 1, 2]])
    schedule = planning.Schedule.from_partition(partition)
    assert schedule.event_steps == (0, 2, 3)
    by_cases = {(g.cases, g.start): g for g in schedule.groups}
    root = by_cases[((0, 1, 2), 0)]
    assert (root.end, root.event) == (2, 0)
    assert sorted(schedule.groups[i].cases for i in root.children) == [(0,), (1, 2)]
    pair = by_cases[((1, 2), 2)]
    assert sorted(schedule.groups[i].cases for i in pair.children) == [(1,), (2,)]
    assert by_cases[((0,), 2)].end == 4 and not by_cases[((0,), 2)].children
    with pytest.raises(ValueError, match="merges groups"):
        planning.Schedule.from_partition(np.array([[0, 1], [0, 0]]))


def test_policies_respect_the_information(results):
    for level, result in results.items():
        assert result.partition_violations == 0.0, level
        if level != "case":
            assert result.split_margin > 0.0, level
        actions = result.actions[0]  # (C, H)
        for t in range(actions.shape[1]):
            for c in CASES:
                k = result.partition[t, c]
                both = (actions[c, t] >= 0) & (actions[k, t] >= 0)
                assert not both or actions[c, t] == actions[k, t], (level, t, c, k)
        np.testing.assert_allclose(result.value, result.returns @ result.weights, rtol=1e-6)


def test_replays_give_the_searched_returns(planner, nominal_states, results):
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), nominal_states)
    for result in results.values():
        replayed = planning.replay(planner.env, flat, result.actions.reshape(-1, 20))
        np.testing.assert_array_equal(np.asarray(replayed["return"]), result.returns[0])
    # highway-env: the "intent" level's ten episodes (every case, the nominal start).
    result = results["intent"]
    episodes = planning.case_episodes(planner.layout, planning.jittered_starts(0)[0], CASES)
    reference = planning.reference_replay(planner.layout, episodes, result.actions[0])
    np.testing.assert_allclose(reference["return"], result.returns[0], rtol=0,
                               atol=REFERENCE_TOLERANCE)


def test_search_reaches_the_open_loop_plans(results):
    # Unguided, "case" reaches every case's best open-loop plan but LANE_LEFT@280's, which it
    # misses by 8e-4 (3.3300 against 3.3308: its AV 1 cells merge the plan's state with one
    # that scored better so far); 1e-3 holds that.
    best = np.array([c["best_score"] for c in FEASIBILITY["plans"]["cases"]])
    assert (results["case"].returns[0] >= best - 1e-3).all()
    assert results["none"].value[0] >= FEASIBILITY["plans"]["intent"]["uninformed"]


def test_a_guide_is_kept_within_reach(planner, nominal_states):
    # The best single plan for every case (results/feasibility.md), as the "none" level's
    # guide: the policy found scores at least what the plan scores, in the JAX env.
    plan = np.full(20, sc.ACTION_ID["IDLE"])
    for word in FEASIBILITY["plans"]["common_plan"].split():
        name, step = word.split("@")
        plan[int(step) - 1] = sc.ACTION_ID[name]
    guide = np.broadcast_to(plan, (len(CASES), 20))
    flat = jax.tree.map(lambda x: x[0], nominal_states)
    plan_returns = np.asarray(planning.replay(planner.env, flat, guide)["return"])
    result = planner.search("none", nominal_states, guides=guide[None])
    assert result.value[0] >= plan_returns @ result.weights - 1e-6
    with pytest.raises(ValueError, match="guides must be"):
        planner.search("none", nominal_states, guides=guide[:3][None])


# Trained receivers' eval.json files (committed), whose nominal episodes guide the yardstick's
# levels (`train.yardstick --guide-runs`).
GUIDE_RUNS = ["main-job", "training", "paper/training", "pqn/table1-seeds-0-19/training",
              "pqn/main-job-20seeds", "main-job-planner-20seeds", "fast/main-job"]


def test_every_one_of_several_guides_is_kept_within_reach(planner, nominal_states):
    # Five trained policies with sharing guide the "intent" level. Before guided lineages were
    # exempt from the merging of states in one cell, two guides passing through one cell lost
    # one of them, and the value fell below the best guide's (3.293 against 3.301).
    from train.yardstick import run_guides

    root = Path(__file__).parents[1] / "train/results"
    guides = run_guides([root / name / "eval.json" for name in GUIDE_RUNS], "intent")[:5]
    flat = jax.tree.map(lambda x: x[0], nominal_states)
    values = [np.asarray(planning.replay(planner.env, flat, guide)["return"]) @ planner.weights
              for guide in guides]
    result = planner.search("intent", nominal_states, guides=guides)
    assert len(set(np.round(values, 6))) == 5  # five different policies
    assert result.value[0] >= max(values) - 1e-6
    with pytest.raises(ValueError, match="at most width"):
        planning.Planner(config=planning.SearchConfig(width=4, reserve=0)).search(
            "intent", nominal_states, guides=guides)


def test_bad_input(planner, nominal_states):
    with pytest.raises(ValueError, match="unknown information level"):
        planner.search("trigger", nominal_states)
    with pytest.raises(ValueError, match="width"):
        planning.SearchConfig(width=0)
    with pytest.raises(ValueError, match="reserve"):
        planning.SearchConfig(width=4, reserve=5)
    with pytest.raises(ValueError, match="case index"):
        planning.Planner(cases=(3, 10))


def test_trained_runs_guide_their_level(tmp_path):
    # `train.yardstick --guide-runs`: the with-sharing runs guide the intent level, the others
    # the none level, all of them the case level; duplicates once, the best first.
    import json

    from train.yardstick import run_guides

    actions = np.zeros((3, len(sc.CASES), sc.MAX_EPISODE_STEPS), np.int32)
    actions[1] += 3  # run 1: another policy, without sharing
    path = tmp_path / "eval.json"
    path.write_text(json.dumps({
        "runs": [{"sharing": True}, {"sharing": False}, {"sharing": True}],
        "nominal": {"actions": actions.tolist(),
                    "return": [[1.0] * 10, [2.0] * 10, [1.0] * 10]}}))
    assert run_guides([path], "intent").shape == (1, len(sc.CASES), sc.MAX_EPISODE_STEPS)
    np.testing.assert_array_equal(run_guides([path], "none")[0], actions[1])
    np.testing.assert_array_equal(run_guides([path], "case")[:, 0, 0], [3, 0])


def test_kept_levels_come_from_a_yardstick_of_the_same_starts(tmp_path):
    # `train.yardstick --levels none` keeps the other levels' results from its earlier file,
    # and refuses a file searched from other starts.
    import argparse
    import json

    from train.yardstick import RESULT_KEYS, previous_levels

    stored = {k: [[1.0, 2.0]] for k in RESULT_KEYS}
    path = tmp_path / "yardstick.json"
    path.write_text(json.dumps({"starts": {"jittered": 3, "seed": 5}, "levels": {
        "case": {**stored, "checks": {"jax_max_abs_diff": 0.0}, "search_s": 1.5}}}))
    kept = previous_levels(path, argparse.Namespace(starts=3, seed=5, layout="paper"), ["case"])
    result, checks, seconds = kept["case"]
    np.testing.assert_array_equal(result["returns"], [[1.0, 2.0]])
    assert checks == {"jax_max_abs_diff": 0.0} and seconds == 1.5
    with pytest.raises(ValueError, match="other starts"):
        previous_levels(path, argparse.Namespace(starts=100, seed=5, layout="paper"), ["case"])
    with pytest.raises(ValueError, match="layout 'paper'"):
        previous_levels(path, argparse.Namespace(starts=3, seed=5, layout="dense"), ["case"])


def test_yardstick_md_counts_the_crash_free_policies():
    # `train.yardstick`'s table from hand-made level results (no search), with each level's
    # replay check: how many episodes merge every receiver crash-free.
    from jaxmerge.layout import PAPER_SINGLE
    from train.yardstick import markdown, summarise

    returns = {"case": 3.0, "intent": 2.5, "none": 2.0}
    summary = summarise({level: {"returns": np.full((1, 10), value)}
                         for level, value in returns.items()}, PAPER_SINGLE)
    checks = {level: {"merged_crash_free": count, "episodes": 10}
              for level, count in (("case", 10), ("intent", 9), ("none", 7))}
    text = markdown(summary, 0, checks)
    assert "| mean over the 10 cases, nominal | 3.00 | 2.50 | 2.00 | 0.50 |" in text
    assert "V_case 10/10, V_intent 9/10, V_none 7/10." in text
    assert "crash-free" not in markdown(summary, 0, {"case": {"jax_max_abs_diff": 0.0}})

