"""Gymnasium adapters for the JAX simulator: one env and a vector env over `jax.vmap`.

    import gymnasium, jaxmerge
    env = gymnasium.make("jaxmerge/IntentMerge-v0", sharing=True)      # IntentMergeGymEnv
    envs = gymnasium.make_vec("jaxmerge/IntentMerge-v0", num_envs=1024, sharing=False)
    envs = IntentMergeVectorEnv(num_envs=1024, sharing=False)          # the same vector env

`IntentMergeGymEnv` is a drop-in for the highway-env reference `jaxmerge/IntentMerge-highway-v0`
(`jaxmerge.reference.IntentMergeEnv`): the same constructor (`scenario=`, `sharing=`,
`render_mode=`; highway-env's `config=` has no meaning here), the same spaces, observation,
reward, termination and info keys, and the same scenario for the same `reset(seed=...)` (it
draws `Scenario.sample(self.np_random, ...)` as the reference does). Its step is
`IntentMerge.transition`, which does not auto-reset: after `terminated` or `truncated` the
caller resets, as gymnasium expects, and a `step` before that `reset` is a `RuntimeError` saying
so (gymnasium leaves such a step undefined; highway-env would drive the finished episode on,
past its 20 policy steps). Values agree with the reference to float32 rounding
(tests/test_gym_adapter.py, from the parity figures in docs/parity.md).

`IntentMergeVectorEnv` steps `num_envs` episodes of the training distribution in one jitted,
vmapped `IntentMerge.step`, whose auto-reset is gymnasium's `AutoresetMode.SAME_STEP`: an env
that terminates or truncates returns its next episode's first observation at once, the
finished episode's last observation in ``infos["final_obs"]`` (an object array, None for the
envs that go on, as `SyncVectorEnv` in SAME_STEP mode) and its totals in
``infos["final_info"]`` (``episode_return``, ``episode_length``, ``crashed``, ``merged``,
``sender_return``: AV 2's return), each with its mask (``"_final_obs"``, ``"_final_info"``);
both keys are absent when no env is done.

Inputs are checked on the host (`jaxmerge.inputs`): actions are integer meta-actions 0..4 (bools,
floats, NaN, None and strings are refused), seeds None or ints >= 0 (numpy's `SeedSequence`
takes any size), `sharing` a bool; each refusal is a one-line `ValueError` naming the input.

Inputs and outputs are numpy (float32 observations, float64 rewards, as gymnasium's vector
envs return them), so any gymnasium or Stable-Baselines3 consumer works unchanged. The jitted
functions are module-level: jit compiles each once per batch size (and dtype) per process, and
every env instance shares the compiled programs.
"""

from __future__ import annotations

import functools
import math

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from jaxmerge import render
from jaxmerge import scenario as sc
from jaxmerge.env import IntentMerge
from jaxmerge.inputs import check_actions, check_flag, check_seed
from jaxmerge.state import EnvParams

_ENV = IntentMerge()
# The merge's figures in a step's info, as `jaxmerge.reference.MERGE_INFO_KEYS` (the test
# compares the info keys with the reference's): None where the JAX env has NaN.
_MERGE_INFO_KEYS = ("front_gap", "rear_gap", "front_speed", "rear_speed", "speed_at_merge")


def observation_space() -> spaces.Box:
    """One env's observation space: (29,) float32, unbounded (the reference's)."""
    return spaces.Box(-np.inf, np.inf, shape=(sc.OBS_DIM,), dtype=np.float32)


def action_space() -> spaces.Discrete:
    """One env's action space: highway-env's five meta-actions (`scenario.ACTIONS`)."""
    return spaces.Discrete(len(sc.ACTIONS))


# ------------------------------------------------------------------------------ compiled
_transition = jax.jit(_ENV.transition)


@functools.partial(jax.jit, static_argnames="num_envs")
def _batch_reset(key, params: EnvParams, num_envs: int):
    """(obs (N, 29), states (N, ...), the key for the steps) of N training-distribution starts."""
    keys = jax.random.split(key, num_envs + 1)
    obs, state = jax.vmap(_ENV.reset, in_axes=(0, None))(keys[1:], params)
    return obs, state, keys[0]


@jax.jit
def _batch_step(key, state, actions, params: EnvParams):
    """One auto-resetting step of N envs; returns only what the vector env hands out."""
    keys = jax.random.split(key, actions.shape[0] + 1)
    obs, state, reward, terminated, truncated, info = jax.vmap(
        _ENV.step, in_axes=(0, 0, 0, None))(keys[1:], state, actions, params)
    final = {name: info[name] for name in ("final_obs", "episode_return", "episode_length",
                                           "episode_crashed", "episode_merged",
                                           "episode_sender_return")}
    return keys[0], obs, state, reward, terminated, truncated, final


