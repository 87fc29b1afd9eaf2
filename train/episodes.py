"""Greedy episodes of the receivers' policies, in both simulators, counted one way.

Every final evaluation of the project plays its policies through this module, for the paper's
scenario (`layout.PAPER_SINGLE`, one receiver) and for every layout alike:

- `greedy_episode`: one episode in the JAX env (`jaxmerge.env.MultiAgentMerge`) from a start;
- `Evaluator`: every senders' case of a layout, from its nominal start and from `num_starts`
  jittered ones (the same starts for every run), R runs in one compiled call;
- `replay_greedy`: the same policies in highway-env (`jaxmerge.reference.MergeReference`), from
  the starts the `Evaluator` played (`Evaluator.start_episodes`).

A policy is `(params, obs (K, ...), avail (K, A) bool) -> (K,)` greedy actions: `obs` as the
env observes it, one row per receiver (the paper's (1, 29), a layout's (K, V, F)). In
highway-env it gets the host's arrays (`replay_greedy`'s `inputs` turns highway-env's
observation into them).

Per episode and receiver (`jaxmerge.env.count_step`, in both simulators): "return" (its rewards
summed while active: up to and including its own terminal step or the episode's end),
"length" (its active steps), "crashed" (it crashed while active), "merged" (merge success: at
its last active step it was on a highway lane, lane 0 or 1 of a-b, b-c or c-d, and had not
crashed); per episode: "vehicle_crashed" (N,) (which vehicle slots crashed while a receiver
was active: receivers 0..K-1, senders K..K+M-1, humans after them), "any_crash",
"team_return" (the receivers' returns summed) and "actions" (T, K) int8 (the receivers'
actions at each policy step, IDLE once inactive, -1 after the episode's end;
T = `MAX_EPISODE_STEPS`).

`greedy_gymnax_episode` is the in-training evaluation's episode on any gymnax-style env (the
toy envs of the tests, the intent-choice env): one scalar receiver, the env's own `step`.
"""

from __future__ import annotations

import copy
import hashlib
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import count_step, receiver_totals
from jaxmerge.layout import Episode, case_label

EVAL_SEED = 20230
IDLE = sc.ACTION_ID["IDLE"]
PER_RECEIVER = ("return", "length", "crashed", "merged")
PER_EPISODE = ("vehicle_crashed", "any_crash", "team_return", "actions")


# ------------------------------------------------------------------------------ JAX
def greedy_episode(env, policy: Callable, params, obs, state,
                   max_steps: int = sc.MAX_EPISODE_STEPS, record: bool = False,
                   senders: bool = False):
    """One greedy episode of the K receivers of `env` (a `MultiAgentMerge`) from (obs, state),
    without reset (unbatched; vmap it). Returns the module docstring's figures: (K,) per
    receiver, "vehicle_crashed" (N,), "actions" (max_steps, K), () per episode; with `record`,
    also "trajectory": the vehicles after each policy step, {"position" (max_steps, N, 2) m,
    "heading" (max_steps, N) rad, "crashed" (max_steps, N)} (frozen once no receiver is
    active, as the episode has ended for the evaluation), and "merge_step" (K,) int32, the
    policy step (1-based) at which each receiver first reached the highway (-1: never).
    With `senders`, also "sender_return" (M,): each sender's rewards summed while a receiver
    is active (`info["sender_reward"]`)."""
    k = env.num_agents

    def body(carry, _):
        obs, state, active, totals = carry
        action = jnp.where(active, policy(params, obs, env.avail_actions(state)), IDLE)
        applied = jnp.where(jnp.any(active), action, -1).astype(jnp.int8)
        obs, next_state, reward, terminated, truncated, info = env.transition(state, action)
        ongoing = jnp.any(active)
        sender_return = totals.pop("sender_return", None)
        totals, active = count_step(totals, active, next_state, reward, terminated, truncated,
                                    info)
        if senders:
            totals["sender_return"] = sender_return + jnp.where(ongoing, info["sender_reward"],
                                                                0.0)
        if not record:
            return (obs, next_state, active, totals), applied
        # Recorded episodes stop at their end (the evaluation's figures ignore what follows).
        next_state = jax.tree.map(lambda new, old: jnp.where(ongoing, new, old), next_state,
                                  state)
        v = next_state.vehicles
        return (obs, next_state, active, totals), (applied, {
            "position": v.position, "heading": v.heading, "crashed": v.crashed})

    totals = receiver_totals(k, state.vehicles.crashed.shape[0])
    if senders:
        totals["sender_return"] = jnp.zeros(state.sender_return.shape, jnp.float32)
    (_, last, _, totals), out = jax.lax.scan(
        body, (obs, state, jnp.ones((k,), bool), totals), None, length=max_steps)
    actions, trajectory = out if record else (out, None)
    result = {**totals, "any_crash": jnp.any(totals["vehicle_crashed"]),
              "team_return": jnp.sum(totals["return"]), "actions": actions}
    if trajectory is None:
        return result
    # The recorded state is frozen at the episode's end, so its merge step is the episode's.
    return {**result, "trajectory": trajectory, "merge_step": last.merge_step}


