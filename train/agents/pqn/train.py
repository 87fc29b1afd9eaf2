"""The PQN loop: the whole run is one `lax.scan`, vmappable over seeds.

One iteration t (0-based) of the loop, with N = `config.n_envs`, T = `config.rollout_steps`:

1. roll every env out for T steps, acting epsilon-greedily on the current Q-network
   (epsilon = linear from `exploration_initial_eps` to `exploration_final_eps` over the first
   `exploration_fraction` of the iterations; every env flips its own coin, optionally at its
   own rate (`exploration_spread`) and repeating a random action for a random number of steps
   (`exploration_duration_mu`)), envs auto-reset;
2. compute the Q(lambda) targets of the T x N transitions with the same network
   (`train.agents.pqn.losses.q_lambda_targets`; only a termination stops the bootstrap);
3. `epochs` passes over the T x N transitions, each shuffled and cut into `minibatches`
   gradient steps (loss on Q(s, a), gradients clipped to `max_grad_norm`, Adam with the
   learning rate linear from `learning_rate` to `learning_rate_final` over the run);
4. with `select_every` > 0, every `select_every` iterations and after the last one, score the
   greedy policy on fresh training-distribution starts (`select_starts` jittered starts of
   each of the 10 cases, drawn from the run's own key) and keep the best-scoring parameters
   (SB3's `EvalCallback(best_model_save_path=...)`); the run's result (`result_params`) is
   those, or the last parameters without selection.

Keys: each run's key is split once into independent streams (network initialisation,
exploration, minibatch shuffles, environments, selection starts); iteration t uses
`fold_in(stream, t)`, so a chunked run draws exactly what the one-call run draws.

The env API is `train.agents.dqn.train`'s (gymnax-style, auto-reset, `info["final_obs"]`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxmerge import scenario as sc
from train.agents.pqn.config import MAX_EXPLORATION_DURATION, PQNConfig
from train.agents.pqn.losses import chosen_q, pqn_loss, q_lambda_targets, regression_loss
from train.batched import TrainerBase, as_key, constrain_env
from train.demonstrations import (
    Demonstrations,
    demonstration_targets,
    margin_loss,
    scenario_demonstrations,
)
from train.episodes import greedy_gymnax_episode
from train.networks import init_params

# fold_in tag of the demonstrations' draws (a stream of the shuffle key: runs without
# demonstrations draw exactly what they drew before there were any).
DEMONSTRATION_STREAM = 2**20
METRIC_NAMES = ("episodes", "return_sum", "length_sum", "crashes", "merges", "loss", "q_mean",
                "epsilon", "updates", "select_score", "best_score")


@flax.struct.dataclass
class PQNState:
    """Everything the loop carries (unbatched shapes; vmapped runs add a leading run axis).

    Attributes:
        params: the Q-network's parameters.
        opt_state: Adam's state (with the clip's empty state).
        env_state: the envs' states, leaves (n_envs, ...).
        obs: (n_envs, obs_dim) float32, the current observations.
        explore_key, shuffle_key, env_key, select_key: the run's base keys of those streams.
        num_updates: () int32, gradient steps done so far.
        best_params: the best-scoring parameters so far (= params without selection).
        best_score: () float32, their selection score (-inf before the first).
        replay: the last `replay_rollouts` rollouts' {"obs" (S, obs_dim), "action" (S,),
            "target" (S,), "valid" (S,) bool}, S = replay_rollouts x rollout_steps x n_envs,
            rollout k in rows [k T N, (k + 1) T N).
        explore_action, explore_left: (n_envs,) int32, each env's running random action and
            the steps it has left (0: acting greedily; `exploration_duration_mu`).
    """

    params: Any
    opt_state: Any
    env_state: Any
    obs: jax.Array
    explore_key: jax.Array
    shuffle_key: jax.Array
    env_key: jax.Array
    select_key: jax.Array
    num_updates: jax.Array
    best_params: Any
    best_score: jax.Array
    replay: Any
    explore_action: jax.Array
    explore_left: jax.Array

    @property
    def result_params(self):
        """The run's policy: the selected parameters (or the last ones without selection)."""
        return self.best_params


