"""A JaxMARL-style view of `MultiAgentMerge`: agents by name, dicts in and out, auto-reset.

    env = MergeMARL("two_by_two")
    obs, state = env.reset(key)                       # {"receiver_0": (V, 10), ...}
    obs, state, rewards, dones, infos = env.step(key, state, actions)   # actions: dict
    masks = env.get_avail_actions(state)              # {"receiver_0": (5,) bool, ...}

The contract of JaxMARL's `MultiAgentEnv` (FLAIROx/JaxMARL), without importing `jaxmarl`:
`step` runs `step_env` and resets where ``dones["__all__"]`` (the episode's end: any receiver
crashed, all past x = 370 m, or 20 policy steps); ``dones[agent]`` is that receiver's
terminated or truncated flag. Everything is jittable and vmappable (the dicts are pytrees).
Rewards are per receiver; nothing is summed into ``"__all__"`` (a team reward is the
learner's choice). The senders' rewards are in ``infos["sender_reward"]`` (M,).
`observation_spaces` / `action_spaces` are small stand-ins with JaxMARL's `shape`, `n`,
`dtype` attributes. For a batch of agents on a leading axis, use `MultiAgentMerge` directly.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxmerge import scenario as sc
from jaxmerge.layout import LAYOUTS, Layout
from jaxmerge.multi_agent import MultiAgentMerge, MultiAgentState
from jaxmerge.state import EnvParams


@dataclasses.dataclass(frozen=True)
class Discrete:
    n: int
    dtype: object = jnp.int32
    shape: tuple = ()


@dataclasses.dataclass(frozen=True)
class Box:
    low: float
    high: float
    shape: tuple
    dtype: object = jnp.float32


class MergeMARL:
    """JaxMARL-style multi-agent env over a layout (module docstring)."""

    def __init__(self, layout: Layout | str = "two_by_two", sharing: bool = True,
                 jitter: bool = True):
        layout = LAYOUTS[layout] if isinstance(layout, str) else layout
        self.env = MultiAgentMerge(layout)
        self.params = EnvParams(sharing=jnp.asarray(sharing), jitter=jnp.asarray(jitter))
        self.agents = list(self.env.agents)
        self.num_agents = len(self.agents)
        self.agent_classes = {"receiver": list(self.agents)}
        self.observation_spaces = {a: Box(-jnp.inf, jnp.inf, self.env.obs_shape)
                                   for a in self.agents}
        self.action_spaces = {a: Discrete(len(sc.ACTIONS)) for a in self.agents}

    def observation_space(self, agent: str) -> Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> Discrete:
        return self.action_spaces[agent]

    def _named(self, values) -> dict:
        return {a: values[i] for i, a in enumerate(self.agents)}

    def reset(self, key) -> tuple[dict, MultiAgentState]:
        obs, state = self.env.reset(key, self.params)
        return self._named(obs), state

    def step_env(self, key, state: MultiAgentState, actions: dict):
        """One policy step without reset: (obs, state, rewards, dones, infos)."""
        del key  # the step is deterministic
        stacked = jnp.stack([jnp.asarray(actions[a], jnp.int32) for a in self.agents])
        obs, state, reward, terminated, truncated, info = self.env.transition(state, stacked)
        dones = self._named(terminated | truncated)
        dones["__all__"] = info["episode_terminated"] | info["episode_truncated"]
        return self._named(obs), state, self._named(reward), dones, info

    def step(self, key, state: MultiAgentState, actions: dict):
        """`step_env`, then a new episode where ``dones["__all__"]`` (JaxMARL's auto-reset)."""
        key, reset_key = jax.random.split(key)
        obs, next_state, rewards, dones, infos = self.step_env(key, state, actions)
        reset_obs, reset_state = self.reset(reset_key)
        done = dones["__all__"]
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_state, next_state)
        obs = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_obs, obs)
        return obs, state, rewards, dones, infos

    def get_avail_actions(self, state: MultiAgentState) -> dict:
        """{agent: (5,) bool}: highway-env's `get_available_actions` per receiver."""
        return self._named(self.env.avail_actions(state))
