"""Feasibility of every shipped layout: sender safety and receivers that can all merge.

    python scripts/layout_feasibility.py [--starts 100] [--plans 512] [--out FILE]

For each layout in `jaxmerge.layout.LAYOUTS` (`jaxmerge.layout_feasibility`):
(a) per senders' case, the share of `--starts` jittered starts in which a sender crashes
    with the receivers held back (SLOWER at every step) over 20 policy steps;
(b) per senders' case, from the nominal start, how many of `--plans` random joint receiver
    plans end with every receiver on the highway and none crashed.
Writes JSON (default results/layouts_feasibility.json; the entries of layouts not rerun are
kept, with their own date) and prints a summary per layout.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from jaxmerge.layout import LAYOUTS
from jaxmerge.layout_feasibility import receivers_can_merge, sender_crash_rates


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=100)
    parser.add_argument("--plans", type=int, default=512)
    parser.add_argument("--layouts", nargs="*", default=list(LAYOUTS))
    parser.add_argument("--out", default="results/layouts_feasibility.json")
    args = parser.parse_args(argv)
    report = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "machine": platform.platform(), "starts": args.starts, "plans": args.plans,
              "layouts": {}}
    for name in args.layouts:
        started = time.time()
        crashes = sender_crash_rates(LAYOUTS[name], starts=args.starts)
        merges = receivers_can_merge(LAYOUTS[name], plans=args.plans)
        report["layouts"][name] = {
            "date": report["date"], "starts": args.starts, "plans": args.plans,
            "vehicles": LAYOUTS[name].num_vehicles, "sender_crash_rate": crashes,
            "max_sender_crash_rate": max(crashes.values()), "receiver_plans": merges,
            "min_plans_merging_crash_free": min(v["merging_crash_free"]
                                                for v in merges.values()),
            "seconds": round(time.time() - started, 1)}
        row = report["layouts"][name]
        print(f"{name}: {len(crashes)} cases, max sender crash rate "
              f"{row['max_sender_crash_rate']:.3f}; fewest crash-free all-merge plans in a "
              f"case {row['min_plans_merging_crash_free']}/{args.plans} ({row['seconds']} s)")
    out = Path(args.out)
    if out.exists():
        previous = json.loads(out.read_text())
        for name, row in previous.get("layouts", {}).items():
            if name not in report["layouts"]:
                report["layouts"][name] = dict(row, date=row.get("date", previous.get("date")))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
