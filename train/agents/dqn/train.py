"""The DQN loop: the whole run is one `lax.scan`, vmappable over seeds.

`make_train(config, env, env_params) -> train(key)` as PureJaxRL's: `jax.jit(jax.vmap(train))`
of a batch of keys trains that many independent runs at once. `make_trainer` exposes the pieces
(`init`, `run` a chunk of iterations, `train`) so that the CLI can run the same scan in chunks
for progress reports and Ctrl-C: the same trajectories as the one-call run (XLA compiles the two
programs apart, so floats agree to rounding, tests/test_train_loop.py).

One iteration t (0-based) of the loop, in SB3's order (`OffPolicyAlgorithm.collect_rollouts`,
`DQN._on_step`, `DQN.train`), with n = `config.n_envs`:

1. act: uniformly random while t * n < learning_starts (SB3 `_sample_action`), else
   epsilon-greedy with epsilon = linear_epsilon(t * n / total_steps);
2. step every env (auto-reset inside `env.step`) and store the transition, with the finished
   episode's last observation as s' and only *termination* as "done";
3. copy the online parameters to the target network when (t + 1) % target_every == 0 (with
   `tau` < 1, SB3's soft update: move the target a share tau toward them);
4. when (t + 1) * n > learning_starts and (t + 1) % train_freq == 0: `gradient_steps` Adam
   steps on the Huber loss, each on a fresh uniform batch, gradients clipped to norm 10.

Keys: each run's key is split once into independent streams for the network's initialisation,
exploration, replay sampling and the environments; iteration t uses `fold_in(stream, t)`, so no
key is used twice and a chunked run draws exactly what the one-call run draws.

Env API (gymnax-style, see `jaxmerge.IntentMerge`): `env.obs_dim`, `env.num_actions`,
`env.default_params`, `env.reset(key, params) -> (obs, state)` and
`env.step(key, state, action, params) -> (obs, state, reward, terminated, truncated, info)`
with auto-reset and `info["final_obs"]`, `info["episode_return"]`, `info["episode_length"]`
(and optionally `info["episode_crashed"]`, `info["episode_merged"]`) valid where done.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from train.agents.dqn.buffer import ReplayBuffer, Transition, buffer_add, buffer_init, buffer_sample
from train.agents.dqn.config import DQNConfig
from train.agents.dqn.losses import dqn_loss, linear_epsilon
from train.batched import TrainerBase, as_key, constrain_env
from train.networks import init_params

METRIC_NAMES = ("episodes", "return_sum", "length_sum", "crashes", "merges", "loss", "q_mean",
                "epsilon", "updates")


@flax.struct.dataclass
class TrainState:
    """Everything the loop carries (unbatched shapes; vmapped runs add a leading run axis).

    Attributes:
        params, target_params: online and target Q-network parameters.
        opt_state: Adam's state (with the clip's empty state).
        buffer: the replay buffer, (rows, n_envs, ...) fields.
        env_state: the envs' states, leaves (n_envs, ...).
        obs: (n_envs, obs_dim) float32, the current observations.
        explore_key, sample_key, env_key: the run's base keys of those streams.
        num_updates: () int32, gradient steps done so far.
    """

    params: Any
    target_params: Any
    opt_state: Any
    buffer: ReplayBuffer
    env_state: Any
    obs: jax.Array
    explore_key: jax.Array
    sample_key: jax.Array
    env_key: jax.Array
    num_updates: jax.Array

    @property
    def result_params(self):
        """The run's policy: its online parameters (SB3's `model.policy` after `learn`)."""
        return self.params


@flax.struct.dataclass
class Hyper:
    """The config's numbers that do not fix a shape, as traced scalars.

    The compiled loop takes them as an argument, so configs that differ only here (a learning
    rate, a target interval, ...) share one compiled program. `Hyper.of(config)` fills them.
    """

    learning_rate: jax.Array
    learning_rate_final: jax.Array  # = learning_rate when the config's is None (constant)
    gamma: jax.Array
    exploration_initial_eps: jax.Array
    exploration_final_eps: jax.Array
    exploration_fraction: jax.Array
    max_grad_norm: jax.Array
    huber_delta: jax.Array
    adam_eps: jax.Array
    learning_starts: jax.Array  # () int32, transitions
    target_every: jax.Array  # () int32, iterations
    train_freq: jax.Array  # () int32, iterations
    total_steps: jax.Array  # () int32, transitions

    @classmethod
    def of(cls, config: DQNConfig) -> Hyper:
        floats = ("learning_rate", "gamma", "exploration_initial_eps", "exploration_final_eps",
                  "exploration_fraction", "max_grad_norm", "huber_delta", "adam_eps")
        final = (config.learning_rate if config.learning_rate_final is None
                 else config.learning_rate_final)
        return cls(**{name: jnp.asarray(getattr(config, name), jnp.float32) for name in floats},
                   learning_rate_final=jnp.asarray(final, jnp.float32),
                   learning_starts=jnp.asarray(config.learning_starts, jnp.int32),
                   target_every=jnp.asarray(config.target_every, jnp.int32),
                   train_freq=jnp.asarray(config.train_freq, jnp.int32),
                   total_steps=jnp.asarray(config.total_steps, jnp.int32))


def make_optimizer(hyper: Hyper, learning_rate: jax.Array | None = None
                   ) -> optax.GradientTransformation:
    """SB3's: gradients clipped to a global norm (`clip_grad_norm_`), then Adam at
    `learning_rate` (default `hyper.learning_rate`). The state does not depend on the rate, so a
    scheduled rate is passed at each call (`learning_rate_at`), as SB3 sets the optimiser's."""
    rate = hyper.learning_rate if learning_rate is None else learning_rate
    return optax.chain(optax.clip_by_global_norm(hyper.max_grad_norm),
                       optax.adam(rate, eps=hyper.adam_eps))


