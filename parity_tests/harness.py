"""Reference episodes, batched JAX rollouts, their comparison, and the sub-step locator.

The parity set is a list of `EpisodeSpec`: a `Scenario` from the training distribution (the ten
(intent, trigger) cases in turn, humans jittered) and an action *plan*. A plan is a policy run
on the highway-env reference (it may look at the reference's state: "LANE_LEFT once AV 1 is on
the merge lane past x"); the actions it takes are recorded, and the JAX simulator replays that
fixed sequence open loop. Plan kinds, each aimed at some events:

| kind | actions | aimed at |
|---|---|---|
| merge | random speed prefix, IDLE, LANE_LEFT once on the merge lane past random x | merges |
| lane_change | merge, LANE_LEFT to highway lane 0, maybe LANE_RIGHT back | highway changes |
| cut_in | speed up, LANE_LEFT when a car is beside AV 1 in lane 1 | vehicle crashes |
| weave | merge, LANE_LEFT, LANE_RIGHT when a car is beside in lane 1 | changes into traffic |
| obstacle | IDLE / FASTER / SLOWER / LANE_RIGHT at random, no LANE_LEFT | obstacle crashes |
| random | uniform over the five actions | anything |
| truncation | merge, the policy-step count started at 7-10 (see below) | truncations |

Truncation cannot happen from a real start: AV 1's lowest target speed is 20 m/s, so from its
start on the ramp (now x = 45 m) it passes x = 370 m (termination) by its 17th policy step,
before the 20-step limit (`test_parity_float64.test_no_truncation_from_a_real_start` holds
this against the scenario's constants). The `truncation` kind therefore starts both
simulators with the same policy-step count (`EpisodeSpec.step_offset`), which tests the
truncation (and the merge-time reward, which reads the count) in both simulators; it changes
no dynamics.

`run_reference` records an `Episode` (snapshots before and after each policy step, the step's
outputs, the events); `JaxRunner` steps many states at once (`jit(vmap(transition))` in fixed
chunks, so one compile per dtype); `run_parity` compares open loop and one step
(`compare_open_loop`, `compare_one_step`); `locate` re-runs one policy step sub-step by
sub-step in both simulators and names the first sub-step and field that diverge;
`reference_ties` says whether the reference's own decision there is a tie; `parity_failures`
states what breaks the parity claims.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import dynamics
from jaxmerge import scenario as sc
from jaxmerge.env import IntentMerge
from jaxmerge.reference import IntentMergeEnv
from jaxmerge.reward import SENDER_TERM_NAMES, TERM_NAMES
from parity_tests import translate as tr

A = sc.ACTION_ID
MERGE_LANE = sc.LANE_ID[("b", "c", 2)]
LEFT_HIGHWAY_LANES = tuple(sc.LANE_ID[(f, t, 0)] for f, t in (("a", "b"), ("b", "c"), ("c", "d")))
RIGHT_HIGHWAY_LANES = sc.RIGHT_HIGHWAY_LANE_IDS
PLAN_KINDS = ("merge", "lane_change", "cut_in", "weave", "obstacle", "random", "truncation")

# Per-step outputs compared besides the state: reward and its terms (reward units), AV 2's
# reward and its terms (`info["sender_reward"]`, `info["sender_rewards"]`), the observation
# (normalised), the merge info (m, m/s; nan when absent), and the flags.
SENDER_OUTPUTS = ("sender_reward",) + tuple(f"sender_reward_{name}" for name in SENDER_TERM_NAMES)
OUTPUT_CONTINUOUS = (("reward",) + tuple(f"reward_{name}" for name in TERM_NAMES)
                     + SENDER_OUTPUTS
                     + ("obs", "front_gap", "rear_gap", "front_speed", "rear_speed",
                        "speed_at_merge"))
OUTPUT_DISCRETE = ("terminated", "truncated", "av2_crashed")
STEP_CONTINUOUS = tr.CONTINUOUS + OUTPUT_CONTINUOUS
STEP_FIELDS = tr.FIELDS + OUTPUT_CONTINUOUS + OUTPUT_DISCRETE

# Events an episode may contain (from the reference); the parity set must contain each.
EVENTS = ("merge", "highway_lane_change", "human_lane_change", "sender_action",
          "vehicle_crash", "av1_vehicle_crash", "obstacle_crash", "end_of_road", "truncation")

# float64: the parity claim's tolerance, 1e-6 in every continuous field's unit (m, rad, m/s, s,
# reward, normalised observation). Measured errors are at most 2e-12 (benchmarks/parity.json):
# the simulators evaluate the same float64 expressions, up to a few ulps of rounding. AV 2's
# (the sender's) reward and return: at most 5.6e-17 and 4.4e-16 (full set, 2026-12-16).
FLOAT64_TOLERANCE = 1e-6
FLOAT64_TOLERANCES = {name: FLOAT64_TOLERANCE for name in STEP_CONTINUOUS}

# float32 (JAX) against float64 (highway-env): tolerances chosen from the full set's measured
# largest errors outside excused divergences (benchmarks/parity.json, "float32" /
# "max_error_outside_excused_divergences"; "open loop / one step" below), with a margin of 3x
# or more for other scenarios, seeds and CPUs. The errors are float32 rounding: a position up
# to 460 m is rounded to 3e-5 m, and an episode's 255 sub-steps accumulate that (growth at
# most 1.7e-4 m per policy step). A simulation bug (a wrong update order, a missed MOBIL
# decision, a lost impact) moves a vehicle by centimetres to metres, above these.
FLOAT32_TOLERANCES = {
    "position": 1e-2,  # m; measured 2.7e-3 / 4.5e-4 (17 policy steps open loop)
    "heading": 1e-5,  # rad; measured 1.1e-6 / 3.4e-7
    "speed": 1e-3,  # m/s; measured 5.8e-5 / 1.4e-5
    "target_speed": 1e-5,  # m/s; measured 9.5e-7 (float32 rounding of a jittered start)
    "impact": 1e-3,  # m; measured 7.5e-5 / 1.6e-5
    "timer": 1e-3,  # s; measured 4.1e-5 / 6.7e-7 (float32 sums of dt = 1/15 s)
    "episode_return": 1e-3,  # reward; measured 3.3e-5 / 2.4e-5
    "obs": 1e-3,  # normalised (x / 100 m, v / 30 m/s); measured 2.8e-5 / 4.8e-6
    "front_gap": 1e-2, "rear_gap": 1e-2,  # m, as position; measured 1.4e-3 / 2.6e-4
    "front_speed": 1e-3, "rear_speed": 1e-3, "speed_at_merge": 1e-3,  # m/s; measured 3.8e-5
}
# Reward and its terms; measured 3.3e-5 / 2.5e-5, the merge's log-gap terms (0.5 / gap per m
# of gap error) dominating.
FLOAT32_TOLERANCES |= {name: 1e-3 for name in STEP_CONTINUOUS
                       if name == "reward" or name.startswith("reward_")}
# AV 2's (the sender's) reward: its speed term moves 0.275 / 20 = 0.01375 per m/s of AV 2's speed
# error, so the speed tolerance (1e-3 m/s) allows 1.4e-5 per step, and its return, a sum of
# <= 20 steps, 2.8e-4; its collision term is exact or off by 5 (a crash flag, compared exactly
# anyway). Measured on the full set (`python -m parity_tests.report`, 2026-12-16): 2.3e-7 per
# step (the speed term 2.1e-7 / 1.6e-7) and 1.1e-6 / 3.2e-7 in the return, open loop / one step.
FLOAT32_TOLERANCES |= {name: 1e-4 for name in SENDER_OUTPUTS} | {"sender_return": 1e-3}
assert set(FLOAT32_TOLERANCES) == set(STEP_CONTINUOUS)

CHUNK = 64  # states per JAX call: a fixed batch shape, so each dtype compiles once


def check_precision(dtype) -> np.dtype:
    """`dtype` (float32 or float64) must be JAX's default float in this process.

    Switching `jax_enable_x64` inside one process is unsafe in jax 0.10 (see `float64`), so a
    process is either float32 (pytest, `report`) or float64 (`float64.call_in_float64`'s
    child), and never both.
    """
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    if bool(jax.config.jax_enable_x64) != (dtype == np.float64):
        raise RuntimeError(
            f"this process runs JAX with jax_enable_x64={jax.config.jax_enable_x64}; "
            f"{dtype} parity needs the other mode: use float64.call_in_float64 for float64")
    return dtype


# ------------------------------------------------------------------------------ plans
@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One episode of the parity set.

    Attributes:
        index: position in the set (names the episode in failure messages).
        scenario: the start.
        kind: the plan kind (`PLAN_KINDS`).
        seed: the plan's random seed.
        step_offset: policy steps counted before the first one (0 except `truncation`).
    """

    index: int
    scenario: sc.Scenario
    kind: str
    seed: int
    step_offset: int = 0

    @property
    def name(self) -> str:
        s = self.scenario
        trigger = "" if s.trigger is None else f"@{s.trigger:g}"
        return (f"episode {self.index} ({s.intent}{trigger}, sharing={s.sharing}, "
                f"plan {self.kind}, seed {self.seed}, step offset {self.step_offset})")

    def describe_scenario(self) -> str:
        s = self.scenario
        return (f"Scenario(intent={s.intent!r}, trigger={s.trigger!r}, sharing={s.sharing}, "
                f"lanes={s.lanes}, longitudinal={s.longitudinal}, speeds={s.speeds})")


