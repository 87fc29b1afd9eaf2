"""A replay buffer held as JAX arrays, to live in the scanned carry.

Mirrors SB3's `ReplayBuffer` (`optimize_memory_usage=False`, `handle_timeout_termination=True`):
`rows` rows of `n_envs` transitions, each iteration writes one row at `pos` and wraps around;
sampling draws a row uniformly among the filled ones and, independently, an env column, with
replacement. The stored `terminated` flag is the termination alone (a time-limit truncation
is not stored as done), which is what SB3's `dones * (1 - timeouts)` gives the loss.

Shapes (unbatched): `Transition` fields are (rows, n_envs, ...) in the buffer, (n_envs, ...)
when added, (batch, ...) when sampled.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Transition:
    """One step of experience (any common leading shape).

    Attributes:
        obs: (..., obs_dim) float32, the observation the action was chosen on.
        action: (...,) int32.
        reward: (...,) float32.
        next_obs: (..., obs_dim) float32, the observation after the step; for a finished
            episode the episode's last observation (`info["final_obs"]`), not the reset's.
        terminated: (...,) bool, the episode ended in a terminal state (no bootstrap).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


@flax.struct.dataclass
class ReplayBuffer:
    """Attributes:
        data: a `Transition` with fields (rows, n_envs, ...).
        pos: () int32, the row the next `add` writes.
        full: () bool, every row has been written at least once.
    """

    data: Transition
    pos: jax.Array
    full: jax.Array

    @property
    def rows(self) -> int:
        return self.data.action.shape[-2]

    @property
    def n_envs(self) -> int:
        return self.data.action.shape[-1]

    def num_filled_rows(self) -> jax.Array:
        """() int32, rows holding data (SB3's `upper_bound`)."""
        return jnp.where(self.full, self.rows, self.pos)


def buffer_init(rows: int, n_envs: int, obs_dim: int) -> ReplayBuffer:
    """An empty buffer of `rows` * `n_envs` transitions (zeros)."""
    data = Transition(
        obs=jnp.zeros((rows, n_envs, obs_dim), jnp.float32),
        action=jnp.zeros((rows, n_envs), jnp.int32),
        reward=jnp.zeros((rows, n_envs), jnp.float32),
        next_obs=jnp.zeros((rows, n_envs, obs_dim), jnp.float32),
        terminated=jnp.zeros((rows, n_envs), jnp.bool_),
    )
    return ReplayBuffer(data=data, pos=jnp.zeros((), jnp.int32), full=jnp.zeros((), jnp.bool_))


def buffer_add(buffer: ReplayBuffer, transition: Transition) -> ReplayBuffer:
    """Write one row (fields (n_envs, ...)) at `pos`, then advance `pos` with wrap-around."""
    data = jax.tree.map(
        lambda store, new: jax.lax.dynamic_update_index_in_dim(store, new.astype(store.dtype),
                                                                buffer.pos, axis=0),
        buffer.data, transition)
    next_pos = buffer.pos + 1
    wrapped = next_pos >= buffer.rows
    return ReplayBuffer(data=data, pos=jnp.where(wrapped, 0, next_pos).astype(jnp.int32),
                        full=buffer.full | wrapped)


def buffer_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """`batch_size` transitions uniformly with replacement from the filled rows (fields (B, ...)).

    The buffer must hold at least one row (the trainer samples only after `learning_starts`).
    """
    row_key, env_key = jax.random.split(key)
    rows = jax.random.randint(row_key, (batch_size,), 0, jnp.maximum(buffer.num_filled_rows(), 1))
    envs = jax.random.randint(env_key, (batch_size,), 0, buffer.n_envs)
    return jax.tree.map(lambda x: x[rows, envs], buffer.data)
