"""Calibration formats: round trips, files written by hand in each layout, validation errors."""

import json
import os

import cv2
import numpy as np
import pycolmap
import pytest

from dynahuman_tools.calib import (
    FORMATS,
    read_actorshq,
    read_calibration,
    read_cameras_json,
    read_colmap,
    read_easymocap,
    read_mvhumanpp,
    read_zju,
    validate_cameras,
    write_actorshq,
    write_cameras_json,
    write_colmap,
    write_easymocap,
    write_mvhumanpp,
    write_zju,
)
from dynahuman_tools.camera import Camera, look_at
from dynahuman_tools.errors import CalibrationError
from dynahuman_tools.io import write_json

DISTS = {
    "none": np.zeros(0),
    "4": np.array([-0.2, 0.07, 0.001, -0.002]),
    "5": np.array([-0.2, 0.07, 0.001, -0.002, -0.01]),
    "8": np.array([0.1, -0.05, 0.001, 0.0007, 0.01, 0.03, -0.02, 0.004]),
}


def rig(dists=("none", "4", "5", "8"), skew=0.0) -> dict[str, Camera]:
    """Cameras on a 3 m ring around a Z-up subject, each with its own intrinsics."""
    cams = {}
    for i, d in enumerate(dists):
        a = 2 * np.pi * i / len(dists) + 0.3
        name = f"cam{i:02d}"
        c = look_at(name, [3 * np.cos(a), 3 * np.sin(a), 1.1 + 0.1 * i], [0.02, -0.01, 0.9],
                    [0, 0, 1], focal=700 + 13 * i, width=640 + 8 * i, height=480, dist=DISTS[d])
        K = c.K.copy()
        K[1, 1] += 3.5
        K[0, 2] += 1.25 * i
        K[0, 1] = skew
        cams[name] = Camera(name, K, c.dist, c.R, c.t, c.width, c.height)
    return cams


def sizes(cams):
    return {n: (c.width, c.height) for n, c in cams.items()}


def assert_same(read, written, atol=1e-9):
    assert list(read) == list(written) or sorted(read) == sorted(written)
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (50, 3)) + [0, 0, 1]
    for name, cam in written.items():
        assert read[name].allclose(cam, atol=atol), (read[name], cam)
        np.testing.assert_allclose(read[name].project(pts), cam.project(pts), atol=atol, rtol=0)


def assert_names(err: pytest.ExceptionInfo, filename: str, camera: str | None):
    msg = str(err.value)
    assert filename in msg, msg
    if camera is not None:
        assert f"'{camera}'" in msg, msg
    assert "Fix:" in msg, msg


# ---- round trips -----------------------------------------------------------------

def test_cameras_json_round_trip(tmp_path):
    cams = rig(skew=0.7)
    write_cameras_json(cams, tmp_path / "cameras.json")
    assert_same(read_cameras_json(tmp_path / "cameras.json"), cams, atol=0)