def parity_set(n: int, seed: int = 0) -> list[EpisodeSpec]:
    """The first `n` episodes of the parity set: case i % 10 of `CASES`, plan kind i % 7
    (coprime, so 70 episodes hold every (case, kind) pair), humans jittered as in training,
    sharing drawn at random."""
    specs = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        intent, trigger = sc.CASES[i % len(sc.CASES)]
        scenario = sc.Scenario.sample(rng, sharing=bool(rng.integers(2)), intent=intent,
                                      trigger=trigger)
        kind = PLAN_KINDS[i % len(PLAN_KINDS)]
        offset = int(rng.integers(7, 11)) if kind == "truncation" else 0
        specs.append(EpisodeSpec(i, scenario, kind, int(rng.integers(2**31)), offset))
    return specs


def _vehicle_beside(env: IntentMergeEnv, lanes: Sequence[int], half_window: float) -> bool:
    """Some other vehicle is on one of `lanes` within +-half_window m of AV 1's x."""
    x = env.vehicle.position[0]
    return any(sc.LANE_ID[v.lane_index] in lanes and abs(v.position[0] - x) < half_window
               for v in env.road.vehicles[1:])


def make_policy(spec: EpisodeSpec) -> Callable[[IntentMergeEnv, int], int]:
    """The plan's policy: (reference env, policy step index) -> action (highway-env numbering)."""
    rng = np.random.default_rng(spec.seed)
    kind = spec.kind
    speed_choices = (A["IDLE"], A["FASTER"], A["SLOWER"])
    if kind == "random":
        actions = rng.integers(0, len(sc.ACTIONS), sc.MAX_EPISODE_STEPS)
        return lambda env, k: int(actions[k])
    if kind == "obstacle":
        choices = speed_choices + (A["LANE_RIGHT"],)
        actions = rng.choice(choices, sc.MAX_EPISODE_STEPS)
        return lambda env, k: int(actions[k])

    # Merging plans: a speed prefix, then LANE_LEFT once on the merge lane past merge_x.
    if kind == "cut_in":
        prefix = [A["FASTER"]] * int(rng.integers(1, 3))
    else:
        prefix = list(rng.choice(speed_choices, int(rng.integers(0, 4))))
    merge_x = float(rng.uniform(230.0, 300.0))
    after = rng.choice((A["IDLE"],) * 3 + speed_choices, sc.MAX_EPISODE_STEPS)
    memory = {"merge_request": None, "left_request": None, "right_request": None}
    left_delay = int(rng.integers(1, 3))
    right_delay = int(rng.integers(1, 3))
    go_back = bool(rng.integers(2))

    def policy(env: IntentMergeEnv, k: int) -> int:
        lane, x = sc.LANE_ID[env.vehicle.lane_index], env.vehicle.position[0]
        if k < len(prefix):
            return int(prefix[k])
        if memory["merge_request"] is None:
            if lane != MERGE_LANE:
                return A["IDLE"]
            beside = _vehicle_beside(env, RIGHT_HIGHWAY_LANES, 6.0)
            ready = (beside or x > 297.0) if kind == "cut_in" else x >= merge_x
            if ready:
                memory["merge_request"] = k
                return A["LANE_LEFT"]
            return A["IDLE"]
        merged_for = k - memory["merge_request"]
        if kind in ("lane_change", "weave") and memory["left_request"] is None:
            if merged_for >= left_delay and lane in RIGHT_HIGHWAY_LANES:
                memory["left_request"] = k
                return A["LANE_LEFT"]
        if memory["left_request"] is not None and memory["right_request"] is None:
            if kind == "weave" and lane in LEFT_HIGHWAY_LANES:
                if _vehicle_beside(env, RIGHT_HIGHWAY_LANES, 6.0) or k - memory[
                        "left_request"] > 4:
                    memory["right_request"] = k
                    return A["LANE_RIGHT"]
            if (kind == "lane_change" and go_back and lane in LEFT_HIGHWAY_LANES
                    and k - memory["left_request"] >= right_delay):
                memory["right_request"] = k
                return A["LANE_RIGHT"]
        return int(after[k])

    return policy


