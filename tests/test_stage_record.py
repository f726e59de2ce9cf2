"""A stage's record never outlives its files, and one stage runs in one process at a time.

A unit recorded done whose files are missing, cut short or unreadable is computed again
and named with the reason; a record never counts more units done than it has; a second
process on the same stage is told who runs it (or waits with `wait`), and a killed
holder leaves no lock behind.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dynahuman_tools.camera import look_at
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import write_bytes, write_npz
from dynahuman_tools.run import run_stage, stage_lock
from dynahuman_tools.run.outputs import damage, output_sizes

REPO = Path(__file__).resolve().parents[1]
UNITS = [str(i) for i in range(5)]


# ---- the real stages on the synthetic test capture ----------------------------------------
def _fast_recon():
    from dynahuman_tools.recon.frame import ReconConfig

    return ReconConfig(voxel=0.016, points=4000)


def _fast_track():
    from dynahuman_tools.track import TrackConfig

    return TrackConfig(step1_iterations=40, step2_rounds=1, step3_rounds=1)


@pytest.fixture(scope="module")
def tracked(synth_test_dataset, tmp_path_factory) -> Path:
    """The synthetic test dataset reconstructed, with GT markers, tracked (fast settings)."""
    from dynahuman_tools.markers import MarkersConfig, run_markers
    from dynahuman_tools.recon.stage import reconstruct
    from dynahuman_tools.track import track

    root = tmp_path_factory.mktemp("stage_record") / "ds"
    shutil.copytree(synth_test_dataset, root)
    ds = Dataset.open(root)
    reconstruct(ds, _fast_recon(), progress=False)
    run_markers(ds, MarkersConfig(detector="gt"), progress=False)
    assert track(ds, _fast_track(), progress=False).ok
    return root


@pytest.fixture
def copied(tracked, tmp_path) -> Dataset:
    return Dataset.open(shutil.copytree(tracked, tmp_path / "ds"))


def test_deleted_recon_file_is_redone_and_reported(copied, tracked, caplog):
    from dynahuman_tools.recon.stage import reconstruct
    from dynahuman_tools.track import track

    (copied.root / "recon" / "000003.ply").unlink()
    report = reconstruct(copied, _fast_recon(), progress=False)
    assert report.redone == {"000003": "recon/000003.ply missing"}
    assert (report.done, report.skipped, report.ok) == (1, 5, True)
    assert "recon: 1 unit redone: 000003 (recon/000003.ply missing)" in caplog.text
    assert (copied.root / "recon/000003.ply").read_bytes() == (tracked / "recon/000003.ply").read_bytes()
    # track then sees every frame's cloud again, and its units stay valid
    result = track(copied, _fast_track(), progress=False)
    assert [r.skipped for r in result.steps.values()] == [1, 1, 1]
    assert result.summary["frames_without_points"] == 0


def test_truncated_recon_file_is_redone(copied, tracked):
    from dynahuman_tools.recon.stage import reconstruct

    path = copied.root / "recon" / "000002.ply"
    whole = (tracked / "recon" / "000002.ply").read_bytes()
    os.truncate(path, 1000)
    report = reconstruct(copied, _fast_recon(), progress=False)
    assert report.redone == {"000002": f"recon/000002.ply is 1000 bytes, {len(whole)} when it was written"}
    assert path.read_bytes() == whole

    # a record from before sizes were kept: the PLY header still tells the file is cut short
    manifest = json.loads((copied.root / "dataset.json").read_text())
    del manifest["stages"]["recon"]["unit_bytes"]
    (copied.root / "dataset.json").write_text(json.dumps(manifest))
    os.truncate(path, 1000)
    again = reconstruct(Dataset.open(copied.root), _fast_recon(), progress=False)
    assert list(again.redone) == ["000002"] and "is cut short (1000 bytes" in again.redone["000002"]
    assert (again.done, again.skipped) == (1, 5) and path.read_bytes() == whole


def test_deleted_track_folder_is_rebuilt_by_dyna_track(copied, tracked):
    from dynahuman_tools.track import track

    shutil.rmtree(copied.root / "track")
    report = track(copied, _fast_track(), progress=False)
    assert report.ok
    assert {step: (r.done, r.skipped) for step, r in report.steps.items()} == {
        "step1": (1, 0), "step2": (1, 0), "step3": (1, 0)}
    assert report.steps["step1"].redone == {"step1": "track/step1.npz missing"}
    assert (copied.root / "track/body.npz").read_bytes() == (tracked / "track/body.npz").read_bytes()
    record = Dataset.open(copied.root).stage("track")
    assert record["status"] == "done" and record["units_total"] == len(record["units_done"]) == 3


def test_dyna_reconstruct_force_recomputes_finished_frames(copied):
    from cli.main import app

    args = ["reconstruct", str(copied.root), "--voxel", "0.016", "--points", "4000", "--frames", "0,1"]
    kept = CliRunner().invoke(app, args)
    assert kept.exit_code == 0, kept.output
    assert "0 done, 2 already finished" in kept.output
    forced = CliRunner().invoke(app, [*args, "--force"])
    assert forced.exit_code == 0, forced.output
    assert "2 done, 0 already finished" in forced.output


# ---- the runner on a tiny dataset ---------------------------------------------------------
@pytest.fixture
def tiny(tmp_path) -> Dataset:
    cam = look_at("cam0", [0, -3, 1], [0, 0, 1], [0, 0, 1], focal=40.0, width=16, height=12)
    return Dataset.create(tmp_path / "ds", subject="s", fps=25, frames=[0, 1], cameras={"cam0": cam},
                          source={}, up_axis="+z")


def write_unit(root: str, unit: str) -> dict:
    """Write `recon/<unit>.txt` holding the unit's square; log the unit."""
    write_bytes(Path(root) / "recon" / f"{unit}.txt", str(int(unit) ** 2).encode())
    with open(Path(root) / "log.txt", "a") as f:
        f.write(unit + "\n")
    return {"value": int(unit) ** 2}


