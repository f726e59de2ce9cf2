"""Crash safety: every stage, and a GGD training run, SIGKILLed mid-run and re-run gives
the outputs of an uninterrupted run, with no temp files left behind.

The killed runs are subprocesses running this file as a script (`__main__` below). Their
units run in-process through `_PacedExecutor`, which waits a moment after each unit so
that the kill lands after at least one unit finished and before the stage is done.
Outputs are compared byte for byte: every stage is deterministic given its inputs (same
code, same thread count), so a recomputed unit writes the same bytes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
STAGES = ("ingest", "reconstruct", "markers", "track", "deform", "embed-textures")
# stage → (manifest record name, folders its units write, relative to the dataset root)
OUTPUTS = {
    "ingest": ("ingest", ("images", "masks")),
    "reconstruct": ("recon", ("recon",)),
    "markers": ("markers", ("markers",)),
    "track": ("track", ("track",)),
    "deform": ("deform", ("deform",)),
    "embed-textures": ("textures", ("textures",)),
}
PACE_S = 0.6


class _PacedExecutor:
    """Runs units in this process, sleeping `pace_s` after each finished unit."""

    def __init__(self, pace_s: float):
        self.pace_s = pace_s

    def map_unordered(self, fn, units: list[str]) -> Iterator[tuple[str, object]]:
        for unit in units:
            try:
                result = fn(unit)
            except Exception as e:  # noqa: BLE001 - reported like LocalExecutor does
                result = e
            yield unit, result
            time.sleep(self.pace_s)

    def close(self) -> None:
        pass


def run_stage_named(stage: str, capture: Path, root: Path, executor=None):
    """Run one stage with the tiny settings every run in this file shares."""
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.deform import DeformConfig, run_deform
    from dynahuman_tools.ingest import ingest
    from dynahuman_tools.markers import MarkersConfig, run_markers
    from dynahuman_tools.recon.frame import ReconConfig
    from dynahuman_tools.recon.stage import reconstruct
    from dynahuman_tools.texture.stage import EmbedConfig, run_embed_textures
    from dynahuman_tools.track import TrackConfig, track

    if stage == "ingest":
        return ingest(capture, root, format="easymocap", frames="0:4", executor=executor, progress=False)
    ds = Dataset.open(root)
    calls = {
        "reconstruct": lambda: reconstruct(ds, ReconConfig(voxel=0.016, points=4000), executor=executor, progress=False),
        "markers": lambda: run_markers(ds, MarkersConfig(detector="gt"), executor=executor, progress=False),
        "track": lambda: track(ds, TrackConfig(step1_iterations=40, step2_rounds=1, step3_rounds=1),
                               executor=executor, progress=False),
        "deform": lambda: run_deform(ds, DeformConfig(chunk_frames=3, chunk_overlap=1, points_per_frame=3000, rounds=2, cg_iterations=20), executor=executor,
                                     progress=False),
        "embed-textures": lambda: run_embed_textures(ds, EmbedConfig(resolution=32, views=4),
                                                     executor=executor, progress=False),
    }
    return calls[stage]()


def _files(root: Path, folders: tuple[str, ...]) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for folder in folders
        for p in sorted((root / folder).rglob("*"))
        if p.is_file()
    }


def _stray_temps(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.name.startswith(".tmp-")]


def _spawn(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, __file__, *args], env=env, cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _kill_when(proc: subprocess.Popen, ready, timeout_s: float = 120.0) -> None:
    """SIGKILL `proc` as soon as `ready()` holds; fail if it exits first."""
    deadline = time.monotonic() + timeout_s
    while not ready():
        if proc.poll() is not None:
            pytest.fail(f"the run ended (rc {proc.returncode}) before it could be killed:\n"
                        f"{proc.stderr.read().decode()[-3000:]}")
        assert time.monotonic() < deadline, "the run never reached the kill point"
        time.sleep(0.02)
    time.sleep(PACE_S / 3)  # into the pause or the next unit, wherever it is
    assert proc.poll() is None, "the run finished before the kill"
    proc.kill()
    proc.wait()
    proc.stderr.close()


def _drop_stage(root: Path, record: str, folders: tuple[str, ...]) -> None:
    """Make `root` look as if the stage never ran (the stages before it stay done)."""
    for folder in folders:
        shutil.rmtree(root / folder, ignore_errors=True)
    manifest = json.loads((root / "dataset.json").read_text())
    manifest["stages"].pop(record, None)
    (root / "dataset.json").write_text(json.dumps(manifest, indent=2))


@pytest.fixture(scope="module")
def reference(synth_test_capture, tmp_path_factory) -> Path:
    """One uninterrupted run of every stage."""
    root = tmp_path_factory.mktemp("crash_reference") / "ds"
    for stage in STAGES:
        run_stage_named(stage, synth_test_capture, root)
    return root


@pytest.mark.parametrize("stage", STAGES)
def test_stage_killed_mid_run_resumes_to_identical_outputs(stage, reference, synth_test_capture, tmp_path):
    from dynahuman_tools.dataset import Dataset

    record, folders = OUTPUTS[stage]
    root = tmp_path / "ds"
    if stage != "ingest":
        shutil.copytree(reference, root)
        _drop_stage(root, record, folders)

    proc = _spawn("stage", stage, str(synth_test_capture), str(root))
    _kill_when(proc, lambda: bool(_file_names(root, folders)))
    cut = Dataset.open(root).stage(record)
    assert cut is None or cut["status"] == "running"  # killed: never marked finished

    run_stage_named(stage, synth_test_capture, root)
    assert Dataset.open(root).stage(record)["status"] == "done"
    assert not _stray_temps(root)
    got, want = _files(root, folders), _files(reference, folders)
    assert sorted(got) == sorted(want)
    assert [name for name in want if got[name] != want[name]] == []  # byte for byte


def _file_names(root: Path, folders: tuple[str, ...]) -> list[str]:
    return [str(p.relative_to(root)) for folder in folders if (root / folder).is_dir()
            for p in (root / folder).rglob("*") if p.is_file() and not p.name.startswith(".tmp-")]


# ---- training ----------------------------------------------------------------------------
def _ggd_train(capture: Path, dataset: Path, runs: Path, steps: int, *, resume: bool = False,
               checkpoint_every: int = 100):
    from avatardyn_models.ggd.data import GGDSource
    from avatardyn_models.ggd.model import GGDConfig
    from avatardyn_models.ggd.train import TrainConfig, train_ggd

    source = GGDSource.open(dataset, textures=capture / "gt" / "textures", body_source="gt")
    config = TrainConfig(name="crash", runs_dir=str(runs), steps=steps, lr=3e-3, views=2, val_cameras=1,
                         image_scale=0.5, log_every=1, checkpoint_every=checkpoint_every, val_every=1000,
                         val_images=1, val_frame_step=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return train_ggd([source], GGDConfig(resolution=32, base_channels=32, channel_mults=[1, 2]), config,
                         resume=resume, progress=False)


def _latest_step(run: Path) -> int:
    try:
        return int(json.loads((run / "latest.json").read_text())["step"])
    except (OSError, ValueError, KeyError):
        return 0


@pytest.mark.slow
def test_training_killed_mid_run_resumes_to_the_uninterrupted_loss(synth_test_capture, synth_test_dataset,
                                                                   tmp_path):
    runs = tmp_path / "killed"
    proc = _spawn("ggd", str(synth_test_capture), str(synth_test_dataset), str(runs))
    _kill_when(proc, lambda: _latest_step(runs / "crash") >= 1)
    step = _latest_step(runs / "crash")
    resumed = _ggd_train(synth_test_capture, synth_test_dataset, runs, step + 1, resume=True)
    assert resumed.resumed_from == step
    straight = _ggd_train(synth_test_capture, synth_test_dataset, tmp_path / "straight", step + 1)
    assert resumed.last_loss == straight.last_loss  # bit for bit
    assert not _stray_temps(runs)


if __name__ == "__main__":
    kind, *args = sys.argv[1:]
    if kind == "stage":
        stage, capture, root = args
        run_stage_named(stage, Path(capture), Path(root), executor=_PacedExecutor(PACE_S))
    else:
        capture, dataset, runs = map(Path, args)
        _ggd_train(capture, dataset, runs, steps=200, checkpoint_every=1)