# ------------------------------------------------------------------------------ reference
@dataclasses.dataclass
class Episode:
    """A reference episode.

    Attributes:
        spec: what was run.
        actions: (T,) the actions taken (T policy steps, to termination or truncation).
        reset: the snapshot after the reset (the policy-step count includes the offset).
        reset_obs: (29,) float32 observation after the reset.
        before, after: T snapshots before / after each policy step (`translate`'s fields).
        outputs: T dicts of the step's outputs (`OUTPUT_CONTINUOUS` + `OUTPUT_DISCRETE`).
        events: the `EVENTS` that occurred.
    """

    spec: EpisodeSpec
    actions: list[int]
    reset: tr.Snapshot
    reset_obs: np.ndarray
    before: list[tr.Snapshot]
    after: list[tr.Snapshot]
    outputs: list[dict[str, np.ndarray]]
    events: set[str]

    @property
    def steps(self) -> int:
        return len(self.actions)


def new_reference_env(spec: EpisodeSpec) -> IntentMergeEnv:
    """A reference env reset to the spec's scenario and step offset."""
    env = IntentMergeEnv(spec.scenario)
    env.reset()
    env.policy_steps = spec.step_offset
    return env


def _outputs(reward, terminated, truncated, obs, info) -> dict[str, np.ndarray]:
    out = {"reward": np.float64(reward), "obs": np.asarray(obs, np.float32),
           "terminated": np.bool_(terminated), "truncated": np.bool_(truncated),
           "av2_crashed": np.bool_(info["av2_crashed"]),
           "sender_reward": np.float64(info["sender_reward"])}
    for name in TERM_NAMES:
        out[f"reward_{name}"] = np.float64(info["rewards"][name])
    for name in SENDER_TERM_NAMES:
        out[f"sender_reward_{name}"] = np.float64(info["sender_rewards"][name])
    for name in ("front_gap", "rear_gap", "front_speed", "rear_speed", "speed_at_merge"):
        out[name] = np.float64(math.nan if info[name] is None else info[name])  # None: absent
    return out


