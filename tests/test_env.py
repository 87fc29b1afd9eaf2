"""The JAX env's API: shapes, vmap, a single trace under jit, auto-reset, params, resets.

Parity with highway-env is tested in `parity_tests/`; here, the functional contract. Compiled
functions are shared through module-scoped fixtures (each jit costs seconds on CI's CPU).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmerge
from jaxmerge import scenario as sc
from jaxmerge.state import EnvParams

ENV = jaxmerge.IntentMerge()
BATCH = 3


@pytest.fixture(scope="module")
def single_step():
    """jit(step) on one env, wrapped so that a second trace fails the test."""
    return jax.jit(chex.assert_max_traces(ENV.step, n=1))


@pytest.fixture(scope="module")
def batched():
    """jit(vmap(reset)), jit(vmap(step)) over BATCH envs with shared params."""
    reset = jax.jit(jax.vmap(ENV.reset, in_axes=(0, None)))
    step = jax.jit(jax.vmap(ENV.step, in_axes=(0, 0, 0, None)))
    return reset, step


def test_reset_shapes_and_dtypes():
    obs, state = ENV.reset(jax.random.key(0), ENV.default_params)
    assert obs.shape == (sc.OBS_DIM,) and obs.dtype == jnp.float32
    assert state.position.shape == (sc.NUM_VEHICLES, 2)
    for field in ("heading", "speed", "lane", "target_lane", "target_speed", "crashed"):
        assert getattr(state, field).shape == (sc.NUM_VEHICLES,), field
    assert state.lane.dtype == jnp.int32 and state.crashed.dtype == jnp.bool_
    chex.assert_tree_all_finite(obs)


def test_reset_matches_nominal_layout():
    """AV 1 on the ramp j-k, AV 2 on highway lane 1, humans where scenario.py puts them."""
    params = EnvParams(sharing=jnp.asarray(True), jitter=jnp.asarray(False))
    _, state = ENV.reset_case(jax.random.key(1), 0, params)
    nominal = sc.Scenario.nominal("IDLE")
    np.testing.assert_allclose(np.asarray(state.position), nominal.positions(), atol=1e-4)
    assert np.asarray(state.lane).tolist() == list(nominal.lanes)
    assert int(state.intent) == sc.INTENT_ID["IDLE"] and np.isinf(float(state.trigger_x))


def test_different_keys_give_different_starts():
    starts = [ENV.reset(jax.random.key(k), ENV.default_params)[1].position for k in range(4)]
    assert len({np.asarray(p).tobytes() for p in starts}) == 4


def test_reset_to_rejects_non_scenarios():
    with pytest.raises(TypeError, match="Scenario"):
        ENV.reset_to({"intent": "IDLE"})


def test_sharing_is_a_parameter_not_a_recompile(single_step):
    """The observed intent follows params.sharing; the same compiled step serves both."""
    key = jax.random.key(2)
    for sharing in (True, False):
        params = EnvParams(sharing=jnp.asarray(sharing), jitter=jnp.asarray(True))
        obs, state = ENV.reset(key, params)
        intent_part = np.asarray(obs[-5:])
        assert (intent_part.sum() > 0) == sharing
        single_step(jax.random.key(3), state, jnp.asarray(1), params)  # one trace for both


def test_step_under_vmap_and_auto_reset(batched):
    """Episodes end (crash, x > 370 or 20 steps) and restart with fresh states and totals."""
    reset, step = batched
    params = ENV.default_params
    key = jax.random.key(4)
    obs, state = reset(jax.random.split(key, BATCH), params)
    finished = np.zeros(BATCH, bool)
    for t in range(sc.MAX_EPISODE_STEPS + 1):
        actions = jnp.full((BATCH,), sc.ACTION_ID["IDLE"], jnp.int32)
        keys = jax.random.split(jax.random.fold_in(key, t), BATCH)
        obs, state, reward, terminated, truncated, info = step(keys, state, actions, params)
        assert obs.shape == (BATCH, sc.OBS_DIM) and reward.shape == (BATCH,)
        done = np.asarray(terminated | truncated)
        assert not np.any(np.asarray(terminated) & np.asarray(truncated))
        if done.any():
            # A finished episode's totals are reported and the new episode starts at step 0.
            assert np.all(np.asarray(state.step_count)[done] == 0)
            assert np.all(np.asarray(info["episode_length"])[done] >= 1)
            assert np.all(np.asarray(state.episode_return)[done] == 0.0)
            assert not np.allclose(np.asarray(info["final_obs"])[done], np.asarray(obs)[done])
        finished |= done
    assert finished.all(), "every episode ends within 20 policy steps"


def test_episode_return_is_the_sum_of_rewards():
    obs, state = ENV.reset_to(sc.Scenario.nominal("SLOWER", 190.0))
    transition = jax.jit(ENV.transition)
    total = 0.0
    for action in [3, 3, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1]:
        obs, state, reward, terminated, truncated, info = transition(state, action)
        total += float(reward)
        parts = sum(float(v) for v in info["rewards"].values())
        assert parts == pytest.approx(float(reward), abs=1e-5)
        if terminated or truncated:
            break
    assert float(state.episode_return) == pytest.approx(total, abs=1e-4)