def jittered_start_keys(seed: int, count: int) -> jax.Array:
    """(count,) the keys of the evaluation's jittered starts from its `seed`, drawn apart from
    training's: split(split(split(key(seed))[1])[0], count), the draw the paper's Table 1 has
    been evaluated on since its first run."""
    _, jitter_key = jax.random.split(jax.random.key(seed))
    start_key, _ = jax.random.split(jitter_key)
    return jax.random.split(start_key, count)


class Evaluator:
    """The greedy episodes of R runs on every senders' case of a layout, in one compiled call.

    A layout's *cases* are the combinations of its senders' (intent, trigger) choices
    (`Layout.cases`: the paper's 10 on `PAPER_SINGLE` and `paper`, 20 on `two_by_two`, ...).
    Per case one episode from the nominal start and `num_starts` from jittered starts
    (`MultiAgentMerge.jittered_start` from `jittered_start_keys(seed, C * num_starts)`,
    case-major; the same starts for every run: common random numbers).

    Args:
        env: the `MultiAgentMerge` (`IntentMerge().env` for the paper's scenario).
        policy: `(params, obs (K, ...), avail (K, A)) -> (K,)` (module docstring).
        num_starts: jittered starts per case (0: the nominal starts only).
        seed: seed of the jittered starts.
        max_steps: policy steps per episode at most.
    """

    def __init__(self, env, policy: Callable, num_starts: int = 16, seed: int = EVAL_SEED,
                 max_steps: int = sc.MAX_EPISODE_STEPS):
        self.env, self.num_starts, self.seed = env, num_starts, seed
        self.cases = env.layout.cases
        self.labels = [case_label(case) for case in self.cases]
        intents, triggers = env.layout.case_arrays()
        c, n = len(self.cases), num_starts
        # Episode order: the C nominal starts, then C x n jittered ones. One batch of episodes,
        # one copy of the env's step in the compiled program; the nominal starts ignore their
        # keys (their `jitter` flag is off).
        case = np.concatenate([np.arange(c), np.repeat(np.arange(c), n)])
        jitter = jnp.asarray(np.concatenate([np.zeros(c, bool), np.ones(c * n, bool)]))
        self._jitter_keys = jittered_start_keys(seed, c * n)
        keys = jnp.concatenate([jittered_start_keys(seed, c), self._jitter_keys])
        intents, triggers = jnp.asarray(intents[case]), jnp.asarray(triggers[case])
        play = jax.vmap(lambda p, o, s: greedy_episode(env, policy, p, o, s, max_steps),
                        in_axes=(None, 0, 0))

        def one_run(params, env_params):
            count = case.shape[0]
            per_episode = jax.tree.map(lambda x: jnp.broadcast_to(x, (count, *jnp.shape(x))),
                                       env_params).replace(jitter=jitter)
            obs, states = jax.vmap(env.jittered_start)(keys, intents, triggers, per_episode)
            return play(params, obs, states)

        self._run = jax.jit(jax.vmap(one_run))
        self._compiled = None

    def compile(self, params, env_params) -> Evaluator:
        """Compile ahead of time for these shapes (arrays or `jax.ShapeDtypeStruct`s); safe to
        call from a thread while the training loop compiles in another."""
        self._compiled = self._run.lower(params, env_params).compile()
        return self

    def __call__(self, params, env_params) -> tuple[dict, dict | None]:
        """Params and env params with leaves (R, ...). Returns (nominal, jittered): {name:
        (R, C, K) per receiver, (R, C, ...) per episode} from the nominal starts, and the same
        with a (num_starts,) axis after C from the jittered ones (None if num_starts is 0)."""
        # On the default device: host copies, whatever the training's sharding was.
        params, env_params = jax.device_get((params, env_params))
        run = self._compiled if self._compiled is not None else self._run
        episodes = {k: np.asarray(v) for k, v in run(params, env_params).items()}
        c, n = len(self.cases), self.num_starts
        nominal = {k: v[:, :c] for k, v in episodes.items()}
        if n == 0:
            return nominal, None
        return nominal, {k: v[:, c:].reshape(v.shape[0], c, n, *v.shape[2:])
                         for k, v in episodes.items()}

    def jittered_keys(self, pairs) -> jax.Array:
        """(P,) the keys of the jittered starts of (case, start) `pairs` (P, 2)."""
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        return self._jitter_keys[pairs[:, 0] * self.num_starts + pairs[:, 1]]

    def start_episodes(self, sharing: bool, num_starts: int = 0) -> list[list[Episode]]:
        """Per case (C lists), the `layout.Episode`s of its nominal start and of its first
        `num_starts` jittered starts, the starts this evaluator plays (the same keys, through
        `MultiAgentMerge.start_episode`), with sharing on or off: what `replay_greedy` plays in
        highway-env."""
        if not 0 <= num_starts <= self.num_starts:
            raise ValueError(f"num_starts must be in 0..{self.num_starts}, got {num_starts}")
        out = []
        for i, case in enumerate(self.cases):
            intents = [name for name, _ in case]
            triggers = [trigger for _, trigger in case]
            out.append([self.env.layout.nominal(intents, triggers, sharing)] + [
                self.env.start_episode(self.jittered_keys((i, j))[0], intents, triggers,
                                       sharing)
                for j in range(num_starts)])
        return out


