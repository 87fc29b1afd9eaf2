"""The evaluation that answers the question: which intent should the sender share, and how
does that change with how much it cares about the merging car (omega)?

Runs (a seed in a scenario, one of three modes; `IntentChoice`):
- `learn` at each omega: the jointly trained sender (its bandit, greedy) and receiver;
- `paper`: a receiver trained on the paper's random intents, baseline (a);
- `fixed` case k: a receiver trained on case k only, baselines (b) and (c).

Every run is evaluated on the same `num_starts` jittered starts (common random numbers; the
evaluation's own key, apart from training's), each started with the case its sender picks
there (`learn`: argmax of the bandit's objective for the start's context; `fixed`: k;
`paper`: every case of the start, weighted as the paper draws them,
`env.PAPER_CASE_PROBABILITIES`), the receiver greedy (argmax Q), one episode each, in the JAX
env. Per episode: both cars' returns (reward units) and crashes.

Per scenario and omega (`summarise`), over seeds (each seed's mean over the starts is one
sample; 95 % bootstrap intervals, `train.stats`):
- the learned choice: how often it picks each case (overall, and against the context: the
  tercile of the one start offset whose bins' choices differ most, by mutual information),
  the sender's, the receiver's and the joint return (sender + omega receiver, the objective),
  AV 1's and AV 2's crash rates;
- (a) the paper's setting; (b) every fixed case; (c) the best fixed case, chosen on
  `validation_starts` other starts (a second evaluation key) by the mean objective over seeds,
  and, for comparison, the best on the evaluation starts themselves (chosen on the data it is
  scored on: biased upwards by the noise of the 10 means it maximises over);
- whether the best case depends on the start: the per-start best fixed case against the single
  best, cross-validated over the seeds (chosen on half of them, scored on the other half,
  both ways), so that the maximum's upward bias cancels.

Cross-check: the first `reference_starts` starts of every `learn` and `paper` run again in
highway-env (`jaxmerge.reference.IntentMergeEnv`, the start as an explicit `Scenario`, the
Q-network in numpy), each with the case its JAX episode had; their returns are compared with
the JAX episodes'.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from train import stats
from train.agents.intent_choice import bandit
from train.agents.intent_choice.env import PAPER_CASE_PROBABILITIES, IntentChoice, context_of
from train.evaluation import CASE_LABELS, greedy_episode
from train.networks import numpy_q_values

FIELDS = ("sender_return", "receiver_return", "sender_crashed", "receiver_crashed", "length",
          "merged")
HUMAN_LABELS = tuple(f"human {i + 1} ({'left' if lane % 2 == 0 else 'right'} lane, {s:g} m)"
                     for i, (lane, s, _) in enumerate(sc.HUMAN_STARTS))
CONTEXT_LABELS = tuple(f"{h}: start offset" for h in HUMAN_LABELS) + tuple(
    f"{h}: speed offset" for h in HUMAN_LABELS)
BIN_EDGES = (-1.0 / 3.0, 1.0 / 3.0)  # terciles of a context value in [-1, 1]
BIN_LABELS = ("low (< -1/3)", "middle", "high (> 1/3)")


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
    """`num` jittered starts from `seed`: {"keys": (num,) keys, "context": (num, 8), "s":
    (num, 4) the humans' s (m), "speed": (num, 4) their speeds (m/s)}."""
    keys = jax.random.split(jax.random.key(seed), num)
    params = env.env.default_params

    def one(key):
        state = env.env.reset_case(key, 0, params)[1]
        return context_of(state), state.vehicles.position[2:, 0], state.vehicles.speed[2:]

    context, s, speed = jax.device_get(jax.jit(jax.vmap(one))(keys))
    return {"keys": keys, "context": np.asarray(context), "s": np.asarray(s, np.float64),
            "speed": np.asarray(speed, np.float64)}


class EpisodeRunner:
    """Greedy receivers of R runs on S starts, each (run, start) with its own case, in
    compiled calls of `batch_runs` runs x `batch_starts` starts (one program whatever R and S:
    the last batches are padded).

    Args:
        env: the `IntentChoice` env (its base env runs the episodes).
        apply_fn: the receiver's `(params, obs (..., obs_dim)) -> (..., num_actions)`.
    """

    def __init__(self, env: IntentChoice, apply_fn: Callable, max_steps: int,
                 batch_runs: int, batch_starts: int):
        base = env.env
        self.batch_runs, self.batch_starts = batch_runs, batch_starts

        def one_run(params, sharing, cases, keys):
            env_params = base.default_params.replace(sharing=sharing)

            def one(case, key):
                obs, state = base.reset_case(key, case, env_params)
                return greedy_episode(base, apply_fn, params, obs, state, env_params, key,
                                      max_steps, sender=True)

            return jax.vmap(one)(cases, keys)

        self._run = jax.jit(jax.vmap(one_run, in_axes=(0, 0, 0, None)))

    def __call__(self, params, sharing: np.ndarray, cases: np.ndarray,
                 keys: jax.Array) -> dict[str, np.ndarray]:
        """params: leaves (R, ...); sharing (R,) bool; cases (R, S) int; keys (S,).
        Returns {field: (R, S)} (`FIELDS` and "actions" (R, S, max_steps))."""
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
                 omega: np.ndarray) -> np.ndarray:
    """(R, S) the learned senders' greedy cases: params leaves (R, ...), context (S, 8),
    omega (R,)."""
    choose = jax.jit(jax.vmap(bandit.greedy, in_axes=(0, None, 0)))
    return np.asarray(choose(sender_params, jnp.asarray(context), jnp.asarray(omega)))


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


