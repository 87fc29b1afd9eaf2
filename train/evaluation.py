"""Evaluation of greedy policies on the 10 intent cases (`jaxmerge.scenario.CASES`).

Three evaluations of the same policies (every run: a seed in a scenario):

(a) `nominal`: each case's nominal start (no jitter), one deterministic episode per run, in the
    JAX env: the paper's Table 1 figures. Per scenario and case: cumulative reward as mean +-
    standard error over seeds, crash rate as the share of seeds whose policy crashes.
(b) `jittered`: `num_starts` jittered starts per case (`env.reset_case`), the same starts for
    every run (common random numbers); per run and case the mean reward and the share of
    episodes that crash; summarised over seeds.
(c) `reference`: the nominal episodes again in the highway-env reference simulator
    (`jaxmerge.reference.IntentMergeEnv`; every run, or each scenario's first
    `reference_seeds` seeds), the real simulator, with the greedy policy applied
    to its observations (the same observation function in both), and per case the difference
    between the two simulators' rewards.

The greedy policy is argmax_a Q(obs, a) (SB3's `predict(deterministic=True)`). An episode lasts
until it terminates or is truncated (`MAX_EPISODE_STEPS` policy steps at most).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from train.networks import numpy_q_values

CASE_LABELS = tuple(name if trigger is None else f"{name}@{trigger:g}"
                    for name, trigger in sc.CASES)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Attributes:
        num_starts: jittered starts per case and run in (b).
        reference: run (c) on highway-env.
        reference_seeds: run (c) for the runs of the first this many seeds (in increasing
            order) of each scenario; None: every run. highway-env steps ~20 ms each, so (c)
            costs ~2 s per run whose policy acts unlike the others' (40 runs: ~90 s).
        seed: seed of the jittered starts and the env step keys (apart from training's).
        max_steps: policy steps per episode at most (the env truncates there).
    """

    num_starts: int = 100
    reference: bool = True
    reference_seeds: int | None = None
    seed: int = 20230
    max_steps: int = sc.MAX_EPISODE_STEPS


def greedy_episode(env, apply_fn: Callable, params, obs, state, env_params, key,
                   max_steps: int, sender: bool = False) -> dict[str, jax.Array]:
    """One greedy episode from (obs, state) in the JAX env (unbatched; vmap it).

    Returns:
        {"return": () float, "length": () int32, "crashed": () bool, "merged": () bool,
         "actions": (max_steps,) int32, -1 after the episode's end}; with `sender`, also AV 2's
        "sender_return" () float (the sum of `info["sender_reward"]`) and "sender_crashed"
        () bool (`info["av2_crashed"]` at any step of the episode).
    """

    def body(carry, step_key):
        obs, state, alive, totals = carry
        action = jnp.argmax(apply_fn(params, obs), axis=-1).astype(jnp.int32)
        next_obs, next_state, reward, terminated, truncated, info = env.step(
            step_key, state, action, env_params)
        done = terminated | truncated
        totals = dict(totals, **{
            "return": totals["return"] + jnp.where(alive, reward, 0.0),
            "length": totals["length"] + alive.astype(jnp.int32),
            "crashed": totals["crashed"] | (alive & info["crashed"]),
            "merged": totals["merged"] | (alive & done & info["episode_merged"])})
        if sender:
            totals["sender_return"] = totals["sender_return"] + jnp.where(
                alive, info["sender_reward"], 0.0)
            totals["sender_crashed"] = totals["sender_crashed"] | (alive & info["av2_crashed"])
        recorded = jnp.where(alive, action, -1)
        return (next_obs, next_state, alive & ~done, totals), recorded

    totals = {"return": jnp.zeros((), jnp.float32), "length": jnp.zeros((), jnp.int32),
              "crashed": jnp.asarray(False), "merged": jnp.asarray(False)}
    if sender:
        totals.update(sender_return=jnp.zeros((), jnp.float32), sender_crashed=jnp.asarray(False))
    (_, _, _, totals), actions = jax.lax.scan(
        body, (obs, state, jnp.asarray(True), totals), jax.random.split(key, max_steps))
    return {**totals, "actions": actions}


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def nominal_starts(env, sharing: bool):
    """(obs (10, obs_dim), states (10, ...)): the nominal start of every case."""
    starts = [env.reset_to(sc.Scenario.nominal(intent, trigger, sharing))
              for intent, trigger in sc.CASES]
    return _stack([o for o, _ in starts]), _stack([s for _, s in starts])


class Evaluator:
    """(a) and (b) of R runs in one compiled call.

    Args:
        env: the JAX env (`jaxmerge.IntentMerge()`).
        apply_fn: `(params, obs (..., obs_dim)) -> (..., num_actions)`.
        config: the evaluation's settings.
    """

    def __init__(self, env, apply_fn: Callable, config: EvalConfig = EvalConfig()):
        self.env, self.apply_fn, self.config = env, apply_fn, config
        nominal_key, jitter_key = jax.random.split(jax.random.key(config.seed))
        num_cases, n = len(sc.CASES), config.num_starts
        reset_key, step_key = jax.random.split(jitter_key)
        nominal_reset_key, nominal_step_key = jax.random.split(nominal_key)
        # The nominal starts and the jittered ones are one batch of episodes (one copy of the
        # env's step in the compiled program, not two): episode i has its own `jitter` flag.
        # The jittered starts are the same for every run (common random numbers).
        episode_cases = jnp.concatenate([jnp.arange(num_cases, dtype=jnp.int32),
                                         jnp.repeat(jnp.arange(num_cases, dtype=jnp.int32), n)])
        episode_jitter = jnp.concatenate([jnp.zeros(num_cases, bool),
                                          jnp.ones(num_cases * n, bool)])
        episode_reset_keys = jnp.concatenate([jax.random.split(nominal_reset_key, num_cases),
                                              jax.random.split(reset_key, num_cases * n)])
        episode_step_keys = jnp.concatenate([jax.random.split(nominal_step_key, num_cases),
                                             jax.random.split(step_key, num_cases * n)])
        episode = lambda p, o, s, ep, k: greedy_episode(  # noqa: E731
            env, apply_fn, p, o, s, ep, k, config.max_steps)
        over_episodes = jax.vmap(episode, in_axes=(None, 0, 0, 0, 0))

        def one_run(params, env_params):
            # The nominal start of each case is `reset_case` without jitter, which is
            # `reset_to(Scenario.nominal(...))` compiled (tests/test_train_intent_merge.py).
            count = episode_cases.shape[0]
            per_episode = jax.tree.map(lambda x: jnp.broadcast_to(x, (count, *jnp.shape(x))),
                                       env_params).replace(jitter=episode_jitter)
            obs, states = jax.vmap(env.reset_case)(episode_reset_keys, episode_cases,
                                                   per_episode)
            episodes = over_episodes(params, obs, states, per_episode, episode_step_keys)
            nominal = jax.tree.map(lambda x: x[:num_cases], episodes)
            if n == 0:
                return nominal, None
            return nominal, jax.tree.map(lambda x: x[num_cases:], episodes)

        self._run = jax.jit(jax.vmap(one_run))
        self._compiled = None

    def compile(self, params, env_params) -> Evaluator:
        """Compile ahead of time for these shapes (arrays or `jax.ShapeDtypeStruct`s); safe to
        call from a thread while the training loop compiles in another."""
        self._compiled = self._run.lower(params, env_params).compile()
        return self

    def __call__(self, params, env_params):
        """(a) and (b) on R runs: params and env_params with leaves (R, ...).

        Returns:
            nominal: {"return", "length", "crashed", "merged": (R, 10),
                "actions": (R, 10, max_steps)} from each case's nominal start;
            jittered: {"return", "length", "crashed", "merged": (R, 10, num_starts)} from
                `env.reset_case` with jitter, the same starts for every run; None if
                `num_starts` is 0.
        """
        # On the default device: host copies, whatever the training's sharding was.
        params, env_params = jax.device_get((params, env_params))
        run = self._compiled if self._compiled is not None else self._run
        nominal, jittered = run(params, env_params)
        nominal = {k: np.asarray(v) for k, v in nominal.items()}
        if jittered is not None:
            num_cases, n = len(sc.CASES), self.config.num_starts
            jittered = {k: np.asarray(v).reshape(v.shape[0], num_cases, n)
                        for k, v in jittered.items() if k != "actions"}
        return nominal, jittered


