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

Action values are not checked inside `step`: under jit they are traced, without values, and
an id outside 0..4 matches no meta-action (the vehicle drives as with IDLE). `check_actions`
checks a dict of them on the host (`jaxmerge.inputs.check_actions` per agent: integer
meta-actions 0..4, any batch shape); `step` itself checks what tracing sees: one entry per
agent, of an integer dtype (a float would be truncated). Each refusal is a one-line
`ValueError`, as for an unknown layout name or a `sharing` that is not a bool.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import EnvState, MultiAgentMerge
from jaxmerge.inputs import check_actions as check_action_array
from jaxmerge.inputs import check_flag
from jaxmerge.layout import Layout, layout_named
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
    """JaxMARL-style multi-agent env over a layout (module docstring).

    Args:
        layout: a `Layout` or the name of one in `LAYOUTS` (one-line ValueError otherwise).
        sharing, jitter: bools (a traced bool too: one program for both scenarios).
    """

    def __init__(self, layout: Layout | str = "two_by_two", sharing: bool = True,
                 jitter: bool = True):
        self.env = MultiAgentMerge(layout_named(layout))
        self.params = EnvParams(sharing=jnp.asarray(check_flag(sharing, "sharing")),
                                jitter=jnp.asarray(check_flag(jitter, "jitter")))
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

    def reset(self, key) -> tuple[dict, EnvState]:
        obs, state = self.env.reset(key, self.params)
        return self._named(obs), state

    def check_actions(self, actions: dict) -> dict:
        """`actions` (one int32 array per agent, of one common shape: () or a batch's) checked
        on the host, for `step`, which cannot check traced values; a one-line ValueError naming
        the agent, the value and the rule otherwise."""
        self._check_agents(actions)
        shape = np.shape(actions[self.agents[0]])
        return {a: check_action_array(actions[a], shape, f"actions[{a!r}]")
                for a in self.agents}

    def _check_agents(self, actions) -> None:
        """A dict of one integer entry per agent (what tracing sees: its keys, the dtypes)."""
        if not isinstance(actions, dict) or set(actions) != set(self.agents):
            got = sorted(actions) if isinstance(actions, dict) else type(actions).__name__
            raise ValueError(f"actions must be a dict with one action per agent {self.agents}, "
                             f"got {got}")
        for agent in self.agents:
            try:
                dtype = jnp.asarray(actions[agent]).dtype
            except TypeError:  # None, a string
                dtype = None
            if dtype is None or not jnp.issubdtype(dtype, jnp.integer):
                raise ValueError(f"actions[{agent!r}] must be integer meta-actions 0..4, got "
                                 f"{'no number' if dtype is None else dtype}")

    def step_env(self, key, state: EnvState, actions: dict):
        """One policy step without reset: (obs, state, rewards, dones, infos).

        `actions`: {agent: int meta-action 0..4}, unchecked (`check_actions`, module
        docstring)."""
        del key  # the step is deterministic
        self._check_agents(actions)
        stacked = jnp.stack([jnp.asarray(actions[a], jnp.int32) for a in self.agents])
        obs, state, reward, terminated, truncated, info = self.env.transition(state, stacked)
        dones = self._named(terminated | truncated)
        dones["__all__"] = info["episode_terminated"] | info["episode_truncated"]
        return self._named(obs), state, self._named(reward), dones, info

    def step(self, key, state: EnvState, actions: dict):
        """`step_env`, then a new episode where ``dones["__all__"]`` (JaxMARL's auto-reset).
        Jittable and vmappable; `actions` are unchecked (`check_actions`)."""
        key, reset_key = jax.random.split(key)
        obs, next_state, rewards, dones, infos = self.step_env(key, state, actions)
        reset_obs, reset_state = self.reset(reset_key)
        done = dones["__all__"]
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_state, next_state)
        obs = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_obs, obs)
        return obs, state, rewards, dones, infos

    def get_avail_actions(self, state: EnvState) -> dict:
        """{agent: (5,) bool}: highway-env's `get_available_actions` per receiver."""
        return self._named(self.env.avail_actions(state))