def test_easymocap_round_trip(tmp_path):
    cams = rig()
    write_easymocap(cams, tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert_same(read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml"), cams)
    assert read_calibration(tmp_path).keys() == cams.keys()


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_colmap_round_trip(tmp_path, binary):
    cams = rig()
    write_colmap(cams, tmp_path / "sparse" / "0", binary=binary)
    assert_same(read_colmap(tmp_path / "sparse" / "0"), cams)
    assert_same(read_calibration(tmp_path, "colmap"), cams)
    models = {c.model.name for c in pycolmap.Reconstruction(str(tmp_path / "sparse/0")).cameras.values()}
    assert models == {"PINHOLE", "OPENCV", "FULL_OPENCV"}


def test_colmap_rewrite_in_other_encoding_removes_stale_files(tmp_path):
    write_colmap(rig(), tmp_path, binary=True)
    cams = rig(dists=("4", "none"))
    write_colmap(cams, tmp_path, binary=False)
    assert not list(tmp_path.glob("*.bin"))
    assert_same(read_colmap(tmp_path), cams)


def test_zju_round_trip(tmp_path):
    cams = rig(dists=("none", "4", "5"))
    frames = [[f"{n}/{f:06d}.jpg" for n in cams] for f in range(3)]
    write_zju(cams, tmp_path / "annots.npy", frames)
    back, back_frames = read_zju(tmp_path / "annots.npy", image_sizes=sizes(cams))
    assert_same(back, cams)
    assert back_frames == frames


def test_actorshq_round_trip(tmp_path):
    cams = rig(dists=("none", "none", "none"))
    write_actorshq(cams, tmp_path / "calibration.csv")
    assert_same(read_actorshq(tmp_path / "calibration.csv"), cams)
    assert read_calibration(tmp_path).keys() == cams.keys()


def test_mvhumanpp_round_trip(tmp_path):
    cams = rig()
    write_mvhumanpp(cams, tmp_path)
    assert_same(read_mvhumanpp(tmp_path, image_sizes=sizes(cams)), cams)
    assert_same(read_calibration(tmp_path / "cameras", image_sizes=sizes(cams)), cams)


@pytest.mark.parametrize(
    "write", [
        lambda c, p: write_actorshq(c, p / "calibration.csv"),
        lambda c, p: write_zju(c, p / "annots.npy", [[f"{n}/0.jpg" for n in c]]),
        lambda c, p: write_colmap(c, p),
    ], ids=["actorshq", "zju", "colmap"])
def test_writers_refuse_what_the_format_cannot_store(tmp_path, write):
    cams = rig(dists=("none", "8"), skew=0.5)
    with pytest.raises(CalibrationError) as err:
        write(cams, tmp_path)
    assert "cam0" in str(err.value)
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]  # nothing half written


def test_easymocap_failed_write_leaves_both_files_untouched(tmp_path, monkeypatch):
    import dynahuman_tools.calib.easymocap as em

    intri, extri = tmp_path / "intri.yml", tmp_path / "extri.yml"
    write_easymocap(rig(), intri, extri)
    before = intri.read_bytes(), extri.read_bytes()
    calls = []

    def failing(dist):
        calls.append(1)
        if len(calls) == 2:
            raise OSError("disk full")
        return np.concatenate([dist, np.zeros(max(0, 5 - dist.size))])

    monkeypatch.setattr(em, "_opencv_dist", failing)
    with pytest.raises(OSError):
        write_easymocap(rig(dists=("4", "5")), intri, extri)
    assert (intri.read_bytes(), extri.read_bytes()) == before
    assert sorted(os.listdir(tmp_path)) == ["extri.yml", "intri.yml"]


# ---- files written by hand in each format's own layout ---------------------------

INTRI_OLD = """%YAML:1.0
---
names:
  - "01"
  - "02"
K_01: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [1000., 0., 511.5, 0., 1001., 383.5, 0., 0., 1.]
dist_01: !!opencv-matrix
  rows: 1
  cols: 5
  dt: d
  data: [-0.1, 0.02, 0.0, 0.0, 0.0]
H_01: 768
W_01: 1024
K_02: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [900., 0., 500., 0., 900., 380., 0., 0., 1.]
D_02: !!opencv-matrix
  rows: 5
  cols: 1
  dt: d
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
H_02: 768
W_02: 1024
"""

EXTRI_OLD = """%YAML:1.0
---
names:
  - "01"
  - "02"
R_01: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.0, 0.0, 1.5707963267948966]
T_01: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.1, 0.2, 3.0]
R_02: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [9.0, 9.0, 9.0]
Rot_02: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [1., 0., 0., 0., 1., 0., 0., 0., 1.]
T_02: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [-0.5, 0.0, 2.5]
"""

RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def test_easymocap_hand_written_yaml_1_0(tmp_path):
    (tmp_path / "intri.yml").write_text(INTRI_OLD)
    (tmp_path / "extri.yml").write_text(EXTRI_OLD)
    cams = read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert list(cams) == ["01", "02"]
    expected = Camera("01", [[1000, 0, 511.5], [0, 1001, 383.5], [0, 0, 1]], [-0.1, 0.02, 0, 0, 0],
                      RZ90, [0.1, 0.2, 3.0], 1024, 768)
    assert cams["01"].allclose(expected, atol=1e-12)
    assert np.allclose(cams["02"].R, np.eye(3))  # Rot_ wins over R_ (EasyMocap writes both)
    assert cams["02"].t.tolist() == [-0.5, 0.0, 2.5] and cams["02"].dist.size == 5


def test_easymocap_without_size_needs_image_sizes(tmp_path):
    intri = "\n".join(line for line in INTRI_OLD.splitlines() if not line.startswith(("H_", "W_")))
    (tmp_path / "intri.yml").write_text(intri + "\n")
    (tmp_path / "extri.yml").write_text(EXTRI_OLD)
    with pytest.raises(CalibrationError) as err:
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert_names(err, "intri.yml", "01")
    cams = read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml",
                          image_sizes={"01": (1024, 768), "02": (1024, 768)})
    assert (cams["02"].width, cams["02"].height) == (1024, 768)


