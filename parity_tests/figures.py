"""Figures of a parity run: error growth, largest errors, discrete mismatches.

Used by the tests (to assert) and by `report` (to write them down). Errors are absolute, in
each field's unit (`translate.UNITS`; reward fields in reward units, the observation
normalised); a field's error at a policy step is its largest over vehicles and components.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from parity_tests import harness as h


@dataclasses.dataclass(frozen=True)
class Mismatch:
    """One discrete field differing at one policy step of one episode.

    Attributes:
        episode: the episode's index in the parity set.
        step: 0-based policy step (-1: the reset).
        field: the field; index: where (index[0] is the vehicle slot for vehicle fields).
        reference, jax: the two values.
    """

    episode: int
    step: int
    field: str
    index: tuple[int, ...]
    reference: float
    jax: float

    def describe(self) -> str:
        return (f"episode {self.episode}, policy step {self.step}: {self.field} "
                f"{list(self.index)} reference {self.reference} jax {self.jax}")


def mismatches(run: h.ParityRun, mode: str = "open loop") -> list[Mismatch]:
    """Every discrete mismatch of a run (`mode` "open loop" or "one step")."""
    comparisons = run.open_loop if mode == "open loop" else run.one_step
    out = []
    for episode, comparison in zip(run.episodes, comparisons, strict=True):
        for step, field, index in comparison.discrete_mismatches():
            diff = (comparison.reset if step < 0 else comparison.steps[step])[field]
            out.append(Mismatch(episode.spec.index, step, field, index, diff.reference,
                                diff.jax))
    return out


def max_errors(comparisons: Sequence[h.EpisodeComparison],
               fields: Sequence[str] = h.STEP_CONTINUOUS) -> dict[str, float]:
    """Per continuous field, the largest error over all episodes and policy steps."""
    return {name: max(c.max_error(name) for c in comparisons) for name in fields}


def error_growth(comparisons: Sequence[h.EpisodeComparison], fields: Sequence[str],
                 ) -> dict[str, dict[str, list[float]]]:
    """Per field, per policy step k (list index k, 0-based), the median and the max of the
    error over the episodes that reach step k, and how many do ("episodes")."""
    steps = max(len(c.steps) for c in comparisons)
    out: dict[str, dict[str, list[float]]] = {}
    for name in fields:
        median, maximum, count = [], [], []
        for k in range(steps):
            errors = [c.steps[k][name].error for c in comparisons if k < len(c.steps)]
            median.append(float(np.median(errors)))
            maximum.append(float(np.max(errors)))
            count.append(len(errors))
        out[name] = {"median": median, "max": maximum, "episodes": count}
    return out


def all_discrete_match(run: h.ParityRun, mode: str = "open loop") -> list[bool]:
    """Per episode: every discrete field matches at every policy step (and the reset)."""
    bad = {m.episode for m in mismatches(run, mode)}
    return [e.spec.index not in bad for e in run.episodes]


def max_errors_before(run: h.ParityRun, divergences: Sequence[h.Divergence],
                      fields: Sequence[str] = h.STEP_CONTINUOUS) -> dict[str, dict[str, float]]:
    """Per mode and field, the largest error over every policy step except those from an
    excused divergence on (its step, the episode's last): what holds everywhere else."""
    cut = {(d.mode, d.spec.index): d.step for d in divergences}
    out = {}
    for mode, comparisons in (("open_loop", run.open_loop), ("one_step", run.one_step)):
        label = mode.replace("_", " ")
        out[mode] = {name: max(
            d[name].error for c in comparisons
            for d in c.steps[:cut.get((label, c.spec.index), len(c.steps))]) for name in fields}
    return out
