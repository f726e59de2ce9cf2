"""The on-disk dataset: create/open, refusal rules, manifest checks, images, stage records."""

from __future__ import annotations

import json
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dynahuman_tools.camera import look_at
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.dataset import images as dataset_images
from dynahuman_tools.errors import DatasetError

W, H = 32, 24


def ring_cameras(n: int = 3, radius: float = 3.0) -> dict:
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return {
        f"cam{i}": look_at(
            f"cam{i}",
            [radius * np.cos(a), radius * np.sin(a), 1.5],
            [0, 0, 1],
            [0, 0, 1],
            focal=40.0,
            width=W,
            height=H,
        )
        for i, a in enumerate(angles)
    }


def make_dataset(root: Path, **overrides) -> Dataset:
    kw = {
        "subject": "s1",
        "fps": 30,
        "frames": [3, 4, 5, 7],
        "cameras": ring_cameras(),
        "source": {"layout": "folders", "path": "/captures/s1"},
        "up_axis": "z",
    }
    kw.update(overrides)
    return Dataset.create(root, **kw)


def snapshot(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def edit_manifest(root: Path, edit) -> None:
    data = json.loads((root / "dataset.json").read_text())
    edit(data)
    (root / "dataset.json").write_text(json.dumps(data))


def test_create_open_round_trip(tmp_path):
    root = tmp_path / "ds"
    cams = ring_cameras()
    ds = make_dataset(root, cameras=cams)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    mask = rng.random((H, W)) > 0.5
    ds.write_image("cam1", 5, rgb, ext=".png")
    yy, xx = np.mgrid[0:H, 0:W]
    smooth = np.stack([xx * 8, yy * 10, np.full_like(xx, 40)], axis=-1).astype(np.uint8)
    ds.write_image("cam0", 3, smooth, quality=100)
    ds.write_mask("cam1", 5, mask)

    again = Dataset.open(root)
    m = json.loads((root / "dataset.json").read_text())
    assert m["format"] == "dynahuman" and m["version"] == 1 and m["stages"] == {}
    assert m["cameras"] == ["cam0", "cam1", "cam2"] and m["frames"] == [3, 4, 5, 7]
    assert m["source"] == {"layout": "folders", "path": "/captures/s1"}
    assert {"tool_version", "created"} <= set(m)
    assert (again.subject, again.fps, again.frames, again.up_axis) == (
        "s1",
        30.0,
        [3, 4, 5, 7],
        "+z",
    )
    assert all(again.cameras[n].allclose(cams[n], atol=1e-12) for n in cams)
    assert again.image_path("cam1", 5) == root / "images/cam1/000005.png"
    assert again.image_path("cam0", 3) == root / "images/cam0/000003.jpg"
    assert again.mask_path("cam1", 5) == root / "masks/cam1/000005.png"
    assert again.stage_dir("recon") == root / "recon"
    np.testing.assert_array_equal(again.read_image("cam1", 5), rgb)  # PNG: lossless, RGB order
    assert np.abs(again.read_image("cam0", 3).astype(int) - smooth).max() < 8  # JPEG q100
    np.testing.assert_array_equal(again.read_mask("cam1", 5), mask)
    assert set(np.unique(dataset_images._decode(again.mask_path("cam1", 5), 0))) == {0, 255}


def test_write_image_in_other_format_replaces_the_old_file(tmp_path):
    ds = make_dataset(tmp_path / "ds")
    ds.write_image("cam0", 3, np.zeros((H, W, 3), np.uint8))
    ds.write_image("cam0", 3, np.full((H, W, 3), 200, np.uint8), ext="png")
    assert sorted(p.name for p in (tmp_path / "ds/images/cam0").iterdir()) == ["000003.png"]
    assert ds.read_image("cam0", 3)[0, 0, 0] == 200


def test_paths_and_images_are_checked(tmp_path):
    ds = make_dataset(tmp_path / "ds")
    with pytest.raises(DatasetError, match="unknown camera 'camX'.*cam0, cam1, cam2"):
        ds.image_path("camX", 3)
    with pytest.raises(DatasetError, match=r"frame 6 is not in this dataset \(4 frames, 3..7\)"):
        ds.mask_path("cam0", 6)
    with pytest.raises(DatasetError, match="no image of camera 'cam0' frame 4"):
        ds.read_image("cam0", 4)
    with pytest.raises(DatasetError, match="is 10x24 but cameras.json says camera 'cam0' is 32x24"):
        ds.write_image("cam0", 4, np.zeros((24, 10, 3), np.uint8))
    with pytest.raises(DatasetError, match="stage name '../x'"):
        ds.stage_dir("../x")


def test_recreate_same_dataset_is_idempotent(tmp_path):
    root = tmp_path / "ds"
    ds = make_dataset(root)
    ds.begin_stage("ingest", {"a": 1})
    ds.mark_units_done("ingest", ["u1"])
    ds.finish_stage("ingest")
    before = snapshot(root)
    cams = {n: replace(c, t=c.t + 1e-12) for n, c in ring_cameras().items()}  # float noise
    again = make_dataset(root, cameras=cams)
    assert snapshot(root) == before
    assert again.units_done("ingest") == {"u1"} and again.stage("ingest")["status"] == "done"


@pytest.mark.parametrize(
    "change, message",
    [
        ({"frames": [3, 4, 5]}, r"frames: 4 \(3..7\) here, 3 \(3..5\) requested"),
        ({"subject": "s2"}, "subject: 's1' here, 's2' requested"),
        ({"source": {"layout": "zju"}}, "source:"),
        (
            {
                "cameras": {
                    n: replace(c, t=c.t + 1e-3) if n == "cam2" else c
                    for n, c in ring_cameras().items()
                }
            },
            "calibration of camera.s. cam2 differs",
        ),
        ({"cameras": ring_cameras(2)}, r"cameras: \['cam0', 'cam1', 'cam2'\] here"),
    ],
)
def test_different_dataset_is_refused_and_nothing_changes(tmp_path, change, message):
    root = tmp_path / "ds"
    make_dataset(root).write_image("cam0", 3, np.zeros((H, W, 3), np.uint8))
    before = snapshot(root)
    with pytest.raises(DatasetError, match=message) as info:
        make_dataset(root, **change)
    assert str(root) in str(info.value) and "--overwrite" in str(info.value)
    assert snapshot(root) == before


def test_overwrite_replaces_the_dataset(tmp_path):
    root = tmp_path / "ds"
    make_dataset(root).write_image("cam0", 3, np.zeros((H, W, 3), np.uint8))
    ds = make_dataset(root, frames=[0, 1], overwrite=True)
    assert ds.frames == [0, 1] and not (root / "images").exists()
    assert Dataset.open(root).frames == [0, 1]


def test_foreign_folders_are_refused_even_with_overwrite(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty .notes.txt.*refusing to mix") as info:
        make_dataset(user)
    assert str(user) in str(info.value)
    (user / "dataset.json").write_text(json.dumps({"format": "nnunet"}))
    with pytest.raises(DatasetError, match="not a dynahuman manifest"):
        make_dataset(user, overwrite=True)
    assert sorted(p.name for p in user.iterdir()) == ["dataset.json", "notes.txt"]
    # what a killed create leaves (cameras.json, temp files) does not block a retry
    half = tmp_path / "half"
    half.mkdir()
    (half / "cameras.json").write_text("{}")
    (half / ".tmp-abc.json").write_text("{")
    assert make_dataset(half).frames == [3, 4, 5, 7]


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda m: m["stages"].update(
                recon={"status": "done", "units_done": [], "summary": {"mesh_dir": "/etc"}}
            ),
            "'stages.recon.summary.mesh_dir' = '/etc' points outside the dataset",
        ),
        (
            lambda m: m["stages"].update(
                recon={"status": "done", "units_done": [], "output_files": ["a.ply", "../../b.ply"]}
            ),
            r"'stages.recon.output_files' = '../../b.ply' points outside",
        ),
        (lambda m: m.update(cameras=["cam0", "cam1", "../cam2"]), "camera name '../cam2'"),
        (lambda m: m["stages"].update({"../x": {"status": "done"}}), "stage name '../x'"),
        (lambda m: m.update(format="other"), "'format' is 'other'"),
        (lambda m: m.update(version=99), "schema version 99 is newer"),
        (lambda m: m.update(frames=[3, 3, 4]), "not strictly increasing at position 1"),
        (lambda m: m.update(cameras=["cam0", "cam1"]), "cameras.json holds"),
        (
            lambda m: m["stages"].update(recon={"status": "weird"}),
            "'stages.recon.status' = 'weird'",
        ),
        (lambda m: m.pop("fps"), "missing key 'fps'"),
    ],
)
def test_bad_manifest_is_refused(tmp_path, edit, message):
    root = tmp_path / "ds"
    make_dataset(root)
    edit_manifest(root, edit)
    with pytest.raises(DatasetError, match=message) as info:
        Dataset.open(root)
    assert "dataset.json" in str(info.value) or "cameras.json" in str(info.value)


