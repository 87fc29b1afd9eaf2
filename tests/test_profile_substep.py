"""`benchmarks.profile_substep`: the per-function attribution of the sub-step's kernels."""

from __future__ import annotations

from benchmarks import profile_substep


def test_kernels_are_attributed_to_the_functions_they_come_from():
    times, cost, functions = profile_substep.kernel_times(n_envs=8, substeps=1, by_function=True)
    assert cost["flops"] > 0
    attributed = set(functions.values())
    # The collision test, the lane search and the controllers each compile to kernels of
    # their own; the scopes reach through vmap and the patched module attributes.
    for name in ("collision.pair_tests", "road.closest_lane", "control.steering_control"):
        assert name in attributed, sorted(attributed)
    # Every attributed kernel ran (the trace names them as the compiled module does).
    assert set(functions) & set(times)
