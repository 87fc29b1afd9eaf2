"""The JAX simulator in float32 (the training precision) against highway-env (float64).

Continuous fields: within `harness.FLOAT32_TOLERANCES` (chosen from the measured errors; the
reasons are written beside them) at every policy step, open loop and one step. Discrete fields:
identical at every step of every episode, except AV 1's lane id at an exact lane boundary
(`figures.is_lane_boundary_tie`: x = 150.000 m, where the ramp meets the sine lane, which
float32 and float64 round to opposite sides; nothing reads that lane id, and one sub-step later
both agree). The share of episodes with every discrete field matching, ties counted as
mismatches, is measured by ``python -m parity_tests.report`` and written to
benchmarks/RESULTS.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from parity_tests import figures as fg
from parity_tests import harness as h


def first_continuous_failure(run: h.ParityRun):
    """(mode, episode index in the run, policy step, fields) of the first continuous field
    out of the float32 tolerances, or None."""
    for mode, comparisons in (("one step", run.one_step), ("open loop", run.open_loop)):
        for i, comparison in enumerate(comparisons):
            for k, diffs in [(-1, comparison.reset)] + list(enumerate(comparison.steps)):
                bad = [d for name, d in diffs.items() if name in h.STEP_CONTINUOUS
                       and not d.error <= h.FLOAT32_TOLERANCES[name]]
                if bad:
                    return mode, i, k, bad
    return None


def check_float32(run: h.ParityRun, runner: h.JaxRunner) -> None:
    failure = first_continuous_failure(run)
    if failure is not None:
        mode, i, k, bad = failure
        episode = run.episodes[i]
        substep, sub_diffs = (None, [])
        if k >= 0:
            before = (run.open_loop_states[i][k] if mode == "open loop"
                      else runner.state(episode.before[k]))
            substep, sub_diffs = h.locate(runner, episode.spec, episode.actions, k, before,
                                          h.FLOAT32_TOLERANCES)
        d = h.Divergence(episode.spec, k, substep, sub_diffs or bad, mode)
        pytest.fail(d.message())
    real = [m for m in fg.mismatches(run, "open loop") + fg.mismatches(run, "one step")
            if not m.tie]
    assert not real, "\n".join(m.describe() for m in real[:10])
    assert all(fg.all_discrete_match(run, "open loop", allow_ties=True))


def test_float32_parity_fast(fast32, runner32):
    check_float32(fast32, runner32)


def test_float32_errors_grow_as_rounding(fast32):
    """The open-loop position error is float32 rounding accumulating, not a drift: under
    2e-4 m per policy step (measured at most 1.5e-4 m per step)."""
    growth = fg.error_growth(fast32.open_loop, ["position"])["position"]["max"]
    assert np.all(np.asarray(growth) <= 2e-4 * np.arange(1, len(growth) + 1))


@pytest.mark.slow
def test_float32_parity_full(full32, runner32):
    check_float32(full32, runner32)
