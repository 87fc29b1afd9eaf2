"""The PettingZoo adapter passes `parallel_api_test`; the JaxMARL-style view jits and vmaps."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmerge import scenario as sc

pettingzoo = pytest.importorskip("pettingzoo")


@pytest.fixture(scope="module")
def parallel_env():
    from jaxmerge.pettingzoo_env import MultiAgentMergeParallelEnv

    return MultiAgentMergeParallelEnv("two_by_two")  # compiled once for both tests


def test_pettingzoo_parallel_api(parallel_env):
    from pettingzoo.test import parallel_api_test

    parallel_api_test(parallel_env, num_cycles=25)


def test_pettingzoo_episode_drops_finished_agents_and_masks(parallel_env):
    env = parallel_env
    obs, infos = env.reset(seed=1)
    assert set(obs) == {"receiver_0", "receiver_1"}
    assert obs["receiver_0"].shape == env.observation_space("receiver_0").shape
    steps = 0
    while env.agents:
        actions = {a: env.action_space(a).sample(infos[a]["action_mask"]) for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
        assert set(rewards) == set(actions)
        steps += 1
    assert steps <= sc.MAX_EPISODE_STEPS


def test_jaxmarl_style_step_under_jit_and_vmap():
    from jaxmerge.jaxmarl_env import MergeMARL

    env = MergeMARL("two_by_two")
    assert env.agents == ["receiver_0", "receiver_1"]
    keys = jax.random.split(jax.random.key(0), 2)
    obs, state = jax.vmap(env.reset)(keys)
    assert obs["receiver_1"].shape == (2,) + env.observation_space("receiver_1").shape
    masks = jax.vmap(env.get_avail_actions)(state)
    assert masks["receiver_0"].shape == (2, len(sc.ACTIONS))
    actions = {a: jnp.full((2,), sc.ACTION_ID["IDLE"], jnp.int32) for a in env.agents}
    obs, state, rewards, dones, infos = jax.jit(jax.vmap(env.step))(keys, state, actions)
    assert set(dones) == set(env.agents) | {"__all__"}
    assert "__all__" not in rewards and rewards["receiver_1"].shape == (2,)
    assert np.asarray(state.step_count).tolist() == [1, 1]
