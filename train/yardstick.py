"""`python -m train.yardstick`: what the intent is worth to a receiver that plans, no learner.

    python -m train.yardstick                          # nominal + 100 jittered starts
    python -m train.yardstick --starts 20 --out DIR    # fewer starts
    python -m train.yardstick --reference-starts 0     # skip highway-env's replay
    python -m train.yardstick --report                 # tables and figure from the JSON
    python -m train.yardstick --guide-runs train/results/main-job/eval.json   # trained guides
    python -m train.yardstick --levels none           # search one level, keep the others
    python -m train.yardstick --layout two_by_two --starts 0   # a layout's receivers

For each of the layout's senders' cases (the paper's: the 10 intent cases), from the nominal
start and from `--starts` jittered ones, the best team return `jaxmerge.planning` finds for
receivers that know the case (V_case), the intents only (V_intent: sharing), or nothing
(V_none: no sharing); and the value of sharing, V_intent - V_none, per case and start. On a
layout with several receivers one planner drives them all, knowing what any of them has seen
(`jaxmerge.planning.search`): a cooperative ceiling. Every policy found is replayed in the JAX
simulator (its returns must equal the search's exactly) and, on the first `--reference-starts`
starts (the nominal first), in highway-env. Writes to `--out`:

    yardstick.json  per level: the search's settings and diagnostics, every start's per-case
                    returns and actions, the replays' largest differences, timings
    yardstick.md    per case: the three values at the nominal start and over the jittered
                    starts (mean and 95 % bootstrap CI over starts), the value of sharing
    yardstick.png   the three values per case

The starts are drawn by `jaxmerge.planning.jittered_starts` (every vehicle jittered as
training draws it, the same placement for every case of a start), not the evaluation's
per-case starts: a receiver that does not know the case must face its cases from one
placement.

The paper's layout is searched at the widths of `planning.LEVEL_CONFIGS` (chosen there), guided
by the best open-loop plans; another layout at `--width` nodes per group with at most
`--movers` receivers acting per step, unguided (docs/yardstick.md gives the costs).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxmerge import planning
from jaxmerge.layout import LAYOUTS, PAPER_SINGLE, Layout, case_label
from jaxmerge.planning import feasibility
from train import stats
from train.dqn import check_writable
from train.evaluation import EvalConfig
from train.plots import save_figure
from train.run_folder import atomic_write

DEFAULT_OUT = Path("train/results/yardstick")
MAX_RUN_GUIDES = 8  # trained policies guiding a level's first search (`--guide-runs`)
LEVEL_NAMES = {"case": "V_case", "intent": "V_intent", "none": "V_none"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.yardstick", description=__doc__.split("\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--starts", type=int, default=100, help="jittered starts (besides the "
                        "nominal one)")
    parser.add_argument("--seed", type=int, default=EvalConfig().seed,
                        help="seed of the jittered starts (`planning.jittered_starts`)")
    parser.add_argument("--reference-starts", type=int, default=3,
                        help="starts (the nominal first) whose policies are replayed in "
                        "highway-env, every case and level (~0.3 s per episode)")
    parser.add_argument("--guide-runs", type=Path, nargs="*", default=[], metavar="EVAL_JSON",
                        help="trained runs' eval.json files: their nominal episodes guide the "
                        "first start's search (with-sharing runs the intent level's, "
                        f"without-sharing runs the none level's, all the case level's; the "
                        f"best {MAX_RUN_GUIDES} distinct policies of each), so that the values "
                        "found are at least what those receivers score")
    parser.add_argument("--levels", nargs="+", choices=planning.LEVELS, default=None,
                        help="search only these levels and keep the others' results from "
                        "--out's yardstick.json (same starts; default: search every level)")
    parser.add_argument("--chunk", type=int, default=32, help="starts searched per call "
                        "(memory: ~40 MB per start at the default widths)")
    parser.add_argument("--layout", choices=tuple(LAYOUTS), default="paper",
                        help="the layout searched (`jaxmerge.layout.LAYOUTS`)")
    parser.add_argument("--width", type=int, default=None, help="nodes per group at every "
                        "level (default: `planning.LEVEL_CONFIGS` on the paper's layout, 16 "
                        "on the others)")
    parser.add_argument("--movers", type=planning.movers_arg, default=1, help="at most this "
                        "many receivers act (not IDLE) per step, or 'all' (layouts with "
                        "several receivers)")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"results folder (default {DEFAULT_OUT}, and {DEFAULT_OUT}/LAYOUT "
                        "for a layout other than the paper's)")
    parser.add_argument("--report", action="store_true", help="rebuild yardstick.md and "
                        "yardstick.png from --out's yardstick.json, searching nothing")
    return parser


def run_guides(paths, level: str, limit: int = MAX_RUN_GUIDES) -> np.ndarray | None:
    """(G, C, H) the nominal episodes' actions of the trained runs in the eval.json files
    `paths` that have the level's information (with sharing for "intent", without for
    "none", any for "case"): the `limit` distinct policies with the best mean nominal return,
    or None."""
    policies = {}
    for path in paths:
        evaluation = json.loads(Path(path).read_text())
        actions = np.asarray(evaluation["nominal"]["actions"], np.int32)
        returns = np.asarray(evaluation["nominal"]["return"], np.float64).mean(axis=1)
        for r, run in enumerate(evaluation["runs"]):
            if level == "case" or bool(run["sharing"]) == (level == "intent"):
                policies.setdefault(actions[r].tobytes(), (returns[r], actions[r]))
    if not policies:
        return None
    best = sorted(policies.values(), key=lambda item: -item[0])[:limit]
    return np.stack([policy for _, policy in best])


RESULT_KEYS = ("value", "returns", "actions", "joint", "partition", "partition_violations",
               "split_margin", "fullest_room", "steps")
DEFAULT_LAYOUT_WIDTH = 16  # nodes per group on a layout other than the paper's (`--width`)


def previous_levels(path: Path, args, levels) -> dict[str, tuple[dict, dict, float]]:
    """The `levels`' (results, replay checks, search time) from an earlier yardstick.json with
    the same layout and starts (its arrays as numpy arrays), for a run that searches the
    others."""
    document = json.loads(path.read_text())
    if (document["starts"]["jittered"], document["starts"]["seed"]) != (args.starts, args.seed):
        raise ValueError(f"{path} was searched from other starts ({document['starts']})")
    if document.get("layout", "paper") != args.layout:
        raise ValueError(f"{path} was searched on layout {document.get('layout', 'paper')!r}")
    out = {}
    for level in levels:
        stored = document["levels"][level]
        result = {k: (np.asarray(stored[k]) if isinstance(stored[k], list) else stored[k])
                  for k in RESULT_KEYS if k in stored}
        result.setdefault("joint", planning.joint_actions(1))  # written before layouts
        out[level] = (result, stored["checks"], stored["search_s"])
    return out


def receiver_actions(result: dict) -> np.ndarray:
    """(P, C, H, K) each receiver's actions of a level's result (its joint action indices)."""
    actions, joint = np.asarray(result["actions"]), np.asarray(result["joint"])
    return np.where(actions[..., None] >= 0, joint[np.maximum(actions, 0)], -1)


def check_replays(planner: planning.Planner, level_results: dict[str, dict], states, starts,
                  reference_starts: int, progress=print) -> dict[str, dict]:
    """Each level's policies replayed: in the JAX env (all starts) and in highway-env (the first
    `reference_starts` starts); the largest |difference| to the search's returns."""
    flat_states = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), states)
    checks = {}
    for level, result in level_results.items():
        actions = receiver_actions(result)
        actions = actions.reshape(-1, *actions.shape[2:])  # (P x C, H, K)
        replayed = planning.replay(planner.env, flat_states, actions)
        jax_returns = np.asarray(replayed["return"]).reshape(result["returns"].shape)
        check = {"jax_max_abs_diff": float(np.max(np.abs(jax_returns - result["returns"]))),
                 "crashes": int(np.asarray(replayed["crashed"]).sum()),
                 "merged_crash_free": int(planning.merged_crash_free(replayed).sum()),
                 "episodes": int(jax_returns.size)}
        if reference_starts:
            n = min(reference_starts, len(starts))
            start_time = time.perf_counter()
            scenarios = [e for start in starts[:n]
                         for e in planning.case_episodes(planner.layout, start, planner.cases)]
            reference = planning.reference_replay(planner.layout, scenarios,
                                                  actions[:len(scenarios)])
            difference = np.abs(reference["return"] - jax_returns[:n].reshape(-1))
            check.update(reference_episodes=len(scenarios),
                         reference_max_abs_diff=float(difference.max()),
                         reference_crash_agreement=bool(np.array_equal(
                             reference["crashed"],
                             np.asarray(replayed["crashed"]).reshape(-1)[:len(scenarios)])),
                         reference_s=time.perf_counter() - start_time)
            progress(f"  {level}: {len(scenarios)} episodes replayed in highway-env, largest "
                     f"return difference {difference.max():.1e}")
        checks[level] = check
    return checks


