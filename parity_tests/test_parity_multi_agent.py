"""`MultiAgentMerge` against highway-env's multi-agent reference, whole episodes in float64.

Default run: two episodes each of `two_by_two` and `dense` (random and scripted receivers,
seeds the code was not written on) and the paper layout's bitwise equality with
`IntentMerge`, all in one float64 child process (its time is mostly compilation, one per
layout). ``-m slow``: 100 episodes of every shipped layout. Tolerance: 1e-6 on every
continuous field (positions m, headings rad, speeds m/s, observations, rewards), exact on the
discrete ones (lanes, crash flags, available actions, termination flags). The measured errors
over the slow set are at most 4.3e-12 m on positions and 1.2e-13 on rewards
(docs/layouts.md): 1e-6 leaves six orders of margin and still catches any divergence of a
discrete event (a lane, a crash), which moves a position by metres.
"""

from __future__ import annotations

import pytest

from jaxmerge.layout import LAYOUTS
from parity_tests import multi_agent as ma

TOLERANCE = 1e-6
FAST = {"two_by_two": 2, "dense": 2}
FAST_SEED = 731_000
SLOW_EPISODES = 100
SLOW_SEED = 912_000


def _failures(name: str, errors, summaries, seed: int) -> list[str]:
    failures = []
    for i, (error, summary) in enumerate(zip(errors, summaries, strict=True)):
        where = f"{name} episode {i} (seed {seed + i}, {summary})"
        failures += [f"{where}: {field} off by {error[field]:.3g}" for field in ma.CONTINUOUS
                     if not error[field] <= TOLERANCE]
        failures += [f"{where}: {field} differs in {error[field]} entries"
                     for field in ma.DISCRETE if error[field] != 0]
    return failures


@pytest.fixture(scope="module")
def fast():
    return ma.parity_many(FAST, FAST_SEED, equality=(8, 4242))


@pytest.mark.parametrize("name", list(FAST))
def test_layout_parity_fast(fast, name):
    assert not _failures(name, fast["errors"][name], fast["summaries"][name], FAST_SEED)


def test_paper_layout_reproduces_intent_merge_bitwise(fast):
    """On `PAPER`, the multi-agent env's float64 episodes are `IntentMerge`'s, bit for bit
    (same reset keys, same random actions): the generalised sub-step changes nothing."""
    equal = dict(fast["equality"])
    assert equal.pop("dtype") == "float64"
    assert all(equal.values()), {k: v for k, v in equal.items() if not v}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(LAYOUTS))
def test_layout_parity_full(name):
    errors, summaries = ma.parity(name, SLOW_EPISODES, SLOW_SEED)
    assert not _failures(name, errors, summaries, SLOW_SEED)
    # The set exercises crashes and merges, not only quiet episodes.
    assert any(s["crashes"] for s in summaries) and any(s["merged"] for s in summaries)
