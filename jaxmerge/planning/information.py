"""Information sets: which of a start's cases a receiver that plans can tell apart, when.

A start's cases (the senders' intents and triggers, `Layout.cases`) are one simulation each.
Two cases are *indistinguishable* at policy step t when the receivers' observations agreed at
every step up to t: a policy must then act alike in both at t. Before a sender acts on its
intent every case of a start is the same simulation, bit for bit (the senders are driven by
their trigger rule, not by the receivers), so which cases are indistinguishable at step t does
not depend on the receivers' actions: it is read once from a probe episode
(`information_partition`), and the search (`jaxmerge.planning.search`) checks it on every
node. The partition over time is a tree (`Schedule`): each set of indistinguishable cases (a
*group*) splits into smaller ones as the senders act.

Levels: "case" (each case known: every case alone), "intent" (the senders' intents observed,
as sharing gives them; a trigger shows only once its sender acts), "none" (nothing shared).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.state import EnvState

LEVELS = ("case", "intent", "none")


def information_partition(env: MultiAgentMerge, states: EnvState, level: str,
                          horizon: int = sc.MAX_EPISODE_STEPS) -> np.ndarray:
    """(horizon, C) int: at each policy step, each case's group, named by its first case.

    Cases c and c' share a group at step t when the receivers' observations of them agreed at
    every step before t (and at the start), under the level's observation: with the senders'
    intents ("intent"), without them ("none"); every case alone ("case"). The receivers'
    observations are read together (one planner drives them all: what any of them has seen,
    it knows). Read from one probe episode of the given start states (leaves (C, ...), one
    start) in which every receiver holds on the ramp (SLOWER); the search checks on every
    node that it holds for other actions too.
    """
    if level not in LEVELS:
        raise ValueError(f"unknown information level {level!r}; allowed: {', '.join(LEVELS)}")
    num_cases = states.step_count.shape[0]
    if level == "case":
        return np.tile(np.arange(num_cases), (horizon, 1))
    states = states.replace(sharing=jnp.full((num_cases,), level == "intent"))
    hold = jnp.full((horizon - 1, num_cases, env.num_agents), sc.ACTION_ID["SLOWER"],
                    jnp.int32)
    observations = np.asarray(_probe(env, states, hold))  # (horizon, C, obs size)
    partition = np.zeros((horizon, num_cases), np.int64)
    history = np.zeros((num_cases, 0), np.float32)
    for t in range(horizon):
        history = np.concatenate([history, observations[t]], axis=1)
        for c in range(num_cases):
            partition[t, c] = next(k for k in range(num_cases)
                                   if np.array_equal(history[k], history[c]))
    return partition


@functools.partial(jax.jit, static_argnums=0)
def _probe(env: MultiAgentMerge, states: EnvState, actions):
    """(T + 1, C, obs size) the receivers' observations, flattened, from `states` (C,) under
    `actions` (T, C, K)."""

    def observe(states):
        return jax.vmap(env.observe)(states).reshape(actions.shape[1], -1)

    def step(states, action):
        states = jax.vmap(env.transition)(states, action)[1]
        return states, observe(states)

    _, observations = jax.lax.scan(step, states, actions)
    return jnp.concatenate([observe(states)[None], observations])


@dataclasses.dataclass(frozen=True)
class Group:
    """A set of cases that are indistinguishable over the policy steps [start, end).

    Attributes:
        cases: the cases (indices into the search's case list), in increasing order.
        start, end: policy steps; the group acts at steps start .. end - 1.
        event: the index of the split event at `start` (`Schedule.event_steps`).
        children: indices of the groups it splits into at `end` (none when end = horizon).
    """

    cases: tuple[int, ...]
    start: int
    end: int
    event: int
    children: tuple[int, ...]


@dataclasses.dataclass(frozen=True)
class Schedule:
    """The information tree of a partition (`information_partition`), as the search reads it.

    Attributes:
        partition: (horizon, C) each case's group (its first case) at each step.
        event_steps: the steps at which the partition changes; step 0 is always one (the
            start, a virtual group of every case with one node, splits into step 0's groups).
        groups: the tree's groups; their `event` indexes `event_steps`.
    """

    partition: np.ndarray
    event_steps: tuple[int, ...]
    groups: tuple[Group, ...]

    @classmethod
    def from_partition(cls, partition: np.ndarray) -> Schedule:
        partition = np.asarray(partition)
        horizon, num_cases = partition.shape
        for t in range(1, horizon):  # information sets only refine
            for c in range(num_cases):
                if not np.all(partition[t - 1, partition[t] == partition[t, c]]
                              == partition[t - 1, c]):
                    raise ValueError(f"the partition merges groups at step {t}")
        events = [0] + [t for t in range(1, horizon)
                        if not np.array_equal(partition[t], partition[t - 1])]
        groups: list[Group] = []
        open_groups: dict[tuple[int, ...], int] = {}
        for t in range(horizon + 1):
            current = ({} if t == horizon else
                       {tuple(np.flatnonzero(partition[t] == rep)): None
                        for rep in np.unique(partition[t])})
            for members, index in list(open_groups.items()):
                if members not in current:  # it ends here: split (or the horizon)
                    children = tuple(k for k in range(num_cases)
                                     if t < horizon and partition[t, k] == k
                                     and set(np.flatnonzero(partition[t] == k)) <= set(members))
                    groups[index] = dataclasses.replace(groups[index], end=t,
                                                        children=children)
                    del open_groups[members]
            for members in current:
                if members not in open_groups:
                    open_groups[members] = len(groups)
                    groups.append(Group(cases=members, start=t, end=horizon,
                                        event=events.index(t), children=()))
        # children were recorded by their first case; turn them into group indices
        by_start_and_first = {(g.start, g.cases[0]): i for i, g in enumerate(groups)}
        groups = [dataclasses.replace(g, children=tuple(by_start_and_first[(g.end, k)]
                                                        for k in g.children))
                  for g in groups]
        return cls(partition=partition, event_steps=tuple(events), groups=tuple(groups))

    @property
    def roots(self) -> tuple[int, ...]:
        """The groups of step 0."""
        return tuple(i for i, g in enumerate(self.groups) if g.start == 0)

    def start_event(self) -> np.ndarray:
        """(horizon, C) the event index at which each case's group of step t began."""
        horizon, num_cases = self.partition.shape
        table = np.zeros((horizon, num_cases), np.int32)
        for g in self.groups:
            table[g.start:g.end, list(g.cases)] = g.event
        return table
