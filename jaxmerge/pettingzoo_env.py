"""A PettingZoo `ParallelEnv` over `MultiAgentMerge` (the JAX simulator, one environment).

    from jaxmerge.pettingzoo_env import MultiAgentMergeParallelEnv
    env = MultiAgentMergeParallelEnv("two_by_two")
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample(infos[a]["action_mask"]) for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Agents are the receivers, named ``receiver_0``...; observations are each receiver's (V, 10)
float32 Kinematics rows with the intent columns (`jaxmerge.observation`), actions highway-env's five
meta-actions. ``infos[agent]["action_mask"]`` (int8, 1 = available) is
`MultiAgentMerge.avail_actions`; an unavailable action is still applied (highway-env's rule).
A receiver leaves `agents` at the step it is terminal (crashed or past x = 370 m) or the
episode ends; its vehicle then drives on with IDLE until the episode ends. Rewards are per
receiver, not summed. A `step` after the episode's end (no agents left) returns empty dicts, as
PettingZoo's `parallel_api_test` steps on. Requires the optional ``pettingzoo`` package (the
``dev`` extra).

Inputs are checked on the host (`jaxmerge.inputs`), each refusal a one-line `ValueError`: a
`step` takes a dict with one integer meta-action 0..4 per live agent (an action for a finished
or unknown agent, a missing one, bools, floats, NaN, None and strings are refused); a
`reset` seed is None or an int in 0..2**32 - 1 (it makes a `jax.random.key`); the layout is a
`Layout` or a name in `LAYOUTS`; `sharing` and `jitter` are bools.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.inputs import check_actions, check_flag, check_seed
from jaxmerge.layout import Layout, layout_named
from jaxmerge.state import EnvParams


class MultiAgentMergeParallelEnv(ParallelEnv):
    """A layout's episodes as a PettingZoo parallel env (module docstring).

    Args:
        layout: a `Layout` or the name of one in `LAYOUTS`.
        sharing: whether the receivers observe the senders' intents.
        jitter: whether starts are jittered.
    """

    metadata = {"name": "jaxmerge_multi_agent_merge_v0", "render_modes": []}

    def __init__(self, layout: Layout | str = "two_by_two", sharing: bool = True,
                 jitter: bool = True):
        self.env = MultiAgentMerge(layout_named(layout))
        self.params = EnvParams(sharing=jnp.asarray(check_flag(sharing, "sharing")),
                                jitter=jnp.asarray(check_flag(jitter, "jitter")))
        self.possible_agents = list(self.env.agents)
        self.agents: list[str] = []
        self.render_mode = None
        self._reset = jax.jit(self.env.reset)
        self._transition = jax.jit(self.env.transition)
        self._avail = jax.jit(self.env.avail_actions)
        self._key = jax.random.key(0)
        self._state = None
        self._idle = sc.ACTION_ID["IDLE"]
        self.observation_spaces = {a: spaces.Box(-np.inf, np.inf, shape=self.env.obs_shape,
                                                 dtype=np.float32) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(len(sc.ACTIONS)) for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]  # the same object at every call, as required

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    def _infos(self, masks, agents, extra=None) -> dict:
        masks = np.asarray(masks).astype(np.int8)
        return {a: {"action_mask": masks[self.possible_agents.index(a)], **(extra or {})}
                for a in agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        if seed is not None:
            self._key = jax.random.key(seed)
        self._key, key = jax.random.split(self._key)
        obs, self._state = self._reset(key, self.params)
        self.agents = list(self.possible_agents)
        obs = np.asarray(obs)
        return ({a: obs[i] for i, a in enumerate(self.possible_agents)},
                self._infos(self._avail(self._state), self.agents))

    def step(self, actions: dict):
        live = list(self.agents)
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict of an action per live agent {live}, got "
                             f"{type(actions).__name__}")
        missing = [agent for agent in live if agent not in actions]
        if missing:
            raise ValueError(f"actions has no action for live agent {missing[0]!r}; give one "
                             f"for each of {live}")
        chosen = np.full(len(self.possible_agents), self._idle, np.int32)
        for agent, action in actions.items():
            if agent not in live:
                raise ValueError(f"actions[{agent!r}]: {agent!r} is not a live agent ({live})")
            chosen[self.possible_agents.index(agent)] = check_actions(
                action, field=f"actions[{agent!r}]")
        obs, self._state, reward, terminated, truncated, info = self._transition(
            self._state, jnp.asarray(chosen))
        obs, reward = np.asarray(obs), np.asarray(reward)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        index = {a: self.possible_agents.index(a) for a in live}
        observations = {a: obs[i] for a, i in index.items()}
        rewards = {a: float(reward[i]) for a, i in index.items()}
        terminations = {a: bool(terminated[i]) for a, i in index.items()}
        truncations = {a: bool(truncated[i]) for a, i in index.items()}
        infos = self._infos(self._avail(self._state), live,
                            {"sender_reward": np.asarray(info["sender_reward"])})
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos
