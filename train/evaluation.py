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
until it terminates or is truncated (`MAX_EPISODE_STEPS` policy steps at most). Every episode is
played and counted by `train.episodes`, the paper's receiver as the one receiver of
`layout.PAPER_SINGLE` (a layout's evaluation uses the same module with K receivers): "merged"
is a merge success, on the highway at the end and not crashed.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.layout import PAPER_SINGLE, case_label
from train import episodes
from train.networks import numpy_q_values

CASE_LABELS = tuple(case_label(case) for case in PAPER_SINGLE.cases)  # "IDLE", "LANE_LEFT@220"...


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Attributes:
        num_starts: jittered starts per case and run in (b).
        reference: run (c) on highway-env.
        reference_seeds: run (c) for the runs of the first this many seeds (in increasing
            order) of each scenario; None: every run. highway-env steps ~20 ms each, so (c)
            costs ~2 s per run whose policy acts unlike the others' (40 runs: ~90 s).
        seed: seed of the jittered starts (`episodes.jittered_start_keys`; apart from
            training's).
        max_steps: policy steps per episode at most (the env truncates there).
    """

    num_starts: int = 100
    reference: bool = True
    reference_seeds: int | None = None
    seed: int = episodes.EVAL_SEED
    max_steps: int = sc.MAX_EPISODE_STEPS


def q_policy(apply_fn: Callable) -> Callable:
    """The paper's receiver as a `train.episodes` policy: argmax_a Q(obs, a) over (1, obs_dim)
    observations (every action available to it, as in the paper)."""
    return lambda params, obs, avail: jnp.argmax(apply_fn(params, obs), axis=-1)


def host_q_policy(q_values: Callable) -> Callable:
    """`q_policy` on the host for `episodes.replay_greedy`: `q_values(params, obs (obs_dim,))
    -> (num_actions,)`."""
    return lambda params, obs, avail: [int(np.argmax(q_values(params, obs)))]


def _one_receiver(figures: dict | None) -> dict | None:
    """`train.episodes` figures of the paper's one receiver: (..., 1) -> (...), "actions"
    (..., T, 1) int8 -> (..., T) int32; the per-episode figures a layout adds are dropped."""
    if figures is None:
        return None
    out = {key: figures[key][..., 0] for key in ("return", "length", "crashed", "merged")}
    out["actions"] = figures["actions"][..., 0].astype(np.int32)
    return out


class Evaluator:
    """(a) and (b) of R runs in one compiled call: `train.episodes.Evaluator` on the paper's
    layout (`env.env`) with the Q-network's greedy policy.

    Args:
        env: the JAX env (`jaxmerge.IntentMerge()`).
        apply_fn: `(params, obs (..., obs_dim)) -> (..., num_actions)`.
        config: the evaluation's settings.
    """

    def __init__(self, env, apply_fn: Callable, config: EvalConfig = EvalConfig()):
        self.config = config
        self.episodes = episodes.Evaluator(env.env, q_policy(apply_fn), config.num_starts,
                                           config.seed, config.max_steps)

    def compile(self, params, env_params) -> Evaluator:
        """Compile ahead of time for these shapes (arrays or `jax.ShapeDtypeStruct`s); safe to
        call from a thread while the training loop compiles in another."""
        self.episodes.compile(params, env_params)
        return self

    def __call__(self, params, env_params):
        """(a) and (b) on R runs: params and env_params with leaves (R, ...).

        Returns:
            nominal: {"return", "length", "crashed", "merged": (R, 10),
                "actions": (R, 10, max_steps)} from each case's nominal start;
            jittered: the same without "actions", (R, 10, num_starts), from the jittered
                starts (the same for every run); None if `num_starts` is 0.
        """
        nominal, jittered = self.episodes(params, env_params)
        jittered = _one_receiver(jittered)
        if jittered is not None:
            del jittered["actions"]
        return _one_receiver(nominal), jittered


def reference_episodes(params, sharing: Sequence[bool], max_steps: int = sc.MAX_EPISODE_STEPS,
                       progress: Callable[[str], None] | None = None,
                       cases: int = len(sc.CASES),
                       q_values: Callable = numpy_q_values) -> dict[str, Any]:
    """(c) the nominal episodes in highway-env (`jaxmerge.reference.IntentMergeEnv`), greedy
    on its observations, through `train.episodes.replay_greedy` (the runs share the steps
    where their actions agree).

    The Q-network is evaluated on the host beside the simulator, by `q_values(one run's
    params, obs (obs_dim,)) -> (num_actions,)` (default `train.networks.numpy_q_values`, the
    project's `QNetwork` in numpy; an outside learner's network passes its own).

    Args:
        params: `QNetwork` parameters, leaves (R, ...).
        sharing: (R,) each run's scenario.
        cases: evaluate the first `cases` of `CASES` only.

    Returns {"return", "length", "crashed", "merged": (R, C), "actions": (R, C, max_steps)}
    and "simulated_steps": the number of highway-env steps taken (at most `length.sum()`).
    """
    from jaxmerge.reference import IntentMergeEnv

    starts = {flag: [PAPER_SINGLE.nominal([intent], [trigger], flag)
                     for intent, trigger in sc.CASES[:cases]] for flag in (True, False)}
    env = IntentMergeEnv()
    played = episodes.replay_greedy(env, host_q_policy(q_values), params,
                                    [starts[bool(flag)] for flag in sharing], max_steps,
                                    progress)
    env.close()
    return {**_one_receiver(played), "simulated_steps": played["simulated_steps"]}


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
