"""Whether a scenario is worth learning, for the paper's layout and every shipped one.

    python scripts/feasibility.py                      # the paper's layout, every part (~30-60 min)
    python scripts/feasibility.py --layouts all --parts sender random planner   # every layout
    python scripts/feasibility.py --layouts dense --parts planner   # keep dense's other parts
    python scripts/feasibility.py --parts reference --starts 20 --speed-steps 3 --out /tmp/f

The parts (`jaxmerge.planning.feasibility`, shared with `tests/test_feasibility.py` and
`tests/test_layout_feasibility.py`; by default every part a layout has):

On any layout, in the JAX simulator (held to highway-env by the parity tests), written to
`--layouts-out` (default results/layouts_feasibility.json; the rows of layouts not rerun, and the
parts of a layout not rerun, are kept with their own date):
- `sender`: per senders' case, the share of `--starts` jittered starts in which a sender
  crashes with the receivers held back (SLOWER at every step) over 20 policy steps;
- `random`: per senders' case, from the nominal start, how many of `--plans` random joint
  receiver plans end with every receiver on the highway and none crashed;
- `planner`: per senders' case, from the nominal start, the joint plan of
  `jaxmerge.planning.plan_each` (the case known, `--width` nodes, at most `--movers` receivers
  acting per step: one by default, which searched wider beams better than every joint action
  at the same cost, docs/layouts.md): whether it merges every receiver crash-free, and its
  return per receiver.

On the paper's layout only, in highway-env, written to `--out`.json (every figure), `.md` (the
tables of docs/scenario.md) and `.scores.json` (every plan's score in every case):
- `reference`: (a) per case, AV 2's collision-free rate over `--starts` jittered starts with
  AV 1 held on the ramp for 20 policy steps; (b) from the nominal start, over the open-loop
  receiver plans (`--speed-steps`): per case the best plan, its score and how it merges; per
  intent (a receiver told the intent, not the trigger) the best plan; the best single plan for
  all intents; the value of knowing the intent (and the case).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import platform
import time

import numpy as np
from tqdm import tqdm

from jaxmerge import scenario as sc
from jaxmerge.layout import LAYOUTS
from jaxmerge.planning import feasibility as fz
from jaxmerge.planning import movers_arg

LAYOUT_PARTS = ("sender", "random", "planner")  # any layout, the JAX simulator
PARTS = (*LAYOUT_PARTS, "reference")              # "reference": the paper's, in highway-env
DEFAULT_STARTS = {"reference": 200, "sender": 100}  # the reported figures' counts


# ------------------------------------------------------------------ the paper's, in highway-env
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


def reference_figures(args: argparse.Namespace) -> None:
    """The `reference` part: the paper's figures, printed and written to `args.out`."""
    placement = fz.Placement.current()
    figures = {"placement": {"av1_s": placement.av1_s, "humans": placement.humans},
               "seed": args.seed}
    start = time.time()
    figures["plans"] = plan_figures(placement, args.speed_steps)
    figures["safety"] = safety_figures(placement, args.starts or DEFAULT_STARTS["reference"],
                                       args.seed)
    text = markdown(figures)
    print(text)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # The full table (plans x cases) on its own, compact: for re-analysis without re-running.
    table = figures["plans"].pop("score_table")
    written = [out.with_suffix(".json"), out.with_suffix(".md"), out.with_suffix(".scores.json")]
    written[2].write_text(json.dumps(table) + "\n")
    written[0].write_text(json.dumps(figures, indent=1) + "\n")
    written[1].write_text(text)
    print(f"wrote {', '.join(map(str, written))} ({time.time() - start:.0f} s)")


