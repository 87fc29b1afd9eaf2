"""`python -m train.reproduce`: the paper's Table 1, both scenarios x 5 seeds, ours beside theirs.

    python -m train.reproduce                       # fast preset -> train/results/
    python -m train.reproduce --preset paper        # the paper's hyperparameters (slow)
    python -m train.reproduce --out DIR --no-reference

Trains the 10 runs together (`train.experiment`), evaluates them (`train.evaluation`: the
nominal start as in the paper, jittered starts, and highway-env), then writes to `--out`:

    table1.md    Table 1's layout: per intent and trigger, cumulative reward (mean +- standard
                 error over seeds) and crash rate (share of seeds that crash), with and without
                 intent sharing, ours beside the paper's; then the checks and the timings
    table1.csv   the same figures, one row per case
    table1.png   ours and the paper's rewards per case
    training/    the experiment's own files (config.json, metrics.csv, eval.json, ...)
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from train.agents.dqn import config as presets
from train.agents.dqn.config import DQNConfig
from train.evaluation import CASE_LABELS, EvalConfig
from train.experiment import ExperimentConfig, run_experiment
from train.plots import table1_comparison

DEFAULT_OUT = Path("train/results")

# The paper's Table 1 (Mahajan & Zhang 2023): per case (reward mean, its standard error, crash
# rate in %) with intent sharing, then without. Quoted, not computed.
PAPER_TABLE1: dict[str, tuple[float, float, float, float, float, float]] = {
    "IDLE": (2.725, 0.087, 0.0, 1.416, 2.566, 20.0),
    "LANE_LEFT@220": (3.616, 0.000, 0.0, 3.144, 0.338, 0.0),
    "LANE_LEFT@250": (3.481, 0.000, 0.0, 2.855, 0.577, 0.0),
    "LANE_LEFT@280": (3.481, 0.000, 0.0, 2.701, 0.514, 0.0),
    "FASTER@190": (3.149, 0.000, 0.0, 2.848, 0.389, 0.0),
    "FASTER@220": (2.993, 0.000, 0.0, 2.660, 0.354, 0.0),
    "FASTER@250": (2.767, 0.000, 0.0, 2.587, 0.272, 0.0),
    "SLOWER@160": (2.957, 0.742, 0.0, 1.490, 3.072, 20.0),
    "SLOWER@190": (2.898, 0.562, 0.0, 1.436, 2.894, 20.0),
    "SLOWER@220": (2.736, 0.486, 0.0, -0.121, 3.010, 40.0),
}
INTENT_TEX = {"IDLE": "IDLE", "LANE_LEFT": "LANE_LEFT", "FASTER": "FASTER", "SLOWER": "SLOWER"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.reproduce",
        description="Reproduce the paper's Table 1: train both scenarios x 5 seeds, evaluate "
                    "on the 10 intent cases, write table1.md / .csv / .png beside the paper's "
                    "numbers.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results folder")
    parser.add_argument("--preset", choices=presets.PRESETS, default="fast",
                        help="'fast' (default) or 'paper' (the paper's hyperparameters, one env "
                             "per run: slow)")
    parser.add_argument("--n-envs", type=int, default=None,
                        help="envs per run (default: the preset's)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per scenario (0..N-1)")
    parser.add_argument("--eval-starts", type=int, default=EvalConfig.num_starts,
                        help="jittered starts per case and run")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the highway-env evaluation")
    parser.add_argument("--from-run", type=Path, default=None,
                        help="no training: build the tables from a finished experiment folder "
                             "(its eval.json, config.json and run.json), e.g. a "
                             "`python -m train.dqn --preset paper --seeds 5` run")
    return parser


def table_rows(evaluation: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per case: ours (nominal start) and the paper's, with and without sharing."""
    summary = evaluation["summary"]
    rows = []
    for c, label in enumerate(CASE_LABELS):
        ours_on, ours_off = summary["sharing"][c], summary["no_sharing"][c]
        paper = PAPER_TABLE1[label]
        row = {
            "intent": ours_on["intent"], "trigger": ours_on["trigger"],
            "sharing_reward_mean": ours_on["nominal_return_mean"],
            "sharing_reward_se": ours_on["nominal_return_se"],
            "sharing_crash_pct": 100 * ours_on["nominal_crash_rate"],
            "no_sharing_reward_mean": ours_off["nominal_return_mean"],
            "no_sharing_reward_se": ours_off["nominal_return_se"],
            "no_sharing_crash_pct": 100 * ours_off["nominal_crash_rate"],
            "paper_sharing_reward_mean": paper[0], "paper_sharing_reward_se": paper[1],
            "paper_sharing_crash_pct": paper[2], "paper_no_sharing_reward_mean": paper[3],
            "paper_no_sharing_reward_se": paper[4], "paper_no_sharing_crash_pct": paper[5],
        }
        for scenario, ours in (("sharing", ours_on), ("no_sharing", ours_off)):
            for key in ("jittered_return_mean", "jittered_return_se",
                        "jittered_episode_crash_rate", "reference_return_mean",
                        "jax_minus_reference_max_abs"):
                if key in ours:
                    row[f"{scenario}_{key}"] = ours[key]
        rows.append(row)
    return rows


