"""Shared fixtures: reference episodes and JAX runs, computed once per pytest session.

The fast set (`FAST_EPISODES`, the default run and CI) is the first 28 episodes of the parity
set: four of each plan kind, every (intent, trigger) case at least twice. The full set
(`FULL_EPISODES`, ``-m slow``) is 210 episodes: every (case, plan kind) pair three times.
This process runs JAX in float32 only; the float64 runs happen in a child process
(`float64.call_in_float64`), because switching `jax_enable_x64` within a process is unsafe in
jax 0.10 (see `parity_tests/float64.py`). Each runner compiles its batched step once.
"""

from __future__ import annotations

import numpy as np
import pytest

from parity_tests import harness as h
from parity_tests.float64 import call_in_float64

FAST_EPISODES = 28
FULL_EPISODES = 210


@pytest.fixture(scope="session")
def runner32() -> h.JaxRunner:
    return h.JaxRunner(np.float32)


@pytest.fixture(scope="session")
def fast_episodes() -> list[h.Episode]:
    return [h.run_reference(spec) for spec in h.parity_set(FAST_EPISODES)]


@pytest.fixture(scope="session")
def full_episodes() -> list[h.Episode]:
    return [h.run_reference(spec) for spec in h.parity_set(FULL_EPISODES)]


@pytest.fixture(scope="session")
def fast64(fast_episodes):
    """(ParityRun, located divergences, seconds) of the fast set in float64 (child process)."""
    return call_in_float64("parity_tests.harness:float64_parity", fast_episodes)


@pytest.fixture(scope="session")
def fast32(runner32, fast_episodes) -> h.ParityRun:
    return h.run_parity(runner32, fast_episodes)


@pytest.fixture(scope="session")
def full64(full_episodes):
    """(ParityRun, located divergences, seconds) of the full set in float64 (child process)."""
    return call_in_float64("parity_tests.harness:float64_parity", full_episodes)


@pytest.fixture(scope="session")
def full32(runner32, full_episodes) -> h.ParityRun:
    return h.run_parity(runner32, full_episodes)
