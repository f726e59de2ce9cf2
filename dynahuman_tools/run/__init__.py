"""Running a stage over its units (frames, chunks): executors, resumability, progress."""

from dynahuman_tools.run.executor import Executor, LocalExecutor, make_executor, register_executor
from dynahuman_tools.run.lock import stage_lock
from dynahuman_tools.run.stage import StageReport, run_stage

__all__ = [
    "Executor",
    "LocalExecutor",
    "StageReport",
    "make_executor",
    "register_executor",
    "run_stage",
    "stage_lock",
]
