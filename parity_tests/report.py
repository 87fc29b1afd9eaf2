"""Run the full parity set and write its figures.

    python -m parity_tests.report                 # 210 episodes, ~5 min on 2 cores
    python -m parity_tests.report --episodes 28   # the CI subset (figures not written)

Writes `benchmarks/parity.json` (every figure) and the `## Parity` section of
`benchmarks/RESULTS.md` (the rest of that file is left as it is). Nothing is written unless the
set is at least the full set and covers every event, case and plan kind.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from parity_tests import figures as fg
from parity_tests import harness as h
from parity_tests import translate as tr
from parity_tests.conftest import FULL_EPISODES
from parity_tests.float64 import call_in_float64

ROOT = Path(__file__).resolve().parents[1]
GROWTH_FIELDS = ("position", "speed", "heading", "reward", "episode_return")
SECTION = "## Parity"


def machine() -> dict:
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = re.search(r"Model name:\s*(.+)", lscpu).group(1).strip()
    except (OSError, subprocess.CalledProcessError, AttributeError):
        model = platform.processor() or "unknown"
    import gymnasium
    import highway_env
    import jax

    return {"cpu": model, "cores": len(os.sched_getaffinity(0)),
            "python": platform.python_version(), "jax": jax.__version__,
            "highway_env": highway_env.__version__, "gymnasium": gymnasium.__version__,
            "date": datetime.date.today().isoformat()}


def _clean(value):
    """JSON-safe: non-finite floats as strings ("inf", "nan"), numpy scalars as Python's."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def run(n: int) -> dict:
    t0 = time.perf_counter()
    specs = h.parity_set(n)
    episodes = [h.run_reference(spec) for spec in specs]
    t_reference = time.perf_counter() - t0
    steps = sum(e.steps for e in episodes)

    out: dict = {"episodes": n, "policy_steps": steps,
                 "episode_length": {"min": min(e.steps for e in episodes),
                                    "max": max(e.steps for e in episodes),
                                    "mean": steps / n},
                 "coverage": h.coverage(episodes), "missing": h.missing_coverage(episodes),
                 "seconds": {"reference": t_reference,
                             "reference_per_policy_step": t_reference / steps}}

    # float64: the tolerances, in a float64 child process (see `float64`).
    t1 = time.perf_counter()
    run64, divergences, seconds64 = call_in_float64("parity_tests.harness:float64_parity",
                                                    episodes, 20)
    out["seconds"]["jax_float64_with_compile"] = seconds64
    out["seconds"]["float64_child_process"] = time.perf_counter() - t1
    out["float64"] = {
        "tolerance": h.FLOAT64_TOLERANCE,
        "max_error": {"open_loop": fg.max_errors(run64.open_loop),
                      "one_step": fg.max_errors(run64.one_step)},
        "discrete_mismatches": {"open_loop": len(fg.mismatches(run64, "open loop")),
                                "one_step": len(fg.mismatches(run64, "one step"))},
        "episodes_within_tolerance": sum(
            c.first_failure(h.FLOAT64_TOLERANCES) is None for c in run64.open_loop),
        "divergences": [d.message() for d in divergences],
    }

    # float32: measured, against the tolerances chosen from these measurements.
    t2 = time.perf_counter()
    runner32 = h.JaxRunner(np.float32)
    run32 = h.run_parity(runner32, episodes)
    out["seconds"]["jax_float32_with_compile"] = time.perf_counter() - t2
    mismatches = fg.mismatches(run32, "open loop")
    one_step_mismatches = fg.mismatches(run32, "one step")
    strict = fg.all_discrete_match(run32, "open loop")
    with_ties = fg.all_discrete_match(run32, "open loop", allow_ties=True)
    tie_slots = sorted({(m.field, m.index[0], fg.describe_lane(int(m.reference)),
                         fg.describe_lane(int(m.jax))) for m in mismatches if m.tie})
    out["float32"] = {
        "tolerances": h.FLOAT32_TOLERANCES,
        "max_error": {"open_loop": fg.max_errors(run32.open_loop),
                      "one_step": fg.max_errors(run32.one_step)},
        "error_growth_open_loop": fg.error_growth(run32.open_loop, GROWTH_FIELDS),
        "error_growth_one_step": fg.error_growth(run32.one_step, GROWTH_FIELDS),
        "share_all_discrete_match": sum(strict) / n,
        "share_all_discrete_match_but_lane_boundary_ties": sum(with_ties) / n,
        "discrete_mismatches": [m.describe() for m in mismatches],
        "one_step_discrete_mismatches": [m.describe() for m in one_step_mismatches],
        "lane_boundary_ties": {"count": sum(m.tie for m in mismatches),
                               "kinds": [list(t) for t in tie_slots]},
        "episodes_within_tolerance": sum(
            c.first_failure(h.FLOAT32_TOLERANCES) is None for c in run32.open_loop),
        "divergences_beyond_ties": [
            m.describe() for m in mismatches if not m.tie],
    }
    out["seconds"]["total"] = time.perf_counter() - t0
    out["machine"] = machine()
    out["command"] = "python -m parity_tests.report"
    return out