def test_easymocap_missing_extrinsics_named(tmp_path):
    (tmp_path / "intri.yml").write_text(INTRI_OLD)
    (tmp_path / "extri.yml").write_text(EXTRI_OLD.split("R_02")[0])
    with pytest.raises(CalibrationError) as err:
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert_names(err, "extri.yml", "02")


def test_colmap_hand_written_text_model(tmp_path):
    # COLMAP 3.x text layout (no rigs.txt / frames.txt); quaternion QW QX QY QZ = 90° about z.
    s = np.sqrt(0.5)
    (tmp_path / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "1 SIMPLE_RADIAL 800 600 700.0 400.0 300.0 -0.05\n"
        "2 PINHOLE 640 480 500.0 510.0 320.0 240.0\n")
    (tmp_path / "images.txt").write_text(
        "# Image list with two lines of data per image:\n"
        f"1 {s} 0 0 {s} 0.1 0.2 3.0 1 cam_a/000000.jpg\n\n"
        f"2 {s} 0 0 {s} 0.1 0.2 3.0 1 cam_a/000001.jpg\n\n"
        "3 1 0 0 0 -1.0 0.0 4.0 2 cam_b.png\n\n")
    (tmp_path / "points3D.txt").write_text("")
    cams = read_calibration(tmp_path)
    assert sorted(cams) == ["cam_a", "cam_b"]
    expected = Camera("cam_a", [[700, 0, 399.5], [0, 700, 299.5], [0, 0, 1]], [-0.05, 0, 0, 0],
                      RZ90, [0.1, 0.2, 3.0], 800, 600)
    assert cams["cam_a"].allclose(expected, atol=1e-12)
    assert cams["cam_b"].K[0, 2] == 319.5 and cams["cam_b"].center.tolist() == [1.0, 0.0, -4.0]
    # Our projection equals COLMAP's own, shifted by its half-pixel origin.
    rec = pycolmap.Reconstruction(str(tmp_path))
    pts = np.array([[0.1, 0.05, 1.0], [-0.2, 0.1, 0.5]])
    ref = rec.cameras[1].img_from_cam(cams["cam_a"].to_camera(pts)) - 0.5
    np.testing.assert_allclose(cams["cam_a"].project(pts), ref, atol=1e-9)


def test_colmap_full_opencv_matches_pycolmap_projection(tmp_path):
    cams = rig(dists=("8",))
    write_colmap(cams, tmp_path)
    cam = cams["cam00"]
    pts = np.random.default_rng(5).uniform(-0.3, 0.3, (20, 3)) + [0, 0, 0.9]
    ref = pycolmap.Reconstruction(str(tmp_path)).cameras[1].img_from_cam(cam.to_camera(pts)) - 0.5
    np.testing.assert_allclose(cam.project(pts), ref, atol=1e-8)


def test_colmap_images_of_one_camera_must_agree(tmp_path):
    (tmp_path / "cameras.txt").write_text("1 PINHOLE 640 480 500 500 320 240\n")
    (tmp_path / "images.txt").write_text(
        "1 1 0 0 0 0 0 3 1 camX/0.jpg\n\n2 1 0 0 0 0.5 0 3 1 camX/1.jpg\n\n")
    (tmp_path / "points3D.txt").write_text("")
    with pytest.raises(CalibrationError) as err:
        read_colmap(tmp_path)
    assert_names(err, tmp_path.name, "camX")


