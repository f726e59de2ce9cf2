"""One process per stage of a dataset: `<dataset>/.locks/<stage>.lock`, held with flock.

The kernel drops an flock when its holder exits, however it dies (kill -9 included), so
a lock file left behind never blocks anyone. The holder writes its pid, host and start
time into the file only so that the process it blocks can say who is running. Locks are
re-entrant within a process: a stage function holds its lock around several
`run_stage` calls, which take it again.

`ingest` locks a dataset that may not exist yet: it checks the folder may receive one
(`Dataset.check_new`), then takes `<folder>/.locks/ingest.lock` (creating the folder)
before `Dataset.create` writes anything; `Dataset.create` keeps `.locks/` when it replaces
a dataset, so a held lock file is never deleted under its holder.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import socket
import sys
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.dataset.dataset import STAGE_LOCKS
from dynahuman_tools.errors import StageError

LOCK_DIR = STAGE_LOCKS
log = logging.getLogger(__name__)

#: resolved lock path → [file descriptor, depth] of the locks this process holds
_held: dict[str, list[int]] = {}


def lock_path(dataset: Dataset | Path, stage: str) -> Path:
    root = dataset.root if isinstance(dataset, Dataset) else Path(dataset)
    return root / LOCK_DIR / f"{stage}.lock"


@contextlib.contextmanager
def stage_lock(dataset: Dataset | Path, stage: str, *, wait: bool = False) -> Iterator[Path]:
    """Hold the lock of `stage` for the block; StageError naming the holder if another
    process has it, or (`wait`) block until it is released. `dataset`: a Dataset, or the
    folder of one not created yet (the lock creates the folder)."""
    path = lock_path(dataset, stage)
    key = os.path.realpath(path)
    if key in _held:
        _held[key][1] += 1
        try:
            yield path
        finally:
            _held[key][1] -= 1
        return
    fd = _acquire(path, stage, wait)
    _held[key] = [fd, 1]
    try:
        yield path
    finally:
        del _held[key]
        os.close(fd)  # closing the descriptor releases the flock


def _acquire(path: Path, stage: str, wait: bool) -> int:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            if not wait:
                raise StageError(
                    f"stage '{stage}' is already running in another process ({holder})",
                    path=path,
                    fix="wait for it to finish, or pass --wait to start once it has",
                ) from None
            log.warning("stage '%s' is running in another process (%s); waiting for it", stage, holder)
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.pwrite(fd, _holder_record().encode(), 0)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _holder_record() -> str:
    return json.dumps({
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join(sys.argv)[:200],
    })


def _holder(fd: int) -> str:
    """'pid 123 on host h since …' from the lock file (plain JSON; never trusted further)."""
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode())
        return f"pid {int(info['pid'])} on host {info['host']}, since {info['started']}"
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        return "holder unknown: it has not written its pid yet"
