"""Keypoint layouts, importers, the BlazePose mapping and the `markers` stage."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dynahuman_tools.errors import DatasetError, StageError
from dynahuman_tools.markers.detect import (
    GroundTruthDetector,
    landmarks_to_keypoints,
    make_detector,
)
from dynahuman_tools.markers.importers import (
    EasyMocapJsonDetector,
    OpenPoseJsonDetector,
    read_easymocap_annots,
    read_openpose_json,
)
from dynahuman_tools.markers.layouts import COCO17_FEET
from dynahuman_tools.markers.stage import bad_camera_warnings

# ---- layouts ---------------------------------------------------------------------------------


def test_layout_order_is_annys_keypoint_order():
    import importlib.util

    import torch

    from dynahuman_tools.body.markers import COCO17_FEET as BODY_NAMES

    # The regressor's own file, found without importing anny (its import starts warp).
    anny_dir = Path(importlib.util.find_spec("anny").submodule_search_locations[0])
    labels = list(torch.load(anny_dir / "data" / "keypoints" / "coco.pth", weights_only=True))
    assert list(COCO17_FEET.names) == labels == BODY_NAMES
    assert COCO17_FEET.size == 23
    assert COCO17_FEET.bones().max() < 23


# ---- importers (hand-written files) ----------------------------------------------------------

# BODY_25 person: keypoint j at (10 j, 10 j + 1) with confidence 0.9, except the right small
# toe (23), not detected. A second, less confident person must be ignored.
OPENPOSE_JSON = """{"version": 1.3, "people": [
 {"person_id": [-1], "pose_keypoints_2d": [
   5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,
   5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,
   5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,
   5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2,  5, 6, 0.2]},
 {"person_id": [-1], "pose_keypoints_2d": [
   0, 1, 0.9,  10, 11, 0.9,  20, 21, 0.9,  30, 31, 0.9,  40, 41, 0.9,
   50, 51, 0.9,  60, 61, 0.9,  70, 71, 0.9,  80, 81, 0.9,  90, 91, 0.9,
   100, 101, 0.9,  110, 111, 0.9,  120, 121, 0.9,  130, 131, 0.9,  140, 141, 0.9,
   150, 151, 0.9,  160, 161, 0.9,  170, 171, 0.9,  180, 181, 0.9,  190, 191, 0.9,
   200, 201, 0.9,  210, 211, 0.9,  220, 221, 0.9,  0, 0, 0,  240, 241, 0.9],
  "face_keypoints_2d": [], "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": []}
]}"""

EASYMOCAP_JSON = """{"filename": "images/01/000003.jpg", "height": 1080, "width": 1920,
 "annots": [{"personID": 0, "bbox": [0, 0, 300, 300, 0.95], "isKeyframe": false,
  "keypoints": [[0, 1, 0.9], [10, 11, 0.9], [20, 21, 0.9], [30, 31, 0.9], [40, 41, 0.9],
   [50, 51, 0.9], [60, 61, 0.9], [70, 71, 0.9], [80, 81, 0.9], [90, 91, 0.9],
   [100, 101, 0.9], [110, 111, 0.9], [120, 121, 0.9], [130, 131, 0.9], [140, 141, 0.9],
   [150, 151, 0.9], [160, 161, 0.9], [170, 171, 0.9], [180, 181, 0.9], [190, 191, 0.9],
   [200, 201, 0.9], [210, 211, 0.9], [220, 221, 0.9], [0, 0, 0], [240, 241, 0.9]]}]}"""

# coco17_feet name → BODY_25 index of the person above (x = 10 × index).
EXPECTED_BODY25 = {
    "nose": 0, "left_eye": 16, "right_eye": 15, "left_ear": 18, "right_ear": 17,
    "left_shoulder": 5, "right_shoulder": 2, "left_elbow": 6, "right_elbow": 3,
    "left_wrist": 7, "right_wrist": 4, "left_hip": 12, "right_hip": 9,
    "left_knee": 13, "right_knee": 10, "left_ankle": 14, "right_ankle": 11,
    "left_big_toe": 19, "right_big_toe": 22, "left_small_toe": 20, "right_small_toe": 23,
    "left_heel": 21, "right_heel": 24,
}  # fmt: skip


def check_body25_person(kp: np.ndarray) -> None:
    assert kp.shape == (23, 3)
    for k, name in enumerate(COCO17_FEET.names):
        j = EXPECTED_BODY25[name]
        if name == "right_small_toe":
            assert kp[k, 2] == 0
        else:
            np.testing.assert_allclose(kp[k], [10 * j, 10 * j + 1, 0.9], rtol=1e-6, err_msg=name)


def test_openpose_json_most_confident_person_mapped_to_layout(tmp_path):
    cam = tmp_path / "op" / "cam01"
    cam.mkdir(parents=True)
    (cam / "cam01_000000000003_keypoints.json").write_text(OPENPOSE_JSON)
    (cam / "cam01_000000000004_keypoints.json").write_text('{"version": 1.3, "people": []}')
    assert read_openpose_json(cam / "cam01_000000000003_keypoints.json").shape == (25, 3)
    detector = OpenPoseJsonDetector(tmp_path / "op")
    check_body25_person(detector.detect(None, "cam01", 3))
    assert detector.detect(None, "cam01", 4) is None  # nobody detected
    assert detector.detect(None, "cam01", 5) is None  # no file for that frame
    with pytest.raises(StageError, match="cam02") as e:
        detector.detect(None, "cam02", 3)
    assert "--keypoints-dir" in str(e.value)


def test_easymocap_annots_mapped_to_layout(tmp_path):
    cam = tmp_path / "annots" / "01"
    cam.mkdir(parents=True)
    (cam / "000003.json").write_text(EASYMOCAP_JSON)
    (cam / "000004.json").write_text('{"filename": "x.jpg", "annots": []}')
    assert read_easymocap_annots(cam / "000003.json").shape == (25, 3)
    detector = EasyMocapJsonDetector(tmp_path / "annots")
    check_body25_person(detector.detect(None, "01", 3))
    assert detector.detect(None, "01", 4) is None
    assert detector.detect(None, "01", 7) is None


def test_broken_keypoint_files_name_file_and_value(tmp_path):
    short = tmp_path / "short.json"
    short.write_text('{"people": [{"pose_keypoints_2d": [1, 2, 0.5, 3, 4, 0.5]}]}')
    with pytest.raises(StageError, match=r"short\.json.*people\[0\]\.pose_keypoints_2d.*6 numbers"):
        read_openpose_json(short)
    bad = tmp_path / "bad.json"
    bad.write_text('{"annots": [')
    with pytest.raises(StageError, match=r"bad\.json.*not valid JSON"):
        read_easymocap_annots(bad)
    other = tmp_path / "other.json"
    other.write_text('{"people": 3}')
    with pytest.raises(StageError, match=r"other\.json.*OpenPose"):
        read_openpose_json(other)
    with pytest.raises(StageError, match="--keypoints-dir"):
        make_detector("openpose-json")
    with pytest.raises(StageError, match=r"nope\.npz: GT markers file not found"):
        make_detector("gt", gt_path=tmp_path / "nope.npz")
    with pytest.raises(StageError, match="unknown detector 'yolo'"):
        make_detector("yolo")


# ---- BlazePose mapping -------------------------------------------------------------------------


def test_blazepose_landmarks_to_layout_pixels():
    # Landmark i at normalised (i / 40, i / 80), visibility 0.5 + i / 100, on a 200 × 100 image.
    lms = [SimpleNamespace(x=i / 40, y=i / 80, visibility=0.5 + i / 100) for i in range(33)]
    kp = landmarks_to_keypoints(lms, width=200, height=100)
    blaze = {"nose": 0, "left_eye": 2, "right_eye": 5, "left_ear": 7, "right_ear": 8,
             "left_shoulder": 11, "right_shoulder": 12, "left_elbow": 13, "right_elbow": 14,
             "left_wrist": 15, "right_wrist": 16, "left_hip": 23, "right_hip": 24,
             "left_knee": 25, "right_knee": 26, "left_ankle": 27, "right_ankle": 28,
             "left_big_toe": 31, "right_big_toe": 32, "left_heel": 29, "right_heel": 30}  # fmt: skip
    for k, name in enumerate(COCO17_FEET.names):
        if name in blaze:
            i = blaze[name]
            # Normalised coordinates run edge to edge; our pixel centres sit at integers.
            expected = [i / 40 * 200 - 0.5, i / 80 * 100 - 0.5, min(0.5 + i / 100, 1.0)]
            np.testing.assert_allclose(kp[k], expected, rtol=1e-5, err_msg=name)
        else:
            assert name.endswith("small_toe") and kp[k, 2] == 0
    with pytest.raises(ValueError, match="33 landmarks"):
        landmarks_to_keypoints(lms[:17], 200, 100)


# ---- the stage on a synthetic capture ----------------------------------------------------------


@pytest.fixture(scope="module")
def synth_dataset(tmp_path_factory):
    """A `--preset test` capture (4 cameras, 6 frames, 128²) ingested into a dataset."""
    from dynahuman_tools.ingest import ingest
    from dynahuman_tools.synth import preset, synthesize

    root = tmp_path_factory.mktemp("markers_synth")
    synthesize(root / "capture", preset("test", seed=0))
    ingest(root / "capture", root / "dataset", format="easymocap", progress=False)
    return root


def fresh_dataset(synth_dataset: Path, tmp_path: Path):
    """A private copy of the ingested dataset, so tests do not share stage records."""
    import shutil

    from dynahuman_tools.dataset import Dataset

    shutil.copytree(synth_dataset / "dataset", tmp_path / "dataset")
    return Dataset.open(tmp_path / "dataset")


def test_stage_cli_with_gt_detector_matches_gt_markers(synth_dataset, tmp_path):
    from typer.testing import CliRunner

    from cli.main import app
    from dynahuman_tools.dataset import Dataset

    ds = fresh_dataset(synth_dataset, tmp_path)
    result = CliRunner().invoke(app, ["markers", str(ds.root), "--detector", "gt", "--overlay",
                                      "--overlay-cameras", "cam01", "--overlay-frames", "0,3"])
    assert result.exit_code == 0, result.output
    gt = np.load(synth_dataset / "capture" / "gt" / "markers3d.npz", allow_pickle=False)
    m = np.load(ds.root / "markers" / "markers3d.npz", allow_pickle=False)
    assert m["markers"].dtype == np.float32 and m["markers"].shape == (6, 23, 4)
    assert list(m["names"]) == list(COCO17_FEET.names) == list(gt["coco17_feet_names"])
    assert str(m["layout"]) == "coco17_feet"
    np.testing.assert_array_equal(m["frames"], gt["frames"])
    err = np.linalg.norm(m["markers"][..., :3] - gt["coco17_feet"], axis=-1)
    assert np.median(err) < 1e-4 and (m["markers"][..., 3] > 0).all()
    kp = np.load(ds.root / "markers" / "keypoints2d.npz", allow_pickle=False)
    assert kp["kp"].shape == (6, 4, 23, 3) and list(kp["cams"]) == ds.camera_names
    cam = ds.cameras["cam02"]
    np.testing.assert_allclose(kp["kp"][2, 2, :, :2], cam.project(gt["coco17_feet"][2]), atol=1e-3)
    overlays = sorted((ds.root / "markers" / "overlay").rglob("*.jpg"))
    assert [p.relative_to(ds.root).as_posix() for p in overlays] == [
        "markers/overlay/cam01/000000.jpg", "markers/overlay/cam01/000003.jpg"]
    record = Dataset.open(ds.root).stage("markers")
    assert record["status"] == "done" and len(record["units_done"]) == 6
    assert record["summary"]["warnings"] == [] and record["summary"]["frames_without_markers"] == {}
    assert record["summary"]["cameras"]["cam00"]["median_px"] < 0.01


@dataclass
class FlakyGT:
    """GT detector with one camera shifted and one frame seen by a single view."""

    gt: GroundTruthDetector
    shifted_camera: str = "cam03"
    blind_frame: int = 2
    name: str = "flaky"

    def detect(self, dataset, camera, frame):
        if frame == self.blind_frame and camera != "cam00":
            return None
        kp = self.gt.detect(dataset, camera, frame)
        if camera == self.shifted_camera:
            kp[:, 0] += 25.0
        return kp


def test_stage_flags_bad_camera_and_frames_seen_by_too_few_views(synth_dataset, tmp_path, monkeypatch):
    from dynahuman_tools.markers import stage

    ds = fresh_dataset(synth_dataset, tmp_path)
    gt = GroundTruthDetector(synth_dataset / "capture" / "gt" / "markers3d.npz")
    monkeypatch.setattr(stage, "_detector", lambda dataset, config: FlakyGT(gt))
    result = stage.run_markers(ds, stage.MarkersConfig(detector="gt"), progress=False)
    summary = result.summary
    assert summary["frames_without_markers"] == {"000002": "person seen in 1 of 4 views (--min-views 2)"}
    assert len(summary["warnings"]) == 1 and "camera 'cam03'" in summary["warnings"][0]
    assert summary["cameras"]["cam03"]["inlier_ratio"] < 0.1
    m = np.load(result.markers3d, allow_pickle=False)["markers"]
    assert (m[2, :, 3] == 0).all() and (m[[0, 1, 3, 4, 5], :, 3] > 0).all()
    # Three agreeing views still give exact markers: the shifted camera was voted out.
    truth = np.load(synth_dataset / "capture" / "gt" / "markers3d.npz")["coco17_feet"]
    assert np.median(np.linalg.norm(m[0, :, :3] - truth[0], axis=-1)) < 1e-4


def test_bad_camera_warning_needs_a_clear_outlier():
    stats = {f"c{i}": {"median_px": m} for i, m in enumerate([1.0, 1.2, 0.9, 4.0])}
    (warning,) = bad_camera_warnings(stats)
    assert "camera 'c3'" in warning and "4.0 px" in warning
    assert bad_camera_warnings({f"c{i}": {"median_px": m} for i, m in enumerate([1e-6, 1e-5, 1e-6])}) == []


def test_missing_dataset_names_dyna_ingest(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    result = CliRunner().invoke(app, ["markers", str(tmp_path), "--detector", "gt"])
    assert isinstance(result.exception, DatasetError)
    assert "dataset.json" in str(result.exception) and "dyna ingest" in str(result.exception)


def test_mediapipe_finds_the_synthetic_person(synth_dataset, tmp_path):
    pytest.importorskip("mediapipe", reason="optional: pip install --no-deps mediapipe==0.10.14 + the [markers] extra")
    from dynahuman_tools.markers.detect import MediapipeDetector

    ds = fresh_dataset(synth_dataset, tmp_path)
    gt = GroundTruthDetector(synth_dataset / "capture" / "gt" / "markers3d.npz")
    errors = []
    for cam in ds.camera_names:
        kp = MediapipeDetector().detect(ds, cam, 0)
        assert kp is not None, cam
        seen = kp[:17, 2] > 0.5
        assert seen.sum() >= 12, cam
        errors += list(np.linalg.norm(kp[:17, :2] - gt.detect(ds, cam, 0)[:17, :2], axis=1)[seen])
    assert np.median(errors) < 3.0  # pixels at 128²; NOTES measured 3 px median at 320²


def test_json_record_is_plain_json(synth_dataset, tmp_path):
    ds = fresh_dataset(synth_dataset, tmp_path)
    from dynahuman_tools.markers import MarkersConfig, run_markers

    run_markers(ds, MarkersConfig(detector="gt", min_views=3), progress=False)
    manifest = json.loads((ds.root / "dataset.json").read_text())
    summary = manifest["stages"]["markers"]["summary"]
    assert summary["min_views"] == 3 and summary["markers_accepted"] == 1.0
