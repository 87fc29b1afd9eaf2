"""Feasibility of every shipped layout: sender safety and receivers that can all merge.

    python scripts/layout_feasibility.py [--starts 100] [--plans 512] [--width 32] [--out FILE]
    python scripts/layout_feasibility.py --parts planner --layouts dense   # keep the rest

For each layout in `jaxmerge.layout.LAYOUTS` (`jaxmerge.planning.feasibility`):
(a) per senders' case, the share of `--starts` jittered starts in which a sender crashes
    with the receivers held back (SLOWER at every step) over 20 policy steps;
(b) per senders' case, from the nominal start, how many of `--plans` random joint receiver
    plans end with every receiver on the highway and none crashed;
(c) per senders' case, from the nominal start, the joint plan of `jaxmerge.planning.
    plan_each` (the case known, `--width` nodes, at most `--movers` receivers acting per step:
    one by default, which searched wider beams better than every joint action at the same
    cost, docs/layouts.md):
    whether it merges every receiver crash-free, and its return per receiver.
Writes JSON (default results/layouts_feasibility.json; the entries of layouts not rerun, and
the parts of a layout not in `--parts`, are kept, with their own date) and prints a summary
per layout.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from jaxmerge.layout import LAYOUTS
from jaxmerge.planning import movers_arg
from jaxmerge.planning.feasibility import planned_merges, receivers_can_merge, sender_crash_rates

PARTS = ("sender", "random", "planner")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=100)
    parser.add_argument("--plans", type=int, default=512)
    parser.add_argument("--width", type=int, default=32, help="the planner's beam width")
    parser.add_argument("--movers", type=movers_arg, default=1,
                        help="at most this many receivers act per joint action, or 'all'")
    parser.add_argument("--layouts", nargs="*", default=list(LAYOUTS))
    parser.add_argument("--parts", nargs="*", default=list(PARTS), choices=PARTS)
    parser.add_argument("--out", default="results/layouts_feasibility.json")
    args = parser.parse_args(argv)
    out = Path(args.out)
    previous = json.loads(out.read_text()) if out.exists() else {}
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    report = {"date": date, "machine": platform.platform(), "layouts": {}}
    for name in args.layouts:
        layout = LAYOUTS[name]
        old = previous.get("layouts", {}).get(name, {})
        # The parts not rerun are kept, each with the date it was run.
        dates = {part: old.get("dates", {}).get(part, old.get("date", previous.get("date")))
                 for part in PARTS if part not in args.parts and part in _parts_in(old)}
        # "seconds": the sender and random parts' total in rows from before the parts were
        # timed apart; it goes once either is rerun.
        stale = {"date"} | ({"seconds"} if {"sender", "random"} & set(args.parts) else set())
        row = {key: value for key, value in old.items() if key not in stale}
        for key in ("starts", "plans"):  # older rows left them to the file's top level
            if key in previous and key not in row and key in _settings_of(old):
                row[key] = previous[key]
        row.update(vehicles=layout.num_vehicles,
                   dates={**dates, **{part: date for part in args.parts}})
        if "sender" in args.parts:
            started = time.time()
            crashes = sender_crash_rates(layout, starts=args.starts)
            row.update(starts=args.starts, sender_crash_rate=crashes,
                       max_sender_crash_rate=max(crashes.values()),
                       sender_seconds=round(time.time() - started, 1))
        if "random" in args.parts:
            started = time.time()
            merges = receivers_can_merge(layout, plans=args.plans)
            row.update(plans=args.plans, receiver_plans=merges,
                       min_plans_merging_crash_free=min(v["merging_crash_free"]
                                                        for v in merges.values()),
                       random_seconds=round(time.time() - started, 1))
        if "planner" in args.parts:
            started = time.time()
            planned = planned_merges(layout, args.width, args.movers)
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


if __name__ == "__main__":
    main()