def test_zju_hand_built_annots(tmp_path):
    K = np.array([[[1100.0, 0, 511.0], [0, 1100.0, 511.0], [0, 0, 1]]] * 2)
    annots = {
        "cams": {
            "K": list(K),
            "D": [np.array([[-0.2], [0.1], [0.0], [0.0], [0.0]])] * 2,
            "R": [np.eye(3), RZ90],
            "T": [np.array([[0.0], [100.0], [3000.0]]), np.array([[-250.0], [0.0], [2800.0]])],
        },
        "ims": [{"ims": ["Camera_B1/000000.jpg", "Camera_B2/000000.jpg"]},
                {"ims": ["Camera_B1/000001.jpg", "Camera_B2/000001.jpg"]}],
    }
    np.save(tmp_path / "annots.npy", np.array(annots, dtype=object), allow_pickle=True)
    for cam in ("Camera_B1", "Camera_B2"):
        (tmp_path / cam).mkdir()
        cv2.imwrite(str(tmp_path / cam / "000000.jpg"), np.zeros((1024, 1022, 3), np.uint8))
    cams, frames = read_zju(tmp_path / "annots.npy")
    assert list(cams) == ["Camera_B1", "Camera_B2"]
    assert frames[1] == ["Camera_B1/000001.jpg", "Camera_B2/000001.jpg"]
    b2 = cams["Camera_B2"]
    assert (b2.width, b2.height) == (1022, 1024)
    np.testing.assert_allclose(b2.t, [-0.25, 0.0, 2.8])  # millimetres → meters
    np.testing.assert_allclose(b2.R, RZ90)
    assert read_calibration(tmp_path, "zju").keys() == cams.keys()


ACTORSHQ_CSV = """name, w, h, rx, ry, rz, tx, ty, tz, fx, fy, px, py
Cam001, 100, 80, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 1.2, 1.5, 0.5, 0.5
Cam002, 100, 80, 0.0, 0.0, 1.5707963267948966, 0.0, 0.0, -2.0, 1.0, 1.25, 0.55, 0.4
"""


def test_actorshq_hand_written_csv(tmp_path):
    (tmp_path / "calibration.csv").write_text(ACTORSHQ_CSV)
    cams = read_actorshq(tmp_path / "calibration.csv")
    c1, c2 = cams["Cam001"], cams["Cam002"]
    np.testing.assert_allclose(c1.K, [[120, 0, 49.5], [0, 120, 39.5], [0, 0, 1]])  # px=0.5: centre
    np.testing.assert_allclose(c1.center, [1, 2, 3])
    np.testing.assert_allclose(c1.R, np.eye(3))
    np.testing.assert_allclose(c2.R, RZ90.T, atol=1e-15)  # r is camera→world
    np.testing.assert_allclose(c2.center, [0, 0, -2], atol=1e-15)
    np.testing.assert_allclose(c2.K[:2, 2], [54.5, 31.5])
    # A world point straight ahead of Cam002's optical axis lands on its principal point.
    ahead = c2.center + 2.0 * c2.viewing_direction
    np.testing.assert_allclose(c2.project(ahead[None])[0], c2.K[:2, 2], atol=1e-9)


def test_mvhumanpp_hand_built_npz(tmp_path):
    ext = np.concatenate([RZ90, [[0.2], [0.0], [2.5]]], axis=1)
    K = np.array([[1500.0, 0, 511.5], [0, 1500.0, 511.5], [0, 0, 1]])
    (tmp_path / "cameras" / "CC32871A005").mkdir(parents=True)
    np.savez(tmp_path / "cameras" / "CC32871A005" / "camera.npz", intrinsic=K, extrinsic=ext)
    (tmp_path / "images_lr" / "CC32871A005").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "images_lr" / "CC32871A005" / "0005.jpg"),
                np.zeros((1024, 1024, 3), np.uint8))
    cams = read_mvhumanpp(tmp_path)
    cam = cams["CC32871A005"]
    expected = Camera("CC32871A005", K, [], RZ90, [0.2, 0.0, 2.5], 1024, 1024)
    assert cam.allclose(expected, atol=0)
    assert read_calibration(tmp_path).keys() == cams.keys()


def test_mvhumanpp_without_images_needs_sizes(tmp_path):
    (tmp_path / "cameras" / "c1").mkdir(parents=True)
    np.savez(tmp_path / "cameras" / "c1" / "camera.npz", intrinsic=np.eye(3) * [[9], [9], [1]],
             extrinsic=np.eye(4))
    with pytest.raises(CalibrationError) as err:
        read_mvhumanpp(tmp_path)
    assert_names(err, "camera.npz", "c1")


