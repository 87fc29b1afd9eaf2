"""The evaluation's figures over seeds (`train.agents.intent_choice.evaluate` runs the episodes).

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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from train import stats

BIN_EDGES = (-1.0 / 3.0, 1.0 / 3.0)  # terciles of a context value in [-1, 1]
BIN_LABELS = ("low (< -1/3)", "middle", "high (> 1/3)")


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


def _paper_per_seed(fields: dict[str, np.ndarray], omega: float,
                    probabilities: Sequence[float]) -> dict[str, float]:
    """The paper runs' expectations under the layout's random draw: each case's mean over the
    starts (fields (cases, S)), weighted by the draw's `probabilities` (cases,)."""
    per_case = [_per_seed({k: v[c] for k, v in fields.items()}, omega)
                for c in range(len(probabilities))]
    return {k: float(sum(p * row[k] for p, row in zip(probabilities, per_case, strict=True)))
            for k in per_case[0]}


METRICS = ("objective", "sender_return", "receiver_return", "receiver_crash_rate",
           "sender_crash_rate")


def _group(values: list[dict[str, float]]) -> dict[str, Any]:
    return {k: _interval([v[k] for v in values]) for k in METRICS}


def _mutual_information(bins: np.ndarray, choices: np.ndarray, num_cases: int) -> float:
    """I(bin; choice) in bits, from the empirical joint distribution."""
    joint = np.zeros((len(BIN_LABELS), num_cases))
    np.add.at(joint, (bins, choices), 1.0)
    joint /= joint.sum()
    outer = joint.sum(1, keepdims=True) * joint.sum(0, keepdims=True)
    nonzero = joint > 0
    return float(np.sum(joint[nonzero] * np.log2(joint[nonzero] / outer[nonzero])))


def context_dependence(choices: np.ndarray, context: np.ndarray, labels: Sequence[str],
                       context_labels: Sequence[str]) -> dict[str, Any]:
    """How the learned choices (seeds, S) depend on the start (context (S, D)): per context
    value, the mutual information between its tercile and the choice (pooled over seeds); for
    the one with the most, the choice shares per tercile; and the share of (seed, start)
    pairs whose choice is not their seed's most frequent one. `labels`: the cases',
    `context_labels`: the D context values'."""
    num_cases = len(labels)
    bins = np.digitize(context, BIN_EDGES)  # (S, D) in 0..2
    info = [_mutual_information(np.broadcast_to(bins[:, j], choices.shape).ravel(),
                                choices.ravel(), num_cases) for j in range(context.shape[1])]
    best = int(np.argmax(info))
    shares = []
    for b in range(len(BIN_LABELS)):
        picked = choices[:, bins[:, best] == b]
        counts = np.bincount(picked.ravel(), minlength=num_cases)
        shares.append((counts / max(picked.size, 1)).tolist())
    modal = np.array([np.bincount(row, minlength=num_cases).argmax() for row in choices])
    return {"mutual_information_bits": info, "feature": best,
            "feature_label": context_labels[best], "bins": list(BIN_LABELS),
            "shares_by_bin": shares,
            "off_modal_share": float(np.mean(choices != modal[:, None])),
            "modal_case_per_seed": [labels[m] for m in modal]}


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
    labels, context_labels = evaluation["cases"], evaluation["context_labels"]
    num_cases, weights = len(labels), evaluation["paper_case_probabilities"]
    omegas = sorted({run["omega"] for run in runs if run["mode"] == "learn"})
    out: dict[str, Any] = {}
    for sharing in sorted({bool(run["sharing"]) for run in runs}, reverse=True):
        scenario: dict[str, Any] = {"omegas": {}}
        mine = [i for i, run in enumerate(runs) if bool(run["sharing"]) == sharing]
        fixed = {k: [i for i in mine if runs[i]["mode"] == "fixed" and runs[i]["case"] == k]
                 for k in range(num_cases)}
        fixed = {k: v for k, v in fixed.items() if v}
        paper = [i for i in mine if runs[i]["mode"] == "paper"]
        for omega in omegas:
            row: dict[str, Any] = {"omega": omega}
            learned = [i for i in mine if runs[i]["mode"] == "learn" and runs[i]["omega"] == omega]
            if learned:
                choices = np.stack([played[i] for i in learned])
                counts = np.bincount(choices.ravel(), minlength=num_cases)
                row["learned"] = _group([_per_seed(episodes[i], omega) for i in learned])
                row["choice_shares"] = (counts / counts.sum()).tolist()
                row["context"] = context_dependence(choices, context, labels, context_labels)
            if paper:
                row["paper"] = _group([_paper_per_seed(paper_episodes[i], omega, weights)
                                       for i in paper])
                # Every case played by the paper's receiver (trained on random intents).
                row["paper_by_case"] = {
                    labels[c]: _group([_per_seed({k: v[c] for k, v in
                                                  paper_episodes[i].items()}, omega)
                                       for i in paper]) for c in range(num_cases)}
            if fixed:
                row["fixed"] = {labels[k]: _group([_per_seed(episodes[i], omega) for i in v])
                                for k, v in fixed.items()}
                means = {k: row["fixed"][labels[k]]["objective"]["mean"] for k in fixed}
                row["best_fixed_on_evaluation"] = labels[max(means, key=means.get)]
                if validation:
                    chosen = {k: np.mean([_per_seed(validation[i], omega)["objective"]
                                          for i in v]) for k, v in fixed.items()}
                    row["best_fixed"] = labels[max(chosen, key=chosen.get)]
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
                                     paper_runs=[_paper_per_seed(paper_episodes[i], omega,
                                                                 weights)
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
    """The targets set for the sender's choice, for one omega (point estimates, with the
    difference's 95 % CI where it says more): the learned objective >= the paper setting's;
    within 5 % of the best fixed case's (chosen on the validation starts); above every fixed
    case's where the best case depends on the start (a cross-validated gain above
    `START_DEPENDENCE_MARGIN` of the single best's objective); crash rates no worse than the
    paper setting's."""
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
def training_choices(metrics: dict[str, np.ndarray], runs: Sequence[dict]) -> dict[str, list]:
    """{group label: (T, cases) finished training episodes per iteration and case, summed
    over the group's runs} of the learning runs, from a phase's per-iteration metrics."""
    counts = np.asarray(metrics["case_counts"])  # (R, T, cases)
    learned = [(i, r) for i, r in enumerate(runs) if r["mode"] == "learn"]
    groups = list(dict.fromkeys((r["group"], bool(r["sharing"])) for _, r in learned))
    return {group + ("" if sharing else ", no sharing"): counts[
        [i for i, r in learned if (r["group"], bool(r["sharing"])) == (group, sharing)]].sum(
            0).astype(int).tolist() for group, sharing in groups}


