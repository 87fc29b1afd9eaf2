"""The tables and figures of `python -m train.reproduce --layout NAME`: the paper's question
(does intent sharing help the receivers?) on a multi-agent layout, over seeds.

Read from a layout experiment's eval.json (`train.agents.mapqn.evaluate.evaluate_runs`, its
"per_run_case": each run's figures per senders' case) and metrics.csv; written to the
results folder:

    table.md     per case of the senders' intents, with and without sharing: the return per
                 receiver (mean over seeds, its 95 % bootstrap CI), the share of seeds whose
                 episode had a receiver crash and an any-vehicle crash (Wilson CIs over
                 seeds), the merge rate, and the sharing effect (with minus without, its CI;
                 P(with > without)), all on the nominal start; the jittered starts' return
                 and crash share beside them; then per intent of each sender (the cases in
                 which that sender has that intent) and over all cases (the mean row);
                 then who crashes (where eval.json has it: per case with a crash, the
                 crashed receivers, senders and humans per episode and the slots that
                 crashed) and the same policies in highway-env (where eval.json has its
                 "reference": per case, both simulators' returns on the replayed runs,
                 their largest difference, the episodes with the same actions, and who
                 crashed in each)
    table.csv    the same figures, one row per case, group and the mean row
    summary.json the rows, groups, mean row, timing and settings
    learning_curves.png  training return and crash rate, mean over seeds per scenario
    sharing_effect.png   the sharing effect per case, group and over all cases, with its CI

Groups and the mean row are over seeds of each seed's mean over the cases (their crash
shares' CIs are bootstraps over seeds: a seed's cases share its policy, so they are not
independent trials). Every CI is `train.stats`'.

Across layouts (`python -m train.reproduce --layout A B ...`), into the parent folder:

    summary.md            per layout: the mean sharing effect over its cases (with minus
                          without, 95 % bootstrap CI over seeds), the returns, receiver and
                          any-vehicle crash rates with and without sharing, merge rates, the
                          jittered starts' effect and the wall time; per sender and intent the
                          sharing effect; the paper's Table 1 (`--table1`) beside them
    summary.json          the same figures
    sharing_by_layout.png the mean sharing effect per layout with its CI, Table 1's first
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jaxmerge.layout import LAYOUTS, PAPER, VEHICLE_GROUPS
from train import stats
from train.evaluation import mean_se
from train.run_folder import atomic_write, strict_json

SCENARIOS = ("sharing", "no_sharing")
METRICS = ("return", "merged", "receiver_crash", "any_crash")
SCENARIO_NAMES = {"sharing": "sharing", "no_sharing": "no sharing"}  # eval.json's summary keys


def per_seed(evaluation: dict[str, Any], kind: str = "nominal") -> dict[str, dict[str, np.ndarray]]:
    """Per scenario, {metric: (n seeds, C cases) float64, "seed": (n,)} from eval.json's
    "per_run_case"[kind]."""
    if "per_run_case" not in evaluation:
        raise ValueError("eval.json has no per_run_case (written before train.reproduce "
                         "--layout existed): rerun the evaluation")
    figures = evaluation["per_run_case"][kind]
    sharing = np.array([bool(run["sharing"]) for run in evaluation["runs"]])
    seeds = np.array([int(run.get("seed", r)) for r, run in enumerate(evaluation["runs"])])
    arrays = {k: np.asarray(figures[k], np.float64) for k in METRICS}
    cases = len(evaluation["cases"])
    for k, v in arrays.items():
        if v.shape != (len(sharing), cases):
            raise ValueError(f"per_run_case[{kind!r}][{k!r}] has shape {v.shape}, not "
                             f"({len(sharing)} runs, {cases} cases)")
    out = {}
    for name, mask in (("sharing", sharing), ("no_sharing", ~sharing)):
        if not mask.any():
            raise ValueError(f"no run {name.replace('_', ' ')} in eval.json: both scenarios "
                             "are needed for the sharing effect")
        out[name] = {**{k: v[mask] for k, v in arrays.items()}, "seed": seeds[mask]}
    return out


def _share(values: np.ndarray, single_case: bool, **kw) -> stats.Interval:
    """The crash share over seeds: Wilson where each seed is one trial (one case's nominal
    episode), else a bootstrap of the mean of each seed's share."""
    if single_case and np.all((values == 0) | (values == 1)):
        return stats.proportion_ci(int(values.sum()), values.size)
    return stats.mean_ci(values, **kw)


