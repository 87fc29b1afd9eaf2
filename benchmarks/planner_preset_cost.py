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

    python -m benchmarks.planner_preset_cost               # ~10 min on 2 cores
    python -m benchmarks.planner_preset_cost --jobs main   # the main job only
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.planner_preset_cost",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", nargs="+", choices=sorted(JOBS), default=list(JOBS))
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for job in args.jobs:
            for _ in range(args.repeats):
                for preset in PRESETS:
                    rows.append(run_job(job, preset, Path(folder)))
                    print(f"{job} {preset}: {rows[-1]['process_s']:.1f} s", flush=True)
    text = markdown(rows)
    args.out.write_text(json.dumps({
        "date": time.strftime("%Y-%m-%d %H:%M"), "machine": platform.processor() or
        platform.machine(), "cpus": os.cpu_count(), "rows": rows}, indent=1) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