def _events(episode: Episode) -> set[str]:
    events = set()
    first, last = episode.reset, episode.after[-1]
    snaps = [first] + episode.after
    if last["merged"]:
        events.add("merge")
    if any(s["lane"][0] in LEFT_HIGHWAY_LANES for s in episode.after):
        events.add("highway_lane_change")
    # A human changes lanes (MOBIL): its target lane's y differs from its lane's, or its lane's
    # y changed (following the road keeps the y, so only a lane change does either).
    y_of = np.array([lane.y0 for lane in sc.LANES])
    humans = slice(2, None)
    if any(np.any(y_of[s["target_lane"][humans]] != y_of[s["lane"][humans]]) for s in snaps) or any(
            np.any(y_of[a["lane"][humans]] != y_of[b["lane"][humans]])
            for a, b in zip(snaps, snaps[1:], strict=False)):
        events.add("human_lane_change")
    if episode.spec.scenario.intent != "IDLE" and last["sender_fired"]:
        events.add("sender_action")
    if np.any(last["crashed"][1:]):
        events.add("vehicle_crash")  # only a collision with a vehicle crashes slots 1-5
    # AV 1's crash: a collision between vehicles crashes both in the same sub-step, so AV 1
    # crashing alone, next to the obstacle, is a crash into the obstacle.
    obstacle = np.asarray(sc.OBSTACLE_POSITION)
    for before, after in zip(snaps, episode.after, strict=False):
        new = after["crashed"] & ~before["crashed"]
        if new[0] and np.any(new[1:]):
            events.add("av1_vehicle_crash")
        elif new[0] and np.hypot(*(after["position"][0] - obstacle)) < 7.0:
            events.add("obstacle_crash")
    if episode.outputs[-1]["terminated"] and not last["crashed"][0]:
        events.add("end_of_road")
    if episode.outputs[-1]["truncated"]:
        events.add("truncation")
    return events


def run_reference(spec: EpisodeSpec) -> Episode:
    """Run the spec's plan on highway-env to the episode's end, recording everything."""
    env = new_reference_env(spec)
    policy = make_policy(spec)
    reset_obs = env.observation_type.observe()
    episode = Episode(spec, [], tr.snapshot_reference(env), reset_obs, [], [], [], set())
    episode_return = sender_return = 0.0
    for k in range(sc.MAX_EPISODE_STEPS):
        action = policy(env, k)
        episode.before.append(tr.snapshot_reference(env, episode_return, sender_return))
        obs, reward, terminated, truncated, info = env.step(action)
        episode_return += reward
        sender_return += info["sender_reward"]
        episode.actions.append(action)
        episode.after.append(tr.snapshot_reference(env, episode_return, sender_return))
        episode.outputs.append(_outputs(reward, terminated, truncated, obs, info))
        if terminated or truncated:
            break
    episode.events = _events(episode)
    return episode


# ------------------------------------------------------------------------------ JAX
def _stack(trees):
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def _jax_outputs(obs, reward, terminated, truncated, info) -> dict[str, np.ndarray]:
    out = {"reward": np.asarray(reward, np.float64), "obs": np.asarray(obs, np.float32),
           "terminated": np.asarray(terminated), "truncated": np.asarray(truncated),
           "av2_crashed": np.asarray(info["av2_crashed"]),
           "sender_reward": np.asarray(info["sender_reward"], np.float64)}
    for name in TERM_NAMES:
        out[f"reward_{name}"] = np.asarray(info["rewards"][name], np.float64)
    for name in SENDER_TERM_NAMES:
        out[f"sender_reward_{name}"] = np.asarray(info["sender_rewards"][name], np.float64)
    for name in ("front_gap", "rear_gap", "front_speed", "rear_speed", "speed_at_merge"):
        out[name] = np.asarray(info[name], np.float64)
    return out


class JaxRunner:
    """The JAX simulator at the process's float dtype: batched policy steps and sub-steps."""

    def __init__(self, dtype):
        self.dtype = check_precision(dtype)
        self.env = IntentMerge()
        self._step = jax.jit(jax.vmap(self.env.transition))
        self._meta = jax.jit(dynamics.apply_meta_actions)
        self._substep = jax.jit(dynamics.substep)
        self._sender = jax.jit(self.env.sender_action)

    def reset(self, spec: EpisodeSpec):
        """(obs (29,), state) of the spec's start (`reset_to`, then the step offset)."""
        obs, state = self.env.reset_to(spec.scenario)
        state = state.replace(step_count=jnp.asarray(spec.step_offset, jnp.int32))
        return np.asarray(obs), jax.tree.map(np.asarray, state)

    def state(self, snapshot: tr.Snapshot):
        """A snapshot as an `EnvState` of this dtype (numpy leaves)."""
        return jax.tree.map(np.asarray, tr.state_from_snapshot(snapshot, self.dtype))

    def step(self, states: list, actions: Sequence[int]):
        """One policy step of each (state, action): (next states, outputs), lists of numpy
        trees / dicts, computed CHUNK at a time."""
        next_states, outputs = [], []
        for start in range(0, len(states), CHUNK):
            chunk = states[start:start + CHUNK]
            acts = list(actions[start:start + CHUNK])
            pad = CHUNK - len(chunk)
            batch = _stack(chunk + [chunk[0]] * pad)
            act = np.asarray(acts + [acts[0]] * pad, np.int32)
            obs, new, reward, terminated, truncated, info = self._step(batch, act)
            new = jax.tree.map(np.asarray, new)
            out = _jax_outputs(obs, reward, terminated, truncated, info)
            for i in range(len(chunk)):
                next_states.append(jax.tree.map(lambda x, i=i: x[i], new))
                outputs.append({name: value[i] for name, value in out.items()})
        return next_states, outputs

    def rollout(self, episodes: Sequence[Episode]):
        """Open loop: each episode's start, then its actions. Returns per episode the reset
        (obs, state) and the T (state, outputs) after each policy step."""
        resets = [self.reset(e.spec) for e in episodes]
        states = [state for _, state in resets]
        trajectories: list[list] = [[] for _ in episodes]
        for k in range(max(e.steps for e in episodes)):
            live = [i for i, e in enumerate(episodes) if k < e.steps]
            new, outs = self.step([states[i] for i in live],
                                  [episodes[i].actions[k] for i in live])
            for i, state, out in zip(live, new, outs, strict=True):
                states[i] = state
                trajectories[i].append((state, out))
        return resets, trajectories

    def sender_action(self, state) -> int:
        return int(self._sender(state)[0])

    def meta(self, vehicles, actions):
        return jax.tree.map(np.asarray, self._meta(vehicles, np.asarray(actions, np.int32)))

    def substep(self, vehicles):
        return jax.tree.map(np.asarray, self._substep(vehicles))