def _fmt(x: float) -> str:
    return "0" if x == 0 else f"{x:.1e}"


def markdown(fig: dict) -> str:
    f64, f32 = fig["float64"], fig["float32"]
    m = fig["machine"]
    sec = fig["seconds"]
    lines = [
        SECTION,
        "",
        f"`python -m parity_tests.report` ({m['date']}; {m['cpu']}, {m['cores']} cores; jax "
        f"{m['jax']}, highway-env {m['highway_env']}): {fig['episodes']} episodes, "
        f"{fig['policy_steps']} policy steps (episodes of {fig['episode_length']['min']}-"
        f"{fig['episode_length']['max']} steps), all ten (intent, trigger) cases, every episode "
        "compared open loop (same Scenario, same actions, from `reset_to`) and one step at a "
        "time (from the translated reference state). Every figure is in "
        "`benchmarks/parity.json`.",
        "",
        "Events in the set (episodes containing each): "
        + ", ".join(f"{k} {v}" for k, v in fig["coverage"]["events"].items()) + ".",
        "",
        f"### float64: tolerance {f64['tolerance']:g} in every continuous field",
        "",
        f"{f64['episodes_within_tolerance']} / {fig['episodes']} episodes within tolerance at "
        f"every policy step; discrete mismatches: {f64['discrete_mismatches']['open_loop']} "
        f"open loop, {f64['discrete_mismatches']['one_step']} one step.",
        "",
        "| field | unit | max error, open loop | max error, one step |",
        "|---|---|---|---|",
    ]
    for name in tr.CONTINUOUS + ("reward", "obs"):
        unit = tr.UNITS.get(name, "reward" if name == "reward" else "normalised")
        lines.append(f"| {name} | {unit} | {_fmt(f64['max_error']['open_loop'][name])} | "
                     f"{_fmt(f64['max_error']['one_step'][name])} |")
    growth = f32["error_growth_open_loop"]
    lines += [
        "",
        "### float32: measured",
        "",
        f"Share of episodes whose discrete fields all match at every policy step: "
        f"{100 * f32['share_all_discrete_match']:.1f} %; counting AV 1's lane id at an exact "
        f"lane boundary as a match (see below): "
        f"{100 * f32['share_all_discrete_match_but_lane_boundary_ties']:.1f} %. "
        f"Episodes within the float32 tolerances: {f32['episodes_within_tolerance']} / "
        f"{fig['episodes']}.",
        "",
        "Error growth, open loop (median / max over the episodes reaching each policy step):",
        "",
        "| policy step | episodes | position (m) | speed (m/s) | heading (rad) | reward |",
        "|---|---|---|---|---|---|",
    ]
    for k in range(len(growth["position"]["max"])):
        row = [str(k + 1), str(growth["position"]["episodes"][k])]
        for name in ("position", "speed", "heading", "reward"):
            row.append(f"{_fmt(growth[name]['median'][k])} / {_fmt(growth[name]['max'][k])}")
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "| field | float32 tolerance | max error, open loop | max error, one step |",
        "|---|---|---|---|",
    ]
    for name in tr.CONTINUOUS + ("reward", "obs"):
        lines.append(f"| {name} | {f32['tolerances'][name]:g} | "
                     f"{_fmt(f32['max_error']['open_loop'][name])} | "
                     f"{_fmt(f32['max_error']['one_step'][name])} |")
    ties = f32["lane_boundary_ties"]
    lines += [
        "",
        f"Discrete mismatches in float32: {len(f32['discrete_mismatches'])} open loop "
        f"({ties['count']} lane-boundary ties), {len(f32['one_step_discrete_mismatches'])} one "
        "step. " + ("Beyond the ties: " + "; ".join(f32["divergences_beyond_ties"]) + "."
                    if f32["divergences_beyond_ties"] else "There are none beyond the ties."),
        "The ties: " + "; ".join(f"{field} of vehicle {slot}, reference {a}, jax {b}"
                                 for field, slot, a, b in ties["kinds"]) + ". " + TIE_NOTE,
        "",
        f"Time: reference {sec['reference']:.0f} s ({1000 * sec['reference_per_policy_step']:.0f}"
        f" ms per policy step), JAX float64 {sec['jax_float64_with_compile']:.0f} s and float32 "
        f"{sec['jax_float32_with_compile']:.0f} s including compiles; {sec['total']:.0f} s in "
        "all.",
        "",
    ]
    return "\n".join(lines)


