"""Greedy evaluation of a multi-agent receiver policy on every senders' case of its layout.

A layout's *cases* are the combinations of its senders' (intent, trigger) choices
(`jaxmerge.layout.Layout.cases`: 10 on `paper` and `one_by_three`, 20 on
`two_by_two`, ...). Per case, one episode from the nominal start (no jitter) and
`num_starts` from jittered starts (`MultiAgentMerge.jittered_start`, the same starts for
every run), each with the case's intents and triggers fixed, greedy over the available
actions, receivers IDLE once inactive (as in training), `MAX_EPISODE_STEPS` steps at most.

Per episode and receiver: "return" (its rewards summed while active: up to and including
its own terminal step or the episode's end), "length" (its active steps), "crashed" (it
crashed), "merged" (merge success: it ended, at its last active step, on a highway lane,
lane 0 or 1 of a-b, b-c or c-d, without crashing); per episode: "vehicle_crashed" (N,)
(which vehicle slots crashed during the episode: receivers 0..K-1, senders K..K+M-1,
humans after them, `road.vehicles` order; a collision crashes both of its vehicles),
"any_crash" (any of them did), "team_return" (the receivers' returns summed) and "actions"
(T, K) int8 (the receivers' actions applied at each policy step, IDLE once inactive, -1
after the episode's end; T = `MAX_EPISODE_STEPS`).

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

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import count_step, receiver_totals
from jaxmerge.layout import VEHICLE_GROUPS, Episode, case_label
from train.agents.mapqn.reference import cross_check, format_check

EVAL_SEED = 20230
PER_RECEIVER = ("return", "length", "crashed", "merged")
PER_EPISODE = ("vehicle_crashed", "any_crash", "team_return", "actions")


def layout_cases(layout) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The layout's cases: labels ("INTENT@trigger+..."), (C, M) int32 intent ids and (C, M)
    trigger x (m; inf for IDLE)."""
    intents, triggers = layout.case_arrays()
    return [case_label(case) for case in layout.cases], intents, triggers


def greedy_episode(trainer, params, obs, state, max_steps: int = sc.MAX_EPISODE_STEPS,
                   record: bool = False):
    """One greedy episode of the K receivers from (obs (K, V, F), state), without reset
    (unbatched; vmap it). Returns the module docstring's figures: (K,) per receiver,
    "vehicle_crashed" (N,), "actions" (max_steps, K), () per episode; with `record`, also
    "trajectory": the vehicles after each policy step, {"position" (max_steps, N, 2) m,
    "heading" (max_steps, N) rad, "crashed" (max_steps, N)} (frozen once no receiver is
    active, as the episode has ended for the evaluation)."""
    env, k = trainer.env, trainer.num_agents

    def body(carry, _):
        obs, state, active, totals = carry
        action = jnp.where(active, trainer.greedy_policy(params, obs, env.avail_actions(state)),
                           sc.ACTION_ID["IDLE"])
        applied = jnp.where(jnp.any(active), action, -1).astype(jnp.int8)
        obs, next_state, reward, terminated, truncated, info = env.transition(state, action)
        ongoing = jnp.any(active)
        totals, active = count_step(totals, active, next_state, reward, terminated, truncated,
                                    info)
        if not record:
            return (obs, next_state, active, totals), applied
        # Recorded episodes stop at their end (the evaluation's figures ignore what follows).
        next_state = jax.tree.map(lambda new, old: jnp.where(ongoing, new, old), next_state,
                                  state)
        v = next_state.vehicles
        return (obs, next_state, active, totals), (applied, {
            "position": v.position, "heading": v.heading, "crashed": v.crashed})

    totals = receiver_totals(k, state.vehicles.crashed.shape[0])
    (_, _, _, totals), out = jax.lax.scan(
        body, (obs, state, jnp.ones((k,), bool), totals), None, length=max_steps)
    actions, trajectory = out if record else (out, None)
    result = {**totals, "any_crash": jnp.any(totals["vehicle_crashed"]),
              "team_return": jnp.sum(totals["return"]), "actions": actions}
    return result if trajectory is None else {**result, "trajectory": trajectory}