def step_snapshot(state, outputs: dict) -> dict[str, np.ndarray]:
    """A JAX state and step outputs as one dict of `STEP_FIELDS`."""
    return {**tr.snapshot_jax(state), **outputs}


# ------------------------------------------------------------------------------ checks
@dataclasses.dataclass
class Divergence:
    """The first place two runs differ beyond tolerance.

    Attributes:
        spec: the episode.
        step: 0-based policy step (the step-th action), or -1 for the reset.
        substep: 0-based integration sub-step of that policy step (0 includes the
            meta-actions), or None when the vehicles agree after every sub-step and the
            difference is in the step's bookkeeping (reward, flags, observation).
        diffs: the fields out of tolerance there.
        mode: "open loop" or "one step".
    """

    spec: EpisodeSpec
    step: int
    substep: int | None
    diffs: list[tr.FieldDiff]
    mode: str
    ties: list[str] = dataclasses.field(default_factory=list)

    @property
    def at_tie(self) -> bool:
        """The reference's own outcome at the diverging sub-step is decided by rounding."""
        return bool(self.ties)

    def excused(self, episode: Episode) -> bool:
        """A divergence the parity claims allow: at a reference tie, in the episode's last
        policy step (so nothing compared later can inherit it). All such divergences seen are
        a crashed AV 1's contact with what it hit, in the step that ends the episode."""
        return self.at_tie and self.step == episode.steps - 1

    def message(self) -> str:
        where = "at the reset" if self.step < 0 else f"at policy step {self.step} (0-based)"
        if self.step >= 0:
            where += (f", sub-step {self.substep} of {sc.SUBSTEPS} (0-based)"
                      if self.substep is not None
                      else ", after all sub-steps agree (reward / flags / observation)")
        fields = "; ".join(d.describe(STEP_CONTINUOUS) for d in self.diffs)
        tie = (f"\n  at a tie of the reference: {'; '.join(self.ties)}" if self.ties else "")
        return (f"{self.mode} parity: {self.spec.name} diverges {where}: {fields}{tie}\n"
                f"  {self.spec.describe_scenario()}")


def errors_of_step(reference: dict, jax_values: dict) -> dict[str, tr.FieldDiff]:
    """Every field of one policy step (state + outputs): `translate.field_errors`."""
    return tr.field_errors(reference, jax_values, STEP_FIELDS, STEP_CONTINUOUS)


@dataclasses.dataclass
class EpisodeComparison:
    """Per policy step, the errors of the JAX run against the reference.

    Attributes:
        spec: the episode.
        reset: field errors after the reset (state fields and the observation).
        steps: per policy step, field -> `FieldDiff` (all `STEP_FIELDS`).
    """

    spec: EpisodeSpec
    reset: dict[str, tr.FieldDiff]
    steps: list[dict[str, tr.FieldDiff]]

    def first_failure(self, tolerances) -> tuple[int, list[tr.FieldDiff]] | None:
        """(policy step, fields) of the first step out of tolerance (-1: the reset), or None."""
        bad = tr.failures(self.reset, tolerances, STEP_CONTINUOUS)
        if bad:
            return -1, bad
        for k, diffs in enumerate(self.steps):
            bad = tr.failures(diffs, tolerances, STEP_CONTINUOUS)
            if bad:
                return k, bad
        return None

    def discrete_match(self) -> bool:
        """Every discrete field identical at the reset and every policy step."""
        return self.first_failure({name: math.inf for name in STEP_CONTINUOUS}) is None

    def discrete_mismatches(self) -> list[tuple[int, str, tuple[int, ...]]]:
        """Every (policy step, field, index) where a discrete field differs (-1: the reset)."""
        out = []
        for k, diffs in [(-1, self.reset)] + list(enumerate(self.steps)):
            for name, diff in diffs.items():
                if name not in STEP_CONTINUOUS and diff.error > 0:
                    out.append((k, name, diff.index))
        return out

    def max_error(self, field: str) -> float:
        return max([d[field].error for d in self.steps]
                   + ([self.reset[field].error] if field in self.reset else []))


