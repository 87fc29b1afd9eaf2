"""Run folders that cannot be mixed: one run's files, stamped with its id, written atomically,
held by one process at a time.

A run (one `python -m train.dqn`, one phase of `train.intent_choice`, ...) owns its output
folder. `RunFolder.claim` takes it:

- `existing="refuse"` (the default of every command): a folder that already holds a run's
  files (`RUN_FILES`) is refused with one line, so a new run's config.json can never end up
  beside an old run's metrics or checkpoint;
- `existing="overwrite"` (`--overwrite`): those files are deleted first (nothing else in the
  folder is touched);
- `existing="resume"` (`--resume`): the folder's run goes on, under its own run id.

Claiming also takes the folder's lock (`LOCK_NAME`: the holder's pid, host and run id), so a
second process on the same folder refuses instead of interleaving its files; a lock whose
holder is gone (same host, no such pid) is stale and is taken over.

Every file a run writes carries `stamp()`: the run id, the commit and a digest of the code.
Readers (`read_json`, `check_same_run`, `train.checkpoint.load_checkpoint(run_id=...)`) name
the file they cannot read and refuse files of two runs. Files written before run ids
existed carry none; they are read as before.

Every write is atomic (`atomic_write`: a temporary name in the same folder, then `rename`),
so an interrupted write leaves the previous file whole, never half a file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import socket
import subprocess
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

# The files a run writes in its folder (`train.experiment`); their presence means "a run
# lives here".
RUN_FILES = ("config.json", "run.json", "metrics.csv", "eval.json", "checkpoint.msgpack",
             "resume.msgpack", "learning_curves.png")
LOCK_NAME = ".lock"
EXISTING_CHOICES = ("refuse", "overwrite", "resume")
REPO_ROOT = Path(__file__).resolve().parents[1]
CODE_PACKAGES = ("jaxmerge", "train")  # whose sources `code_digest` hashes


class RunFolderError(ValueError):
    """A run folder that cannot be used as asked: another run's files, a lock held, files of
    two runs, an unreadable file. The message is one line naming the folder or file."""


def atomic_write(path: Path, data: bytes | str) -> Path:
    """Write `data` to `path` through a temporary file in the same folder and a rename: a
    reader (or an interrupted writer) sees the old file or the new one, never a part."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def write_json(path: Path, data: Any) -> Path:
    """`data` as indented JSON (numpy scalars and arrays, paths converted), atomically."""
    return atomic_write(Path(path), json.dumps(data, indent=2, default=_json_default) + "\n")


def as_json(value: Any) -> Any:
    """`value` as it reads back from a JSON file (tuples as lists, numpy as Python), so that
    settings in memory compare with those a file holds."""
    return json.loads(json.dumps(value, default=_json_default))


def strict_json(value: Any) -> Any:
    """`value` with NaN and infinities (an undefined CI) as None and numpy scalars and arrays
    as Python's: what strict JSON (`json.dumps(..., allow_nan=False)`) accepts."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, float | np.floating) and not np.isfinite(value):
        return None
    return value.item() if isinstance(value, np.generic) else value


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-serialisable: {type(value)}")


def read_json(path: Path) -> Any:
    """A JSON file's content; `RunFolderError` naming the file if it is missing or invalid."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise RunFolderError(f"{path}: cannot be read ({error})") from None
    except json.JSONDecodeError as error:
        raise RunFolderError(f"{path} is not valid JSON ({error.msg} at line {error.lineno}, "
                             f"column {error.colno}); the file is corrupt or was cut short"
                             ) from None


