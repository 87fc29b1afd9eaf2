"""Where one vmapped sub-step's time goes: XLA's kernels, slowest first.

Traces a few sub-steps with `jax.profiler` and sums, per compiled kernel (XLA fusion), the
time the trace records; also prints the operation counts of XLA's cost analysis. This is the
profile the sub-step's design was made from (see `jaxmerge/fusion.py`, `jaxmerge/traffic.py`):
a kernel far slower than its share of the operations is usually a concatenation XLA evaluates
element by element, or a value recomputed in many consumers.

    python -m benchmarks.profile_substep                 # 4096 envs, the 25 slowest kernels
    python -m benchmarks.profile_substep --n-envs 1024 --top 40
    python -m benchmarks.profile_substep --by-function   # time per jaxmerge function

With `--by-function`, each kernel's time is given to the jaxmerge function that most of its
operations come from (functions of `collision`, `control`, `kinematics`, `road` and `traffic`
traced under `jax.named_scope`s; "decide / other" for the code of `dynamics` itself).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import functools
import gzip
import json
import re
import tempfile
from pathlib import Path
from unittest import mock

import jax

import jaxmerge
from jaxmerge import collision, control, dynamics, kinematics, road, traffic

SCOPED_MODULES = (collision, control, kinematics, road, traffic)
OTHER = "decide / other"


def scoped(owner, name: str):
    """owner.name (owner: a module or a class) traced under a named scope "owner.name"."""
    function = getattr(owner, name)
    scope = f"{owner.__name__.rsplit('.', 1)[-1]}.{name}"

    @functools.wraps(function)
    def wrapped(*args, **kwargs):
        with jax.named_scope(scope):
            return function(*args, **kwargs)
    return wrapped


def function_scopes():
    """A context in which the public functions of SCOPED_MODULES trace under named scopes."""
    stack = contextlib.ExitStack()
    for module in SCOPED_MODULES:
        for name, value in vars(module).items():
            if (callable(value) and not name.startswith("_") and not isinstance(value, type)
                    and getattr(value, "__module__", None) == module.__name__):
                stack.enter_context(mock.patch.object(module, name, scoped(module, name)))
    return stack


def kernel_functions(hlo_text: str) -> dict[str, str]:
    """For each kernel (fusion instruction) of a compiled module's text, the scope ("module.
    function") that most of its operations were traced under, the outermost one."""
    scopes_of = {}
    computation = None
    for line in hlo_text.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            computation = line.split()[0].lstrip("%")
            scopes_of[computation] = collections.Counter()
            continue
        found = re.search(r'op_name="([^"]*)"', line)
        if found and computation:
            names = [part for part in re.split(r"[/()]", found.group(1)) if "." in part
                     and part.split(".")[0] in {m.__name__.rsplit(".", 1)[-1]
                                                for m in SCOPED_MODULES}]
            scopes_of[computation][names[0] if names else OTHER] += 1
    kernels = {}
    for line in hlo_text.splitlines():
        found = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = .* calls=%([\w.\-]+)", line)
        if found and scopes_of.get(found.group(2)):
            kernels[found.group(1)] = scopes_of[found.group(2)].most_common(1)[0][0]
    return kernels


def kernel_times(n_envs: int, substeps: int,
                 by_function: bool = False) -> tuple[dict[str, float], dict, dict[str, str]]:
    """(ms per sub-step for each traced event name, XLA's cost analysis of the sub-step, and
    with by_function the scope of each kernel (`kernel_functions`), else {})."""
    env = jaxmerge.IntentMerge()
    _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.key(0), n_envs), env.default_params)
    with function_scopes() if by_function else contextlib.nullcontext():
        substep = jax.jit(jax.vmap(dynamics.substep))
        compiled = substep.lower(state.vehicles).compile()
    vehicles = jax.block_until_ready(compiled(state.vehicles))  # warm up
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    functions = kernel_functions(compiled.as_text()) if by_function else {}
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            for _ in range(substeps):
                vehicles = compiled(vehicles)
            jax.block_until_ready(vehicles)
        trace, = Path(trace_dir).rglob("*.trace.json.gz")
        events = json.load(gzip.open(trace))["traceEvents"]
    total = collections.Counter()
    for event in events:
        if event.get("ph") == "X" and "dur" in event:
            total[event["name"]] += event["dur"]  # microseconds
    return {name: us / 1e3 / substeps for name, us in total.items()}, cost, functions


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-envs", type=int, default=4096)
    parser.add_argument("--substeps", type=int, default=5, help="traced sub-steps")
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--by-function", action="store_true",
                        help="sum the kernels' time per jaxmerge function")
    args = parser.parse_args(argv)
    if args.n_envs < 1 or args.substeps < 1:
        parser.error("--n-envs and --substeps must be >= 1")
    times, cost, functions = kernel_times(args.n_envs, args.substeps, args.by_function)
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
    if args.by_function:
        per_function = collections.Counter()
        for name, ms in kernels.items():
            per_function[functions.get(name, OTHER)] += ms
        for name, ms in per_function.most_common():
            print(f"  {ms:8.3f} ms  {name}")
        return
    for name, ms in sorted(kernels.items(), key=lambda item: -item[1])[:args.top]:
        print(f"  {ms:8.3f} ms  {name}")


if __name__ == "__main__":
    main()
