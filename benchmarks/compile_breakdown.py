"""Where a layout rollout's compile time goes: XLA's optimised instructions per jaxmerge function.

Compiles `benchmarks.env_throughput`'s rollout of a layout (4096 envs, 16 auto-resetting
random policy steps, `.lower(key).compile()`) with the functions of `collision`, `control`,
`kinematics`, `road` and `traffic` (and the `dynamics` and `MultiAgentMerge` steps) traced
under named scopes, and counts the instructions and the fusions (compiled kernels) of the
optimised HLO module by the innermost scope they were traced under ("-" for none: the
rollout's own loop, the random keys).

Why counts: on the 2-core CPU the compile time itself varies 2x under the load of other jobs
(process CPU time included: the VM's steal time counts as running); the counts are
deterministic. Of the two, the fusions say more: XLA's CPU backend compiles each into an
LLVM module of its own, at about 10 ms per module whatever its size (`fusions_by_scope`), and
LLVM's code generation is the largest part of the compile (a `perf` profile of the
16-vehicle sub-step's compile, 2026-12-21: LLVM 34 %, XLA's MLIR fusion emitters 15 %, HLO
passes 10 %, no single pass above 6 %).

    python -m benchmarks.compile_breakdown                       # paper and crowded_ramp
    python -m benchmarks.compile_breakdown --layouts paper,dense --top 15

The persistent compilation cache is not enabled here (`train.compile_cache` is not called),
so the compile times printed are real compilations.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import re
import time
from unittest import mock

import jax

from benchmarks.env_throughput import make_layout_rollout
from benchmarks.profile_substep import function_scopes, scoped
from jaxmerge import dynamics
from jaxmerge.env import MultiAgentMerge

STEP_FUNCTIONS = {dynamics: ("apply_meta_actions", "decide", "substep_with_trigonometry",
                             "policy_step"),
                  MultiAgentMerge: ("reset", "observe", "avail_actions", "_neighbours",
                                    "transition")}
SCOPED = ("collision", "control", "kinematics", "road", "traffic", "dynamics",
          "MultiAgentMerge")
NO_SCOPE = "-"


def all_scopes():
    """`profile_substep.function_scopes`, plus the steps of `STEP_FUNCTIONS`."""
    stack = contextlib.ExitStack()
    stack.enter_context(function_scopes())
    for owner, names in STEP_FUNCTIONS.items():
        for name in names:
            stack.enter_context(mock.patch.object(owner, name, scoped(owner, name)))
    return stack


NO_CODE = ("parameter", "constant", "get-tuple-element", "tuple", "bitcast")


def _scope(line: str) -> str:
    """The innermost jaxmerge scope an HLO instruction's line was traced under."""
    found = re.search(r'op_name="([^"]*)"', line)
    names = [part for part in re.split(r"[/()]", found.group(1) if found else "")
             if "." in part and part.split(".")[0] in SCOPED]
    return names[-1] if names else NO_SCOPE


def instructions_by_scope(hlo_text: str) -> collections.Counter:
    """Instructions of a compiled module's text per innermost scope (parameters, constants,
    tuples and bitcasts, which generate no code, left out)."""
    counts = collections.Counter()
    for line in hlo_text.splitlines():
        if " = " in line and not re.search(rf"= \S+ ({'|'.join(NO_CODE)})\(", line):
            counts[_scope(line)] += 1
    return counts


def fusions_by_scope(hlo_text: str) -> collections.Counter:
    """The fusions of a compiled module's text per innermost scope: those of the computations
    XLA runs (the entry and the loops' bodies and conditions), each compiled to a kernel of
    its own (XLA's CPU backend compiles fusions with the same body once).

    Each kernel is an LLVM module of its own, at about 10 ms each on this machine whatever its
    size (XLA's `ir_compiler` log of a 16-vehicle rollout's compile, 2026-12-24: 512 modules,
    median 12.7 ms), so the compile time follows the fusions more closely than the
    instructions."""
    called = set(re.findall(r"(?:calls|to_apply)=%([\w.\-]+)", hlo_text))
    counts = collections.Counter()
    running = False
    for line in hlo_text.splitlines():
        header = re.match(r"^(?:ENTRY )?%([\w.\-]+) .*\{$", line)
        if header:
            running = header.group(1) not in called
        elif running and re.search(r" fusion\(", line):
            counts[_scope(line)] += 1
    return counts


def breakdown(layout: str, n_envs: int = 4096, steps: int = 16) -> dict:
    """{"compile_s", "instructions", "by_scope", "fusions", "fusions_by_scope"} of one
    layout's rollout."""
    with all_scopes():
        lowered = make_layout_rollout(layout, n_envs, steps).lower(jax.random.key(0))
    start = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - start
    text = compiled.as_text()
    counts, fusions = instructions_by_scope(text), fusions_by_scope(text)
    return {"compile_s": compile_s, "instructions": sum(counts.values()), "by_scope": counts,
            "fusions": sum(fusions.values()), "fusions_by_scope": fusions}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--layouts", default="paper,crowded_ramp")
    parser.add_argument("--n-envs", type=int, default=4096)
    parser.add_argument("--top", type=int, default=12)
    args = parser.parse_args(argv)
    for layout in args.layouts.split(","):
        result = breakdown(layout, args.n_envs)
        print(f"{layout}: compile {result['compile_s']:.1f} s, "
              f"{result['instructions']} instructions, {result['fusions']} fusions")
        print(f"  {'scope':36s} {'instructions':>12s} {'fusions':>8s}")
        for scope, count in result["by_scope"].most_common(args.top):
            print(f"  {scope:36s} {count:12d} {result['fusions_by_scope'][scope]:8d}")


if __name__ == "__main__":
    main()