class MultiAgentEvaluator:
    """The greedy episodes of R runs in one compiled call.

    Args:
        trainer: the runs' `train.agents.mapqn.train.Trainer` (its env, network, inputs).
        num_starts: jittered starts per case (0: the nominal starts only).
        seed: seed of the jittered starts (apart from training's).
    """

    def __init__(self, trainer, num_starts: int = 16, seed: int = EVAL_SEED):
        self.trainer, self.num_starts = trainer, num_starts
        env = trainer.env
        self.labels, intents, triggers = layout_cases(env.layout)
        self.cases = env.layout.cases
        c, n = len(self.labels), num_starts
        # Episode order: the C nominal starts, then C x n jittered ones (case-major).
        case = np.concatenate([np.arange(c), np.repeat(np.arange(c), n)])
        jitter = jnp.asarray(np.concatenate([np.zeros(c, bool), np.ones(c * n, bool)]))
        keys = jax.random.split(jax.random.key(seed), case.shape[0])
        self._keys = keys
        intents, triggers = jnp.asarray(intents[case]), jnp.asarray(triggers[case])

        def one_run(params, env_params):
            count = case.shape[0]
            per_episode = jax.tree.map(lambda x: jnp.broadcast_to(x, (count, *jnp.shape(x))),
                                       env_params).replace(jitter=jitter)
            obs, states = jax.vmap(env.jittered_start)(keys, intents, triggers, per_episode)
            return jax.vmap(greedy_episode, in_axes=(None, None, 0, 0))(trainer, params, obs,
                                                                         states)

        self._run = jax.jit(jax.vmap(one_run))

    def __call__(self, params, env_params) -> tuple[dict, dict | None]:
        """Params and env params with leaves (R, ...). Returns (nominal, jittered): {name:
        (R, C, K) per receiver, (R, C) per episode} from the nominal starts, and the same
        with a (num_starts,) axis after C from the jittered ones (None if num_starts is 0)."""
        episodes = {k: np.asarray(v) for k, v in self._run(params, env_params).items()}
        c, n = len(self.labels), self.num_starts
        nominal = {k: v[:, :c] for k, v in episodes.items()}
        if n == 0:
            return nominal, None
        jittered = {k: v[:, c:].reshape(v.shape[0], c, n, *v.shape[2:])
                    for k, v in episodes.items()}
        return nominal, jittered

    def jittered_keys(self, pairs) -> jax.Array:
        """(P,) the keys of the jittered starts of (case, start) `pairs` (P, 2), as this
        evaluator draws them (`MultiAgentMerge.jittered_start`)."""
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        return self._keys[len(self.labels) + pairs[:, 0] * self.num_starts + pairs[:, 1]]

    def start_episodes(self, sharing: bool, num_starts: int = 0) -> list[list[Episode]]:
        """Per case (C lists), the `layout.Episode`s of its nominal start and of its first
        `num_starts` jittered starts, the starts this evaluator plays (the same keys, through
        `MultiAgentMerge.start_episode`), with sharing on or off: what highway-env's
        reference replays (`train.agents.mapqn.reference`)."""
        if not 0 <= num_starts <= self.num_starts:
            raise ValueError(f"num_starts must be in 0..{self.num_starts}, got {num_starts}")
        env = self.trainer.env
        out = []
        for i, case in enumerate(self.cases):
            intents = [name for name, _ in case]
            triggers = [trigger for _, trigger in case]
            out.append([env.layout.nominal(intents, triggers, sharing)] + [
                env.start_episode(self.jittered_keys((i, j))[0], intents, triggers, sharing)
                for j in range(num_starts)])
        return out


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
    evaluator = MultiAgentEvaluator(trainer, num_starts, seed)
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
        out["reference"] = cross_check(evaluator, params, runs, nominal, jittered,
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
