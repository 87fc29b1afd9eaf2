"""Planner demonstrations (`train.demonstrations`): the episodes, their targets, the margin loss.

The episodes are recorded from fixed actions (no search here: `tests/test_planning.py` tests
the planner): their returns must be the JAX replay's, their observations the env's, and rows
after an episode's end invalid. The losses on hand-made values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import planning
from jaxmerge import scenario as sc
from jaxmerge.env import IntentMerge, MultiAgentMerge, as_single_state
from jaxmerge.layout import PAPER_SINGLE
from train import demonstrations as dm


def test_recorded_episodes_match_the_replay():
    env, layout_env = IntentMerge(), MultiAgentMerge(PAPER_SINGLE)
    states = planning.start_states(layout_env, planning.jittered_starts(1, seed=3), (0, 7))
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), states)
    flat = flat.replace(sharing=jnp.array([True, False, True, False]))
    actions = np.full((4, sc.MAX_EPISODE_STEPS), sc.ACTION_ID["IDLE"], np.int32)
    actions[:, :2] = sc.ACTION_ID["FASTER"]
    actions[1, 8] = sc.ACTION_ID["LANE_LEFT"]
    replayed = planning.replay(layout_env, flat, actions)
    flat = as_single_state(flat)
    demos = dm.record(env, flat, actions)
    np.testing.assert_allclose(np.asarray(demos.returns), np.asarray(replayed["return"]),
                               rtol=1e-6)
    lengths = np.asarray(demos.valid).sum(axis=1)
    np.testing.assert_array_equal(lengths, np.asarray(replayed["length"]))
    # Each episode's last valid step ends it; the first observation is the reset's.
    done = np.asarray(demos.done)
    assert all(done[i, lengths[i] - 1] and not done[i, :lengths[i] - 1].any() for i in range(4))
    np.testing.assert_array_equal(np.asarray(demos.obs[:, 0]), np.asarray(
        jax.vmap(env.observe)(flat)))
    # The intent vector is seen where the run shares it, zeros where not.
    assert np.asarray(demos.obs[0, 0, -5:]).any() and not np.asarray(demos.obs[1, 0, -5:]).any()


def test_margin_loss():
    q = jnp.array([[1.0, 2.0, 0.0], [3.0, 0.0, 2.9]])
    action = jnp.array([1, 0])
    # Row 0: a_E leads by 1 >= margin 0.5: zero. Row 1: 3.0 vs 2.9 + 0.5: 0.4.
    loss = dm.margin_loss(q, action, 0.5, jnp.array([True, True]))
    np.testing.assert_allclose(float(loss), 0.2, rtol=1e-6)
    np.testing.assert_allclose(float(dm.margin_loss(q, action, 0.5, jnp.array([True, False]))),
                               0.0, atol=1e-7)


def test_targets_are_the_returns_with_lambda_one():
    # With lam = 1 and gamma = 1 the targets of an episode that terminates are its returns to go.
    obs = jnp.zeros((1, 3, 2))
    demos = dm.Demonstrations(
        obs=obs, action=jnp.zeros((1, 3), jnp.int32), reward=jnp.array([[1.0, 2.0, 3.0]]),
        terminated=jnp.array([[False, False, True]]), done=jnp.array([[False, False, True]]),
        next_obs=obs, valid=jnp.ones((1, 3), bool), returns=jnp.array([6.0]),
        intent=jnp.zeros((1,), jnp.int32))
    targets = dm.demonstration_targets(lambda p, o: jnp.zeros(o.shape[:-1] + (5,)), None,
                                       demos, 1.0, 1.0)
    np.testing.assert_allclose(np.asarray(targets), [[6.0, 5.0, 3.0]])


def test_shipped_demonstrations_replay_to_the_planners_returns():
    # The shipped actions, replayed in today's simulator, give the returns the planner found
    # (else `scenario_demonstrations` would search again: a changed simulator shows here).
    import json

    data = json.loads(dm.SHIPPED.read_text())
    pair = dm._from_file(data, progress=print)
    assert pair is not None, "the shipped demonstrations no longer replay to their returns"
    starts = data["num_starts"] + 1
    assert pair.obs.shape[:3] == (2, starts * len(sc.CASES), sc.MAX_EPISODE_STEPS)
    # Their intents, the case varying fastest.
    np.testing.assert_array_equal(np.asarray(pair.intent[1, :len(sc.CASES)]),
                                  [sc.INTENT_ID[name] for name, _ in sc.CASES])
    returns = np.asarray(pair.returns).mean(axis=1)
    assert returns[1] >= returns[0]  # information never hurts the planner