def greedy_gymnax_episode(env, apply_fn: Callable, params, obs, state, env_params, key,
                          max_steps: int, sender: bool = False) -> dict[str, jax.Array]:
    """One greedy episode of a gymnax-style env's one receiver from (obs, state), through the
    env's own `step(key, state, action, params)` (unbatched; vmap it); the in-training
    evaluation's episode.

    Returns:
        {"return": () float, "length": () int32, "crashed": () bool, "merged": () bool (the
         env's `info["episode_merged"]` where the episode ends), "actions": (max_steps,)
         int32, -1 after the episode's end}; with `sender`, also AV 2's "sender_return" ()
        float (the sum of `info["sender_reward"]`) and "sender_crashed" () bool
        (`info["av2_crashed"]` at any step of the episode).
    """

    def body(carry, step_key):
        obs, state, alive, totals = carry
        action = jnp.argmax(apply_fn(params, obs), axis=-1).astype(jnp.int32)
        next_obs, next_state, reward, terminated, truncated, info = env.step(
            step_key, state, action, env_params)
        done = terminated | truncated
        totals = dict(totals, **{
            "return": totals["return"] + jnp.where(alive, reward, 0.0),
            "length": totals["length"] + alive.astype(jnp.int32),
            "crashed": totals["crashed"] | (alive & info["crashed"]),
            "merged": totals["merged"] | (alive & done & info["episode_merged"])})
        if sender:
            totals["sender_return"] = totals["sender_return"] + jnp.where(
                alive, info["sender_reward"], 0.0)
            totals["sender_crashed"] = totals["sender_crashed"] | (alive & info["av2_crashed"])
        recorded = jnp.where(alive, action, -1)
        return (next_obs, next_state, alive & ~done, totals), recorded

    totals = {"return": jnp.zeros((), jnp.float32), "length": jnp.zeros((), jnp.int32),
              "crashed": jnp.asarray(False), "merged": jnp.asarray(False)}
    if sender:
        totals.update(sender_return=jnp.zeros((), jnp.float32), sender_crashed=jnp.asarray(False))
    (_, _, _, totals), actions = jax.lax.scan(
        body, (obs, state, jnp.asarray(True), totals), jax.random.split(key, max_steps))
    return {**totals, "actions": actions}


