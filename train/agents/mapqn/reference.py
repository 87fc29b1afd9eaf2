"""The multi-agent greedy policies replayed in highway-env, beside their JAX evaluation.

The JAX evaluation (`evaluate.MultiAgentEvaluator`) plays each run's greedy policy in
`jaxmerge.env.MultiAgentMerge`. Here the same policies act in highway-env's
multi-agent reference, `jaxmerge.reference.MultiAgentMergeEnv` (highway-env
1.12's `MultiAgentAction` of `DiscreteMetaAction`s and `MultiAgentObservation` of Kinematics
with the intent columns), from the same starts: each senders' case's nominal start
(`Layout.nominal`) and, optionally, the first few of its jittered starts
(`MultiAgentEvaluator.start_episodes`: `MultiAgentMerge.start_episode` of the evaluator's own
keys, so the same humans' offsets; the positions equal the JAX evaluation's up to float32
rounding, 1 ulp, about 3e-5 m).

The policy is `Trainer.greedy_policy` of the run's parameters, jitted once, on highway-env's
own observations: the K receivers' (V, 10) float32 arrays stacked into (K, V, 10), the rows
and columns the JAX env builds (Kinematics rows [presence, x, y, vx, vy], then the five
intent columns, filled for the senders' rows where sharing is on; parity_tests/multi_agent.py
holds every entry to the JAX env's within 1e-6). `Trainer.features` flattens them and
appends the agent id, as in training, so the network sees the input it was trained on. The
mask is highway-env's ``info["avail_actions"]``. As in the JAX evaluation, a receiver is
active until its own terminal step or the episode's end and takes IDLE after; its return is
its reward summed while active.

Every figure of an episode is `evaluate.greedy_episode`'s: per receiver "return" (float64
here), "length", "crashed", "merged"; per episode "vehicle_crashed" (N,) (which slots
crashed: receivers, senders, humans in `road.vehicles` order), "any_crash", "team_return",
"actions" (T, K). `cross_check` sets them beside the JAX evaluation's from the same starts:
per case, the two simulators' returns, their largest difference, the share of episodes with
the same actions, and who crashed in each.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.layout import VEHICLE_GROUPS, Episode
from train.evaluation import reference_runs

IDLE = sc.ACTION_ID["IDLE"]


def policy_inputs(obs: Sequence[np.ndarray], avail: Sequence[Sequence[int]],
                  obs_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """highway-env's observation (K arrays (V, F)) and available actions (K tuples of ids)
    as the policy's inputs: (K, V, F) float32 and (K, A) bool. A one-line `ValueError` when
    an observation's shape is not the (V, F) the network was trained on."""
    stacked = np.stack([np.asarray(o, np.float32) for o in obs])
    if stacked.shape[1:] != tuple(obs_shape):
        raise ValueError(f"highway-env observes {stacked.shape[1:]} per receiver, the policy "
                         f"was trained on {tuple(obs_shape)}")
    mask = np.zeros((len(avail), len(sc.ACTIONS)), bool)
    for k, ids in enumerate(avail):
        mask[k, list(ids)] = True
    return stacked, mask