def summarise(level_results: dict[str, dict], layout: Layout,
              n_resamples: int = stats.N_RESAMPLES) -> dict:
    """Per case and level: the nominal value, the jittered starts' mean and 95 % CI; the value
    of sharing (V_intent - V_none, paired by start) likewise; means over the cases."""
    weights = layout.case_weights()

    def values(per_start: np.ndarray) -> dict[str, float | None]:
        """The nominal start's value, the jittered starts' mean and CI (None without them)."""
        out = {"nominal": float(per_start[0]), "mean": None, "low": None, "high": None}
        if len(per_start) > 1:
            interval = stats.mean_ci(per_start[1:], n_resamples=n_resamples)
            out.update(mean=interval.estimate, low=interval.low, high=interval.high)
        return out

    rows = []
    for c, label in enumerate(case_label(case) for case in layout.cases):
        row: dict[str, Any] = {"label": label}
        for level, result in level_results.items():
            row[level] = values(result["returns"][:, c])
        row["sharing_value"] = values(level_results["intent"]["returns"][:, c]
                                      - level_results["none"]["returns"][:, c])
        rows.append(row)
    overall = {}
    for level, result in level_results.items():
        per_start = result["returns"]  # (P, C)
        overall[level] = {
            "nominal_mean": float(per_start[0].mean()),
            "nominal_weighted": float(per_start[0] @ weights),
            "jittered_mean": float(per_start[1:].mean()) if len(per_start) > 1 else None,
            "jittered_weighted": (float((per_start[1:] @ weights).mean())
                                  if len(per_start) > 1 else None)}
    return {"rows": rows, "overall": overall, "layout": layout.name,
            "receivers": layout.num_receivers}


