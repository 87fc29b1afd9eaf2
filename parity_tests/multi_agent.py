"""Parity of `MultiAgentMerge` with `MultiAgentMergeEnv` (highway-env): whole episodes, open loop.

An episode spec is (layout name, seed, policy kind). The reference draws the episode's start
from the seed (`Layout.sample`), runs it with the policy (actions chosen on the reference's
state) until it ends, and records every policy step. The JAX env then starts from the same
`Episode` (`reset_to`) and replays the recorded actions (`transition`), in float64 in a child
process (`float64.call_in_float64`). Compared at every step: the vehicles' positions,
headings, speeds (continuous); their lanes, crash flags, the receivers' available actions,
the termination flags (discrete, exactly); the observations; the receivers' and senders'
rewards.

Policies: "random" (each receiver's action uniform over the five, every step) and
"scripted" (each receiver FASTER for a drawn number of steps, 0-4, then LANE_LEFT whenever
highway-env says it is available, IDLE otherwise: every receiver merges as soon as it can).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.layout import LAYOUTS, Episode

CONTINUOUS = ("position", "heading", "speed", "obs", "reward", "sender_reward")
DISCRETE = ("lane", "crashed", "avail", "terminated", "truncated", "agents_terminated")
POLICIES = ("random", "scripted")


@dataclasses.dataclass(frozen=True)
class Spec:
    layout: str
    seed: int
    policy: str


def specs(layout: str, n: int, first_seed: int) -> list[Spec]:
    """n specs, alternating the policies, seeds first_seed, first_seed + 1, ..."""
    return [Spec(layout, first_seed + i, POLICIES[i % len(POLICIES)]) for i in range(n)]


def _mask(available: Sequence[int]) -> np.ndarray:
    mask = np.zeros(len(sc.ACTIONS), bool)
    mask[list(available)] = True
    return mask


def run_reference(spec: Spec) -> dict:
    """The reference episode: its `Episode`, actions (T, K) and per-step records."""
    from jaxmerge.reference import MultiAgentMergeEnv

    layout = LAYOUTS[spec.layout]
    rng = np.random.default_rng(spec.seed)
    episode = layout.sample(rng, sharing=bool(rng.integers(2)))
    env = MultiAgentMergeEnv(layout, episode=episode)
    obs, info = env.reset(seed=spec.seed)
    k = layout.num_receivers
    delays = rng.integers(0, 5, k)
    records: dict[str, list] = {name: [] for name in CONTINUOUS + DISCRETE}
    actions = []
    avail = info["avail_actions"]
    initial = {"obs": np.stack(obs), "avail": np.stack([_mask(a) for a in avail])}
    for t in range(sc.MAX_EPISODE_STEPS):
        if spec.policy == "random":
            action = tuple(int(a) for a in rng.integers(0, len(sc.ACTIONS), k))
        else:
            action = tuple(
                sc.ACTION_ID["FASTER"] if t < delays[i] else (
                    sc.ACTION_ID["LANE_LEFT"] if sc.ACTION_ID["LANE_LEFT"] in avail[i]
                    else sc.ACTION_ID["IDLE"]) for i in range(k))
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        avail = info["avail_actions"]
        vehicles = env.road.vehicles
        records["position"].append(np.array([v.position for v in vehicles]))
        records["heading"].append(np.array([v.heading for v in vehicles]))
        records["speed"].append(np.array([v.speed for v in vehicles]))
        records["lane"].append(np.array([sc.LANE_ID[v.lane_index] for v in vehicles]))
        records["crashed"].append(np.array([v.crashed for v in vehicles]))
        records["obs"].append(np.stack(obs))
        records["reward"].append(np.array(info["agents_rewards"]))
        records["sender_reward"].append(np.array(info["sender_rewards"]).reshape(-1))
        records["avail"].append(np.stack([_mask(a) for a in avail]))
        records["agents_terminated"].append(np.array(info["agents_terminated"]))
        records["terminated"].append(np.array(terminated))
        records["truncated"].append(np.array(truncated))
        if terminated or truncated:
            break
    env.close()
    return {"spec": spec, "episode": episode, "actions": np.array(actions, np.int32),
            "initial": initial, "steps": {k_: np.stack(v) for k_, v in records.items()}}


def jax_replay(layout_name: str, runs: Sequence[tuple[Episode, np.ndarray]]) -> list[dict]:
    """The JAX env's records for each (episode, actions (T, K)), same keys as the reference's.

    Runs where it is called (float64 when the caller's JAX is in float64)."""
    import jax
    import jax.numpy as jnp

    from jaxmerge.env import MultiAgentMerge

    env = MultiAgentMerge(LAYOUTS[layout_name])
    transition = jax.jit(env.transition)
    avail_actions = jax.jit(env.avail_actions)
    out = []
    for episode, actions in runs:
        obs, state = env.reset_to(episode)
        initial = {"obs": np.asarray(obs), "avail": np.asarray(avail_actions(state))}
        records: dict[str, list] = {name: [] for name in CONTINUOUS + DISCRETE}
        for action in actions:
            obs, state, reward, terminated, truncated, info = transition(state,
                                                                        jnp.asarray(action))
            v = state.vehicles
            records["position"].append(np.asarray(v.position))
            records["heading"].append(np.asarray(v.heading))
            records["speed"].append(np.asarray(v.speed))
            records["lane"].append(np.asarray(v.lane))
            records["crashed"].append(np.asarray(v.crashed))
            records["obs"].append(np.asarray(obs))
            records["reward"].append(np.asarray(reward))
            records["sender_reward"].append(np.asarray(info["sender_reward"]))
            records["avail"].append(np.asarray(avail_actions(state)))
            records["agents_terminated"].append(np.asarray(info["agents_terminated"]))
            records["terminated"].append(np.asarray(info["episode_terminated"]))
            records["truncated"].append(np.asarray(info["episode_truncated"]))
        out.append({"initial": initial, "steps": {k: np.stack(v) for k, v in records.items()},
                    "dtype": str(v.position.dtype)})
    return out


def compare(reference: dict, replay: dict) -> dict:
    """{field: max abs error} for continuous fields, {field: number of mismatched entries}
    for discrete ones (the initial observation and availability included)."""
    errors = {}
    for name in CONTINUOUS:
        a, b = reference["steps"][name], replay["steps"][name]
        errors[name] = float(np.max(np.abs(a - b))) if a.size else 0.0
    errors["obs"] = max(errors["obs"], float(np.max(np.abs(
        reference["initial"]["obs"] - replay["initial"]["obs"]))))
    for name in DISCRETE:
        errors[name] = int(np.sum(reference["steps"][name] != replay["steps"][name]))
    errors["avail"] += int(np.sum(reference["initial"]["avail"] != replay["initial"]["avail"]))
    return errors


def parity(layout_name: str, n: int, first_seed: int) -> tuple[list[dict], list[dict]]:
    """(per-episode errors, per-episode summaries) of n episodes of a layout, float64 JAX."""
    from parity_tests.float64 import call_in_float64

    refs = [run_reference(spec) for spec in specs(layout_name, n, first_seed)]
    replays = call_in_float64("parity_tests.multi_agent:jax_replay", layout_name,
                              [(r["episode"], r["actions"]) for r in refs])
    assert all(r["dtype"] == "float64" for r in replays)
    errors = [compare(r, j) for r, j in zip(refs, replays, strict=True)]
    return errors, [_summary(layout_name, r) for r in refs]


def paper_equality(n: int, seed: int) -> dict[str, bool]:
    """Whether `MultiAgentMerge(PAPER)` reproduces `IntentMerge` bitwise over n episodes of
    random actions from `reset` (same keys): per compared field, all equal. Runs where it is
    called (float64 in a float64 child)."""
    import jax
    import jax.numpy as jnp

    from jaxmerge.env import IntentMerge, MultiAgentMerge
    from jaxmerge.layout import PAPER

    single, multi = IntentMerge(), MultiAgentMerge(PAPER)
    params = single.default_params

    def run(key):
        reset_key, action_key = jax.random.split(key)
        _, s1 = single.reset(reset_key, params)
        _, s2 = multi.reset(reset_key, params)
        actions = jax.random.randint(action_key, (sc.MAX_EPISODE_STEPS,), 0, len(sc.ACTIONS))

        def body(carry, action):
            s1, s2 = carry
            _, s1, r1, te1, tr1, i1 = single.transition(s1, action)
            _, s2, r2, te2, tr2, i2 = multi.transition(s2, action[None])
            one = {"vehicles": s1.vehicles, "reward": r1, "terminated": te1, "truncated": tr1,
                   "sender_reward": i1["sender_reward"], "merge_step": s1.merge_step,
                   "intent": s1.intent, "trigger_x": s1.trigger_x}
            two = {"vehicles": s2.vehicles, "reward": r2[0], "terminated": te2[0],
                   "truncated": tr2[0], "sender_reward": i2["sender_reward"][0],
                   "merge_step": s2.merge_step[0], "intent": s2.intent[0],
                   "trigger_x": s2.trigger_x[0]}
            return (s1, s2), (one, two)

        return jax.lax.scan(body, (s1, s2), actions)[1]

    one, two = jax.jit(jax.vmap(run))(jax.random.split(jax.random.PRNGKey(seed), n))
    equal = jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), one, two)
    flat = jax.tree_util.tree_flatten_with_path(equal)[0]
    return {jax.tree_util.keystr(path): value for path, value in flat} | {
        "dtype": str(one["vehicles"].position.dtype)}


