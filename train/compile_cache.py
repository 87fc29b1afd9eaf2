"""JAX's persistent compilation cache for the project's command-line programs.

`enable()` points JAX at a cache directory, so that a program compiled once (the training
scan, the evaluation, the env's vmapped step: 1-60 s each on the 2-core CPU) is read back from
disk by the next process that compiles the same program, instead of compiled again:

- directory: `~/.cache/jaxmerge/xla` (`DEFAULT_DIRECTORY`), or the environment variable
  `JAXMERGE_COMPILE_CACHE` (`ENV_VAR`) where it is set; set to "", "0", "off", "false" or
  "none" it turns the cache off. `enable(None)` turns it off too.
- what is cached: every program whose compilation took at least `MIN_COMPILE_TIME_SECS`
  (0.25 s; JAX's default is 1 s, which would leave out the smaller of the project's programs
  on a quiet machine), of any size (`jax_persistent_cache_min_entry_size_bytes` = -1: no
  minimum). Eager ops and small helpers (milliseconds) are not written.

The key of an entry is the program (its StableHLO without source locations), the compile
options, the backend and the jax / jaxlib version, so a cache is safe to keep across code
changes: a changed program misses and is compiled (and written) anew. JAX does not bound the
directory's size by default (`jax_compilation_cache_max_size`); delete it to reclaim the
space. As JAX warns, a cache directory is trusted code: do not share one with other users.

Programs with host callbacks (`jax.debug.print`, `io_callback`) are never written (JAX's rule).
Call `enable` before the first compilation the cache should serve. On XLA:CPU (jax 0.10.2) a
second process reads the entries back (tests/test_compile_cache.py): the jitted, vmapped
`IntentMerge().step` over 1024 envs scanned 10 steps (one 480 KB entry) compiled in 9.0-9.3 s
cold and 0.32 s warm (0.30 s of it reading the entry), each in a fresh process, 2-core CPU,
2026-12-16, load ~4 from other jobs (under heavier load: 18.8 s cold, 1.0 s warm); tracing and
lowering (1.8 s) are not cached, and the cached program ran as fast as the compiled one.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "JAXMERGE_COMPILE_CACHE"
DEFAULT_DIRECTORY = Path("~/.cache/jaxmerge/xla")
MIN_COMPILE_TIME_SECS = 0.25
_OFF = ("", "0", "off", "false", "none")


class _Default:
    def __repr__(self) -> str:
        return "DEFAULT"


DEFAULT = _Default()  # `enable`'s default: `default_directory()`


def default_directory() -> Path | None:
    """`$JAXMERGE_COMPILE_CACHE` where set (None where it says off), else
    `~/.cache/jaxmerge/xla`; `~` expanded."""
    value = os.environ.get(ENV_VAR)
    if value is None:
        return DEFAULT_DIRECTORY.expanduser()
    if value.strip().lower() in _OFF:
        return None
    return Path(value).expanduser()


def enable(directory: Path | str | None | _Default = DEFAULT, *,
           min_compile_time_secs: float = MIN_COMPILE_TIME_SECS) -> Path | None:
    """Turn JAX's persistent compilation cache on in `directory` (created if missing), or off
    with None; by default in `default_directory()`.

    Args:
        directory: the cache's directory; None turns the cache off; `DEFAULT`:
            `default_directory()` (the environment variable, else `~/.cache/jaxmerge/xla`).
        min_compile_time_secs: programs that compile faster are not written.

    Returns the directory in use (absolute), or None when the cache is off.
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    if isinstance(directory, _Default):
        directory = default_directory()
    # JAX sets its cache up once, at the first compilation that looks for it: reset so that a
    # change of directory (or turning it off) takes effect in a process that compiled already.
    compilation_cache.reset_cache()
    if directory is None:
        jax.config.update("jax_compilation_cache_dir", None)
        return None
    directory = Path(directory).expanduser().resolve()
    directory.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_secs))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return directory
