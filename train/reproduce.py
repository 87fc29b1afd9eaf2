"""`python -m train.reproduce`: the paper's Table 1, both scenarios x 20 seeds, ours beside theirs.

    python -m train.reproduce                       # pqn-planner, 20 seeds -> train/results/
    python -m train.reproduce --seeds 50            # more seeds, the same program
    python -m train.reproduce --preset fast --seeds 5 --out train/results/fast
    python -m train.reproduce --preset paper --seeds 5   # the paper's SB3 DQN (slow)
    python -m train.reproduce --out DIR --no-reference
    python -m train.reproduce --specialists         # and per intent, receivers trained on it alone
    python -m train.reproduce --layout two_by_two   # the same question on a multi-agent layout
    python -m train.reproduce --layout paper two_by_two one_by_three dense   # and across them

Trains every run (seeds x the two scenarios) together (`train.experiment`), evaluates them
(`train.evaluation`: the nominal start as in the paper, jittered starts, and highway-env), then
writes to `--out`:

    table1.md    Table 1's layout: per intent and trigger, cumulative reward (mean +- standard
                 error over seeds, and its 95 % bootstrap CI) and crash rate (share of seeds
                 that crash, and its Wilson CI), with and without intent sharing, ours beside
                 the paper's; the sharing effect per case and over all cases (with minus
                 without, P(with > without), crash shares, each with its CI; `train.stats`);
                 then the paper's claims as these figures show them, and the timings
    table1.csv   the same figures, one row per case
    table1.png   ours (95 % CI error bars) and the paper's (+- its standard error) rewards
    summary.json the checks, timings, rows and the all-cases row
    training/    the experiment's own files (config.json, metrics.csv, eval.json, ...)
    specialists/ with --specialists, the specialists' experiment (the same files)

Beside the learned returns, per case, the planner's values (`--yardstick`, the committed
`train/results/yardstick/yardstick.json` by default: V_intent and V_none, what the intent is
worth to a receiver that plans) and, with --specialists, the specialists' returns.

`--layout NAME` (other than `paper`, the default: the above) asks the same question on a
multi-agent layout of `jaxmerge.layout.LAYOUTS`: its receivers trained by the multi-agent PQN
(`mapqn` preset, `--mixer`) as `python -m train.dqn --layout` trains them (`train.dqn.
run_layout`), both scenarios x `--seeds` in one program, evaluated on every senders' case of
the layout (nominal and jittered starts), the runs of each scenario's first
`--reference-seeds` seeds (default 2) replayed in highway-env's multi-agent reference (each
case's nominal start and its first `--reference-starts` jittered ones), and written to
`--out` (default `train/results/layouts/<NAME>/`) as `train.layout_results` describes:
table.md, table.csv, summary.json, learning_curves.png, sharing_effect.png and training/.
There is no yardstick or specialists there.

`--layout A B ...` (several names) runs each so (the paper's two cars through the same
multi-agent learner, as `--multi-agent`: the like-for-like two-car case) into `--out`/NAME
(default `train/results/layouts/`), then writes the summary across them to `--out`
(`train.layout_results`: summary.md, summary.json, sharing_by_layout.png; Table 1's
summary.json beside them, `--table1`). `--from-run DIR` rebuilds every layout's tables from
DIR/NAME/training and the summary, with no training.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.layout import LAYOUTS
from train import stats
from train.agents.mapqn import config as mapqn_presets
from train.checkpoint import CheckpointError
from train.dqn import (
    SINGLE_AGENT_LAYOUT,
    add_common_arguments,
    add_multi_agent_argument,
    check_writable,
    config_from_args,
    evaluate_trained,
    existing_mode,
    exit_status,
    learner_value,
    multi_agent,
    reference_settings,
    run_layout,
    setup_compile_cache,
    trained_runs,
)
from train.evaluation import CASE_LABELS, EvalConfig, mean_se
from train.experiment import ExperimentConfig, learner_config, run_experiment, write_json
from train.interrupts import stops_cleanly
from train.layout_results import (
    TABLE1_SUMMARIES,
    find_table1,
    layout_line,
    table1_line,
    write_layout_results,
    write_summary,
)
from train.plots import table1_comparison
from train.run_folder import RunFolderError, atomic_write, check_same_run, strict_json

DEFAULT_OUT = Path("train/results")
LAYOUT_OUT = Path("train/results/layouts")  # --layout NAME: LAYOUT_OUT / NAME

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


YARDSTICK = Path("train/results/yardstick/yardstick.json")
DEFAULT_SEEDS = "20"  # seeds per scenario
DEFAULT_REFERENCE_SEEDS = 5  # highway-env cross-checks the paper's number of seeds per scenario


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.reproduce",
        description="Reproduce the paper's Table 1: train both scenarios x 20 seeds (PQN "
                    "with the planner's demonstrations by default) in one program, evaluate "
                    "on the 10 intent cases, write "
                    "table1.md / .csv / .png and summary.json (confidence intervals over "
                    "seeds, the sharing effect per case) beside the paper's numbers.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_common_arguments(parser, seeds_default=DEFAULT_SEEDS,
                         reference_seeds=DEFAULT_REFERENCE_SEEDS)
    parser.add_argument("--out", type=Path, default=None,
                        help=f"results folder (default: {DEFAULT_OUT}, with --layout NAME "
                             f"{LAYOUT_OUT}/NAME)")
    parser.add_argument("--layout", nargs="+", default=[SINGLE_AGENT_LAYOUT],
                        help="'paper' (the paper's Table 1) or a multi-agent layout of "
                             "jaxmerge.layout.LAYOUTS (" + ", ".join(
                                 name for name in LAYOUTS if name != SINGLE_AGENT_LAYOUT)
                             + "): the same question, its receivers trained by the "
                             "multi-agent PQN ('mapqn' preset); several names: each of them "
                             "so (the paper's too, as with --multi-agent) into --out/NAME, "
                             "then the summary across them")
    parser.add_argument("--table1", type=Path, default=None,
                        help="with several --layout names: Table 1's summary.json, shown "
                             "beside the layouts (default: the first of " + ", ".join(
                                 str(p) for p in TABLE1_SUMMARIES) + " that exists)")
    parser.add_argument("--note", action="append", default=[],
                        help="with several --layout names: a line under summary.md's table "
                             "(repeatable), e.g. which layouts were not run and why")
    parser.add_argument("--mixer", choices=mapqn_presets.MIXERS, default="independent",
                        help="with --layout: the multi-agent PQN's targets")
    add_multi_agent_argument(parser)
    parser.add_argument("--specialists", action="store_true",
                        help="also train the specialists: per intent, the same learner and "
                             "seeds trained with sharing on that intent's cases alone (4 more "
                             "runs per seed: about 3x the time), beside Table 1")
    parser.add_argument("--yardstick", type=Path, default=YARDSTICK,
                        help="the planner's values per case (`python -m train.yardstick`'s "
                             "yardstick.json), beside the learned returns")
    parser.add_argument("--from-run", type=Path, default=None,
                        help="no training: build the tables from a finished experiment folder "
                             "(its eval.json, config.json and run.json), e.g. a "
                             "`python -m train.dqn --preset paper --seeds 5` run")
    parser.add_argument("--evaluate-run", type=Path, default=None,
                        help="with --layout: no training; evaluate the policies of a finished "
                             "training folder (its checkpoint.msgpack and run.json; e.g. after "
                             "an interrupted evaluation) and write its eval.json and the tables")
    return parser


def per_seed_nominal(evaluation: dict[str, Any]) -> dict[str, dict[str, np.ndarray]]:
    """The nominal start's per-seed figures, per scenario.

    Args:
        evaluation: `train.evaluation.evaluate`'s dict; reads "nominal" ({"return",
            "crashed"}: (R, 10), arrays or lists) and "runs" (R dicts with "sharing", "seed").

    Returns:
        {"sharing": {...}, "no_sharing": {...}}, each {"return": (n, 10) float64,
        "crashed": (n, 10) bool, "seed": (n,) int}, one row per run of that scenario.
    """
    sharing = np.array([bool(run["sharing"]) for run in evaluation["runs"]])
    returns = np.asarray(evaluation["nominal"]["return"], np.float64)
    crashed = np.asarray(evaluation["nominal"]["crashed"], bool)
    seeds = np.array([int(run.get("seed", r)) for r, run in enumerate(evaluation["runs"])])
    if returns.shape != crashed.shape or returns.shape[0] != len(sharing):
        raise ValueError(f"nominal return {returns.shape} / crashed {crashed.shape} do not "
                         f"match the {len(sharing)} runs")
    return {name: {"return": returns[mask], "crashed": crashed[mask], "seed": seeds[mask]}
            for name, mask in (("sharing", sharing), ("no_sharing", ~sharing))}


def _scenario_stats(returns: np.ndarray, crashed: np.ndarray, prefix: str,
                    n_resamples: int, seed: int) -> dict[str, Any]:
    """Reward CI (bootstrap over seeds) and crash-share CI (Wilson) of one scenario's (n,)
    per-seed figures."""
    reward = stats.mean_ci(returns, n_resamples=n_resamples, seed=seed)
    crash = stats.proportion_ci(int(crashed.sum()), crashed.size)
    return {f"{prefix}_reward_ci_low": reward.low, f"{prefix}_reward_ci_high": reward.high,
            f"{prefix}_reward_ci_method": reward.method,
            f"{prefix}_crash_pct_ci_low": 100 * crash.low,
            f"{prefix}_crash_pct_ci_high": 100 * crash.high, f"{prefix}_seeds": crashed.size}


def _effect_stats(on: np.ndarray, off: np.ndarray, on_crashed: np.ndarray,
                  off_crashed: np.ndarray, n_resamples: int, seed: int) -> dict[str, Any]:
    """With minus without sharing over seeds: the reward difference, P(with > without) and
    the crash-share difference (in % points), each with its 95 % bootstrap CI."""
    kw = {"n_resamples": n_resamples, "seed": seed}
    return {
        **stats.difference_ci(on, off, **kw).as_dict("effect_reward_diff"),
        **stats.probability_of_improvement(on, off, **kw).as_dict("effect_p_better"),
        **stats.difference_ci(on_crashed.astype(np.float64), off_crashed.astype(np.float64),
                              **kw).as_dict("effect_crash_pct_diff", scale=100.0),
    }


def table_rows(evaluation: dict[str, Any], n_resamples: int = stats.N_RESAMPLES,
               seed: int = stats.SEED) -> list[dict[str, Any]]:
    """One row per case: ours (nominal start) and the paper's, with and without sharing, and
    the sharing effect.

    Means and standard errors come from `evaluation["summary"]`; the confidence intervals
    (`train.stats`) from the per-seed figures of `evaluation["nominal"]` (`per_seed_nominal`),
    so they are over the same seeds. Per scenario: `*_reward_ci_low/high` (BCa bootstrap of
    the mean), `*_crash_pct_ci_low/high` (Wilson, the share of seeds that crash); the effect,
    with minus without: `effect_reward_diff`, `effect_p_better` (P(with > without)),
    `effect_crash_pct_diff`, each with `_ci_low/high`.
    """
    summary = evaluation["summary"]
    per_seed = per_seed_nominal(evaluation)
    rows = []
    for c, label in enumerate(CASE_LABELS):
        ours_on, ours_off = summary["sharing"][c], summary["no_sharing"][c]
        paper = PAPER_TABLE1[label]
        row: dict[str, Any] = {"intent": ours_on["intent"], "trigger": ours_on["trigger"]}
        for name, ours in (("sharing", ours_on), ("no_sharing", ours_off)):
            returns = per_seed[name]["return"][:, c]
            if not np.isclose(returns.mean(), ours["nominal_return_mean"], rtol=1e-6,
                              atol=1e-6):
                raise ValueError(f"{label}, {name}: evaluation['nominal'] (mean "
                                 f"{returns.mean():.6f}) is not what evaluation['summary'] "
                                 f"summarises ({ours['nominal_return_mean']:.6f})")
            row.update({f"{name}_reward_mean": ours["nominal_return_mean"],
                        f"{name}_reward_se": ours["nominal_return_se"],
                        f"{name}_crash_pct": 100 * ours["nominal_crash_rate"]})
            row.update(_scenario_stats(returns, per_seed[name]["crashed"][:, c], name,
                                       n_resamples, seed))
        row.update({
            "paper_sharing_reward_mean": paper[0], "paper_sharing_reward_se": paper[1],
            "paper_sharing_crash_pct": paper[2], "paper_no_sharing_reward_mean": paper[3],
            "paper_no_sharing_reward_se": paper[4], "paper_no_sharing_crash_pct": paper[5],
        })
        row.update(_effect_stats(per_seed["sharing"]["return"][:, c],
                                 per_seed["no_sharing"]["return"][:, c],
                                 per_seed["sharing"]["crashed"][:, c],
                                 per_seed["no_sharing"]["crashed"][:, c], n_resamples, seed))
        for scenario, ours in (("sharing", ours_on), ("no_sharing", ours_off)):
            for key in ("jittered_return_mean", "jittered_return_se",
                        "jittered_episode_crash_rate", "reference_return_mean",
                        "jax_minus_reference_max_abs", "reference_seeds"):
                if key in ours:
                    row[f"{scenario}_{key}"] = ours[key]
        rows.append(row)
    return rows


def aggregate_row(evaluation: dict[str, Any], n_resamples: int = stats.N_RESAMPLES,
                  seed: int = stats.SEED) -> dict[str, Any]:
    """All cases at once: each seed's mean over the 10 cases, then mean and CI over seeds.

    The same keys as `table_rows`' ours and effect columns. The crash share here is the share
    of (seed, case) pairs that crash, i.e. the mean over seeds of each seed's share of
    crashing cases; its CI is a bootstrap over seeds (`mean_ci`), not a binomial one: the
    cases of one seed share its policy, so they are not independent trials.
    """
    per_seed = per_seed_nominal(evaluation)
    row: dict[str, Any] = {"case": "all cases"}
    seed_means = {name: per_seed[name]["return"].mean(axis=1) for name in per_seed}
    seed_crashes = {name: per_seed[name]["crashed"].mean(axis=1) for name in per_seed}
    for name in ("sharing", "no_sharing"):
        mean, se = mean_se(seed_means[name])
        reward = stats.mean_ci(seed_means[name], n_resamples=n_resamples, seed=seed)
        crash = stats.mean_ci(seed_crashes[name], n_resamples=n_resamples, seed=seed)
        row.update({
            f"{name}_reward_mean": float(mean), f"{name}_reward_se": float(se),
            f"{name}_reward_ci_low": reward.low, f"{name}_reward_ci_high": reward.high,
            f"{name}_reward_ci_method": reward.method,
            f"{name}_crash_pct": 100 * crash.estimate,
            f"{name}_crash_pct_ci_low": 100 * crash.low,
            f"{name}_crash_pct_ci_high": 100 * crash.high,
            f"{name}_seeds": int(seed_means[name].size),
        })
    kw = {"n_resamples": n_resamples, "seed": seed}
    row.update({
        **stats.difference_ci(seed_means["sharing"], seed_means["no_sharing"],
                              **kw).as_dict("effect_reward_diff"),
        **stats.probability_of_improvement(seed_means["sharing"], seed_means["no_sharing"],
                                           **kw).as_dict("effect_p_better"),
        **stats.difference_ci(seed_crashes["sharing"], seed_crashes["no_sharing"],
                              **kw).as_dict("effect_crash_pct_diff", scale=100.0),
    })
    return row


def checks(rows: list[dict[str, Any]],
           aggregate: dict[str, Any] | None = None) -> dict[str, Any]:
    """The paper's two claims, on our nominal-start figures: how many cases meet each (point
    estimates), and in how many the 95 % CI of the with-minus-without difference lies on
    either side of 0 (where `rows` carry the CIs of `table_rows`)."""
    crash_free = [r["sharing_crash_pct"] == 0.0 for r in rows]
    better = [r["sharing_reward_mean"] >= r["no_sharing_reward_mean"] for r in rows]
    verdict: dict[str, Any] = {
        "sharing_crash_free_cases": int(sum(crash_free)),
        "sharing_not_worse_cases": int(sum(better)),
        "cases": len(rows),
        "sharing_crash_free_all": all(crash_free),
        "sharing_not_worse_all": all(better),
    }
    if "effect_reward_diff_ci_low" not in rows[0]:
        return verdict

    def sides(key: str, reference: float = 0.0) -> list[int]:
        return [stats.Interval(r[key], r[f"{key}_ci_low"], r[f"{key}_ci_high"], "").side(
            reference) for r in rows]

    crash, reward, better_p = (sides("effect_crash_pct_diff"), sides("effect_reward_diff"),
                               sides("effect_p_better", 0.5))
    free_upper = [r["sharing_crash_pct_ci_high"] for r, free in zip(rows, crash_free,
                                                                     strict=True) if free]
    verdict.update({
        "seeds_per_scenario": sorted({int(r[f"{s}_seeds"]) for r in rows
                                      for s in ("sharing", "no_sharing")}),
        "sharing_crash_free_upper_pct_max": max(free_upper) if free_upper else None,
        "crash_diff_ci_below_0_cases": crash.count(-1),
        "crash_diff_ci_above_0_cases": crash.count(1),
        "reward_diff_ci_above_0_cases": reward.count(1),
        "reward_diff_ci_below_0_cases": reward.count(-1),
        "p_better_ci_above_half_cases": better_p.count(1),
        "p_better_ci_below_half_cases": better_p.count(-1),
    })
    if aggregate is not None:
        verdict["aggregate"] = {key: aggregate[key] for key in (
            "sharing_reward_mean", "no_sharing_reward_mean", "effect_reward_diff",
            "effect_reward_diff_ci_low", "effect_reward_diff_ci_high", "effect_p_better",
            "effect_p_better_ci_low", "effect_p_better_ci_high", "sharing_crash_pct",
            "no_sharing_crash_pct", "effect_crash_pct_diff", "effect_crash_pct_diff_ci_low",
            "effect_crash_pct_diff_ci_high")}
    return verdict


def _num(value: float, digits: int) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _pm(mean: float, se: float) -> str:
    return f"{mean:.3f} ± {se:.3f}"


def _bound(value: float, digits: int) -> str:
    """A CI bound to `digits` decimals, or to 2 significant digits where that would round a
    non-zero bound to 0 (its sign decides whether the CI excludes 0)."""
    text = f"{value:.{digits}f}"
    if value != 0 and float(text) == 0:
        text = f"{value:.2g}"
    return text


def _ci(low: float, high: float, digits: int = 2) -> str:
    if not (np.isfinite(low) and np.isfinite(high)):
        return "n/a"
    return f"[{_bound(low, digits)}, {_bound(high, digits)}]"


def _crash(r: dict[str, Any], scenario: str) -> str:
    """Crash % and its CI, e.g. "20.0 [3.6, 62.4]"."""
    text = f"{r[f'{scenario}_crash_pct']:.1f}"
    if f"{scenario}_crash_pct_ci_low" in r:
        text += " " + _ci(r[f"{scenario}_crash_pct_ci_low"], r[f"{scenario}_crash_pct_ci_high"],
                          1)
    return text


def _ci_methods(rows: list[dict[str, Any]]) -> str:
    methods = [r[f"{s}_reward_ci_method"] for r in rows for s in ("sharing", "no_sharing")]
    counts = {m: methods.count(m) for m in dict.fromkeys(methods)}
    return ", ".join(f"{m} {k}" for m, k in counts.items())


def markdown_table(rows: list[dict[str, Any]], seeds: int, title: str) -> str:
    """Table 1's layout, with our 95 % CIs; the better of with / without sharing (ours) in
    bold, as the paper."""
    lines = [f"### {title}", "",
             "| Intent | Trigger (m) | With sharing: reward (ours) | 95% CI | (paper) "
             "| crash % (ours) [95% CI] | (paper) | Without sharing: reward (ours) | 95% CI "
             "| (paper) | crash % (ours) [95% CI] | (paper) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        on, off = (_pm(r["sharing_reward_mean"], r["sharing_reward_se"]),
                   _pm(r["no_sharing_reward_mean"], r["no_sharing_reward_se"]))
        if r["sharing_reward_mean"] > r["no_sharing_reward_mean"]:
            on = f"**{on}**"
        elif r["no_sharing_reward_mean"] > r["sharing_reward_mean"]:
            off = f"**{off}**"
        trigger = "N/A" if r["trigger"] is None else f"{r['trigger']:g}"
        on_ci, off_ci = (_ci(r.get(f"{s}_reward_ci_low", np.nan),
                             r.get(f"{s}_reward_ci_high", np.nan))
                         for s in ("sharing", "no_sharing"))
        lines.append(
            f"| {INTENT_TEX[r['intent']]} | {trigger} | {on} | {on_ci} | "
            f"{_pm(r['paper_sharing_reward_mean'], r['paper_sharing_reward_se'])} | "
            f"{_crash(r, 'sharing')} | {r['paper_sharing_crash_pct']:.1f} | {off} | {off_ci} | "
            f"{_pm(r['paper_no_sharing_reward_mean'], r['paper_no_sharing_reward_se'])} | "
            f"{_crash(r, 'no_sharing')} | {r['paper_no_sharing_crash_pct']:.1f} |")
    lines += ["", f"Nominal start, one deterministic episode per seed; mean ± standard error "
                  f"over {seeds} seeds; crash % = share of seeds whose policy crashes."]
    if "sharing_reward_ci_method" in rows[0]:
        lines[-1] += (
            f" 95% CI of the mean reward: bootstrap over seeds (`scipy.stats.bootstrap`, "
            f"{stats.N_RESAMPLES:,} resamples; BCa, percentile where BCa degenerates, [v, v] "
            f"where every seed scores v; here: {_ci_methods(rows)}); of the crash %: Wilson "
            f"score (`scipy.stats.binomtest`). The paper's ± is its standard error, over 5 "
            f"seeds.")
    return "\n".join(lines)


def effect_table(rows: list[dict[str, Any]], aggregate: dict[str, Any] | None = None) -> str:
    """The sharing effect per case (and over all cases): with minus without, P(with >
    without) and the crash shares, each with its 95 % CI; a CI that excludes 0 (0.5 for the
    probability) in bold."""
    lines = ["### The sharing effect per case", "",
             "| Case | reward, with − without | 95% CI | P(with > without) | 95% CI "
             "| crash % with [95% CI] | crash % without [95% CI] "
             "| crash %, with − without [95% CI] |",
             "|---|---|---|---|---|---|---|---|"]

    def ci(r: dict[str, Any], key: str, reference: float = 0.0, digits: int = 2) -> str:
        text = _ci(r[f"{key}_ci_low"], r[f"{key}_ci_high"], digits)
        side = stats.Interval(r[key], r[f"{key}_ci_low"], r[f"{key}_ci_high"], "").side(
            reference)
        return f"**{text}**" if side else text

    labelled = list(zip(CASE_LABELS, rows, strict=True))
    if aggregate is not None:
        labelled.append(("**all cases** (mean per seed)", aggregate))
    for label, r in labelled:
        lines.append(
            f"| {label} | {r['effect_reward_diff']:+.3f} | {ci(r, 'effect_reward_diff')} | "
            f"{r['effect_p_better']:.2f} | {ci(r, 'effect_p_better', 0.5)} | "
            f"{_crash(r, 'sharing')} | {_crash(r, 'no_sharing')} | "
            f"{r['effect_crash_pct_diff']:+.1f} {ci(r, 'effect_crash_pct_diff', digits=1)} |")
    lines += ["", "Nominal reward, with minus without sharing: difference of the means over "
                  "seeds, 95% BCa bootstrap CI with each scenario's seeds resampled on their own "
                  "(`scipy.stats.bootstrap(..., paired=False)`). P(with > without): the share of "
                  "(with-sharing seed, without-sharing seed) pairs in which the with-sharing run "
                  "scores more, ties counting one half (probability of improvement, Agarwal et "
                  "al. 2021: Mann-Whitney U / (n m), `scipy.stats.mannwhitneyu`; 0.5: no "
                  "tendency), 95% percentile bootstrap CI. Crash %: share of seeds, Wilson CI; "
                  "their difference (% points): bootstrap CI. Bold: a CI that excludes 0 (0.5). "
                  "All cases: each seed's mean over the 10 cases, then over seeds; its crash % "
                  "is the share of (seed, case) pairs that crash, with a bootstrap CI over seeds "
                  "(one seed's cases share its policy: they are not independent trials)."]
    return "\n".join(lines)


def claims_markdown(verdict: dict[str, Any]) -> str:
    """'The paper's claims, as the figures show them': per claim, the cases that meet it and
    those where the CI of the with-minus-without difference excludes 0, either way."""
    n = verdict["cases"]
    lines = ["### The paper's claims, as the figures show them", ""]
    if "reward_diff_ci_above_0_cases" not in verdict:
        return "\n".join(lines + [
            f"- with sharing, crash-free on the nominal start for every seed: "
            f"{verdict['sharing_crash_free_cases']} of {n} cases",
            f"- with-sharing reward >= without-sharing reward: "
            f"{verdict['sharing_not_worse_cases']} of {n} cases"])
    seeds = "/".join(str(s) for s in verdict["seeds_per_scenario"])
    crash_unresolved = (n - verdict["crash_diff_ci_below_0_cases"]
                        - verdict["crash_diff_ci_above_0_cases"])
    reward_unresolved = (n - verdict["reward_diff_ci_above_0_cases"]
                         - verdict["reward_diff_ci_below_0_cases"])
    upper = verdict["sharing_crash_free_upper_pct_max"]
    bound = ("" if upper is None else
             f" (with {seeds} seeds, no crash still allows a crash rate up to "
             f"{upper:.1f} % at 95 %, Wilson)")
    lines += [
        f"1. **With sharing, crash-free in every case.** Met (no seed crashes with sharing) in "
        f"{verdict['sharing_crash_free_cases']} of {n} cases{bound}. Crash share with minus "
        f"without sharing, 95% CI: below 0 (sharing crashes less) in "
        f"{verdict['crash_diff_ci_below_0_cases']} cases, above 0 (sharing crashes more) in "
        f"{verdict['crash_diff_ci_above_0_cases']}, containing 0 in {crash_unresolved}.",
        f"2. **Sharing >= no sharing in every case.** Met by the means in "
        f"{verdict['sharing_not_worse_cases']} of {n} cases. Reward with minus without, 95% "
        f"CI: above 0 (sharing better) in {verdict['reward_diff_ci_above_0_cases']} cases, "
        f"below 0 (sharing worse) in {verdict['reward_diff_ci_below_0_cases']}, containing 0 "
        f"in {reward_unresolved}; P(with > without), 95% CI: above 0.5 in "
        f"{verdict['p_better_ci_above_half_cases']}, below 0.5 in "
        f"{verdict['p_better_ci_below_half_cases']}.",
    ]
    agg = verdict.get("aggregate")
    if agg is not None:
        lines.append(
            f"3. **Over all cases** (each seed's mean over the {n} cases): with minus without "
            f"{agg['effect_reward_diff']:+.3f} "
            f"{_ci(agg['effect_reward_diff_ci_low'], agg['effect_reward_diff_ci_high'])}, "
            f"P(with > without) {agg['effect_p_better']:.2f} "
            f"{_ci(agg['effect_p_better_ci_low'], agg['effect_p_better_ci_high'])}; (seed, "
            f"case) pairs that crash {agg['sharing_crash_pct']:.1f} % with sharing, "
            f"{agg['no_sharing_crash_pct']:.1f} % without (difference "
            f"{agg['effect_crash_pct_diff']:+.1f} "
            f"{_ci(agg['effect_crash_pct_diff_ci_low'], agg['effect_crash_pct_diff_ci_high'], 1)}"
            f" % points).")
    lines += ["", "A claim about every case holds, at this confidence, only where every case's "
                  "CI lies on its side of 0; 'met' counts point estimates. The per-case CIs are "
                  "95 % each, not jointly: were every effect 0, at least one of 10 independent "
                  "cases' intervals would exclude 0 by chance in 40 % of tables (1 - 0.95^10)."]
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
    lines += ["", "Jittered: `--eval-starts` starts per case and seed, the same for every seed; "
                  "episode crash % over all of them."]
    if has_ref:
        lines[-1] += (f" highway-env: the nominal episodes of the runs of each scenario's first "
                      f"{rows[0].get('sharing_reference_seeds', '?')} seeds "
                      "(`--reference-seeds`), greedy on highway-env's own observations; "
                      "max abs JAX - HE: the largest difference of a run's return between "
                      "the two simulators.")
    return "\n".join(lines)


def specialists_experiment(exp: ExperimentConfig) -> ExperimentConfig:
    """The specialists of an experiment: its learner and seeds, with sharing, one variant per
    intent whose runs train on that intent's cases alone (`EnvParams.intents`); evaluated in
    the JAX env only (their highway-env check is the main runs')."""
    return dataclasses.replace(
        exp, sharing=(True,), out=exp.out.parent / "specialists",
        variants=tuple({"group": intent, "intents": [intent]} for intent in sc.INTENTS),
        evaluation=dataclasses.replace(exp.evaluation, reference=False))


def specialist_figures(evaluation: dict[str, Any], n_resamples: int = stats.N_RESAMPLES,
                       seed: int = stats.SEED) -> list[dict[str, Any]]:
    """Per case, the nominal reward of the specialists of its intent (the runs whose
    "intents" is [that intent]): mean, standard error and 95 % bootstrap CI over seeds, and
    the share of seeds that crash."""
    returns = np.asarray(evaluation["nominal"]["return"], np.float64)
    crashed = np.asarray(evaluation["nominal"]["crashed"], bool)
    out = []
    for c, (intent, _) in enumerate(sc.CASES):
        mine = np.array([run.get("intents") == [intent] for run in evaluation["runs"]])
        if not mine.any():
            raise ValueError(f"no specialist of {intent} in the specialists' eval.json")
        values = returns[mine, c]
        mean, se = mean_se(values)
        ci = stats.mean_ci(values, n_resamples=n_resamples, seed=seed)
        out.append({"specialist_reward_mean": float(mean), "specialist_reward_se": float(se),
                    "specialist_reward_ci_low": ci.low, "specialist_reward_ci_high": ci.high,
                    "specialist_crash_pct": 100 * float(crashed[mine, c].mean()),
                    "specialist_seeds": int(mine.sum())})
    return out


def planner_values(path: Path) -> list[dict[str, float]] | None:
    """Per case, the planner's nominal values (`train.yardstick`): V_case (the case known),
    V_intent (the intent only: sharing), V_none (nothing: no sharing); None without the
    file."""
    if not path.exists():
        return None
    rows = json.loads(path.read_text())["summary"]["rows"]
    if [r["label"] for r in rows] != list(CASE_LABELS):
        raise ValueError(f"{path}: its cases are not the 10 of the scenario")
    return [{f"v_{level}": float(r[level]["nominal"]) for level in ("case", "intent", "none")}
            for r in rows]


def yardstick_table(rows: list[dict[str, Any]], aggregate: dict[str, Any]) -> str:
    """Per case, the learned nominal returns beside what the intent is worth to a receiver
    that plans (V_intent with sharing, V_none without) and beside the specialists; the value
    of sharing twice: the planner's (V_intent - V_none) and the trained receiver's."""
    has_planner = "v_intent" in rows[0]
    has_specialists = "specialist_reward_mean" in rows[0]
    if not (has_planner or has_specialists):
        return ""
    head = ["Case"]
    if has_planner:
        head += ["V_case (planner, case known)", "V_intent (planner, intent told)"]
    if has_specialists:
        head += ["specialists (trained on the intent's cases) [95% CI]"]
    head += ["with sharing (trained) [95% CI]"]
    if has_planner:
        head += ["V_none (planner, nothing told)"]
    head += ["without sharing (trained) [95% CI]"]
    if has_planner:
        head += ["value of sharing: planner"]
    head += ["value of sharing: trained [95% CI]"]
    lines = ["### What the intent is worth: the planner, the specialists, the trained receiver",
             "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def trained(r, name):
        return (f"{r[f'{name}_reward_mean']:.3f} "
                f"{_ci(r[f'{name}_reward_ci_low'], r[f'{name}_reward_ci_high'])}")

    labelled = list(zip(CASE_LABELS, rows, strict=True)) + [("**mean over cases**", aggregate)]
    for label, r in labelled:
        cells = [label]
        if has_planner:
            cells += [f"{r['v_case']:.3f}", f"{r['v_intent']:.3f}"]
        if has_specialists:
            cells += [trained(r, "specialist")]
        cells += [trained(r, "sharing")]
        if has_planner:
            cells += [f"{r['v_none']:.3f}"]
        cells += [trained(r, "no_sharing")]
        if has_planner:
            cells += [f"{r['v_intent'] - r['v_none']:+.3f}"]
        cells += [f"{r['effect_reward_diff']:+.3f} "
                  f"{_ci(r['effect_reward_diff_ci_low'], r['effect_reward_diff_ci_high'])}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Nominal start. V_*: the planner's closed-loop returns (`jaxmerge.planning`, "
                  "`python -m train.yardstick`; lower bounds on the optimum: achievable "
                  "policies, replayed in highway-env), no learner involved. Specialists: the "
                  "same learner and seeds, with sharing, each trained on one intent's cases "
                  "alone (what a receiver that knows the intent can learn); a with-sharing "
                  "receiver trained on every case should match them. Mean over cases: each "
                  "seed's mean over the 10 cases, then over seeds."]
    return "\n".join(lines)


def add_yardsticks(rows: list[dict[str, Any]], aggregate: dict[str, Any],
                   planner: list[dict[str, float]] | None,
                   specialists: list[dict[str, Any]] | None,
                   specialist_seed_means: np.ndarray | None) -> None:
    """Adds the planner's values and the specialists' figures to the rows (in place) and
    their means over cases (the specialists': each seed's mean, with its CI) to `aggregate`."""
    for extra in (planner, specialists):
        for row, more in zip(rows, extra or (), strict=False):
            row.update(more)
    if planner is not None:
        for key in ("v_case", "v_intent", "v_none"):
            aggregate[key] = float(np.mean([r[key] for r in planner]))
    if specialist_seed_means is not None:
        mean, se = mean_se(specialist_seed_means)
        ci = stats.mean_ci(specialist_seed_means)
        aggregate.update({"specialist_reward_mean": float(mean),
                          "specialist_reward_se": float(se),
                          "specialist_reward_ci_low": ci.low,
                          "specialist_reward_ci_high": ci.high})


def specialist_seed_means(evaluation: dict[str, Any]) -> np.ndarray:
    """(seeds,) each seed's mean over the 10 cases of its intent's specialist's return."""
    returns = np.asarray(evaluation["nominal"]["return"], np.float64)
    seeds = sorted({int(run["seed"]) for run in evaluation["runs"]})
    out = np.zeros((len(seeds), len(sc.CASES)))
    for r, run in enumerate(evaluation["runs"]):
        for c, (intent, _) in enumerate(sc.CASES):
            if run.get("intents") == [intent]:
                out[seeds.index(int(run["seed"])), c] = returns[r, c]
    return out.mean(axis=1)


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=["case", *rows[0].keys()])
    writer.writeheader()
    for label, row in zip(CASE_LABELS, rows, strict=True):
        writer.writerow({"case": label, **row})
    atomic_write(path, text.getvalue())


def write_results(out: Path, evaluation: dict[str, Any], title: str, seeds: int,
                  timing: dict[str, Any], status: str,
                  specialists: dict[str, Any] | None = None,
                  planner: list[dict[str, float]] | None = None) -> str:
    """Table 1, the sharing effect, the yardsticks, the checks and the timings from
    `evaluation` (an `eval.json`), `specialists` (the specialists' eval.json, or None) and
    `planner` (`planner_values`, or None): writes table1.md, table1.csv, table1.png and
    summary.json to `out` and returns table1.md's text. `timing` gains "statistics_s" (the
    CIs' time)."""
    start = time.perf_counter()
    rows = table_rows(evaluation)
    aggregate = aggregate_row(evaluation)
    verdict = checks(rows, aggregate)
    add_yardsticks(rows, aggregate, planner,
                   None if specialists is None else specialist_figures(specialists),
                   None if specialists is None else specialist_seed_means(specialists))
    timing["statistics_s"] = time.perf_counter() - start
    wall = timing.get("reproduce_wall_s", timing.get("wall_s", float("nan")))
    text = [markdown_table(rows, seeds, title), "", effect_table(rows, aggregate), "",
            yardstick_table(rows, aggregate), "", beyond_table(rows), "",
            claims_markdown(verdict), "",
            "### Timing (this machine, this run)", "",
            f"- wall-clock after imports: {wall:.1f} s",
            f"- compilation of the training loop: {timing.get('compile_s', float('nan')):.1f} s;"
            f" training: {timing.get('train_s', float('nan')):.1f} s "
            f"({timing.get('env_steps_per_s', float('nan')):,.0f} env steps/s over all runs); "
            f"evaluation: {timing.get('eval_s', float('nan')):.1f} s; statistics over seeds: "
            f"{timing['statistics_s']:.2f} s",
            f"- status: {status}", ""]
    atomic_write(out / "table1.md", "\n".join(text))
    write_csv(out / "table1.csv", rows)
    ours = {f"{k}_{s}": np.array([r[f"{k}_reward_{s}"] for r in rows])
            for k in ("sharing", "no_sharing") for s in ("mean", "se", "ci_low", "ci_high")}
    paper = {f"{k}_{s}": np.array([r[f"paper_{k}_reward_{s}"] for r in rows])
             for k in ("sharing", "no_sharing") for s in ("mean", "se")}
    table1_comparison(out / "table1.png", CASE_LABELS, ours, paper, title=title)
    atomic_write(out / "summary.json", json.dumps(strict_json({
        "checks": verdict, "timing": timing, "rows": rows, "aggregate": aggregate,
        "statistics": {"confidence": stats.CONFIDENCE, "n_resamples": stats.N_RESAMPLES,
                       "seed": stats.SEED, "over": "seeds (runs) per scenario"},
    }), indent=2) + "\n")
    return "\n".join(text)


def matching_specialists(run_folder: Path) -> dict | None:
    """The eval.json of the specialists beside a finished run (`<parent>/specialists`, where
    `--specialists` writes them beside `<parent>/training`), when they were trained with the
    run's learner (same config: preset, envs, steps); else None, so that a table never sets
    another experiment's specialists beside a run."""
    folder = run_folder.parent / "specialists"
    try:
        theirs = json.loads((folder / "config.json").read_text())["learner"]
        ours = json.loads((run_folder / "config.json").read_text())["learner"]
        evaluation = json.loads((folder / "eval.json").read_text())
    except (OSError, ValueError, KeyError):
        return None
    return evaluation if theirs == ours else None


def read_finished_run(folder: Path):
    """(learner config, eval.json, run.json) of a finished experiment folder (`--from-run`),
    its files checked to belong to one run; one-line errors naming the file."""
    files = check_same_run(folder, ("config.json", "eval.json", "run.json"))
    return learner_config(files["config.json"]), files["eval.json"], files["run.json"]


def check_layout_args(args: argparse.Namespace) -> None:
    """A one-line `ValueError` for arguments that do not go with `--layout NAME`."""
    multi_agent(args)  # an unknown layout, or a single-agent --preset with a layout
    layout = LAYOUTS[args.layout]
    if args.specialists:
        raise ValueError(f"--specialists trains the paper's single receiver per intent; "
                         f"not with --layout {args.layout}")
    if layout.num_receivers < 1:
        raise ValueError(f"--layout {args.layout} has no receivers: nothing to train")
    if layout.num_senders < 1:
        raise ValueError(f"--layout {args.layout} has no senders: no intent to share")


def _previous_timing(out: Path) -> dict | None:
    """The timing of the run that wrote `out`'s summary.json (its tables rebuilt with
    --from-run keep it), if it has the whole command's wall time."""
    try:
        timing = json.loads((out / "summary.json").read_text())["timing"]
    except (OSError, ValueError, KeyError):
        return None
    return timing if "reproduce_wall_s" in timing else None


def layout_main(args: argparse.Namespace, wall_start: float) -> int:
    """`--layout NAME`: train (or read `--from-run`), evaluate, write the layout's tables."""
    log = lambda line: print(line, flush=True)  # noqa: E731
    out: Path = args.out or LAYOUT_OUT / args.layout
    try:
        check_layout_args(args)
        check_writable(out)
        if args.from_run is not None and args.evaluate_run is not None:
            raise ValueError("--from-run reads an evaluation, --evaluate-run makes one: "
                             "give one of them")
        if args.evaluate_run is not None:
            checkpoint, trained = trained_runs(args.evaluate_run)
            config = checkpoint.config
        elif args.from_run is None:
            config = config_from_args(args)
        else:
            config, evaluation, run = read_finished_run(args.from_run)
        source = args.from_run or args.evaluate_run
        if source is not None and getattr(config, "layout", None) != args.layout:
            raise ValueError(f"{source} trained layout {getattr(config, 'layout', 'paper')!r}, "
                             f"not {args.layout!r}")
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.from_run is not None:
        timing = dict(evaluation.get("timing") or _previous_timing(out) or run["timing"])
        status = f"{evaluation.get('status', run['status'])} (tables from {args.from_run})"
        seeds = len({r["seed"] for r in evaluation["runs"]})
        metrics_csv = args.from_run / "metrics.csv"
    else:
        setup_compile_cache(args, log=log)
        if args.evaluate_run is None:
            exp = ExperimentConfig(learner=config, seeds=args.seeds, sharing=(True, False),
                                   out=out / "training", evaluation=None)
            try:
                result, evaluation = run_layout(exp, args.layout, args.eval_starts, log,
                                                existing=existing_mode(args),
                                                **reference_settings(args))
            except (RunFolderError, CheckpointError) as error:
                print(f"error: {error}", file=sys.stderr)
                return 2
        else:
            exp = ExperimentConfig(learner=config,
                                   seeds=tuple(dict.fromkeys(r["seed"] for r in trained.runs)),
                                   sharing=(True, False), out=args.evaluate_run,
                                   evaluation=None)
            result, evaluation = evaluate_trained(exp, args.layout, trained, args.eval_starts,
                                                  log, **reference_settings(args))
        if evaluation is None:
            print("no evaluation (interrupted): no table written", file=sys.stderr)
            return exit_status(result)
        timing, status, seeds = dict(result.timing), result.status, len(exp.seeds)
        if args.evaluate_run is None:
            timing["reproduce_wall_s"] = time.perf_counter() - wall_start
        else:
            timing["reproduce_wall_s"] = timing["wall_s"] + timing["eval_s"]
            timing["note"] = ("trained and evaluated by two commands (--evaluate-run): "
                              "reproduce_wall_s is the training's wall_s plus eval_s")
        evaluation["timing"] = timing  # kept for --from-run's tables
        write_json(exp.out / "eval.json", evaluation)
        metrics_csv = exp.out / "metrics.csv"
    layout = LAYOUTS[args.layout]
    title = (f"Sharing on {args.layout} ({layout.num_senders} sender(s), "
             f"{layout.num_receivers} receivers, {layout.num_humans} humans): "
             f"{config.algorithm.upper()} ({config.preset} preset, {config.mixer}), "
             f"{seeds} seeds per scenario, {config.n_envs} envs per run, "
             f"{config.total_steps:,} env steps per run")
    extra = {"layout": args.layout, "seeds_per_scenario": seeds,
             "seeds": sorted({int(r["seed"]) for r in evaluation["runs"]}),
             "num_starts": evaluation.get("num_starts"), "learner": config.to_dict()}
    text = write_layout_results(out, evaluation, layout.cases, title, timing, status,
                                extra, metrics_csv)
    print(text)
    print(f"wrote {out / 'table.md'}, table.csv, summary.json, sharing_effect.png, "
          "learning_curves.png")
    return 0 if status.startswith("complete") else 130


def layouts_main(args: argparse.Namespace) -> int:
    """`--layout A B ...`: each layout as `--layout NAME --multi-agent` into `--out`/NAME
    (`--from-run DIR`: each from DIR/NAME/training), in order, then the summary across them
    into `--out` (default `LAYOUT_OUT`). A layout that fails or is interrupted stops the
    sweep; the summary then has the layouts finished before it."""
    out: Path = args.out or LAYOUT_OUT
    try:
        for name in args.layout:
            if name not in LAYOUTS:
                raise ValueError(f"--layout {name!r} is not a layout; choose from "
                                 f"{', '.join(LAYOUTS)}")
        if len(set(args.layout)) < len(args.layout):
            raise ValueError(f"--layout names a layout twice: {' '.join(args.layout)}")
        if args.evaluate_run is not None:
            raise ValueError("--evaluate-run evaluates one layout's folder: give one --layout")
        table1, table1_path = find_table1(args.table1)
        check_writable(out)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    lines, code = [], 0
    for name in args.layout:
        one = argparse.Namespace(**{
            **vars(args), "layout": name, "out": out / name, "multi_agent": True,
            "from_run": None if args.from_run is None else args.from_run / name / "training"})
        print(f"=== {name}", flush=True)
        code = layout_main(one, time.perf_counter())
        if code != 0:
            print(f"{name}: exited with {code}; the summary has the layouts finished before "
                  "it", file=sys.stderr)
            break
        lines.append(layout_line(name, json.loads((out / name / "summary.json").read_text())))
    if not lines:
        return code or 2
    paper = None if table1 is None else table1_line(table1, table1_path)
    print(write_summary(out, lines, paper, [f"{note}\n" for note in args.note]))
    print(f"wrote {out / 'summary.md'}, summary.json, sharing_by_layout.png")
    return code


@stops_cleanly
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    wall_start = time.perf_counter()
    if len(args.layout) > 1:
        return layouts_main(args)
    if args.table1 is not None or args.note:
        print("error: --table1 and --note go with several --layout names", file=sys.stderr)
        return 2
    args.layout = args.layout[0]
    try:
        layout_run = multi_agent(args)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if layout_run:
        return layout_main(args, wall_start)
    out: Path = args.out or DEFAULT_OUT
    try:
        check_writable(out)
        if args.from_run is None:
            config = config_from_args(args)
        else:
            config, evaluation, run = read_finished_run(args.from_run)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.from_run is not None:
        timing, status = dict(run["timing"]), f"{run['status']} (tables from {args.from_run})"
        seeds = len({r["seed"] for r in evaluation["runs"]})
        specialists = matching_specialists(args.from_run)
    else:
        setup_compile_cache(args, log=lambda line: print(line, flush=True))
        exp = ExperimentConfig(learner=config, seeds=args.seeds, sharing=(True, False),
                               out=out / "training",
                               evaluation=EvalConfig(num_starts=args.eval_starts,
                                                     reference=not args.no_reference,
                                                     reference_seeds=learner_value(
                                                         args.reference_seeds, False)))
        log = lambda line: print(line, flush=True)  # noqa: E731
        try:
            result = run_experiment(exp, log=log, existing=existing_mode(args))
        except (RunFolderError, CheckpointError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        if result.evaluation is None:
            print("no evaluation (interrupted): no table written", file=sys.stderr)
            return exit_status(result)
        evaluation, timing, status = result.evaluation, dict(result.timing), result.status
        seeds = len(args.seeds)
        specialists = None
        if args.specialists:
            print("the specialists: per intent, trained with sharing on its cases alone",
                  flush=True)
            try:
                more = run_experiment(specialists_experiment(exp), log=log,
                                      existing=existing_mode(args))
            except (RunFolderError, CheckpointError) as error:
                print(f"error: {error}", file=sys.stderr)
                return 2
            if more.evaluation is None:
                print("specialists interrupted: Table 1 without them", file=sys.stderr)
            else:
                specialists = more.evaluation
                timing["specialists_s"] = more.timing.get("wall_s")
        timing["reproduce_wall_s"] = time.perf_counter() - wall_start
    title = (f"Table 1, reproduced: {config.algorithm.upper()} ({config.preset} preset), "
             f"{seeds} seeds per scenario, {config.n_envs} env(s) per run, "
             f"{config.total_steps:,} env steps per run")
    try:
        planner = planner_values(args.yardstick)
    except (ValueError, KeyError, OSError) as error:
        print(f"error: --yardstick {args.yardstick}: {error}", file=sys.stderr)
        return 2
    text = write_results(out, evaluation, title, seeds, timing, status, specialists, planner)
    print(text)
    print(f"wrote {out / 'table1.md'}, table1.csv, table1.png, summary.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
