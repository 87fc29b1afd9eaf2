"""The paper's Figure 2 for our trained policies: each intent's merge, with sharing beside without.

    python scripts/figure2.py train/results/training      # -> train/results/training/figure2.png
    python scripts/figure2.py runs/dqn-fast-XXXX --seed 3 --out figure2.png

Reads the `checkpoint.msgpack` of a `python -m train.dqn` (or `train.reproduce`) output folder
(the online Q-networks of every run, with its seed and scenario; `train.checkpoint`), runs the
greedy policy (argmax Q, as `train.evaluation`) of one seed's runs from the nominal start of
the paper's four Figure 2 cases (IDLE, LANE_LEFT at 280 m, FASTER at 220 m, SLOWER at 190 m)
in the JAX simulator, through its gymnasium adapter, and draws each episode up to AV 1's merge,
past positions faded (the paper's "snapshots at merge with visible past trajectories"; an
episode without a merge is drawn to its end): one row per intent, the run trained with intent
sharing on the left, the one without on the right. Each title gives the episode's merge step
and cumulative reward (the nominal reward of Table 1 for that seed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

from jaxmerge import render
from jaxmerge import scenario as sc
from jaxmerge.gym_adapter import IntentMergeGymEnv
from train.checkpoint import load_checkpoint
from train.networks import numpy_q_values

FIGURE2_CASES = (("IDLE", None), ("LANE_LEFT", 280.0), ("FASTER", 220.0), ("SLOWER", 190.0))


def greedy_episode(params, scenario: sc.Scenario) -> dict:
    """One greedy episode of a Q-network (one run's parameters) from `scenario`.

    Returns {"positions": (T + 1, 6, 2) m, "headings": (T + 1, 6) rad, "crashed": (T + 1, 6),
    the states from the reset to the end, "return": cumulative reward, "merge_step": policy
    step of the merge (-1: none), "length": T, "crashed_av1": whether AV 1 crashed}.
    """
    env = IntentMergeGymEnv(scenario=scenario)
    obs, _ = env.reset()
    frames = [render.from_jax_state(env.state)]
    total, merge_step = 0.0, -1
    for _ in range(sc.MAX_EPISODE_STEPS):
        obs, reward, terminated, truncated, info = env.step(
            int(np.argmax(numpy_q_values(params, obs))))
        frames.append(render.from_jax_state(env.state))
        total += reward
        merge_step = info["merge_step"]
        if terminated or truncated:
            break
    positions, headings, crashed = (np.stack(a) for a in zip(*frames, strict=True))
    return {"positions": positions, "headings": headings, "crashed": crashed, "return": total,
            "merge_step": merge_step, "length": len(frames) - 1,
            "crashed_av1": bool(info["crashed"])}


def panel(episode: dict, intent: str, trigger: float | None, sharing: bool) -> dict:
    """`render.figure2`'s panel: the episode up to its merge (or end), with a title."""
    case = intent if trigger is None else f"{intent} at {trigger:g} m"
    scenario = "with" if sharing else "without"
    if episode["merge_step"] >= 0:
        outcome = f"merges at step {episode['merge_step']}"
        end = episode["merge_step"] + 1
    else:
        outcome = "no merge"
        end = episode["length"] + 1
    if episode["crashed_av1"]:
        outcome += f", crashes at step {episode['length']}"
    title = (f"{case} -- {scenario} intent sharing: {outcome}, "
             f"reward {episode['return']:.3f}")
    return {"title": title, **{k: episode[k][:end] for k in ("positions", "headings",
                                                              "crashed")}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Draw the paper's Figure 2 (snapshots at merge, past positions faded) for "
                    "the policies of a training output folder.")
    parser.add_argument("run_dir", type=Path,
                        help="a `python -m train.dqn` output folder (with checkpoint.msgpack)")
    parser.add_argument("--seed", type=int, default=None,
                        help="which seed's runs to draw (default: the smallest trained)")
    parser.add_argument("--out", type=Path, default=None,
                        help="the PNG to write (default: RUN_DIR/figure2.png)")
    args = parser.parse_args(argv)
    checkpoint = load_checkpoint(args.run_dir / "checkpoint.msgpack")
    seeds = sorted({run["seed"] for run in checkpoint.runs})
    seed = seeds[0] if args.seed is None else args.seed
    # Sharing first: the paper's left column.
    columns = [(index, run["sharing"]) for sharing in (True, False)
               for index, run in enumerate(checkpoint.runs)
               if run["seed"] == seed and bool(run["sharing"]) == sharing]
    if not columns:
        parser.error(f"no run with seed {seed} in {args.run_dir} (seeds: {seeds})")
    rows = []
    for intent, trigger in FIGURE2_CASES:
        row = []
        for index, sharing in columns:
            scenario = sc.Scenario.nominal(intent, trigger, sharing=bool(sharing))
            params = jax.device_get(checkpoint.run_params(index))  # the policy runs on the host
            row.append(panel(greedy_episode(params, scenario), intent, trigger, bool(sharing)))
            print(row[-1]["title"])
        rows.append(row)
    out = args.out or args.run_dir / "figure2.png"
    render.figure2(rows).savefig(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
