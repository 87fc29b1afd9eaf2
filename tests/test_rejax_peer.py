"""`benchmarks.rejax_peer` (skipped without the optional `peers` extra): the gymnax adapter
steps as the project's env does, with truncation merged into `done`; rejax's PQN and DQN train
on a tiny budget (a few hundred env steps; the compilation of the env dominates, ~20 s each);
their parameters go through `train.evaluation`'s Evaluator and highway-env's reference
episodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("rejax")

import jaxmerge  # noqa: E402  (after the skip)
from benchmarks import rejax_peer  # noqa: E402  (needs rejax)
from jaxmerge import scenario as sc  # noqa: E402
from train.evaluation import EvalConfig, Evaluator, reference_episodes  # noqa: E402
from train.networks import numpy_q_values  # noqa: E402

TINY = {"total_timesteps": 256, "num_envs": 16}
TINY_PQN = {"num_steps": 4, "num_minibatches": 2}  # 4 iterations of 64 steps
TINY_DQN = {"buffer_size": 512, "fill_buffer": 64, "batch_size": 32}


@pytest.fixture(scope="module")
def pqn():
    return rejax_peer.train_rejax("pqn", [0], (True, False), **TINY, **TINY_PQN)


@pytest.fixture(scope="module")
def dqn():
    return rejax_peer.train_rejax("dqn", [0], (True, False), **TINY, **TINY_DQN)


def test_adapter_steps_as_the_project_env():
    gym_env, env = rejax_peer.GymnaxIntentMerge(), jaxmerge.IntentMerge()
    params = rejax_peer.MergeEnvParams(merge=env.default_params.replace(sharing=jnp.asarray(False)))
    assert gym_env.observation_space(params).shape == (sc.OBS_DIM,)
    assert gym_env.action_space(params).n == len(sc.ACTIONS) == 5
    assert params.max_steps_in_episode == sc.MAX_EPISODE_STEPS == 20

    @jax.jit
    def episodes(key):
        obs, state = gym_env.reset(key, params)
        actions = jnp.full(sc.MAX_EPISODE_STEPS, sc.ACTION_ID["IDLE"], jnp.int32)

        def ours(state, action):  # the project's transition, no reset
            _, state, reward, terminated, truncated, _ = env.transition(state, action)
            return state, (reward, terminated | truncated)

        def gymnax(state, step):
            action, key = step
            _, state, reward, done, info = gym_env.step(key, state, action, params)
            return state, (reward, done, info["truncated"], state.step_count)

        _, expected = jax.lax.scan(ours, state, actions)
        keys = jax.random.split(jax.random.key(1), sc.MAX_EPISODE_STEPS)
        _, got = jax.lax.scan(gymnax, state, (actions, keys))
        short = params.replace(max_steps_in_episode=3)

        def short_step(state, key):
            _, state, _, done, info = gym_env.step(key, state, sc.ACTION_ID["IDLE"], short)
            return state, (done, info["truncated"])

        _, short_flags = jax.lax.scan(short_step, state, jax.random.split(jax.random.key(2), 3))
        return obs, state, expected, got, short_flags

    obs, state, (reward, ended), (gym_reward, done, truncated, step_count), short = episodes(
        jax.random.key(0))
    assert obs.shape == (29,) and obs.dtype == jnp.float32 and not bool(state.sharing)
    end = int(np.argmax(np.asarray(ended)))  # the project's episode ends here
    assert bool(ended[end])
    # Until the end, the same rewards; `done` is the project's terminated | truncated.
    np.testing.assert_array_equal(gym_reward[:end + 1], reward[:end + 1])
    np.testing.assert_array_equal(done[:end + 1], ended[:end + 1])
    assert int(step_count[end]) == 0  # auto-reset by gymnax's base class
    # A shorter time limit truncates there, and rejax's `done` says so (AV 1 cannot reach
    # the end of the road, nor crash, in 3 steps from the start).
    np.testing.assert_array_equal(short[0], [False, False, True])
    np.testing.assert_array_equal(short[1], [False, False, True])


def test_fixed_fields_are_refused():
    with pytest.raises(ValueError, match="sets these itself"):
        rejax_peer.make_algorithm("pqn", 256, 16, gamma=0.9, eval_freq=16)
    with pytest.raises(ValueError, match="normalize_observations"):
        rejax_peer.make_algorithm("dqn", 256, 16, normalize_observations=True)
    with pytest.raises(ValueError, match="unknown"):
        rejax_peer.make_algorithm("ppo", 256, 16)


@pytest.mark.parametrize("name", ["pqn", "dqn"])
def test_runs_train(name, request):
    peer = request.getfixturevalue(name)
    assert [(r["seed"], r["sharing"]) for r in peer.runs] == [(0, True), (0, False)]
    assert all(x.shape[0] == 2 for x in jax.tree.leaves(peer.params))
    assert peer.env_steps_per_run == 256
    assert peer.config["gamma"] == 0.95 and peer.config["num_envs"] == 16
    assert peer.config["eval_freq"] == peer.config["total_timesteps"] == 256
    assert peer.timing["compile_s"] > 0 and peer.timing["train_s"] > 0
    np.testing.assert_array_equal(peer.env_params.sharing, [True, False])
    one = jax.tree.map(lambda x: x[0], peer.params)
    obs = np.random.default_rng(0).normal(size=(3, sc.OBS_DIM)).astype(np.float32)
    q = np.asarray(peer.apply(one, obs))
    assert q.shape == (3, 5) and np.all(np.isfinite(q))
    # An unbatched observation (the Evaluator's, inside its vmap) gives its row.
    np.testing.assert_allclose(np.asarray(peer.apply(one, obs[1])), q[1], rtol=1e-6, atol=1e-6)
    # rejax's PQN network has the project's layout (Dense -> LayerNorm -> ReLU); its DQN's
    # (swish) does not, which is why the highway-env check takes the peer's own Q-function.
    numpy_q = numpy_q_values(jax.tree.map(np.asarray, one), obs)
    if name == "pqn":
        np.testing.assert_allclose(numpy_q, q, rtol=1e-5, atol=1e-5)
    else:
        assert not np.allclose(numpy_q, q, atol=1e-3)


def test_evaluator_runs_on_peer_params(pqn):
    evaluator = Evaluator(jaxmerge.IntentMerge(), pqn.apply, EvalConfig(num_starts=1,
                                                                        reference=False))
    nominal, jittered = evaluator(pqn.params, pqn.env_params)
    assert nominal["return"].shape == (2, len(sc.CASES))
    assert jittered["crashed"].shape == (2, len(sc.CASES), 1)
    assert np.all(np.isfinite(nominal["return"]))


def test_reference_episodes_use_the_peer_network(dqn):
    one = jax.tree.map(lambda x: np.asarray(x[0]), dqn.params)
    obs = np.zeros((2, sc.OBS_DIM), np.float32)
    q_values = rejax_peer.host_q_values(dqn.apply)
    np.testing.assert_allclose(q_values(one, obs), np.asarray(dqn.apply(one, obs)), rtol=1e-6,
                               atol=1e-6)
    out = reference_episodes(dqn.params, [True, False], cases=1, q_values=q_values)
    assert out["return"].shape == (2, 1) and np.all(out["length"] >= 1)
