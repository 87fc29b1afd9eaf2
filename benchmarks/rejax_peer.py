"""rejax's DQN and PQN (keraJLi/rejax 0.1.3), an outside JAX Q-learning implementation, on the
intent-merge scenario: the peer that this project's learners are measured against.

Two pieces:

- `GymnaxIntentMerge`: `jaxmerge.IntentMerge` as a gymnax `Environment` (observation space
  Box(29,), action space Discrete(5); `MergeEnvParams` holds gymnax's `max_steps_in_episode`
  = 20 and the project's `EnvParams`, so the sharing scenario is a traced parameter);
- `train_rejax(algorithm, seeds, sharing, total_timesteps, num_envs, **overrides)`: every
  (seed, scenario) run in one `jax.jit(jax.vmap(algo.train))` over keys and env params, with
  rejax's defaults except what the budget fixes; returns the trained Q-network parameters
  stacked over runs and an `apply(params, obs) -> q_values` that `train.evaluation.Evaluator`
  takes. `evaluate_peer` evaluates them as `train.experiment` evaluates its own runs.

Known differences of the peer, stated rather than fixed:

- **The time limit is terminal.** rejax 0.1.3 consumes gymnax's older step API, `(obs, state,
  reward, done, info)`, which merges truncation into `done`, and its learners mask the
  bootstrap with `done`: the 20-step limit is treated as a terminal state (no bootstrap from
  the last observation), unlike this project's learners, which bootstrap through a
  truncation. gymnax 1.1 (what rejax 0.1.3 installs beside jax 0.10) returns `terminated` and
  `truncated` apart, which rejax 0.1.3 cannot unpack (`too many values to unpack`, on
  gymnax's own CartPole too); `GymnaxIntentMerge.step` returns the older 5-tuple.
- rejax's own networks and defaults: DQN a 64x64 MLP with swish, double DQN, a polyak target
  (0.99 every iteration), a 131,072-transition buffer sampled without replacement, one update
  of batch 256 per iteration of `num_envs` env steps, learning rate 3e-4, no gradient clip;
  PQN a 64x64 MLP with LayerNorm and ReLU, rollouts of 64 steps, 16 minibatches, one epoch,
  lambda 0.9. Epsilon decays 1 -> 0.05 over the first 10 % of the env steps in both.
- The run length is whole iterations: rejax rounds `total_timesteps` up to a multiple of
  `num_envs` (DQN) or `num_envs * num_steps` (PQN); `PeerRuns.env_steps_per_run` is the count
  trained.
- rejax evaluates during training (every `eval_freq` env steps, 128 episodes); here
  `eval_freq` is the whole run and the callback does nothing, so its evaluation costs nothing
  and `Evaluator` evaluates afterwards.

Needs the optional extra: `pip install -e ".[peers]"` (rejax, which brings gymnax, distrax).

    python -m benchmarks.rejax_peer --algorithm pqn --seeds 2 --total-timesteps 20000
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

try:
    import rejax
    from gymnax.environments import environment, spaces
except ImportError as error:  # the optional `peers` extra
    raise ImportError(f"benchmarks.rejax_peer needs the optional extra: "
                      f"pip install -e '.[peers]' ({error})") from error

import jaxmerge
from jaxmerge import scenario as sc
from jaxmerge.state import EnvParams, EnvState
from train.batched import stack_trees
from train.evaluation import EvalConfig, evaluate

ALGORITHMS = {"dqn": rejax.DQN, "pqn": rejax.PQN}
ACTIVATIONS = {"PQN": "LayerNorm -> relu"}  # others: the function's name (DQN: silu = swish)
GAMMA = 0.95  # the paper's discount; rejax's default is 0.99
# Fields `train_rejax` sets itself: overriding them would break the budget or the adapter.
FIXED_FIELDS = ("env", "env_params", "total_timesteps", "num_envs", "eval_freq",
                "skip_initial_evaluation")


@struct.dataclass
class MergeEnvParams(environment.EnvParams):
    """gymnax's parameters around the project's.

    Attributes:
        max_steps_in_episode: policy steps after which gymnax truncates (static: the same for
            every run, not batched by a vmap over params).
        merge: the project's `EnvParams` (leaves `sharing`, `jitter`: () bool each).
    """

    max_steps_in_episode: int = struct.field(pytree_node=False, default=sc.MAX_EPISODE_STEPS)
    merge: EnvParams = struct.field(default_factory=EnvParams)


class GymnaxIntentMerge(environment.Environment):
    """`jaxmerge.IntentMerge` behind gymnax's `Environment` (see the module docstring).

    `step_env` is the project's `transition` (one policy step, no auto-reset) and `reset_env`
    its `reset` (a start from the training distribution); gymnax's base `step` auto-resets
    and applies the time limit on `state.step_count`. `step` returns the older 5-tuple that
    rejax 0.1.3 unpacks, `done` = terminated or truncated: the time limit is terminal to rejax.
    """

    def __init__(self, env: jaxmerge.IntentMerge | None = None):
        self.env = env if env is not None else jaxmerge.IntentMerge()

    @property
    def default_params(self) -> MergeEnvParams:
        return MergeEnvParams()

    @property
    def name(self) -> str:
        return "jaxmerge/IntentMerge"

    @property
    def num_actions(self) -> int:
        return self.env.num_actions

    def action_space(self, params: MergeEnvParams | None = None) -> spaces.Discrete:
        return spaces.Discrete(self.env.num_actions)

    def observation_space(self, params: MergeEnvParams | None = None) -> spaces.Box:
        # The same space as the gymnasium adapter's (`jaxmerge.gym_adapter`).
        return spaces.Box(-jnp.inf, jnp.inf, (self.env.obs_dim,), jnp.float32)

    def reset_env(self, key: jax.Array, params: MergeEnvParams) -> tuple[jax.Array, EnvState]:
        """(obs (29,) float32, state): a training start (`IntentMerge.reset`)."""
        return self.env.reset(key, params.merge)

    def step_env(self, key: jax.Array, state: EnvState, action, params: MergeEnvParams):
        """(obs (29,), state, reward (), terminated () bool, info): one policy step.

        The transition draws no random number (the humans' jitter is drawn at reset), so the
        key is unused; the project's own `truncated` is dropped for gymnax's `is_truncated`.
        """
        del key, params
        obs, state, reward, terminated, _, info = self.env.transition(state, action)
        return obs, state, reward, terminated, info

    def is_truncated(self, state: EnvState, params: MergeEnvParams) -> jax.Array:
        return state.step_count >= params.max_steps_in_episode

    def is_terminated(self, state: EnvState, params: MergeEnvParams) -> jax.Array:
        return state.vehicles.crashed[0] | (state.vehicles.position[0, 0] > sc.TERMINAL_X)

    def step(self, key, state, action, params: MergeEnvParams | None = None):
        """(obs, state, reward, done, info), auto-reset: gymnax 0.0.x's API, which rejax 0.1.3
        unpacks; `done` = terminated | truncated (`info` keeps both apart)."""
        obs, state, reward, terminated, truncated, info = super().step(key, state, action,
                                                                       params)
        return obs, state, reward, terminated | truncated, info


@dataclasses.dataclass
class PeerRuns:
    """R trained rejax runs (seeds x scenarios), ready for `train.evaluation`.

    Attributes:
        algorithm: "dqn" or "pqn".
        runs: R dicts {"run", "seed", "sharing"}, scenario-major (as `ExperimentConfig.runs`).
        params: the Q-networks' parameters (flax), leaves (R, ...).
        apply: `(params, obs (..., 29)) -> q_values (..., 5)`, one run's params.
        env_params: the project's `EnvParams` of the runs, leaves (R,).
        config: rejax's hyperparameters as trained (JSON-ready).
        env_steps_per_run: env steps each run trained on (whole iterations).
        timing: {"compile_s": tracing, lowering and compiling the vmapped train; "train_s":
            running it, until every leaf is ready}, seconds.
    """

    algorithm: str
    runs: list[dict[str, Any]]
    params: Any
    apply: Callable[[Any, jax.Array], jax.Array]
    env_params: EnvParams
    config: dict[str, Any]
    env_steps_per_run: int
    timing: dict[str, float]


def make_algorithm(algorithm: str, total_timesteps: int, num_envs: int,
                   **overrides: Any):
    """The rejax algorithm object (a pytree of its config) on `GymnaxIntentMerge`.

    rejax's defaults for `algorithm`, except: `num_envs`, `total_timesteps`, gamma 0.95 (the
    paper's), `eval_freq` = the whole run with the initial evaluation skipped and a callback
    that does nothing (rejax's evaluation would run 128 episodes every `eval_freq` steps inside
    the training call; `train.evaluation` evaluates afterwards); then `overrides` (rejax's
    `create` keywords, e.g. `num_steps=4`, `learning_rate=1e-3`).
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown rejax algorithm {algorithm!r}; choose one of "
                         f"{sorted(ALGORITHMS)}")
    fixed = sorted(set(overrides) & set(FIXED_FIELDS))
    if fixed:
        raise ValueError(f"train_rejax sets these itself: {fixed}")
    if overrides.get("normalize_observations"):
        # `apply` sees raw observations (the Evaluator's); rejax's running statistics would
        # have to travel with the parameters.
        raise ValueError("normalize_observations is not supported: apply takes raw obs")
    config = {"gamma": GAMMA, **overrides}
    algo = ALGORITHMS[algorithm].create(
        env=GymnaxIntentMerge(), env_params=MergeEnvParams(), num_envs=num_envs,
        total_timesteps=total_timesteps, eval_freq=total_timesteps,
        skip_initial_evaluation=True, **config)
    return algo.replace(eval_callback=_no_evaluation)


