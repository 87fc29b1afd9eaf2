"""`python -m train.layout_yardstick`: the best team return a layout's receivers can plan.

    python -m train.layout_yardstick --layouts two_by_two one_by_three dense
    python -m train.layout_yardstick --layouts dense --widths 16 --movers all --reference-cases 0

For each layout and each of its senders' cases, from the nominal start, `jaxmerge.
planning.joint` searches the receivers' joint actions with the case known, at each of
`--widths`, at most `--movers` receivers acting per step (one by default: at the same cost
it searched better than every joint action, docs/multi_agent_learning.md). The value is a
cooperative ceiling for the receivers (one planner that knows the case and drives all K),
not what a receiver observing only its own surroundings can achieve, and a lower bound on
that ceiling (achievable plans). Every plan is replayed through the multi-agent evaluator's
own episode count (`evaluate.greedy_episode`; its returns must equal the search's exactly)
and, for the first `--reference-cases` cases, in highway-env's multi-agent reference
(`train.agents.mapqn.reference.replay`). Writes to `--out`:

    yardstick.json  per layout and width: the settings, seconds, per case the planned return
                    per receiver, merge and crash flags and the plan's actions; the replays'
                    largest differences (layouts not rerun are kept, with their own date)
    yardstick.md    per layout: per case the return per receiver at each width, the mean
                    over cases, the cases with a crash-free all-merged plan
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS, case_label
from jaxmerge.planning import LayoutPlanner, movers_arg
from train.agents.mapqn.evaluate import greedy_episode
from train.run_folder import atomic_write

DEFAULT_OUT = Path("train/results/layouts")
DEFAULT_LAYOUTS = ("two_by_two", "one_by_three", "dense")


class _StepCountEnv:
    """A `MultiAgentMerge` whose observation is the policy step count, so that a plan can
    stand in for the greedy policy of `evaluate.greedy_episode`."""

    def __init__(self, env: MultiAgentMerge):
        self.env = env

    def avail_actions(self, state):
        return self.env.avail_actions(state)

    def transition(self, state, actions):
        _, state, *rest = self.env.transition(state, actions)
        return (state.step_count, state, *rest)


class _PlanPlayer:
    """The trainer interface `evaluate.greedy_episode` needs, its policy a (T, K) plan."""

    def __init__(self, env: MultiAgentMerge):
        self.env, self.num_agents = _StepCountEnv(env), env.num_agents

    @staticmethod
    def greedy_policy(plan, step, avail):
        return plan[jnp.minimum(step, plan.shape[0] - 1)]


def replay_plans(env: MultiAgentMerge, states, actions: np.ndarray) -> dict[str, np.ndarray]:
    """The plans (B, T, K) replayed from `states` (leaves (B, ...)) as the multi-agent
    evaluator plays an episode: `greedy_episode`'s figures, (B, ...) numpy."""
    play = jax.vmap(greedy_episode, in_axes=(None, 0, 0, 0))
    steps = jnp.zeros(np.shape(actions)[:1], jnp.int32)
    out = jax.jit(play, static_argnums=0)(_PlanPlayer(env), jnp.asarray(actions), steps, states)
    return {k: np.asarray(v) for k, v in out.items()}


def reference_replay(layout, case, actions: np.ndarray) -> dict[str, Any]:
    """One plan (T, K) replayed in highway-env's multi-agent reference from the case's
    nominal start (sharing on): `train.agents.mapqn.reference.replay`'s figures."""
    from jaxmerge.reference import MultiAgentMergeEnv
    from train.agents.mapqn.reference import replay

    env = MultiAgentMergeEnv(layout)
    steps = iter(np.where(actions < 0, sc.ACTION_ID["IDLE"], actions))
    episode = layout.nominal([name for name, _ in case], [t for _, t in case], sharing=True)
    out = replay(env, lambda params, obs, mask: next(steps), None, episode,
                 MultiAgentMerge(layout).obs_shape)
    env.close()
    return out