def reference_episodes(params, sharing: Sequence[bool], max_steps: int = sc.MAX_EPISODE_STEPS,
                       progress: Callable[[str], None] | None = None,
                       cases: int = len(sc.CASES),
                       q_values: Callable = numpy_q_values) -> dict[str, Any]:
    """(c) the nominal episodes in highway-env, greedy on its observations.

    The Q-network is evaluated on the host beside the simulator, by `q_values(one run's
    params, obs (obs_dim,)) -> (num_actions,)` (default `train.networks.numpy_q_values`, the
    project's `QNetwork` in numpy; an outside learner's network passes its own).

    The runs share highway-env's steps. From a nominal start highway-env is deterministic (it
    draws no random number once the vehicles are placed), so runs whose greedy actions agree up
    to a step have seen the same observations up to it. Per case and scenario the runs walk the
    tree of action prefixes together, depth first: at a node each distinct policy (runs with
    equal parameters share one Q-network evaluation) picks its greedy action on the node's
    observation, the runs are split by action, and each child is one highway-env step, from a
    `copy.deepcopy` of the env where the node has more than one child (a copy costs ~1 ms, a
    step ~20 ms). Every run gets what a run of its own would: the same observations, actions,
    rewards (summed in step order) and flags, bit for bit (tests/test_reference_episodes.py).

    Args:
        params: `QNetwork` parameters, leaves (R, ...).
        sharing: (R,) each run's scenario.
        cases: evaluate the first `cases` of `CASES` only.

    Returns {"return", "length", "crashed", "merged": (R, C), "actions": (R, C, max_steps)}
    and "simulated_steps": the number of highway-env steps taken (at most `length.sum()`).
    """
    from jaxmerge.reference import IntentMergeEnv

    params = jax.device_get(params)
    num_runs = len(sharing)
    case_list = sc.CASES[:cases]
    shape = (num_runs, len(case_list))
    out: dict[str, Any] = {
        "return": np.zeros(shape, np.float64), "length": np.zeros(shape, np.int32),
        "crashed": np.zeros(shape, bool), "merged": np.zeros(shape, bool),
        "actions": np.full((*shape, max_steps), -1, np.int32)}
    policies, policy_of_run = _distinct_policies(params, num_runs)
    env = IntentMergeEnv()
    simulated = 0
    for c, (intent, trigger) in enumerate(case_list):
        for scenario_sharing in (True, False):
            runs = [r for r in range(num_runs) if bool(sharing[r]) == scenario_sharing]
            if not runs:
                continue
            obs, _ = env.reset(options={
                "scenario": sc.Scenario.nominal(intent, trigger, scenario_sharing)})
            # A node: (env after the prefix, its observation, the runs on it, the prefix's
            # actions, return and crash flag); the env is the node's own (nothing else steps it).
            stack = [(env, obs, runs, (), 0.0, False)] if max_steps > 0 else []
            while stack:
                node_env, node_obs, node_runs, prefix, ret, crashed = stack.pop()
                greedy: dict[int, int] = {}
                children: dict[int, list[int]] = {}
                for r in node_runs:
                    p = policy_of_run[r]
                    if p not in greedy:
                        greedy[p] = int(np.argmax(q_values(policies[p], node_obs)))
                    children.setdefault(greedy[p], []).append(r)
                groups = list(children.items())
                # Copies first: the last child steps the node's env itself.
                envs = [copy.deepcopy(node_env) for _ in groups[1:]] + [node_env]
                for (action, group), child_env in zip(groups, envs, strict=True):
                    obs, reward, terminated, truncated, info = child_env.step(action)
                    simulated += 1
                    child = (prefix + (action,), ret + reward, crashed or bool(info["crashed"]))
                    done = terminated or truncated
                    if done or len(child[0]) == max_steps:
                        actions, child_ret, child_crashed = child
                        for r in group:
                            out["return"][r, c] = child_ret
                            out["length"][r, c] = len(actions)
                            out["actions"][r, c, :len(actions)] = actions
                            out["crashed"][r, c] = child_crashed
                            out["merged"][r, c] = done and bool(info["merged"])
                    else:
                        stack.append((child_env, obs, group, *child))
        if progress is not None:
            progress(f"reference sim: case {c + 1}/{len(case_list)} done ({simulated} "
                     f"highway-env steps for {int(out['length'][:, :c + 1].sum())} run steps)")
    env.close()
    out["simulated_steps"] = simulated
    return out


