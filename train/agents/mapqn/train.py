"""The multi-agent PQN loop: PQN's (`train.agents.pqn.train`), with K receivers per env.

One Q-network is shared by the K receivers of a layout (`jaxmerge.env.
MultiAgentMerge`): receiver k's input is its flattened observation (V * F features) and,
with `agent_id`, a one-hot of k (K more). One iteration t, as PQN's:

1. roll every env out for T = `rollout_steps` steps; each active receiver acts
   epsilon-greedily with its own coin (PQN's epsilon schedule and per-env rates), masked by
   the env's `avail_actions`: the greedy action is the argmax over the available actions, a
   random one is uniform over them; a receiver that was terminal earlier in its episode
   (arrived past x = 370 m while the others drive on) is *inactive*: it takes IDLE (as the
   PettingZoo adapter drives it) and its rows are out of the loss; envs auto-reset;
2. Q(lambda) targets of the rollout with the same network, bootstrapped with the max over
   the available actions (`losses.mixed_targets`: per receiver, or one team target per env
   step for VDN);
3. PQN's updates (`pqn.train.Trainer._update`: `epochs` shuffled passes over the last
   `replay_rollouts` rollouts, `minibatches` Adam steps each) on `losses.mixed_loss`.

The whole run is one `lax.scan` (`TrainerBase.train`), vmappable over seeds and over
`params.sharing`. Keys: the run's key is split into network, exploration, shuffle and env
streams; iteration t uses `fold_in(stream, t)`, as PQN's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS
from train.agents.mapqn.config import MAPQNConfig
from train.agents.mapqn.losses import greedy_actions, masked_max, mixed_loss, mixed_targets
from train.agents.pqn import train as pqn_train
from train.batched import as_key, constrain_env
from train.networks import init_params

IDLE = sc.ACTION_ID["IDLE"]
METRIC_NAMES = ("episodes", "return_sum", "length_sum", "crashes", "merges", "loss", "q_mean",
                "epsilon", "updates")


@flax.struct.dataclass
class MAPQNState:
    """Everything the loop carries (unbatched shapes; vmapped runs add a leading run axis).
    N envs, K receivers, D = the network's input features.

    Attributes:
        params, opt_state: the shared Q-network's parameters and Adam's state.
        env_state: the envs' states, leaves (N, ...).
        obs: (N, K, V, F) float32, the current observations.
        active: (N, K) bool, the receiver has not been terminal in its current episode.
        episode_return: (N, K) float32, each receiver's reward summed while active, so far
            in the current episode.
        explore_key, shuffle_key, env_key: the run's base keys of those streams.
        num_updates: () int32, gradient steps done so far.
        replay: the last `replay_rollouts` rollouts' {"obs" (S, K, D), "action" (S, K),
            "active" (S, K) bool, "target" (S, K) or (S,) for VDN}, S = replay_rollouts x
            rollout_steps x N env steps (rows not yet written are inactive).
    """

    params: Any
    opt_state: Any
    env_state: Any
    obs: jax.Array
    active: jax.Array
    episode_return: jax.Array
    explore_key: jax.Array
    shuffle_key: jax.Array
    env_key: jax.Array
    num_updates: jax.Array
    replay: Any

    @property
    def result_params(self):
        """The run's policy: its last parameters (no selection)."""
        return self.params


