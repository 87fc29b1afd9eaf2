"""The learned receivers' jittered crashes against what a planner can avoid on the same starts.

    python scripts/jittered_crash_bound.py train/results/layouts/two_by_two [--width 32]

Needs the folder's training/checkpoint.msgpack (written by `python -m train.reproduce --layout
NAME`; not in git, so run this where the runs were trained). It plays the runs' greedy policies
again on the evaluator's jittered starts (`train.episodes.Evaluator`, the folder's eval.json's
number of starts, the same keys), and for every start (case, start) on which some run's
receiver crashed it plans that start with `jaxmerge.planning.plan_each`: the receivers' joint
beam search with the senders' case known (the cooperative ceiling of docs/yardstick.md). A
crash on a start where the plan found does not merge every receiver crash-free is one no policy
is shown to avoid; the others are the learner's own.

Prints, per scenario and receiver, the share of jittered episodes in which it crashed, over
all of them and over the starts the planner solved only, and writes `--out` (JSON; default:
the folder's jittered_crash_bound.json).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS
from jaxmerge.planning import SearchConfig, merged_crash_free, movers_arg, plan_each, replay
from train.agents.mapqn.train import Trainer
from train.batched import stack_trees
from train.checkpoint import load_checkpoint
from train.episodes import Evaluator
from train.experiment import default_run_params


def jittered_crashes(folder: Path) -> tuple[Evaluator, list[dict], np.ndarray]:
    """(the evaluator, the runs, (R, C, n, K) bool: receiver k crashed in run r's jittered
    episode (c, s)) of a layout folder's checkpoint, with eval.json's number of starts."""
    checkpoint = load_checkpoint(folder / "training" / "checkpoint.msgpack")
    evaluation = json.loads((folder / "training" / "eval.json").read_text())
    env = MultiAgentMerge(LAYOUTS[checkpoint.config.layout])
    evaluator = Evaluator(env, Trainer(checkpoint.config, env).greedy_policy,
                          evaluation["num_starts"], evaluation["seed"])
    runs = list(checkpoint.runs)
    env_params = stack_trees([default_run_params(env, run) for run in runs])
    _, jittered = evaluator(checkpoint.params, env_params)
    return evaluator, runs, np.asarray(jittered["crashed"], bool)


def solvable(evaluator: Evaluator, pairs: np.ndarray, width: int,
             movers: int | None) -> np.ndarray:
    """(P,) bool: from the jittered start of each (case, start) pair, the receivers' joint
    plan with the case known (`planning.plan_each`) merges every receiver crash-free."""
    env = evaluator.env
    intents, triggers = env.layout.case_arrays()
    start = jax.jit(jax.vmap(env.jittered_start, in_axes=(0, 0, 0, None)))
    states = start(evaluator.jittered_keys(pairs), intents[pairs[:, 0]],
                   triggers[pairs[:, 0]], env.default_params)[1]
    plans = plan_each(env.layout, states, SearchConfig(width=width), movers)
    return merged_crash_free(replay(env, states, plans.receiver_actions[:, 0]))


def crash_bound(crashed: np.ndarray, runs: list[dict], pairs: np.ndarray,
                solved: np.ndarray) -> dict[str, dict]:
    """Per scenario: each receiver's jittered crash share over all episodes, and over the
    episodes of starts the planner solved (`pairs`' starts not solved left out)."""
    unsolved = np.zeros(crashed.shape[1:3], bool)
    unsolved[tuple(pairs[~solved].T)] = True
    sharing = np.array([bool(run["sharing"]) for run in runs])
    out = {}
    for name, mask in (("sharing", sharing), ("no sharing", ~sharing)):
        if not mask.any():
            continue
        episodes = crashed[mask]  # (R', C, n, K)
        kept = episodes[:, ~unsolved]  # (R', solved starts, K)
        out[name] = {"receiver_crash_pct": (100 * episodes.mean((0, 1, 2))).tolist(),
                     "receiver_crash_pct_solved_starts": (100 * kept.mean((0, 1))).tolist(),
                     "episodes": int(episodes[..., 0].size),
                     "episodes_on_solved_starts": int(kept[..., 0].size)}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python scripts/jittered_crash_bound.py",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path, help="a train.reproduce --layout NAME folder")
    parser.add_argument("--width", type=int, default=32)
    parser.add_argument("--movers", type=movers_arg, default=None,
                        help="receivers acting per step in the search ('all': any)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    try:
        start_time = time.perf_counter()
        evaluator, runs, crashed = jittered_crashes(args.folder)
        pairs = np.argwhere(crashed.any(axis=(0, 3)))  # starts on which any run crashed
        solved = solvable(evaluator, pairs, args.width, args.movers)
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    labels = evaluator.labels
    result = {"folder": str(args.folder), "layout": evaluator.env.layout.name,
              "width": args.width, "movers": args.movers or "all",
              "num_starts": evaluator.num_starts, "date": time.strftime("%Y-%m-%d %H:%M"),
              "seconds": time.perf_counter() - start_time,
              "starts_with_a_crash": len(pairs), "of_them_solved": int(solved.sum()),
              "unsolved": [[labels[c], int(s)] for c, s in pairs[~solved]],
              "scenarios": crash_bound(crashed, runs, pairs, solved)}
    out = args.out or args.folder / "jittered_crash_bound.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"{result['layout']}: {len(pairs)} jittered starts with a receiver crash in some "
          f"run; the planner (width {args.width}, movers {result['movers']}) merges every "
          f"receiver crash-free on {int(solved.sum())} of them")
    for name, figures in result["scenarios"].items():
        print(f"  {name}: receiver crash % per receiver, all starts "
              + " / ".join(f"{x:.2f}" for x in figures["receiver_crash_pct"])
              + "; starts the planner solved "
              + " / ".join(f"{x:.2f}" for x in figures["receiver_crash_pct_solved_starts"]))
    print(f"wrote {out} ({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
