"""Compile time of the layouts' rollouts against the vehicle count, each in a fresh process.

The target: at 16 vehicles the compilation at most 2x the paper layout's. One compile
is timed per Python process (`env_throughput`'s rollout of a layout: 4096 envs, 16
auto-resetting random policy steps, `.lower(key).compile()`, no persistent cache), so that
nothing compiled earlier is reused; the layouts alternate within each round, so that a change
of the machine's speed falls on all of them, and each layout's median over the rounds is set
beside the paper layout's. With `--ref REV` an earlier commit's tree (a `git worktree`) is
timed in the same rounds, each of its compiles next to this tree's.

    python -m benchmarks.compile_scaling                           # paper, two_by_two, ... 5 rounds
    python -m benchmarks.compile_scaling --layouts paper,crowded_ramp --ref ce86851

Writes `--out` (JSON) and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import time
from pathlib import Path

from benchmarks.env_throughput import machine
from benchmarks.time_to_table1 import positive_int
from benchmarks.version_ab import ROOT, json_from_tree, short_revision, worktree

TIMER = ("import json, sys, time, jax; "
         "from benchmarks.env_throughput import make_layout_rollout; "
         "lowered = make_layout_rollout(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))"
         ".lower(jax.random.key(0)); "
         "start = time.perf_counter(); lowered.compile(); "
         "print(json.dumps(time.perf_counter() - start))")


def compile_seconds(tree: Path, layout: str, n_envs: int, steps: int) -> float:
    """Seconds to compile `layout`'s rollout in a fresh process with `tree` first on the path."""
    return json_from_tree(tree, TIMER, layout, n_envs, steps)


def main(argv: list[str] | None = None) -> int:
    from jaxmerge.layout import LAYOUTS

    parser = argparse.ArgumentParser(prog="python -m benchmarks.compile_scaling",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--layouts", default=",".join(LAYOUTS),
                        help="comma-separated layout names; the first is the yardstick")
    parser.add_argument("--rounds", type=positive_int, default=5)
    parser.add_argument("--n-envs", type=positive_int, default=4096)
    parser.add_argument("--steps", type=positive_int, default=16)
    parser.add_argument("--ref", default=None, help="an earlier commit to time beside this tree")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "compile_scaling.json")
    args = parser.parse_args(argv)
    names = args.layouts.split(",")
    unknown = [name for name in names if name not in LAYOUTS]
    if unknown:
        parser.error(f"unknown layout(s) {unknown}; known: {sorted(LAYOUTS)}")

    load_before = os.getloadavg()[0]
    with contextlib.ExitStack() as stack:
        trees = {"this": ROOT}
        if args.ref is not None:
            trees["ref"] = stack.enter_context(worktree(short_revision(args.ref)))
        seconds = {tree: {name: [] for name in names} for tree in trees}
        for round_ in range(args.rounds):
            for name in names:
                for tree, path in trees.items():
                    seconds[tree][name].append(
                        compile_seconds(path, name, args.n_envs, args.steps))
                    print(f"round {round_ + 1}, {name}, {tree}: {seconds[tree][name][-1]:.2f} s",
                          flush=True)

    revisions = {"this": short_revision("HEAD") + " (working tree)"}
    if args.ref is not None:
        revisions["ref"] = short_revision(args.ref)
    rows = []
    for name in names:
        row = {"layout": name, "vehicles": LAYOUTS[name].num_vehicles}
        for tree in trees:
            median = statistics.median(seconds[tree][name])
            row[tree] = {"seconds": seconds[tree][name], "median_s": median,
                         "over_first_layout": median / statistics.median(seconds[tree][names[0]])}
        rows.append(row)
    args.out.write_text(json.dumps({
        "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(), "load_before": load_before,
        "load_after": os.getloadavg()[0], "n_envs": args.n_envs, "steps": args.steps,
        "revisions": revisions, "rows": rows}, indent=1) + "\n")

    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {machine()}; load {load_before:.2f} -> "
          f"{os.getloadavg()[0]:.2f}; {args.rounds} round(s), {args.n_envs} envs")
    header = " | ".join(f"{revisions[t]}: compile s (median) | vs {names[0]}" for t in trees)
    print(f"| layout | vehicles | {header} |\n|---|---|" + "---|---|" * len(trees))
    for row in rows:
        cells = " | ".join(f"{row[t]['median_s']:.2f} | {row[t]['over_first_layout']:.2f}x"
                           for t in trees)
        print(f"| {row['layout']} | {row['vehicles']} | {cells} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