@flax.struct.dataclass
class Hyper:
    """The config's numbers that do not fix a shape, as traced scalars (configs that differ
    only here share one compiled program). `Hyper.of(config)` fills them."""

    learning_rate: jax.Array
    learning_rate_final: jax.Array
    max_grad_norm: jax.Array
    adam_eps: jax.Array
    gamma: jax.Array
    lam: jax.Array
    exploration_initial_eps: jax.Array
    exploration_final_eps: jax.Array
    exploration_fraction: jax.Array
    exploration_spread: jax.Array
    demo_weight: jax.Array
    demo_margin: jax.Array
    num_iterations: jax.Array  # () int32

    @classmethod
    def of(cls, config: PQNConfig) -> Hyper:
        floats = ("learning_rate", "learning_rate_final", "max_grad_norm", "adam_eps", "gamma",
                  "lam", "exploration_initial_eps", "exploration_final_eps",
                  "exploration_fraction", "exploration_spread", "demo_weight", "demo_margin")
        return cls(**{name: jnp.asarray(getattr(config, name), jnp.float32) for name in floats},
                   num_iterations=jnp.asarray(config.num_iterations, jnp.int32))


def make_optimizer(hyper: Hyper, learning_rate: jax.Array) -> optax.GradientTransformation:
    """Gradients clipped to a global norm, then Adam at `learning_rate` (the state does not
    depend on the rate, so the scheduled rate is passed at each step)."""
    return optax.chain(optax.clip_by_global_norm(hyper.max_grad_norm),
                       optax.adam(learning_rate, eps=hyper.adam_eps))


