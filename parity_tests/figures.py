"""Figures of a parity run: error growth, largest errors, discrete mismatches and their kinds.

Used by the tests (to assert) and by `report` (to write them down). Errors are absolute, in
each field's unit (`translate.UNITS`; reward fields in reward units, the observation
normalised); a field's error at a policy step is its largest over vehicles and components.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from jaxmerge import road
from jaxmerge import scenario as sc
from parity_tests import harness as h

# A lane-boundary tie: a vehicle's x this close (m) to where one lane ends and the next begins.
# float32 rounds x = 150 m to within one ulp (1.5e-5 m) plus the run's accumulated error
# (< 1e-3 m measured, see FLOAT32_TOLERANCES), so 1e-2 m bounds every tie float32 can flip.
TIE_WINDOW = 1e-2  # m
LANE_END_X = road.LANE_X0 + road.LANE_LENGTH  # (9,) m


@dataclasses.dataclass(frozen=True)
class Mismatch:
    """One discrete field differing at one policy step of one episode.

    Attributes:
        episode: the episode's index in the parity set.
        step: 0-based policy step (-1: the reset).
        field: the field; index: where (index[0] is the vehicle slot for vehicle fields).
        reference, jax: the two values.
        tie: it is a lane-boundary tie (see `is_lane_boundary_tie`).
    """

    episode: int
    step: int
    field: str
    index: tuple[int, ...]
    reference: float
    jax: float
    tie: bool

    def describe(self) -> str:
        kind = " (lane-boundary tie)" if self.tie else ""
        return (f"episode {self.episode}, policy step {self.step}: {self.field} "
                f"{list(self.index)} reference {self.reference} jax {self.jax}{kind}")


def is_lane_boundary_tie(episode: h.Episode, comparison: h.EpisodeComparison, step: int,
                         field: str, index: tuple[int, ...]) -> bool:
    """A `lane` mismatch where the vehicle sits on the boundary between two consecutive lanes.

    `get_closest_lane_index` gives both lanes distance 0 at the exact boundary x (the first
    lane's end, the next lane's start), so which one wins depends on the last bit of x. It is
    a tie when: the field is `lane`; the two lane ids are consecutive (one is the other's
    `NEXT_LANE`); the reference x is within TIE_WINDOW of the first lane's end; no other
    discrete field differs at this step; and nothing discrete differs at the next step.
    """
    if field != "lane" or step < 0:
        return False
    slot = index[0]
    ref_lane = int(episode.after[step]["lane"][slot])
    jax_lane = int(comparison.steps[step]["lane"].jax) if comparison.steps[step][
        "lane"].index == index else None
    if jax_lane is None:
        return False
    first, second = sorted((ref_lane, jax_lane), key=lambda lane: road.LANE_X0[lane])
    if road.NEXT_LANE[first] != second:
        return False
    x = episode.after[step]["position"][slot, 0]
    if abs(x - LANE_END_X[first]) > TIE_WINDOW:
        return False
    diffs = comparison.steps[step]
    others = [name for name, diff in diffs.items()
              if name not in h.STEP_CONTINUOUS and diff.error > 0 and name != "lane"]
    if others or diffs["lane"].error != 1:
        return False
    if step + 1 < len(comparison.steps):
        following = comparison.steps[step + 1]
        if any(diff.error > 0 for name, diff in following.items()
               if name not in h.STEP_CONTINUOUS):
            return False
    return True


def mismatches(run: h.ParityRun, mode: str = "open loop") -> list[Mismatch]:
    """Every discrete mismatch of a run (`mode` "open loop" or "one step")."""
    comparisons = run.open_loop if mode == "open loop" else run.one_step
    out = []
    for episode, comparison in zip(run.episodes, comparisons, strict=True):
        for step, field, index in comparison.discrete_mismatches():
            diffs = comparison.reset if step < 0 else comparison.steps[step]
            diff = diffs[field]
            out.append(Mismatch(episode.spec.index, step, field, index, diff.reference, diff.jax,
                                is_lane_boundary_tie(episode, comparison, step, field, index)))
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


def all_discrete_match(run: h.ParityRun, mode: str = "open loop",
                       allow_ties: bool = False) -> list[bool]:
    """Per episode: every discrete field matches at every policy step (ties allowed or not)."""
    bad = {m.episode for m in mismatches(run, mode) if not (allow_ties and m.tie)}
    return [e.spec.index not in bad for e in run.episodes]


def describe_lane(lane: int) -> str:
    frm, to, i = sc.LANE_INDICES[lane]
    return f"{frm}-{to} {i}"