def replay_many(requests: Sequence[tuple[str, Sequence[tuple[Episode, np.ndarray]]]],
                equality: tuple[int, int] | None = None) -> dict:
    """Several layouts' `jax_replay`s (and optionally `paper_equality(*equality)`) in one
    call: one float64 child process for the whole default-run set."""
    out = {"replays": [jax_replay(name, runs) for name, runs in requests]}
    if equality is not None:
        out["equality"] = paper_equality(*equality)
    return out


def parity_many(counts: dict[str, int], first_seed: int,
                equality: tuple[int, int] | None = None) -> dict:
    """`parity` for several layouts with one float64 child: {"errors": {layout: [...]},
    "summaries": {layout: [...]}, "equality": ...}."""
    from parity_tests.float64 import call_in_float64

    refs = {name: [run_reference(spec) for spec in specs(name, n, first_seed)]
            for name, n in counts.items()}
    result = call_in_float64(
        "parity_tests.multi_agent:replay_many",
        [(name, [(r["episode"], r["actions"]) for r in runs]) for name, runs in refs.items()],
        equality)
    out = {"errors": {}, "summaries": {}, "equality": result.get("equality")}
    for (name, runs), replays in zip(refs.items(), result["replays"], strict=True):
        assert all(r["dtype"] == "float64" for r in replays)
        out["errors"][name] = [compare(r, j) for r, j in zip(runs, replays, strict=True)]
        out["summaries"][name] = [_summary(name, r) for r in runs]
    return out


