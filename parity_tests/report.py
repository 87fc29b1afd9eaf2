"""Run the full parity set and write its figures.

    python -m parity_tests.report                 # 210 episodes, ~4 min on 2 cores
    python -m parity_tests.report --episodes 28   # the CI subset (figures not written)

Writes `benchmarks/parity.json` (every figure) and the section "## The full set, measured" of
`docs/parity.md` (the rest of that file is left as it is). Nothing is written unless the
set is at least the full set, covers every event, case and plan kind, and has no divergence
beyond the excused ones (`harness.Divergence.excused`); the exit status is 1 then.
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
from tqdm import tqdm

from parity_tests import figures as fg
from parity_tests import harness as h
from parity_tests import translate as tr
from parity_tests.conftest import FULL_EPISODES
from parity_tests.float64 import call_in_float64

ROOT = Path(__file__).resolve().parents[1]
GROWTH_FIELDS = ("position", "speed", "heading", "reward", "episode_return")
SECTION = "## The full set, measured"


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


def precision_figures(run: h.ParityRun, divergences: list[h.Divergence], tolerances) -> dict:
    """The figures of one precision: errors, discrete matches, divergences and their kind."""
    n = len(run.episodes)
    by_index = {e.spec.index: e for e in run.episodes}
    excused = [d for d in divergences if d.excused(by_index[d.spec.index])]
    return {
        "max_error": {"open_loop": fg.max_errors(run.open_loop),
                      "one_step": fg.max_errors(run.one_step)},
        "max_error_outside_excused_divergences": fg.max_errors_before(run, excused),
        "discrete_mismatches": {mode: [m.describe() for m in fg.mismatches(run, mode)]
                                for mode in ("open loop", "one step")},
        "share_all_discrete_match": {
            mode: sum(fg.all_discrete_match(run, mode)) / n for mode in ("open loop",
                                                                       "one step")},
        "episodes_within_tolerance": {
            mode.replace("_", " "): sum(c.first_failure(tolerances) is None for c in comps)
            for mode, comps in (("open_loop", run.open_loop), ("one_step", run.one_step))},
        "divergences": [{"episode": d.spec.index, "mode": d.mode, "policy_step": d.step,
                         "substep": d.substep, "excused": d in excused, "message": d.message()}
                        for d in divergences],
        "episodes_with_excused_divergences": len({d.spec.index for d in excused}),
        "unexcused_divergences": [d.message() for d in divergences if d not in excused],
    }


def run(n: int) -> dict:
    t0 = time.perf_counter()
    specs = h.parity_set(n)
    # The reference episodes are most of the run's time (~70 s): a progress bar on a terminal.
    episodes = [h.run_reference(spec)
                for spec in tqdm(specs, desc="highway-env episodes", unit="episode",
                                 disable=None)]
    t_reference = time.perf_counter() - t0
    steps = sum(e.steps for e in episodes)

    out: dict = {"episodes": n, "policy_steps": steps,
                 "episode_length": {"min": min(e.steps for e in episodes),
                                    "max": max(e.steps for e in episodes),
                                    "mean": steps / n},
                 "coverage": h.coverage(episodes), "missing": h.missing_coverage(episodes),
                 "seconds": {"reference": t_reference,
                             "reference_per_policy_step": t_reference / steps}}

    # float64: 1e-6 in every continuous field, in a float64 child process (see `float64`).
    t1 = time.perf_counter()
    run64, divergences64, seconds64 = call_in_float64("parity_tests.harness:float64_parity",
                                                      episodes)
    out["seconds"]["jax_float64_with_compile"] = seconds64
    out["seconds"]["float64_child_process"] = time.perf_counter() - t1
    out["float64"] = precision_figures(run64, divergences64, h.FLOAT64_TOLERANCES)
    out["float64"]["tolerance"] = h.FLOAT64_TOLERANCE
    out["float64"]["tie_margin"] = h.TIE_MARGIN

    # float32: measured, against the tolerances chosen from these measurements.
    t2 = time.perf_counter()
    runner32 = h.JaxRunner(np.float32)
    run32 = h.run_parity(runner32, episodes)
    divergences32 = run32.divergences(runner32, h.FLOAT32_TOLERANCES,
                                      tie_margin=h.FLOAT32_TIE_MARGIN)
    out["seconds"]["jax_float32_with_compile"] = time.perf_counter() - t2
    out["float32"] = precision_figures(run32, divergences32, h.FLOAT32_TOLERANCES)
    out["float32"]["tolerances"] = h.FLOAT32_TOLERANCES
    out["float32"]["tie_margin"] = h.FLOAT32_TIE_MARGIN
    out["float32"]["error_growth_open_loop"] = fg.error_growth(run32.open_loop, GROWTH_FIELDS)
    out["float32"]["error_growth_one_step"] = fg.error_growth(run32.one_step, GROWTH_FIELDS)
    out["seconds"]["total"] = time.perf_counter() - t0
    out["machine"] = machine()
    out["command"] = "python -m parity_tests.report"
    return out


def _fmt(x: float) -> str:
    return "0" if x == 0 else f"{x:.1e}"


def _divergence_lines(fig: dict) -> list[str]:
    lines = []
    for d in fig["divergences"]:
        first, *rest = d["message"].splitlines()
        kind = "excused: " if d["excused"] else "NOT EXCUSED: "
        text = first.strip() + "".join(f" {r.strip()}" for r in rest[:1])
        # An excused one is a tie of the reference (`TIE_NOTE`); the tie's tests: parity.json.
        if d["excused"]:
            text = text.split(" at a tie of the reference")[0] + " at a tie of the reference"
        lines.append(f"- {kind}{text}")
    return lines or ["- none"]


def markdown(fig: dict) -> str:
    f64, f32 = fig["float64"], fig["float32"]
    m, sec, n = fig["machine"], fig["seconds"], fig["episodes"]
    # AV 2's (the sender's) reward beside AV 1's; a JSON written before it had no such fields
    # (`--render-only` of an older run leaves their rows out).
    fields = [name for name in tr.CONTINUOUS + ("reward", "sender_reward", "obs")
              if name in f64["max_error"]["open_loop"]]
    within64, match64 = f64["episodes_within_tolerance"], f64["share_all_discrete_match"]
    low, high = min(fig["coverage"]["cases"].values()), max(fig["coverage"]["cases"].values())
    times = f"{low}" if low == high else f"{low}-{high}"

    def unit(name):
        return tr.UNITS.get(name, "reward" if name in ("reward", "sender_reward") else
                            "normalised")

    lines = [
        SECTION,
        "",
        f"`python -m parity_tests.report` ({m['date']}; {m['cpu']}, {m['cores']} cores; jax "
        f"{m['jax']}, highway-env {m['highway_env']}): {n} episodes, "
        f"{fig['policy_steps']} policy steps (episodes of {fig['episode_length']['min']}-"
        f"{fig['episode_length']['max']} steps), the ten (intent, trigger) cases "
        f"{times} times each from the training distribution, each episode compared open loop "
        "(same Scenario, same actions, from `reset_to`) and one policy step at a time (from "
        "the translated reference state), every field at every policy step. All figures: "
        "`benchmarks/parity.json`.",
        "",
        "Episodes containing each event: "
        + ", ".join(f"{k} {v}" for k, v in fig["coverage"]["events"].items())
        + " (truncations: from a policy-step count started at 7-10, as AV 1's lowest speed, "
        "20 m/s, otherwise ends every episode at x = 370 m before step 20).",
        "",
        f"### float64 (tolerance {f64['tolerance']:g} in every continuous field)",
        "",
        f"Within tolerance at every policy step: {within64['open loop']} / {n} episodes open "
        f"loop, {within64['one step']} / {n} one step. Discrete fields identical in "
        f"{100 * match64['open loop']:.1f} % (open loop) and {100 * match64['one step']:.1f} %"
        " (one step) of the episodes. Divergences (located to their sub-step):",
        "",
        *_divergence_lines(f64),
        "",
        "| field | unit | max error, open loop | one step | open loop, outside excused |",
        "|---|---|---|---|---|",
    ]
    for name in fields:
        lines.append(f"| {name} | {unit(name)} | {_fmt(f64['max_error']['open_loop'][name])} | "
                     f"{_fmt(f64['max_error']['one_step'][name])} | "
                     f"{_fmt(f64['max_error_outside_excused_divergences']['open_loop'][name])} |")
    growth = f32["error_growth_open_loop"]
    lines += [
        "",
        "### float32 (measured; JAX in float32 against highway-env in float64)",
        "",
        f"Episodes whose discrete fields all match at every policy step: "
        f"{100 * f32['share_all_discrete_match']['open loop']:.1f} % open loop, "
        f"{100 * f32['share_all_discrete_match']['one step']:.1f} % one step. Within the "
        f"float32 tolerances at every policy step: "
        f"{f32['episodes_within_tolerance']['open loop']} / {n} open loop, "
        f"{f32['episodes_within_tolerance']['one step']} / {n} one step. Divergences:",
        "",
        *_divergence_lines(f32),
        "",
        f"Open loop the median position error grows from "
        f"{_fmt(growth['position']['median'][0])} m at the first policy step to "
        f"{_fmt(growth['position']['median'][-1])} m at the last "
        f"({len(growth['position']['median'])}); per step, median and max of every field: "
        "`benchmarks/parity.json` (`float32.error_growth_open_loop`).",
        "",
        "| field | float32 tolerance | max error, open loop | one step | outside excused |",
        "|---|---|---|---|---|",
    ]
    for name in fields:
        lines.append(f"| {name} ({unit(name)}) | {f32['tolerances'][name]:g} | "
                     f"{_fmt(f32['max_error']['open_loop'][name])} | "
                     f"{_fmt(f32['max_error']['one_step'][name])} | "
                     f"{_fmt(f32['max_error_outside_excused_divergences']['open_loop'][name])} |")
    lines += [
        "",
        TIE_NOTE,
        "",
        f"Time: reference {sec['reference']:.0f} s ({1000 * sec['reference_per_policy_step']:.0f}"
        f" ms per policy step), JAX float64 {sec['jax_float64_with_compile']:.0f} s and float32 "
        f"{sec['jax_float32_with_compile']:.0f} s, compiles and located divergences included; "
        f"{sec['total']:.0f} s in all.",
        "",
    ]
    return "\n".join(lines)


TIE_NOTE = (
    "Excused divergences: at the located sub-step the reference's own decision is a tie "
    "(`harness.reference_ties`: margin below 1e-9 m in float64, below the 1e-2 m position "
    "tolerance in float32), and it is the episode's last policy step. Every one seen is the "
    "same: AV 1 has crashed, and highway-env's impact has moved it by exactly its overlap, so "
    "it sits touching the obstacle (or the car it hit) with a SAT margin of 0 to 1e-15 m "
    "(such contacts are at ~40 % of the sub-steps after a crash); whether the next sub-step's "
    "test reports an intersection is then decided by rounding: float32's in float32, and in "
    "float64 the last bit of a heading (XLA's and numpy's tan / arctan differ by an ulp; seen "
    "once in 210 episodes with an earlier placement of the cars). It changes only the "
    "crashed AV 1's last displacement (5 cm at most seen) and what is read from it in that "
    "step, after the crash that ends the episode.")


def update_section(path: Path, text: str, heading: str = SECTION) -> None:
    """Replace the Markdown section `heading` (to the next '## ' heading) in `path`, or append
    it; the rest of the file is kept as it is."""
    old = path.read_text() if path.exists() else "# Parity with highway-env\n"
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
    parser.add_argument("--results", type=Path, default=ROOT / "docs" / "parity.md",
                        help="the Markdown file whose section of the figures is rewritten")
    parser.add_argument("--render-only", action="store_true",
                        help="rewrite that section from the existing JSON, no run")
    args = parser.parse_args(argv)
    if args.render_only:
        update_section(args.results, markdown(json.loads(args.json.read_text())))
        print(f"rewrote the '{SECTION}' section of {args.results} from {args.json}")
        return 0
    fig = run(args.episodes)
    text = markdown(fig)
    print(text)
    ok = (not fig["missing"] and not fig["float64"]["unexcused_divergences"]
          and not fig["float32"]["unexcused_divergences"])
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