def unit_outputs(root: str, unit: str) -> list[Path]:
    return [Path(root) / "recon" / f"{unit}.txt"]


def computed(ds: Dataset) -> list[str]:
    log = ds.root / "log.txt"
    return log.read_text().split() if log.exists() else []


def run_tiny(ds: Dataset, units=UNITS, **kw):
    root = str(ds.root)
    return run_stage(ds, "recon", units, functools.partial(write_unit, root), params={"p": 1},
                     outputs=functools.partial(unit_outputs, root), progress=False, **kw)


def test_units_done_never_exceed_the_total(tiny):
    # the track pattern: one record, one run_stage call per step with its own units
    steps = {"a": ["a1"], "b": ["b1", "b2"], "c": ["c1"]}
    for names in steps.values():
        run_stage(tiny, "steps", names, lambda u: None, params={}, progress=False)
    record = Dataset.open(tiny.root).stage("steps")
    assert len(record["units_done"]) == 4 and record["units_total"] == 4  # was "4/1"
    # a record written by the old runner ("3/1") is corrected by the next run
    manifest = json.loads((tiny.root / "dataset.json").read_text())
    manifest["stages"]["steps"]["units_total"] = 1
    (tiny.root / "dataset.json").write_text(json.dumps(manifest))
    ds = Dataset.open(tiny.root)
    run_stage(ds, "steps", ["c1"], lambda u: None, params={}, progress=False)
    assert ds.stage("steps")["units_total"] == 4
    # the record itself refuses units beyond its own
    ds.begin_stage("steps", {}, units=["a1", "z9"])
    with pytest.raises(ValueError, match="unit 'q' is not one of"):
        ds.mark_units_done("steps", ["z9", "q"])
    ds.begin_stage("counted", {}, units_total=1)
    with pytest.raises(ValueError, match="2 units done of 1"):
        ds.mark_units_done("counted", ["x", "y"])
    assert ds.units_done("counted") == set()


def test_force_recomputes_every_unit(tiny):
    run_tiny(tiny)
    forced = run_tiny(tiny, force=True)
    assert (forced.done, forced.skipped) == (5, 0) and "forced; 5 finished units" in forced.note
    assert sorted(computed(tiny)) == sorted(UNITS * 2)


def test_unit_sizes_are_recorded_and_checked(tiny):
    run_tiny(tiny)
    record = Dataset.open(tiny.root).stage("recon")
    assert record["unit_bytes"] == {"0": [1], "1": [1], "2": [1], "3": [1], "4": [2]}
    (tiny.root / "recon" / "4.txt").write_text("1")  # rewritten by someone else, 1 byte
    (tiny.root / "recon" / "2.txt").write_text("")
    report = run_tiny(tiny)
    assert report.redone == {"2": "recon/2.txt empty", "4": "recon/4.txt is 1 bytes, 2 when it was written"}
    assert (tiny.root / "recon" / "4.txt").read_text() == "16"


def test_a_unit_that_does_not_write_its_outputs_fails(tiny):
    report = run_stage(tiny, "recon", ["0"], lambda u: None, params={}, progress=False,
                       outputs=functools.partial(unit_outputs, str(tiny.root)))
    assert "recon/0.txt: the unit finished without writing this file" in report.failed["0"]
    assert tiny.units_done("recon") == set()


def test_dyna_run_refuses_to_force_an_unknown_stage(tiny):
    from dynahuman_tools.run.pipeline import PipelineOptions, run_pipeline

    with pytest.raises(StageError, match="--force 'ingest' is not a stage that can be forced"):
        run_pipeline(tiny.root, None, PipelineOptions(force=("ingest",)))


