"""`RayExecutor` on a local 2-CPU Ray cluster: same outputs as the local executor, killed
workers retried, unit errors reported, finished units not recomputed."""

from __future__ import annotations

import functools
import os
import shutil
import signal
import sys
import time
import uuid
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from dynahuman_tools.dataset import Dataset  # noqa: E402
from dynahuman_tools.errors import StageError  # noqa: E402
from dynahuman_tools.recon.frame import ReconConfig  # noqa: E402
from dynahuman_tools.recon.stage import STAGE, mask_agreement_summary, reconstruct, reconstruct_unit  # noqa: E402
from dynahuman_tools.run import make_executor, run_stage  # noqa: E402

# Ray workers cannot import this test module by name; ship its functions by value.
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])

CONFIG = ReconConfig(points=4000)


@pytest.fixture(scope="module")
def ray_executor():
    executor = make_executor("ray", workers=2, max_retries=2)
    yield executor
    executor.close()
    assert not ray.is_initialized()


def _counted(marks: str, kill_unit: str | None, kill_times: int, fn, unit: str):
    """Run `fn(unit)`, leaving one file per execution in `marks`; SIGKILL this worker the
    first `kill_times` times it runs `kill_unit` (before computing anything)."""
    folder = Path(marks)
    (folder / f"run-{unit}-{uuid.uuid4().hex}").touch()
    if unit == kill_unit and len(list(folder.glob(f"kill-{unit}-*"))) < kill_times:
        (folder / f"kill-{unit}-{uuid.uuid4().hex}").touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return fn(unit)


def _runs(marks: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    for path in marks.glob("run-*"):
        unit = path.name.split("-")[1]
        counts[unit] = counts.get(unit, 0) + 1
    return counts


def _failing(unit: str) -> dict:
    if unit == "b":
        raise StageError("unit b is broken", path="/data/b.ply", fix="replace it")
    return {"unit": unit}


def _slow(unit: str) -> None:
    time.sleep(0.2)


def _recon_files(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((root / STAGE).glob("*.ply"))}


def _copy(src: Path, dst: Path) -> Dataset:
    shutil.copytree(src, dst)
    return Dataset.open(dst)


@pytest.fixture(scope="module")
def local_recon(synth_test_dataset, tmp_path_factory) -> dict[str, bytes]:
    ds = _copy(synth_test_dataset, tmp_path_factory.mktemp("local") / "ds")
    assert reconstruct(ds, CONFIG, progress=False).ok
    return _recon_files(ds.root)


def test_reconstruct_on_ray_equals_the_local_run(ray_executor, synth_test_dataset, local_recon, tmp_path):
    ds = _copy(synth_test_dataset, tmp_path / "ds")
    report = reconstruct(ds, CONFIG, executor=ray_executor, progress=False)
    assert report.ok and report.done == len(ds.frames)
    assert len(local_recon) == len(ds.frames)
    assert _recon_files(ds.root) == local_recon  # byte for byte
    assert Dataset.open(ds.root).stage(STAGE)["status"] == "done"


def test_killed_worker_is_retried_and_finished_units_are_not_recomputed(
    ray_executor, synth_test_dataset, local_recon, tmp_path
):
    ds = _copy(synth_test_dataset, tmp_path / "ds")
    marks = tmp_path / "marks"
    marks.mkdir()
    units = [f"{f:06d}" for f in ds.frames]
    victim = units[len(units) // 2]
    fn = functools.partial(
        _counted, str(marks), victim, 1, functools.partial(reconstruct_unit, str(ds.root), CONFIG.to_dict())
    )

    def run():
        return run_stage(ds, STAGE, units, fn, params=CONFIG.to_dict(), executor=ray_executor,
                         progress=False, finalize=mask_agreement_summary)

    report = run()
    assert report.ok and report.done == len(units)
    assert _runs(marks) == {u: 2 if u == victim else 1 for u in units}  # one retry after the kill
    assert _recon_files(ds.root) == local_recon
    assert not list((ds.root / STAGE).glob(".tmp-*"))

    again = run()
    assert again.ok and again.done == 0 and again.skipped == len(units)
    assert _runs(marks) == {u: 2 if u == victim else 1 for u in units}  # nothing recomputed


def test_a_unit_whose_worker_always_dies_is_reported_after_bounded_retries(ray_executor, tmp_path):
    fn = functools.partial(_counted, str(tmp_path), "x", 99, _failing)
    results = dict(ray_executor.map_unordered(fn, ["a", "x"]))
    assert results["a"] == {"unit": "a"}
    assert isinstance(results["x"], RuntimeError)
    assert "after 2 retries" in str(results["x"]) and "WorkerCrashedError" in str(results["x"])
    assert _runs(tmp_path) == {"a": 1, "x": 3}  # first try + max_retries


def test_a_raising_unit_is_reported_as_its_error_without_retries(ray_executor, tmp_path):
    fn = functools.partial(_counted, str(tmp_path), None, 0, _failing)
    results = dict(ray_executor.map_unordered(fn, ["a", "b", "c"]))
    assert results["a"] == {"unit": "a"} and results["c"] == {"unit": "c"}
    assert isinstance(results["b"], StageError)
    assert "unit b is broken" in str(results["b"]) and "/data/b.ply" in str(results["b"])
    assert _runs(tmp_path) == {"a": 1, "b": 1, "c": 1}


def test_closing_the_results_early_cancels_the_queued_units(ray_executor, tmp_path):
    fn = functools.partial(_counted, str(tmp_path), None, 0, _slow)
    results = ray_executor.map_unordered(fn, [f"u{i}" for i in range(40)])
    next(results)
    results.close()
    assert sum(_runs(tmp_path).values()) < 40


def test_cli_reconstruct_with_executor_ray(ray_executor, synth_test_dataset, local_recon, tmp_path):
    import typer
    from typer.testing import CliRunner

    from cli.reconstruct import register

    app = typer.Typer()
    register(app)
    app.command("noop")(lambda: None)
    ds = _copy(synth_test_dataset, tmp_path / "ds")
    result = CliRunner().invoke(app, ["reconstruct", str(ds.root), "--points", "4000", "--executor", "ray"])
    assert result.exit_code == 0, result.output
    assert _recon_files(ds.root) == local_recon
    assert ray.is_initialized()  # the CLI joined the running Ray and left it running

    refused = CliRunner().invoke(app, ["reconstruct", str(ds.root), "--address", "auto"])
    assert refused.exit_code != 0 and "--address needs --executor ray" in refused.output