class Trainer(TrainerBase):
    """PQN's functions for one config and env (`train.batched.TrainerBase`: `run`, `train`,
    `apply`, `batched`). The env is gymnax-style (default `jaxmerge.IntentMerge()`);
    selection needs its `reset_case` (without selection any env of that API works)."""

    Hyper = Hyper
    metric_names = METRIC_NAMES

    def __init__(self, config: PQNConfig, env=None, env_params=None, mesh=None,
                 demonstrations: Demonstrations | None = None):
        """`demonstrations`: with `config.demo_starts`, both scenarios' (leaves (2, D, H, ...),
        index int(sharing)); default `scenario_demonstrations(config.demo_starts)` (searched
        once, then read from disk)."""
        super().__init__(config, env, env_params, mesh)
        if config.demo_starts and demonstrations is None:
            demonstrations = scenario_demonstrations(config.demo_starts)
        self.demonstrations = demonstrations if config.demo_starts else None

    def init(self, key: jax.Array, env_params=None) -> PQNState:
        """A fresh run from its key: network, optimiser, reset envs."""
        c = self.config
        env_params = self.env_params if env_params is None else env_params
        init_key, explore_key, shuffle_key, env_key, select_key = jax.random.split(
            as_key(key), 5)
        params = init_params(self.network, init_key, self.env.obs_dim)
        reset_key, env_key = jax.random.split(env_key)
        obs, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(reset_key, c.n_envs), env_params)
        return PQNState(
            params=params,
            opt_state=make_optimizer(self.hyper, self.hyper.learning_rate).init(params),
            env_state=constrain_env(self.mesh, env_state),
            obs=constrain_env(self.mesh, obs.astype(jnp.float32)),
            explore_key=explore_key, shuffle_key=shuffle_key, env_key=env_key,
            select_key=select_key,
            num_updates=jnp.zeros((), jnp.int32),
            best_params=params,
            best_score=jnp.full((), -jnp.inf, jnp.float32),
            replay=self._empty_replay(),
            explore_action=jnp.zeros((c.n_envs,), jnp.int32),
            explore_left=jnp.zeros((c.n_envs,), jnp.int32),
        )

    def _empty_replay(self):
        c = self.config
        size = c.replay_rollouts * c.rollout_steps * c.n_envs
        return {"obs": jnp.zeros((size, self.env.obs_dim), jnp.float32),
                "action": jnp.zeros((size,), jnp.int32),
                "target": jnp.zeros((size,), jnp.float32),
                "valid": jnp.zeros((size,), bool)}

    # ------------------------------------------------------------------ schedules
    def epsilon(self, t: jax.Array, hyper: Hyper) -> jax.Array:
        """() epsilon of iteration t's rollout."""
        progress = t / (hyper.num_iterations.astype(jnp.float32) * hyper.exploration_fraction)
        return jnp.where(progress >= 1.0, hyper.exploration_final_eps,
                         hyper.exploration_initial_eps + progress
                         * (hyper.exploration_final_eps - hyper.exploration_initial_eps))

    def learning_rate(self, update: jax.Array, hyper: Hyper) -> jax.Array:
        """() the learning rate of gradient step `update` (0-based): linear over the run."""
        total = jnp.maximum(hyper.num_iterations * self.config.updates_per_iteration - 1, 1)
        progress = jnp.minimum(update / total.astype(jnp.float32), 1.0)
        return hyper.learning_rate + progress * (hyper.learning_rate_final - hyper.learning_rate)

    # ------------------------------------------------------------------ pieces
    def env_epsilons(self, epsilon: jax.Array, hyper: Hyper) -> jax.Array:
        """(n_envs,) each env's exploration rate: epsilon^(1 + spread i / (n - 1))."""
        n = self.config.n_envs
        rank = jnp.arange(n, dtype=jnp.float32) / max(n - 1, 1)
        return epsilon ** (1.0 + hyper.exploration_spread * rank)

    def _rollout(self, state: PQNState, t: jax.Array, env_params, epsilon: jax.Array):
        """T steps of every env; `epsilon` is (n_envs,), each env's rate. Returns the state
        after them (envs, observations, running random actions) and the (T, N) rollout."""
        c, env = self.config, self.env
        explore_key = jax.random.fold_in(state.explore_key, t)
        env_key = jax.random.fold_in(state.env_key, t)

        def one(carry, k):
            obs, env_state, explore_action, explore_left = carry
            coin_key, action_key, duration_key = jax.random.split(
                jax.random.fold_in(explore_key, k), 3)
            greedy = jnp.argmax(self.apply(state.params, obs), axis=-1).astype(jnp.int32)
            random_action = jax.random.randint(action_key, (c.n_envs,), 0, env.num_actions,
                                               jnp.int32)
            start = (explore_left == 0) & (jax.random.uniform(coin_key, (c.n_envs,)) < epsilon)
            if c.exploration_duration_mu > 0:
                explore_action = jnp.where(start, random_action, explore_action)
                explore_left = jnp.where(start, self._durations(duration_key), explore_left)
                exploring = explore_left > 0
                action = jnp.where(exploring, explore_action, greedy)
            else:
                action = jnp.where(start, random_action, greedy)
            step_keys = jax.random.split(jax.random.fold_in(env_key, k), c.n_envs)
            next_obs, env_state, reward, terminated, truncated, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None))(step_keys, env_state, action, env_params)
            done = terminated | truncated
            # A running random action ends with its duration or its episode.
            explore_left = jnp.where(done, 0, jnp.maximum(explore_left - 1, 0))
            next_obs = constrain_env(self.mesh, next_obs.astype(jnp.float32))
            env_state = constrain_env(self.mesh, env_state)
            # The state after the step: a finished episode's last observation (bootstrapped
            # from if it was truncated), not the auto-reset's first.
            after = jnp.where(done[:, None], info["final_obs"].astype(jnp.float32), next_obs)
            # The finished episodes' figures: every info["episode_..."] (zero where none ended).
            finished = {name: jnp.where(done.reshape(done.shape + (1,) * (value.ndim - 1)),
                                        value, 0).astype(jnp.float32)
                        for name, value in info.items() if name.startswith("episode_")}
            step = {"obs": obs, "action": action, "greedy": action == greedy,
                    "reward": reward.astype(jnp.float32),
                    "terminated": terminated, "done": done, "after": after, **finished}
            return (next_obs, env_state, explore_action, explore_left), step

        (obs, env_state, explore_action, explore_left), rollout = jax.lax.scan(
            one, (state.obs, state.env_state, state.explore_action, state.explore_left),
            jnp.arange(c.rollout_steps))
        return state.replace(obs=obs, env_state=env_state, explore_action=explore_action,
                             explore_left=explore_left), rollout

    def _durations(self, key: jax.Array) -> jax.Array:
        """(n_envs,) int32 durations z of new random actions, P(z) ~ z^-mu on 1..K."""
        mu = self.config.exploration_duration_mu
        durations = np.arange(1, MAX_EXPLORATION_DURATION + 1)
        log_p = jnp.asarray(-mu * np.log(durations), jnp.float32)
        return 1 + jax.random.categorical(key, log_p, shape=(self.config.n_envs,)).astype(
            jnp.int32)

    def _store(self, replay, rollout, targets: jax.Array, t: jax.Array):
        """Write iteration t's rollout (and its targets) over the oldest one kept."""
        c = self.config
        size = c.rollout_steps * c.n_envs
        start = (t % c.replay_rollouts) * size
        new = {"obs": rollout["obs"].reshape(size, -1), "action": rollout["action"].reshape(size),
               "target": targets.reshape(size), "valid": jnp.ones((size,), bool)}
        return {k: jax.lax.dynamic_update_slice_in_dim(replay[k], new[k], start, axis=0)
                for k in replay}

    def _run_demonstrations(self, params, env_params, hyper: Hyper):
        """The run's demonstrations as rows {"obs" (R, obs_dim), "action", "target" (R,)},
        R = D x H, the valid ones first, and "count" () int32 of those: its scenario's (with or
        without sharing) and, where its env params restrict the intents (`EnvParams.intents`),
        those intents' episodes only; their Q(lambda) targets under the current `params`."""
        base = env_params if hasattr(env_params, "sharing") else env_params.env  # a wrapper's
        demos = jax.tree.map(lambda pair: jnp.where(base.sharing, pair[1], pair[0]),
                             self.demonstrations)
        valid = demos.valid
        if hasattr(base, "intents"):  # an IntentMerge's params (stand-in envs have none)
            valid = valid & base.intents[demos.intent][:, None]
        targets = demonstration_targets(self.apply, params, demos, hyper.gamma, hyper.lam)
        rows = valid.size
        # Valid rows first (a stable order), so that each gradient step draws its batch as
        # uniform indices below their count: a categorical draw over all R rows per step
        # costs R x demo_batch random numbers and was most of the preset's extra time.
        order = jnp.argsort(~valid.reshape(rows), stable=True)
        return {"obs": demos.obs.reshape(rows, -1)[order],
                "action": demos.action.reshape(rows)[order],
                "target": targets.reshape(rows)[order],
                "count": jnp.sum(valid, dtype=jnp.int32)}

    def _loss(self, params, batch, demos, demo_key, hyper: Hyper):
        """The rollouts' TD loss; with demonstrations, plus `demo_weight` x (their TD loss +
        the margin loss) on `demo_batch` of their valid rows drawn uniformly from `demo_key`
        (none where the run has none: an intent restriction can leave it without any)."""
        c = self.config
        loss, q = pqn_loss(params, self.network.apply, batch["obs"], batch["action"],
                           batch["target"], c.loss, batch["valid"])
        if demos is None:
            return loss, q
        count = demos["count"]
        rows = jax.random.randint(demo_key, (c.demo_batch,), 0, jnp.maximum(count, 1))
        obs, action, target = demos["obs"][rows], demos["action"][rows], demos["target"][rows]
        valid = jnp.broadcast_to(count > 0, rows.shape)
        q_values = self.apply(params, obs)  # one forward pass for both losses
        demo_td = regression_loss(chosen_q(q_values, action), target, c.loss, valid)
        margin = margin_loss(q_values, action, hyper.demo_margin, valid)
        return loss + hyper.demo_weight * (demo_td + margin), q

    def _update(self, state: PQNState, t: jax.Array, hyper: Hyper, demos=None):
        """`epochs` shuffled passes of `replay_rollouts x minibatches` gradient steps over the
        kept rollouts (rows not yet written are masked out of the loss); `demos` (rows of
        `_run_demonstrations`) or None."""
        c = self.config
        size = c.replay_rollouts * c.rollout_steps * c.n_envs
        shuffle_key = jax.random.fold_in(state.shuffle_key, t)
        demo_key = jax.random.fold_in(shuffle_key, DEMONSTRATION_STREAM)

        def minibatch_step(carry, batch):
            params, opt_state, num_updates = carry
            (loss, q), grads = jax.value_and_grad(self._loss, has_aux=True)(
                params, batch, demos, jax.random.fold_in(demo_key, num_updates), hyper)
            optimizer = make_optimizer(hyper, self.learning_rate(num_updates, hyper))
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state, num_updates + 1), (
                loss, jnp.mean(q))

        def epoch(carry, e):
            order = jax.random.permutation(jax.random.fold_in(shuffle_key, e), size)
            batches = jax.tree.map(
                lambda x: x[order].reshape(c.replay_rollouts * c.minibatches, -1, *x.shape[1:]),
                state.replay)
            return jax.lax.scan(minibatch_step, carry, batches)

        (params, opt_state, num_updates), (losses, qs) = jax.lax.scan(
            epoch, (state.params, state.opt_state, state.num_updates), jnp.arange(c.epochs))
        return state.replace(params=params, opt_state=opt_state, num_updates=num_updates), (
            jnp.mean(losses), jnp.mean(qs))

    def selection_score(self, params, key: jax.Array, env_params) -> jax.Array:
        """() mean return of the greedy policy over `select_starts` jittered starts of each
        case, drawn from `key` (the run's selection stream)."""
        c, env = self.config, self.env
        num_cases = len(sc.CASES)
        cases = jnp.repeat(jnp.arange(num_cases, dtype=jnp.int32), c.select_starts)
        reset_key, step_key = jax.random.split(key)
        jittered = env_params.replace(jitter=jnp.ones_like(env_params.jitter))
        obs, states = jax.vmap(env.reset_case, in_axes=(0, 0, None))(
            jax.random.split(reset_key, cases.shape[0]), cases, jittered)
        episodes = jax.vmap(greedy_gymnax_episode, in_axes=(None, None, None, 0, 0, None, 0, None))(
            env, self.apply, params, obs, states, jittered,
            jax.random.split(step_key, cases.shape[0]), sc.MAX_EPISODE_STEPS)
        return jnp.mean(episodes["return"])

    def _select(self, state: PQNState, t: jax.Array, env_params, hyper: Hyper):
        """Score the current parameters and keep them if they beat the best so far."""
        c = self.config
        last = t + 1 == hyper.num_iterations
        due = ((t + 1) % c.select_every == 0) | last

        def score():
            return self.selection_score(state.params, jax.random.fold_in(state.select_key, t),
                                        env_params)

        value = jax.lax.cond(due, score, lambda: jnp.full((), -jnp.inf, jnp.float32))
        better = value > state.best_score
        best = jax.tree.map(lambda new, old: jnp.where(better, new, old), state.params,
                            state.best_params)
        return state.replace(best_params=best,
                             best_score=jnp.maximum(value, state.best_score)), jnp.where(
                                 due, value, jnp.nan)

    def step(self, state: PQNState, t: jax.Array, env_params=None, hyper: Hyper | None = None):
        """One iteration t (see the module docstring). Returns (state, metrics of it).

        `t` and `hyper` must not be batched under vmap (the selection is a `lax.cond` on t).
        """
        state, metrics, _ = self.step_with_rollout(state, t, env_params, hyper)
        return state, metrics

    def step_with_rollout(self, state: PQNState, t: jax.Array, env_params=None,
                          hyper: Hyper | None = None):
        """`step`, also returning the rollout: {"done": (T, n_envs) bool, "reward", ...,
        and every info["episode_..."] of the env (zero where no episode ended)}, for learners
        built on this one (`train.agents.intent_choice`)."""
        env_params = self.env_params if env_params is None else env_params
        h = self.hyper if hyper is None else hyper
        epsilon = self.epsilon(t, h)
        state, rollout = self._rollout(state, t, env_params, self.env_epsilons(epsilon, h))
        next_value = jnp.max(self.apply(state.params, rollout["after"]), axis=-1)
        next_greedy = None
        if self.config.trace == "watkins":  # was the action after each step the greedy one?
            next_greedy = jnp.concatenate([rollout["greedy"][1:], rollout["greedy"][-1:]])
        targets = q_lambda_targets(rollout["reward"], rollout["terminated"], rollout["done"],
                                   next_value, h.gamma, h.lam, next_greedy)
        state = state.replace(replay=self._store(state.replay, rollout, targets, t))
        demos = (None if self.demonstrations is None
                 else self._run_demonstrations(state.params, env_params, h))
        state, (loss, q_mean) = self._update(state, t, h, demos)
        if self.config.select_every:
            state, select_score = self._select(state, t, env_params, h)
        else:
            state = state.replace(best_params=state.params)
            select_score = jnp.full((), jnp.nan, jnp.float32)

        def total(name):
            return jnp.sum(rollout[name]) if name in rollout else jnp.zeros((), jnp.float32)

        metrics = {
            "episodes": jnp.sum(rollout["done"].astype(jnp.float32)),
            "return_sum": total("episode_return"),
            "length_sum": total("episode_length"),
            "crashes": total("episode_crashed"),
            "merges": total("episode_merged"),
            "loss": loss,
            "q_mean": q_mean,
            "epsilon": epsilon.astype(jnp.float32),
            "updates": state.num_updates.astype(jnp.float32),
            "select_score": select_score.astype(jnp.float32),
            "best_score": state.best_score,
        }
        return state, metrics, rollout


def make_train(config: PQNConfig, env=None, env_params=None) -> Callable:
    """`train(key, env_params=None) -> (state, metrics)`, pure: `jax.jit(jax.vmap(train))`
    of a batch of keys trains that many independent runs at once."""
    return Trainer(config, env, env_params).train
