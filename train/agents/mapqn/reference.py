"""A layout's greedy policies replayed in highway-env, beside their JAX evaluation.

The JAX evaluation (`train.episodes.Evaluator`) plays each run's greedy policy in
`jaxmerge.env.MultiAgentMerge`. Here `train.episodes.replay_greedy` plays the same policies in
highway-env's multi-agent reference, `jaxmerge.reference.MultiAgentMergeEnv` (highway-env
1.12's `MultiAgentAction` of `DiscreteMetaAction`s and `MultiAgentObservation` of Kinematics
with the intent columns), from the same starts: each senders' case's nominal start
(`Layout.nominal`) and, optionally, the first few of its jittered starts
(`Evaluator.start_episodes`: `MultiAgentMerge.start_episode` of the evaluator's own keys, so
the same humans' offsets; the positions equal the JAX evaluation's up to float32 rounding,
1 ulp, about 3e-5 m).

The policy is `Trainer.greedy_policy` of the run's parameters, jitted once, on highway-env's
own observations: the K receivers' (V, 10) float32 arrays stacked into (K, V, 10), the rows
and columns the JAX env builds (Kinematics rows [presence, x, y, vx, vy], then the five
intent columns, filled for the senders' rows where sharing is on; parity_tests/multi_agent.py
holds every entry to the JAX env's within 1e-6). `Trainer.features` flattens them and
appends the agent id, as in training, so the network sees the input it was trained on. The
mask is highway-env's available actions per receiver.

Every figure of an episode is the one `train.episodes` counts in both simulators (its module
docstring). `cross_check` sets them beside the JAX evaluation's from the same starts: per
case, the two simulators' returns, their largest difference, the share of episodes with the
same actions, and who crashed in each.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.layout import VEHICLE_GROUPS, Episode
from train.episodes import replay_greedy
from train.evaluation import reference_runs


def policy_inputs(obs: Sequence[np.ndarray], obs_shape: tuple[int, int]) -> np.ndarray:
    """highway-env's observation (K arrays (V, F)) as the policy's input, (K, V, F) float32. A
    one-line `ValueError` when an observation's shape is not the (V, F) the network was
    trained on."""
    stacked = np.stack([np.asarray(o, np.float32) for o in obs])
    if stacked.shape[1:] != tuple(obs_shape):
        raise ValueError(f"highway-env observes {stacked.shape[1:]} per receiver, the policy "
                         f"was trained on {tuple(obs_shape)}")
    return stacked


def reference_episodes(trainer, params, episodes: Sequence[Sequence[Episode]],
                       max_steps: int = sc.MAX_EPISODE_STEPS,
                       progress: Callable[[str], None] | None = None,
                       senders: bool = False) -> dict[str, Any]:
    """R runs' greedy episodes in highway-env (`MultiAgentMergeEnv`), through
    `train.episodes.replay_greedy` (the runs share the steps where their actions agree).

    Args:
        trainer: the runs' `train.agents.mapqn.train.Trainer` (its layout and network), or
            anything with its `env` and `greedy_policy`.
        params: the runs' parameters, leaves (R, ...).
        episodes: per run, its E starts (each `Episode` with the run's sharing).
        progress: called with a line now and then.
        senders: also the senders' returns (`replay_greedy`'s "sender_return").

    Returns `replay_greedy`'s figures (R, E, ...) and "simulated_steps".
    """
    from jaxmerge.reference import MultiAgentMergeEnv

    greedy = jax.jit(trainer.greedy_policy)
    obs_shape = trainer.env.obs_shape

    def policy(run_params, obs, avail):
        return greedy(run_params, policy_inputs(obs, obs_shape), avail)

    env = MultiAgentMergeEnv(trainer.env.layout)
    out = replay_greedy(env, policy, params, episodes, max_steps, progress, senders)
    env.close()
    return out


def compare(jax_episodes: dict, ref_episodes: dict, layout) -> dict[str, Any]:
    """The two simulators' figures over the same episodes (any leading shape, the same in
    both): "episodes"; per simulator ("jax_", "reference_") "return" (mean per receiver),
    "crash_rate" (a receiver's), "any_crash_rate", "merge_rate", the mean number of crashed
    "receivers"/"senders"/"humans" per episode (`{sim}_{group}_crashed`) and
    "crashed_slots" ({slot name: episodes in which it crashed}, crashed slots only);
    "max_abs_return_diff" (the largest |JAX - highway-env| of a receiver's return) and
    "max_abs_return_diff_same_actions" (the same over the episodes whose actions agree:
    float32 against float64 alone; None if none agree), "same_actions" and
    "same_crashed_slots" (the shares of episodes in which every receiver's action at every
    step, resp. the set of crashed slots, is the same)."""
    names = layout.slot_names()
    count = int(np.asarray(ref_episodes["any_crash"]).size)
    out: dict[str, Any] = {"episodes": count}
    for sim, e in (("jax", jax_episodes), ("reference", ref_episodes)):
        slots = np.asarray(e["vehicle_crashed"]).reshape(count, len(names))
        out.update({f"{sim}_return": float(np.mean(e["return"])),
                    f"{sim}_crash_rate": float(np.mean(e["crashed"])),
                    f"{sim}_any_crash_rate": float(np.mean(e["any_crash"])),
                    f"{sim}_merge_rate": float(np.mean(e["merged"]))})
        for group, crashed in layout.count_by_group(slots).items():
            out[f"{sim}_{group}_crashed"] = float(np.mean(crashed))
        out[f"{sim}_crashed_slots"] = {name: int(n) for name, n in zip(
            names, slots.sum(axis=0), strict=True) if n}
    diff = np.abs(np.asarray(jax_episodes["return"], np.float64)
                  - np.asarray(ref_episodes["return"], np.float64)).reshape(count, -1)
    actions = [np.asarray(e["actions"]).reshape(count, -1) for e in (jax_episodes, ref_episodes)]
    same = np.all(actions[0] == actions[1], axis=-1)
    slots = [np.asarray(e["vehicle_crashed"]).reshape(count, -1)
             for e in (jax_episodes, ref_episodes)]
    out.update({"max_abs_return_diff": float(diff.max()),
                "max_abs_return_diff_same_actions": float(diff[same].max()) if same.any()
                else None,
                "same_actions": float(np.mean(same)),
                "same_crashed_slots": float(np.mean(np.all(slots[0] == slots[1], axis=-1)))})
    return out


def cross_check(trainer, evaluator, params, runs: Sequence[dict], nominal: dict,
                jittered: dict | None, reference_seeds: int | None, num_starts: int = 0,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The JAX evaluation's runs of each scenario's first `reference_seeds` seeds (None:
    every run) replayed in highway-env from each case's nominal start and its first
    `num_starts` jittered ones; a JSON-ready dict (eval.json's "reference").

    Args:
        trainer: the runs' `Trainer` (or anything with its `env` and `greedy_policy`).
        evaluator: the `train.episodes.Evaluator` that played `nominal` and `jittered`.
        params: every run's parameters, leaves (R, ...); runs: their R dicts ("seed",
            "sharing").
        nominal, jittered: the evaluator's output ({name: (R, C, ...)}, and (R, C, n, ...)).
        num_starts: at most the evaluator's `num_starts` (`start_episodes` checks).

    Returns {"runs" (indices of the checked runs), "seeds", "num_starts", "simulated_steps",
    "seconds"; over every checked episode "max_abs_return_diff",
    "max_abs_return_diff_same_actions" and "same_actions"; "episodes": {"nominal",
    "jittered"}, the highway-env figures, lists (R', C, ...) and (R', C, num_starts, ...);
    "summary": per scenario ("sharing", "no sharing") and kind of start, `compare` over its
    checked runs, "all" and "per_case"}.
    """
    layout = trainer.env.layout
    checked = reference_runs(runs, reference_seeds)
    c, n = len(evaluator.labels), num_starts
    say = progress or (lambda _: None)
    say(f"replaying {len(checked)} of {len(runs)} runs in highway-env: {c} cases x "
        f"{1 + n} starts each ...")
    start = time.perf_counter()
    episodes = [[e for case in evaluator.start_episodes(bool(runs[r]["sharing"]), n)
                 for e in case] for r in checked]
    ref = reference_episodes(trainer, jax.tree.map(lambda x: np.asarray(x)[checked], params),
                             episodes, progress=say)
    seconds = time.perf_counter() - start
    shaped = {key: v.reshape(len(checked), c, 1 + n, *v.shape[2:])
              for key, v in ref.items() if key != "simulated_steps"}
    # Per kind of start, both simulators' figures of the same episodes: (R', C[, n], ...).
    kinds = {"nominal": {"jax": {key: nominal[key][checked] for key in shaped},
                         "reference": {key: v[:, :, 0] for key, v in shaped.items()}}}
    if n:
        kinds["jittered"] = {"jax": {key: jittered[key][checked][:, :, :n] for key in shaped},
                             "reference": {key: v[:, :, 1:] for key, v in shaped.items()}}
    out: dict[str, Any] = {
        "runs": checked, "seeds": reference_seeds, "num_starts": n,
        "simulated_steps": int(ref["simulated_steps"]), "seconds": seconds,
        "episodes": {kind: {key: v.tolist() for key, v in pair["reference"].items()}
                     for kind, pair in kinds.items()},
        "summary": {}}
    overall = [compare(pair["jax"], pair["reference"], layout) for pair in kinds.values()]
    out["max_abs_return_diff"] = max(f["max_abs_return_diff"] for f in overall)
    agreeing = [f["max_abs_return_diff_same_actions"] for f in overall
                if f["max_abs_return_diff_same_actions"] is not None]
    out["max_abs_return_diff_same_actions"] = max(agreeing) if agreeing else None
    out["same_actions"] = float(np.average([f["same_actions"] for f in overall],
                                           weights=[f["episodes"] for f in overall]))
    sharing = np.array([bool(runs[r]["sharing"]) for r in checked])
    for scenario in dict.fromkeys(sharing.tolist()):
        mask = sharing == scenario
        out["summary"]["sharing" if scenario else "no sharing"] = {
            kind: {"all": compare(_take(pair["jax"], mask), _take(pair["reference"], mask),
                                  layout),
                   "per_case": {label: compare(_take(pair["jax"], mask, i),
                                               _take(pair["reference"], mask, i), layout)
                                for i, label in enumerate(evaluator.labels)}}
            for kind, pair in kinds.items()}
    say(f"highway-env replay: {out['simulated_steps']} steps in {seconds:.1f} s; same actions "
        f"in {100 * out['same_actions']:.1f} % of episodes; max |JAX - highway-env| return "
        f"{out['max_abs_return_diff']:.2e}, {_diff(out['max_abs_return_diff_same_actions'])} "
        "where the actions are the same")
    return out


def _take(episodes: dict, mask: np.ndarray, case: int | None = None) -> dict:
    """The episodes of the runs in `mask` (and of one case)."""
    return {key: v[mask] if case is None else v[mask][:, case] for key, v in episodes.items()}


def format_check(check: dict[str, Any]) -> str:
    """A few lines: per scenario and kind of start, the two simulators' return per receiver,
    their largest difference, the same-actions share and who crashed in each."""
    lines = [f"highway-env replay of runs {check['runs']} ({check['num_starts']} jittered "
             "starts per case beside the nominal):"]
    for scenario, kinds in check["summary"].items():
        for kind, figures in kinds.items():
            f = figures["all"]
            who = {sim: ", ".join(f"{f[f'{sim}_{g}_crashed']:.2f} {g}" for g in VEHICLE_GROUPS)
                   for sim in ("jax", "reference")}
            lines.append(f"  {scenario:<10} {kind:<8} return JAX {f['jax_return']:6.3f} / "
                         f"highway-env {f['reference_return']:6.3f} (same actions "
                         f"{100 * f['same_actions']:5.1f} %, max diff "
                         f"{f['max_abs_return_diff']:.1e}, "
                         f"{_diff(f['max_abs_return_diff_same_actions'])} where the same); "
                         f"crashed per episode: JAX {who['jax']}; highway-env "
                         f"{who['reference']}")
    return "\n".join(lines)


def _diff(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1e}"


__all__ = ["policy_inputs", "reference_episodes",
           "compare", "cross_check", "format_check"]