def figures(nominal: dict, jittered: dict | None, cases: np.ndarray,
            n_resamples: int = stats.N_RESAMPLES, seed: int = stats.SEED) -> dict[str, Any]:
    """The row of the cases `cases` (indices): each seed's mean over them, then per scenario
    mean, standard error and CIs over seeds, and the sharing effect (see the module
    docstring). Keys: `{scenario}_reward_mean/_se/_ci_low/_ci_high`,
    `{scenario}_{receiver,any}_crash_pct` (+ `_ci_low/_ci_high`), `{scenario}_merge_pct`,
    `{scenario}_seeds`, `{scenario}_jittered_reward_mean`,
    `{scenario}_jittered_{receiver,any}_crash_pct`; `effect_reward_diff`, `effect_p_better`,
    `effect_receiver_crash_pct_diff`, `effect_any_crash_pct_diff`,
    `effect_jittered_reward_diff` (each + `_ci_low/_ci_high`)."""
    kw = {"n_resamples": n_resamples, "seed": seed}
    single = len(cases) == 1
    mean = {name: {k: nominal[name][k][:, cases].mean(axis=1) for k in METRICS}
            for name in SCENARIOS}
    row: dict[str, Any] = {"cases": int(len(cases))}
    for name in SCENARIOS:
        m = mean[name]
        reward_mean, reward_se = mean_se(m["return"])
        reward = stats.mean_ci(m["return"], **kw)
        row.update({f"{name}_reward_mean": float(reward_mean),
                    f"{name}_reward_se": float(reward_se),
                    f"{name}_reward_ci_low": reward.low, f"{name}_reward_ci_high": reward.high})
        for crash in ("receiver", "any"):
            share = _share(m[f"{crash}_crash"], single, **kw)
            row.update(share.as_dict(f"{name}_{crash}_crash_pct", scale=100.0))
        row[f"{name}_merge_pct"] = 100 * float(m["merged"].mean())
        row[f"{name}_seeds"] = int(m["return"].size)
        if jittered is not None:
            for k, key in (("return", "jittered_reward_mean"),
                           ("receiver_crash", "jittered_receiver_crash_pct"),
                           ("any_crash", "jittered_any_crash_pct")):
                value = float(jittered[name][k][:, cases].mean())
                row[f"{name}_{key}"] = value if k == "return" else 100 * value
    on, off = mean["sharing"], mean["no_sharing"]
    row.update(stats.difference_ci(on["return"], off["return"], **kw).as_dict(
        "effect_reward_diff"))
    row.update(stats.probability_of_improvement(on["return"], off["return"], **kw).as_dict(
        "effect_p_better"))
    for crash in ("receiver", "any"):
        row.update(stats.difference_ci(on[f"{crash}_crash"], off[f"{crash}_crash"],
                                       **kw).as_dict(f"effect_{crash}_crash_pct_diff",
                                                     scale=100.0))
    if jittered is not None:
        row.update(stats.difference_ci(
            jittered["sharing"]["return"][:, cases].mean(axis=1),
            jittered["no_sharing"]["return"][:, cases].mean(axis=1), **kw).as_dict(
            "effect_jittered_reward_diff"))
    return row


def sender_groups(cases: list[tuple]) -> list[tuple[str, np.ndarray]]:
    """(label, case indices) per sender and intent: the cases in which that sender has that
    intent (`jaxmerge.layout.Layout.cases`' tuples of (intent, trigger))."""
    groups = []
    for m in range(len(cases[0])):
        intents = list(dict.fromkeys(case[m][0] for case in cases))
        for intent in intents:
            idx = np.array([c for c, case in enumerate(cases) if case[m][0] == intent])
            groups.append((f"sender {m + 1} {intent}", idx))
    return groups


