"""scripts/jittered_crash_bound.py: crash shares with the planner's unsolved starts left out."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

spec = importlib.util.spec_from_file_location("jittered_crash_bound",
                                              "scripts/jittered_crash_bound.py")
bound = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bound)


def test_crashes_on_unsolved_starts_are_left_out_of_the_second_share():
    # 2 runs (sharing, no sharing) x 2 cases x 4 starts x 2 receivers.
    crashed = np.zeros((2, 2, 4, 2), bool)
    crashed[0, 0, 1, 0] = True  # with sharing, receiver 1, on (case 0, start 1): unsolved
    crashed[0, 1, 3, 1] = True  # with sharing, receiver 2, on (case 1, start 3): solved
    crashed[1, 0, 1, 0] = True  # without sharing, on the unsolved start
    runs = [{"sharing": True}, {"sharing": False}]
    pairs = np.argwhere(crashed.any(axis=(0, 3)))
    solved = np.array([(c, s) != (0, 1) for c, s in pairs])
    out = bound.crash_bound(crashed, runs, pairs, solved)
    assert out["sharing"]["receiver_crash_pct"] == pytest.approx([100 / 8, 100 / 8])
    assert out["sharing"]["receiver_crash_pct_solved_starts"] == pytest.approx([0, 100 / 7])
    assert out["no sharing"]["receiver_crash_pct_solved_starts"] == pytest.approx([0, 0])
    assert out["sharing"]["episodes"] == 8 and out["sharing"]["episodes_on_solved_starts"] == 7
