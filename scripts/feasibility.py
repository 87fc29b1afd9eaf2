"""Print and write the scenario's feasibility figures (constraints 1 and 2, docs/scenario.md).

(a) per case, AV 2's collision-free rate over `--starts` jittered starts with AV 1 held on
    the ramp for 20 policy steps;
(b) from the nominal start, over the open-loop receiver plans: per case the best plan, its
    score and how it merges; per intent (a receiver told the intent, not the trigger) the best
    plan; the best single plan for all intents; the value of knowing the intent (and the case).

Writes `<out>.json` (every figure), `<out>.md` (the tables of docs/scenario.md) and, with (b),
`<out>.scores.json` (every plan's score in every case). The logic is in
`jaxmerge.planning.feasibility`, shared with `tests/test_feasibility.py`.

    python scripts/feasibility.py                      # 200 starts, 4 speed steps: ~30-60 min
    python scripts/feasibility.py --starts 20 --speed-steps 3 --out /tmp/feasibility  # quicker
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import time

import numpy as np
from tqdm import tqdm

from jaxmerge import scenario as sc
from jaxmerge.planning import feasibility as fz


def _cases(desc: str):
    """`scenario.CASES` with a progress bar (on a terminal; each case takes minutes)."""
    return tqdm(sc.CASES, desc=desc, unit="case", disable=None)


def safety_figures(placement: fz.Placement, starts: int, seed: int) -> list[dict]:
    # One case at a time for the progress bar: a case's starts do not depend on the others.
    results = [r for case in _cases("(a) AV 2's collisions")
               for r in fz.sender_safety(placement, starts, seed, cases=(case,))]
    return [{"case": fz.case_name(r.case), "starts": r.starts, "collisions": r.crashes,
             "collision_free_rate": r.collision_free_rate} for r in results]


def _lead(x: float) -> float | None:
    return None if math.isnan(x) else x


def plan_figures(placement: fz.Placement, speed_steps: int) -> dict:
    plans = fz.receiver_plans(speed_steps)
    table = [row for case in _cases(f"(b) {len(plans)} receiver plans")
             for row in fz.score_table(placement, plans, (case,))]
    scores = np.array([[o.score for o in row] for row in table])
    per_case = fz.case_value(scores, sc.CASES)
    per_intent = fz.intent_value(scores, sc.CASES)
    cases = []
    for c, case in enumerate(sc.CASES):
        best, common = table[c][per_case.best[c]], table[c][per_intent.common]
        cases.append({
            "case": fz.case_name(case), "weight": float(per_case.weights[c]),
            "best_plan": fz.describe_plan(plans[per_case.best[c]], best.steps),
            "best_score": best.score, "best_merge_step": best.merge_step,
            "best_lead_m": _lead(best.lead), "sender_step": best.sender_step,
            "best_crashed": best.crashed,
            "figure2_behaviour": fz.figure2_behaviour(case, best),
            "common_score": common.score, "common_merge_step": common.merge_step,
            "common_lead_m": _lead(common.lead), "common_crashed": common.crashed,
        })
    intents = []
    for i, intent in enumerate(per_intent.labels):
        rows = [c for c, (name, _) in enumerate(sc.CASES) if name == intent]
        best = plans[per_intent.best[i]]
        intents.append({
            "intent": intent, "weight": float(per_intent.weights[i]),
            "best_plan": fz.describe_plan(best, max(table[c][per_intent.best[i]].steps
                                                    for c in rows)),
            "best_score": float(per_intent.best_scores[i]),
            "common_score": float(per_intent.common_scores[i]),
        })
    return {
        "plans": len(plans), "speed_steps": speed_steps,
        "common_plan": fz.describe_plan(plans[per_intent.common]),
        "intent": {"informed": per_intent.informed, "uninformed": per_intent.uninformed,
                   "value": per_intent.value,
                   "pair_regrets": {"/".join(k): v
                                    for k, v in per_intent.pair_regrets().items()}},
        "case": {"informed": per_case.informed, "uninformed": per_case.uninformed,
                 "value": per_case.value,
                 "min_cross_intent_regret": fz.min_cross_intent_regret(per_case, sc.CASES)},
        "cases": cases, "intents": intents,
        "score_table": {"plans": [fz.describe_plan(p) for p in plans],
                        "cases": [fz.case_name(c) for c in sc.CASES],
                        "scores": np.round(scores, 6).tolist()},
    }


def markdown(figures: dict) -> str:
    p = figures["placement"]
    lines = [
        f"AV 1 starts on the ramp at s = {p['av1_s']:g} m (20 m/s); AV 2 on highway lane 1 at "
        "s = 30 m (30 m/s); humans (lane, s m, speed m/s): "
        + ", ".join(f"({sc.LANE_INDICES[lane][2]}, {s:g}, {v:g})" for lane, s, v in p["humans"])
        + ".",
    ]
    if "safety" in figures:
        lines += [
            "",
            f"(a) AV 2 collision-free, AV 1 held on the ramp, "
            f"{figures['safety'][0]['starts']} jittered starts per case, 20 policy steps "
            f"(seed {figures['seed']}):",
            "",
            "| case | collisions | collision-free |",
            "|---|---|---|",
        ]
        lines += [f"| {r['case']} | {r['collisions']} | {100 * r['collision_free_rate']:.1f} % |"
                  for r in figures["safety"]]
    if "plans" in figures:
        b = figures["plans"]

        def lead(x):
            return "no merge" if x is None else f"{x:+.1f}"

        lines += [
            "",
            f"(b) Open-loop receiver plans from the nominal start ({b['plans']} plans: IDLE / "
            f"FASTER / SLOWER at steps 1-{b['speed_steps']}, then IDLE with at most one "
            "LANE_LEFT); score = cumulative reward; lead = AV 1's x - AV 2's x at the merge "
            "(m, > 0: ahead); step = policy step of AV 1's merge / of AV 2's committed action; "
            "Figure 2 = the best plan merges as the paper's Figure 2 describes (behind AV 2 "
            "for IDLE and FASTER, in front for SLOWER, alongside AV 2 at its lane change for "
            "LANE_LEFT).",
            "",
            "| case | best plan | score | lead | step | Figure 2 | best single plan: score |"
            " its lead |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in b["cases"]:
            sender = "-" if r["sender_step"] < 0 else r["sender_step"]
            lines.append(
                f"| {r['case']} | `{r['best_plan']}` | {r['best_score']:.3f} | "
                f"{lead(r['best_lead_m'])} | {r['best_merge_step']} / {sender} | "
                f"{'yes' if r['figure2_behaviour'] else 'no'} | {r['common_score']:.3f} | "
                f"{lead(r['common_lead_m'])} |")
        lines += [
            "",
            "Per intent (a receiver told the intent, as sharing does, but not the trigger; "
            "score = mean over the intent's three triggers):",
            "",
            "| intent | best plan | score | best single plan's score |",
            "|---|---|---|---|",
        ]
        lines += [f"| {r['intent']} | `{r['best_plan']}` | {r['best_score']:.3f} | "
                  f"{r['common_score']:.3f} |" for r in b["intents"]]
        i, c = b["intent"], b["case"]
        pairs = ", ".join(f"{k} {v:.3f}" for k, v in i["pair_regrets"].items())
        lines += [
            "",
            f"Best single plan for all intents: `{b['common_plan']}`. Weighted as training "
            f"draws them (each intent 1/4, its triggers equally): per-intent best "
            f"{i['informed']:.3f}, best single plan {i['uninformed']:.3f}, value of knowing "
            f"the intent **{i['value']:.3f}** (of knowing the case too: {c['value']:.3f}). "
            f"Loss from running one intent's best plan for another (the smaller of the two ways): "
            f"{pairs}.",
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--starts", type=int, default=200, help="jittered starts per case (a)")
    parser.add_argument("--speed-steps", type=int, default=4, help="plan speed steps (b)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parts", default="ab", help="'a', 'b' or 'ab': which checks to run")
    parser.add_argument("--out", default="results/feasibility", help="path stem of .json/.md")
    args = parser.parse_args()

    placement = fz.Placement.current()
    figures = {"placement": {"av1_s": placement.av1_s, "humans": placement.humans},
               "seed": args.seed}
    start = time.time()
    if "b" in args.parts:
        figures["plans"] = plan_figures(placement, args.speed_steps)
    if "a" in args.parts:
        figures["safety"] = safety_figures(placement, args.starts, args.seed)
    text = markdown(figures)
    print(text)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    written = [out.with_suffix(".json"), out.with_suffix(".md")]
    if "plans" in figures:
        # The full table (plans x cases) on its own, compact: for re-analysis without re-running.
        table = figures["plans"].pop("score_table")
        written.append(out.with_suffix(".scores.json"))
        written[-1].write_text(json.dumps(table) + "\n")
    written[0].write_text(json.dumps(figures, indent=1) + "\n")
    written[1].write_text(text)
    print(f"wrote {', '.join(map(str, written))} ({time.time() - start:.0f} s)")


if __name__ == "__main__":
    main()
