"""The paper's Figure 2 for trained policies, on any layout: each case's merge, with sharing
beside without.

    python scripts/figure2.py train/results/training      # -> train/results/training/figure2.png
    python scripts/figure2.py runs/dqn-fast-XXXX --seed 3 --out figure2.png
    python scripts/figure2.py train/results/layouts/two_by_two \\
        --cases "LANE_LEFT@220+FASTER@190" "SLOWER@160+FASTER@190"

Reads the `checkpoint.msgpack` of a training output folder (FOLDER/ or FOLDER/training/: every
run's online Q-network, with its seed and scenario; `train.checkpoint`; not in git, so run this
where the runs were trained): the paper's receiver of `python -m train.dqn` or
`train.reproduce`, or a layout's receivers of `--layout NAME`. It plays one seed's greedy
policies (`train.episodes.greedy_episode`, as the evaluation plays them) from each case's
nominal start in the JAX simulator and draws each episode up to the last receiver's merge, past
positions faded (the paper's "snapshots at merge with visible past trajectories"; an episode in
which a receiver does not merge is drawn to its end) with `jaxmerge.render`: receivers green,
senders yellow, humans blue, a crashed vehicle red. One row per case, the run trained with
sharing on the left, the one without on the right; each title gives the receivers' merge steps
and returns. The cases (`--cases`, labels as in the tables) default to the paper's four of
Figure 2 (IDLE, LANE_LEFT@280, FASTER@220, SLOWER@190) on its layout, and on another layout to
`default_cases`. Writes `--out` (default: figure2.png beside the checkpoint).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

from jaxmerge import IntentMerge, render
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS, case_label
from train.agents.mapqn.train import Trainer
from train.checkpoint import load_checkpoint
from train.episodes import greedy_episode
from train.evaluation import q_policy
from train.networks import make_q_network

FIGURE2_CASES = ("IDLE", "LANE_LEFT@280", "FASTER@220", "SLOWER@190")


def default_cases(labels: list[str]) -> list[str]:
    """A layout's cases to draw: the first in which sender 1 changes lane, the first in which
    it slows, and the first case (where sharing helps most, where crashes sit, the plainest)."""
    picks = [next((label for label in labels if label.startswith(intent)), None)
             for intent in ("LANE_LEFT", "SLOWER")] + [labels[0]]
    return list(dict.fromkeys(label for label in picks if label is not None))


def policy_of(checkpoint):
    """(env, policy, default cases) of a checkpoint: a layout's receivers where its config names
    a layout (the multi-agent PQN), else the paper's one receiver (its Q-network)."""
    layout = getattr(checkpoint.config, "layout", None)
    if layout is not None:
        env = MultiAgentMerge(LAYOUTS[layout])
        labels = [case_label(case) for case in env.layout.cases]
        return env, Trainer(checkpoint.config, env).greedy_policy, default_cases(labels)
    network = make_q_network(checkpoint.num_actions, checkpoint.config.hidden_sizes,
                             checkpoint.config.layer_norm)
    return IntentMerge().env, q_policy(network.apply), list(FIGURE2_CASES)


def panel(episode: dict, start, label: str, sharing: bool) -> dict:
    """`render.figure2`'s panel of one recorded episode (`greedy_episode(record=True)`,
    host arrays) from its start `state`: up to the last receiver's merge, or to the end where
    one does not merge."""
    path = {key: np.concatenate([np.asarray(getattr(start.vehicles, key))[None],
                                 np.asarray(value)])
            for key, value in episode["trajectory"].items()}
    length = int(np.sum(np.any(np.asarray(episode["actions"]) >= 0, axis=1)))
    merge_step = np.asarray(episode["merge_step"])
    end = int(merge_step.max()) if np.all(merge_step >= 0) else length
    outcomes = []
    for k, (step, ret) in enumerate(zip(merge_step, np.asarray(episode["return"]), strict=True)):
        merge = f"merges at step {step}" if step >= 0 else "no merge"
        crash = f", crashes at step {length}" if episode["crashed"][k] else ""
        outcomes.append(f"{merge}{crash}, return {ret:.3f}")
    title = f"{label} -- {'with' if sharing else 'without'} sharing: " + "; ".join(outcomes)
    return {"title": title, "positions": path["position"][:end + 1],
            "headings": path["heading"][:end + 1], "crashed": path["crashed"][:end + 1]}


def _checkpoint_path(folder: Path) -> Path:
    """FOLDER/checkpoint.msgpack (`train.dqn`'s folder), else FOLDER/training/'s
    (`train.reproduce`'s)."""
    direct = folder / "checkpoint.msgpack"
    return direct if direct.exists() else folder / "training" / "checkpoint.msgpack"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python scripts/figure2.py",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path,
                        help="a training output folder (with checkpoint.msgpack, or training/)")
    parser.add_argument("--seed", type=int, default=None,
                        help="which seed's runs to draw (default: the smallest trained)")
    parser.add_argument("--cases", nargs="+", default=None,
                        help="case labels, as in the tables (default: module docstring)")
    parser.add_argument("--out", type=Path, default=None,
                        help="the PNG to write (default: figure2.png beside the checkpoint)")
    args = parser.parse_args(argv)
    path = _checkpoint_path(args.folder)
    try:
        checkpoint = load_checkpoint(path)
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    env, policy, cases = policy_of(checkpoint)
    layout = env.layout
    starts = {case_label(case): case for case in layout.cases}
    cases = args.cases or cases
    unknown = [label for label in cases if label not in starts]
    seeds = sorted({run["seed"] for run in checkpoint.runs})
    seed = seeds[0] if args.seed is None else args.seed
    # Sharing first: the paper's left column.
    columns = [index for sharing in (True, False) for index, run in enumerate(checkpoint.runs)
               if run["seed"] == seed and bool(run["sharing"]) == sharing]
    if unknown or len(columns) != 2:
        print(f"error: unknown case {unknown[0]!r} (cases: {', '.join(starts)})" if unknown else
              f"error: no pair of runs with seed {seed} in {path} (seeds: {seeds})",
              file=sys.stderr)
        return 2
    play = jax.jit(lambda params, obs, state: greedy_episode(env, policy, params, obs, state,
                                                             record=True))
    rows = []
    for label in cases:
        row = []
        for index in columns:
            sharing = bool(checkpoint.runs[index]["sharing"])
            names, triggers = zip(*starts[label], strict=True)
            obs, state = env.reset_to(layout.nominal(names, triggers, sharing))
            episode = jax.device_get(play(checkpoint.run_params(index), obs, state))
            row.append({**panel(episode, state, label, sharing),
                        "slot_colours": render.layout_colours(layout)})
            print(row[-1]["title"])
        rows.append(row)
    out = args.out or path.parent / "figure2.png"
    render.figure2(rows).savefig(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
