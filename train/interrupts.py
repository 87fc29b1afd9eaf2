"""SIGTERM handled as Ctrl-C, and signals held while a run saves what it finished.

Clusters stop jobs with SIGTERM (SLURM's preemption and `scancel`, Kubernetes, `timeout`),
then SIGKILL after a grace period. Python's default for SIGTERM is to die at once, losing
every finished chunk; inside `terminate_as_interrupt()` SIGTERM raises `Interrupted`, a
`KeyboardInterrupt`, so the training loop's Ctrl-C path (finish the chunk in flight, write
what is done) serves both.

`held()` defers SIGINT and SIGTERM while the files that make a run resumable are written
(metrics, checkpoint, resume state, run.json): a signal arriving then is recorded, not
raised, so that a second Ctrl-C cannot cut those writes short; the caller reads
`held.signum` afterwards and skips the optional work (plots, evaluation).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import signal
import sys
import threading
from collections.abc import Callable, Iterator

HANDLED = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A stop asked for by a signal; `signum` says which (SIGINT for Ctrl-C)."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def signum_of(error: KeyboardInterrupt) -> int:
    """The signal behind an interrupt (Python's own KeyboardInterrupt is Ctrl-C's)."""
    return getattr(error, "signum", signal.SIGINT)


def exit_code(signum: int) -> int:
    """The shell's convention for a process ended by a signal: 128 + its number."""
    return 128 + int(signum)


def _raise(signum, frame):
    raise Interrupted(signum)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM (and SIGINT) raise `Interrupted` in the main thread; the
    previous handlers come back after. A no-op off the main thread (signals go there)."""
    if not _main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in HANDLED}
    for s in HANDLED:
        signal.signal(s, _raise)
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@dataclasses.dataclass
class Held:
    """The first signal received while held (None if none came)."""

    signum: int | None = None


@contextlib.contextmanager
def held() -> Iterator[Held]:
    """Within the block, SIGINT and SIGTERM are recorded in the yielded `Held`, not raised."""
    record = Held()
    if not _main_thread():
        yield record
        return

    def note(signum, frame):
        if record.signum is None:
            record.signum = signum

    previous = {s: signal.getsignal(s) for s in HANDLED}
    for s in HANDLED:
        signal.signal(s, note)
    try:
        yield record
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def stops_cleanly(main: Callable[..., int]) -> Callable[..., int]:
    """A command's `main(argv)` that SIGTERM stops like Ctrl-C, and that answers a stop
    outside the training loop's own handling (while importing, compiling the first program,
    writing the tables) with one line and the exit status 128 + the signal's number instead
    of a traceback. What the run had finished is on disk by then (`train.experiment`)."""

    @functools.wraps(main)
    def wrapped(*args, **kwargs) -> int:
        try:
            with terminate_as_interrupt():
                return main(*args, **kwargs)
        except KeyboardInterrupt as error:
            signum = signum_of(error)
            print(f"stopped ({signal.Signals(signum).name}); the files written so far are "
                  "kept (--resume continues a training)", file=sys.stderr)
            return exit_code(signum)

    return wrapped


__all__ = ["Interrupted", "exit_code", "held", "signum_of", "stops_cleanly",
           "terminate_as_interrupt"]
