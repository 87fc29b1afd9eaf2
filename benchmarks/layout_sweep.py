"""Time to a layout's table: one 20-seed sweep of a multi-agent layout, against highway-env.

`python -m train.reproduce --layout NAME --seeds N` (both scenarios x N seeds of the
multi-agent PQN: compile, train, evaluate in JAX, replay the first `--reference-seeds` seeds'
policies in highway-env's multi-agent reference) is run as a subprocess with a fresh
temporary compilation cache (cold: the first run on a machine), and timed end to end.

The peer is the same command's own replay: highway-env's `MultiAgentMergeEnv` stepping the
same layout with the trained greedy policies, in the same process. Its env steps/s
(`simulated_steps / seconds` of eval.json's "reference") extrapolated to one run's env steps
is what the same number of agent steps costs in highway-env (each env step moves all K
receivers) with no learning at all: a lower bound on a highway-env learner's time per run.
The ratio is that over the JAX run's time (the training loop's time / runs; and the whole
command's wall-clock / runs, compile, evaluation and replay included).

Writes `benchmarks/layout_sweep.json` and the section "## Time to a layout table" of
`benchmarks/RESULTS.md`.

    python -m benchmarks.layout_sweep                                 # two_by_two, 20 seeds
    python -m benchmarks.layout_sweep --layout dense --seeds 5 --no-write
"""

from __future__ import annotations

import argparse
import datetime
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.env_throughput import machine, write_section
from benchmarks.time_to_table1 import format_duration, positive_int, run_logged

RAW = Path(__file__).with_name("layout_sweep.json")
SECTION = "## Time to a layout table"
TARGET_WALL_S = 600.0  # the target: a 20-seed sweep of one layout in at most 10 minutes
TARGET_RATIO = 100.0  # the target: per run at least 100x highway-env's multi-agent reference


def sweep_command(layout: str, seeds: int, out: Path, cache: Path,
                  reference_seeds: int) -> list[str]:
    """`python -m train.reproduce --layout NAME` for one sweep, in this interpreter (on the
    paper's layout with `--multi-agent`: the same learner)."""
    return [sys.executable, "-m", "train.reproduce", "--layout", layout, "--seeds", str(seeds),
            "--out", str(out), "--compile-cache", str(cache),
            "--reference-seeds", str(reference_seeds),
            *(["--multi-agent"] if layout == "paper" else [])]


def sweep_figures(process: dict[str, Any], summary: dict[str, Any],
                  evaluation: dict[str, Any]) -> dict[str, Any]:
    """The timings of one sweep and the ratios to highway-env (module docstring).

    Args:
        process: `run_logged`'s record of the subprocess (wall_s, loads).
        summary: its summary.json (timing: compile_s, train_s, eval_s, reproduce_wall_s).
        evaluation: its training/eval.json ("runs"; "reference": simulated_steps, seconds).
    """
    timing, learner, aggregate = summary["timing"], summary["learner"], summary["aggregate"]
    runs = len(evaluation["runs"])
    env_steps_per_run = (learner["n_envs"] * learner["rollout_steps"]
                         * learner["num_iterations"])
    replay = evaluation["reference"]
    reference_steps_per_s = replay["simulated_steps"] / replay["seconds"]
    reference_per_run_s = env_steps_per_run / reference_steps_per_s
    train_per_run_s = timing["train_s"] / runs
    wall_per_run_s = process["wall_s"] / runs
    return {**process, "runs": runs, "env_steps_per_run": env_steps_per_run,
            "compile_s": timing["compile_s"], "train_s": timing["train_s"],
            "eval_s": timing["eval_s"], "replay_s": replay["seconds"],
            "replay_env_steps": replay["simulated_steps"],
            "reference_env_steps_per_s": reference_steps_per_s,
            "reference_per_run_s": reference_per_run_s,
            "train_per_run_s": train_per_run_s, "wall_per_run_s": wall_per_run_s,
            "ratio_train": reference_per_run_s / train_per_run_s,
            "ratio_wall": reference_per_run_s / wall_per_run_s,
            "sharing_effect": [aggregate[f"effect_reward_diff{end}"]
                               for end in ("", "_ci_low", "_ci_high")],
            "learner": learner}