def _summary(layout_name: str, run: dict) -> dict:
    k = LAYOUTS[layout_name].num_receivers
    return {"policy": run["spec"].policy, "steps": len(run["actions"]),
            "crashes": int(run["steps"]["crashed"][-1].sum()),
            "merged": int(np.sum(np.isin(run["steps"]["lane"][-1][:k], sc.HIGHWAY_LANE_IDS)))}


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m parity_tests.multi_agent [--episodes N] [--seed S] [--layouts ...]
    [--out FILE]``: the parity figures of the shipped layouts (all by default; max error per
    field over N episodes), as JSON; entries of layouts not rerun are kept."""
    import argparse
    import json
    import platform
    import time

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=912_000)
    parser.add_argument("--out", default="benchmarks/parity_layouts.json")
    parser.add_argument("--layouts", nargs="*", default=list(LAYOUTS))
    args = parser.parse_args(argv)
    started = time.time()
    result = parity_many({name: args.episodes for name in args.layouts}, args.seed)
    report = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "machine": platform.platform(), "episodes_per_layout": args.episodes,
              "first_seed": args.seed, "seconds": round(time.time() - started, 1),
              "layouts": {}}
    for name, errors in result["errors"].items():
        summaries = result["summaries"][name]
        report["layouts"][name] = {
            "date": report["date"], "episodes": args.episodes, "first_seed": args.seed,
            "vehicles": LAYOUTS[name].num_vehicles,
            "max_error": {f: max(e[f] for e in errors) for f in CONTINUOUS},
            "discrete_mismatches": {f: sum(e[f] for e in errors) for f in DISCRETE},
            "policy_steps": sum(s["steps"] for s in summaries),
            "episodes_with_crash": sum(s["crashes"] > 0 for s in summaries),
            "receivers_merged": sum(s["merged"] for s in summaries),
        }
    try:
        with open(args.out) as f:
            previous = json.load(f)
    except FileNotFoundError:
        previous = {}
    for name, row in previous.get("layouts", {}).items():
        if name not in report["layouts"]:
            report["layouts"][name] = dict(row, date=row.get("date", previous.get("date")),
                                           episodes=row.get("episodes", previous.get(
                                               "episodes_per_layout")))
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