def replay(env, policy: Callable, params, episode: Episode, obs_shape: tuple[int, int],
           max_steps: int = sc.MAX_EPISODE_STEPS) -> dict[str, np.ndarray]:
    """One greedy episode in highway-env (`MultiAgentMergeEnv` `env`) from `episode`.

    Args:
        policy: `(params, obs (K, V, F), avail (K, A)) -> (K,)` greedy actions.
        params: one run's network parameters.
        obs_shape: (V, F), a receiver's observation as the policy was trained on it.

    Returns the module docstring's figures: (K,) per receiver, "vehicle_crashed" (N,),
    "actions" (max_steps, K) int8 (-1 after the end), () per episode; and "steps", the
    highway-env steps taken.
    """
    k, n = env.layout.num_receivers, env.layout.num_vehicles
    obs, info = env.reset(options={"episode": episode})
    out = {"return": np.zeros(k), "length": np.zeros(k, np.int32),
           "crashed": np.zeros(k, bool), "merged": np.zeros(k, bool),
           "vehicle_crashed": np.zeros(n, bool),
           "actions": np.full((max_steps, k), -1, np.int8)}
    active = np.ones(k, bool)
    steps = 0
    for t in range(max_steps):
        inputs, mask = policy_inputs(obs, info["avail_actions"], obs_shape)
        greedy = np.asarray(policy(params, inputs, mask))
        action = np.where(active, greedy, IDLE)
        obs, _, terminated, truncated, info = env.step(tuple(int(a) for a in action))
        steps += 1
        out["actions"][t] = action
        crashed = np.array(info["crashed"])
        on_highway = np.isin([sc.LANE_ID[v.lane_index] for v in env.controlled_vehicles],
                             sc.HIGHWAY_LANE_IDS)
        out["return"] += np.where(active, info["agents_rewards"], 0.0)
        out["length"] += active
        out["crashed"] |= active & crashed
        out["merged"] = np.where(active, on_highway & ~crashed, out["merged"])
        out["vehicle_crashed"] |= np.array([v.crashed for v in env.road.vehicles])
        active &= ~(np.array(info["agents_terminated"]) | terminated | truncated)
        if terminated or truncated:
            break
    return {**out, "any_crash": np.any(out["vehicle_crashed"]),
            "team_return": np.sum(out["return"]), "steps": steps}


def reference_episodes(trainer, params, episodes: Sequence[Sequence[Episode]],
                       max_steps: int = sc.MAX_EPISODE_STEPS,
                       progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """R runs' greedy episodes in highway-env.

    Args:
        trainer: the runs' `train.agents.mapqn.train.Trainer` (its layout and network).
        params: the runs' parameters, leaves (R, ...).
        episodes: per run, its E starts (each `Episode` with the run's sharing).
        progress: called with a line after each run.

    Returns `replay`'s figures stacked (R, E, ...) and "simulated_steps", the highway-env
    steps taken in all.
    """
    from jaxmerge.reference import MultiAgentMergeEnv

    counts = {len(run_episodes) for run_episodes in episodes}
    if len(counts) > 1:
        raise ValueError(f"every run needs the same number of episodes, got {sorted(counts)}")
    policy = jax.jit(trainer.greedy_policy)
    env = MultiAgentMergeEnv(trainer.env.layout)
    host = jax.device_get(params)
    per_run, simulated = [], 0
    start = time.perf_counter()
    for r, run_episodes in enumerate(episodes):
        run_params = jax.tree.map(lambda x, r=r: x[r], host)
        played = [replay(env, policy, run_params, episode, trainer.env.obs_shape, max_steps)
                  for episode in run_episodes]
        simulated += sum(p.pop("steps") for p in played)
        per_run.append({key: np.stack([p[key] for p in played]) for key in played[0]})
        if progress is not None:
            elapsed = time.perf_counter() - start
            progress(f"highway-env replay: run {r + 1}/{len(episodes)} done ({simulated} "
                     f"steps, {simulated / elapsed:.0f} steps/s, ~"
                     f"{elapsed / (r + 1) * (len(episodes) - r - 1):.0f} s left)")
    env.close()
    return {**{key: np.stack([run[key] for run in per_run]) for key in per_run[0]},
            "simulated_steps": simulated}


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


def cross_check(evaluator, params, runs: Sequence[dict], nominal: dict,
                jittered: dict | None, reference_seeds: int | None, num_starts: int = 0,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The JAX evaluation's runs of each scenario's first `reference_seeds` seeds (None:
    every run) replayed in highway-env from each case's nominal start and its first
    `num_starts` jittered ones; a JSON-ready dict (eval.json's "reference").

    Args:
        evaluator: the `MultiAgentEvaluator` that played `nominal` and `jittered`.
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
    trainer, layout = evaluator.trainer, evaluator.trainer.env.layout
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


__all__ = ["policy_inputs", "replay", "reference_episodes",
           "compare", "cross_check", "format_check"]
