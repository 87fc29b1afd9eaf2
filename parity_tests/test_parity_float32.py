"""The JAX simulator in float32 (the training precision) against highway-env (float64).

At every policy step of every episode, open loop and one step: continuous fields within
`harness.FLOAT32_TOLERANCES` (chosen from the measured errors; the reasons are written beside
them), discrete fields identical. As in float64, a divergence is excused only in an episode's
last policy step at a sub-step where the reference's decision is a tie, here with the float32
margin `harness.FLOAT32_TIE_MARGIN` (1e-2 m: float32 cannot resolve closer decisions). The
measured shares of episodes whose discrete fields all match are in docs/parity.md
(``python -m parity_tests.report``).
"""

from __future__ import annotations

import numpy as np
import pytest

from parity_tests import figures as fg
from parity_tests import harness as h


def check_float32(run: h.ParityRun, runner: h.JaxRunner) -> list[h.Divergence]:
    divergences = run.divergences(runner, h.FLOAT32_TOLERANCES,
                                  tie_margin=h.FLOAT32_TIE_MARGIN)
    failures = h.parity_failures(run, divergences, h.FLOAT32_TOLERANCES)
    assert not failures, "\n".join(failures[:5])
    return divergences


def test_float32_parity_fast(fast32, runner32):
    excused = check_float32(fast32, runner32)
    assert len({d.spec.index for d in excused}) <= 1, "\n".join(d.message() for d in excused)


def test_float32_errors_grow_as_rounding(fast32, runner32):
    """The open-loop position error is float32 rounding accumulating, not a drift: under
    3e-4 m per policy step (measured on the full set: at most 1.7e-4 m per step), outside
    excused divergences."""
    cut = {d.spec.index: d.step for d in fast32.divergences(
        runner32, h.FLOAT32_TOLERANCES, tie_margin=h.FLOAT32_TIE_MARGIN) if d.mode == "open loop"}
    comparisons = [h.EpisodeComparison(c.spec, c.reset, c.steps[:cut.get(c.spec.index, None)])
                   for c in fast32.open_loop]
    growth = fg.error_growth(comparisons, ["position"])["position"]["max"]
    assert np.all(np.asarray(growth) <= 3e-4 * np.arange(1, len(growth) + 1))


@pytest.mark.slow
def test_float32_parity_full(full32, runner32):
    excused = check_float32(full32, runner32)
    # Measured: 2 episodes of 210. More would mean float32 ties are no longer rare.
    assert len({d.spec.index for d in excused}) <= 5, "\n".join(d.message() for d in excused)
