"""The starts the planner searches: one placement of the vehicles, in every case.

A start is where a layout's vehicles are and how fast they go (a `layout.Episode`); every case
of it (the senders' intents and triggers, `Layout.cases`) shares it, so the cases then differ
only in what the senders will do, what the receivers do not know. The same `Episode`s start
highway-env's reference (`jaxmerge.planning.replay.reference_replay`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge, initial_vehicles
from jaxmerge.layout import PAPER, Episode, Layout
from jaxmerge.state import EnvState


def jittered_starts(num_starts: int, seed: int = 0, nominal: bool = True,
                    layout: Layout = PAPER) -> list[Episode]:
    """The starts searched: the nominal one (first, with `nominal`) and `num_starts` jittered.

    Jittered start j draws every vehicle's s and speed uniformly within its own jitter
    (`Layout.draw_jitter`) from `numpy.random.default_rng([seed, j])`: on the paper's layout
    the humans' s +-5 m and speeds +-1 m/s, as training draws them, and the placements of
    `Scenario.sample(default_rng([seed, j]), intent="IDLE")`. Returned with each sender's
    first case; `case_episodes` gives each case's.
    """
    if num_starts < 0:
        raise ValueError(f"num_starts must be >= 0, got {num_starts}")
    base = layout.nominal()
    starts = [base] if nominal else []
    for j in range(num_starts):
        ds, dv = layout.draw_jitter(np.random.default_rng([seed, j]))
        starts.append(dataclasses.replace(
            base, longitudinal=tuple(float(s.s + d) for s, d in zip(layout.starts, ds,
                                                                    strict=True)),
            speeds=tuple(float(s.speed + d) for s, d in zip(layout.starts, dv, strict=True))))
    return starts


def case_episodes(layout: Layout, start: Episode, cases: Sequence[int]) -> list[Episode]:
    """Each case's episode from one start (the same placement; the case's intents and
    triggers, `cases` indexing `layout.cases`)."""
    return [dataclasses.replace(start, intents=tuple(name for name, _ in layout.cases[c]),
                                triggers=tuple(trigger for _, trigger in layout.cases[c]))
            for c in cases]


def start_states(env: MultiAgentMerge, starts: Sequence[Episode],
                 cases: Sequence[int]) -> EnvState:
    """The JAX states of every case from each start: leaves (P, C, ...), as
    `MultiAgentMerge.reset_to` makes them (one compiled call)."""
    episodes = [case_episodes(env.layout, start, cases) for start in starts]

    def field(name, dtype):
        return np.array([[getattr(e, name) for e in row] for row in episodes], dtype)

    intent = np.array([[[sc.INTENT_ID[name] for name in e.intents] for e in row]
                       for row in episodes], np.int32)
    sharing = np.array([[e.sharing for e in row] for row in episodes])
    return _start_states(env, field("lanes", np.int32), field("longitudinal", np.float64),
                         field("speeds", np.float64), intent, field("trigger_x", np.float64),
                         sharing)


@functools.partial(jax.jit, static_argnums=0)
def _start_states(env: MultiAgentMerge, lanes, longitudinal, speeds, intent, trigger_x,
                  sharing):
    def one(lanes, longitudinal, speeds, intent, trigger_x, sharing):
        vehicles = initial_vehicles(lanes, longitudinal, speeds, env.fleet)
        return env.start(vehicles, intent, trigger_x, sharing)[1]

    return jax.vmap(jax.vmap(one))(lanes, longitudinal, speeds, intent, trigger_x, sharing)