def test_external_paths_in_source_and_params_are_allowed(tmp_path):
    root = tmp_path / "ds"
    ds = make_dataset(root, source={"path": "/abs/capture", "masks": {"background_dir": "/abs/bg"}})
    ds.begin_stage("track", {"body_model_path": "/home/me/smplx"})
    ds.finish_stage("track", summary={"result_file": "track/body.npz"})
    assert Dataset.open(root).stage("track")["summary"] == {"result_file": "track/body.npz"}
    ds.begin_stage("track", {"body_model_path": "/home/me/smplx"})
    with pytest.raises(DatasetError, match="'stages.track.summary.result_file' = '/tmp/x'"):
        ds.finish_stage("track", summary={"result_file": "/tmp/x"})


def test_missing_or_plain_folder_suggests_ingest(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset folder.*dyna ingest"):
        Dataset.open(tmp_path / "nope")
    with pytest.raises(DatasetError, match="no dataset.json.*dyna ingest"):
        Dataset.open(tmp_path)
    (tmp_path / "dataset.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        Dataset.open(tmp_path)


@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_corrupt_image_read_names_the_file(tmp_path, ext):
    ds = make_dataset(tmp_path / "ds")
    path = ds.write_image(
        "cam0", 3, np.random.default_rng(1).integers(0, 256, (H, W, 3), np.uint8), ext=ext
    )
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="truncated or corrupt") as info:
        ds.read_image("cam0", 3)
    assert str(path) in str(info.value)
    path.write_bytes(b"")
    with pytest.raises(DatasetError, match="0 bytes"):
        ds.read_image("cam0", 3)


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path, monkeypatch):
    ds = make_dataset(tmp_path / "ds")
    old = np.full((H, W, 3), 77, np.uint8)
    path = ds.write_image("cam0", 3, old, ext=".png")
    before = path.read_bytes()

    def half_write(filename, image, params):
        Path(filename).write_bytes(b"\x89PNG half")
        raise OSError("disk full")

    monkeypatch.setattr(dataset_images.cv2, "imwrite", half_write)
    with pytest.raises(OSError, match="disk full"):
        ds.write_image("cam0", 3, np.zeros((H, W, 3), np.uint8), ext=".png")
    with pytest.raises(OSError, match="disk full"):
        ds.write_mask("cam0", 3, np.ones((H, W), bool))
    assert path.read_bytes() == before
    assert [p.name for p in (tmp_path / "ds").rglob(".tmp-*")] == []
    assert not ds.mask_path("cam0", 3).exists()


