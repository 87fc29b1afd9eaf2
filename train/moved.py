"""Commands that were folded into others: their old names fail with a one-line pointer."""

from __future__ import annotations

import sys


def moved(module: str, old: str, new: str) -> None:
    """Called at the top of a retired module (`module` its `__name__`): run as a command
    (`python -m old`) it exits with status 2 and a line naming `new`; imported, it raises
    ImportError with that line."""
    message = f"`{old}` is retired: use `{new}`"
    if module == "__main__":
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)
    raise ImportError(message)