# ------------------------------------------------------------------------------ highway-env
def replay_greedy(env, policy: Callable, params, episodes: Sequence[Sequence[Episode]],
                  max_steps: int = sc.MAX_EPISODE_STEPS,
                  progress: Callable[[str], None] | None = None,
                  senders: bool = False) -> dict[str, Any]:
    """R runs' greedy episodes in highway-env, each from its E starts.

    Args:
        env: a `jaxmerge.reference.MergeReference` of the runs' layout (`IntentMergeEnv` for
            the paper's scenario, `MultiAgentMergeEnv` for a layout); this function resets
            and steps it.
        policy: `(one run's params, obs, avail (K, A) bool) -> (K,)` on the host: `obs` as
            `env` observes it (the paper's (29,) array, a layout's K (V, F) arrays).
        params: the runs' parameters, leaves (R, ...).
        episodes: per run, its E starts (each `Episode` with the run's sharing).
        progress: called with a line now and then (every 10 s or so) and at the end.
        senders: also count "sender_return" (R, E, M), as `greedy_episode(senders=True)`
            does (a layout's `MultiAgentMergeEnv`, whose info has "sender_rewards").

    From a placed start highway-env draws no random number, so the runs whose greedy actions
    agree up to a step have seen the same observations up to it. The runs of one start walk
    the tree of action prefixes together, depth first: at a node each distinct policy (runs
    with equal parameters share one evaluation) picks its actions on the node's observation,
    the runs are split by the joint action, and each child is one highway-env step from a
    `copy.deepcopy` of the node's env where the node has more than one child (a copy costs
    ~1 ms, a step ~20 ms). Every run gets what a run of its own would, bit for bit: the same
    observations, actions and rewards, summed in step order (tests/test_reference_episodes.py).

    Returns the module docstring's figures, (R, E, K) per receiver ("return" float64) and
    (R, E, ...) per episode, and "simulated_steps" (the highway-env steps taken).
    """
    counts = {len(run_episodes) for run_episodes in episodes}
    if len(counts) > 1:
        raise ValueError(f"every run needs the same number of episodes, got {sorted(counts)}")
    num_runs, num_episodes = len(episodes), counts.pop() if counts else 0
    k, n = env.layout.num_receivers, env.layout.num_vehicles
    shape = (num_runs, num_episodes)
    out: dict[str, Any] = {
        "return": np.zeros((*shape, k)), "length": np.zeros((*shape, k), np.int32),
        "crashed": np.zeros((*shape, k), bool), "merged": np.zeros((*shape, k), bool),
        "vehicle_crashed": np.zeros((*shape, n), bool), "any_crash": np.zeros(shape, bool),
        "team_return": np.zeros(shape), "actions": np.full((*shape, max_steps, k), -1, np.int8)}
    m = env.layout.num_senders
    if senders:
        out["sender_return"] = np.zeros((*shape, m))
    policies, policy_of_run = _distinct_policies(params, num_runs)
    # The (run, episode) pairs of each distinct start, in first-seen order.
    starts: dict[Episode, list[tuple[int, int]]] = {}
    for r, run_episodes in enumerate(episodes):
        for e, episode in enumerate(run_episodes):
            starts.setdefault(episode, []).append((r, e))
    simulated, clock, said = 0, time.perf_counter(), 0.0
    for done_starts, (episode, pairs) in enumerate(starts.items(), start=1):
        obs, _ = env.reset(options={"episode": episode})
        root = _Node(env, obs, pairs, [], {
            "return": np.zeros(k), "length": np.zeros(k, np.int32),
            "crashed": np.zeros(k, bool), "merged": np.zeros(k, bool),
            "vehicle_crashed": np.zeros(n, bool),
            **({"sender_return": np.zeros(m)} if senders else {})}, np.ones(k, bool))
        stack = [root] if max_steps > 0 else []
        while stack:
            node = stack.pop()
            avail = available_actions(node.env)
            greedy: dict[int, tuple[int, ...]] = {}
            children: dict[tuple[int, ...], list[tuple[int, int]]] = {}
            for r, e in node.pairs:
                p = policy_of_run[r]
                if p not in greedy:
                    chosen = np.asarray(policy(policies[p], node.obs, avail)).reshape(k)
                    greedy[p] = tuple(int(a) if on else IDLE
                                      for a, on in zip(chosen, node.active, strict=True))
                children.setdefault(greedy[p], []).append((r, e))
            groups = list(children.items())
            # Copies first: the last child steps the node's env itself.
            envs = [copy.deepcopy(node.env) for _ in groups[1:]] + [node.env]
            for (action, group), child_env in zip(groups, envs, strict=True):
                child, done = node.step(child_env, action)
                simulated += 1
                if done or len(child.prefix) == max_steps:
                    for r, e in group:
                        child.record(out, r, e)
                else:
                    child.pairs = group
                    stack.append(child)
        elapsed = time.perf_counter() - clock
        if progress is not None and (elapsed - said > 10 or done_starts == len(starts)):
            said = elapsed
            progress(f"highway-env replay: start {done_starts}/{len(starts)} done ({simulated} "
                     f"steps, {simulated / max(elapsed, 1e-9):.0f} steps/s)")
    out["simulated_steps"] = simulated
    return out