def test_stage_records(tmp_path, caplog):
    root = tmp_path / "ds"
    ds = make_dataset(root)
    assert ds.stage("recon") is None and ds.units_done("recon") == set()
    assert ds.begin_stage("recon", {"voxel": 0.01}, units_total=4) is None
    ds.mark_units_done("recon", ["000003", "000004"], {"000003": {"residual": np.float32(0.5)}})
    ds.fail_stage("recon", "1 of 2 failed", {"000005": "ValueError: boom"})
    rec = Dataset.open(root).stage("recon")
    assert rec["status"] == "failed" and rec["failed_units"] == {"000005": "ValueError: boom"}
    assert rec["units_done"] == ["000003", "000004"] and rec["unit_info"]["000003"] == {
        "residual": 0.5
    }
    assert rec["params"] == {"voxel": 0.01} and rec["units_total"] == 4

    assert ds.begin_stage("recon", {"voxel": 0.01}) is None  # same params: resume
    assert ds.units_done("recon") == {"000003", "000004"}
    ds.finish_stage("recon", {"points": 1000})
    rec = Dataset.open(root).stage("recon")
    assert (
        rec["status"] == "done" and "failed_units" not in rec and rec["summary"] == {"points": 1000}
    )

    note = ds.begin_stage("recon", {"voxel": 0.02})
    assert "voxel: 0.01 → 0.02" in note and "2 finished units will be recomputed" in note
    assert note in caplog.text and ds.units_done("recon") == set()
    ds.mark_units_done("recon", ["000003"])
    assert ds.begin_stage("recon", {"voxel": 0.03}, keep_units=True) is None
    assert ds.units_done("recon") == {"000003"}
    ds.interrupt_stage("recon")
    assert Dataset.open(root).stage("recon")["status"] == "interrupted"
    with pytest.raises(DatasetError, match="stage 'recon' is not running"):
        ds.mark_units_done("recon", ["000004"])