def _run_params(params, index: int):
    return jax.tree.map(lambda x: np.asarray(x[index]), params)


def cross_check(params, runs: Sequence[dict], cases: dict[int, np.ndarray],
                episodes: dict[int, dict[str, np.ndarray]], starts: dict[str, Any],
                num_starts: int, max_steps: int) -> dict[str, Any]:
    """The first `num_starts` starts of the given runs again in highway-env, each with the
    case of its JAX episode; per episode both simulators' returns.

    Args:
        params: the runs' result params, leaves (R, ...).
        cases: {run index: (S,) the case each start was played with}.
        episodes: {run index: {field: (S,)}} the JAX episodes.
    """
    from jaxmerge.reference import IntentMergeEnv

    env = IntentMergeEnv()
    rows = []
    for r, run_cases in cases.items():
        receiver = _run_params(params, r)["receiver"]
        for s in range(min(num_starts, len(run_cases))):
            case = int(run_cases[s])
            scenario = start_scenario(starts["s"][s], starts["speed"][s], case, runs[r]["sharing"])
            ref = reference_episode(env, receiver, scenario, max_steps)
            jax_episode = {k: v[s] for k, v in episodes[r].items()}
            jax_actions = [int(a) for a in jax_episode["actions"] if a >= 0]
            rows.append({"run": r, "start": s, "case": CASE_LABELS[case],
                         **{f"jax_{k}": float(jax_episode[k]) for k in ("receiver_return",
                                                                         "sender_return")},
                         **{f"reference_{k}": ref[k] for k in ("receiver_return",
                                                               "sender_return")},
                         "same_actions": jax_actions == ref["actions"],
                         "same_crashes": (bool(jax_episode["receiver_crashed"]),
                                          bool(jax_episode["sender_crashed"]))
                         == (ref["receiver_crashed"], ref["sender_crashed"])})
    env.close()
    if not rows:
        return {"episodes": []}
    diff = np.array([[row["jax_receiver_return"] - row["reference_receiver_return"],
                      row["jax_sender_return"] - row["reference_sender_return"]] for row in rows])
    return {"episodes": rows, "count": len(rows),
            "max_abs_receiver_difference": float(np.max(np.abs(diff[:, 0]))),
            "max_abs_sender_difference": float(np.max(np.abs(diff[:, 1]))),
            "median_abs_receiver_difference": float(np.median(np.abs(diff[:, 0]))),
            "same_actions_share": float(np.mean([row["same_actions"] for row in rows])),
            "same_crashes_share": float(np.mean([row["same_crashes"] for row in rows]))}