class _Node:
    """A node of `replay_greedy`'s tree: the env after an action prefix (its own: nothing else
    steps it), its observation, the (run, episode) pairs on it, and the prefix's figures."""

    def __init__(self, env, obs, pairs, prefix, totals, active):
        self.env, self.obs, self.pairs, self.prefix = env, obs, pairs, prefix
        self.totals, self.active = totals, active

    def step(self, env, action: tuple[int, ...]) -> tuple[_Node, bool]:
        """The child node after one highway-env step of `env` (this node's env or a copy), and
        whether the episode has ended; counted as `jaxmerge.env.count_step` counts."""
        # IntentMergeEnv takes the one receiver's action, MultiAgentMergeEnv a tuple of K.
        obs, reward, terminated, truncated, info = env.step(
            action[0] if len(action) == 1 else action)
        receivers = env.controlled_vehicles
        rewards = np.asarray(info.get("agents_rewards", (reward,)), np.float64)
        crashed = np.array([bool(v.crashed) for v in receivers])
        on_highway = np.isin([sc.LANE_ID[v.lane_index] for v in receivers],
                             sc.HIGHWAY_LANE_IDS)
        agent_terminal = np.array([env._agent_is_terminal(v) for v in receivers])
        active, t = self.active, self.totals
        totals = {
            "return": t["return"] + np.where(active, rewards, 0.0),
            "length": t["length"] + active,
            "crashed": t["crashed"] | (active & crashed),
            "merged": np.where(active, on_highway & ~crashed, t["merged"]),
            "vehicle_crashed": t["vehicle_crashed"] | np.array(
                [bool(v.crashed) for v in env.road.vehicles])}
        if "sender_return" in t:  # while a receiver is active, as `greedy_episode` counts
            totals["sender_return"] = t["sender_return"] + np.any(active) * np.asarray(
                info["sender_rewards"], np.float64)
        done = bool(terminated or truncated)
        still = active & ~(agent_terminal | done)
        return _Node(env, obs, None, self.prefix + [action], totals, still), done

    def record(self, out: dict, r: int, e: int) -> None:
        """Write this (final) node's figures as run r's episode e."""
        for key, value in self.totals.items():
            out[key][r, e] = value
        out["any_crash"][r, e] = bool(np.any(self.totals["vehicle_crashed"]))
        out["team_return"][r, e] = float(np.sum(self.totals["return"]))
        out["actions"][r, e, :len(self.prefix)] = self.prefix


def available_actions(env) -> np.ndarray:
    """(K, A) bool: each receiver's available meta-actions in highway-env
    (`DiscreteMetaAction.get_available_actions`)."""
    types = getattr(env.action_type, "agents_action_types", [env.action_type])
    mask = np.zeros((len(types), len(sc.ACTIONS)), bool)
    for k, action_type in enumerate(types):
        mask[k, list(action_type.get_available_actions())] = True
    return mask


def _distinct_policies(params, num_runs: int) -> tuple[list[Any], list[int]]:
    """(the distinct runs' parameters (host arrays), each run's index into them): runs whose
    parameters are equal bit for bit (same shapes, dtypes and bytes) share one entry."""
    params = jax.device_get(params)
    index: dict[bytes, int] = {}
    policies: list[Any] = []
    policy_of_run = []
    for r in range(num_runs):
        run_params = jax.tree.map(lambda x, r=r: np.asarray(x[r]), params)
        digest = hashlib.blake2b(digest_size=32)
        for path, leaf in jax.tree_util.tree_flatten_with_path(run_params)[0]:
            digest.update(f"{jax.tree_util.keystr(path)}{leaf.dtype}{leaf.shape}".encode())
            digest.update(np.ascontiguousarray(leaf).tobytes())
        key = digest.digest()
        if key not in index:
            index[key] = len(policies)
            policies.append(run_params)
        policy_of_run.append(index[key])
    return policies, policy_of_run