class Trainer(pqn_train.Trainer):
    """The multi-agent PQN for one config and layout (`TrainerBase`'s `run`, `train`,
    `batched`; PQN's schedules, `Hyper` and updates). The env is a `MultiAgentMerge`
    (default: of `config.layout`) or any env of its API (`num_agents`, `obs_shape`,
    `avail_actions`, and `step`'s info with "done", "final_obs", "final_avail_actions",
    "episode_terminated", "episode_length", "episode_crashed", "episode_merged")."""

    metric_names = METRIC_NAMES
    # Further `info` entries of the finished episodes the rollout keeps (zero where none
    # ended), for a learner built on this one (the intent-choice learner's senders).
    rollout_info: tuple[str, ...] = ()

    def __init__(self, config: MAPQNConfig, env=None, env_params=None, mesh=None):
        if not isinstance(config, MAPQNConfig):
            raise TypeError(f"needs a MAPQNConfig, got {type(config).__name__}")
        env = MultiAgentMerge(LAYOUTS[config.layout]) if env is None else env
        super().__init__(config, env, env_params, mesh)
        self.num_agents = env.num_agents

    @property
    def input_dim(self) -> int:
        """D: a receiver's flattened observation (V * F) and, with `agent_id`, K more."""
        return int(np.prod(self.env.obs_shape)) + (self.num_agents if self.config.agent_id
                                                   else 0)

    # ------------------------------------------------------------------ policy
    def features(self, obs: jax.Array) -> jax.Array:
        """(..., K, D) the network's inputs from observations (..., K, V, F): each receiver's
        flattened observation, then (with `agent_id`) the one-hot of its index."""
        k = self.num_agents
        flat = obs.reshape(*obs.shape[:-2], -1).astype(jnp.float32)
        if not self.config.agent_id:
            return flat
        ids = jnp.broadcast_to(jnp.eye(k, dtype=jnp.float32), (*flat.shape[:-1], k))
        return jnp.concatenate([flat, ids], axis=-1)

    def act(self, q: jax.Array, avail: jax.Array, active: jax.Array, epsilon: jax.Array,
            key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Masked epsilon-greedy actions of N envs' K receivers.

        Args:
            q: (N, K, A) Q-values; avail: (N, K, A) bool; active: (N, K) bool.
            epsilon: (N,) each env's rate (every receiver flips its own coin).

        Returns:
            (N, K) int32 actions (IDLE for inactive receivers) and (N, K) bool: the action is
            the greedy one.
        """
        coin_key, action_key = jax.random.split(key)
        greedy = greedy_actions(q, avail)
        random_action = jax.random.categorical(
            action_key, jnp.where(avail, 0.0, -jnp.inf)).astype(jnp.int32)
        explore = jax.random.uniform(coin_key, active.shape) < epsilon[:, None]
        action = jnp.where(active, jnp.where(explore, random_action, greedy), IDLE)
        return action, action == greedy

    def greedy_policy(self, params, obs: jax.Array, avail: jax.Array) -> jax.Array:
        """(..., K) int32 greedy actions over the available ones, obs (..., K, V, F)."""
        return greedy_actions(self.apply(params, self.features(obs)), avail)

    # ------------------------------------------------------------------ loop
    def init(self, key: jax.Array, env_params=None) -> MAPQNState:
        """A fresh run from its key: network, optimiser, reset envs."""
        c = self.config
        env_params = self.env_params if env_params is None else env_params
        init_key, explore_key, shuffle_key, env_key = jax.random.split(as_key(key), 4)
        params = init_params(self.network, init_key, self.input_dim)
        reset_key, env_key = jax.random.split(env_key)
        obs, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(reset_key, c.n_envs), env_params)
        shape = (c.n_envs, self.num_agents)
        return MAPQNState(
            params=params,
            opt_state=pqn_train.make_optimizer(self.hyper, self.hyper.learning_rate).init(
                params),
            env_state=constrain_env(self.mesh, env_state),
            obs=constrain_env(self.mesh, obs.astype(jnp.float32)),
            active=jnp.ones(shape, bool), episode_return=jnp.zeros(shape, jnp.float32),
            explore_key=explore_key, shuffle_key=shuffle_key, env_key=env_key,
            num_updates=jnp.zeros((), jnp.int32), replay=self._empty_replay())

    def _empty_replay(self):
        c, k = self.config, self.num_agents
        size = c.replay_rollouts * c.rollout_steps * c.n_envs
        target_shape = (size, k) if c.mixer == "independent" else (size,)
        return {"obs": jnp.zeros((size, k, self.input_dim), jnp.float32),
                "action": jnp.zeros((size, k), jnp.int32),
                "active": jnp.zeros((size, k), bool),
                "target": jnp.zeros(target_shape, jnp.float32)}

    def _store(self, replay, rollout, targets: jax.Array, t: jax.Array):
        """Write iteration t's rollout (and its targets) over the oldest one kept."""
        c = self.config
        size = c.rollout_steps * c.n_envs
        new = {"obs": rollout["obs"], "action": rollout["action"], "active": rollout["active"],
               "target": targets}
        start = (t % c.replay_rollouts) * size
        return {name: jax.lax.dynamic_update_slice_in_dim(
                    replay[name], new[name].reshape(size, *new[name].shape[2:]), start, axis=0)
                for name in replay}

    def _rollout(self, state: MAPQNState, t: jax.Array, env_params, epsilon: jax.Array):
        """T steps of every env; `epsilon` (N,) each env's rate. Returns the state after them
        and the rollout, leaves (T, N, ...): "obs" (inputs, K, D), "action", "greedy",
        "active", "continuing", "reward", "terminated", "truncated" (K,), "episode_terminated",
        "done" (the episode's), "after" (inputs of the state after the step: a finished
        episode's last one), "after_avail" (K, A), and the finished episodes' "return" (K,)
        (each receiver's, while active), "length", "crashed" (any receiver), "merged" (the
        share of receivers), and those of `rollout_info`, zero where no episode ended."""
        c, env = self.config, self.env
        explore_key = jax.random.fold_in(state.explore_key, t)
        env_key = jax.random.fold_in(state.env_key, t)
        avail_actions = jax.vmap(env.avail_actions)

        def one(carry, k):
            obs, env_state, avail, active, running = carry
            inputs = self.features(obs)
            action, greedy = self.act(self.apply(state.params, inputs), avail, active, epsilon,
                                      jax.random.fold_in(explore_key, k))
            step_keys = jax.random.split(jax.random.fold_in(env_key, k), c.n_envs)
            next_obs, env_state, reward, terminated, truncated, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None))(step_keys, env_state, action, env_params)
            next_obs = constrain_env(self.mesh, next_obs.astype(jnp.float32))
            env_state = constrain_env(self.mesh, env_state)
            done = info["done"]
            next_avail = avail_actions(env_state)
            continuing = active & ~terminated
            running = running + jnp.where(active, reward, 0.0)
            after = jnp.where(done[:, None, None, None], info["final_obs"], next_obs)
            step = {
                "obs": inputs, "action": action, "greedy": greedy, "active": active,
                "continuing": continuing, "reward": reward.astype(jnp.float32),
                "terminated": terminated, "truncated": truncated,
                "episode_terminated": info["episode_terminated"], "done": done,
                "after": self.features(after),
                "after_avail": jnp.where(done[:, None, None], info["final_avail_actions"],
                                         next_avail),
                "return": jnp.where(done[:, None], running, 0.0),
                "length": jnp.where(done, info["episode_length"], 0).astype(jnp.float32),
                "crashed": (done & jnp.any(info["episode_crashed"], axis=-1)).astype(
                    jnp.float32),
                "merged": jnp.where(done, jnp.mean(info["episode_merged"], axis=-1), 0.0),
                **{name: jnp.where(done.reshape(done.shape + (1,) * (info[name].ndim - 1)),
                                   info[name], 0).astype(jnp.float32)
                   for name in self.rollout_info},
            }
            active = jnp.where(done[:, None], True, continuing)
            running = jnp.where(done[:, None], 0.0, running)
            return (next_obs, env_state, next_avail, active, running), step

        carry = (state.obs, state.env_state, avail_actions(state.env_state), state.active,
                 state.episode_return)
        (obs, env_state, _, active, running), rollout = jax.lax.scan(
            one, carry, jnp.arange(c.rollout_steps))
        return state.replace(obs=obs, env_state=env_state, active=active,
                             episode_return=running), rollout

    def targets(self, params, rollout, hyper) -> jax.Array:
        """The rollout's Q(lambda) targets under `params` (`losses.mixed_targets`)."""
        next_value = masked_max(self.apply(params, rollout["after"]), rollout["after_avail"])
        next_greedy = None
        if self.config.trace == "watkins":  # was each receiver's next action its greedy one?
            greedy = rollout["greedy"] | ~rollout["active"]  # an inactive one explores nothing
            next_greedy = jnp.concatenate([greedy[1:], greedy[-1:]])
        return mixed_targets(self.config.mixer, rollout["reward"], rollout["terminated"],
                             rollout["truncated"], rollout["active"], rollout["continuing"],
                             rollout["episode_terminated"], rollout["done"], next_value,
                             hyper.gamma, hyper.lam, next_greedy)

    def _loss(self, params, batch, demos, demo_key, hyper):
        """`losses.mixed_loss` of a minibatch (PQN's `_update` calls it; no demonstrations)."""
        del demos, demo_key, hyper
        c = self.config
        return mixed_loss(params, self.network.apply, batch["obs"], batch["action"],
                          batch["active"], batch["target"], c.loss, c.mixer)

    def step_with_rollout(self, state: MAPQNState, t: jax.Array, env_params=None,
                          hyper: pqn_train.Hyper | None = None):
        """One iteration t (module docstring): (state, metrics, rollout). Metrics: "episodes"
        finished, "return_sum" (their returns, each the mean over receivers of the
        receiver's return while active), "length_sum", "crashes" (episodes in which a
        receiver crashed), "merges" (the share of receivers that merged, summed over
        episodes), "loss", "q_mean" (of the regressed values), "epsilon", "updates"."""
        env_params = self.env_params if env_params is None else env_params
        h = self.hyper if hyper is None else hyper
        epsilon = self.epsilon(t, h)
        state, rollout = self._rollout(state, t, env_params, self.env_epsilons(epsilon, h))
        targets = self.targets(state.params, rollout, h)
        state = state.replace(replay=self._store(state.replay, rollout, targets, t))
        state, (loss, q_mean) = self._update(state, t, h)
        metrics = {
            "episodes": jnp.sum(rollout["done"].astype(jnp.float32)),
            "return_sum": jnp.sum(rollout["return"]) / self.num_agents,
            "length_sum": jnp.sum(rollout["length"]),
            "crashes": jnp.sum(rollout["crashed"]),
            "merges": jnp.sum(rollout["merged"]),
            "loss": loss,
            "q_mean": q_mean,
            "epsilon": epsilon.astype(jnp.float32),
            "updates": state.num_updates.astype(jnp.float32),
        }
        return state, metrics, rollout


def make_train(config: MAPQNConfig, env=None, env_params=None) -> Callable:
    """`train(key, env_params=None) -> (state, metrics)`, pure: `jax.jit(jax.vmap(train))`
    of keys (and of env params stacked per run: `params.sharing`) trains that many runs."""
    return Trainer(config, env, env_params).train
