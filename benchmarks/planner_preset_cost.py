"""What learning from the planner's demonstrations costs: the main job and `train.reproduce`
with the `pqn` preset and with `pqn-planner` (the default), one after the other in one session.

Each command runs as a user runs it (a subprocess), compiling afresh (`--no-compile-cache`,
so that neither finds the other's programs) and without the highway-env cross-check (the same
for both presets, and not what differs): the main job (`python -m train.dqn --n-envs 4096`,
seed 0, both scenarios) and a Table 1 (`python -m train.reproduce`, 20 seeds x 2 scenarios at
64 envs). The commands alternate (pqn, pqn-planner, pqn, pqn-planner, ...), `--repeats` times,
so that a change of the machine's speed during the session falls on both. Per run: its
`run.json` timings (compilation, training, evaluation, wall-clock) and the load average.
Writes `benchmarks/planner_preset_cost.json` and prints a Markdown table.

`--in-process` times the training program alone, both presets compiled in one process and
called alternately (`--repeats` times each, `block_until_ready`, compilation apart): 40 runs
(Table 1's 20 seeds x 2 scenarios) at 64 envs for `--iterations` iterations. Writes
`benchmarks/planner_training_cost.json`.

    python -m benchmarks.planner_preset_cost               # ~10 min on 2 cores
    python -m benchmarks.planner_preset_cost --jobs main   # the main job only
    python -m benchmarks.planner_preset_cost --in-process  # the training programs, ~3 min
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PRESETS = ("pqn", "pqn-planner")
JOBS = {
    "main": ["-m", "train.dqn", "--n-envs", "4096"],
    "reproduce": ["-m", "train.reproduce", "--seeds", "20"],
}
DEFAULT_OUT = Path("benchmarks/planner_preset_cost.json")
IN_PROCESS_OUT = Path("benchmarks/planner_training_cost.json")


def run_job(job: str, preset: str, folder: Path) -> dict:
    """One command; its timings (from run.json) and the load around it."""
    out = folder / f"{job}-{preset}-{time.time_ns()}"
    command = [sys.executable, *JOBS[job], "--preset", preset, "--out", str(out),
               "--no-reference", "--no-compile-cache"]
    load_before = os.getloadavg()[0]
    started = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    run_json = out / ("training" if job == "reproduce" else "") / "run.json"
    timing = json.loads(run_json.read_text())["timing"]
    return {"job": job, "preset": preset, "process_s": wall, "load_before": load_before,
            "load_after": os.getloadavg()[0],
            **{k: timing.get(k) for k in ("compile_s", "train_s", "eval_s", "wall_s")}}


def markdown(rows: list[dict]) -> str:
    lines = ["| job | preset | process wall-clock (s) | compilation (s) | training (s) | "
             "evaluation (s) | load before / after |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['job']} | {r['preset']} | {r['process_s']:.1f} | "
                     f"{r['compile_s']:.1f} | {r['train_s']:.1f} | {r['eval_s']:.1f} | "
                     f"{r['load_before']:.1f} / {r['load_after']:.1f} |")
    for job in dict.fromkeys(r["job"] for r in rows):
        mean = {p: sum(r["process_s"] for r in rows if (r["job"], r["preset"]) == (job, p))
                / max(1, sum((r["job"], r["preset"]) == (job, p) for r in rows))
                for p in PRESETS}
        lines.append(f"\n{job}: pqn-planner / pqn = {mean['pqn-planner'] / mean['pqn']:.2f}x "
                     f"(process wall-clock, mean over repeats)")
    return "\n".join(lines)


def training_cost(n_envs: int, runs: int, iterations: int, repeats: int) -> dict:
    """Seconds per call of `jit(vmap(train))` over `runs` seeds, each preset at `n_envs` envs
    and `iterations` iterations, both compiled first, then called alternately."""
    import jax

    from train import agents
    from train.agents.pqn.train import Trainer

    keys = jax.random.split(jax.random.key(0), runs)
    compiled, result = {}, {}
    for preset in PRESETS:
        config = agents.preset(preset, n_envs).replace(num_iterations=iterations)
        started = time.perf_counter()
        compiled[preset] = jax.jit(jax.vmap(Trainer(config).train)).lower(keys).compile()
        result[preset] = {"compile_s": time.perf_counter() - started, "seconds": []}
        jax.block_until_ready(compiled[preset](keys))  # warm
    for _ in range(repeats):
        for preset in PRESETS:
            started = time.perf_counter()
            jax.block_until_ready(compiled[preset](keys))
            result[preset]["seconds"].append(time.perf_counter() - started)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.planner_preset_cost",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", nargs="+", choices=sorted(JOBS), default=list(JOBS))
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None,
                        help=f"default {DEFAULT_OUT}, with --in-process {IN_PROCESS_OUT}")
    parser.add_argument("--in-process", action="store_true",
                        help="time the two training programs in this process (see above)")
    parser.add_argument("--iterations", type=int, default=20,
                        help="with --in-process: iterations per run")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.iterations < 1:
        parser.error(f"--iterations must be >= 1, got {args.iterations}")
    if args.in_process:
        load_before = os.getloadavg()[0]
        result = training_cost(64, 40, args.iterations, args.repeats)
        out = args.out or IN_PROCESS_OUT
        out.write_text(json.dumps({
            "date": time.strftime("%Y-%m-%d %H:%M"), "machine": platform.processor() or
            platform.machine(), "cpus": os.cpu_count(), "n_envs": 64, "runs": 40,
            "iterations": args.iterations, "load_before": load_before,
            "load_after": os.getloadavg()[0], "presets": result}, indent=1) + "\n")
        best = {p: min(r["seconds"]) for p, r in result.items()}
        for preset, seconds in best.items():
            print(f"{preset}: compile {result[preset]['compile_s']:.1f} s, "
                  f"best call {seconds:.2f} s")
        print(f"pqn-planner / pqn = {best['pqn-planner'] / best['pqn']:.2f}x (best call)")
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for job in args.jobs:
            for _ in range(args.repeats):
                for preset in PRESETS:
                    rows.append(run_job(job, preset, Path(folder)))
                    print(f"{job} {preset}: {rows[-1]['process_s']:.1f} s", flush=True)
    text = markdown(rows)
    (args.out or DEFAULT_OUT).write_text(json.dumps({
        "date": time.strftime("%Y-%m-%d %H:%M"), "machine": platform.processor() or
        platform.machine(), "cpus": os.cpu_count(), "rows": rows}, indent=1) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