def test_unit_records_are_batched_and_flushed(tmp_path):
    root = tmp_path / "ds"
    ds = make_dataset(root)
    ds.flush_interval_s = 3600
    ds.begin_stage("recon", {})
    ds.mark_units_done("recon", ["a"])
    assert Dataset.open(root).units_done("recon") == set()
    ds.flush()
    assert Dataset.open(root).units_done("recon") == {"a"}
    ds.flush_interval_s = 0
    ds.mark_units_done("recon", ["b"])
    assert Dataset.open(root).units_done("recon") == {"a", "b"}


def test_long_capture_manifest_stays_small(tmp_path):
    frames = list(range(27_000))
    ds = make_dataset(tmp_path / "ds", frames=frames)
    units = [f"{f:06d}" for f in frames]
    ds.begin_stage("recon", {}, units_total=len(units))
    ds.mark_units_done("recon", units, {u: {"residual": 0.123} for u in units})
    ds.finish_stage("recon")
    assert (tmp_path / "ds/dataset.json").stat().st_size < 1_500_000
    assert len(Dataset.open(tmp_path / "ds").units_done("recon")) == 27_000


def test_two_owners_of_different_stages_keep_each_others_records(tmp_path):
    root = tmp_path / "ds"
    make_dataset(root)
    a, b = Dataset.open(root), Dataset.open(root)
    a.begin_stage("recon", {})
    b.begin_stage("markers", {})
    a.mark_units_done("recon", ["1"])
    a.finish_stage("recon")
    b.finish_stage("markers")
    stages = Dataset.open(root).stages
    assert stages["recon"]["status"] == "done" and stages["recon"]["units_done"] == ["1"]
    assert stages["markers"]["status"] == "done"


def test_pickled_dataset_is_a_read_only_view(tmp_path):
    ds = make_dataset(tmp_path / "ds")
    ds.begin_stage("recon", {})
    copy = pickle.loads(pickle.dumps(ds))
    assert copy.frames == ds.frames and copy.camera_names == ds.camera_names
    with pytest.raises(DatasetError, match="read-only copy"):
        copy.begin_stage("markers", {})


def test_disk_usage(tmp_path):
    root = tmp_path / "ds"
    ds = make_dataset(root)
    ds.write_image("cam0", 3, np.zeros((H, W, 3), np.uint8), ext=".png")
    ds.write_mask("cam0", 3, np.zeros((H, W), bool))
    (root / "recon").mkdir()
    (root / "recon" / "000003.ply").write_bytes(b"x" * 1234)
    usage = ds.disk_usage()
    assert usage["recon"] == 1234
    assert usage["images"] == ds.image_path("cam0", 3).stat().st_size
    assert usage["masks"] == ds.mask_path("cam0", 3).stat().st_size
    assert (
        usage["."]
        == (root / "dataset.json").stat().st_size + (root / "cameras.json").stat().st_size
    )