def markdown(result: dict[str, Any]) -> str:
    """The RESULTS.md section of one benchmark run."""
    s = result["sweep"]
    wall_ok = "met" if s["wall_s"] <= TARGET_WALL_S else "not met"
    ratio_ok = "met" if s["ratio_train"] >= TARGET_RATIO else "not met"
    return "\n".join([
        SECTION, "",
        f"`python -m benchmarks.layout_sweep --layout {result['layout']} --seeds "
        f"{result['seeds']}` ({result['date']}; {result['machine']}; load "
        f"{s['load_before'][0]} -> {s['load_after'][0]}). One subprocess, `{s['command']}`, "
        f"with a fresh compilation cache (cold): {s['runs']} runs (both scenarios x "
        f"{result['seeds']} seeds) of {s['env_steps_per_run']:,} env steps each, evaluated "
        f"in JAX, the first {result['reference_seeds']} seeds per scenario replayed in "
        "highway-env. The peer is that replay: highway-env's multi-agent reference stepping "
        "the same layout with the trained policies in the same process, extrapolated to a "
        "run's env steps with no learning (a lower bound on a highway-env learner).", "",
        "| | seconds |", "|---|---|",
        f"| whole command (wall-clock) | {s['wall_s']:.0f} ({format_duration(s['wall_s'])}) |",
        f"| compiling the training loop | {s['compile_s']:.0f} |",
        f"| training, all runs | {s['train_s']:.0f} |",
        f"| evaluation (JAX, and the highway-env replay) | {s['eval_s']:.0f} |",
        f"| of which the highway-env replay ({s['replay_env_steps']:,} env steps) | "
        f"{s['replay_s']:.0f} |", "",
        f"- Target: the sweep in at most {TARGET_WALL_S / 60:.0f} minutes: **{wall_ok}** "
        f"({s['wall_s'] / 60:.1f} min).",
        f"- Per run: JAX training {s['train_per_run_s']:.1f} s; the whole command "
        f"{s['wall_per_run_s']:.1f} s per run. highway-env: "
        f"{s['reference_env_steps_per_s']:.1f} env steps/s, so "
        f"{s['reference_per_run_s'] / 3600:.1f} h for one run's env steps.",
        f"- Ratio, highway-env over JAX per run: **{s['ratio_train']:.0f}x** (training loop), "
        f"{s['ratio_wall']:.0f}x (whole command). Target at least {TARGET_RATIO:.0f}x: "
        f"**{ratio_ok}**.",
        "- The sweep's sharing effect (return per receiver, with minus without, all cases, "
        "nominal start): {:+.3f} [{:+.3f}, {:+.3f}].".format(*s["sharing_effect"]),
        ""])


def benchmark(args: argparse.Namespace, log=print) -> dict[str, Any]:
    """Run the sweep in a temporary folder and return its figures."""
    with tempfile.TemporaryDirectory(prefix="layout_sweep_") as tmp:
        out = Path(tmp) / "out"
        command = sweep_command(args.layout, args.seeds, out, Path(tmp) / "xla",
                                args.reference_seeds)
        process = run_logged(command, out, log, verbose=args.verbose)
        summary = json.loads((out / "summary.json").read_text())
        evaluation = json.loads((out / "training" / "eval.json").read_text())
        if args.keep is not None:  # the sweep's results folder, kept (its tables, eval.json)
            shutil.copytree(out, args.keep, dirs_exist_ok=True)
    return {"date": datetime.date.today().isoformat(), "machine": machine(),
            "layout": args.layout, "seeds": args.seeds, "reference_seeds": args.reference_seeds,
            "sweep": sweep_figures(process, summary, evaluation)}


def main(argv: list[str] | None = None) -> int:
    from jaxmerge.layout import LAYOUTS

    parser = argparse.ArgumentParser(prog="python -m benchmarks.layout_sweep",
                                     description=__doc__.split("\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--layout", default="two_by_two",
                        help=f"a multi-agent layout ({', '.join(LAYOUTS)})")
    parser.add_argument("--seeds", type=positive_int, default=20, help="seeds per scenario")
    parser.add_argument("--reference-seeds", type=positive_int, default=2,
                        help="seeds per scenario replayed in highway-env (the peer)")
    parser.add_argument("--keep", type=Path, default=None,
                        help="keep the sweep's results folder (train.reproduce --layout's "
                             "tables, figures, training/ and log.txt) there, e.g. "
                             "train/results/layouts/NAME")
    parser.add_argument("--json", type=Path, default=RAW)
    parser.add_argument("--no-write", action="store_true",
                        help="print the section; leave RESULTS.md alone")
    parser.add_argument("--verbose", action="store_true", help="echo the subprocess's output")
    args = parser.parse_args(argv)
    if args.layout not in LAYOUTS:
        print(f"error: unknown layout {args.layout!r}; one of {sorted(LAYOUTS)}",
              file=sys.stderr)
        return 2
    if args.reference_seeds > args.seeds:
        print(f"error: --reference-seeds {args.reference_seeds} > --seeds {args.seeds}",
              file=sys.stderr)
        return 2
    result = benchmark(args)
    text = markdown(result)
    print(text)
    args.json.write_text(json.dumps(result, indent=1) + "\n")
    if not args.no_write:
        write_section(SECTION, text)
    print(f"wrote {args.json}" + ("" if args.no_write else " and benchmarks/RESULTS.md"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