def compare_open_loop(episode: Episode, reset, trajectory) -> EpisodeComparison:
    """Errors of a JAX open-loop rollout (`JaxRunner.rollout`'s entries) against the episode."""
    obs, state = reset
    reset_fields = tr.FIELDS + ("obs",)
    reset_errors = tr.field_errors({**episode.reset, "obs": episode.reset_obs},
                                   {**tr.snapshot_jax(state), "obs": obs}, reset_fields,
                                   tr.CONTINUOUS + ("obs",))
    steps = [errors_of_step({**after, **out}, step_snapshot(jstate, jout))
             for after, out, (jstate, jout) in zip(episode.after, episode.outputs, trajectory,
                                                   strict=True)]
    return EpisodeComparison(episode.spec, reset_errors, steps)


def compare_one_step(episode: Episode, results) -> EpisodeComparison:
    """Errors of JAX single steps from the translated reference states (`one_step_results`)."""
    steps = [errors_of_step({**after, **out}, step_snapshot(jstate, jout))
             for after, out, (jstate, jout) in zip(episode.after, episode.outputs, results,
                                                   strict=True)]
    return EpisodeComparison(episode.spec, {}, steps)


def one_step_results(runner: JaxRunner, episodes: Sequence[Episode]):
    """For every policy step of every episode: the JAX step from the translated reference
    state before it. Returns per episode a list of (state, outputs)."""
    states, actions, owner = [], [], []
    for i, episode in enumerate(episodes):
        for before, action in zip(episode.before, episode.actions, strict=True):
            states.append(runner.state(before))
            actions.append(action)
            owner.append(i)
    new, outs = runner.step(states, actions)
    results: list[list] = [[] for _ in episodes]
    for i, state, out in zip(owner, new, outs, strict=True):
        results[i].append((state, out))
    return results


# ------------------------------------------------------------------------------ locator
def _reference_before(spec: EpisodeSpec, actions: Sequence[int]) -> IntentMergeEnv:
    """A fresh reference env replayed through `actions` (the reference is deterministic)."""
    env = new_reference_env(spec)
    for action in actions:
        env.step(action)
    return env


def reference_substeps(env: IntentMergeEnv, action: int) -> list[tr.Snapshot]:
    """One policy step of a deep copy of `env`, by hand, snapshotting after each sub-step.

    Mirrors `IntentMergeEnv.step` + `AbstractEnv._simulate`: the sender's act and AV 1's
    `action_type.act` on frame 0, then `road.act()`, `road.step(dt)` every frame.
    """
    env = copy.deepcopy(env)
    sender_action = env.sender_action()
    if sender_action != A["IDLE"]:
        env.sender.act(sc.ACTIONS[sender_action])
        env.sender_fired[0] = True
    dt = 1 / env.config["simulation_frequency"]
    snaps = []
    for frame in range(sc.SUBSTEPS):
        if frame == 0:
            env.action_type.act(action)
        env.road.act()
        env.road.step(dt)
        env.steps += 1
        snaps.append(tr.snapshot_reference(env))
    return snaps


def jax_substeps(runner: JaxRunner, state, action: int) -> list[tr.Snapshot]:
    """The same policy step in the JAX simulator: `apply_meta_actions`, then `substep` x 15."""
    sender_action = runner.sender_action(state)
    vehicles = runner.meta(state.vehicles, [action, sender_action])
    snaps = []
    for _ in range(sc.SUBSTEPS):
        vehicles = runner.substep(vehicles)
        snaps.append(tr.snapshot_jax(state.replace(vehicles=vehicles)))
    return snaps


def locate(runner: JaxRunner, spec: EpisodeSpec, actions: Sequence[int], step: int, jax_state,
           tolerances, reference_env: IntentMergeEnv | None = None,
           jax_substep_fn=None) -> tuple[int | None, list[tr.FieldDiff]]:
    """The first sub-step of policy step `step` at which the vehicles differ.

    Args:
        runner: the JAX side.
        spec, actions: the episode and its actions (actions[:step] lead to the step).
        step: 0-based policy step to re-run.
        jax_state: the JAX state before that step (numpy leaves).
        tolerances: per continuous field.
        reference_env: the reference before the step (default: replayed from the spec).
        jax_substep_fn: replaces `runner.substep` (the locator's own test injects a fault).

    Returns:
        (sub-step, fields out of tolerance) of the first diverging sub-step, or (None, [])
        when the vehicles agree after all sub-steps.
    """
    env = reference_env or _reference_before(spec, actions[:step])
    ref_snaps = reference_substeps(env, actions[step])
    if jax_substep_fn is None:
        jax_snaps = jax_substeps(runner, jax_state, actions[step])
    else:
        sender_action = runner.sender_action(jax_state)
        vehicles = runner.meta(jax_state.vehicles, [actions[step], sender_action])
        jax_snaps = []
        for j in range(sc.SUBSTEPS):
            vehicles = jax_substep_fn(vehicles, j)
            jax_snaps.append(tr.snapshot_jax(jax_state.replace(vehicles=vehicles)))
    for j, (ref, got) in enumerate(zip(ref_snaps, jax_snaps, strict=True)):
        diffs = tr.field_errors(ref, got, tr.VEHICLE_FIELDS)
        bad = tr.failures(diffs, tolerances)
        if bad:
            return j, bad
    return None, []