def layout_rows(evaluation: dict[str, Any], cases: list[tuple],
                n_resamples: int = stats.N_RESAMPLES, seed: int = stats.SEED
                ) -> tuple[list[dict], list[dict], dict]:
    """(per case rows, per sender-intent group rows, the mean row over all cases), each a
    `figures` dict with its "case" label."""
    labels = list(evaluation["cases"])
    if len(cases) != len(labels):
        raise ValueError(f"eval.json has {len(labels)} cases, the layout {len(cases)}")
    nominal = per_seed(evaluation, "nominal")
    jittered = (per_seed(evaluation, "jittered")
                if "jittered" in evaluation["per_run_case"] else None)
    kw = {"n_resamples": n_resamples, "seed": seed}
    rows = [{"case": label, **figures(nominal, jittered, np.array([c]), **kw)}
            for c, label in enumerate(labels)]
    groups = [{"case": label, **figures(nominal, jittered, idx, **kw)}
              for label, idx in sender_groups(cases)]
    mean = {"case": "mean over cases",
            **figures(nominal, jittered, np.arange(len(labels)), **kw)}
    return rows, groups, mean


def _ci(low: float, high: float, digits: int = 3, pct: bool = False) -> str:
    if not (np.isfinite(low) and np.isfinite(high)):
        return "[n/a]"
    if pct:
        return f"[{low:.1f}, {high:.1f}]"
    return f"[{low:.{digits}f}, {high:.{digits}f}]"


def _cells(r: dict[str, Any]) -> list[str]:
    cells = []
    for name in SCENARIOS:
        cells.append(f"{r[f'{name}_reward_mean']:.3f} "
                     f"{_ci(r[f'{name}_reward_ci_low'], r[f'{name}_reward_ci_high'])}")
    cells.append(f"**{r['effect_reward_diff']:+.3f}** "
                 f"{_ci(r['effect_reward_diff_ci_low'], r['effect_reward_diff_ci_high'])}")
    cells.append(f"{r['effect_p_better']:.2f}")
    for crash in ("receiver", "any"):
        for name in SCENARIOS:
            key = f"{name}_{crash}_crash_pct"
            cells.append(f"{r[key]:.1f} {_ci(r[f'{key}_ci_low'], r[f'{key}_ci_high'], pct=True)}")
    cells.append(f"{r['sharing_merge_pct']:.1f} / {r['no_sharing_merge_pct']:.1f}")
    if "sharing_jittered_reward_mean" in r:
        cells.append(f"{r['sharing_jittered_reward_mean']:.3f} / "
                     f"{r['no_sharing_jittered_reward_mean']:.3f}")
        low, high = (r[f"effect_jittered_reward_diff_ci_{s}"] for s in ("low", "high"))
        cells.append(f"{r['effect_jittered_reward_diff']:+.3f} {_ci(low, high)}")
        cells.append(f"{r['sharing_jittered_any_crash_pct']:.1f} / "
                     f"{r['no_sharing_jittered_any_crash_pct']:.1f}")
    return cells


def _head(jittered: bool) -> list[str]:
    head = ["return per receiver, with sharing [95% CI]", "without sharing [95% CI]",
            "sharing effect (with - without) [95% CI]", "P(with > without)",
            "receiver crash % with [CI]", "without [CI]",
            "any-vehicle crash % with [CI]", "without [CI]", "merged % with / without"]
    if jittered:
        head += ["jittered return with / without", "jittered effect [95% CI]",
                 "jittered any crash % with / without"]
    return head