def test_cameras_json_hand_written(tmp_path):
    (tmp_path / "cameras.json").write_text(json.dumps({"front": {
        "K": [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]], "dist": [0.1, 0, 0, 0],
        "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 2], "width": 640, "height": 480}}))
    cam = read_calibration(tmp_path)["front"]
    assert cam.allclose(Camera("front", [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]],
                               [0.1, 0, 0, 0], np.eye(3), [0, 0, 2], 640, 480), atol=0)


# ---- validation errors --------------------------------------------------------------

def _entry(**changes):
    d = {"K": [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]], "dist": [],
         "R": np.eye(3).tolist(), "t": [0, 0, 2], "width": 640, "height": 480}
    d.update(changes)
    return d


_C = 1 / np.sqrt(2)


@pytest.mark.parametrize("entry, words", [
    (_entry(t=[0, float("nan"), 2]), "non-finite"),
    (_entry(R=(np.eye(3) * 1.01).tolist()), "not orthonormal"),
    (_entry(R=[[_C, _C, 0], [-_C, 0.70, 0], [0, 0, 1]]), "not orthonormal"),
    (_entry(R=np.diag([1.0, 1.0, -1.0]).tolist()), "determinant"),
    (_entry(K=[[-500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]]), "focal length"),
    (_entry(K=[[500, 0, 0], [0, 0, 239.5], [0, 0, 1]]), "focal length"),
    (_entry(K=[[500, 0, 700], [0, 500, 239.5], [0, 0, 1]]), "principal point"),
    (_entry(K=[[500, 0, 319.5], [0, 500, -3], [0, 0, 1]]), "principal point"),
    (_entry(width=0), "image size"),
    (_entry(K=[[500, 0], [0, 500]]), "'K' has shape"),
    ({"K": np.eye(3).tolist(), "R": np.eye(3).tolist(), "t": [0, 0, 1]}, "'width'"),
    (_entry(width=640.5), "'width'"),
], ids=["nan", "scaled-R", "sheared-R", "reflection", "fx<0", "fy=0", "cx-outside",
        "cy-outside", "width=0", "K-shape", "missing-size", "float-width"])
def test_validation_errors_name_file_camera_and_value(tmp_path, entry, words):
    write_json(tmp_path / "cameras.json", {"camA": entry})
    with pytest.raises(CalibrationError) as err:
        read_cameras_json(tmp_path / "cameras.json")
    assert_names(err, "cameras.json", "camA")
    assert words in str(err.value)


def test_millimetre_translations_are_caught(tmp_path):
    cams = rig()
    mm = {n: Camera(n, c.K, c.dist, c.R, c.t * 1000, c.width, c.height) for n, c in cams.items()}
    write_json(tmp_path / "cameras.json", {n: c.to_dict() for n, c in mm.items()})
    with pytest.raises(CalibrationError) as err:
        read_cameras_json(tmp_path / "cameras.json")
    assert_names(err, "cameras.json", "cam00")
    assert "millimetres" in str(err.value) and "m apart" in str(err.value)
    # Writers run the same check, so no format is ever written in millimetres.
    with pytest.raises(CalibrationError) as err:
        write_easymocap(mm, tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert_names(err, "intri.yml", "cam00")
    assert not (tmp_path / "intri.yml").exists()


def test_key_must_equal_camera_name(tmp_path):
    cam = rig(dists=("none",))["cam00"]
    with pytest.raises(CalibrationError) as err:
        validate_cameras({"other": cam}, tmp_path / "cameras.json")
    assert_names(err, "cameras.json", "cam00")
    assert "'other'" in str(err.value)


def test_malformed_json_names_the_file(tmp_path):
    (tmp_path / "cameras.json").write_text("{not json")
    with pytest.raises(CalibrationError) as err:
        read_cameras_json(tmp_path / "cameras.json")
    assert_names(err, "cameras.json", None)


def test_unknown_format_lists_known_ones(tmp_path):
    with pytest.raises(CalibrationError) as err:
        read_calibration(tmp_path, format="vicon")
    assert "vicon" in str(err.value) and all(name in str(err.value) for name in FORMATS)
    assert str(tmp_path) in str(err.value)


def test_undetectable_folder_lists_known_formats(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(CalibrationError) as err:
        read_calibration(tmp_path)
    assert all(name in str(err.value) for name in FORMATS)


def test_broken_yaml_is_a_calibration_error(tmp_path):
    (tmp_path / "intri.yml").write_text("%YAML:1.0\nnames: [1, 2\n")
    (tmp_path / "extri.yml").write_text(EXTRI_OLD)
    with pytest.raises(CalibrationError) as err:
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert_names(err, "intri.yml", None)