def _no_evaluation(algo, train_state, key):
    """rejax's evaluation callback, doing nothing (its result is an empty pytree)."""
    return ()


def env_steps_per_run(algo) -> int:
    """Env steps one run of `algo.train` takes: whole iterations (rejax's rounding)."""
    per_iteration = algo.num_envs * getattr(algo, "num_steps", 1)
    return math.ceil(algo.eval_freq / per_iteration) * per_iteration * math.ceil(
        algo.total_timesteps / algo.eval_freq)


def algorithm_config(algo) -> dict[str, Any]:
    """The algorithm's scalar hyperparameters and its network, JSON-ready (inf as "inf")."""
    out: dict[str, Any] = {}
    for field in dataclasses.fields(algo):
        value = getattr(algo, field.name)
        if isinstance(value, jax.Array | np.ndarray | np.generic) and np.ndim(value) == 0:
            value = np.asarray(value).item()
        if isinstance(value, bool | int | float | str):
            out[field.name] = value if not isinstance(value, float) or math.isfinite(value) \
                else str(value)
    agent = algo.agent
    out["hidden_layer_sizes"] = list(agent.hidden_layer_sizes)
    # PQN's activation is rejax's `lambda x: nn.relu(nn.LayerNorm()(x))`, nameless.
    out["activation"] = ACTIVATIONS.get(type(algo).__name__,
                                        getattr(agent.activation, "__name__", "?"))
    out["network"] = type(agent).__mro__[1].__name__
    return out


