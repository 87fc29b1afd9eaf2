"""`python -m train.layout_experiment`: does intent sharing help as the traffic grows?

    python -m train.layout_experiment                 # paper two_by_two one_by_three dense
    python -m train.layout_experiment --layouts two_by_two --seeds 5
    python -m train.layout_experiment --from-runs                   # tables from finished folders

Runs `python -m train.reproduce --layout NAME` for each layout (`--seeds` seeds x both
scenarios, the `mapqn` preset, and its highway-env replay: `--reference-seeds`,
`--reference-starts`, `--no-reference`; `paper` with `--multi-agent`: the paper's two cars
through the same learner, the like-for-like two-car case) into `--out`/NAME, or with
`--from-runs` reads the finished
folders' summary.json, and writes to `--out` (default `train/results/layouts/`):

    summary.md            per layout: the mean sharing effect over its cases (with minus
                          without, 95 % bootstrap CI over seeds), the returns, receiver and
                          any-vehicle crash rates with and without sharing, merge rates, the
                          jittered starts' effect and the wall time; the paper's two-car case
                          (`--paper`, Table 1's summary.json) beside them
    summary.json          the same figures
    sharing_by_layout.png the mean sharing effect per layout with its CI, the paper's first
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from train import reproduce
from train.agents.mapqn.config import MIXERS
from train.dqn import (
    SINGLE_AGENT_LAYOUT,
    _count_or_all,
    _non_negative,
    _positive,
    add_compile_cache_arguments,
    add_run_folder_arguments,
    parse_seeds,
)
from train.interrupts import stops_cleanly
from train.run_folder import atomic_write

DEFAULT_LAYOUTS = ("paper", "two_by_two", "one_by_three", "dense")
PAPER_SUMMARIES = (Path("train/results/main-job-planner-20seeds/summary.json"),
                   Path("train/results/summary.json"))


def _seeds_or_all(text: str) -> str:
    """--reference-seeds as given, checked as `train.reproduce` checks it."""
    _count_or_all(text)
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.layout_experiment",
        description="The paper's question (does intent sharing help the receivers?) on "
                    "several multi-agent layouts of growing density: train.reproduce "
                    "--layout for each, then summary.md and sharing_by_layout.png.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--layouts", nargs="+", default=list(DEFAULT_LAYOUTS),
                        help="layouts of jaxmerge.layout.LAYOUTS, in order ('paper': the "
                             "paper's two cars, trained by the same multi-agent PQN)")
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds("20"),
                        help="a count (5: seeds 0-4), a list (0,3,7) or a range (10-14)")
    parser.add_argument("--n-envs", type=_positive, default=None,
                        help="parallel envs per run (default: the mapqn preset's)")
    parser.add_argument("--total-steps", type=_positive, default=None,
                        help="env steps per run (default: the preset's)")
    parser.add_argument("--eval-starts", type=_non_negative, default=None,
                        help="jittered starts per case (default: train.reproduce's)")
    parser.add_argument("--mixer", choices=MIXERS, default="independent")
    parser.add_argument("--reference-seeds", type=_seeds_or_all, default=None,
                        help="replay in highway-env the runs of each scenario's first N seeds "
                             "('all': every run; default: train.reproduce --layout's)")
    parser.add_argument("--reference-starts", type=_non_negative, default=None,
                        help="and the first N jittered starts of each case (default: "
                             "train.reproduce's)")
    parser.add_argument("--no-reference", action="store_true",
                        help="no highway-env replay")
    parser.add_argument("--out", type=Path, default=reproduce.LAYOUT_OUT,
                        help="the folder of the layouts' folders and of the summary")
    parser.add_argument("--from-runs", action="store_true",
                        help="no training: read --out/NAME/summary.json of each layout")
    parser.add_argument("--paper", type=Path, default=None,
                        help="the paper layout's Table 1 summary.json (default: the first of "
                             + ", ".join(str(p) for p in PAPER_SUMMARIES) + " that exists)")
    parser.add_argument("--note", action="append", default=[],
                        help="a line added under summary.md's table (repeatable), e.g. which "
                             "layouts were not run and why")
    add_compile_cache_arguments(parser)
    add_run_folder_arguments(parser)
    return parser


def display_name(layout: str) -> str:
    """A layout's name in the tables: the paper's, trained here by the multi-agent PQN, says so
    (Table 1's row, from another learner, sits beside it)."""
    return "paper (multi-agent PQN)" if layout == SINGLE_AGENT_LAYOUT else layout


def reproduce_argv(args: argparse.Namespace, layout: str) -> list[str]:
    """`train.reproduce`'s arguments for one layout."""
    argv = ["--layout", layout, "--seeds", ",".join(str(s) for s in args.seeds),
            "--out", str(args.out / layout), "--mixer", args.mixer]
    if layout == SINGLE_AGENT_LAYOUT:  # its two cars through the multi-agent PQN too
        argv.append("--multi-agent")
    for flag, value in (("--n-envs", args.n_envs), ("--total-steps", args.total_steps),
                        ("--eval-starts", args.eval_starts),
                        ("--reference-starts", args.reference_starts)):
        if value is not None:
            argv += [flag, str(value)]
    if args.reference_seeds is not None:
        argv += ["--reference-seeds", args.reference_seeds]
    if args.no_reference:
        argv.append("--no-reference")
    argv += ["--compile-cache", str(args.compile_cache)]
    if args.no_compile_cache:
        argv.append("--no-compile-cache")
    if args.resume or args.overwrite:  # each layout's folder: finished ones are read back
        argv.append("--resume" if args.resume else "--overwrite")
    return argv


def layout_line(name: str, summary: dict[str, Any]) -> dict[str, Any]:
    """One layout's figures for the summary, from its train.reproduce --layout summary.json."""
    from jaxmerge.layout import LAYOUTS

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


def paper_line(summary: dict[str, Any], source: Path) -> dict[str, Any]:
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
            "`python -m train.layout_experiment` (`train.reproduce --layout NAME` per layout;"
            " each layout's folder holds its table.md per senders' case). Figures over all "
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
    atomic_write(out / "summary.json", json.dumps(reproduce._json_ready(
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


def find_paper(path: Path | None) -> tuple[dict | None, Path | None]:
    for candidate in ([path] if path is not None else PAPER_SUMMARIES):
        if candidate.exists():
            return json.loads(candidate.read_text()), candidate
    if path is not None:
        raise OSError(f"--paper {path}: no such file")
    return None, None


@stops_cleanly
def main(argv: list[str] | None = None) -> int:
    from jaxmerge.layout import LAYOUTS

    args = build_parser().parse_args(argv)
    try:
        for name in args.layouts:
            if name not in LAYOUTS:
                raise ValueError(f"--layouts: {name!r} is not a layout; choose from "
                                 f"{', '.join(LAYOUTS)}")
        paper_summary, paper_source = find_paper(args.paper)
        args.out.mkdir(parents=True, exist_ok=True)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    layouts, code = [], 0
    for name in args.layouts:
        path = args.out / name / "summary.json"
        if not args.from_runs:
            print(f"=== {name}: train.reproduce {' '.join(reproduce_argv(args, name))}",
                  flush=True)
            code = reproduce.main(reproduce_argv(args, name))
            if code != 0:
                print(f"{name}: train.reproduce exited with {code}; the summary has the "
                      "layouts finished before it", file=sys.stderr)
                break
        if not path.exists():
            print(f"error: {path} does not exist (run train.reproduce --layout {name})",
                  file=sys.stderr)
            return 2
        layouts.append(layout_line(name, json.loads(path.read_text())))
    if not layouts:
        return code or 2
    paper = None if paper_summary is None else paper_line(paper_summary, paper_source)
    print(write_summary(args.out, layouts, paper, [f"{note}\n" for note in args.note]))
    print(f"wrote {args.out / 'summary.md'}, summary.json, sharing_by_layout.png")
    return code


if __name__ == "__main__":
    sys.exit(main())