def markdown(summary: dict, num_starts: int, checks: dict[str, dict] | None = None) -> str:
    """The per-case table (yardstick.md); with each level's replay `checks`, how many of its
    episodes (starts x cases) every receiver merged in with none crashed."""

    def cell(v: dict) -> str:
        if num_starts == 0:
            return f"{v['nominal']:.2f}"
        return f"{v['nominal']:.2f} / {v['mean']:.2f} [{v['low']:.2f}, {v['high']:.2f}]"

    layout, receivers = summary.get("layout", "paper"), summary.get("receivers", 1)
    team = (f"the team return of its {receivers} receivers (one planner drives them all), "
            if receivers > 1 else "")
    spread = (f" / the mean over {num_starts} jittered starts [95 % bootstrap CI over starts]"
              if num_starts else "")
    lines = [
        f"Layout `{layout}`. Per case: {team}the nominal start's value{spread} "
        f"(`python -m train.yardstick --layout {layout}`, `jaxmerge.planning`: lower bounds, "
        "each an achievable policy replayed in both simulators).", "",
        "| case | V_case (case known) | V_intent (sharing) | V_none (no sharing) | "
        "value of sharing (V_intent - V_none) |",
        "|---|---|---|---|---|"]
    for row in summary["rows"]:
        lines.append(f"| {row['label']} | {cell(row['case'])} | {cell(row['intent'])} | "
                     f"{cell(row['none'])} | {cell(row['sharing_value'])} |")
    o = summary["overall"]
    count = len(summary["rows"])
    for key, name in (("nominal_mean", f"mean over the {count} cases, nominal"),
                      ("nominal_weighted", "weighted as training draws the cases, nominal"),
                      ("jittered_mean", f"mean over the {count} cases, jittered"),
                      ("jittered_weighted", "weighted as training draws the cases, jittered")):
        if o["case"][key] is None:
            continue
        values = [o[level][key] for level in ("case", "intent", "none")]
        lines.append(f"| {name} | {values[0]:.2f} | {values[1]:.2f} | {values[2]:.2f} | "
                     f"{values[1] - values[2]:.2f} |")
    counted = {level: check for level, check in (checks or {}).items()
               if "merged_crash_free" in check}
    if counted:
        lines += ["", "Episodes (starts x cases) in which the policy found merges every receiver "
                  "crash-free, replayed: " + ", ".join(
            f"{LEVEL_NAMES[level]} {check['merged_crash_free']}/{check['episodes']}"
            for level, check in counted.items()) + "."]
    return "\n".join(lines) + "\n"


