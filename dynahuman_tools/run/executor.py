"""Executors: run a unit function over unit names, yielding results as they finish.

`run_stage` only needs `map_unordered` and `close`, so a cluster executor (Ray) plugs
in through `register_executor` without the runner changing.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Protocol, Self

UnitFn = Callable[[str], object]
UnitResult = tuple[str, object]

# Variables the numeric libraries (OpenMP/torch, MKL, OpenBLAS, numba, OpenCV) read at
# import to size their thread pools.
_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMBA_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "OPENCV_FOR_THREADS_NUM",
)


class Executor(Protocol):
    """Runs `fn(unit)` for every unit; yields `(unit, result)` or `(unit, exception)`.

    A unit's exception is yielded, not raised, so the other units go on. If the returned
    iterator has `close()` (a generator does), the runner calls it on Ctrl-C to stop the
    units still running.
    """

    def map_unordered(self, fn: UnitFn, units: list[str]) -> Iterator[UnitResult]: ...

    def close(self) -> None: ...


class LocalExecutor:
    """In-process (`workers <= 1`, no pickling, easy to debug) or a local process pool.

    Pool workers are spawned fresh (no fork of a threaded parent) with their numeric
    libraries limited to `threads_per_worker` threads, so `workers` processes do not
    oversubscribe the cores. At most `2 * workers` units are queued at a time, so an
    interruption stops promptly; closing the iterator early terminates the workers
    (their unit writes are atomic, so a killed unit leaves only a stray temp file).
    """

    def __init__(
        self, workers: int = 1, *, threads_per_worker: int = 1, start_method: str = "spawn"
    ):
        self.workers = max(1, int(workers))
        self.threads_per_worker = max(1, int(threads_per_worker))
        self.start_method = start_method
        self._pool: ProcessPoolExecutor | None = None

    def map_unordered(self, fn: UnitFn, units: list[str]) -> Iterator[UnitResult]:
        if self.workers <= 1:
            return self._map_inline(fn, units)
        return self._map_pool(fn, units)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @staticmethod
    def _map_inline(fn: UnitFn, units: list[str]) -> Iterator[UnitResult]:
        for unit in units:
            try:
                result = fn(unit)
            except Exception as e:  # noqa: BLE001 - any unit error is recorded, the rest go on
                yield unit, e
            else:
                yield unit, result

    def _map_pool(self, fn: UnitFn, units: list[str]) -> Iterator[UnitResult]:
        _check_picklable(fn)
        pending = list(reversed(units))
        in_flight: dict[Future, str] = {}
        try:
            while pending or in_flight:
                with _thread_limits(self.threads_per_worker):  # inherited by spawned workers
                    pool = self._ensure_pool()
                    while pending and len(in_flight) < 2 * self.workers:
                        unit = pending.pop()
                        in_flight[pool.submit(fn, unit)] = unit
                finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for future in finished:
                    yield in_flight.pop(future), self._outcome(future)
        except BaseException:
            self._terminate()
            raise

    def _outcome(self, future: Future) -> object:
        exc = future.exception()
        if exc is None:
            return future.result()
        if isinstance(exc, KeyboardInterrupt):
            raise KeyboardInterrupt  # the terminal's Ctrl-C reached the worker first
        if isinstance(exc, BrokenProcessPool):
            self._pool = None  # unusable; the next submit starts a fresh pool
            return RuntimeError(
                "a worker process died while this unit was running (this unit or another one "
                "running at the same time was killed, ran out of memory or crashed in native code)"
            )
        return exc

    def _ensure_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            context = multiprocessing.get_context(self.start_method)
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=context, initializer=_ignore_sigint
            )
        return self._pool

    def _terminate(self) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        # SIGKILL, not SIGTERM: unit writes are atomic, and native libraries' SIGTERM
        # handlers (glog in pycolmap) print stack traces. ProcessPoolExecutor only gained
        # kill_workers() in Python 3.14; before, the workers are reachable only privately.
        kill = getattr(pool, "kill_workers", None)
        if kill is not None:
            kill()
        else:
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.kill()
        pool.shutdown(wait=True, cancel_futures=True)


def _ray_executor(**kw) -> Executor:
    """Imported on use: Ray is an optional extra (`pip install '.[ray]'`)."""
    from dynahuman_tools.run.ray_executor import RayExecutor

    return RayExecutor(**kw)


_EXECUTORS: dict[str, Callable[..., Executor]] = {"local": LocalExecutor, "ray": _ray_executor}


def register_executor(name: str, factory: Callable[..., Executor]) -> None:
    """Make `make_executor(name, workers=..., **kw)` build executors with `factory`."""
    _EXECUTORS[name] = factory


def make_executor(name: str = "local", workers: int = 1, **kw) -> Executor:
    """An executor by name (`local`, `ray`, or one added with `register_executor`)."""
    if name not in _EXECUTORS:
        raise ValueError(f"unknown executor {name!r}; available: {', '.join(sorted(_EXECUTORS))}")
    return _EXECUTORS[name](workers=workers, **kw)


def _check_picklable(fn: UnitFn) -> None:
    try:
        pickle.dumps(fn)
    except (pickle.PicklingError, TypeError, AttributeError) as e:
        raise TypeError(
            f"the unit function {fn!r} cannot be sent to worker processes ({e}); use a "
            "top-level function or a functools.partial of one"
        ) from None


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the parent, which stops them; otherwise each idle worker
    would print its own KeyboardInterrupt traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _thread_limits(threads: int) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: str(threads) for k in _THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