def plan_layout(name: str, width: int, movers: int | None = None,
                reference_cases: int = 1) -> dict[str, Any]:
    """One layout's plans at one width, checked by the replays; a JSON-ready dict."""
    layout = LAYOUTS[name]
    planner = LayoutPlanner(layout, width, movers)
    intents, triggers = layout.case_arrays()
    cases = layout.cases
    started = time.perf_counter()
    states = planner.start_states(intents, triggers)
    plans = planner.search(states)
    seconds = time.perf_counter() - started
    replayed = replay_plans(planner.env, states, plans.actions)
    jax_diff = float(np.max(np.abs(replayed["return"] - plans.returns)))
    if jax_diff != 0.0 or not np.array_equal(replayed["actions"], plans.actions):
        raise RuntimeError(f"{name}: the plans do not replay in the JAX env (largest return "
                           f"difference {jax_diff})")
    reference = []
    for c in range(min(reference_cases, len(cases))):
        ref = reference_replay(layout, cases[c], plans.actions[c])
        reference.append({"case": case_label(cases[c]), "same_actions": bool(np.array_equal(
            ref["actions"], plans.actions[c])), "max_abs_return_diff": float(np.max(np.abs(
                ref["return"] - plans.returns[c])))})
    per_case = {case_label(case): {
        "return_per_receiver": float(plans.return_per_receiver[c]),
        "team_return": float(plans.team_return[c]),
        "merged_crash_free": bool(plans.merged_crash_free[c]),
        "any_crash": bool(plans.any_crash[c]),
        "actions": plans.actions[c].tolist()} for c, case in enumerate(cases)}
    return {"width": width, "movers": movers, "joint_actions": len(planner.joint),
            "transitions": len(cases) * planner.transitions_per_step * sc.MAX_EPISODE_STEPS,
            "seconds": round(seconds, 1),
            "mean_return_per_receiver": float(np.mean(plans.return_per_receiver)),
            "merged_crash_free_cases": int(np.sum(plans.merged_crash_free)),
            "jax_replay_max_abs_return_diff": jax_diff, "reference": reference,
            "per_case": per_case}


def markdown(report: dict[str, Any]) -> str:
    lines = ["# The layouts' yardstick: planned return per receiver, case known", "",
             "`python -m train.layout_yardstick` (`jaxmerge.planning.joint`): per senders' "
             "case, from the nominal start, the best team return / K that one planner driving "
             "all K receivers with the case known finds (a lower bound on that cooperative "
             "ceiling, not what a receiver observing only its surroundings achieves).", ""]
    for name, row in report["layouts"].items():
        runs = sorted(row["widths"].values(), key=lambda r: (str(r["movers"]), r["width"]))
        widths = [f"{r['width']}, movers {r['movers'] or 'all'}" for r in runs]
        lines += [f"## {name}", "", f"{row['receivers']} receivers, {len(row['cases'])} cases; "
                  f"{row['machine']}.", "",
                  "| width | joint actions | transitions | seconds | date | mean return per "
                  "receiver | cases merged crash-free |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {w} | {r['joint_actions']} | {r['transitions']:,} | {r['seconds']} | "
                  f"{r.get('date', row['date'])} | {r['mean_return_per_receiver']:.3f} | "
                  f"{r['merged_crash_free_cases']}/{len(row['cases'])} |"
                  for w, r in zip(widths, runs, strict=True)]
        lines += ["", "| case | " + " | ".join(f"width {w}" for w in widths) + " |",
                  "|---|" + "---|" * len(widths)]
        for case in row["cases"]:
            cells = []
            for r in runs:
                c = r["per_case"][case]
                cells.append(f"{c['return_per_receiver']:.3f}"
                             + ("" if c["merged_crash_free"] else " (not all merged)"))
            lines.append(f"| {case} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m train.layout_yardstick",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", nargs="+", default=list(DEFAULT_LAYOUTS))
    parser.add_argument("--widths", nargs="+", type=int, default=[64, 128])
    parser.add_argument("--movers", type=movers_arg, default=1,
                        help="at most this many receivers act per joint action, or 'all'")
    parser.add_argument("--reference-cases", type=int, default=1,
                        help="cases replayed in highway-env (the first ones)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    for name in args.layouts:
        if name not in LAYOUTS:
            raise SystemExit(f"unknown layout {name!r}; shipped: {', '.join(LAYOUTS)}")
    path = args.out / "yardstick.json"
    report = json.loads(path.read_text()) if path.exists() else {"layouts": {}}
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    for name in args.layouts:
        # A layout's searches at other settings are kept, each with its own date.
        runs = report["layouts"].get(name, {}).get("widths", {})
        row = {"date": date, "machine": f"{platform.platform()}, {jax.devices()[0]}",
               "receivers": LAYOUTS[name].num_receivers,
               "cases": [case_label(c) for c in LAYOUTS[name].cases], "widths": runs}
        for width in args.widths:
            run = plan_layout(name, width, args.movers, args.reference_cases)
            run["date"] = date
            row["widths"][f"{width}/{args.movers or 'all'}"] = run
            print(f"{name} width {width}: mean return per receiver "
                  f"{run['mean_return_per_receiver']:.3f}, {run['merged_crash_free_cases']}/"
                  f"{len(row['cases'])} cases merged crash-free, {run['seconds']} s; "
                  f"highway-env: {run['reference']}", flush=True)
        report["layouts"][name] = row
        args.out.mkdir(parents=True, exist_ok=True)
        atomic_write(path, json.dumps(report, indent=1))
        atomic_write(args.out / "yardstick.md", markdown(report))
    return report


if __name__ == "__main__":
    main()