# ------------------------------------------------------------------ any layout, in JAX
def layout_rows(args: argparse.Namespace, names: list[str], parts: list[str]) -> dict:
    """The JAX parts of `names`, merged into `args.layouts_out`'s previous rows."""
    out = pathlib.Path(args.layouts_out)
    previous = json.loads(out.read_text()) if out.exists() else {}
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    report = {"date": date, "machine": platform.platform(), "layouts": {}}
    starts = args.starts or DEFAULT_STARTS["sender"]
    for name in names:
        layout = LAYOUTS[name]
        old = previous.get("layouts", {}).get(name, {})
        # The parts not rerun are kept, each with the date it was run.
        dates = {part: old.get("dates", {}).get(part, old.get("date", previous.get("date")))
                 for part in LAYOUT_PARTS if part not in parts and part in _parts_in(old)}
        # "seconds": the sender and random parts' total in rows from before the parts were
        # timed apart; it goes once either is rerun.
        stale = {"date"} | ({"seconds"} if {"sender", "random"} & set(parts) else set())
        row = {key: value for key, value in old.items() if key not in stale}
        for key in ("starts", "plans"):  # older rows left them to the file's top level
            if key in previous and key not in row and key in _settings_of(old):
                row[key] = previous[key]
        row.update(vehicles=layout.num_vehicles,
                   dates={**dates, **{part: date for part in parts}})
        if "sender" in parts:
            started = time.time()
            crashes = fz.sender_crash_rates(layout, starts=starts, seed=args.seed)
            row.update(starts=starts, sender_crash_rate=crashes,
                       max_sender_crash_rate=max(crashes.values()),
                       sender_seconds=round(time.time() - started, 1))
        if "random" in parts:
            started = time.time()
            merges = fz.receivers_can_merge(layout, plans=args.plans, seed=args.seed)
            row.update(plans=args.plans, receiver_plans=merges,
                       min_plans_merging_crash_free=min(v["merging_crash_free"]
                                                        for v in merges.values()),
                       random_seconds=round(time.time() - started, 1))
        if "planner" in parts:
            started = time.time()
            planned = fz.planned_merges(layout, args.width, args.movers)
            row.update(planner={"width": args.width, "movers": args.movers, "cases": planned},
                       planned_merging_crash_free=sum(v["merged_crash_free"]
                                                      for v in planned.values()),
                       planned_mean_return_per_receiver=sum(
                           v["return_per_receiver"] for v in planned.values()) / len(planned),
                       planner_seconds=round(time.time() - started, 1))
        report["layouts"][name] = row
        print(f"{name}: " + "; ".join(_summary(row)), flush=True)
    for name, row in previous.get("layouts", {}).items():
        report["layouts"].setdefault(name, row)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}")
    return report


def _parts_in(row: dict) -> set[str]:
    """The parts a previous row holds."""
    return {part for part, key in (("sender", "sender_crash_rate"), ("random", "receiver_plans"),
                                   ("planner", "planner")) if key in row}


def _settings_of(row: dict) -> set[str]:
    """The settings a previous row's parts were run with: "starts" (sender), "plans"
    (random)."""
    parts = _parts_in(row)
    return {key for part, key in (("sender", "starts"), ("random", "plans")) if part in parts}


def _summary(row: dict) -> list[str]:
    out = []
    if "max_sender_crash_rate" in row:
        out.append(f"{len(row['sender_crash_rate'])} cases, max sender crash rate "
                   f"{row['max_sender_crash_rate']:.3f}")
    if "min_plans_merging_crash_free" in row:
        out.append(f"fewest crash-free all-merge random plans in a case "
                   f"{row['min_plans_merging_crash_free']}/{row['plans']}")
    if "planner" in row:
        out.append(f"planner (width {row['planner']['width']}): crash-free all-merged in "
                   f"{row['planned_merging_crash_free']}/{len(row['planner']['cases'])} cases, "
                   f"mean return per receiver {row['planned_mean_return_per_receiver']:.3f} "
                   f"({row['planner_seconds']} s)")
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python scripts/feasibility.py",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--layouts", nargs="+", default=["paper"],
                        help=f"layouts to check, or 'all' ({', '.join(LAYOUTS)})")
    parser.add_argument("--parts", nargs="+", default=None, choices=PARTS,
                        help="which checks (module docstring; default: every part a layout "
                             "has)")
    parser.add_argument("--starts", type=int, default=None,
                        help="jittered starts per case (default: 200 for reference, 100 for "
                             "sender)")
    parser.add_argument("--speed-steps", type=int, default=4, help="reference: plan speed steps")
    parser.add_argument("--plans", type=int, default=512, help="random: joint plans per case")
    parser.add_argument("--width", type=int, default=32, help="planner: the beam width")
    parser.add_argument("--movers", type=movers_arg, default=1,
                        help="planner: at most this many receivers act per joint action, or "
                             "'all'")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/feasibility",
                        help="reference: path stem of .json/.md/.scores.json")
    parser.add_argument("--layouts-out", default="results/layouts_feasibility.json",
                        help="sender, random, planner: the JSON the rows are merged into")
    return parser


def main(argv: list[str] | None = None) -> dict | None:
    parser = build_parser()
    args = parser.parse_args(argv)
    names = list(LAYOUTS) if args.layouts == ["all"] else args.layouts
    unknown = [name for name in names if name not in LAYOUTS]
    if unknown:
        parser.error(f"unknown layout {unknown[0]!r}; choose from {', '.join(LAYOUTS)} or all")
    if args.starts is not None and args.starts < 1:
        parser.error(f"--starts must be at least 1, got {args.starts}")
    if args.parts is not None and "reference" in args.parts and "paper" not in names:
        parser.error("the reference part checks the paper's layout only: add --layouts paper")
    requested = args.parts or [part for part in PARTS if part != "reference" or "paper" in names]
    if "reference" in requested:
        reference_figures(args)
    parts = [part for part in LAYOUT_PARTS if part in requested]
    return layout_rows(args, names, parts) if parts else None


if __name__ == "__main__":
    main()