def divergence(runner: JaxRunner, episode: Episode, comparison: EpisodeComparison, tolerances,
               jax_states_before: Sequence | None, mode: str,
               tie_margin: float | None = None) -> Divergence | None:
    """The first divergence of a comparison, located to its sub-step, with the reference's
    ties there (`reference_ties` at `tie_margin`, default `TIE_MARGIN`); None if within
    tolerance. `jax_states_before[k]` is the JAX state before policy step k (open loop: the
    JAX run's own; one step: the translated reference state)."""
    first = comparison.first_failure(tolerances)
    if first is None:
        return None
    step, diffs = first
    if step < 0:
        return Divergence(episode.spec, step, None, diffs, mode)
    substep, sub_diffs = locate(runner, episode.spec, episode.actions, step,
                                jax_states_before[step], tolerances)
    ties = ([] if substep is None else
            reference_ties(_reference_before(episode.spec, episode.actions[:step]),
                           episode.actions[step], substep,
                           TIE_MARGIN if tie_margin is None else tie_margin))
    return Divergence(episode.spec, step, substep, sub_diffs or diffs, mode, ties)


# A decision of the reference is a tie when its margin is below what the JAX run's own error
# can flip. float64: the runs differ by at most 1.9e-12 m (benchmarks/parity.json), so a
# margin of 1e-9 m can be flipped by rounding alone, a larger one cannot. float32: the runs
# differ by up to ~3e-3 m, so decisions within the float32 position tolerance are not
# resolvable in float32.
TIE_MARGIN = 1e-9  # m, float64
FLOAT32_TIE_MARGIN = FLOAT32_TOLERANCES["position"]  # m, 1e-2


def _sat_margins(a, b, dt: float) -> tuple[float, float, float, float]:
    """`_is_colliding(a, b, dt)`'s decisions as signed margins (m), highway-env's arithmetic:
    (pre-check: distance - threshold, > 0 skips the test; intersecting: max over the 8
    normals of the interval distance, > 0 is separated; will-intersect: the same with the
    sweep; translation: the gap between the two smallest swept |distance|s on non-parallel
    normals, ~0 when the translation's axis is a coin flip)."""
    from highway_env import utils

    pre = (np.linalg.norm(b.position - a.position)
           - ((a.diagonal + b.diagonal) / 2 + a.speed * dt))
    pa, pb = a.polygon(), b.polygon()
    da, db = a.velocity * dt, b.velocity * dt
    d0, d1, normals = [], [], []
    for polygon in (pa, pb):
        for p1, p2 in zip(polygon, polygon[1:], strict=False):
            normal = np.array([-p2[1] + p1[1], p2[0] - p1[0]])
            normal /= np.linalg.norm(normal)
            min_a, max_a = utils.project_polygon(pa, normal)
            min_b, max_b = utils.project_polygon(pb, normal)
            d0.append(utils.interval_distance(min_a, max_a, min_b, max_b))
            projection = normal.dot(da - db)
            min_a, max_a = (min_a + projection, max_a) if projection < 0 else (
                min_a, max_a + projection)
            d1.append(utils.interval_distance(min_a, max_a, min_b, max_b))
            normals.append(normal)
    order = np.argsort(np.abs(d1), kind="stable")
    best = normals[order[0]]
    runner_up = next((i for i in order[1:] if abs(abs(normals[i] @ best) - 1) > 1e-6), None)
    gap = math.inf if runner_up is None else abs(d1[runner_up]) - abs(d1[order[0]])
    return float(pre), float(max(d0)), float(max(d1)), float(gap)


def reference_ties(env: IntentMergeEnv, action: int, substep: int,
                   margin: float = TIE_MARGIN) -> list[str]:
    """The reference's decisions at sub-step `substep` of the coming policy step that are
    decided by rounding: closest-lane choices, and collision tests of a crashed vehicle's
    contacts (`_sat_margins`), whose margin is below `margin`. Runs on a deep copy of `env`
    (the state before the step).

    Why crashed vehicles only: an impact moves two colliding bodies by exactly their overlap,
    so a crashed vehicle is left touching what it hit, with SAT margins of 0 to 1e-15 m, for
    the rest of the policy step (measured: a tie at ~40 % of the sub-steps after a crash);
    before any crash no such contact exists, and a tie there would be a coincidence."""
    env = copy.deepcopy(env)
    sender_action = env.sender_action()
    if sender_action != A["IDLE"]:
        env.sender.act(sc.ACTIONS[sender_action])
    dt = 1 / env.config["simulation_frequency"]
    for frame in range(substep + 1):
        if frame == 0:
            env.action_type.act(action)
        env.road.act()
        if frame < substep:
            env.road.step(dt)
    for v in env.road.vehicles:  # `Road.step` up to its collision checks
        v.step(dt)
    ties = []
    vehicles = env.road.vehicles
    names = [f"vehicle {i}" for i in range(len(vehicles))] + ["the obstacle"]
    for i, a in enumerate(vehicles):
        for j, b in list(enumerate(vehicles))[i + 1:] + [(len(vehicles), env.road.objects[0])]:
            if not (a.crashed or getattr(b, "crashed", False)):
                continue
            pre, inter, will, gap = _sat_margins(a, b, dt)
            labels = [("pre-check", pre)]
            if pre <= margin:
                labels += [("intersecting", inter), ("will-intersect", will)]
                if will <= margin:
                    labels.append(("translation axis", gap))
            for label, value in labels:
                if abs(value) < margin:
                    ties.append(f"{label} test of crashed vehicle {i}'s contact with "
                                f"{names[j]} (margin {value:.2g} m)")
    network = env.road.network
    for i, v in enumerate(vehicles):
        distances = sorted(network.get_lane(index).distance_with_heading(v.position, v.heading)
                           for index in sc.LANE_INDICES)
        if distances[1] - distances[0] < margin:
            ties.append(f"closest lane of vehicle {i} (margin {distances[1] - distances[0]:.2g})")
    return ties


