"""DQN's TD targets and loss (SB3 `DQN.train`), and the exploration schedule.

Bootstrapping: the target is r + gamma * max_a Q_target(s', a) unless the episode *terminated*
at this step (a crash or AV 1 past the end of the road); a time-limit truncation bootstraps,
because the state after it is not terminal (SB3's `handle_timeout_termination`). The next state
s' of a finished episode is that episode's last observation, never the auto-reset's first.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from train.agents.dqn.buffer import Transition


def td_targets(next_q_target: jax.Array, reward: jax.Array, terminated: jax.Array,
               gamma: float) -> jax.Array:
    """One-step TD targets, held constant in the loss.

    Args:
        next_q_target: (B, A) target-network Q-values at s'.
        reward: (B,) rewards.
        terminated: (B,) bool, no bootstrap where True.
        gamma: discount factor.

    Returns:
        (B,) r + (1 - terminated) * gamma * max_a Q_target(s', a).
    """
    next_v = jnp.max(next_q_target, axis=-1)
    return jax.lax.stop_gradient(reward + (1.0 - terminated.astype(reward.dtype)) * gamma * next_v)


def dqn_loss(params, target_params, apply_fn: Callable, batch: Transition, gamma: float,
             huber_delta: float = 1.0) -> tuple[jax.Array, dict[str, jax.Array]]:
    """SB3's DQN loss: mean Huber (smooth L1) of Q(s, a) - target over the batch.

    Args:
        params, target_params: online and target network parameters.
        apply_fn: `(params, obs (B, obs_dim)) -> (B, A)` Q-values.
        batch: a `Transition` with fields (B, ...).
        gamma: discount factor.
        huber_delta: the Huber threshold (SB3's `smooth_l1_loss` has 1).

    Returns:
        () loss and aux {"q": (B,) Q(s, a), "target": (B,) targets}.
    """
    targets = td_targets(apply_fn(target_params, batch.next_obs), batch.reward, batch.terminated,
                         gamma)
    q_all = apply_fn(params, batch.obs)
    q = jnp.take_along_axis(q_all, batch.action[:, None].astype(jnp.int32), axis=-1)[:, 0]
    loss = jnp.mean(optax.huber_loss(q, targets, delta=huber_delta))
    return loss, {"q": q, "target": targets}


def linear_epsilon(progress: jax.Array, initial: float, final: float,
                   fraction: float) -> jax.Array:
    """SB3's `get_linear_fn`: epsilon from `initial` to `final` over the first `fraction`.

    Args:
        progress: () or (...,) share of the run done, num_timesteps / total_timesteps.

    Returns:
        Same shape as `progress`: initial + progress * (final - initial) / fraction while
        progress <= fraction, `final` after.
    """
    progress = jnp.asarray(progress, jnp.float32)
    return jnp.where(progress > fraction, final,
                     initial + progress * (final - initial) / fraction)
