"""Where one vmapped sub-step's time goes: XLA's kernels, slowest first.

Traces a few sub-steps with `jax.profiler` and sums, per compiled kernel (XLA fusion), the
time the trace records; also prints the operation counts of XLA's cost analysis. This is the
profile the sub-step's design was made from (see `jaxmerge/fusion.py`, `jaxmerge/traffic.py`):
a kernel far slower than its share of the operations is usually a concatenation XLA evaluates
element by element, or a value recomputed in many consumers.

    python -m benchmarks.profile_substep                 # 4096 envs, the 25 slowest kernels
    python -m benchmarks.profile_substep --n-envs 1024 --top 40
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import tempfile
from pathlib import Path

import jax

import jaxmerge
from jaxmerge import dynamics


def kernel_times(n_envs: int, substeps: int) -> tuple[dict[str, float], dict]:
    """(ms per sub-step for each traced event name, XLA's cost analysis of the sub-step)."""
    env = jaxmerge.IntentMerge()
    _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.key(0), n_envs), env.default_params)
    substep = jax.jit(jax.vmap(dynamics.substep))
    vehicles = jax.block_until_ready(substep(state.vehicles))  # compile and warm up
    cost = substep.lower(vehicles).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            for _ in range(substeps):
                vehicles = substep(vehicles)
            jax.block_until_ready(vehicles)
        trace, = Path(trace_dir).rglob("*.trace.json.gz")
        events = json.load(gzip.open(trace))["traceEvents"]
    total = collections.Counter()
    for event in events:
        if event.get("ph") == "X" and "dur" in event:
            total[event["name"]] += event["dur"]  # microseconds
    return {name: us / 1e3 / substeps for name, us in total.items()}, cost


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-envs", type=int, default=4096)
    parser.add_argument("--substeps", type=int, default=5, help="traced sub-steps")
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args(argv)
    if args.n_envs < 1 or args.substeps < 1:
        parser.error("--n-envs and --substeps must be >= 1")
    times, cost = kernel_times(args.n_envs, args.substeps)
    vehicles = args.n_envs * jaxmerge.scenario.NUM_VEHICLES
    print(f"XLA cost analysis per vehicle and sub-step: {cost['flops'] / vehicles:,.0f} "
          f"operations, {cost.get('transcendentals', 0.0) / vehicles:.1f} transcendentals")
    # Host-side events (Python frames, the executor's own spans) are listed too: the kernels
    # are the names without '$' that are not executor bookkeeping.
    kernels = {name: ms for name, ms in times.items()
               if not name.startswith("$") and "Executable" not in name
               and not name.startswith(("ThunkExecutor", "PjitFunction"))}
    print(f"kernels: {len(kernels)}, {sum(kernels.values()):.2f} ms per sub-step "
          f"at {args.n_envs} envs; the slowest:")
    for name, ms in sorted(kernels.items(), key=lambda item: -item[1])[:args.top]:
        print(f"  {ms:8.3f} ms  {name}")


if __name__ == "__main__":
    main()