def markdown(rows: list[dict], groups: list[dict], mean: dict, title: str,
             notes: list[str]) -> str:
    """table.md's text: the per-case table (and the mean row), then the groups' table."""
    jittered = "sharing_jittered_reward_mean" in mean
    head = _head(jittered)

    def table(first: str, body: list[dict]) -> list[str]:
        lines = ["| " + " | ".join([first, *head]) + " |", "|" + "---|" * (len(head) + 1)]
        for r in body:
            lines.append("| " + " | ".join([r["case"], *_cells(r)]) + " |")
        lines.append("| " + " | ".join(["**mean over cases**", *_cells(mean)]) + " |")
        return lines

    crash_kind = ("the share of seeds whose nominal episode of the case had a receiver "
                  "crash / any vehicle crash (Wilson 95 % CI over seeds)")
    text = [f"## {title}", "", "### Per case of the senders' intents (nominal start)", "",
            *table("senders' case", rows), "",
            "### Per intent of each sender (the cases in which it has that intent)", "",
            *table("sender, intent", groups), "",
            "Return per receiver: the mean over the case's receivers of a receiver's return "
            "while active, per seed; mean over seeds and its 95 % bootstrap CI "
            "(`train.stats.mean_ci`). Sharing effect: with minus without sharing over seeds "
            "(`difference_ci`, the two scenarios' runs resampled independently), "
            f"P(with > without) its probability of improvement. Crash %: {crash_kind}; in "
            "the groups and the mean row, the mean over seeds of each seed's share of "
            "crashing cases, with a bootstrap CI over seeds. Merged %: receivers that ended "
            "on the highway without crashing. Groups and mean row: each seed's mean over "
            "the cases, then over seeds.", ""]
    if jittered:
        text += ["Jittered: the evaluation's jittered starts (the same for every run), each "
                 "seed's mean over them; any crash %: the share of those episodes.", ""]
    return "\n".join(text + notes)


def who_crashes(evaluation: dict[str, Any]) -> list[dict[str, Any]]:
    """Per case and scenario in which some vehicle crashed (nominal or jittered starts),
    from eval.json's "per_run_case" ("slot_crash", "{group}_crashed") and "slots": per kind
    of start, the mean over seeds of the crashed receivers / senders / humans per episode
    (`{kind}_{group}_crashed`) and each crashed slot's share ({name: share}: of seeds on the
    nominal start, of all episodes on the jittered ones). [] for an eval.json without them."""
    per_kind = evaluation["per_run_case"]
    if "slot_crash" not in per_kind["nominal"]:
        return []
    sharing = np.array([bool(run["sharing"]) for run in evaluation["runs"]])
    names = evaluation["slots"]
    rows = []
    for c, label in enumerate(evaluation["cases"]):
        for name, mask in (("sharing", sharing), ("no_sharing", ~sharing)):
            if not mask.any():
                continue
            row: dict[str, Any] = {"case": label, "scenario": name}
            for kind, figures in per_kind.items():
                slots = np.asarray(figures["slot_crash"], np.float64)[mask, c].mean(axis=0)
                row[f"{kind}_slots"] = {n: float(v) for n, v in zip(names, slots, strict=True)
                                        if v > 0}
                for group in VEHICLE_GROUPS:
                    row[f"{kind}_{group}_crashed"] = float(
                        np.asarray(figures[f"{group}_crashed"], np.float64)[mask, c].mean())
            if any(row[f"{kind}_slots"] for kind in per_kind):
                rows.append(row)
    return rows


def reference_rows(evaluation: dict[str, Any]) -> list[dict[str, Any]]:
    """Per kind of start, case (then "all cases") and scenario, the highway-env replay's
    `train.agents.mapqn.reference.compare` figures with "kind", "case" and "scenario"; []
    for an eval.json without a "reference"."""
    check = evaluation.get("reference")
    if not check:
        return []
    summary = {name: check["summary"][SCENARIO_NAMES[name]] for name in SCENARIOS
               if SCENARIO_NAMES[name] in check["summary"]}
    rows = []
    for kind in next(iter(summary.values())):
        for label in [*evaluation["cases"], "all cases"]:
            for name, kinds in summary.items():
                figures = kinds[kind]
                f = figures["all"] if label == "all cases" else figures["per_case"][label]
                rows.append({"kind": kind, "case": label, "scenario": name, **f})
    return rows


def _slots(shares: dict[str, float], pct: bool) -> str:
    if not shares:
        return "none"
    return ", ".join(f"{n} {100 * v:.0f} %" if pct else f"{n} ({v})"
                     for n, v in sorted(shares.items(), key=lambda item: -item[1]))


def _diff(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2e}"


def _counts(row: dict[str, Any], prefix: str) -> str:
    return " / ".join(f"{row[f'{prefix}_{g}_crashed']:.2f}" for g in VEHICLE_GROUPS)


