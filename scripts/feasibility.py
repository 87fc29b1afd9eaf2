"""Print and write the scenario's feasibility figures (SCENARIO.md constraints 1 and 2).

(a) per case, AV 2's collision-free rate over `--starts` jittered starts with AV 1 held on
    the ramp for 20 policy steps;
(b) per case, the best open-loop receiver plan from the nominal start and its score, the best
    single plan for all cases and its score in each, and the value of knowing the case.

Writes `<out>.json` (every figure) and `<out>.md` (the tables for the README). The logic is in
`jaxmerge.feasibility`, shared with `tests/test_feasibility.py`.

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

from jaxmerge import feasibility as fz
from jaxmerge import scenario as sc


def safety_figures(placement: fz.Placement, starts: int, seed: int) -> list[dict]:
    return [{"case": fz.case_name(r.case), "starts": r.starts, "collisions": r.crashes,
             "collision_free_rate": r.collision_free_rate}
            for r in fz.sender_safety(placement, starts, seed)]


def plan_figures(placement: fz.Placement, speed_steps: int) -> dict:
    plans = fz.receiver_plans(speed_steps)
    table = fz.score_table(placement, plans, sc.CASES)
    value = fz.intent_value(np.array([[o.score for o in row] for row in table]), sc.CASES)
    regret = value.regret()
    rows = []
    for c, case in enumerate(sc.CASES):
        best, common = table[c][value.best[c]], table[c][value.common]
        others = [j for j, other in enumerate(sc.CASES) if other[0] != case[0]]
        rows.append({
            "case": fz.case_name(case), "weight": float(value.weights[c]),
            "best_plan": fz.describe_plan(plans[value.best[c]], best.steps),
            "best_score": best.score, "best_merge_step": best.merge_step,
            "best_lead_m": None if math.isnan(best.lead) else best.lead,
            "best_crashed": best.crashed,
            "common_score": common.score, "common_merge_step": common.merge_step,
            "common_lead_m": None if math.isnan(common.lead) else common.lead,
            "common_crashed": common.crashed,
            # Worst loss of this case's best plan in a case of another intent.
            "min_regret_elsewhere": float(regret[c, others].min()),
        })
    return {
        "plans": len(plans), "speed_steps": speed_steps,
        "common_plan": fz.describe_plan(plans[value.common]),
        "informed": value.informed, "uninformed": value.uninformed, "value": value.value,
        "min_cross_intent_regret": fz.min_cross_intent_regret(value),
        "merge_sides_ok": fz.merge_sides_ok(sc.CASES, [table[c][b].lead
                                                         for c, b in enumerate(value.best)]),
        "cases": rows,
    }


def markdown(figures: dict) -> str:
    p = figures["placement"]
    lines = [
        f"AV 1 starts on the ramp at s = {p['av1_s']:g} m (20 m/s); AV 2 on highway lane 1 at "
        "s = 30 m (30 m/s); humans (lane, s m, speed m/s): "
        + ", ".join(f"({sc.LANE_INDICES[lane][2]}, {s:g}, {v:g})" for lane, s, v in p["humans"])
        + ".",
        "",
        f"(a) AV 2 collision-free, AV 1 held on the ramp, {figures['safety'][0]['starts']} "
        f"jittered starts per case, 20 policy steps (seed {figures['seed']}):",
        "",
        "| case | collisions | collision-free |",
        "|---|---|---|",
    ]
    lines += [f"| {r['case']} | {r['collisions']} | {100 * r['collision_free_rate']:.1f} % |"
              for r in figures["safety"]]
    b = figures["plans"]
    lines += [
        "",
        f"(b) Open-loop receiver plans from the nominal start ({b['plans']} plans: IDLE / FASTER "
        f"/ SLOWER at steps 1-{b['speed_steps']}, then IDLE with at most one LANE_LEFT); "
        "score = cumulative reward; lead = AV 1's x - AV 2's x at the merge (m, > 0: ahead). "
        f"Best single plan for all cases: `{b['common_plan']}`.",
        "",
        "| case | best plan | score | lead | best single plan's score | its lead |",
        "|---|---|---|---|---|---|",
    ]
    for r in b["cases"]:
        def lead(x):
            return "no merge" if x is None else f"{x:+.1f}"
        lines.append(f"| {r['case']} | `{r['best_plan']}` | {r['best_score']:.3f} | "
                     f"{lead(r['best_lead_m'])} | {r['common_score']:.3f} | "
                     f"{lead(r['common_lead_m'])} |")
    lines += [
        "",
        f"Weighted as training draws the cases (IDLE 1/4, others 1/12): per-case best "
        f"{b['informed']:.3f}, best single plan {b['uninformed']:.3f}, value of knowing the "
        f"case {b['value']:.3f}. Smallest loss from running one intent's best plan in a case "
        f"of another intent: {b['min_cross_intent_regret']:.3f}. Best merges on Figure 2's "
        f"side (ahead for SLOWER / LANE_LEFT, behind for IDLE / FASTER): "
        f"{'yes' if b['merge_sides_ok'] else 'no'}.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--starts", type=int, default=200, help="jittered starts per case (a)")
    parser.add_argument("--speed-steps", type=int, default=4, help="plan speed steps (b)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/feasibility", help="path stem of .json/.md")
    args = parser.parse_args()

    placement = fz.Placement.current()
    figures = {"placement": {"av1_s": placement.av1_s, "humans": placement.humans},
               "seed": args.seed}
    start = time.time()
    figures["plans"] = plan_figures(placement, args.speed_steps)
    figures["safety"] = safety_figures(placement, args.starts, args.seed)
    text = markdown(figures)
    print(text)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(figures, indent=1) + "\n")
    out.with_suffix(".md").write_text(text)
    print(f"wrote {out}.json and {out}.md ({time.time() - start:.0f} s)")


if __name__ == "__main__":
    main()
