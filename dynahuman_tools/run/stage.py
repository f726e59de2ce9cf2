"""`run_stage`: compute a stage's units with resumability, failure records and progress.

Contract with the unit function `fn(unit) -> dict | None`: it computes one unit, writes
its outputs itself, atomically, into the stage folder, and returns optional small info
(e.g. residuals) that the runner stores in the manifest. Only the calling process
writes the manifest. Because a unit is recorded after its files are complete, a crash
at any moment leaves every recorded unit intact; a unit finished on disk but not yet
recorded is recomputed on the next run, which `fn` must tolerate (idempotent).

The record never outlives the files: a stage declares each unit's output files
(`outputs(unit)`), their sizes are recorded with the unit, and a recorded unit whose
files are since missing, resized or unreadable (`run.outputs.damage`) is computed again,
with a warning naming it and why. The stage's lock (`run.lock`) keeps two processes
from running the same stage of a dataset at once.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import remove_stray_temps
from dynahuman_tools.run.executor import Executor, make_executor
from dynahuman_tools.run.lock import stage_lock
from dynahuman_tools.run.outputs import damage, output_sizes

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StageReport:
    """What one `run_stage` call did.

    Attributes:
        done: units computed in this run.
        skipped: units already finished by an earlier run.
        failed: unit → error message.
        seconds: wall time of the call.
        stage: the stage name.
        note: why earlier finished units were recomputed (parameters changed, forced), if
            they were.
        redone: recorded units computed again because their files were missing or
            damaged → why (e.g. "recon/000003.ply missing"); they count in `done`.
    """

    done: int
    skipped: int
    failed: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    stage: str = ""
    note: str | None = None
    redone: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed


def run_stage(
    dataset: Dataset,
    stage: str,
    units: list[str],
    fn: Callable[[str], dict | None],
    *,
    params: dict,
    executor: Executor | None = None,
    workers: int = 1,
    description: str | None = None,
    progress: bool = True,
    keep_units: bool = False,
    summary: dict | None = None,
    output_dirs: list[Path] | None = None,
    finalize: Callable[[Dataset], dict | None] | None = None,
    outputs: Callable[[str], list[Path]] | None = None,
    stage_units: list[str] | None = None,
    force: bool = False,
    wait: bool = False,
) -> StageReport:
    """Run `fn` over the `units` of `stage` not yet done, recording each as it finishes.

    `fn` must be picklable when run on worker processes (a top-level function or a
    functools.partial of one). Without `executor`, a `LocalExecutor(workers)` is used
    and closed. A unit that raises is recorded as failed and the others continue; the
    stage ends "done" (with `summary`) or "failed". Ctrl-C records the finished units,
    marks the stage "interrupted" and re-raises KeyboardInterrupt. `keep_units`: keep
    earlier finished units even though `params` changed (see `Dataset.begin_stage`).
    `output_dirs`: the folders the units write (default: the stage folder); temp files a
    killed run left there are removed first. `finalize(dataset)`: runs once every unit is
    done (e.g. to combine per-unit files or check them across units); what it returns is
    added to the summary, and an exception from it fails the stage.

    `outputs(unit)`: the files `fn(unit)` writes (picklable like `fn`; checked on the worker
    after the unit, and before skipping a recorded unit: see the module docstring).
    `stage_units`: all units of the stage record when this call runs some of them (the
    track steps); default `units`. `force`: recompute every unit. The stage's lock is
    held throughout; another process holding it is a StageError, or with `wait` waited for.
    """
    start = time.perf_counter()
    if len(set(units)) != len(units):
        raise ValueError(f"stage '{stage}': unit names are not unique")
    with stage_lock(dataset, stage, wait=wait):
        for folder in output_dirs or [dataset.stage_dir(stage)]:
            if Path(folder).is_dir():
                remove_stray_temps(folder)
        note = dataset.begin_stage(stage, params, units=stage_units or units,
                                   keep_units=keep_units, force=force)
        redone = _drop_damaged(dataset, stage, units, outputs)
        finished = dataset.units_done(stage)
        todo = [u for u in units if u not in finished]
        unit_fn = fn if outputs is None else functools.partial(_unit_with_sizes, fn, outputs)
        failed = _compute(dataset, stage, unit_fn, todo, executor, workers,
                          _progress_bar(description or stage, len(units), len(units) - len(todo), progress))
        _close_stage(dataset, stage, failed, len(todo), summary, finalize)
    return StageReport(
        done=len(todo) - len(failed),
        skipped=len(units) - len(todo),
        failed=failed,
        seconds=time.perf_counter() - start,
        stage=stage,
        note=note,
        redone=redone,
    )


def _compute(dataset: Dataset, stage: str, fn: Callable, todo: list[str],
             executor: Executor | None, workers: int, bar) -> dict[str, str]:
    """Run `fn` over `todo`, recording each unit as it finishes; the failed units → why."""
    failed: dict[str, str] = {}
    own_executor = executor is None
    executor = make_executor("local", workers=workers) if own_executor else executor
    results = executor.map_unordered(fn, todo)
    try:
        with bar as advance:
            for unit, result in results:
                error = _record(dataset, stage, unit, result)
                if error is not None:
                    failed[unit] = error
                advance()
    except BaseException:
        close = getattr(results, "close", None)
        if close is not None:
            close()  # stop submitting; a pool kills the workers still computing
        dataset.interrupt_stage(stage)
        raise
    finally:
        if own_executor:
            executor.close()
    return failed


def _close_stage(dataset: Dataset, stage: str, failed: dict[str, str], computed: int,
                 summary: dict | None, finalize: Callable[[Dataset], dict | None] | None) -> None:
    """Mark the stage failed (naming the first failed unit), or finalize it and mark it done."""
    if failed:
        first = next(iter(failed))
        dataset.fail_stage(
            stage,
            f"{len(failed)} of {computed} units failed; first: {first}: {failed[first]}",
            failed,
        )
        return
    try:
        extra = finalize(dataset) if finalize is not None else None
    except Exception as e:
        dataset.fail_stage(stage, f"finalize: {e}", {})
        raise
    dataset.finish_stage(stage, {**(summary or {}), **(extra or {})} or None)


def _drop_damaged(dataset: Dataset, stage: str, units: list[str],
                  outputs: Callable[[str], list[Path]] | None) -> dict[str, str]:
    """Forget the recorded `units` whose files are missing or damaged; return unit → why."""
    if outputs is None:
        return {}
    finished = dataset.units_done(stage)
    sizes = dataset.unit_bytes(stage)
    redone = {}
    for unit in units:
        if unit in finished:
            why = damage(outputs(unit), sizes.get(unit), dataset.root)
            if why is not None:
                redone[unit] = why
    if redone:
        dataset.drop_units(stage, list(redone))
        log.warning(_redone_line(stage, redone))
    return redone


def _redone_line(stage: str, redone: dict[str, str], shown: int = 5) -> str:
    """'recon: 1 unit redone: 000003 (recon/000003.ply missing)'."""
    items = [f"{unit} ({why})" for unit, why in list(redone.items())[:shown]]
    more = f", and {len(redone) - shown} more" if len(redone) > shown else ""
    plural = "unit" if len(redone) == 1 else "units"
    return f"{stage}: {len(redone)} {plural} redone: {', '.join(items)}{more}"


@dataclass(frozen=True)
class _Finished:
    """What `_unit_with_sizes` returns: the unit function's info and its files' sizes."""

    info: object
    sizes: list[int]


def _unit_with_sizes(fn: Callable[[str], dict | None], outputs: Callable[[str], list[Path]],
                     unit: str) -> _Finished:
    """Run one unit, then measure its output files where they were written (the worker)."""
    info = fn(unit)
    return _Finished(info, output_sizes(outputs(unit)))


def _record(dataset: Dataset, stage: str, unit: str, result: object) -> str | None:
    """Mark `unit` done with its info; return an error message instead if it failed."""
    if isinstance(result, BaseException):
        log.debug(
            "stage %s unit %s failed:\n%s", stage, unit, "".join(traceback.format_exception(result))
        )
        return (
            str(result) if isinstance(result, DynaError) else f"{type(result).__name__}: {result}"
        )
    sizes = None
    if isinstance(result, _Finished):
        result, sizes = result.info, {unit: result.sizes}
    if result is not None and not isinstance(result, dict):
        return f"the unit function returned a {type(result).__name__}, expected a dict or None"
    try:
        dataset.mark_units_done(stage, [unit], {unit: result} if result else None, sizes)
    except TypeError as e:  # info that cannot be stored as JSON
        return f"unit info cannot be recorded: {e}"
    return None


class _RateColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("– units/s" if speed is None else f"{speed:.2f} units/s")


@contextlib.contextmanager
def _progress_bar(
    description: str, total: int, completed: int, enabled: bool
) -> Iterator[Callable[[], None]]:
    """A rich bar (done/total, rate, elapsed, ETA) on stderr, shown only on a terminal."""
    console = Console(stderr=True)
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        _RateColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
        disable=not (enabled and console.is_terminal),
    )
    with bar:
        task = bar.add_task(description, total=total, completed=completed)
        yield lambda: bar.advance(task)