def crash_markdown(who: list[dict], kinds: list[str]) -> list[str]:
    """table.md's "who crashes" section."""
    lines = ["### Who crashes (JAX evaluation)", ""]
    if not who:
        return lines + ["No vehicle crashed in any episode of the evaluation.", ""]
    head = ["senders' case", "scenario"]
    for kind in kinds:
        head += [f"{kind}: crashed receivers / senders / humans per episode",
                 f"{kind}: slots that crashed"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in who:
        cells = [r["case"], SCENARIO_NAMES[r["scenario"]]]
        for kind in kinds:
            cells += [_counts(r, kind), _slots(r[f"{kind}_slots"], pct=True)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + ["", "The cases in which some vehicle crashed. Crashed per episode: the mean "
                        "over seeds of the number of the group's vehicles that crashed (a "
                        "collision crashes both of its vehicles). Slots: each crashed "
                        "vehicle's share of the seeds (nominal start) or of all episodes "
                        "(jittered starts); receivers, senders and humans are numbered in "
                        "the layout's order.", ""]


def reference_markdown(rows: list[dict], check: dict[str, Any]) -> list[str]:
    """table.md's highway-env section."""
    lines = ["### The same policies in highway-env", "",
             f"Runs {check['runs']} (each scenario's first {check['seeds'] or 'all'} seeds, "
             f"`--reference-seeds`) replayed in highway-env's multi-agent reference from each "
             f"case's nominal start and its first {check['num_starts']} jittered starts "
             f"(`--reference-starts`), greedy on highway-env's own observations: "
             f"{check['simulated_steps']} highway-env steps in {check['seconds']:.0f} s. "
             f"Same actions in {100 * check['same_actions']:.1f} % of the episodes; largest "
             f"|JAX - highway-env| of a receiver's return {check['max_abs_return_diff']:.2e}, "
             f"{_diff(check['max_abs_return_diff_same_actions'])} in the episodes with the "
             "same actions.", ""]
    head = ["start", "senders' case", "scenario", "episodes", "return JAX", "highway-env",
            "same actions %", "max abs JAX - HE", "where the same actions",
            "any crash % JAX / HE",
            "crashed r / s / h per episode, JAX", "highway-env", "slots crashed, JAX (episodes)",
            "highway-env (episodes)"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([
            r["kind"], r["case"], SCENARIO_NAMES[r["scenario"]], str(r["episodes"]),
            f"{r['jax_return']:.3f}", f"{r['reference_return']:.3f}",
            f"{100 * r['same_actions']:.0f}", f"{r['max_abs_return_diff']:.2e}",
            _diff(r["max_abs_return_diff_same_actions"]),
            f"{100 * r['jax_any_crash_rate']:.0f} / {100 * r['reference_any_crash_rate']:.0f}",
            _counts(r, "jax"), _counts(r, "reference"),
            _slots(r["jax_crashed_slots"], pct=False),
            _slots(r["reference_crashed_slots"], pct=False)]) + " |")
    return lines + ["", "Return: the mean over the replayed runs, starts and receivers of a "
                        "receiver's return, in each simulator from the same starts. Same "
                        "actions: every receiver's action at every step equal in both; where "
                        "they are, the returns differ by float32 rounding only (the JAX "
                        "evaluation's float32 against highway-env's float64).", ""]


def write_csv(path: Path, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for row in rows for k in row))
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=keys)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(path, text.getvalue())