def figure(summary: dict, path: Path) -> None:
    """Bars per case: V_case, V_intent, V_none at the nominal start, the jittered CI as
    error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["rows"]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(max(10, 0.3 * len(rows)), 3.6))
    for k, (level, name) in enumerate(LEVEL_NAMES.items()):
        nominal = np.array([r[level]["nominal"] for r in rows])
        ax.bar(x + (k - 1) * 0.27, nominal, 0.27, label=name)
        if rows[0][level]["mean"] is None:
            continue  # the nominal start only
        low = np.array([r[level]["low"] for r in rows])
        high = np.array([r[level]["high"] for r in rows])
        mean = np.array([r[level]["mean"] for r in rows])
        errors = np.nan_to_num(np.stack([mean - low, high - mean]))
        ax.errorbar(x + (k - 1) * 0.27, mean, yerr=errors, fmt="none", color="k", lw=0.8,
                    capsize=2)
    ax.set_xticks(x, [r["label"] for r in rows], rotation=30, ha="right")
    ax.set_ylabel("return (planner)" if summary.get("receivers", 1) == 1
                  else "team return (planner)")
    top = max(r[level]["nominal"] for r in rows for level in LEVEL_NAMES)
    ax.set_ylim(min(0.0, ax.get_ylim()[0]), 1.3 * top)  # room for the legend
    ax.legend(ncol=3, loc="upper right")
    ax.set_title("A receiver that plans (bars: nominal start; whiskers: jittered starts' "
                 "95 % CI)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def level_configs(args) -> dict[str, tuple[planning.SearchConfig, ...]]:
    """Each level's searches: the first start's, then its refinements (`search_starts`)."""
    if args.width is None and args.layout == "paper":
        return {level: (planning.LEVEL_CONFIGS[level], *planning.REFINE_CONFIGS[level])
                for level in planning.LEVELS}
    width = args.width or DEFAULT_LAYOUT_WIDTH
    config = planning.SearchConfig(width=width, reserve=width // 2)
    return {level: (config,) for level in planning.LEVELS}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.out is None:
        args.out = DEFAULT_OUT if args.layout == "paper" else DEFAULT_OUT / args.layout
    if args.report:
        path = args.out / "yardstick.json"
        if not path.exists():
            print(f"error: {path} does not exist (run without --report first)",
                  file=sys.stderr)
            return 2
        document = json.loads(path.read_text())
        atomic_write(args.out / "yardstick.md", markdown(
            document["summary"], document["starts"]["jittered"],
            {level: entry["checks"] for level, entry in document["levels"].items()}))
        figure(document["summary"], args.out / "yardstick.png")
        return 0
    for name in ("starts", "reference_starts"):
        if getattr(args, name) < 0:
            print(f"error: --{name.replace('_', '-')} must be >= 0", file=sys.stderr)
            return 2
    if args.chunk < 1:
        print("error: --chunk must be >= 1", file=sys.stderr)
        return 2
    if args.width is not None and args.width < 1:
        print("error: --width must be >= 1", file=sys.stderr)
        return 2
    if args.guide_runs and args.layout != "paper":
        print("error: --guide-runs: trained runs guide the paper's layout only",
              file=sys.stderr)
        return 2
    error = check_writable(args.out)
    if error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    # The paper's layout as IntentMerge observes it (its fixed-slot vector), as before layouts.
    layout = PAPER_SINGLE if args.layout == "paper" else LAYOUTS[args.layout]
    configs = level_configs(args)
    planner = planning.Planner(layout, configs["case"][0], movers=args.movers)
    starts = planning.jittered_starts(args.starts, args.seed, layout=layout)
    states = planning.start_states(planner.env, starts, planner.cases)
    print(f"yardstick: layout {layout.name}, {len(starts)} starts (the nominal one and "
          f"{args.starts} jittered) x {len(planner.cases)} cases, {len(planner.joint)} joint "
          f"actions, levels {', '.join(planning.LEVELS)}", flush=True)
    results, timings, floors, checks, kept = {}, {}, {}, {}, {}
    searched_levels = tuple(args.levels or planning.LEVELS)
    if set(searched_levels) != set(planning.LEVELS):
        try:
            kept = previous_levels(args.out / "yardstick.json", args,
                                   [lv for lv in planning.LEVELS if lv not in searched_levels])
        except (OSError, ValueError, KeyError) as error:
            print(f"error: --levels: {error}", file=sys.stderr)
            return 2
    try:
        if layout.num_receivers == 1:
            floor_start = time.perf_counter()
            plans = feasibility.receiver_plans()
            scores = planning.open_loop_scores(planner.env, jax.tree.map(lambda x: x[0], states),
                                               plans)
            print(f"  open-loop plans: {len(plans)} scored from the nominal start "
                  f"({time.perf_counter() - floor_start:.0f} s)", flush=True)
        for level in planning.LEVELS:
            guide = None
            if layout.num_receivers == 1:
                guide, floors[level] = planning.open_loop_guide(level, scores, plans,
                                                                layout=layout)
            if level in kept:
                results[level], checks[level], timings[level] = kept[level]
                continue
            trained = run_guides(args.guide_runs, level)
            if trained is not None:
                guide = np.concatenate([guide[None], trained])
                print(f"  {level}: guided by the best open-loop policy and {len(trained)} "
                      f"trained ones", flush=True)
            level_start = time.perf_counter()
            result = planning.search_starts(level, states, guide, args.chunk,
                                            progress=lambda m: print(m, flush=True),
                                            layout=layout, configs=configs[level],
                                            movers=args.movers)
            timings[level] = time.perf_counter() - level_start
            results[level] = {k: getattr(result, k) for k in RESULT_KEYS}
            if results[level]["partition_violations"] > 0:
                print(f"error: the {level} partition does not hold (observation difference "
                      f"{results[level]['partition_violations']:.2e})", file=sys.stderr)
                return 1
        replay_start = time.perf_counter()
        checks.update(check_replays(planner, {lv: results[lv] for lv in searched_levels},
                                    states, starts, args.reference_starts,
                                    progress=lambda m: print(m, flush=True)))
        replay_s = time.perf_counter() - replay_start
    except KeyboardInterrupt:
        print("interrupted: nothing written", file=sys.stderr)
        return 130
    summary = summarise(results, layout)
    args.out.mkdir(parents=True, exist_ok=True)
    document = {
        "layout": layout.name if args.layout != "paper" else "paper",
        "movers": args.movers,
        "starts": {"nominal": True, "jittered": args.starts, "seed": args.seed},
        "guide_runs": [str(path) for path in args.guide_runs],
        "searched_levels": list(searched_levels),
        "cases": [case_label(case) for case in layout.cases],
        "weights": layout.case_weights().tolist(),
        "levels": {level: {
            "config": dict(vars(configs[level][0])),
            "refine": [vars(c) for c in configs[level][1:]],
            "search_s": timings[level], "checks": checks[level],
            **{k: (v.tolist() if isinstance(v, np.ndarray) else v)
               for k, v in results[level].items()}} for level in results},
        "summary": summary, "replay_s": replay_s,
        "open_loop_floor": {level: floor.tolist() for level, floor in floors.items()},
        "total_s": time.perf_counter() - started,
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "devices": [str(d) for d in jax.devices()]},
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    atomic_write(args.out / "yardstick.json", json.dumps(document, indent=1))
    text = markdown(summary, args.starts, checks)
    atomic_write(args.out / "yardstick.md", text)
    figure(summary, args.out / "yardstick.png")
    print(text)
    levels = ", ".join(f"{level} {seconds:.0f} s" for level, seconds in timings.items())
    print(f"searched in {sum(timings.values()):.0f} s ({levels}), replays {replay_s:.0f} s; "
          f"written to {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
