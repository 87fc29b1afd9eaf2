"""PQN's Q(lambda) targets and loss.

Targets are computed once per rollout from the rollout's rewards and the current network's
values of the next states, backwards in time (purejaxql's `_get_target`, with the finished
episodes handled as SB3's DQN handles them): a *termination* (crash, AV 1 past the end of the
road) stops the bootstrap; a time-limit *truncation* bootstraps from the episode's last
observation; either ends the lambda-trace, because the next step belongs to a new episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax


def q_lambda_targets(reward: jax.Array, terminated: jax.Array, done: jax.Array,
                     next_value: jax.Array, gamma: jax.Array, lam: jax.Array,
                     next_greedy: jax.Array | None = None) -> jax.Array:
    """Q(lambda) returns of one rollout, held constant in the loss.

    G_t = r_t + gamma (1 - terminated_t) [(1 - lam') V_t + lam' G_{t+1}], lam' = lam (1 - done_t),
    and at the rollout's last step G = r + gamma (1 - terminated) V: a mixture of n-step
    returns bootstrapped with V_t = max_a Q(s_{t+1}, a), cut where an episode ends. That is
    Peng's Q(lambda), PQN's: the returns follow the behaviour policy, exploratory actions
    included. With `next_greedy`, Watkins's Q(lambda): the trace is also cut (lam' = 0) where
    the next action was exploratory, so that every target is a return of the greedy policy.

    Args:
        reward: (T, ...) rewards.
        terminated: (T, ...) bool, the step ended its episode in a terminal state.
        done: (T, ...) bool, the step ended its episode (terminated or truncated).
        next_value: (T, ...) max_a Q(s_{t+1}, a) of the state after each step (for a finished
            episode its last observation, not the reset's).
        gamma, lam: () discount and trace parameter.
        next_greedy: None, or (T, ...) bool: the action taken at step t + 1 was the greedy one
            (any value at the last step, whose trace is 0).

    Returns:
        (T, ...) the targets.
    """
    reward = reward.astype(jnp.float32)
    continues = 1.0 - terminated.astype(jnp.float32)
    trace = lam * (1.0 - done.astype(jnp.float32))
    if next_greedy is not None:
        trace = trace * next_greedy.astype(jnp.float32)

    def backward(later_return, step):
        r, c, k, v = step
        g = r + gamma * c * ((1.0 - k) * v + k * later_return)
        return g, g

    # At the last step the later return is unknown; with k = 0 there it is not read.
    last = reward[-1] + gamma * continues[-1] * next_value[-1]
    trace = trace.at[-1].set(0.0)
    _, targets = jax.lax.scan(backward, last, (reward, continues, trace, next_value),
                              reverse=True)
    return jax.lax.stop_gradient(targets)


def regression_loss(q: jax.Array, target: jax.Array, kind: str, valid: jax.Array) -> jax.Array:
    """() mean regression loss of Q(s, a) (B,) on the targets (B,) over the valid rows (B,)
    bool: "mse" (0.5 (Q - G)^2, PQN's) or "huber" (delta 1)."""
    if kind == "huber":
        loss = optax.huber_loss(q, target, delta=1.0)
    else:
        loss = 0.5 * jnp.square(q - target)
    weight = valid.astype(loss.dtype)
    return jnp.sum(loss * weight) / jnp.maximum(jnp.sum(weight), 1.0)


def chosen_q(q_values: jax.Array, action: jax.Array) -> jax.Array:
    """(B,) Q(s, a) of the actions (B,) int32 taken, from all actions' values (B, A)."""
    return jnp.take_along_axis(q_values, action[:, None].astype(jnp.int32), axis=-1)[:, 0]


def pqn_loss(params, apply_fn, obs: jax.Array, action: jax.Array, target: jax.Array,
             kind: str, valid: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean regression loss of Q(s, a) on the targets over the valid rows.

    Args:
        apply_fn: `(params, obs (B, obs_dim)) -> (B, A)`.
        obs: (B, obs_dim); action: (B,) int32; target: (B,).
        kind: "mse" (0.5 (Q - G)^2, PQN's) or "huber" (delta 1).
        valid: (B,) bool, the rows that hold data (replay rows not yet written do not).

    Returns:
        () loss and (B,) Q(s, a).
    """
    q = chosen_q(apply_fn(params, obs), action)
    return regression_loss(q, target, kind, valid), q