def scenario_curves(metrics_csv: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per scenario ("with sharing", "without sharing"), the training curves of metrics.csv
    averaged over its runs: "env_steps" (B,), and per metric "mean_return" / "crash_rate"
    its mean over runs and the mean -+ 1.96 standard errors ("_low", "_high"); NaN bins
    (no episode ended) are left out of the means."""
    with metrics_csv.open() as f:
        table = list(csv.DictReader(f))
    out = {}
    for sharing, label in (("1", "with sharing"), ("0", "without sharing")):
        mine = [r for r in table if r["sharing"] in (sharing, str(sharing == "1"))]
        if not mine:
            continue
        runs = sorted({r["run"] for r in mine}, key=int)
        steps = sorted({int(r["env_steps"]) for r in mine})
        curve: dict[str, np.ndarray] = {"env_steps": np.array(steps)}
        for key in ("mean_return", "crash_rate"):
            grid = np.full((len(runs), len(steps)), np.nan)
            for r in mine:
                grid[runs.index(r["run"]), steps.index(int(r["env_steps"]))] = float(r[key])
            count = np.sum(np.isfinite(grid), axis=0)
            safe = np.where(np.isfinite(grid), grid, 0.0)
            with np.errstate(invalid="ignore", divide="ignore"):
                m = np.where(count > 0, safe.sum(axis=0) / count, np.nan)
                var = ((np.where(np.isfinite(grid), grid - m, 0.0) ** 2).sum(axis=0)
                       / np.maximum(count - 1, 1))
                se = np.where(count > 1, np.sqrt(var / np.maximum(count, 1)), 0.0)
            curve[key], curve[f"{key}_low"], curve[f"{key}_high"] = m, m - 1.96 * se, m + 1.96 * se
        out[label] = curve
    return out


def write_layout_results(out: Path, evaluation: dict[str, Any], cases: list[tuple],
                         title: str, timing: dict[str, Any], status: str,
                         extra: dict[str, Any] | None = None,
                         metrics_csv: Path | None = None) -> str:
    """table.md, table.csv, summary.json, sharing_effect.png and (given `metrics_csv`)
    learning_curves.png into `out`; returns table.md's text."""
    from train.plots import effect_bars, scenario_learning_curves

    rows, groups, mean = layout_rows(evaluation, cases)
    wall = timing.get("reproduce_wall_s", timing.get("wall_s", float("nan")))
    notes = ["### Timing (this machine, this run)", "",
             f"- wall-clock: {wall:.1f} s; compilation of the training loop: "
             f"{timing.get('compile_s', float('nan')):.1f} s; training: "
             f"{timing.get('train_s', float('nan')):.1f} s "
             f"({timing.get('env_steps_per_s', float('nan')):,.0f} env steps/s over all "
             f"runs); evaluation: {timing.get('eval_s', float('nan')):.1f} s",
             f"- status: {status}", ""]
    who, checked = who_crashes(evaluation), reference_rows(evaluation)
    sections = []
    if "slot_crash" in evaluation["per_run_case"]["nominal"]:
        sections += crash_markdown(who, list(evaluation["per_run_case"]))
    if checked:
        sections += reference_markdown(checked, evaluation["reference"])
    text = markdown(rows, groups, mean, title, sections + notes)
    atomic_write(out / "table.md", text)
    write_csv(out / "table.csv", [*rows, *groups, mean])
    labelled = [*rows, *groups, mean]
    effect_bars(out / "sharing_effect.png", [r["case"] for r in labelled],
                np.array([r["effect_reward_diff"] for r in labelled]),
                np.array([r["effect_reward_diff_ci_low"] for r in labelled]),
                np.array([r["effect_reward_diff_ci_high"] for r in labelled]),
                title=title + "\nsharing effect on the return per receiver (with - without), "
                              "95 % bootstrap CI over seeds; right: groups and mean",
                split=len(rows))
    if metrics_csv is not None and metrics_csv.exists():
        scenario_learning_curves(out / "learning_curves.png", scenario_curves(metrics_csv),
                                 title=title)
    atomic_write(out / "summary.json", json.dumps(strict_json({
        **(extra or {}), "title": title, "status": status, "timing": timing,
        "cases": [r["case"] for r in rows], "rows": rows, "groups": groups,
        "aggregate": mean, "who_crashes": who, "reference": checked,
        "statistics": {"confidence": stats.CONFIDENCE, "n_resamples": stats.N_RESAMPLES,
                       "seed": stats.SEED, "over": "seeds (runs) per scenario",
                       "start": "nominal (jittered_* keys: the jittered starts)"},
    }), indent=2) + "\n")
    return text


# ------------------------------------------------------------------------------ across layouts
# `python -m train.reproduce --layout A B ...`: one line per layout (its summary.json's mean
# row), the paper's Table 1 beside them, in summary.md, summary.json and sharing_by_layout.png.
TABLE1_SUMMARIES = (Path("train/results/main-job-planner-20seeds/summary.json"),
                    Path("train/results/summary.json"))


def display_name(layout: str) -> str:
    """A layout's name in the tables: the paper's, trained here by the multi-agent PQN, says so
    (Table 1's row, from another learner, sits beside it)."""
    return "paper (multi-agent PQN)" if layout == PAPER.name else layout


def layout_line(name: str, summary: dict[str, Any]) -> dict[str, Any]:
    """One layout's figures for the summary, from its train.reproduce --layout summary.json."""
    layout, a = LAYOUTS[name], summary["aggregate"]
    keys = [k for k in a if k.startswith(("sharing_", "no_sharing_", "effect_"))]
    return {"layout": name, "senders": layout.num_senders, "receivers": layout.num_receivers,
            "humans": layout.num_humans, "cases": len(summary["cases"]),
            "seeds": summary.get("seeds_per_scenario"), "status": summary.get("status"),
            "wall_s": summary.get("timing", {}).get("reproduce_wall_s",
                                                    summary.get("timing", {}).get("wall_s")),
            "title": summary.get("title"), **{k: a[k] for k in keys},
            "intents": [{key: group.get(key) for key in INTENT_KEYS}
                        for group in summary.get("groups", [])]}


INTENT_KEYS = ("case", "cases", "effect_reward_diff", "effect_reward_diff_ci_low",
               "effect_reward_diff_ci_high", "effect_p_better")


def intent_markdown(lines: list[dict[str, Any]]) -> str:
    """The sharing effect per sender and intent (each layout's summary.json "groups": the
    cases in which that sender has that intent), one row per layout and group."""
    out = ["| layout | sender, intent | cases | sharing effect [95% CI] | P(with > without) |",
           "|---|---|---|---|---|"]
    for line in lines:
        for group in line.get("intents", []):
            out.append(f"| {display_name(line['layout'])} | {group['case']} | "
                       f"{group['cases']} | {_with_ci(group, 'effect_reward_diff', '+.3f')} | "
                       f"{_num(group.get('effect_p_better'), '.2f')} |")
    return "\n".join(out)


def table1_line(summary: dict[str, Any], source: Path) -> dict[str, Any]:
    """The paper layout's figures (Table 1's summary.json "aggregate": its crash share is the
    receiver's; there is no any-vehicle crash share there)."""
    a = summary["aggregate"]
    line = {"layout": "paper (Table 1)", "senders": 1, "receivers": 1, "humans": 4,
            "cases": len(summary["rows"]), "seeds": a.get("sharing_seeds"),
            "source": str(source), "wall_s": summary.get("timing", {}).get("reproduce_wall_s")}
    for name in ("sharing", "no_sharing"):
        for key in ("reward_mean", "reward_ci_low", "reward_ci_high"):
            line[f"{name}_{key}"] = a[f"{name}_{key}"]
        for key in ("", "_ci_low", "_ci_high"):
            line[f"{name}_receiver_crash_pct{key}"] = a[f"{name}_crash_pct{key}"]
    for key in ("effect_reward_diff", "effect_p_better"):
        for tail in ("", "_ci_low", "_ci_high"):
            line[key + tail] = a.get(key + tail)
    for tail in ("", "_ci_low", "_ci_high"):
        line["effect_receiver_crash_pct_diff" + tail] = a.get("effect_crash_pct_diff" + tail)
    return line


def _num(value, fmt: str) -> str:
    return "n/a" if value is None or not np.isfinite(value) else format(value, fmt)


def _with_ci(line: dict, key: str, fmt: str) -> str:
    """"value [low, high]" of `key` and its `_ci_low/_ci_high` (of "x_reward_mean":
    "x_reward_ci_low/high")."""
    if line.get(key) is None:
        return "n/a"
    base = key.removesuffix("_mean")
    return (f"{_num(line[key], fmt)} [{_num(line.get(base + '_ci_low'), fmt)}, "
            f"{_num(line.get(base + '_ci_high'), fmt)}]")


def summary_markdown(lines: list[dict[str, Any]]) -> str:
    head = ["layout", "senders x receivers (humans)", "cases", "seeds per scenario",
            "return per receiver with sharing [95% CI]", "without [95% CI]",
            "**sharing effect** [95% CI]", "P(with > without)",
            "receiver crash % with [CI]", "without [CI]",
            "any-vehicle crash % with [CI]", "without [CI]", "merged % with / without",
            "jittered effect [95% CI]", "wall time"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for line in lines:
        merged = ("n/a" if "sharing_merge_pct" not in line else
                  f"{line['sharing_merge_pct']:.1f} / {line['no_sharing_merge_pct']:.1f}")
        wall = line.get("wall_s")
        cells = [display_name(line["layout"]),
                 f"{line['senders']} x {line['receivers']} ({line['humans']})",
                 str(line["cases"]), str(line["seeds"]),
                 _with_ci(line, "sharing_reward_mean", ".3f"),
                 _with_ci(line, "no_sharing_reward_mean", ".3f"),
                 f"**{_with_ci(line, 'effect_reward_diff', '+.3f')}**",
                 _num(line.get("effect_p_better"), ".2f"),
                 _with_ci(line, "sharing_receiver_crash_pct", ".1f"),
                 _with_ci(line, "no_sharing_receiver_crash_pct", ".1f"),
                 _with_ci(line, "sharing_any_crash_pct", ".1f"),
                 _with_ci(line, "no_sharing_any_crash_pct", ".1f"), merged,
                 _with_ci(line, "effect_jittered_reward_diff", "+.3f"),
                 "n/a" if wall is None else f"{wall / 60:.1f} min"]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def write_summary(out: Path, layouts: list[dict[str, Any]], paper: dict[str, Any] | None,
                  notes: Sequence[str] = ()) -> str:
    """summary.md, summary.json and sharing_by_layout.png into `out`; returns summary.md."""
    from train.plots import effect_bars

    lines = ([paper] if paper is not None else []) + layouts
    text = ["# Does intent sharing help as the traffic grows?", "",
            "`python -m train.reproduce --layout " + " ".join(line["layout"] for line in layouts)
            + "` (each layout's folder holds its table.md per senders' case). Figures over all "
            "of a layout's senders' cases, on the nominal start: each seed's mean over the "
            "cases, then the mean over seeds and its 95 % bootstrap CI (`train.stats`). "
            "Sharing effect: return per receiver with minus without sharing. Crash %: the "
            "mean over seeds of each seed's share of cases whose nominal episode had a "
            "receiver crash (any-vehicle: any vehicle crashed), bootstrap CI over seeds.", "",
            summary_markdown(lines), "",
            "Per sender and intent (the cases in which that sender has that intent), nominal "
            "start:", "", intent_markdown(layouts), ""]
    if paper is not None:
        text += [f"The paper's two-car case (first row) is Table 1's all-cases row "
                 f"({paper['source']}: one receiver, its own learner and preset, not the "
                 "multi-agent PQN), so it sits beside the layouts, not on the same footing; "
                 "it has no any-vehicle crash figure.", ""]
    text += [*notes]
    atomic_write(out / "summary.md", "\n".join(text) + "\n")
    atomic_write(out / "summary.json", json.dumps(strict_json(
        {"layouts": layouts, "paper": paper}), indent=2) + "\n")
    effect_bars(out / "sharing_by_layout.png", [display_name(line["layout"]) for line in lines],
                np.array([np.nan if line.get("effect_reward_diff") is None
                          else line["effect_reward_diff"] for line in lines], np.float64),
                np.array([np.nan if line.get("effect_reward_diff_ci_low") is None
                          else line["effect_reward_diff_ci_low"] for line in lines]),
                np.array([np.nan if line.get("effect_reward_diff_ci_high") is None
                          else line["effect_reward_diff_ci_high"] for line in lines]),
                title="sharing effect on the return per receiver (with - without),\nmean "
                      "over the senders' cases, 95 % bootstrap CI over seeds",
                colours=(["tab:grey"] if paper is not None else [])
                + ["tab:blue"] * len(layouts))
    return "\n".join(text)


def find_table1(path: Path | None) -> tuple[dict | None, Path | None]:
    """(Table 1's summary.json, its path) from `path`, or the first of `TABLE1_SUMMARIES` that
    exists (None, None if none does); OSError if a given `path` does not exist."""
    for candidate in ([path] if path is not None else TABLE1_SUMMARIES):
        if candidate.exists():
            return json.loads(candidate.read_text()), candidate
    if path is not None:
        raise OSError(f"--table1 {path}: no such file")
    return None, None
