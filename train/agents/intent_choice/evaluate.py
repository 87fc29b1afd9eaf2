"""The evaluation that answers the question: which intent should the sender share, and how
does that change with how much it cares about the merging car (omega)?

Runs (a seed in a scenario, one of three modes; `IntentChoice`, on the paper's scenario or
any layout):
- `learn` at each omega: the jointly trained sender (its bandit, greedy) and receiver;
- `paper`: a receiver trained on the paper's random intents, baseline (a);
- `fixed` case k: a receiver trained on case k only, baselines (b) and (c).

Every run is evaluated on the same `num_starts` jittered starts (common random numbers; the
evaluation's own key, apart from training's), each started with the case its sender picks
there (`learn`: argmax of the bandit's objective for the start's context; `fixed`: k;
`paper`: every case of the start, weighted as the layout draws them,
`IntentChoice.case_probabilities`), the receivers greedy, one episode each, in the JAX env.
Per episode: the senders' and the receivers' returns (reward units; on a layout each the
mean over its senders, and over its receivers) and crashes (a sender, a receiver).

Cross-check: the first `reference_starts` starts of every `learn` and `paper` run again in
highway-env, each with the case its JAX episode had; their returns are compared with the JAX
episodes'. The paper's scenario: `jaxmerge.reference.IntentMergeEnv`, the start as an explicit
`Scenario`, the Q-network in numpy; a layout: `MultiAgentMergeEnv` from the start's
`layout.Episode`, through `train.agents.mapqn.reference.reference_episodes`.

The figures over seeds: `summary.py`; the tables and figures: `report.py`.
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
from train.agents.intent_choice import bandit
from train.agents.intent_choice.env import IntentChoice, allowed_cases
from train.agents.intent_choice.summary import summarise
from train.episodes import greedy_episode, greedy_gymnax_episode
from train.networks import numpy_q_values

FIELDS = ("sender_return", "receiver_return", "sender_crashed", "receiver_crashed", "length",
          "merged")


@dataclasses.dataclass(frozen=True)
class ChoiceEvalConfig:
    """Attributes:
        num_starts: jittered starts every run is evaluated on.
        validation_starts: other starts, on which the best fixed case is chosen (0: chosen
            on the evaluation starts).
        reference_starts: starts of every learned and paper run replayed in highway-env.
        seed: the evaluation starts' key (validation: seed + 1); training draws from the
            runs' seeds' keys, so these starts are not training's.
        max_steps: policy steps per episode at most.
        batch_runs, batch_starts: runs x starts per compiled evaluation call (compiled
            once).
    """

    num_starts: int = 100
    validation_starts: int = 50
    reference_starts: int = 2
    seed: int = 20230
    max_steps: int = sc.MAX_EPISODE_STEPS
    batch_runs: int = 10
    batch_starts: int = 50


# ------------------------------------------------------------------------------ episodes
def jittered_starts(env: IntentChoice, num: int, seed: int) -> dict[str, Any]:
    """`num` jittered starts from `seed`: {"keys": (num,) keys, "context": (num, D), "s":
    (num, H) the humans' s along their lanes (m), "speed": (num, H) their speeds (m/s)}."""
    keys = jax.random.split(jax.random.key(seed), num)
    params = env.env.default_params

    def one(key):
        state = env.env.reset_case(key, 0, params)[1]
        return (env.context_of(state), *env.human_starts(state))

    context, s, speed = jax.device_get(jax.jit(jax.vmap(one))(keys))
    return {"keys": keys, "context": np.asarray(context), "s": np.asarray(s, np.float64),
            "speed": np.asarray(speed, np.float64)}


def layout_episode(env: IntentChoice, policy: Callable, params, obs, state,
                   max_steps: int) -> dict[str, jax.Array]:
    """One greedy episode of a layout's K receivers (`train.episodes.greedy_episode`) as this
    evaluation's fields: "return" and "sender_return" (the means over the receivers, and over
    the senders), "crashed" and "sender_crashed" (one of them crashed), "length" (the longest
    receiver's), "merged" (the share of receivers that merged: merge success), "actions"
    (max_steps, K)."""
    episode = greedy_episode(env.env, policy, params, obs, state, max_steps, senders=True)
    senders = env.layout.group_slices()["senders"]
    return {"return": jnp.mean(episode["return"]),
            "sender_return": jnp.mean(episode["sender_return"]),
            "crashed": jnp.any(episode["crashed"]),
            "sender_crashed": jnp.any(episode["vehicle_crashed"][senders]),
            "length": jnp.max(episode["length"]),
            "merged": jnp.mean(episode["merged"].astype(jnp.float32)),
            "actions": episode["actions"]}


class EpisodeRunner:
    """Greedy receivers of R runs on S starts, each (run, start) with its own case, in
    compiled calls of `batch_runs` runs x `batch_starts` starts (one program whatever R and S:
    the last batches are padded).

    Args:
        env: the `IntentChoice` env (its base env runs the episodes).
        trainer: the runs' `train.agents.intent_choice.train.Trainer`: its receivers'
            Q-network (the paper's scenario, `greedy_gymnax_episode` through the env's own
            `step`) or their greedy policy (a layout, `layout_episode`).
    """

    def __init__(self, env: IntentChoice, trainer, max_steps: int, batch_runs: int,
                 batch_starts: int):
        base = env.env
        self.batch_runs, self.batch_starts = batch_runs, batch_starts

        def one_run(params, sharing, cases, keys):
            env_params = base.default_params.replace(sharing=sharing)

            def one(case, key):
                obs, state = base.reset_case(key, case, env_params)
                if env.multi_agent:
                    return layout_episode(env, trainer.receiver.greedy_policy, params, obs,
                                          state, max_steps)
                return greedy_gymnax_episode(base, trainer.apply, params, obs, state,
                                             env_params, key, max_steps, sender=True)

            return jax.vmap(one)(cases, keys)

        self._run = jax.jit(jax.vmap(one_run, in_axes=(0, 0, 0, None)))

    def __call__(self, params, sharing: np.ndarray, cases: np.ndarray,
                 keys: jax.Array) -> dict[str, np.ndarray]:
        """params: leaves (R, ...); sharing (R,) bool; cases (R, S) int; keys (S,).
        Returns {field: (R, S)} (`FIELDS` and "actions" (R, S, max_steps[, K]))."""
        count, num_starts = cases.shape
        rows = []
        for lo in range(0, count, self.batch_runs):
            runs = np.arange(lo, lo + self.batch_runs)
            runs = np.where(runs < count, runs, lo)  # padded with the batch's first run
            run_params = jax.tree.map(lambda x, i=runs: x[i], params)
            parts = []
            for first in range(0, num_starts, self.batch_starts):
                starts = np.arange(first, first + self.batch_starts)
                starts = np.where(starts < num_starts, starts, first)
                out = self._run(run_params, jnp.asarray(sharing[runs]),
                                jnp.asarray(cases[runs][:, starts], jnp.int32),
                                keys[starts])
                parts.append({k: np.asarray(v)[:, : min(self.batch_starts, num_starts - first)]
                              for k, v in jax.device_get(out).items()})
            rows.append({k: np.concatenate([p[k] for p in parts], axis=1)[: count - lo]
                         for k in parts[0]})
        out = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
        out["receiver_return"] = out.pop("return")
        out["receiver_crashed"] = out.pop("crashed")
        return out


def greedy_cases(sender_params: bandit.BanditParams, context: np.ndarray,
                 omega: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """(R, S) the learned senders' greedy cases: params leaves (R, ...), context (S, D),
    omega (R,), allowed (R, A) bool (the cases each sender may choose)."""
    choose = jax.jit(jax.vmap(bandit.greedy, in_axes=(0, None, 0, 0)))
    return np.asarray(choose(sender_params, jnp.asarray(context), jnp.asarray(omega),
                             jnp.asarray(allowed)))


# ------------------------------------------------------------------------------ highway-env
def start_scenario(s: Sequence[float], speed: Sequence[float], case: int,
                   sharing: bool) -> sc.Scenario:
    """The `Scenario` of a jittered start (the humans' s (m) and speeds (m/s), in slot order)
    with `scenario.CASES[case]`."""
    intent, trigger = sc.CASES[case]
    nominal = sc.Scenario.nominal(intent, trigger, sharing)
    return dataclasses.replace(
        nominal, longitudinal=nominal.longitudinal[:2] + tuple(float(x) for x in s),
        speeds=nominal.speeds[:2] + tuple(float(v) for v in speed))


def reference_episode(env, q_params, scenario: sc.Scenario, max_steps: int = sc.MAX_EPISODE_STEPS,
                      frames: bool = False) -> dict[str, Any]:
    """One greedy episode in highway-env (`IntentMergeEnv` `env`, reset to `scenario`), the
    Q-network in numpy (`train.networks.numpy_q_values`, one run's params).

    Returns {"receiver_return", "sender_return" (reward units), "receiver_crashed",
    "sender_crashed", "merged", "merge_step" (-1: none), "length", "actions" (list)}, and
    with `frames` "positions" (T + 1, 6, 2), "headings", "crashed" (`jaxmerge.render`'s
    arrays, from the reset to the end)."""
    from jaxmerge import render

    obs, _ = env.reset(options={"scenario": scenario})
    out = {"receiver_return": 0.0, "sender_return": 0.0, "receiver_crashed": False,
           "sender_crashed": False, "merged": False, "merge_step": -1, "actions": []}
    pictures = [render.from_highway_env(env)] if frames else []
    for _ in range(max_steps):
        action = int(np.argmax(numpy_q_values(q_params, obs)))
        obs, reward, terminated, truncated, info = env.step(action)
        out["actions"].append(action)
        out["receiver_return"] += float(reward)
        out["sender_return"] += float(info["sender_reward"])
        out["receiver_crashed"] |= bool(info["crashed"])
        out["sender_crashed"] |= bool(info["av2_crashed"])
        out["merged"], out["merge_step"] = bool(info["merged"]), int(info["merge_step"])
        if frames:
            pictures.append(render.from_highway_env(env))
        if terminated or truncated:
            break
    out["length"] = len(out["actions"])
    if frames:
        out.update(zip(("positions", "headings", "crashed"),
                       (np.stack(a) for a in zip(*pictures, strict=True)), strict=True))
    return out


def run_params_of(params, index: int):
    """Run `index`'s slice of run-stacked params (leaves (R, ...) -> (...)), as numpy."""
    return jax.tree.map(lambda x: np.asarray(x[index]), params)


def _played(actions) -> list[list[int]]:
    """The actions of an episode's steps, (steps, K) as lists: -1 rows (after its end) left
    out; `actions` (T,) or (T, K), or a list of the steps' actions."""
    actions = np.asarray(actions).reshape(len(actions), -1)
    return actions[actions[:, 0] >= 0].tolist()


def _paper_reference(env: IntentChoice, trainer, params, runs, pairs, starts,
                     max_steps: int) -> list[dict[str, Any]]:
    """The paper's scenario in highway-env: one `reference_episode` per (run, start, case)."""
    from jaxmerge.reference import IntentMergeEnv

    del env, trainer
    reference = IntentMergeEnv()
    out = [reference_episode(reference, run_params_of(params, r)["receiver"],
                             start_scenario(starts["s"][s], starts["speed"][s], case,
                                            runs[r]["sharing"]), max_steps)
           for r, s, case in pairs]
    reference.close()
    return out


def _layout_reference(env: IntentChoice, trainer, params, runs, pairs, starts,
                      max_steps: int) -> list[dict[str, Any]]:
    """A layout in highway-env: each run's starts (every checked run has as many) from their
    `layout.Episode`s (`MultiAgentMerge.start_episode` of the JAX start's key), replayed
    together (`train.agents.mapqn.reference.reference_episodes`)."""
    from train.agents.mapqn.reference import reference_episodes

    checked = list(dict.fromkeys(r for r, _, _ in pairs))
    episodes = [[env.env.start_episode(starts["keys"][s], [name for name, _ in env.cases[case]],
                                       [trigger for _, trigger in env.cases[case]],
                                       bool(runs[r]["sharing"]))
                 for q, s, case in pairs if q == r] for r in checked]
    receivers = jax.tree.map(lambda x: np.asarray(x)[np.asarray(checked)], params["receiver"])
    ref = reference_episodes(trainer.receiver, receivers, episodes, max_steps, senders=True)
    senders = env.layout.group_slices()["senders"]
    position = {r: 0 for r in checked}
    out = []
    for r, _, _ in pairs:
        i, e = checked.index(r), position[r]
        position[r] += 1
        out.append({"receiver_return": float(np.mean(ref["return"][i, e])),
                    "sender_return": float(np.mean(ref["sender_return"][i, e])),
                    "receiver_crashed": bool(np.any(ref["crashed"][i, e])),
                    "sender_crashed": bool(np.any(ref["vehicle_crashed"][i, e][senders])),
                    "actions": ref["actions"][i, e]})
    return out


def cross_check(env: IntentChoice, trainer, params, runs: Sequence[dict],
                cases: dict[int, np.ndarray], episodes: dict[int, dict[str, np.ndarray]],
                starts: dict[str, Any], num_starts: int, max_steps: int) -> dict[str, Any]:
    """The first `num_starts` starts of the given runs again in highway-env, each with the
    case of its JAX episode; per episode both simulators' returns.

    Args:
        env, trainer: the `IntentChoice` env and the runs' `Trainer`.
        params: the runs' result params, leaves (R, ...).
        cases: {run index: (S,) the case each start was played with}.
        episodes: {run index: {field: (S,)}} the JAX episodes.
    """
    pairs = [(r, s, int(run_cases[s])) for r, run_cases in cases.items()
             for s in range(min(num_starts, len(run_cases)))]
    if not pairs:
        return {"episodes": []}
    replay = _layout_reference if env.multi_agent else _paper_reference
    rows = []
    for (r, s, case), ref in zip(pairs, replay(env, trainer, params, runs, pairs, starts,
                                               max_steps), strict=True):
        jax_episode = {k: v[s] for k, v in episodes[r].items()}
        rows.append({"run": r, "start": s, "case": env.labels[case],
                     **{f"jax_{k}": float(jax_episode[k]) for k in ("receiver_return",
                                                                     "sender_return")},
                     **{f"reference_{k}": ref[k] for k in ("receiver_return",
                                                           "sender_return")},
                     "same_actions": _played(jax_episode["actions"]) == _played(ref["actions"]),
                     "same_crashes": (bool(jax_episode["receiver_crashed"]),
                                      bool(jax_episode["sender_crashed"]))
                     == (ref["receiver_crashed"], ref["sender_crashed"])})
    diff = np.array([[row["jax_receiver_return"] - row["reference_receiver_return"],
                      row["jax_sender_return"] - row["reference_sender_return"]] for row in rows])
    return {"episodes": rows, "count": len(rows),
            "max_abs_receiver_difference": float(np.max(np.abs(diff[:, 0]))),
            "max_abs_sender_difference": float(np.max(np.abs(diff[:, 1]))),
            "median_abs_receiver_difference": float(np.median(np.abs(diff[:, 0]))),
            "same_actions_share": float(np.mean([row["same_actions"] for row in rows])),
            "same_crashes_share": float(np.mean([row["same_crashes"] for row in rows]))}


# ------------------------------------------------------------------------------ the whole
def evaluate(env: IntentChoice, trainer, params, runs: Sequence[dict],
             config: ChoiceEvalConfig = ChoiceEvalConfig(),
             progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every run's episodes, the summaries and the highway-env cross-check; a JSON-ready
    dict (`eval.json`).

    Args:
        env: the `IntentChoice` env.
        trainer: the runs' `train.agents.intent_choice.train.Trainer` (their receivers'
            network).
        params: the runs' result params {"receiver", "sender"}, leaves (R, ...).
        runs: R dicts {"run", "seed", "sharing", "mode", "omega", "case", "group"}, the
            indices into params in "run".
        config: the settings.
        progress: called with a line of text now and then.
    """
    say = progress or (lambda _: None)
    timing: dict[str, float] = {}
    start_time = time.perf_counter()
    test = jittered_starts(env, config.num_starts, config.seed)
    validation = (jittered_starts(env, config.validation_starts, config.seed + 1)
                  if config.validation_starts else None)
    runner = EpisodeRunner(env, trainer, config.max_steps, config.batch_runs,
                           config.batch_starts)
    sharing = np.array([bool(run["sharing"]) for run in runs])
    by_mode = {mode: np.array([i for i, run in enumerate(runs) if run["mode"] == mode], int)
               for mode in ("learn", "paper", "fixed")}
    num_starts = config.num_starts

    def subset(index):
        return jax.tree.map(lambda x: x[index], params["receiver"])

    # The case of every (run, start): learned senders choose greedily from the contexts.
    cases: dict[int, np.ndarray] = {}
    learn = by_mode["learn"]
    if learn.size:
        omega = np.array([runs[i]["omega"] for i in learn], np.float32)
        arms = np.arange(env.num_arms)
        allowed = np.array([np.isin(arms, allowed_cases(runs[i], env.labels) or arms)
                            for i in learn])
        chosen = greedy_cases(jax.tree.map(lambda x: x[learn], params["sender"]),
                              test["context"], omega, allowed)
        cases.update({int(r): chosen[j] for j, r in enumerate(learn)})
    for r in by_mode["fixed"]:
        cases[int(r)] = np.full(num_starts, runs[r]["case"], np.int32)
    episodes: dict[int, dict[str, np.ndarray]] = {}
    played = np.array(sorted(cases), int)
    if played.size:
        out = runner(subset(played), sharing[played], np.stack([cases[r] for r in played]),
                     test["keys"])
        episodes.update({int(r): {k: v[j] for k, v in out.items()} for j, r in enumerate(played)})
    # The paper's runs play every case of every start: (cases, S) per field.
    paper_episodes: dict[int, dict[str, np.ndarray]] = {}
    paper = by_mode["paper"]
    if paper.size:
        per_case = [runner(subset(paper), sharing[paper],
                           np.full((paper.size, num_starts), k, np.int32), test["keys"])
                    for k in range(env.num_arms)]
        paper_episodes = {int(r): {k: np.stack([c[k][j] for c in per_case])
                                   for k in per_case[0]} for j, r in enumerate(paper)}
    validation_episodes: dict[int, dict[str, np.ndarray]] = {}
    fixed = by_mode["fixed"]
    if fixed.size and validation is not None:
        out = runner(subset(fixed), sharing[fixed],
                     np.stack([np.full(config.validation_starts, runs[r]["case"], np.int32)
                               for r in fixed]), validation["keys"])
        validation_episodes = {int(r): {k: v[j] for k, v in out.items()}
                               for j, r in enumerate(fixed)}
    timing["jax_s"] = time.perf_counter() - start_time
    count = sum(v["length"].size for d in (episodes, paper_episodes, validation_episodes)
                for v in d.values())
    say(f"evaluation: {len(runs)} runs on {num_starts} jittered starts in the JAX env "
        f"({count:,} episodes): {timing['jax_s']:.1f} s (with compilation)")

    reference = None
    if config.reference_starts:
        start_time = time.perf_counter()
        checked = {r: cases[r] for r in learn}
        checked.update({int(r): np.arange(num_starts) % env.num_arms for r in paper})
        jax_side = dict(episodes)
        jax_side.update({r: {k: v[np.arange(num_starts) % env.num_arms, np.arange(num_starts)]
                             for k, v in paper_episodes[r].items()} for r in paper_episodes})
        reference = cross_check(env, trainer, params, runs,
                                {int(r): checked[r] for r in checked}, jax_side, test,
                                config.reference_starts, config.max_steps)
        timing["reference_s"] = time.perf_counter() - start_time
        if reference["episodes"]:
            say(f"highway-env cross-check: {reference['count']} episodes, max |JAX - highway-env|"
                f" {reference['max_abs_receiver_difference']:.2e} (receiver's return), "
                f"{reference['max_abs_sender_difference']:.2e} (sender's), same actions in "
                f"{100 * reference['same_actions_share']:.0f} %: {timing['reference_s']:.1f} s")

    def listify(d):  # returns to 1e-5 (float32 episodes carry ~1e-6 of rounding anyway)
        return {str(r): {k: (np.round(v, 5) if np.issubdtype(np.asarray(v).dtype, np.floating)
                             else np.asarray(v)).tolist()
                         for k, v in fields.items() if k != "actions"}
                for r, fields in d.items()}

    evaluation = {
        **({} if not env.multi_agent else {"layout": env.layout.name}),
        "cases": list(env.labels),
        "paper_case_probabilities": env.case_probabilities.tolist(),
        "context_labels": list(env.context_labels),
        "config": dataclasses.asdict(config),
        "runs": [dict(run) for run in runs],
        "starts": {"context": test["context"].tolist(), "s": test["s"].tolist(),
                   "speed": test["speed"].tolist()},
        "cases_played": {str(r): np.asarray(c).tolist() for r, c in cases.items()},
        "episodes": listify(episodes),
        "paper_episodes": listify(paper_episodes),
        "validation_episodes": listify(validation_episodes),
        "reference": reference,
        "timing": timing,
    }
    evaluation["summary"] = summarise(evaluation)
    return evaluation


# ------------------------------------------------------------------------------ summaries