@dataclasses.dataclass
class ParityRun:
    """Both comparisons of a set of episodes at one dtype.

    Attributes:
        episodes: the reference episodes.
        open_loop: per episode, the JAX rollout from `reset_to` against the reference.
        one_step: per episode, JAX single steps from the translated reference states.
        open_loop_states: per episode, the JAX states before each policy step (open loop).
    """

    episodes: list[Episode]
    open_loop: list[EpisodeComparison]
    one_step: list[EpisodeComparison]
    open_loop_states: list[list]

    def divergences(self, runner: JaxRunner, tolerances, limit: int | None = None,
                    tie_margin: float | None = None) -> list[Divergence]:
        """The first `limit` (default: all) divergences, each located to its sub-step and
        checked for a reference tie there (at `tie_margin`); one-step ones first."""
        out = []
        for mode, comparisons in (("one step", self.one_step), ("open loop", self.open_loop)):
            for i, (episode, comparison) in enumerate(zip(self.episodes, comparisons,
                                                          strict=True)):
                if limit is not None and len(out) >= limit:
                    return out
                if comparison.first_failure(tolerances) is None:
                    continue
                if mode == "one step":
                    before = [runner.state(snap) for snap in episode.before]
                else:
                    before = self.open_loop_states[i]
                out.append(divergence(runner, episode, comparison, tolerances, before, mode,
                                      tie_margin))
        return out


def run_parity(runner: JaxRunner, episodes: Sequence[Episode]) -> ParityRun:
    """Open-loop rollouts and one-step checks of `episodes` in `runner`'s dtype."""
    resets, trajectories = runner.rollout(episodes)
    open_loop = [compare_open_loop(e, reset, trajectory)
                 for e, reset, trajectory in zip(episodes, resets, trajectories, strict=True)]
    states_before = [[reset[1]] + [state for state, _ in trajectory[:-1]]
                     for reset, trajectory in zip(resets, trajectories, strict=True)]
    one = one_step_results(runner, episodes)
    one_step = [compare_one_step(e, results) for e, results in zip(episodes, one, strict=True)]
    return ParityRun(list(episodes), open_loop, one_step, states_before)


def coverage(episodes: Sequence[Episode]) -> dict[str, dict[str, int]]:
    """Counts of episodes per event, per (intent, trigger) case and per plan kind."""
    def case_name(spec):
        s = spec.scenario
        return s.intent if s.trigger is None else f"{s.intent}@{s.trigger:g}"

    return {
        "events": {name: sum(name in e.events for e in episodes) for name in EVENTS},
        "cases": {f"{i}" if t is None else f"{i}@{t:g}": sum(
            case_name(e.spec) == (i if t is None else f"{i}@{t:g}") for e in episodes)
                  for i, t in sc.CASES},
        "plans": {kind: sum(e.spec.kind == kind for e in episodes) for kind in PLAN_KINDS},
    }


def missing_coverage(episodes: Sequence[Episode]) -> list[str]:
    """The events, cases and plan kinds that no episode of the set has."""
    counts = coverage(episodes)
    return [f"{group} {name}" for group, table in counts.items()
            for name, count in table.items() if count == 0]


def float64_parity(episodes: Sequence[Episode], limit: int | None = None):
    """`run_parity` in float64 and its first `limit` located divergences.

    Meant to run in the float64 child: ``call_in_float64("parity_tests.harness:float64_parity",
    episodes)``. Returns (ParityRun, [Divergence], seconds of JAX work, compile included).
    """
    import time

    start = time.perf_counter()
    runner = JaxRunner(np.float64)
    result = run_parity(runner, episodes)
    divergences = result.divergences(runner, FLOAT64_TOLERANCES, limit)
    return result, divergences, time.perf_counter() - start


def parity_failures(run: ParityRun, divergences: Sequence[Divergence], tolerances) -> list[str]:
    """What breaks the parity claims, as messages (empty: the claims hold).

    Every (mode, episode) out of `tolerances` at some policy step must have its divergence
    located in `divergences`, and every divergence must be excused (`Divergence.excused`).
    """
    episodes = {e.spec.index: e for e in run.episodes}
    located = {(d.mode, d.spec.index) for d in divergences}
    out = [d.message() for d in divergences if not d.excused(episodes[d.spec.index])]
    for mode, comparisons in (("one step", run.one_step), ("open loop", run.open_loop)):
        for c in comparisons:
            if len(c.steps) != episodes[c.spec.index].steps:
                out.append(f"{mode}: {c.spec.name} compared {len(c.steps)} policy steps of "
                           f"{episodes[c.spec.index].steps}")
            if c.first_failure(tolerances) is not None and (mode, c.spec.index) not in located:
                out.append(f"{mode}: {c.spec.name} fails but its divergence was not located")
    return out