def _distinct_policies(params, num_runs: int) -> tuple[list[Any], list[int]]:
    """(the distinct runs' parameters (host arrays), each run's index into them): runs whose
    parameters are equal bit for bit (same shapes, dtypes and bytes) share one entry."""
    index: dict[bytes, int] = {}
    policies: list[Any] = []
    policy_of_run = []
    for r in range(num_runs):
        run_params = jax.tree.map(lambda x, r=r: np.asarray(x[r]), params)
        digest = hashlib.blake2b(digest_size=32)
        for path, leaf in jax.tree_util.tree_flatten_with_path(run_params)[0]:
            digest.update(f"{jax.tree_util.keystr(path)}{leaf.dtype}{leaf.shape}".encode())
            digest.update(np.ascontiguousarray(leaf).tobytes())
        key = digest.digest()
        if key not in index:
            index[key] = len(policies)
            policies.append(run_params)
        policy_of_run.append(index[key])
    return policies, policy_of_run


# ------------------------------------------------------------------------------ summaries
def mean_se(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error (sample std / sqrt(n); 0 for n = 1) along `axis`."""
    values = np.asarray(values, np.float64)
    n = values.shape[axis]
    se = np.std(values, axis=axis, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(
        np.delete(values.shape, axis))
    return np.mean(values, axis=axis), se


def summarise(runs: Sequence[dict[str, Any]], nominal: dict, jittered: dict | None,
              reference: dict | None) -> dict[str, list[dict[str, Any]]]:
    """Per scenario ("sharing" / "no_sharing") and case, the figures of (a), (b), (c)."""
    sharing = np.array([bool(run["sharing"]) for run in runs])
    summary: dict[str, list[dict[str, Any]]] = {}
    for name, mask in (("sharing", sharing), ("no_sharing", ~sharing)):
        if not mask.any():
            continue
        rows = []
        nom_mean, nom_se = mean_se(nominal["return"][mask])
        for c, (intent, trigger) in enumerate(sc.CASES):
            row: dict[str, Any] = {
                "case": CASE_LABELS[c], "intent": intent, "trigger": trigger,
                "seeds": int(mask.sum()),
                "nominal_return_mean": float(nom_mean[c]),
                "nominal_return_se": float(nom_se[c]),
                "nominal_crash_rate": float(np.mean(nominal["crashed"][mask, c])),
                "nominal_merge_rate": float(np.mean(nominal["merged"][mask, c])),
            }
            if jittered is not None:
                per_run = jittered["return"][mask, c].mean(axis=-1)
                j_mean, j_se = mean_se(per_run)
                crash_per_run = jittered["crashed"][mask, c].mean(axis=-1)
                row.update({
                    "jittered_return_mean": float(j_mean),
                    "jittered_return_se": float(j_se),
                    "jittered_episode_crash_rate": float(np.mean(crash_per_run)),
                    "jittered_episode_crash_rate_max_seed": float(np.max(crash_per_run)),
                    "jittered_seed_crash_rate": float(np.mean(crash_per_run > 0)),
                })
            checked = None if reference is None else np.asarray(reference["runs"])
            if checked is not None and mask[checked].any():
                ref_mask = mask[checked]
                ref = np.asarray(reference["return"])[ref_mask, c]
                ours = nominal["return"][checked][ref_mask, c]
                diff = ours - ref
                same = np.all(nominal["actions"][checked][ref_mask, c]
                              == np.asarray(reference["actions"])[ref_mask, c], axis=-1)
                r_mean, r_se = mean_se(ref)
                row.update({
                    "reference_seeds": int(ref_mask.sum()),
                    "reference_return_mean": float(r_mean),
                    "reference_return_se": float(r_se),
                    "reference_crash_rate": float(np.mean(
                        np.asarray(reference["crashed"])[ref_mask, c])),
                    "jax_minus_reference_mean": float(np.mean(diff)),
                    "jax_minus_reference_max_abs": float(np.max(np.abs(diff))),
                    "same_actions_share": float(np.mean(same)),
                })
            rows.append(row)
        summary[name] = rows
    return summary


def reference_runs(runs: Sequence[dict[str, Any]], seeds: int | None) -> list[int]:
    """Indices of the runs (c) checks: every run, or those of each scenario's first `seeds`
    seeds in increasing order."""
    if seeds is None:
        return list(range(len(runs)))
    chosen = []
    for sharing in sorted({bool(run["sharing"]) for run in runs}, reverse=True):
        scenario = [i for i, run in enumerate(runs) if bool(run["sharing"]) == sharing]
        first = sorted({runs[i]["seed"] for i in scenario})[:seeds]
        chosen += [i for i in scenario if runs[i]["seed"] in first]
    return sorted(chosen)


def evaluate(env, apply_fn: Callable, params, env_params, runs: Sequence[dict[str, Any]],
             config: EvalConfig = EvalConfig(),
             progress: Callable[[str], None] | None = None,
             evaluator: Evaluator | None = None,
             reference_q_values: Callable = numpy_q_values) -> dict[str, Any]:
    """All three evaluations of R runs; a JSON-ready dict (`eval.json`).

    Args:
        env: the JAX env.
        apply_fn: the Q-network's apply.
        params: online parameters, leaves (R, ...).
        env_params: the runs' env params, leaves (R, ...).
        runs: R dicts with at least "sharing" (and "seed").
        config: the evaluation settings.
        progress: called with a line of text now and then.
        evaluator: an `Evaluator` for `config` (e.g. compiled ahead of time); default: new.
        reference_q_values: the host Q-function of (c) (`reference_episodes`' `q_values`).
    """
    say = progress or (lambda _: None)
    evaluator = evaluator or Evaluator(env, apply_fn, config)
    sharing = [bool(run["sharing"]) for run in runs]
    timing: dict[str, float] = {}

    start = time.perf_counter()
    nominal, jittered = evaluator(params, env_params)
    timing["jax_eval_s"] = time.perf_counter() - start
    say(f"evaluation (a) nominal starts and (b) {config.num_starts} jittered starts per case "
        f"in the JAX env: {timing['jax_eval_s']:.1f} s (with compilation)")

    reference = None
    if config.reference:
        start = time.perf_counter()
        checked = reference_runs(runs, config.reference_seeds)
        reference = reference_episodes(jax.tree.map(lambda x: np.asarray(x)[checked], params),
                                       [sharing[i] for i in checked], config.max_steps, say,
                                       q_values=reference_q_values)
        reference["runs"] = checked
        timing["reference_s"] = time.perf_counter() - start
        say(f"evaluation (c) highway-env reference ({len(checked)} of {len(runs)} runs): "
            f"{timing['reference_s']:.1f} s")

    def listify(d):
        return None if d is None else {k: np.asarray(v).tolist() for k, v in d.items()}

    return {
        "cases": list(CASE_LABELS),
        "runs": [dict(run) for run in runs],
        "config": dataclasses.asdict(config),
        "summary": summarise(runs, nominal, jittered, reference),
        "nominal": listify(nominal),
        "jittered": None if jittered is None else {
            "return_mean": jittered["return"].mean(-1).tolist(),
            "crash_rate": jittered["crashed"].mean(-1).tolist(),
            "merge_rate": jittered["merged"].mean(-1).tolist(),
        },
        "reference": listify(reference),
        "timing": timing,
    }
