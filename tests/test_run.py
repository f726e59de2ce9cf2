"""The stage runner: skipping, failures, crash resume, Ctrl-C, process pool, pluggable executors."""

from __future__ import annotations

import functools
import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from dynahuman_tools.camera import look_at
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.io import write_bytes
from dynahuman_tools.run import LocalExecutor, make_executor, register_executor, run_stage

REPO = Path(__file__).resolve().parents[1]
UNITS = [str(i) for i in range(10)]


def square_unit(
    out_dir: str, log: str, unit: str, *, fail=(), interrupt=None, die=None, sleep=0.0
) -> dict:
    """Write `<unit>.txt` holding unit²; log the unit once its file is complete."""
    if unit in fail:
        raise ValueError(f"bad unit {unit}")
    if unit == interrupt:
        raise KeyboardInterrupt
    if unit == die:
        os._exit(3)
    time.sleep(sleep)
    value = int(unit) ** 2
    write_bytes(Path(out_dir) / f"{unit}.txt", str(value).encode())
    with open(log, "a") as f:
        f.write(unit + "\n")
    return {"value": value, "threads": os.environ.get("OMP_NUM_THREADS"), "pid": os.getpid()}


def returns_a_number(unit: str) -> int:
    return 5


@pytest.fixture
def dataset(tmp_path) -> Dataset:
    cam = look_at("cam0", [0, -3, 1], [0, 0, 1], [0, 0, 1], focal=40.0, width=16, height=12)
    return Dataset.create(
        tmp_path / "ds",
        subject="s",
        fps=25,
        frames=[0, 1],
        cameras={"cam0": cam},
        source={},
        up_axis="+z",
    )


def unit_fn(dataset: Dataset, **kw):
    out = dataset.stage_dir("recon")
    return functools.partial(square_unit, str(out), str(dataset.root / "log.txt"), **kw)


def computed(dataset: Dataset) -> list[str]:
    log = dataset.root / "log.txt"
    return log.read_text().split() if log.exists() else []


def outputs(dataset: Dataset, stage: str = "recon") -> dict[str, str]:
    return {p.stem: p.read_text() for p in sorted(dataset.stage_dir(stage).glob("*.txt"))}


def run(dataset, fn, **kw):
    return run_stage(
        dataset, "recon", UNITS, fn, params=kw.pop("params", {"p": 1}), progress=False, **kw
    )


def test_runs_all_units_then_skips_them(dataset):
    (dataset.stage_dir("recon") / "sub").mkdir(parents=True)
    (dataset.stage_dir("recon") / "sub" / ".tmp-stray.txt").write_text("half")
    report = run(dataset, unit_fn(dataset))
    assert (report.done, report.skipped, report.failed, report.ok) == (10, 0, {}, True)
    assert outputs(dataset) == {u: str(int(u) ** 2) for u in UNITS}
    assert not list(dataset.root.rglob(".tmp-*"))
    rec = Dataset.open(dataset.root).stage("recon")
    assert rec["status"] == "done" and sorted(rec["units_done"]) == sorted(UNITS)
    assert rec["unit_info"]["7"]["value"] == 49 and rec["units_total"] == 10

    again = run(dataset, unit_fn(dataset))
    assert (again.done, again.skipped) == (0, 10)
    assert sorted(computed(dataset)) == sorted(UNITS)  # nothing recomputed


def test_stray_temps_in_output_dirs_are_removed(dataset):
    stray = dataset.root / "images" / "cam0" / ".tmp-killed.jpg"
    stray.parent.mkdir(parents=True)
    stray.write_bytes(b"half")
    run(dataset, unit_fn(dataset), output_dirs=[dataset.root / "images"])
    assert not stray.exists()


def test_failed_units_are_recorded_and_retried(dataset):
    report = run(dataset, unit_fn(dataset, fail=("3", "8")))
    assert report.failed == {"3": "ValueError: bad unit 3", "8": "ValueError: bad unit 8"}
    assert report.done == 8 and not report.ok
    rec = Dataset.open(dataset.root).stage("recon")
    assert rec["status"] == "failed" and rec["failed_units"] == report.failed
    assert rec["reason"].startswith("2 of 10 units failed; first: 3: ValueError: bad unit 3")

    retry = run(dataset, unit_fn(dataset))
    assert (retry.done, retry.skipped, retry.failed) == (2, 8, {})
    assert sorted(computed(dataset)) == sorted(UNITS)
    assert Dataset.open(dataset.root).stage("recon")["status"] == "done"