TIE_NOTE = (
    "AV 1 starts at x = 70 m at 20 m/s; when it keeps 20 m/s it is at x = 150 m, exactly where "
    "the ramp j-k ends and the sine lane k-b begins, at the end of policy step 4. There both "
    "lanes are at distance 0 in `get_closest_lane_index`, so the lane is decided by the last "
    "bit of x: float64 gives x = 149.99999999999997 in both simulators (j-k); float32 rounds "
    "to 150.00002 (k-b). One sub-step later both are on k-b. Nothing reads AV 1's lane there "
    "(it is no highway lane for the reward, AV 1's own controllers use its target lane, and no "
    "other vehicle's decision depends on AV 1's lane id), so no later field differs.")


def update_section(path: Path, text: str, heading: str = SECTION) -> None:
    """Replace the Markdown section `heading` (to the next '## ' heading) in `path`, or append
    it; the rest of the file is kept as it is."""
    old = path.read_text() if path.exists() else "# Results\n"
    lines = old.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if line.rstrip() == heading), None)
    if start is None:
        new = old.rstrip("\n") + "\n\n" + text.rstrip("\n") + "\n"
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")),
                   len(lines))
        tail = "".join(lines[end:])
        new = "".join(lines[:start]) + text.rstrip("\n") + "\n" + ("\n" + tail if tail else "")
    path.write_text(new)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=FULL_EPISODES)
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "parity.json")
    parser.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "RESULTS.md")
    args = parser.parse_args(argv)
    fig = run(args.episodes)
    text = markdown(fig)
    print(text)
    ok = (not fig["missing"] and not fig["float64"]["divergences"]
          and not fig["float32"]["divergences_beyond_ties"])
    if args.episodes < FULL_EPISODES:
        print(f"(a subset of {args.episodes} episodes: figures not written)")
    elif not ok:
        print("parity failures or missing coverage: figures not written", file=sys.stderr)
    else:
        args.json.write_text(json.dumps(_clean(fig), indent=1, allow_nan=False) + "\n")
        update_section(args.results, text)
        print(f"wrote {args.json} and the '{SECTION}' section of {args.results}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