def code_digest() -> str:
    """sha256 over the sources of `CODE_PACKAGES` (every .py file, by relative path): the
    code a run ran. `--resume` requires the same digest, since only the same code continues
    a run bit for bit."""
    digest = hashlib.sha256()
    for package in CODE_PACKAGES:
        for path in sorted((REPO_ROOT / package).rglob("*.py")):
            digest.update(str(path.relative_to(REPO_ROOT)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def git_commit() -> str | None:
    """The checkout's commit (None outside a git checkout)."""
    try:
        out = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


@dataclasses.dataclass
class RunFolder:
    """A claimed run folder. Attributes: path; run_id (12 hex digits, kept by `--resume`);
    commit (None outside git); code_sha256 (`code_digest`)."""

    path: Path
    run_id: str
    commit: str | None
    code_sha256: str
    _lock: Path | None = None

    def stamp(self) -> dict[str, Any]:
        """What every file of the run records: {"run_id", "commit", "code_sha256"}."""
        return {"run_id": self.run_id, "commit": self.commit, "code_sha256": self.code_sha256}

    @classmethod
    def claim(cls, path: Path, existing: str = "refuse") -> RunFolder:
        """Take `path` for a run (see the module docstring); creates it, locks it.

        Raises:
            RunFolderError: another run's files there (`existing="refuse"`), nothing to resume
                there (`"resume"`), or the lock held by a live process.
            OSError: the folder cannot be created or written.
        """
        if existing not in EXISTING_CHOICES:
            raise ValueError(f"existing={existing!r}: choose one of {EXISTING_CHOICES}")
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        found = [name for name in RUN_FILES if (path / name).exists()]
        run_id = uuid.uuid4().hex[:12]
        if existing == "refuse" and found:
            raise RunFolderError(
                f"{path} holds another run's files ({', '.join(found)}): choose another "
                f"--out, continue that run with --resume, or replace it with --overwrite")
        if existing == "resume":
            if "config.json" not in found:
                raise RunFolderError(f"{path} holds no run to resume (no config.json)")
            run_id = read_json(path / "config.json").get("run_id") or run_id
        folder = cls(path, run_id, git_commit(), code_digest())
        folder._take_lock()
        if existing == "overwrite":
            for name in found:
                (path / name).unlink(missing_ok=True)
        return folder

    def _take_lock(self) -> None:
        lock = self.path / LOCK_NAME
        me = {"pid": os.getpid(), "host": socket.gethostname(), "run_id": self.run_id,
              "since": time.strftime("%Y-%m-%d %H:%M:%S")}
        for _ in range(2):  # a stale lock is removed once, then taken
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    holder = json.loads(lock.read_text())
                except (OSError, ValueError):
                    holder = {}
                if (holder.get("host") == me["host"] and isinstance(holder.get("pid"), int)
                        and not _pid_alive(holder["pid"])):
                    lock.unlink(missing_ok=True)  # its process is gone: stale
                    continue
                raise RunFolderError(
                    f"{self.path} is in use by pid {holder.get('pid', '?')} on "
                    f"{holder.get('host', '?')} (since {holder.get('since', '?')}); wait for "
                    f"it to finish, or delete {lock} if that process is gone") from None
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self._lock = lock
            return
        raise RunFolderError(f"{lock}: could not be taken")

    def release(self) -> None:
        """Drop the lock (idempotent)."""
        if self._lock is not None:
            self._lock.unlink(missing_ok=True)
            self._lock = None

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


@contextlib.contextmanager
def claimed(path: Path, existing: str = "refuse") -> Iterator[RunFolder]:
    """`RunFolder.claim` for a `with` block: the lock is dropped however the block ends."""
    folder = RunFolder.claim(path, existing)
    try:
        yield folder
    finally:
        folder.release()


def check_same_run(folder: Path, names: tuple[str, ...]) -> dict[str, Any]:
    """Read the JSON files `names` of `folder` and check that they belong to one run.

    Returns:
        {name: content}.

    Raises:
        RunFolderError: a file missing or invalid (named), or two files with different run
            ids, or one with a run id beside one without (a folder written by two runs).
    """
    folder = Path(folder)
    contents = {name: read_json(folder / name) for name in names}
    ids = {name: (c.get("run_id") if isinstance(c, dict) else None)
           for name, c in contents.items()}
    if len(set(ids.values())) > 1:
        listed = ", ".join(f"{name}: {run_id or 'none'}" for name, run_id in ids.items())
        raise RunFolderError(f"{folder} mixes files of different runs (run ids {listed}); "
                             "rerun into an empty folder")
    return contents


__all__ = ["RUN_FILES", "RunFolder", "RunFolderError", "as_json", "atomic_write", "check_same_run",
           "claimed", "code_digest", "read_json", "write_json"]
