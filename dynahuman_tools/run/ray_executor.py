"""`RayExecutor`: stage units as Ray tasks on a cluster (or a local one) sharing the dataset.

Units write their outputs themselves into the dataset folder, so every Ray node must see
the dataset at the same path (shared storage); only the small per-unit info travels back.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Self

from dynahuman_tools.run.executor import _THREAD_VARS, UnitFn, UnitResult


def _call_unit(fn: UnitFn, unit: str) -> object:
    """Run one unit on a Ray worker; its exception comes back as a value so that Ray does
    not retry it (only a dead worker is retried) and the runner records it as that error."""
    try:
        return fn(unit)
    except Exception as e:  # noqa: BLE001 - any unit error is recorded, the rest go on
        return e


class RayExecutor:
    """Runs units as Ray tasks and yields their results as they complete.

    Args:
        workers: CPUs of the local cluster started when `address` and `num_cpus` are not
            given (ignored when joining a cluster, whose size decides the parallelism).
        address: a running cluster (`ray://host:10001`, `host:6379` or `auto`); default:
            start a local cluster for this process.
        num_cpus: CPUs of the local cluster (default `workers`).
        max_retries: times a unit is re-run when its worker process dies (killed, out of
            memory, native crash); a unit that raises is reported at once, not retried.
        num_gpus_per_unit: GPUs each unit reserves (fractions share a GPU).
        threads_per_worker: numeric-library threads per unit (like `LocalExecutor`), so the
            units sharing a node do not oversubscribe its cores.

    `close()` shuts Ray down only if this executor initialised it.
    """

    def __init__(
        self,
        workers: int = 1,
        *,
        address: str | None = None,
        num_cpus: int | None = None,
        max_retries: int = 2,
        num_gpus_per_unit: float = 0,
        threads_per_worker: int = 1,
    ):
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # never phone home
        import ray

        self.max_retries = int(max_retries)
        self.num_gpus_per_unit = float(num_gpus_per_unit)
        self.threads_per_worker = max(1, int(threads_per_worker))
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            local = {} if address else {"num_cpus": int(num_cpus or max(1, int(workers)))}
            ray.init(
                address=address,
                include_dashboard=False,
                log_to_driver=False,
                ignore_reinit_error=True,
                runtime_env={"env_vars": self._worker_env()},
                **local,
            )
        self._task = ray.remote(_call_unit)

    def map_unordered(self, fn: UnitFn, units: list[str]) -> Iterator[UnitResult]:
        return self._map(fn, units)

    def close(self) -> None:
        import ray

        if self._owns_ray and ray.is_initialized():
            ray.shutdown()
        self._owns_ray = False

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _map(self, fn: UnitFn, units: list[str]) -> Iterator[UnitResult]:
        import ray

        task = self._task.options(
            num_cpus=self.threads_per_worker,
            num_gpus=self.num_gpus_per_unit,
            max_retries=self.max_retries,
            retry_exceptions=False,
        )
        fn_ref = ray.put(fn)  # shipped once, not once per unit
        pending = {task.remote(fn_ref, unit): unit for unit in units}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    yield pending.pop(ref), self._outcome(ref)
        finally:
            for ref in pending:  # interrupted or closed early: stop the units still queued
                ray.cancel(ref, force=True)

    def _outcome(self, ref) -> object:
        import ray

        try:
            return ray.get(ref)
        except ray.exceptions.RayError as e:
            return RuntimeError(
                f"the unit could not be computed on the Ray cluster after "
                f"{self.max_retries} retries ({type(e).__name__}: {e})"
            )

    def _worker_env(self) -> dict[str, str]:
        env = {k: str(self.threads_per_worker) for k in _THREAD_VARS}
        env["RAY_USAGE_STATS_ENABLED"] = "0"
        # Workers import the unit functions by module name, like the driver does.
        if os.environ.get("PYTHONPATH"):
            env["PYTHONPATH"] = os.pathsep.join(
                os.path.abspath(p) for p in os.environ["PYTHONPATH"].split(os.pathsep) if p
            )
        return env
