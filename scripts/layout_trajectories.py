"""Several merges at once: a layout's trained receivers in a few senders' cases, with sharing
beside without.

    python scripts/layout_trajectories.py train/results/layouts/dense
    python scripts/layout_trajectories.py train/results/layouts/two_by_two --seed 3 \\
        --cases "LANE_LEFT@220+FASTER@190" "SLOWER@160+FASTER@190"

Reads the checkpoint of a `python -m train.reproduce --layout NAME` folder (training/
checkpoint.msgpack: every run's Q-network, with its seed and scenario; not in git, so run this
where the runs were trained), plays one seed's greedy policies
(`train.episodes.greedy_episode`, as the evaluation plays them) from each case's nominal start
in the JAX simulator, and draws each whole episode with past positions faded
(`jaxmerge.render`): receivers green, senders yellow, humans blue, a crashed vehicle red. One
row per case, the run trained with sharing on the left, the one without on the right; each
title gives the receivers' returns and whether they merged. Writes `--out` (default: the
folder's trajectories.png).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

from jaxmerge import render
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS, case_label
from train.agents.mapqn.train import Trainer
from train.checkpoint import load_checkpoint
from train.episodes import greedy_episode


def default_cases(labels: list[str]) -> list[str]:
    """The first case in which sender 1 changes lane, the first in which it slows, and the
    first case (where sharing helps most, where crashes sit, and the plainest one)."""
    picks = [next((label for label in labels if label.startswith(intent)), None)
             for intent in ("LANE_LEFT", "SLOWER")] + [labels[0]]
    return list(dict.fromkeys(label for label in picks if label is not None))


def panel(episode: dict, label: str, sharing: bool, num_receivers: int) -> dict:
    """`render.figure2`'s panel of one recorded episode, up to its end."""
    actions = np.asarray(episode["actions"])
    end = int(np.sum(np.any(actions >= 0, axis=1)))  # policy steps until the episode ended
    path = {key: np.asarray(value)[:end] for key, value in episode["trajectory"].items()}
    returns = ", ".join(f"{x:.2f}" for x in np.asarray(episode["return"]))
    merged = int(np.sum(episode["merged"]))
    crashed = int(np.sum(episode["crashed"]))
    title = (f"{label}, {'with' if sharing else 'without'} sharing: returns {returns}; "
             f"{merged}/{num_receivers} merged" + (f", {crashed} crashed" if crashed else ""))
    return {"title": title, "positions": path["position"], "headings": path["heading"],
            "crashed": path["crashed"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python scripts/layout_trajectories.py",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("folder", type=Path, help="a train.reproduce --layout NAME folder")
    parser.add_argument("--seed", type=int, default=None,
                        help="which seed's runs (default: the smallest trained)")
    parser.add_argument("--cases", nargs="+", default=None,
                        help="case labels, as in the layout's table.md (default: "
                             "`default_cases`)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    try:
        checkpoint = load_checkpoint(args.folder / "training" / "checkpoint.msgpack")
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    layout = LAYOUTS[checkpoint.config.layout]
    env = MultiAgentMerge(layout)
    trainer = Trainer(checkpoint.config, env)
    labels = [case_label(case) for case in layout.cases]
    cases = args.cases or default_cases(labels)
    unknown = [label for label in cases if label not in labels]
    seeds = sorted({run["seed"] for run in checkpoint.runs})
    seed = seeds[0] if args.seed is None else args.seed
    columns = [index for sharing in (True, False) for index, run in enumerate(checkpoint.runs)
               if run["seed"] == seed and bool(run["sharing"]) == sharing]
    if unknown or len(columns) != 2:
        print(f"error: unknown case {unknown[0]!r}" if unknown else
              f"error: no pair of runs with seed {seed} (seeds: {seeds})", file=sys.stderr)
        return 2
    play = jax.jit(lambda params, obs, state: greedy_episode(
        env, trainer.greedy_policy, params, obs, state, record=True))
    rows = []
    for label in cases:
        row = []
        for index in columns:
            sharing = bool(checkpoint.runs[index]["sharing"])
            names, triggers = zip(*_case(layout, label), strict=True)
            obs, state = env.reset_to(layout.nominal(names, triggers, sharing))
            episode = jax.device_get(play(checkpoint.run_params(index), obs, state))
            row.append({**panel(episode, label, sharing, layout.num_receivers),
                        "slot_colours": render.layout_colours(layout)})
            print(row[-1]["title"])
        rows.append(row)
    out = args.out or args.folder / "trajectories.png"
    render.figure2(rows).savefig(out)
    print(f"wrote {out}")
    return 0


def _case(layout, label: str):
    """The (intent, trigger) of each sender in the case named `label`."""
    return next(case for case in layout.cases if case_label(case) == label)


if __name__ == "__main__":
    sys.exit(main())