def test_bad_return_value_is_a_unit_failure(dataset):
    report = run(dataset, returns_a_number)
    assert set(report.failed.values()) == {
        "the unit function returned a int, expected a dict or None"
    }


def test_params_change_recomputes_and_says_so(dataset):
    run(dataset, unit_fn(dataset))
    report = run(dataset, unit_fn(dataset), params={"p": 2})
    assert (report.done, report.skipped) == (10, 0)
    assert "p: 1 → 2" in report.note and "10 finished units will be recomputed" in report.note
    kept = run(dataset, unit_fn(dataset), params={"p": 3}, keep_units=True)
    assert (kept.done, kept.skipped, kept.note) == (0, 10, None)


CRASHING_RUN = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.io import atomic_path
    from dynahuman_tools.run import run_stage

    root, kill_after = Path(sys.argv[1]), int(sys.argv[2])
    finished = []

    def unit(u):
        with atomic_path(root / "recon" / f"{u}.txt") as tmp:
            tmp.write_text("half")
            if len(finished) == kill_after:
                os.kill(os.getpid(), signal.SIGKILL)  # mid-write of this unit
            tmp.write_text(str(int(u) ** 2))
        finished.append(u)
        with open(root / "log.txt", "a") as f:
            f.write(u + "\\n")
        return {"value": int(u) ** 2}

    ds = Dataset.open(root)
    ds.flush_interval_s = 0
    run_stage(ds, "recon", [str(i) for i in range(10)], unit, params={"p": 1}, progress=False)
""")


def test_resume_after_kill_9(dataset):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-c", CRASHING_RUN, str(dataset.root), "4"],
        check=False,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    crashed = Dataset.open(dataset.root)  # the manifest is valid after the kill
    assert crashed.stage("recon")["status"] == "running"
    assert crashed.units_done("recon") == {"0", "1", "2", "3"}
    assert len(list(dataset.stage_dir("recon").glob(".tmp-*"))) == 1  # the killed unit's temp

    report = run(crashed, unit_fn(crashed))
    assert (report.done, report.skipped) == (6, 4)
    assert outputs(crashed) == {u: str(int(u) ** 2) for u in UNITS}
    assert sorted(computed(crashed)) == sorted(UNITS)  # every unit completed exactly once
    assert not list(dataset.root.rglob(".tmp-*"))
    assert Dataset.open(dataset.root).stage("recon")["status"] == "done"


def test_keyboard_interrupt_keeps_finished_units(dataset):
    dataset.flush_interval_s = 3600  # the interrupt itself must flush
    with pytest.raises(KeyboardInterrupt):
        run(dataset, unit_fn(dataset, interrupt="4"))
    rec = Dataset.open(dataset.root).stage("recon")
    assert rec["status"] == "interrupted" and sorted(rec["units_done"]) == ["0", "1", "2", "3"]
    report = run(dataset, unit_fn(dataset))
    assert (report.done, report.skipped) == (6, 4)


def test_process_pool_gives_the_same_outputs(dataset):
    inline = run_stage(
        dataset,
        "a",
        UNITS,
        functools.partial(
            square_unit, str(dataset.stage_dir("a")), str(dataset.root / "log_a.txt")
        ),
        params={},
        progress=False,
    )
    threads_before = os.environ.get("OMP_NUM_THREADS")
    pooled = run_stage(
        dataset,
        "b",
        UNITS,
        functools.partial(
            square_unit, str(dataset.stage_dir("b")), str(dataset.root / "log_b.txt")
        ),
        params={},
        workers=2,
        progress=False,
    )
    assert inline.ok and pooled.ok and pooled.done == 10
    assert outputs(dataset, "a") == outputs(dataset, "b")
    info_a = Dataset.open(dataset.root).stage("a")["unit_info"]
    info_b = Dataset.open(dataset.root).stage("b")["unit_info"]
    assert {u: i["value"] for u, i in info_a.items()} == {u: i["value"] for u, i in info_b.items()}
    assert {i["pid"] for i in info_a.values()} == {os.getpid()}
    pids = {i["pid"] for i in info_b.values()}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert {i["threads"] for i in info_b.values()} == {"1"}  # workers do not oversubscribe
    assert os.environ.get("OMP_NUM_THREADS") == threads_before
    assert multiprocessing.active_children() == []


def test_process_pool_survives_failing_and_dying_units(dataset):
    report = run(dataset, unit_fn(dataset, fail=("2",), die="5"), workers=2)
    assert report.failed["2"] == "ValueError: bad unit 2"
    broken = {u for u, m in report.failed.items() if "worker process died" in m}
    assert "5" in broken and len(broken) <= 4  # at most the units in flight (2 per worker)
    assert report.done + len(report.failed) == 10
    retry = run(dataset, unit_fn(dataset))
    assert retry.ok and retry.done == len(report.failed)
    assert outputs(dataset) == {u: str(int(u) ** 2) for u in UNITS}


def test_process_pool_interrupt_stops_workers(dataset):
    with pytest.raises(KeyboardInterrupt):
        run(dataset, unit_fn(dataset, interrupt="3"), workers=2)
    assert Dataset.open(dataset.root).stage("recon")["status"] == "interrupted"
    assert multiprocessing.active_children() == []


POOL_RUN = textwrap.dedent("""
    import functools, signal, sys
    # A shell runs background jobs with SIGINT ignored, and Python then keeps it ignored;
    # a terminal's Ctrl-C is what this test simulates, so restore Python's handler.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.path.insert(0, sys.argv[2])
    from test_run import square_unit
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.run import run_stage

    ds = Dataset.open(sys.argv[1])
    out, log = str(ds.stage_dir("recon")), str(ds.root / "log.txt")
    fn = functools.partial(square_unit, out, log, sleep=0.4)
    if __name__ == "__main__":
        run_stage(ds, "recon", [str(i) for i in range(40)], fn, params={"p": 1}, workers=2,
                  progress=False)