def test_damage_finds_cut_and_foreign_files(tmp_path):
    import cv2

    from dynahuman_tools.recon.ply import write_point_cloud
    from dynahuman_tools.recon.surface import PointCloud

    rng = np.random.default_rng(0)
    pts = rng.random((50, 3), dtype=np.float32)
    write_point_cloud(tmp_path / "a.ply", PointCloud(pts, pts, np.zeros((50, 3), np.uint8)))
    write_npz(tmp_path / "a.npz", x=np.arange(1000))
    cv2.imwrite(str(tmp_path / "a.png"), (rng.random((8, 8)) * 255).astype(np.uint8))
    for name in ("a.ply", "a.npz", "a.png"):
        path = tmp_path / name
        assert damage([path], output_sizes([path]), tmp_path) is None
        assert damage([path], None, tmp_path) is None
        os.truncate(path, path.stat().st_size - 20)
        assert damage([path], None, tmp_path).startswith(f"{name} ")  # cut short, even unrecorded
    (tmp_path / "b.npz").write_bytes(b"not a zip at all")
    assert "not a readable .npz" in damage([tmp_path / "b.npz"], None, tmp_path)
    assert damage([tmp_path / "c.exr"], [10], tmp_path) == "c.exr missing"
    write_npz(tmp_path / "d.npz", x=np.arange(3))
    assert damage([tmp_path / "d.npz"], [1, 2], tmp_path) is None  # sizes of another layout: ignored


# ---- one process per stage ---------------------------------------------------------------
HOLD = textwrap.dedent("""
    import sys, time
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.run import stage_lock

    with stage_lock(Dataset.open(sys.argv[1]), "recon"):
        print("locked", flush=True)
        time.sleep(float(sys.argv[2]))
""")

SLOW_RUN = textwrap.dedent("""
    import functools, sys, time
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.run import run_stage
    from tests.test_stage_record import UNITS, unit_outputs, write_unit

    def slow(root, unit):
        print("running", flush=True)
        time.sleep(0.2)
        return write_unit(root, unit)

    root = sys.argv[1]
    run_stage(Dataset.open(root), "recon", UNITS, functools.partial(slow, root), params={"p": 1},
              outputs=functools.partial(unit_outputs, root), progress=False)
""")


def _spawn(script: str, *args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", script, *args], env=env, cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    line = proc.stdout.readline()
    assert line.strip() in ("locked", "running"), proc.stderr.read()
    return proc


def test_a_second_process_is_told_who_runs_the_stage(tiny):
    holder = _spawn(HOLD, str(tiny.root), "60")
    try:
        with pytest.raises(StageError) as caught:
            run_tiny(tiny)
        assert f"stage 'recon' is already running in another process (pid {holder.pid} on host" in str(caught.value)
        assert caught.value.path == tiny.root / ".locks" / "recon.lock"
        assert "pass --wait" in str(caught.value) and computed(tiny) == []
        cli = subprocess.run([sys.executable, "-m", "cli.main", "reconstruct", str(tiny.root)], cwd=REPO,
                             env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
                             timeout=120)
        assert cli.returncode == 2, cli.stderr
        assert f"already running in another process (pid {holder.pid}" in cli.stderr
    finally:
        holder.kill()
        holder.wait()


def test_wait_waits_for_the_other_process_then_keeps_its_work(tiny):
    ds = Dataset.open(tiny.root)  # opened while the other process runs the stage
    other = _spawn(SLOW_RUN, str(tiny.root))
    start = time.monotonic()
    report = run_tiny(ds, wait=True)
    assert time.monotonic() - start > 0.4  # the other run's remaining units
    assert other.wait(timeout=60) == 0, other.stderr.read()
    assert (report.done, report.skipped) == (0, 5)
    assert sorted(computed(tiny)) == sorted(UNITS)  # every unit computed once, by the other process
    assert Dataset.open(tiny.root).stage("recon")["status"] == "done"


def test_a_killed_holder_leaves_no_stale_lock(tiny):
    holder = _spawn(HOLD, str(tiny.root), "60")
    holder.kill()
    holder.wait()
    lock = tiny.root / ".locks" / "recon.lock"
    assert json.loads(lock.read_text())["pid"] == holder.pid  # the file stays, the lock does not
    start = time.monotonic()
    report = run_tiny(tiny)
    assert report.done == 5 and time.monotonic() - start < 5
    assert ".locks" not in [s["name"] for s in Dataset.open(tiny.root).describe()["stages"]]


def test_the_lock_is_reentrant_within_a_process(tiny):
    with stage_lock(tiny, "recon") as path:
        report = run_tiny(tiny)  # a stage function holding its lock around run_stage
        assert report.done == 5 and path.is_file()
    holder = _spawn(HOLD, str(tiny.root), "0")  # released: another process gets it at once
    assert holder.wait(timeout=60) == 0
