"""A stand-in env with `jaxmerge.IntentMerge`'s API, for the trainer's unit tests.

`ChainEnv`: a corridor of `LENGTH` cells; action 3 (FASTER) moves right, 4 (SLOWER) left, the
others stay; action 0 (LANE_LEFT) in the `TRAP` cell crashes (terminated, reward -1); the last
cell is the goal (terminated, +1); every step costs 0.05; truncated after `MAX_STEPS`. A random
policy rarely reaches the goal, a greedy policy that learnt "go right" always does in
LENGTH - 1 steps. The start cell is drawn from {0, 1} by the reset key.

Other test files import it (`from test_train_toy_env import ChainEnv`).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

LENGTH = 6
TRAP = 2
MAX_STEPS = 12
OBS_DIM = 29
STEP_COST = 0.05


@flax.struct.dataclass
class ChainParams:
    sharing: jax.Array  # () bool, unused by the dynamics (mirrors IntentMerge's params)
    goal_reward: jax.Array  # () float32
    jitter: jax.Array  # () bool, unused (mirrors IntentMerge's params: `reset_case` reads it)


@flax.struct.dataclass
class ChainState:
    position: jax.Array  # () int32
    time: jax.Array  # () int32, steps in this episode
    episode_return: jax.Array  # () float32


class ChainEnv:
    obs_dim = OBS_DIM
    num_actions = 5

    @property
    def default_params(self) -> ChainParams:
        return ChainParams(sharing=jnp.bool_(True), goal_reward=jnp.float32(1.0),
                           jitter=jnp.bool_(True))

    def observe(self, state: ChainState) -> jax.Array:
        """(29,) float32: one-hot position, then time / MAX_STEPS."""
        one_hot = jax.nn.one_hot(state.position, LENGTH, dtype=jnp.float32)
        extra = jnp.zeros(OBS_DIM - LENGTH - 1, jnp.float32)
        return jnp.concatenate([one_hot, (state.time / MAX_STEPS)[None].astype(jnp.float32),
                                extra])

    def reset(self, key, params):
        position = jax.random.randint(key, (), 0, 2, jnp.int32)
        state = ChainState(position=position, time=jnp.zeros((), jnp.int32),
                           episode_return=jnp.zeros((), jnp.float32))
        return self.observe(state), state

    def reset_case(self, key, case_index, params):
        """IntentMerge's evaluation reset: "case" i starts in cell i mod 2."""
        del key, params
        state = ChainState(position=jnp.asarray(case_index, jnp.int32) % 2,
                           time=jnp.zeros((), jnp.int32),
                           episode_return=jnp.zeros((), jnp.float32))
        return self.observe(state), state

    def step(self, key, state, action, params):
        move = jnp.where(action == 3, 1, jnp.where(action == 4, -1, 0))
        crashed = (action == 0) & (state.position == TRAP)
        position = jnp.clip(state.position + move, 0, LENGTH - 1)
        goal = position == LENGTH - 1
        reward = (-STEP_COST + jnp.where(goal, params.goal_reward, 0.0)
                  + jnp.where(crashed, -1.0, 0.0)).astype(jnp.float32)
        time = state.time + 1
        terminated = goal | crashed
        truncated = (time >= MAX_STEPS) & ~terminated
        done = terminated | truncated
        stepped = ChainState(position=jnp.where(crashed, state.position, position), time=time,
                             episode_return=state.episode_return + reward)
        final_obs = self.observe(stepped)
        reset_obs, reset_state = self.reset(key, params)
        new_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, stepped)
        obs = jnp.where(done, reset_obs, final_obs)
        info = {
            "final_obs": final_obs,
            "episode_return": stepped.episode_return,
            "episode_length": time,
            "episode_crashed": crashed,
            "episode_merged": goal,
            "crashed": crashed,
        }
        return obs, new_state, reward, terminated, truncated, info


# ------------------------------------------------------------------ the stand-in's own tests
def test_chain_env_api_batched_and_unbatched():
    env = ChainEnv()
    params = env.default_params
    obs, state = env.reset(jax.random.key(0), params)
    assert obs.shape == (OBS_DIM,) and obs.dtype == jnp.float32
    keys = jax.random.split(jax.random.key(1), 8)
    obs_b, state_b = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    assert obs_b.shape == (8, OBS_DIM)
    out = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state_b, jnp.full(8, 3), params)
    assert out[0].shape == (8, OBS_DIM) and out[2].shape == (8,)


def test_chain_env_goal_terminates_and_time_limit_truncates():
    env = ChainEnv()
    params = env.default_params
    _, state = env.reset(jax.random.key(0), params)
    state = state.replace(position=jnp.int32(0))
    keys = jax.random.split(jax.random.key(2), MAX_STEPS)
    rewards = []
    for i in range(LENGTH - 1):
        obs, state, reward, terminated, truncated, info = env.step(keys[i], state, 3, params)
        rewards.append(float(reward))
    assert bool(terminated) and not bool(truncated)
    assert int(info["episode_length"]) == LENGTH - 1
    np.testing.assert_allclose(float(info["episode_return"]), sum(rewards), rtol=1e-6)
    assert int(np.argmax(np.asarray(info["final_obs"])[:LENGTH])) == LENGTH - 1
    # Standing still until the time limit: truncated, not terminated.
    _, state = env.reset(jax.random.key(3), params)
    for i in range(MAX_STEPS):
        obs, state, reward, terminated, truncated, info = env.step(keys[i], state, 1, params)
    assert bool(truncated) and not bool(terminated)
    assert int(state.time) == 0  # auto-reset
