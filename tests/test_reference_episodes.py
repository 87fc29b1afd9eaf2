"""`train.evaluation.reference_episodes` (evaluation (c), through `train.episodes.replay_greedy`)
shares highway-env's steps between runs whose greedy actions agree; each run must still get
exactly what a run of its own gets.

A handful of small random-init Q-networks on 2 cases, the two scenarios mixed: some runs share
parameters, two of different random inits act alike, and one is another with an output bias
nudged (their actions agree for 7 steps, then part, so the env is copied there). About 350
highway-env steps in all (~15-20 ms each).
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxmerge import scenario as sc
from jaxmerge.reference import IntentMergeEnv
from train.evaluation import reference_episodes
from train.networks import init_params, make_q_network, numpy_q_values

CASES = 2


def per_run_episodes(params, sharing, max_steps: int, cases: int) -> dict[str, np.ndarray]:
    """The straightforward loop: every run's every episode simulated on its own."""
    shape = (len(sharing), cases)
    out = {"return": np.zeros(shape, np.float64), "length": np.zeros(shape, np.int32),
           "crashed": np.zeros(shape, bool), "merged": np.zeros(shape, bool),
           "actions": np.full((*shape, max_steps), -1, np.int32)}
    env = IntentMergeEnv()
    for r in range(len(sharing)):
        run_params = jax.tree.map(lambda x, r=r: np.asarray(x[r]), params)
        for c, (intent, trigger) in enumerate(sc.CASES[:cases]):
            obs, _ = env.reset(options={
                "scenario": sc.Scenario.nominal(intent, trigger, bool(sharing[r]))})
            for t in range(max_steps):
                action = int(np.argmax(numpy_q_values(run_params, obs)))
                obs, reward, terminated, truncated, info = env.step(action)
                out["return"][r, c] += reward
                out["length"][r, c] += 1
                out["actions"][r, c, t] = action
                out["crashed"][r, c] |= bool(info["crashed"])
                if terminated or truncated:
                    # Merge success: on the highway at the end, not crashed.
                    out["merged"][r, c] = (sc.LANE_ID[env.vehicle.lane_index]
                                           in sc.HIGHWAY_LANE_IDS) and not info["crashed"]
                    break
    env.close()
    return out


@pytest.fixture(scope="module")
def runs():
    network = make_q_network(len(sc.ACTIONS), (32, 32))
    a, b, c = (init_params(network, jax.random.key(seed), sc.OBS_DIM) for seed in (0, 1, 2))
    # `a` with action 3's output bias nudged up: a's action where a's margin is wide.
    nudged = jax.tree.map(np.array, a)
    nudged["params"]["Dense_2"]["bias"][3] += np.float32(0.05)
    per_run = [a, a, nudged, b, c, a, b]
    sharing = [True, True, True, True, True, False, False]
    params = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *per_run)
    return params, sharing


@pytest.mark.parametrize("max_steps", [sc.MAX_EPISODE_STEPS, 5])
def test_shared_episodes_are_each_runs_own(runs, max_steps):
    params, sharing = runs
    shared = reference_episodes(params, sharing, max_steps=max_steps, cases=CASES)
    alone = per_run_episodes(params, sharing, max_steps, CASES)
    for key, value in alone.items():
        assert shared[key].dtype == value.dtype and shared[key].shape == value.shape, key
        np.testing.assert_array_equal(shared[key], value, err_msg=key)
    # Bit for bit, the rewards summed in the same order.
    assert np.array_equal(shared["return"].view(np.int64), alone["return"].view(np.int64))

    # One highway-env step per distinct (scenario, case, action prefix): the tree's edges.
    prefixes = {(sharing[r], c, tuple(shared["actions"][r, c, :k]))
                for r in range(len(sharing)) for c in range(CASES)
                for k in range(1, shared["length"][r, c] + 1)}
    assert shared["simulated_steps"] == len(prefixes)
    assert shared["simulated_steps"] < shared["length"].sum()
    assert isinstance(shared["simulated_steps"], int)  # JSON-ready (eval.json)
    if max_steps == sc.MAX_EPISODE_STEPS:
        # The runs exercise every kind of node: shared, disjoint, and parting after a shared
        # prefix (a node with two children: the env copied there).
        actions = shared["actions"][:, 0]
        assert (actions[0] == actions[1]).all()
        assert (actions[3] == actions[4]).all()  # different random inits, the same actions
        parted = np.flatnonzero(actions[0] != actions[2])
        assert parted.size and parted[0] >= 3, parted



def test_reference_runs_are_each_scenarios_first_seeds():
    from train.evaluation import reference_runs

    runs = [{"run": i, "seed": seed, "sharing": sharing}
            for i, (sharing, seed) in enumerate((sh, s) for sh in (True, False)
                                                for s in (7, 3, 5))]
    assert reference_runs(runs, None) == list(range(6))
    assert reference_runs(runs, 2) == [1, 2, 4, 5]  # seeds 3 and 5 of each scenario
    assert reference_runs(runs, 10) == list(range(6))


def test_summary_compares_the_checked_runs_only():
    from train.evaluation import summarise

    runs = [{"seed": s, "sharing": sh} for sh in (True, False) for s in (0, 1)]
    nominal = {"return": np.arange(40, dtype=float).reshape(4, 10),
               "crashed": np.zeros((4, 10), bool), "merged": np.ones((4, 10), bool),
               "actions": np.zeros((4, 10, 3), int)}
    checked = [0, 2]  # seed 0 of each scenario
    reference = {"runs": checked, "return": nominal["return"][checked] - 0.5,
                 "crashed": np.zeros((2, 10), bool), "actions": np.zeros((2, 10, 3), int)}
    summary = summarise(runs, nominal, None, reference)
    for scenario, run in (("sharing", 0), ("no_sharing", 2)):
        row = summary[scenario][3]
        assert row["seeds"] == 2 and row["reference_seeds"] == 1
        assert row["reference_return_mean"] == nominal["return"][run, 3] - 0.5
        assert row["jax_minus_reference_max_abs"] == 0.5
        assert row["nominal_return_mean"] == nominal["return"][[run, run + 1], 3].mean()