# ------------------------------------------------------------------------------ the whole
def evaluate(env: IntentChoice, apply_fn: Callable, params, runs: Sequence[dict],
             config: ChoiceEvalConfig = ChoiceEvalConfig(),
             progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every run's episodes, the summaries and the highway-env cross-check; a JSON-ready
    dict (`eval.json`).

    Args:
        env: the `IntentChoice` env.
        apply_fn: the receiver's Q-network apply.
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
    runner = EpisodeRunner(env, apply_fn, config.max_steps, config.batch_runs,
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
        chosen = greedy_cases(jax.tree.map(lambda x: x[learn], params["sender"]),
                              test["context"], omega)
        cases.update({int(r): chosen[j] for j, r in enumerate(learn)})
    for r in by_mode["fixed"]:
        cases[int(r)] = np.full(num_starts, runs[r]["case"], np.int32)
    episodes: dict[int, dict[str, np.ndarray]] = {}
    played = np.array(sorted(cases), int)
    if played.size:
        out = runner(subset(played), sharing[played], np.stack([cases[r] for r in played]),
                     test["keys"])
        episodes.update({int(r): {k: v[j] for k, v in out.items()} for j, r in enumerate(played)})
    # The paper's runs play every case of every start: (10, S) per field.
    paper_episodes: dict[int, dict[str, np.ndarray]] = {}
    paper = by_mode["paper"]
    if paper.size:
        per_case = [runner(subset(paper), sharing[paper],
                           np.full((paper.size, num_starts), k, np.int32), test["keys"])
                    for k in range(bandit.NUM_ARMS)]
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
        checked.update({int(r): np.arange(num_starts) % bandit.NUM_ARMS for r in paper})
        jax_side = dict(episodes)
        jax_side.update({r: {k: v[np.arange(num_starts) % bandit.NUM_ARMS, np.arange(num_starts)]
                             for k, v in paper_episodes[r].items()} for r in paper_episodes})
        reference = cross_check(params, runs, {int(r): checked[r] for r in checked}, jax_side,
                                test, config.reference_starts, config.max_steps)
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
        "cases": list(CASE_LABELS),
        "paper_case_probabilities": PAPER_CASE_PROBABILITIES.tolist(),
        "context_labels": list(CONTEXT_LABELS),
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
def _interval(values) -> dict[str, float]:
    values = np.asarray(values, np.float64)
    ci = stats.mean_ci(values)
    return {"mean": ci.estimate, "low": ci.low, "high": ci.high, "method": ci.method,
            "seeds": int(values.size)}


def _per_seed(fields: dict[str, np.ndarray], omega: float) -> dict[str, float]:
    """One run's means over its episodes (any leading shape): returns, objective, crashes."""
    sender = np.asarray(fields["sender_return"], np.float64)
    receiver = np.asarray(fields["receiver_return"], np.float64)
    return {"sender_return": float(sender.mean()), "receiver_return": float(receiver.mean()),
            "objective": float((sender + omega * receiver).mean()),
            "receiver_crash_rate": float(np.mean(fields["receiver_crashed"])),
            "sender_crash_rate": float(np.mean(fields["sender_crashed"]))}


def _paper_per_seed(fields: dict[str, np.ndarray], omega: float) -> dict[str, float]:
    """The paper runs' expectations under its random intent: each case's mean over the
    starts, weighted by `PAPER_CASE_PROBABILITIES`."""
    per_case = [_per_seed({k: v[c] for k, v in fields.items()}, omega)
                for c in range(bandit.NUM_ARMS)]
    return {k: float(sum(p * row[k] for p, row in zip(PAPER_CASE_PROBABILITIES, per_case,
                                                          strict=True))) for k in per_case[0]}


METRICS = ("objective", "sender_return", "receiver_return", "receiver_crash_rate",
           "sender_crash_rate")


def _group(values: list[dict[str, float]]) -> dict[str, Any]:
    return {k: _interval([v[k] for v in values]) for k in METRICS}


def _mutual_information(bins: np.ndarray, choices: np.ndarray) -> float:
    """I(bin; choice) in bits, from the empirical joint distribution."""
    joint = np.zeros((len(BIN_LABELS), bandit.NUM_ARMS))
    np.add.at(joint, (bins, choices), 1.0)
    joint /= joint.sum()
    outer = joint.sum(1, keepdims=True) * joint.sum(0, keepdims=True)
    nonzero = joint > 0
    return float(np.sum(joint[nonzero] * np.log2(joint[nonzero] / outer[nonzero])))


def context_dependence(choices: np.ndarray, context: np.ndarray) -> dict[str, Any]:
    """How the learned choices (seeds, S) depend on the start (context (S, 8)): per context
    value, the mutual information between its tercile and the choice (pooled over seeds); for
    the one with the most, the choice shares per tercile; and the share of (seed, start)
    pairs whose choice is not their seed's most frequent one."""
    bins = np.digitize(context, BIN_EDGES)  # (S, 8) in 0..2
    info = [_mutual_information(np.broadcast_to(bins[:, j], choices.shape).ravel(),
                                choices.ravel()) for j in range(context.shape[1])]
    best = int(np.argmax(info))
    shares = []
    for b in range(len(BIN_LABELS)):
        picked = choices[:, bins[:, best] == b]
        counts = np.bincount(picked.ravel(), minlength=bandit.NUM_ARMS)
        shares.append((counts / max(picked.size, 1)).tolist())
    modal = np.array([np.bincount(row, minlength=bandit.NUM_ARMS).argmax() for row in choices])
    return {"mutual_information_bits": info, "feature": best,
            "feature_label": CONTEXT_LABELS[best], "bins": list(BIN_LABELS),
            "shares_by_bin": shares,
            "off_modal_share": float(np.mean(choices != modal[:, None])),
            "modal_case_per_seed": [CASE_LABELS[m] for m in modal]}


def start_dependence(objective: np.ndarray) -> dict[str, float]:
    """Does the best fixed case depend on the start? objective (cases, seeds, S): each fixed
    case's objective per seed and start. The per-start best case is chosen on half of the
    seeds and scored on the other half (both ways, averaged), and so is the single best case;
    returns their scores and the gain of the per-start choice (> 0: the start matters)."""
    num_seeds = objective.shape[1]
    if num_seeds < 2:
        return {"per_start_best": math.nan, "single_best": math.nan, "gain": math.nan}
    halves = (np.arange(num_seeds) < num_seeds // 2, np.arange(num_seeds) >= num_seeds // 2)
    per_start, single = [], []
    for pick, score in (halves, halves[::-1]):
        chosen_on = objective[:, pick].mean(1)  # (cases, S)
        scored_on = objective[:, score].mean(1)
        starts = np.arange(objective.shape[2])
        per_start.append(scored_on[chosen_on.argmax(0), starts].mean())
        single.append(scored_on[chosen_on.mean(1).argmax()].mean())
    return {"per_start_best": float(np.mean(per_start)), "single_best": float(np.mean(single)),
            "gain": float(np.mean(per_start) - np.mean(single))}


def summarise(evaluation: dict[str, Any]) -> dict[str, Any]:
    """Per scenario and omega: the learned choice against the baselines (module docstring),
    and the targets' check. Reads only `evaluation`'s JSON-ready fields, so a stored eval.json
    can be summarised again."""
    runs = evaluation["runs"]
    episodes = {int(r): {k: np.asarray(v) for k, v in f.items()}
                for r, f in evaluation["episodes"].items()}
    paper_episodes = {int(r): {k: np.asarray(v) for k, v in f.items()}
                      for r, f in evaluation["paper_episodes"].items()}
    validation = {int(r): {k: np.asarray(v) for k, v in f.items()}
                  for r, f in evaluation["validation_episodes"].items()}
    played = {int(r): np.asarray(c) for r, c in evaluation["cases_played"].items()}
    context = np.asarray(evaluation["starts"]["context"])
    omegas = sorted({run["omega"] for run in runs if run["mode"] == "learn"})
    out: dict[str, Any] = {}
    for sharing in sorted({bool(run["sharing"]) for run in runs}, reverse=True):
        scenario: dict[str, Any] = {"omegas": {}}
        mine = [i for i, run in enumerate(runs) if bool(run["sharing"]) == sharing]
        fixed = {k: [i for i in mine if runs[i]["mode"] == "fixed" and runs[i]["case"] == k]
                 for k in range(bandit.NUM_ARMS)}
        fixed = {k: v for k, v in fixed.items() if v}
        paper = [i for i in mine if runs[i]["mode"] == "paper"]
        for omega in omegas:
            row: dict[str, Any] = {"omega": omega}
            learned = [i for i in mine if runs[i]["mode"] == "learn" and runs[i]["omega"] == omega]
            if learned:
                choices = np.stack([played[i] for i in learned])
                counts = np.bincount(choices.ravel(), minlength=bandit.NUM_ARMS)
                row["learned"] = _group([_per_seed(episodes[i], omega) for i in learned])
                row["choice_shares"] = (counts / counts.sum()).tolist()
                row["context"] = context_dependence(choices, context)
            if paper:
                row["paper"] = _group([_paper_per_seed(paper_episodes[i], omega) for i in paper])
                # Every case played by the paper's receiver (trained on random intents).
                row["paper_by_case"] = {
                    CASE_LABELS[c]: _group([_per_seed({k: v[c] for k, v in
                                                       paper_episodes[i].items()}, omega)
                                            for i in paper]) for c in range(bandit.NUM_ARMS)}
            if fixed:
                row["fixed"] = {CASE_LABELS[k]: _group([_per_seed(episodes[i], omega) for i in v])
                                for k, v in fixed.items()}
                means = {k: row["fixed"][CASE_LABELS[k]]["objective"]["mean"] for k in fixed}
                row["best_fixed_on_evaluation"] = CASE_LABELS[max(means, key=means.get)]
                if validation:
                    chosen = {k: np.mean([_per_seed(validation[i], omega)["objective"]
                                          for i in v]) for k, v in fixed.items()}
                    row["best_fixed"] = CASE_LABELS[max(chosen, key=chosen.get)]
                    row["best_fixed_chosen_on"] = "validation starts"
                else:
                    row["best_fixed"] = row["best_fixed_on_evaluation"]
                    row["best_fixed_chosen_on"] = "evaluation starts"
                if len({len(v) for v in fixed.values()}) == 1 and len(fixed) > 1:
                    objective = np.stack([np.stack([
                        episodes[i]["sender_return"] + omega * episodes[i]["receiver_return"]
                        for i in v]) for v in fixed.values()])
                    row["start_dependence"] = start_dependence(objective)
            row["targets"] = targets(row, learned_runs=[_per_seed(episodes[i], omega)
                                                        for i in learned] if learned else None,
                                     paper_runs=[_paper_per_seed(paper_episodes[i], omega)
                                                 for i in paper] if paper else None)
            scenario["omegas"][str(omega)] = row
        out["sharing" if sharing else "no_sharing"] = scenario
    return out


TOLERANCE = 0.05  # the learned objective within 5 % of the best fixed case's
# The per-start best fixed case must beat the single best by more than this share of its
# objective for "the best case depends on the start": the split-half gains of a start-
# independent problem are of the order of the seeds' noise (+-0.02 at 10 seeds here, 0.5 %).
START_DEPENDENCE_MARGIN = 0.01


def targets(row: dict[str, Any], learned_runs, paper_runs) -> dict[str, Any]:
    """The issue's targets for one omega (point estimates, with the difference's 95 % CI
    where it says more): the learned objective >= the paper setting's; within 5 % of the best
    fixed case's (chosen on the validation starts); above every fixed case's where the best
    case depends on the start (a cross-validated gain above `START_DEPENDENCE_MARGIN` of the
    single best's objective); crash rates no worse than the paper setting's."""
    if "learned" not in row:
        return {}
    learned = row["learned"]
    out: dict[str, Any] = {}
    if "paper" in row:
        diff = stats.difference_ci([r["objective"] for r in learned_runs],
                                   [r["objective"] for r in paper_runs])
        out["objective_minus_paper"] = {"mean": diff.estimate, "low": diff.low,
                                        "high": diff.high}
        out["at_least_paper"] = learned["objective"]["mean"] >= row["paper"]["objective"]["mean"]
        for who in ("receiver", "sender"):
            name = f"{who}_crash_rate"
            out[f"{who}_crashes_no_worse_than_paper"] = (
                learned[name]["mean"] <= row["paper"][name]["mean"])
    if "best_fixed" in row:
        best = row["fixed"][row["best_fixed"]]["objective"]["mean"]
        out["best_fixed_objective"] = best
        out["within_5_percent_of_best_fixed"] = (
            learned["objective"]["mean"] >= best - TOLERANCE * abs(best))
        top = max(group["objective"]["mean"] for group in row["fixed"].values())
        dependence = row.get("start_dependence", {})
        depends = dependence.get("gain", 0.0) > START_DEPENDENCE_MARGIN * abs(
            dependence.get("single_best", 0.0))
        out["best_case_depends_on_start"] = bool(depends)
        out["above_every_fixed_case"] = learned["objective"]["mean"] > top
    return out


# ------------------------------------------------------------------------------ the report
def _ci(interval: dict[str, float], scale: float = 1.0, digits: int = 2) -> str:
    """"m [lo, hi]" of an `_interval` dict."""
    m, lo, hi = (scale * interval[k] for k in ("mean", "low", "high"))
    if math.isnan(lo):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _policy_row(name: str, group: dict[str, Any]) -> str:
    return (f"| {name} | {_ci(group['objective'])} | {_ci(group['sender_return'])} | "
            f"{_ci(group['receiver_return'])} | {_ci(group['receiver_crash_rate'], 100, 1)} | "
            f"{_ci(group['sender_crash_rate'], 100, 1)} |")


def _top_choices(shares: Sequence[float], count: int = 3) -> str:
    order = np.argsort(shares)[::-1]
    return ", ".join(f"{CASE_LABELS[k]} {100 * shares[k]:.0f} %" for k in order[:count]
                     if shares[k] > 0)


def markdown(evaluation: dict[str, Any]) -> str:
    """intent_choice.md: the tables of `evaluation["summary"]`, with how they were made."""
    summary = evaluation["summary"]
    config = evaluation["config"]
    seeds = sorted({run["seed"] for run in evaluation["runs"]})
    lines = [
        "# The sender chooses its intent: which intent to share, per omega",
        "",
        f"{len(seeds)} seeds; every run evaluated on the same {config['num_starts']} jittered "
        "starts (the evaluation's own key); objective = sender's return + omega x receiver's "
        "return; mean over seeds [95 % bootstrap CI over seeds, `train.stats.mean_ci`]; "
        "returns in reward units per episode; crash % = share of episodes.",
    ]
    for scenario, block in summary.items():
        title = "with intent sharing" if scenario == "sharing" else "without intent sharing"
        rows = list(block["omegas"].values())
        lines += ["", f"## {title.capitalize()}", "", "### What the sender learns", "",
                  "| omega | most chosen cases (share of seed x start pairs) | each seed's most "
                  "frequent case | pairs off their seed's most frequent case | the start value "
                  "the choice depends on most (mutual information) |", "|---|---|---|---|---|"]
        for row in rows:
            if "learned" not in row:
                continue
            ctx = row["context"]
            per_seed = {c: ctx["modal_case_per_seed"].count(c)
                        for c in dict.fromkeys(ctx["modal_case_per_seed"])}
            lines.append(
                f"| {row['omega']:g} | {_top_choices(row['choice_shares'])} | "
                + ", ".join(f"{c} ({n})" for c, n in per_seed.items())
                + f" | {100 * ctx['off_modal_share']:.1f} % | {ctx['feature_label']} "
                f"({max(ctx['mutual_information_bits']):.3f} bits) |")
        lines += ["", "### The learned choice against the baselines", "",
                  "| omega | policy | objective | sender's return | receiver's return | "
                  "AV 1 crash % | AV 2 crash % |", "|---|---|---|---|---|---|---|"]
        for row in rows:
            omega = f"{row['omega']:g}"
            if "learned" in row:
                lines.append(_policy_row(f"{omega} | **learned choice**", row["learned"]))
            if "paper" in row:
                lines.append(_policy_row(f"{omega} | (a) paper: intent at random",
                                         row["paper"]))
            if "best_fixed" in row:
                best = row["best_fixed"]
                lines.append(_policy_row(f"{omega} | (c) best fixed case, {best} (chosen on "
                                         f"the {row['best_fixed_chosen_on']})",
                                         row["fixed"][best]))
                other = row["best_fixed_on_evaluation"]
                if other != best:
                    lines.append(_policy_row(f"{omega} | best fixed case on the evaluation "
                                             f"starts, {other} (optimistic)",
                                             row["fixed"][other]))
        if rows and "paper_by_case" in rows[0]:
            omegas = [row["omega"] for row in rows]
            lines += ["", "### Every case with the paper's receiver (trained on random intents)",
                      "", "| case | sender's return | receiver's return | "
                      + " | ".join(f"objective, omega {w:g}" for w in omegas) + " |",
                      "|---|---|---|" + "---|" * len(omegas)]
            for label, group in rows[0]["paper_by_case"].items():
                lines.append(f"| {label} | {_ci(group['sender_return'])} | "
                             f"{_ci(group['receiver_return'])} | " + " | ".join(
                                 _ci(row["paper_by_case"][label]["objective"]) for row in rows)
                             + " |")
        if rows and "fixed" in rows[0]:
            omegas = [row["omega"] for row in rows]
            lines += ["", "### (b) Every fixed case, its own receiver", "",
                      "| case | sender's return | receiver's return | "
                      + " | ".join(f"objective, omega {w:g}" for w in omegas)
                      + " | AV 1 crash % | AV 2 crash % |",
                      "|---|---|---|" + "---|" * len(omegas) + "---|---|"]
            for label, group in rows[0]["fixed"].items():
                objectives = [_ci(row["fixed"][label]["objective"]) for row in rows]
                lines.append(f"| {label} | {_ci(group['sender_return'])} | "
                             f"{_ci(group['receiver_return'])} | " + " | ".join(objectives)
                             + f" | {_ci(group['receiver_crash_rate'], 100, 1)} | "
                             f"{_ci(group['sender_crash_rate'], 100, 1)} |")
            lines += ["", "### Does the best fixed case depend on the start?", "",
                      "Each start's best fixed case against the single best one, both chosen "
                      "on half of the seeds and scored on the other half (both ways): a gain "
                      f"above {100 * START_DEPENDENCE_MARGIN:g} % of the single best's objective "
                      "says the best case differs from start to start beyond the seeds' "
                      "noise.", "", "| omega | single best | per-start best | gain |",
                      "|---|---|---|---|"]
            for row in rows:
                dep = row.get("start_dependence")
                if dep:
                    lines.append(f"| {row['omega']:g} | {dep['single_best']:.3f} | "
                                 f"{dep['per_start_best']:.3f} | {dep['gain']:+.3f} |")
        learned_rows = [row for row in rows if "learned" in row]
        if learned_rows:
            ctx0 = learned_rows[0]["context"]
            lines += ["", "### The choice against the start", "",
                      "Per omega, the start value whose terciles' choices differ most (mutual "
                      "information, pooled over seeds), and the choices in each tercile.", "",
                      "| omega | start value | " + " | ".join(ctx0["bins"]) + " |",
                      "|---|---|" + "---|" * len(ctx0["bins"])]
            for row in learned_rows:
                ctx = row["context"]
                lines.append(f"| {row['omega']:g} | {ctx['feature_label']} | "
                             + " | ".join(_top_choices(s, 2) for s in ctx["shares_by_bin"])
                             + " |")
            lines += ["", "### Targets", "",
                      "| omega | learned >= paper (difference [95 % CI]) | within 5 % of the "
                      "best fixed case | best case depends on the start / learned above every "
                      "fixed case | AV 1 crashes <= paper | AV 2 crashes <= paper |",
                      "|---|---|---|---|---|---|"]
            for row in learned_rows:
                t = row["targets"]

                def yes(key, t=t):
                    return "n/a" if key not in t else ("yes" if t[key] else "**no**")
                diff = t.get("objective_minus_paper")
                diff_text = (f" ({diff['mean']:+.3f} [{diff['low']:+.3f}, {diff['high']:+.3f}])"
                             if diff else "")
                lines.append(
                    f"| {row['omega']:g} | {yes('at_least_paper')}{diff_text} | "
                    f"{yes('within_5_percent_of_best_fixed')} | "
                    f"{yes('best_case_depends_on_start')} / "
                    + (yes("above_every_fixed_case") if t.get("best_case_depends_on_start")
                       else "not required") + " | "
                    f"{yes('receiver_crashes_no_worse_than_paper')} | "
                    f"{yes('sender_crashes_no_worse_than_paper')} |")
    reference = evaluation.get("reference")
    if reference and reference.get("episodes"):
        lines += ["", "## The same policies in highway-env", "",
                  f"{reference['count']} episodes (the first {config['reference_starts']} "
                  "starts of every learning and paper run, each with its JAX episode's case): "
                  f"same action sequence in {100 * reference['same_actions_share']:.0f} %, "
                  f"same crashes in {100 * reference['same_crashes_share']:.0f} %; |JAX - "
                  f"highway-env| of the receiver's return: median "
                  f"{reference['median_abs_receiver_difference']:.1e}, max "
                  f"{reference['max_abs_receiver_difference']:.1e}; of the sender's: max "
                  f"{reference['max_abs_sender_difference']:.1e}."]
    lines += ["", "How: the learned sender picks the case with the largest predicted objective "
              "for each start's context (greedy, no exploration); the paper runs play every "
              "case of every start, weighted as the paper draws them (IDLE 1/4, each other case "
              "1/12); each fixed case is played by the receiver trained for it; (c) is chosen "
              "by the mean objective over seeds on the validation starts (another key), so "
              "its row is not biased by the choice; the 'optimistic' row is chosen on the "
              "evaluation starts themselves. Crash rates: each seed's share of episodes, then "
              "the mean over seeds."]
    return "\n".join(lines) + "\n"


def trajectory_panels(evaluation: dict[str, Any], params) -> list[list[dict]] | None:
    """The trajectory picture's panels: one start of one seed, replayed in highway-env under
    the most selfish omega's learned choice, the most cooperative one's (a seed whose two
    senders differ in their most frequent case, on a start where each plays it), and the
    cooperative omega's best fixed case with its own receiver; each up to AV 1's merge (its
    end without one)."""
    from jaxmerge.reference import IntentMergeEnv

    runs = evaluation["runs"]
    learned = [r for r in runs if r["mode"] == "learn"]
    if not learned:
        return None
    omegas = sorted({r["omega"] for r in learned})
    low, high = omegas[0], omegas[-1]
    played = {int(k): np.asarray(v) for k, v in evaluation["cases_played"].items()}
    starts = evaluation["starts"]
    def modal(run):
        return int(np.bincount(played[run], minlength=bandit.NUM_ARMS).argmax())

    # A seed whose selfish and cooperative senders differ in their most frequent case (else
    # in any case), and a start where each plays its most frequent one (else where they differ).
    candidates = []  # (rank, sharing, seed, (selfish run, cooperative run), start)
    for sharing in (True, False):
        for seed in sorted({r["seed"] for r in learned}):
            pair = [next((r["run"] for r in learned if r["seed"] == seed and r["omega"] == w
                          and bool(r["sharing"]) == sharing), None) for w in (low, high)]
            if None in pair:
                continue
            typical = np.nonzero((played[pair[0]] == modal(pair[0]))
                                 & (played[pair[1]] == modal(pair[1])))[0]
            differ = np.nonzero(played[pair[0]] != played[pair[1]])[0]
            if modal(pair[0]) != modal(pair[1]) and typical.size:
                candidates.append((0, sharing, seed, pair, int(typical[0])))
            elif differ.size:
                candidates.append((1, sharing, seed, pair, int(differ[0])))
            else:
                candidates.append((2, sharing, seed, pair, 0))
    _, sharing, seed, (selfish, cooperative), start = min(candidates, key=lambda c: c[0])
    episodes = [(f"omega {low:g}, learned", selfish, int(played[selfish][start])),
                (f"omega {high:g}, learned", cooperative, int(played[cooperative][start]))]
    best = evaluation.get("summary", {}).get("sharing" if sharing else "no_sharing", {}).get(
        "omegas", {}).get(str(high), {}).get("best_fixed")
    if best is not None:  # the cooperative omega's best fixed case, with its own receiver
        case = CASE_LABELS.index(best)
        run = next((r["run"] for r in runs if r["mode"] == "fixed" and r["case"] == case
                    and r["seed"] == seed and bool(r["sharing"]) == sharing), None)
        if run is not None:
            episodes.append((f"omega {high:g}, best fixed case (own receiver)", run, case))
    env = IntentMergeEnv()
    row = []
    for label, run, case in episodes:
        scenario = start_scenario(starts["s"][start], starts["speed"][start], case, sharing)
        episode = reference_episode(env, _run_params(params, run)["receiver"], scenario,
                                    frames=True)
        end = episode["merge_step"] + 1 if episode["merge_step"] >= 0 else episode["length"] + 1
        outcome = (f"AV 1 merges at step {episode['merge_step']}" if episode["merge_step"] >= 0
                   else "no merge") + (", AV 1 crashes" if episode["receiver_crashed"] else "")
        row.append({"title": f"{label}: {CASE_LABELS[case]}; {outcome}; returns AV 2 "
                             f"{episode['sender_return']:.2f}, AV 1 "
                             f"{episode['receiver_return']:.2f} (seed {seed}, start {start})",
                    **{k: episode[k][:end] for k in ("positions", "headings", "crashed")}})
    env.close()
    return [[panel] for panel in row]


def training_choices(metrics: dict[str, np.ndarray], runs: Sequence[dict]) -> dict[str, list]:
    """{group label: (T, NUM_ARMS) finished training episodes per iteration and case, summed
    over the group's runs} of the learning runs, from a phase's per-iteration metrics."""
    counts = np.asarray(metrics["case_counts"])  # (R, T, NUM_ARMS)
    learned = [(i, r) for i, r in enumerate(runs) if r["mode"] == "learn"]
    groups = list(dict.fromkeys((r["group"], bool(r["sharing"])) for _, r in learned))
    return {group + ("" if sharing else ", no sharing"): counts[
        [i for i, r in learned if (r["group"], bool(r["sharing"])) == (group, sharing)]].sum(
            0).astype(int).tolist() for group, sharing in groups}


def write_report(out, evaluation: dict[str, Any], params) -> str:
    """intent_choice.md, choices.png, sender_learning.png (from `evaluation`'s
    "training_choices", where present), trajectory.png; returns a short text summary."""
    from pathlib import Path

    from jaxmerge import render
    from train import plots

    out = Path(out)
    text = markdown(evaluation)
    (out / "intent_choice.md").write_text(text)
    plots.intent_choice_figure(out / "choices.png", evaluation["summary"], list(CASE_LABELS))
    learning = evaluation.get("training_choices")
    if learning:
        plots.sender_learning(out / "sender_learning.png", list(learning.values()),
                              list(learning), list(CASE_LABELS))
    panels = trajectory_panels(evaluation, params)
    if panels is not None:
        render.figure2(panels).savefig(out / "trajectory.png")
    return "\n".join(line for line in text.splitlines()
                     if line.startswith("| ") and "learned choice" in line)
