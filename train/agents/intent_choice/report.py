"""The evaluation's tables and figures: `intent_choice.md` (`markdown`), `choices.png`,
`sender_learning.png` and `trajectory.png` (`write_report`), from `evaluate`'s dict and its
`summary.summarise`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from train.agents.intent_choice.evaluate import reference_episode, run_params_of, start_scenario
from train.agents.intent_choice.summary import START_DEPENDENCE_MARGIN
from train.run_folder import atomic_write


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


def _top_choices(shares: Sequence[float], labels: Sequence[str], count: int = 3) -> str:
    order = np.argsort(shares)[::-1]
    return ", ".join(f"{labels[k]} {100 * shares[k]:.0f} %" for k in order[:count]
                     if shares[k] > 0)


def markdown(evaluation: dict[str, Any]) -> str:
    """intent_choice.md: the tables of `evaluation["summary"]`, with how they were made."""
    summary = evaluation["summary"]
    config = evaluation["config"]
    seeds = sorted({run["seed"] for run in evaluation["runs"]})
    labels, layout = evaluation["cases"], evaluation.get("layout")
    # Who crashes: the paper's two cars by name; a layout's as "a receiver" and "a sender".
    receiver, sender = ("AV 1", "AV 2") if layout is None else ("receiver", "sender")
    lines = [
        "# The sender chooses its intent: which intent to share, per omega"
        + ("" if layout is None else f" (layout {layout})"),
        "",
        f"{len(seeds)} seeds; every run evaluated on the same {config['num_starts']} jittered "
        "starts (the evaluation's own key); objective = sender's return + omega x receiver's "
        "return" + ("" if layout is None else " (each the mean over the layout's senders, "
                    "and over its receivers; a crash % counts the episodes in which one of "
                    "them crashed)")
        + "; mean over seeds [95 % bootstrap CI over seeds, `train.stats.mean_ci`]; "
        "returns in reward units per episode; crash % = share of episodes.",
    ]
    restricted = sorted({run["cases"] for run in evaluation["runs"] if run.get("cases")})
    if restricted:
        lines += ["", "The learning senders choose among " + "; ".join(
            c.replace("+", ", ") if layout is None else c for c in restricted)
            + " only (`--cases`); the baselines are the paper's random intent over all "
            + ("ten" if len(labels) == 10 else str(len(labels))) + " cases and every fixed "
            "case."]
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
                f"| {row['omega']:g} | {_top_choices(row['choice_shares'], labels)} | "
                + ", ".join(f"{c} ({n})" for c, n in per_seed.items())
                + f" | {100 * ctx['off_modal_share']:.1f} % | {ctx['feature_label']} "
                f"({max(ctx['mutual_information_bits']):.3f} bits) |")
        lines += ["", "### The learned choice against the baselines", "",
                  "| omega | policy | objective | sender's return | receiver's return | "
                  f"{receiver} crash % | {sender} crash % |", "|---|---|---|---|---|---|---|"]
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
                      + f" | {receiver} crash % | {sender} crash % |",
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
                             + " | ".join(_top_choices(s, labels, 2)
                                          for s in ctx["shares_by_bin"])
                             + " |")
            lines += ["", "### Targets", "",
                      "| omega | learned >= paper (difference [95 % CI]) | within 5 % of the "
                      "best fixed case | best case depends on the start / learned above every "
                      f"fixed case | {receiver} crashes <= paper | {sender} crashes <= paper |",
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
              "case of every start, weighted as the "
              + ("paper draws them (IDLE 1/4, each other case 1/12)" if layout is None
                 else f"layout {layout} draws them (`Layout.case_weights`)")
              + "; each fixed case is played by the receiver trained for it; (c) is chosen "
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
    if not learned or evaluation.get("layout") is not None:  # drawn on the paper's layout
        return None
    omegas = sorted({r["omega"] for r in learned})
    low, high = omegas[0], omegas[-1]
    played = {int(k): np.asarray(v) for k, v in evaluation["cases_played"].items()}
    starts, labels = evaluation["starts"], evaluation["cases"]

    def modal(run):
        return int(np.bincount(played[run], minlength=len(labels)).argmax())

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
        case = labels.index(best)
        run = next((r["run"] for r in runs if r["mode"] == "fixed" and r["case"] == case
                    and r["seed"] == seed and bool(r["sharing"]) == sharing), None)
        if run is not None:
            episodes.append((f"omega {high:g}, best fixed case (own receiver)", run, case))
    env = IntentMergeEnv()
    row = []
    for label, run, case in episodes:
        scenario = start_scenario(starts["s"][start], starts["speed"][start], case, sharing)
        episode = reference_episode(env, run_params_of(params, run)["receiver"], scenario,
                                    frames=True)
        end = episode["merge_step"] + 1 if episode["merge_step"] >= 0 else episode["length"] + 1
        outcome = (f"AV 1 merges at step {episode['merge_step']}" if episode["merge_step"] >= 0
                   else "no merge") + (", AV 1 crashes" if episode["receiver_crashed"] else "")
        row.append({"title": f"{label}: {labels[case]}; {outcome}; returns AV 2 "
                             f"{episode['sender_return']:.2f}, AV 1 "
                             f"{episode['receiver_return']:.2f} (seed {seed}, start {start})",
                    **{k: episode[k][:end] for k in ("positions", "headings", "crashed")}})
    env.close()
    return [[panel] for panel in row]


def write_report(out, evaluation: dict[str, Any], params) -> str:
    """intent_choice.md, choices.png, sender_learning.png (from `evaluation`'s
    "training_choices", where present), trajectory.png; returns a short text summary."""
    from pathlib import Path

    from jaxmerge import render
    from train import plots

    out = Path(out)
    text = markdown(evaluation)
    atomic_write(out / "intent_choice.md", text)
    labels = list(evaluation["cases"])
    plots.intent_choice_figure(out / "choices.png", evaluation["summary"], labels)
    learning = evaluation.get("training_choices")
    if learning:
        plots.sender_learning(out / "sender_learning.png", list(learning.values()),
                              list(learning), labels)
    panels = trajectory_panels(evaluation, params)
    if panels is not None:
        plots.save_figure(render.figure2(panels), out / "trajectory.png", dpi="figure")
    return "\n".join(line for line in text.splitlines()
                     if line.startswith("| ") and "learned choice" in line)