# ------------------------------------------------------------------------------ one env
class IntentMergeGymEnv(gymnasium.Env):
    """The JAX simulator as one gymnasium env, without auto-reset (see the module docstring).

    Args:
        scenario: the `Scenario` run at every reset; None samples one from the training
            distribution at each reset, from the env's seeded `np_random`.
        sharing: whether sampled scenarios share the intent (ignored when `scenario` is given).
        render_mode: None or "rgb_array" (the episode so far, past positions faded:
            `jaxmerge.render`).

    A reset may also take ``options={"scenario": Scenario}`` for that episode only. `state`
    is the current `EnvState` (JAX arrays).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, scenario: sc.Scenario | None = None, sharing: bool = True,
                 render_mode: str | None = None) -> None:
        if scenario is not None and not isinstance(scenario, sc.Scenario):
            raise TypeError(f"scenario must be a jaxmerge Scenario or None, got {type(scenario)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.observation_space = observation_space()
        self.action_space = action_space()
        self.render_mode = render_mode
        self._fixed_scenario = scenario
        self._sharing = bool(check_flag(sharing, "sharing"))
        self.scenario = scenario or sc.Scenario.nominal("IDLE", sharing=self._sharing)
        self.state = None
        self._episode_over = False  # terminated or truncated: the next call must be reset()
        self._history: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        # Seeds self.np_random, from which the scenario is drawn.
        super().reset(seed=check_seed(seed, limit=None))
        options = dict(options or {})
        episode_scenario = options.pop("scenario", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; the only option is "
                             f"'scenario'")
        if episode_scenario is not None and not isinstance(episode_scenario, sc.Scenario):
            raise TypeError("options['scenario'] must be a jaxmerge Scenario")
        if episode_scenario is not None:
            self.scenario = episode_scenario
        elif self._fixed_scenario is not None:
            self.scenario = self._fixed_scenario
        else:
            self.scenario = sc.Scenario.sample(self.np_random, sharing=self._sharing)
        # Eager, not jitted: a Scenario is a host value, and its start costs milliseconds.
        obs, self.state = _ENV.reset_to(self.scenario)
        self._episode_over = False
        self._history = []
        self._record()
        s = self.scenario
        info = {"intent": s.intent, "trigger": s.trigger, "sharing": s.sharing, "policy_step": 0,
                "merged": False, "merge_step": -1, "av1_crashed": False, "av2_crashed": False}
        return np.array(obs), info

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if self._episode_over:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() "
                               "before step()")
        action = check_actions(action)
        obs, self.state, reward, terminated, truncated, info = _transition(self.state, action)
        obs, reward, terminated, truncated, info, step_count, speed = jax.device_get(
            (obs, reward, terminated, truncated, info, self.state.step_count,
             self.state.speed[0]))
        self._record()
        self._episode_over = bool(terminated or truncated)
        info = {
            "action": int(action),
            "sender_action": int(info["sender_action"]),
            "policy_step": int(step_count),
            "rewards": {name: float(value) for name, value in info["rewards"].items()},
            "sender_reward": float(info["sender_reward"]),
            "sender_rewards": {name: float(value)
                               for name, value in info["sender_rewards"].items()},
            "merged": bool(info["merged"]),
            "merge_step": int(info["merge_step"]),
            # None, not NaN, where there is no value, as the reference (nan != nan).
            **{key: None if math.isnan(info[key]) else float(info[key])
               for key in _MERGE_INFO_KEYS},
            "av1_crashed": bool(info["crashed"]),
            "av2_crashed": bool(info["av2_crashed"]),
            "speed": float(speed),
            "crashed": bool(info["crashed"]),
            "intent": self.scenario.intent,
            "trigger": self.scenario.trigger,
        }
        # np.array copies: gymnasium consumers may write into an observation.
        return np.array(obs), float(reward), bool(terminated), bool(truncated), info

    def _record(self) -> None:
        """Keep the vehicles of this policy step for `render` (only when rendering)."""
        if self.render_mode is not None:
            self._history.append(render.from_jax_state(self.state))

    def render(self):
        """(H, W, 3) uint8: the episode so far, past positions faded (`jaxmerge.render`)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: make the env with "
                                  "render_mode='rgb_array'")
            return None
        positions, headings, crashed = (np.stack(a) for a in zip(*self._history, strict=True))
        return render.episode_image(positions, headings, crashed)


# ------------------------------------------------------------------------------ vector env
class IntentMergeVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` JAX envs of the training distribution in one vmapped step (SAME_STEP
    auto-reset; see the module docstring).

    Args:
        num_envs: envs stepped together (>= 1); each batch size compiles once per process.
        sharing: whether the envs share the intent (the paper's two scenarios).

    `state` is the current batched `EnvState` (JAX arrays, leaves (num_envs, ...)).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, sharing: bool = True) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or (
                num_envs < 1):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.params = EnvParams(sharing=jnp.asarray(bool(check_flag(sharing, "sharing"))),
                                jitter=jnp.asarray(True))
        self.state = None
        self._key = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed, limit=None))  # seeds self.np_random when given
        if options:
            raise ValueError(f"the vector env takes no reset options, got {sorted(options)}")
        # The JAX key is drawn from np_random, so that a seed fixes every episode after it.
        key = jax.random.key(int(self.np_random.integers(2**31)))
        obs, self.state, self._key = _batch_reset(key, self.params, self.num_envs)
        return np.array(obs), {}

    def step(self, actions):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        actions = check_actions(actions, (self.num_envs,), "actions")
        self._key, obs, self.state, reward, terminated, truncated, final = _batch_step(
            self._key, self.state, actions, self.params)
        obs, reward, terminated, truncated, final = jax.device_get(
            (obs, reward, terminated, truncated, final))
        done = terminated | truncated
        infos = {}
        if done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = np.array(final["final_obs"][i])
            # Zero where not done, as `VectorEnv._add_info` fills the envs without the key.
            totals = {"episode_return": final["episode_return"],
                      "episode_length": final["episode_length"],
                      "crashed": final["episode_crashed"], "merged": final["episode_merged"],
                      "sender_return": final["episode_sender_return"]}
            infos = {"final_obs": final_obs, "_final_obs": done,
                     "final_info": {name: np.where(done, value, np.zeros_like(value))
                                    for name, value in totals.items()},
                     "_final_info": done}
        return (np.array(obs), np.asarray(reward, np.float64), np.array(terminated),
                np.array(truncated), infos)
