"""JaxMARL's IPPO (FLAIROx/JaxMARL, `baselines/IPPO/ippo_ff_mpe.py`), an outside multi-agent
JAX learner, on the layouts' receivers: the peer that `train.agents.mapqn` is measured against.

The upstream training function is used as upstream wrote it: `make_train` is loaded,
unmodified, from a JaxMARL checkout given by path (`--jaxmarl-repo`; the file's git blob and
the checkout's commit are recorded, and a checkout with local changes to it is refused),
and its hyperparameters are read from the checkout's `baselines/IPPO/config/ippo_ff_mpe.yaml`.
IPPO there is feed-forward PPO with one actor-critic shared by all agents (parameter
sharing): each agent's observation is one row of the batch, with no agent id.

Four pieces here:

- `JaxMARLMerge`: `jaxmerge.jaxmarl_env.MergeMARL` (a layout's receivers) as a
  `jaxmarl.environments.MultiAgentEnv` subclass, so that JaxMARL's own `step` (auto-reset)
  and `LogWrapper` (here `MPELogWrapper`, which the upstream script wraps every env in) run
  on it. Observations are flattened to (V * F,) = (50,): the upstream network is initialised
  on `observation_space(agent).shape` and applied to `batchify`'s flattened rows, so a
  (V, F) space would give it the wrong input width. `info` carries nothing of the env's own:
  the upstream loop reshapes every info leaf to (NUM_ACTORS,), which only per-agent leaves
  survive; the `LogWrapper`'s episode returns are its only metrics.
- `train_ippo(repo, layout, seeds, sharing, total_timesteps, **overrides)`: every (seed,
  scenario) run in one `jax.jit(jax.vmap(...))` of upstream's `train`. The scenario is a
  traced parameter: upstream's `make_train(config)` calls `jaxmarl.make(ENV_NAME,
  **ENV_KWARGS)`; the loaded module's `jaxmarl` name is bound to a shim whose `make` builds
  `JaxMARLMerge` for the ``"jaxmerge/<layout>"`` ids (anything else goes to `jaxmarl.make`),
  and `make_train` is called inside the vmapped function with ENV_KWARGS["sharing"] a traced
  bool. The module's `orthogonal` (flax's initialiser) is bound to `sequential_orthogonal`,
  the same initialiser drawn one run at a time, because jax 0.10.2's batched CPU QR
  deadlocks a 2-thread pool (its docstring). Those two rebound globals are the only
  interventions; no line of the file is changed. Upstream's `wandb.log` callback runs, under
  `wandb.init(mode="disabled")` (the yaml's WANDB_MODE, as upstream's `main` calls it).
- `IPPOPolicy` and `evaluate_peer`: the trained actors' greedy policy (argmax of the policy
  logits over the available actions) behind the interface `train.agents.mapqn.evaluate`
  reads (`env`, `num_agents`, `greedy_policy`, `config.layout`), so the project's own
  `evaluate_runs` (nominal and jittered starts of every senders' case) and
  `train.layout_results.layout_rows` (the CIs over seeds, `train.stats`) score the peer
  exactly as they score `mapqn`. `IPPOPolicy(..., sample_seed=0)` samples the policy
  instead (`--sampled`).
- Diagnostics and the report: `constant_policies` (one action everywhere, through the same
  evaluator) and `collapsed_runs` (how many runs' greedy returns equal such a policy's, case
  by case); `markdown` (RESULTS.md's tables from the JSON, `--markdown`).

Known differences of the peer, stated rather than fixed:

- **Hyperparameters** are upstream's MPE ones (ippo_ff_mpe.yaml: 16 envs x 128-step
  rollouts, 4 epochs of 4 minibatches, Adam 2.5e-4 annealed linearly, clip 0.2, entropy
  0.01, value coefficient 0.5, gradient norm 0.5, GAE lambda 0.95, a 64x64 tanh actor and a
  separate 64x64 tanh critic), except: ENV_NAME/ENV_KWARGS (the layout and scenario),
  TOTAL_TIMESTEPS (the `mapqn` preset's env steps per run, 153,600: 75 updates of 16 x 128)
  and GAMMA (the preset's 0.95, the paper's discount, for upstream's 0.99). Nothing was
  tuned, as the `mapqn` preset was not.
- **No action masks in training.** ippo_ff_mpe samples from all 5 actions; highway-env
  applies an unavailable action anyway (it does nothing, or clips the speed), so it only
  wastes a step. The evaluation masks (as `mapqn`'s does): argmax over available actions.
- **Truncation is terminal.** Upstream's GAE stops the bootstrap on `done`, and the 20-step
  limit is in `done` (JaxMARL's API has no separate truncation flag); `mapqn` bootstraps
  through a truncation.
- **Inactive receivers keep acting.** A receiver past x = 370 m is `done` at every step until
  the episode ends (JaxMARL's `dones[agent]`), and upstream keeps sampling its actions and
  training on those rows (their `done` cuts them off from the active steps' returns).
  `mapqn` drives it IDLE and drops its rows from the loss. The evaluation is the same for
  both: inactive receivers IDLE.
- **No agent id** (upstream's IPPO feeds the bare observation); `mapqn` appends a one-hot of
  the receiver's index. A receiver's own row holds its absolute position, so receivers are
  told apart by what they see.
- **Rewards** are per receiver (what IPPO learns from); `MPELogWrapper`'s logged returns are
  multiplied by the number of agents, which touches only the logged metric.

Needs an environment beside the project's (jaxmarl 0.2.0 downgrades gymnasium 1.4 to 1.3):

    python -m venv /work/peer-venv
    /work/peer-venv/bin/pip install -e ".[ippo-peer]"
    git clone https://github.com/FLAIROx/JaxMARL /path/to/JaxMARL
    /work/peer-venv/bin/python -m benchmarks.ippo_peer --jaxmarl-repo /path/to/JaxMARL \\
        --layouts two_by_two --seeds 20
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import importlib.util
import json
import os
import re
import subprocess
import threading
import time
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

try:
    import jaxmarl
    from jaxmarl.environments import spaces as jaxmarl_spaces
    from jaxmarl.environments.multi_agent_env import MultiAgentEnv
except ImportError as error:  # the optional `ippo-peer` extra
    raise ImportError(f"benchmarks.ippo_peer needs the optional extra, in its own venv: "
                      f"pip install -e '.[ippo-peer]' ({error})") from error

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.jaxmarl_env import MergeMARL
from jaxmerge.layout import LAYOUTS
from jaxmerge.state import EnvParams
from train.agents.mapqn.evaluate import evaluate_runs
from train.agents.mapqn.losses import greedy_actions
from train.batched import stack_trees
from train.episodes import EVAL_SEED

UPSTREAM_SCRIPT = Path("baselines/IPPO/ippo_ff_mpe.py")
UPSTREAM_CONFIG = Path("baselines/IPPO/config/ippo_ff_mpe.yaml")
ENV_PREFIX = "jaxmerge/"
# Config keys `train_ippo` sets itself (the env, the budget); others may be overridden.
FIXED_KEYS = ("ENV_NAME", "ENV_KWARGS", "TOTAL_TIMESTEPS")
OUR_RESULTS = Path("train/results/layouts")


# ---------------------------------------------------------------------------- the env


class JaxMARLMerge(MultiAgentEnv):
    """A layout's receivers as a JaxMARL `MultiAgentEnv` (module docstring).

    `reset(key)` and `step_env(key, state, actions)` are `MergeMARL`'s with flattened
    observations and an empty `info`; JaxMARL's inherited `step` auto-resets on
    ``dones["__all__"]``. `sharing` may be a traced bool (one program for both scenarios).
    """

    def __init__(self, layout: str = "two_by_two", sharing=True, jitter: bool = True):
        self.marl = MergeMARL(layout, sharing=sharing, jitter=jitter)
        super().__init__(num_agents=self.marl.num_agents)
        self.layout = layout
        self.agents = list(self.marl.agents)
        self.obs_dim = int(np.prod(self.marl.env.obs_shape))
        self.observation_spaces = {a: jaxmarl_spaces.Box(-jnp.inf, jnp.inf, (self.obs_dim,))
                                   for a in self.agents}
        self.action_spaces = {a: jaxmarl_spaces.Discrete(len(sc.ACTIONS)) for a in self.agents}

    @property
    def name(self) -> str:
        return f"{ENV_PREFIX}{self.layout}"

    @property
    def agent_classes(self) -> dict:
        return {"receiver": list(self.agents)}

    def _flat(self, obs: dict) -> dict:
        return {a: o.reshape(self.obs_dim) for a, o in obs.items()}

    def reset(self, key):
        """({agent: (V * F,) float32}, `EnvState`): a training start."""
        obs, state = self.marl.reset(key)
        return self._flat(obs), state

    def get_obs(self, state) -> dict:
        return self._flat(dict(zip(self.agents, self.marl.env.observe(state), strict=True)))

    def step_env(self, key, state, actions: dict):
        """(obs, state, rewards, dones, {}): one policy step, no reset; dones[agent] is the
        receiver's terminated or truncated flag, dones["__all__"] the episode's end."""
        obs, state, rewards, dones, _ = self.marl.step_env(key, state, actions)
        return self._flat(obs), state, rewards, dones, {}

    def get_avail_actions(self, state) -> dict:
        return self.marl.get_avail_actions(state)


def make_env(env_id: str, **kwargs):
    """`jaxmarl.make` that also knows ``"jaxmerge/<layout>"`` (kwargs: `JaxMARLMerge`'s)."""
    if env_id.startswith(ENV_PREFIX):
        return JaxMARLMerge(env_id[len(ENV_PREFIX):], **kwargs)
    return jaxmarl.make(env_id, **kwargs)


# ---------------------------------------------------------------------------- upstream


def _git(repo: Path, *args: str) -> str | None:
    try:
        return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True,
                              text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def upstream_source(repo: Path) -> dict[str, Any]:
    """Where the upstream script came from: the checkout's commit, the script's git blob
    hash and whether the checkout changes it (None outside a git checkout)."""
    repo = Path(repo)
    script = repo / UPSTREAM_SCRIPT
    if not script.is_file():
        raise FileNotFoundError(f"{script} not found: --jaxmarl-repo must be a JaxMARL "
                                f"checkout (github.com/FLAIROx/JaxMARL)")
    changed = _git(repo, "status", "--porcelain", "--", str(UPSTREAM_SCRIPT),
                   str(UPSTREAM_CONFIG))
    return {"repo": str(repo.resolve()), "script": str(UPSTREAM_SCRIPT),
            "config": str(UPSTREAM_CONFIG), "commit": _git(repo, "rev-parse", "HEAD"),
            "script_blob": _git(repo, "hash-object", str(UPSTREAM_SCRIPT)),
            "modified": None if changed is None else bool(changed),
            "jaxmarl_version": getattr(jaxmarl, "__version__", None)}


def sequential_orthogonal(*args, **kwargs):
    """flax's `orthogonal(*args, **kwargs)` initialiser, drawn one run at a time under vmap.

    jax 0.10.2's CPU LAPACK kernels split a batched call over XLA's intra-op thread pool
    (`ParallelBatchMap`) and block until it is done. Upstream's initialiser runs a QR per
    layer, which the vmap over runs batches; when every thread of the pool (2 on the
    project's 2-core machine) is inside such a wait, no thread is left to do the work and
    the program deadlocks at 0 % CPU. Native stacks of the hung process (gdb): both
    `tf_XLAEigen` threads in `OrthogonalQr` -> `ParallelBatchMap` -> `BlockingCounter::Wait`.
    It is a race: with flax's initialiser `train_ippo` hung in all 9 tries on the project's
    machine (2 runs at a 64-step budget; 3 of them with
    `XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`, which did not help), while similar test
    programs finished.
    A `custom_vmap` whose batching rule is a `lax.map` over the batch keeps each QR
    unbatched. The values are the initialiser's own: each run's matrices are what flax
    draws from that run's key (bitwise, tests/test_ippo_peer.py).
    """
    from flax.linen import initializers

    base = initializers.orthogonal(*args, **kwargs)

    def init(key, shape, dtype=None):
        dtype = jnp.float32 if dtype is None else dtype

        @jax.custom_batching.custom_vmap
        def draw(key):
            return base(key, shape, dtype)

        @draw.def_vmap
        def _one_at_a_time(axis_size, in_batched, key):
            return jax.lax.map(draw, key), True

        return draw(key)

    return init


def load_upstream(repo: Path, allow_modified: bool = False) -> types.ModuleType:
    """The upstream IPPO module, executed from the checkout, with two of its globals
    rebound: `jaxmarl` to a shim whose `make` is `make_env` (the layouts as JaxMARL envs),
    `orthogonal` to `sequential_orthogonal` (the same initialiser, without the deadlock)."""
    source = upstream_source(repo)
    if source["modified"] and not allow_modified:
        raise RuntimeError(f"{UPSTREAM_SCRIPT} or its config has local changes in {repo}; "
                           "the peer runs upstream's file unmodified (allow_modified=True "
                           "to run it anyway)")
    spec = importlib.util.spec_from_file_location("jaxmarl_baselines_ippo_ff_mpe",
                                                  Path(repo) / UPSTREAM_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.jaxmarl = types.SimpleNamespace(make=make_env, __version__=jaxmarl.__version__)
    module.orthogonal = sequential_orthogonal
    return module


def upstream_config(repo: Path) -> dict[str, Any]:
    """The checkout's ippo_ff_mpe.yaml as a dict (OmegaConf, as upstream's hydra reads it)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(Path(repo) / UPSTREAM_CONFIG))


def mapqn_budget(layout: str) -> dict[str, float]:
    """The `mapqn` preset's env steps per run and gamma (the budget the peer gets)."""
    from train import agents

    config = agents.preset("mapqn").replace(layout=layout)
    return {"env_steps": config.n_envs * config.rollout_steps * config.num_iterations,
            "gamma": config.gamma}


def peer_config(repo: Path, layout: str, total_timesteps: int, gamma: float,
                **overrides: Any) -> dict[str, Any]:
    """Upstream's yaml with the layout, the budget, gamma and `overrides` (upper-case keys,
    not `FIXED_KEYS`); NUM_SEEDS and SEED are upstream's `main`'s, unused here."""
    fixed = sorted(set(overrides) & set(FIXED_KEYS))
    if fixed:
        raise ValueError(f"train_ippo sets these itself: {fixed}")
    config = upstream_config(repo)
    unknown = sorted(set(overrides) - set(config))
    if unknown:
        raise ValueError(f"not keys of {UPSTREAM_CONFIG}: {unknown}")
    config.update({"ENV_NAME": f"{ENV_PREFIX}{layout}", "ENV_KWARGS": {},
                   "TOTAL_TIMESTEPS": int(total_timesteps), "GAMMA": float(gamma),
                   **overrides})
    if total_timesteps % (config["NUM_ENVS"] * config["NUM_STEPS"]):
        raise ValueError(f"TOTAL_TIMESTEPS {total_timesteps} is not whole updates of "
                         f"NUM_ENVS x NUM_STEPS = {config['NUM_ENVS'] * config['NUM_STEPS']}")
    return config


# ---------------------------------------------------------------------------- training


@dataclasses.dataclass
class PeerRuns:
    """R trained IPPO runs (seeds x scenarios) of one layout.

    Attributes:
        layout: the `LAYOUTS` name.
        runs: R dicts {"run", "seed", "sharing"}, scenario-major (as the project's runs).
        params: the actor-critic's parameters (flax), leaves (R, ...).
        metrics: upstream's per-update metrics, leaves (R, NUM_UPDATES).
        env_params: the project's `EnvParams` of the runs, leaves (R,).
        config: upstream's config as trained (make_train's derived counts included).
        network: upstream's `ActorCritic` module (for `IPPOPolicy`).
        env_steps_per_run: NUM_UPDATES x NUM_STEPS x NUM_ENVS.
        timing: {"compile_s", "train_s", "train_s_per_run"} seconds, and the 1-minute load
            average sampled every 5 s while compiling and training ("load_1min": [before,
            mean during, max during, after]).
    """

    layout: str
    runs: list[dict[str, Any]]
    params: Any
    metrics: dict[str, np.ndarray]
    env_params: EnvParams
    config: dict[str, Any]
    network: Any
    env_steps_per_run: int
    timing: dict[str, Any]


def runs_of(seeds: Sequence[int], sharing: Sequence[bool]) -> list[dict[str, Any]]:
    """One dict per run, scenario-major, as `train.experiment.ExperimentConfig.runs`."""
    return [{"run": i, "seed": int(seed), "sharing": bool(sh)}
            for i, (sh, seed) in enumerate((sh, s) for sh in sharing for s in seeds)]


class LoadSampler:
    """The 1-minute load average every `every` seconds in a thread (a context manager):
    `summary()` = [before, mean during, max during, after]."""

    def __init__(self, every: float = 5.0):
        self.every, self.samples, self._stop = every, [], threading.Event()

    def __enter__(self):
        self.before = os.getloadavg()[0]
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self):
        while not self._stop.wait(self.every):
            self.samples.append(os.getloadavg()[0])

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.after = os.getloadavg()[0]

    def summary(self) -> list[float]:
        during = self.samples or [self.after]
        return [round(self.before, 2), round(float(np.mean(during)), 2),
                round(float(np.max(during)), 2), round(self.after, 2)]


def train_ippo(repo: Path, layout: str, seeds: Sequence[int],
               sharing: Sequence[bool] = (True, False), total_timesteps: int | None = None,
               gamma: float | None = None, allow_modified: bool = False,
               **overrides: Any) -> PeerRuns:
    """Train every (seed, scenario) run of upstream's IPPO on `layout` in one compiled call.

    `jax.jit(jax.vmap(run))` over the runs' keys (`jax.random.PRNGKey(seed)`, as upstream's
    `main` makes them; the same for both scenarios) and their scenario (a traced bool in
    ENV_KWARGS). The compilation is timed apart from the run, which is timed to
    `block_until_ready`. `total_timesteps` and `gamma` default to the `mapqn` preset's.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; choose one of {sorted(LAYOUTS)}")
    budget = mapqn_budget(layout)
    total_timesteps = budget["env_steps"] if total_timesteps is None else total_timesteps
    gamma = budget["gamma"] if gamma is None else gamma
    config = peer_config(repo, layout, total_timesteps, gamma, **overrides)
    module = load_upstream(repo, allow_modified)
    import wandb

    wandb.init(mode=config.get("WANDB_MODE", "disabled"))  # as upstream's main, before train
    runs = runs_of(seeds, sharing)
    if not runs:
        raise ValueError("no runs: seeds and sharing must be non-empty")
    keys = jnp.stack([jax.random.PRNGKey(run["seed"]) for run in runs])
    sharing_flags = jnp.asarray([run["sharing"] for run in runs])

    def one_run(key, sharing_flag):
        run_config = copy.deepcopy(config)
        run_config["ENV_KWARGS"] = {"sharing": sharing_flag}
        out = module.make_train(run_config)(key)
        train_state = out["runner_state"][0]
        return train_state.params, out["metrics"]

    with LoadSampler() as load:
        start = time.perf_counter()
        compiled = jax.jit(jax.vmap(one_run)).lower(keys, sharing_flags).compile()
        compile_s = time.perf_counter() - start
        start = time.perf_counter()
        params, metrics = jax.block_until_ready(compiled(keys, sharing_flags))
        train_s = time.perf_counter() - start
    wandb.finish()
    derived = dict(config)
    module.make_train(derived)  # fills NUM_ACTORS, NUM_UPDATES, MINIBATCH_SIZE as trained
    derived["ENV_KWARGS"] = {"sharing": "per run"}
    env_steps = derived["NUM_UPDATES"] * derived["NUM_STEPS"] * derived["NUM_ENVS"]
    network = module.ActorCritic(len(sc.ACTIONS), activation=config["ACTIVATION"])
    env_params = stack_trees([EnvParams(sharing=jnp.asarray(run["sharing"])) for run in runs])
    return PeerRuns(layout=layout, runs=runs, params=params,
                    metrics={k: np.asarray(v) for k, v in metrics.items()},
                    env_params=env_params, config=derived, network=network,
                    env_steps_per_run=int(env_steps),
                    timing={"compile_s": compile_s, "train_s": train_s,
                            "train_s_per_run": train_s / len(runs),
                            "load_1min": load.summary(),
                            "load_1min_fields": ["before", "mean during", "max during",
                                                 "after"]})


# ---------------------------------------------------------------------------- evaluation


class IPPOPolicy:
    """The trained actors behind `train.agents.mapqn.evaluate`'s trainer interface: `env`
    (`MultiAgentMerge` of the layout), `num_agents`, `config.layout` and
    `greedy_policy(params, obs (..., K, V, F), avail (..., K, 5))`: the argmax of upstream's
    policy logits over the available actions (upstream's MPE policy has no mask).

    With `sample_seed`, `greedy_policy` instead samples the policy (over the available
    actions, renormalised): what PPO trains and its logged returns measure. The evaluator
    passes no key, so the key is `fold_in(PRNGKey(sample_seed), the sum of the observation's
    bits)`: a pure function of the episode's start, the same for every run that sees the same
    observation. So the same observation gives the same draw: without sharing, the nominal
    starts of a layout's cases look alike until the senders act, and their sampled episodes
    share their draws. Read a sampled policy on the jittered starts (each its own jitter).
    """

    def __init__(self, layout: str, network, sample_seed: int | None = None):
        self.env = MultiAgentMerge(LAYOUTS[layout])
        self.num_agents = self.env.num_agents
        self.network = network
        self.sample_seed = sample_seed
        self.config = types.SimpleNamespace(layout=layout)

    def logits(self, params, obs: jax.Array) -> jax.Array:
        """(..., K, 5) upstream's policy logits on flattened observations (..., K, V * F)."""
        flat = obs.reshape(*obs.shape[:-2], -1).astype(jnp.float32)
        pi, _ = self.network.apply(params, flat)
        return pi.logits

    def greedy_policy(self, params, obs: jax.Array, avail: jax.Array) -> jax.Array:
        logits = self.logits(params, obs)
        if self.sample_seed is None:
            return greedy_actions(logits, avail)
        bits = jax.lax.bitcast_convert_type(obs.astype(jnp.float32), jnp.uint32)
        key = jax.random.fold_in(jax.random.PRNGKey(self.sample_seed),
                                 jnp.sum(bits, dtype=jnp.uint32))
        return jax.random.categorical(key, jnp.where(avail, logits, -jnp.inf)).astype(jnp.int32)


class ConstantLogits:
    """A network whose policy has the same logits (its params, (5,)) in every state."""

    def apply(self, logits, x):
        import distrax

        logits = jnp.broadcast_to(logits, (*x.shape[:-1], logits.shape[-1]))
        return distrax.Categorical(logits=logits), jnp.zeros(x.shape[:-1])


def evaluate_peer(peer: PeerRuns, num_starts: int = 100, seed: int = EVAL_SEED,
                  sample_seed: int | None = None) -> dict[str, Any]:
    """`train.agents.mapqn.evaluate.evaluate_runs` of the peer's runs (eval.json's dict),
    with "timing": {"eval_s"} (its compilation included); greedy, or sampled with
    `sample_seed` (`IPPOPolicy`)."""
    start = time.perf_counter()
    evaluation = evaluate_runs(IPPOPolicy(peer.layout, peer.network, sample_seed),
                               peer.params, peer.env_params, peer.runs, num_starts, seed)
    evaluation["timing"] = {"eval_s": time.perf_counter() - start}
    return evaluation


def constant_policies(layout: str, num_starts: int = 100, seed: int = EVAL_SEED
                      ) -> dict[str, Any]:
    """Each action in every state, through the same evaluator and masks (where the action is
    unavailable the masked argmax takes the first available one): what a greedy policy
    that has collapsed onto one action scores. Per action, the `summarise` figures of the
    nominal and jittered starts and the nominal return per case."""
    policy = IPPOPolicy(layout, ConstantLogits())
    runs = [{"run": a, "seed": 0, "sharing": True} for a in range(len(sc.ACTIONS))]
    env_params = stack_trees([EnvParams(sharing=jnp.asarray(True)) for _ in runs])
    evaluation = evaluate_runs(policy, jnp.eye(len(sc.ACTIONS)), env_params, runs,
                               num_starts, seed)
    return {name: {**{kind: evaluation["runs"][a][kind]
                      for kind in ("nominal", "jittered") if kind in evaluation["runs"][a]},
                   "nominal_return_per_case": evaluation["per_run_case"]["nominal"]["return"][a]}
            for a, name in enumerate(sc.ACTIONS)}


def collapsed_runs(evaluation: dict[str, Any], constants: dict[str, Any],
                   atol: float = 1e-6) -> dict[str, int]:
    """How many runs' greedy nominal returns equal, case by case, a constant policy's."""
    returns = np.asarray(evaluation["per_run_case"]["nominal"]["return"])
    return {name: int(np.sum(np.all(np.abs(returns - np.asarray(
        c["nominal_return_per_case"])) <= atol, axis=1))) for name, c in constants.items()}


def save_params(peer: PeerRuns, path: Path) -> None:
    """The runs' parameters (leaves (R, ...)) as an .npz, keys the flax paths."""
    leaves = jax.tree_util.tree_leaves_with_path(peer.params)
    np.savez(path, **{jax.tree_util.keystr(k): np.asarray(v) for k, v in leaves},
             runs=json.dumps(peer.runs))


def layout_figures(evaluation: dict[str, Any]) -> dict[str, Any]:
    """`train.layout_results.layout_rows`' mean row over all cases and its per sender-intent
    groups (CIs over seeds, `train.stats`)."""
    from train.layout_results import layout_rows

    _, groups, mean = layout_rows(evaluation, LAYOUTS[evaluation["layout"]].cases)
    return {"aggregate": mean, "groups": groups}


def ours(layout: str, root: Path = OUR_RESULTS) -> dict[str, Any] | None:
    """This project's `mapqn` figures on the layout (train/results/layouts/<layout>/
    summary.json's aggregate, learner and timing), None where it was not run."""
    path = Path(root) / layout / "summary.json"
    if not path.is_file():
        return None
    summary = json.loads(path.read_text())
    return {"source": str(path), "aggregate": summary["aggregate"],
            "learner": summary["learner"], "timing": summary["timing"],
            "seeds": summary["seeds"], "num_starts": summary["num_starts"]}


def learning_curve(peer: PeerRuns) -> dict[str, list]:
    """Upstream's logged return per update (the LogWrapper's, x num agents as MPELogWrapper
    logs it), mean over each scenario's runs."""
    returns = peer.metrics["returned_episode_returns"]
    sharing = np.array([run["sharing"] for run in peer.runs])
    return {("sharing" if on else "no_sharing"): returns[sharing == on].mean(axis=0).round(4)
            .tolist() for on in (True, False) if np.any(sharing == on)}


def _json_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray | jax.Array):
        return _json_ready(np.asarray(value).tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float):
        return round(value, 6) if np.isfinite(value) else str(value)
    return value


def dumps(record: dict[str, Any]) -> str:
    """JSON text, indented, with every list of numbers on one line (the per run and case
    figures stay readable)."""
    text = json.dumps(_json_ready(record), indent=1)
    numbers = re.compile(r"\[(?:\s*-?[\d.eE+-]+,)*\s*-?[\d.eE+-]+\s*\]")
    return numbers.sub(lambda m: "[" + " ".join(m.group(0)[1:-1].split()) + "]", text) + "\n"


def layout_record(peer: PeerRuns, evaluation: dict[str, Any]) -> dict[str, Any]:
    """The JSON record of one layout: settings, timing, the peer's figures beside ours."""
    return {"layout": peer.layout, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "cpu_count": os.cpu_count(), "runs": len(peer.runs),
            "seeds": sorted({run["seed"] for run in peer.runs}),
            "env_steps_per_run": peer.env_steps_per_run, "config": peer.config,
            "timing": {**peer.timing, **evaluation["timing"]},
            "num_starts": evaluation["num_starts"], "eval_seed": evaluation["seed"],
            "peer": layout_figures(evaluation), "ours": ours(peer.layout),
            "per_run": evaluation["runs"], "cases": evaluation["cases"],
            "per_run_case": evaluation["per_run_case"],
            "learning_curve": learning_curve(peer)}


def format_row(name: str, a: dict[str, Any]) -> str:
    """One line of the sharing comparison from a `layout_rows` aggregate."""
    return (f"  {name:<6} with {a['sharing_reward_mean']:.3f} [{a['sharing_reward_ci_low']:.3f},"
            f" {a['sharing_reward_ci_high']:.3f}]  without {a['no_sharing_reward_mean']:.3f} "
            f"[{a['no_sharing_reward_ci_low']:.3f}, {a['no_sharing_reward_ci_high']:.3f}]  "
            f"effect {a['effect_reward_diff']:+.3f} [{a['effect_reward_diff_ci_low']:+.3f}, "
            f"{a['effect_reward_diff_ci_high']:+.3f}]  receiver crash % "
            f"{a['sharing_receiver_crash_pct']:.1f} / {a['no_sharing_receiver_crash_pct']:.1f}"
            f"  merged % {a['sharing_merge_pct']:.1f} / {a['no_sharing_merge_pct']:.1f}")


def _ci(a: dict[str, Any], key: str, fmt: str = ".3f") -> str:
    """"mean [low, high]" of a `layout_rows` figure (key without the suffixes)."""
    return f"{a[key]:{fmt}} [{a[key + '_ci_low']:{fmt}}, {a[key + '_ci_high']:{fmt}}]"


MARKDOWN_HEAD = ("| layout | learner | seeds per scenario | return per receiver with sharing "
                 "[95% CI] | without [95% CI] | **sharing effect** [95% CI] | receiver crash % "
                 "with / without | merged % with / without | jittered return with / without "
                 "| training per run (compile apart) | compile | load (1 min) during |")


def markdown_row(layout: str, learner: str, a: dict[str, Any], seeds: int, timing: str) -> str:
    """One row of `markdown`'s table from a `layout_rows` aggregate; `timing` fills the last
    three cells."""
    with_ = f"{a['sharing_reward_mean']:.3f} [{a['sharing_reward_ci_low']:.3f}, " \
            f"{a['sharing_reward_ci_high']:.3f}]"
    without = f"{a['no_sharing_reward_mean']:.3f} [{a['no_sharing_reward_ci_low']:.3f}, " \
              f"{a['no_sharing_reward_ci_high']:.3f}]"
    return (f"| {layout} | {learner} | {seeds} | {with_} | {without} | "
            f"**{_ci(a, 'effect_reward_diff', '+.3f')}** | "
            f"{a['sharing_receiver_crash_pct']:.1f} / {a['no_sharing_receiver_crash_pct']:.1f} | "
            f"{a['sharing_merge_pct']:.1f} / {a['no_sharing_merge_pct']:.1f} | "
            f"{a['sharing_jittered_reward_mean']:.3f} / "
            f"{a['no_sharing_jittered_reward_mean']:.3f} | {timing} |")


JITTERED_HEAD = ("| layout | learner | policy | return per receiver with / without sharing | "
                 "**sharing effect** [95% CI] | receiver crash % with / without |")


def jittered_row(layout: str, learner: str, policy: str, a: dict[str, Any]) -> str:
    """One row of the jittered starts' table from a `layout_rows` aggregate."""
    return (f"| {layout} | {learner} | {policy} | {a['sharing_jittered_reward_mean']:.3f} / "
            f"{a['no_sharing_jittered_reward_mean']:.3f} | "
            f"**{_ci(a, 'effect_jittered_reward_diff', '+.3f')}** | "
            f"{a['sharing_jittered_receiver_crash_pct']:.1f} / "
            f"{a['no_sharing_jittered_receiver_crash_pct']:.1f} |")


def markdown(record: dict[str, Any]) -> str:
    """RESULTS.md's two tables from the JSON record. First, per layout, the peer's greedy
    policy beside the project's `mapqn` (nominal starts, CIs over seeds; the jittered
    starts' mean return; training time per run, compilation apart). Second, the jittered
    starts alone, with the peer's sampled policy where it was measured (its nominal figures
    share their draws across cases: `IPPOPolicy`)."""
    lines = [MARKDOWN_HEAD, "|" + "---|" * (MARKDOWN_HEAD.count("|") - 1)]
    jittered = [JITTERED_HEAD, "|" + "---|" * (JITTERED_HEAD.count("|") - 1)]
    for layout, entry in record["layouts"].items():
        t, seeds = entry["timing"], len(entry["seeds"])
        load = t["load_1min"]
        lines.append(markdown_row(
            layout, "JaxMARL IPPO, greedy", entry["peer"]["aggregate"], seeds,
            f"{t['train_s_per_run']:.1f} s ({t['train_s']:.0f} s / {entry['runs']} runs) | "
            f"{t['compile_s']:.0f} s | {load[1]:.1f} (max {load[2]:.1f})"))
        jittered.append(jittered_row(layout, "JaxMARL IPPO", "greedy",
                                     entry["peer"]["aggregate"]))
        if "peer_sampled" in entry:
            jittered.append(jittered_row(layout, "JaxMARL IPPO", "sampled",
                                         entry["peer_sampled"]["aggregate"]))
        if entry.get("ours"):
            ours_timing, runs = entry["ours"]["timing"], 2 * len(entry["ours"]["seeds"])
            lines.append(markdown_row(
                layout, "ours: mapqn", entry["ours"]["aggregate"], len(entry["ours"]["seeds"]),
                f"{ours_timing['train_s'] / runs:.1f} s ({ours_timing['train_s']:.0f} s / "
                f"{runs} runs) | {ours_timing['compile_s']:.0f} s | not in its summary.json"))
            jittered.append(jittered_row(layout, "ours: mapqn", "greedy",
                                         entry["ours"]["aggregate"]))
    return "\n".join(lines) + "\n\n" + "\n".join(jittered)


def format_jittered(name: str, a: dict[str, Any]) -> str:
    """One line of the jittered starts' sharing comparison from a `layout_rows` aggregate."""
    return (f"  {name:<6} jittered: with {a['sharing_jittered_reward_mean']:.3f}  without "
            f"{a['no_sharing_jittered_reward_mean']:.3f}  effect "
            f"{_ci(a, 'effect_jittered_reward_diff', '+.3f')}  receiver crash % "
            f"{a['sharing_jittered_receiver_crash_pct']:.1f} / "
            f"{a['no_sharing_jittered_receiver_crash_pct']:.1f}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jaxmarl-repo", type=Path, default=None,
                        help="a JaxMARL checkout (holds baselines/IPPO/ippo_ff_mpe.py)")
    parser.add_argument("--layouts", nargs="+", default=["two_by_two"],
                        choices=sorted(set(LAYOUTS) - {"paper"}))
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 per scenario")
    parser.add_argument("--seeds-for", nargs="*", default=[], metavar="LAYOUT=N",
                        help="fewer seeds on a layout, e.g. one_by_three=10")
    parser.add_argument("--total-timesteps", type=int, default=None,
                        help="env steps per run (default: the mapqn preset's)")
    parser.add_argument("--eval-starts", type=int, default=100)
    parser.add_argument("--sampled", action="store_true",
                        help="also evaluate the sampled (stochastic) policies")
    parser.add_argument("--constant-policies-only", action="store_true",
                        help="only add the constant-action policies to the layouts' records")
    parser.add_argument("--markdown", action="store_true",
                        help="print the RESULTS.md table from --out and exit")
    parser.add_argument("--params-dir", type=Path, default=None,
                        help="save each layout's trained parameters here (.npz)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/ippo_peer.json"))
    args = parser.parse_args(argv)
    seeds_for = {k: int(v) for k, v in (item.split("=") for item in args.seeds_for)}
    if args.markdown:
        print(markdown(json.loads(args.out.read_text())))
        return
    if args.jaxmarl_repo is None:
        parser.error("--jaxmarl-repo is required (a JaxMARL checkout)")

    record = {"what": "JaxMARL IPPO (ippo_ff_mpe.make_train, parameter sharing) on jaxmerge "
                      "layouts, evaluated by train.agents.mapqn.evaluate (greedy; "
                      "peer_sampled: the sampled policy; constant_policies: one action "
                      "everywhere, the same evaluator)",
              "upstream": upstream_source(args.jaxmarl_repo),
              "date": time.strftime("%Y-%m-%d %H:%M:%S"), "cpu_count": os.cpu_count(),
              "devices": [str(d) for d in jax.devices()], "jax": jax.__version__,
              "layouts": {}}
    if args.out.is_file():  # keep the other layouts' records (each with its own date)
        previous = json.loads(args.out.read_text())
        record["layouts"] = previous.get("layouts", {})
        for entry in record["layouts"].values():
            entry.setdefault("date", previous.get("date"))
    for layout in args.layouts:
        if args.constant_policies_only:
            entry = record["layouts"][layout]
            entry["constant_policies"] = constant_policies(layout, args.eval_starts)
            entry["greedy_runs_equal_to_a_constant_policy"] = collapsed_runs(
                entry, entry["constant_policies"])
            print(layout, entry["greedy_runs_equal_to_a_constant_policy"], flush=True)
            args.out.write_text(dumps(record))
            continue
        seeds = range(seeds_for.get(layout, args.seeds))
        peer = train_ippo(args.jaxmarl_repo, layout, seeds,
                          total_timesteps=args.total_timesteps)
        t = peer.timing
        print(f"{layout}: {len(peer.runs)} runs x {peer.env_steps_per_run:,} env steps; "
              f"compile {t['compile_s']:.1f} s, train {t['train_s']:.1f} s "
              f"({t['train_s_per_run']:.1f} s per run), load {t['load_1min']}", flush=True)
        if args.params_dir is not None:
            args.params_dir.mkdir(parents=True, exist_ok=True)
            save_params(peer, args.params_dir / f"ippo_{layout}.npz")
        evaluation = evaluate_peer(peer, args.eval_starts)
        entry = layout_record(peer, evaluation)
        print(f"  evaluation {entry['timing']['eval_s']:.1f} s", flush=True)
        print(format_row("ippo", entry["peer"]["aggregate"]))
        entry["constant_policies"] = constant_policies(layout, args.eval_starts)
        entry["greedy_runs_equal_to_a_constant_policy"] = collapsed_runs(
            evaluation, entry["constant_policies"])
        print(f"  greedy runs equal to a constant policy: "
              f"{entry['greedy_runs_equal_to_a_constant_policy']}", flush=True)
        if args.sampled:
            sampled = evaluate_peer(peer, args.eval_starts, sample_seed=0)
            entry["peer_sampled"] = {
                **layout_figures(sampled), "per_run": sampled["runs"],
                "eval_s": sampled["timing"]["eval_s"],
                "note": "nominal figures share their draws across cases (IPPOPolicy): read "
                        "the jittered ones"}
            print(format_jittered("ippo~", entry["peer_sampled"]["aggregate"]), flush=True)
        if entry["ours"] is not None:
            print(format_row("mapqn", entry["ours"]["aggregate"]))
        record["layouts"][layout] = entry
        args.out.write_text(dumps(record))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