def checks(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The paper's two claims, on our nominal-start figures."""
    crash_free = [r["sharing_crash_pct"] == 0.0 for r in rows]
    better = [r["sharing_reward_mean"] >= r["no_sharing_reward_mean"] for r in rows]
    return {
        "sharing_crash_free_cases": int(sum(crash_free)),
        "sharing_not_worse_cases": int(sum(better)),
        "cases": len(rows),
        "sharing_crash_free_all": all(crash_free),
        "sharing_not_worse_all": all(better),
    }


def _pm(mean: float, se: float) -> str:
    return f"{mean:.3f} ± {se:.3f}"


def markdown_table(rows: list[dict[str, Any]], seeds: int, title: str) -> str:
    """Table 1's layout; the better of with / without sharing (ours) in bold, as the paper."""
    lines = [f"### {title}", "",
             "| Intent | Trigger (m) | With sharing: reward (ours) | (paper) | crash % (ours) "
             "| (paper) | Without sharing: reward (ours) | (paper) | crash % (ours) | (paper) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        on, off = (_pm(r["sharing_reward_mean"], r["sharing_reward_se"]),
                   _pm(r["no_sharing_reward_mean"], r["no_sharing_reward_se"]))
        if r["sharing_reward_mean"] > r["no_sharing_reward_mean"]:
            on = f"**{on}**"
        elif r["no_sharing_reward_mean"] > r["sharing_reward_mean"]:
            off = f"**{off}**"
        trigger = "N/A" if r["trigger"] is None else f"{r['trigger']:g}"
        lines.append(
            f"| {INTENT_TEX[r['intent']]} | {trigger} | {on} | "
            f"{_pm(r['paper_sharing_reward_mean'], r['paper_sharing_reward_se'])} | "
            f"{r['sharing_crash_pct']:.1f} | {r['paper_sharing_crash_pct']:.1f} | {off} | "
            f"{_pm(r['paper_no_sharing_reward_mean'], r['paper_no_sharing_reward_se'])} | "
            f"{r['no_sharing_crash_pct']:.1f} | {r['paper_no_sharing_crash_pct']:.1f} |")
    lines += ["", f"Nominal start, one deterministic episode per seed; mean ± standard error "
                  f"over {seeds} seeds; crash % = share of seeds whose policy crashes."]
    return "\n".join(lines)


def beyond_table(rows: list[dict[str, Any]]) -> str:
    """Jittered starts and the highway-env check, per case."""
    if "sharing_jittered_return_mean" not in rows[0]:
        return ""
    has_ref = "sharing_reference_return_mean" in rows[0]
    head = ("| Case | with: jittered reward | with: episode crash % | without: jittered reward "
            "| without: episode crash % |")
    rule = "|---|---|---|---|---|"
    if has_ref:
        head += " with: highway-env reward | without: highway-env reward | max abs JAX - HE |"
        rule += "---|---|---|"
    lines = ["### Beyond the paper: jittered starts, and the same policies in highway-env", "",
             head, rule]
    for label, r in zip(CASE_LABELS, rows, strict=True):
        with_j = _pm(r["sharing_jittered_return_mean"], r["sharing_jittered_return_se"])
        line = (f"| {label} | {with_j}"
                f" | {100 * r['sharing_jittered_episode_crash_rate']:.1f} | "
                f"{_pm(r['no_sharing_jittered_return_mean'], r['no_sharing_jittered_return_se'])}"
                f" | {100 * r['no_sharing_jittered_episode_crash_rate']:.1f} |")
        if has_ref:
            diff = max(r["sharing_jax_minus_reference_max_abs"],
                       r["no_sharing_jax_minus_reference_max_abs"])
            line += (f" {r['sharing_reference_return_mean']:.3f} | "
                     f"{r['no_sharing_reference_return_mean']:.3f} | {diff:.2e} |")
        lines.append(line)
    return "\n".join(lines)


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["case", *rows[0].keys()])
        writer.writeheader()
        for label, row in zip(CASE_LABELS, rows, strict=True):
            writer.writerow({"case": label, **row})


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    wall_start = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    if args.from_run is not None:
        evaluation = json.loads((args.from_run / "eval.json").read_text())
        config = DQNConfig.from_dict(json.loads((args.from_run / "config.json").read_text())["dqn"])
        run = json.loads((args.from_run / "run.json").read_text())
        timing, status = dict(run["timing"]), f"{run['status']} (tables from {args.from_run})"
        seeds = len({r["seed"] for r in evaluation["runs"]})
    else:
        config = presets.preset(args.preset, args.n_envs)
        exp = ExperimentConfig(dqn=config, seeds=tuple(range(args.seeds)),
                               sharing=(True, False), out=out / "training",
                               evaluation=EvalConfig(num_starts=args.eval_starts,
                                                     reference=not args.no_reference))
        result = run_experiment(exp, log=lambda line: print(line, flush=True))
        if result.evaluation is None:
            print("no evaluation (interrupted): no table written", file=sys.stderr)
            return 130
        evaluation, timing, status = result.evaluation, dict(result.timing), result.status
        seeds = args.seeds
        timing["reproduce_wall_s"] = time.perf_counter() - wall_start
    rows = table_rows(evaluation)
    verdict = checks(rows)
    wall = timing.get("reproduce_wall_s", timing.get("wall_s", float("nan")))
    title = (f"Table 1, reproduced: {config.preset} preset, {seeds} seeds per scenario, "
             f"{config.n_envs} env(s) per run, {config.total_steps:,} env steps per run")
    text = [markdown_table(rows, seeds, title), "", beyond_table(rows), "",
            "### The paper's claims, on our nominal-start figures", "",
            f"- with sharing, crash-free on the nominal start for every seed: "
            f"{verdict['sharing_crash_free_cases']} of {verdict['cases']} cases",
            f"- with-sharing reward >= without-sharing reward: "
            f"{verdict['sharing_not_worse_cases']} of {verdict['cases']} cases", "",
            "### Timing (this machine, this run)", "",
            f"- wall-clock after imports: {wall:.1f} s",
            f"- compilation of the training loop: {timing.get('compile_s', float('nan')):.1f} s;"
            f" training: {timing.get('train_s', float('nan')):.1f} s "
            f"({timing.get('env_steps_per_s', float('nan')):,.0f} env steps/s over all runs); "
            f"evaluation: {timing.get('eval_s', float('nan')):.1f} s",
            f"- status: {status}", ""]
    (out / "table1.md").write_text("\n".join(text))
    write_csv(out / "table1.csv", rows)
    ours = {f"{k}_{s}": np.array([r[f"{k}_reward_{s}"] for r in rows])
            for k in ("sharing", "no_sharing") for s in ("mean", "se")}
    paper = {f"{k}_{s}": np.array([r[f"paper_{k}_reward_{s}"] for r in rows])
             for k in ("sharing", "no_sharing") for s in ("mean", "se")}
    table1_comparison(out / "table1.png", CASE_LABELS, ours, paper, title=title)
    (out / "summary.json").write_text(json.dumps({"checks": verdict, "timing": timing,
                                                  "rows": rows}, indent=2) + "\n")
    print("\n".join(text))
    print(f"wrote {out / 'table1.md'}, table1.csv, table1.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