def make_apply(agent) -> Callable[[Any, jax.Array], jax.Array]:
    """`(params, obs (..., obs_dim)) -> q_values (..., num_actions)` of a rejax Q-network.

    rejax's MLP flattens everything after the first axis (`x.reshape((x.shape[0], -1))`), so
    an unbatched observation (the Evaluator vmaps over episodes) would be read as 29 rows of
    one feature; the leading axes are folded into one batch axis and restored.
    """

    def apply(params, obs):
        obs = jnp.asarray(obs)
        q = agent.apply(params, obs.reshape((-1, obs.shape[-1])))
        return q.reshape((*obs.shape[:-1], q.shape[-1]))

    return apply


def runs_of(seeds: Sequence[int], sharing: Sequence[bool]) -> list[dict[str, Any]]:
    """One dict per run, scenario-major, as `train.experiment.ExperimentConfig.runs`."""
    return [{"run": i, "seed": int(seed), "sharing": bool(sh)}
            for i, (sh, seed) in enumerate((sh, s) for sh in sharing for s in seeds)]


def train_rejax(algorithm: str, seeds: Sequence[int], sharing: Sequence[bool] = (True, False),
                total_timesteps: int = 102_400, num_envs: int = 256,
                **overrides: Any) -> PeerRuns:
    """Train every (seed, scenario) run of rejax's `algorithm` in one compiled call.

    `jax.jit(jax.vmap(train))` over the runs' keys (`jax.random.key(seed)`, the same for both
    scenarios, as the project's runs) and env params (the scenario: `EnvParams.sharing`
    traced, so one program serves both scenarios). The compilation is timed apart from the
    run, which is timed to `block_until_ready`.

    Args:
        algorithm: "dqn" or "pqn" (`rejax.DQN`, `rejax.PQN`).
        seeds: training seeds.
        sharing: the scenarios, True = with intent sharing.
        total_timesteps: env steps per run (rounded up to whole iterations by rejax).
        num_envs: parallel envs per run.
        overrides: further `rejax.<Algo>.create` keywords (not those in `FIXED_FIELDS`).
    """
    algo = make_algorithm(algorithm, total_timesteps, num_envs, **overrides)
    runs = runs_of(seeds, sharing)
    if not runs:
        raise ValueError("no runs: seeds and sharing must be non-empty")
    keys = jnp.stack([jax.random.key(run["seed"]) for run in runs])
    merge_params = stack_trees([EnvParams(sharing=jnp.asarray(run["sharing"]))
                                for run in runs])
    env_params = MergeEnvParams(merge=merge_params)  # the static time limit is not batched

    def one_run(params: MergeEnvParams, key: jax.Array):
        train_state, _ = algo.replace(env_params=params).train(key)
        return train_state.q_ts.params

    start = time.perf_counter()
    compiled = jax.jit(jax.vmap(one_run)).lower(env_params, keys).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    params = jax.block_until_ready(compiled(env_params, keys))
    train_s = time.perf_counter() - start
    return PeerRuns(algorithm=algorithm, runs=runs, params=params, apply=make_apply(algo.agent),
                    env_params=merge_params, config=algorithm_config(algo),
                    env_steps_per_run=env_steps_per_run(algo),
                    timing={"compile_s": compile_s, "train_s": train_s})


