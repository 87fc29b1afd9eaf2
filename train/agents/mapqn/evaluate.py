"""A layout's eval.json: the greedy episodes of `train.episodes.Evaluator` (every senders'
case from its nominal start and its jittered starts, the module docstring there says what
each figure of an episode is), summarised per run, per scenario and per case.

`evaluate_runs` also keeps, per start kind, each run's figures per case ("per_run_case"):
(R, C) means over the case's receivers (and its jittered starts), which the confidence
intervals over seeds of `python -m train.reproduce --layout` are computed from, and who
crashed (the crashed receivers, senders and humans per episode, and each slot's crash
share). With `reference`, it also replays the same policies in highway-env
(`train.agents.mapqn.reference`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from jaxmerge.layout import VEHICLE_GROUPS
from train.agents.mapqn.reference import cross_check, format_check
from train.episodes import EVAL_SEED, Evaluator


def summarise(episodes: dict, layout=None) -> dict[str, Any]:
    """Means over every run, case, start and receiver (or episode): "return" (a receiver's),
    "team_return", "crash_rate" (a receiver's), "any_crash_rate" (an episode's),
    "merge_rate" (a receiver's merge success); given the `layout`, also who crashed: the
    mean number of crashed "receivers_crashed" / "senders_crashed" / "humans_crashed" per
    episode and "slot_crash_rate" (N,), each slot's share of episodes in which it crashed."""
    out: dict[str, Any] = {"return": float(np.mean(episodes["return"])),
                           "team_return": float(np.mean(episodes["team_return"])),
                           "crash_rate": float(np.mean(episodes["crashed"])),
                           "any_crash_rate": float(np.mean(episodes["any_crash"])),
                           "merge_rate": float(np.mean(episodes["merged"]))}
    if layout is not None:
        slots = np.asarray(episodes["vehicle_crashed"]).reshape(-1, layout.num_vehicles)
        for group, crashed in layout.count_by_group(slots).items():
            out[f"{group}_crashed"] = float(np.mean(crashed))
        out["slot_crash_rate"] = slots.mean(axis=0).tolist()
    return out


def per_run_case(episodes: dict, layout=None) -> dict[str, list]:
    """Each run's figures per case, as (R, C) nested lists: "return" (the mean over
    receivers of a receiver's return), "merged" (the share of receivers that merged),
    "receiver_crash" (an episode in which a receiver crashed), "any_crash" (any vehicle),
    "team_return"; given the `layout`, also "receivers_crashed" / "senders_crashed" /
    "humans_crashed" (the number of crashed vehicles of the group per episode) and
    "slot_crash" (R, C, N) (each slot's crash share); over a jittered (R, C, n, ...) array
    each the mean over its n starts."""
    def case_mean(x, per_receiver: bool):
        x = np.asarray(x, np.float64)
        if per_receiver:
            x = x.mean(axis=-1)
        return x.reshape(x.shape[0], x.shape[1], -1).mean(axis=-1)

    out = {"return": case_mean(episodes["return"], True).tolist(),
           "merged": case_mean(episodes["merged"], True).tolist(),
           "receiver_crash": case_mean(np.any(episodes["crashed"], axis=-1), False).tolist(),
           "any_crash": case_mean(episodes["any_crash"], False).tolist(),
           "team_return": case_mean(episodes["team_return"], False).tolist()}
    if layout is not None:
        slots = np.asarray(episodes["vehicle_crashed"], np.float64)
        for group, crashed in layout.count_by_group(slots).items():
            out[f"{group}_crashed"] = case_mean(crashed, False).tolist()
        r, c, n = slots.shape[0], slots.shape[1], slots.shape[-1]
        out["slot_crash"] = slots.reshape(r, c, -1, n).mean(axis=2).tolist()
    return out


def evaluate_runs(trainer, params, env_params, runs, num_starts: int = 16,
                  seed: int = EVAL_SEED, reference: bool = False,
                  reference_seeds: int | None = None, reference_starts: int = 0,
                  progress: Callable[[str], None] | None = None) -> dict:
    """The greedy evaluation of R runs as a JSON-ready dict (`python -m train.dqn --layout`'s
    eval.json): the layout, the case labels, the vehicle slots' names ("slots"), per run
    (its dict from `ExperimentConfig.runs`) its `summarise` of the nominal and the jittered
    episodes, per scenario ("sharing", "no sharing") the summaries over its runs, overall
    and per case, and "per_run_case". With `reference`, also "reference": the runs of each
    scenario's first `reference_seeds` seeds (None: every run) replayed in highway-env from
    each case's nominal start and its first `reference_starts` jittered ones
    (`reference.cross_check`; `progress` gets its progress lines)."""
    layout = trainer.env.layout
    evaluator = Evaluator(trainer.env, trainer.greedy_policy, num_starts, seed)
    if reference and reference_starts > num_starts:
        raise ValueError(f"--reference-starts {reference_starts} needs as many jittered "
                         f"starts in the JAX evaluation (--eval-starts {num_starts})")
    nominal, jittered = evaluator(params, env_params)
    starts = {"nominal": nominal} if jittered is None else {"nominal": nominal,
                                                            "jittered": jittered}
    out = {"layout": trainer.config.layout, "cases": evaluator.labels,
           "slots": layout.slot_names(), "num_starts": num_starts, "seed": seed, "runs": [],
           "summary": {},
           "per_run_case": {name: per_run_case(episodes, layout)
                            for name, episodes in starts.items()}}
    for r, run in enumerate(runs):
        out["runs"].append({**run, **{name: summarise({k: v[r] for k, v in episodes.items()})
                                      for name, episodes in starts.items()}})
    for sharing in dict.fromkeys(run["sharing"] for run in runs):
        mask = np.array([run["sharing"] == sharing for run in runs])
        out["summary"]["sharing" if sharing else "no sharing"] = {
            name: {"all": summarise({k: v[mask] for k, v in episodes.items()}, layout),
                   "per_case": {label: summarise({k: v[mask][:, c] for k, v in episodes.items()},
                                                 layout)
                                for c, label in enumerate(out["cases"])}}
            for name, episodes in starts.items()}
    if reference:
        out["reference"] = cross_check(trainer, evaluator, params, runs, nominal, jittered,
                                       reference_seeds, reference_starts, progress)
    return out


def format_summary(evaluation: dict) -> str:
    """One line per scenario and kind of start: the `summarise` figures over its runs."""
    lines = [f"greedy evaluation on {evaluation['layout']} ({len(evaluation['cases'])} cases, "
             f"{evaluation['num_starts']} jittered starts each):"]
    for scenario, kinds in evaluation["summary"].items():
        for kind, figures in kinds.items():
            f = figures["all"]
            lines.append(f"  {scenario:<10} {kind:<8} return per receiver {f['return']:6.3f}, "
                         f"merged {100 * f['merge_rate']:5.1f} %, receiver crash "
                         f"{100 * f['crash_rate']:5.1f} %, any crash "
                         f"{100 * f['any_crash_rate']:5.1f} %; crashed per episode: "
                         + ", ".join(f"{f[f'{g}_crashed']:.2f} {g}" for g in VEHICLE_GROUPS))
    if "reference" in evaluation:
        lines.append(format_check(evaluation["reference"]))
    return "\n".join(lines)