def learning_rate_at(t: jax.Array, n_envs: int, hyper: Hyper) -> jax.Array:
    """() the learning rate of iteration t's training call: SB3's `get_linear_fn` from
    `learning_rate` to `learning_rate_final` over the whole run, at the progress
    num_timesteps / total_steps = (t + 1) n_envs / total_steps (SB3 updates it after each env
    step, before `train`). Constant, bit for bit, when the two rates are equal."""
    progress = jnp.minimum((t + 1) * n_envs / hyper.total_steps.astype(jnp.float32), 1.0)
    return hyper.learning_rate + progress * (hyper.learning_rate_final - hyper.learning_rate)


class Trainer(TrainerBase):
    """The DQN's functions for one config and env (`train.batched.TrainerBase`: `run`,
    `train`, `apply`, `batched`); the network is SB3's MLP (`config.layer_norm` is False)."""

    Hyper = Hyper
    metric_names = METRIC_NAMES

    def init(self, key: jax.Array, env_params=None) -> TrainState:
        """A fresh run from its key: network, optimiser, empty buffer, reset envs."""
        c = self.config
        env_params = self.env_params if env_params is None else env_params
        init_key, explore_key, sample_key, env_key = jax.random.split(as_key(key), 4)
        params = init_params(self.network, init_key, self.env.obs_dim)
        # The reset draws from a key of its own, derived so that the env stream's per-iteration
        # keys fold_in(env_key, t) never meet it.
        reset_key, env_key = jax.random.split(env_key)
        obs, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(reset_key, c.n_envs), env_params)
        return TrainState(
            params=params,
            target_params=params,
            opt_state=make_optimizer(self.hyper).init(params),
            buffer=buffer_init(c.buffer_rows, c.n_envs, self.env.obs_dim),
            env_state=constrain_env(self.mesh, env_state),
            obs=constrain_env(self.mesh, obs.astype(jnp.float32)),
            explore_key=explore_key,
            sample_key=sample_key,
            env_key=env_key,
            num_updates=jnp.zeros((), jnp.int32),
        )

    def epsilon(self, t: jax.Array, hyper: Hyper | None = None) -> jax.Array:
        """() epsilon used to act at iteration t."""
        h = self.hyper if hyper is None else hyper
        progress = t * self.config.n_envs / h.total_steps.astype(jnp.float32)
        return linear_epsilon(progress, h.exploration_initial_eps, h.exploration_final_eps,
                              h.exploration_fraction)

    def _target_update(self, params, target_params):
        """SB3's `polyak_update(params, target_params, tau)`: the target moved to
        (1 - tau) target + tau online; with tau = 1 (SB3's DQN default) the online parameters
        themselves, a copy."""
        tau = self.config.tau
        if tau == 1.0:
            return params
        return jax.tree.map(lambda online, target: (1 - tau) * target + tau * online, params,
                            target_params)

    def _gradient_step(self, params, target_params, opt_state, buffer: ReplayBuffer,
                       key: jax.Array, hyper: Hyper, learning_rate: jax.Array):
        batch = buffer_sample(buffer, key, self.config.batch_size)
        (loss, aux), grads = jax.value_and_grad(dqn_loss, has_aux=True)(
            params, target_params, self.network.apply, batch, hyper.gamma, hyper.huber_delta)
        updates, opt_state = make_optimizer(hyper, learning_rate).update(grads, opt_state,
                                                                           params)
        return optax.apply_updates(params, updates), opt_state, loss, jnp.mean(aux["q"])

    def _updates_before(self, t: jax.Array, hyper: Hyper) -> jax.Array:
        """() int32, gradient steps done before iteration t's training call, from t alone (so
        that it stays unbatched under vmap): training calls happen at the t' < t with
        (t' + 1) * n_envs > learning_starts and (t' + 1) % train_freq == 0."""
        first = hyper.learning_starts // self.config.n_envs  # the first t' that may train
        calls = jnp.maximum(t // hyper.train_freq - first // hyper.train_freq, 0)
        return calls * self.config.gradient_steps

    def _train_call(self, params, opt_state, target_params, buffer: ReplayBuffer,
                    sample_key: jax.Array, t: jax.Array, hyper: Hyper):
        """`gradient_steps` updates (SB3 `DQN.train`); returns params, opt_state, target
        params (copied inside the call if `target_update_gradient_steps` > 0), mean loss, mean
        Q. Only what it changes goes in and out (no copy of the buffer in the cond)."""
        keys = jax.random.split(jax.random.fold_in(sample_key, t), self.config.gradient_steps)
        before = self._updates_before(t, hyper)
        learning_rate = learning_rate_at(t, self.config.n_envs, hyper)
        every = self.config.target_update_gradient_steps  # static: SB3's rule (0) has no cond

        def one(carry, step):
            i, key = step
            params, opt_state, target_params = carry
            params, opt_state, loss, q = self._gradient_step(params, target_params, opt_state,
                                                             buffer, key, hyper, learning_rate)
            if every:
                target_params = jax.lax.cond((before + i + 1) % every == 0,
                                             lambda: self._target_update(params, target_params),
                                             lambda: target_params)
            return (params, opt_state, target_params), (loss, q)

        steps = (jnp.arange(self.config.gradient_steps, dtype=jnp.int32), keys)
        (params, opt_state, target_params), (losses, qs) = jax.lax.scan(
            one, (params, opt_state, target_params), steps)
        return params, opt_state, target_params, jnp.mean(losses), jnp.mean(qs)

    def step(self, state: TrainState, t: jax.Array, env_params=None, hyper: Hyper | None = None):
        """One iteration t (see the module docstring). Returns (state, metrics of this step).

        `t` and `hyper` must not be batched under vmap: the target copy and the training call
        are `lax.cond`s on them, which stay conditional only while their predicate is unbatched.
        """
        c, env = self.config, self.env
        env_params = self.env_params if env_params is None else env_params
        h = self.hyper if hyper is None else hyper

        # 1. act
        epsilon = self.epsilon(t, h)
        coin_key, action_key = jax.random.split(jax.random.fold_in(state.explore_key, t))
        greedy = jnp.argmax(self.apply(state.params, state.obs), axis=-1).astype(jnp.int32)
        random_action = jax.random.randint(action_key, (c.n_envs,), 0, env.num_actions,
                                           jnp.int32)
        warmup = t * c.n_envs < h.learning_starts
        explore = warmup | (jax.random.uniform(coin_key, (c.n_envs,)) < epsilon)
        action = jnp.where(explore, random_action, greedy)

        # 2. step and store
        step_keys = jax.random.split(jax.random.fold_in(state.env_key, t), c.n_envs)
        obs, env_state, reward, terminated, truncated, info = jax.vmap(
            env.step, in_axes=(0, 0, 0, None))(step_keys, state.env_state, action, env_params)
        done = terminated | truncated
        next_obs = jnp.where(done[:, None], info["final_obs"], obs)
        buffer = buffer_add(state.buffer, Transition(
            obs=state.obs, action=action, reward=reward.astype(jnp.float32),
            next_obs=next_obs.astype(jnp.float32), terminated=terminated))
        state = state.replace(buffer=buffer, env_state=constrain_env(self.mesh, env_state),
                              obs=constrain_env(self.mesh, obs.astype(jnp.float32)))

        # 3. target copy, before the update (SB3 calls _on_step at the end of the rollout);
        # with `target_update_gradient_steps` the copy is in the training call instead
        if not c.target_update_gradient_steps:
            target_params = jax.lax.cond(
                (t + 1) % h.target_every == 0,
                lambda: self._target_update(state.params, state.target_params),
                lambda: state.target_params)
            state = state.replace(target_params=target_params)

        # 4. train
        train_now = ((t + 1) * c.n_envs > h.learning_starts) & ((t + 1) % h.train_freq == 0)
        zero = jnp.zeros((), jnp.float32)
        params, opt_state, target_params, loss, q_mean = jax.lax.cond(
            train_now,
            lambda p, o, tp: self._train_call(p, o, tp, state.buffer, state.sample_key, t, h),
            lambda p, o, tp: (p, o, tp, zero, zero),
            state.params, state.opt_state, state.target_params)
        state = state.replace(params=params, opt_state=opt_state, target_params=target_params,
                              num_updates=state.num_updates
                              + jnp.where(train_now, c.gradient_steps, 0).astype(jnp.int32))

        def finished(name):
            value = info.get(name)
            if value is None:
                return jnp.zeros((), jnp.float32)
            return jnp.sum(jnp.where(done, value, 0).astype(jnp.float32))

        metrics = {
            "episodes": jnp.sum(done.astype(jnp.float32)),
            "return_sum": finished("episode_return"),
            "length_sum": finished("episode_length"),
            "crashes": finished("episode_crashed"),
            "merges": finished("episode_merged"),
            "loss": loss,
            "q_mean": q_mean,
            "epsilon": jnp.where(warmup, 1.0, epsilon).astype(jnp.float32),
            "updates": state.num_updates.astype(jnp.float32),
        }
        return state, metrics


def make_trainer(config: DQNConfig, env=None, env_params=None, mesh=None) -> Trainer:
    return Trainer(config, env, env_params, mesh)


def make_train(config: DQNConfig, env=None, env_params=None) -> Callable:
    """PureJaxRL's entry point: `train(key, env_params=None) -> (state, metrics)`, pure.

    `jax.jit(jax.vmap(make_train(config)))(jax.random.split(key, n))` trains n seeds at once;
    `jax.vmap(train)(keys, stacked_env_params)` also varies the env's params (e.g. sharing).
    """
    return Trainer(config, env, env_params).train