""")


def test_ctrl_c_stops_a_pool_promptly(dataset, tmp_path):
    script = tmp_path / "pool_run.py"
    script.write_text(POOL_RUN)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, str(script), str(dataset.root), str(Path(__file__).parent)],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 60
    while len(computed(dataset)) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # to the runner and its workers, as a terminal's Ctrl-C
    start = time.monotonic()
    _, stderr = proc.communicate(timeout=60)
    # Generous: a loaded 2-core machine takes seconds just to reap the workers. The unit
    # count below is what shows that the remaining units were not computed.
    assert time.monotonic() - start < 30
    assert stderr.count("KeyboardInterrupt") == 1 and "SpawnProcess" not in stderr, stderr
    rec = Dataset.open(dataset.root).stage("recon")
    assert rec["status"] == "interrupted" and 3 <= len(rec["units_done"]) < 40
    assert set(rec["units_done"]) <= set(computed(dataset))


def test_unpicklable_function_is_refused_for_a_pool(dataset):
    with pytest.raises(TypeError, match="top-level function or a functools.partial"):
        run(dataset, lambda unit: None, workers=2)


class ReversedExecutor:
    """A minimal third-party executor: runs units in reverse order, in process."""

    def __init__(self, workers: int = 1):
        self.closed = False

    def map_unordered(self, fn, units):
        for unit in reversed(units):
            yield unit, fn(unit)

    def close(self):
        self.closed = True


def test_executors_are_pluggable(dataset):
    register_executor("reversed", ReversedExecutor)
    executor = make_executor("reversed")
    report = run(dataset, unit_fn(dataset), executor=executor)
    assert report.done == 10 and computed(dataset) == UNITS[::-1]
    assert not executor.closed  # the caller's executor is the caller's to close
    assert isinstance(make_executor("local", workers=2), LocalExecutor)
    with pytest.raises(ValueError, match="unknown executor 'nope'; available: local"):
        make_executor("nope")


def test_inline_executor_yields_errors_instead_of_raising():
    results = dict(LocalExecutor(1).map_unordered(lambda u: 1 / int(u), ["0", "2"]))
    assert isinstance(results["0"], ZeroDivisionError) and results["2"] == 0.5
    assert np.isclose(results["2"], 0.5)