def host_q_values(apply: Callable[[Any, jax.Array], jax.Array]):
    """`apply`, jitted, as a host function `(params, obs (..., 29)) -> (..., 5)` numpy array:
    what `train.evaluation.reference_episodes` calls on highway-env's observations."""
    jitted = jax.jit(apply)

    def q_values(params, obs):
        return np.asarray(jitted(params, np.asarray(obs, np.float32)))

    return q_values


def evaluate_peer(peer: PeerRuns, config: EvalConfig | None = None,
                  progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """`train.evaluation.evaluate` of the peer's runs, as `train.experiment` evaluates its
    own: (a) nominal and (b) jittered starts in the JAX env through
    `Evaluator(env, peer.apply, config)`, (c) the nominal episodes in highway-env through
    `reference_episodes` with the peer's own network (`host_q_values`: rejax's DQN network
    is not the project's `QNetwork` layout, which `numpy_q_values` reads). Returns `eval.json`'s
    dict; its "timing" gains "eval_s" (all three, the Evaluator's compilation included); `config`
    defaults to `EvalConfig()`."""
    config = EvalConfig() if config is None else config
    start = time.perf_counter()
    evaluation = evaluate(jaxmerge.IntentMerge(), peer.apply, peer.params, peer.env_params,
                          peer.runs, config, progress=progress,
                          reference_q_values=host_q_values(peer.apply))
    evaluation["timing"]["eval_s"] = time.perf_counter() - start
    return evaluation


def main(argv: list[str] | None = None) -> None:
    from train.experiment import format_summary

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="pqn")
    parser.add_argument("--seeds", type=int, default=2, help="seeds 0..N-1 per scenario")
    parser.add_argument("--total-timesteps", type=int, default=102_400)
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--eval-starts", type=int, default=EvalConfig.num_starts)
    parser.add_argument("--no-reference", action="store_true")
    args = parser.parse_args(argv)
    peer = train_rejax(args.algorithm, range(args.seeds), (True, False), args.total_timesteps,
                       args.num_envs)
    print(f"rejax {args.algorithm.upper()}: {len(peer.runs)} runs x {peer.env_steps_per_run:,} "
          f"env steps; compile {peer.timing['compile_s']:.1f} s, train "
          f"{peer.timing['train_s']:.1f} s", flush=True)
    evaluation = evaluate_peer(peer, EvalConfig(num_starts=args.eval_starts,
                                                reference=not args.no_reference),
                               progress=lambda line: print(line, flush=True))
    print(format_summary(evaluation))


if __name__ == "__main__":
    main()
