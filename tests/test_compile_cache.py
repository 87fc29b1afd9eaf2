"""`train.compile_cache`: JAX's persistent compilation cache, shared between processes.

Two subprocesses compile the same tiny jitted function with the cache in a temporary
directory (given by `JAXMERGE_COMPILE_CACHE`): the first writes entries, the second reads
them back. The signal is JAX's own monitoring events (`/jax/compilation_cache/cache_misses`
when an entry is written, `/jax/compilation_cache/cache_hits` when one is read), not a timing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from train import compile_cache

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json
import jax, jax.numpy as jnp
from jax._src import monitoring
from train import compile_cache

events = []
monitoring.register_event_listener(lambda name, **kwargs: events.append(name))
directory = compile_cache.enable(min_compile_time_secs=0.0)  # the tiny program compiles fast
f = jax.jit(lambda x: jnp.sin(x) * 2.0 + jnp.cumsum(x))
y = f(jnp.linspace(0.0, 1.0, 16)).block_until_ready()
print(json.dumps({"directory": str(directory), "y": y.tolist(),
                  "hits": events.count("/jax/compilation_cache/cache_hits"),
                  "writes": events.count("/jax/compilation_cache/cache_misses")}))
"""


def run_once(cache: Path) -> dict:
    env = dict(os.environ, JAXMERGE_COMPILE_CACHE=str(cache), JAX_PLATFORMS="cpu")
    done = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_second_process_reads_the_first_ones_entries(tmp_path):
    cache = tmp_path / "xla"
    first = run_once(cache)
    assert Path(first["directory"]) == cache.resolve()
    assert first["writes"] >= 1 and first["hits"] == 0
    entries = sorted(p.name for p in cache.iterdir())
    assert entries
    second = run_once(cache)
    assert second["hits"] >= 1 and second["writes"] == 0
    assert second["y"] == first["y"]
    assert sorted(p.name for p in cache.iterdir()) == entries  # nothing new written


def test_default_directory(monkeypatch):
    monkeypatch.delenv(compile_cache.ENV_VAR, raising=False)
    assert compile_cache.default_directory() == Path.home() / ".cache" / "jaxmerge" / "xla"
    monkeypatch.setenv(compile_cache.ENV_VAR, "~/elsewhere")
    assert compile_cache.default_directory() == Path.home() / "elsewhere"
    for off in ("", "off", "0", "None"):
        monkeypatch.setenv(compile_cache.ENV_VAR, off)
        assert compile_cache.default_directory() is None
