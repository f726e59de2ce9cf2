"""`dyna synth`: determinism, ground truth consistency (markers, masks, textures), cloth lag,
and that `dyna ingest --format easymocap` accepts the capture."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from plyfile import PlyData
from typer.testing import CliRunner

from dynahuman_tools.calib.easymocap import read_easymocap
from dynahuman_tools.raster import rasterize
from dynahuman_tools.synth import dynamics, preset, synthesize
from dynahuman_tools.synth.motions import BODY_CHANNELS, ROOT_CHANNELS, MotionClip, blend_sequence
from dynahuman_tools.texture.exr import read_exr

sys.path.insert(0, str(Path(__file__).parent))
from photo_checks import gt_texture_errors  # noqa: E402


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> Path:
    """One `test`-preset capture made through the CLI (3 frames keep it fast)."""
    import cli.synth

    out = tmp_path_factory.mktemp("synth") / "cap"
    app = typer.Typer()
    cli.synth.register(app)
    app.command("noop")(lambda: None)  # a second command keeps `synth` a subcommand
    result = CliRunner().invoke(app, ["synth", str(out), "--preset", "test", "--frames", "3",
                                      "--seed", "5", "--preview"])
    assert result.exit_code == 0, result.output
    return out


def _cameras(out: Path):
    return read_easymocap(out / "intri.yml", out / "extri.yml")


def _mesh(out: Path, frame: int):
    ply = PlyData.read(str(out / "gt" / "meshes" / f"{frame:06d}.ply"))
    v = np.stack([ply["vertex"][k] for k in "xyz"], 1).astype(np.float64)
    f = np.stack(ply["face"]["vertex_indices"]).astype(np.int32)
    return v, f


def _tree_hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_and_ground_truth_files(capture):
    cams = _cameras(capture)
    assert list(cams) == ["cam00", "cam01", "cam02", "cam03"]
    for name in cams:
        assert sorted(p.name for p in (capture / "images" / name).iterdir()) == [
            "000000.jpg", "000001.jpg", "000002.jpg"]
        assert len(list((capture / "mask" / name).glob("*.png"))) == 3
    body = np.load(capture / "gt" / "body.npz", allow_pickle=False)
    assert str(body["body_model"]) == "anny"
    assert body["pose"].shape == (3, len(body["joint_names"]), 3) and body["pose"].dtype == np.float32
    cloth = np.load(capture / "gt" / "cloth.npz", allow_pickle=False)["cloth"]
    assert cloth.shape == (3, 13718, 3) and cloth.dtype == np.float32
    assert 0.003 < np.abs(cloth).max() <= dynamics.MAX_DISPLACEMENT + 1e-6
    index = json.loads((capture / "gt" / "textures" / "index.json").read_text())
    assert index["color_space"] == "srgb" and index["frames"] == [0, 1, 2]
    for name in ("000000.exr", "identity.exr"):
        layers = read_exr(capture / "gt" / "textures" / name)
        assert set(layers) == {"color", "normal", "albedo", "height"}
        assert layers["color"].shape == (128, 128, 3)
    assert (capture / "preview.png").stat().st_size > 0


def test_same_seed_gives_byte_identical_files(capture, tmp_path):
    again = tmp_path / "again"
    synthesize(again, preset("test", frames=3, seed=5, preview=True))
    first, second = _tree_hashes(capture), _tree_hashes(again)
    assert first.keys() == second.keys()
    assert [k for k in first if first[k] != second[k]] == []
    other = tmp_path / "other"
    synthesize(other, preset("test", frames=1, seed=6))
    assert _tree_hashes(other)["images/cam00/000000.jpg"] != first["images/cam00/000000.jpg"]


def test_projected_markers_fall_inside_the_masks(capture):
    markers = np.load(capture / "gt" / "markers3d.npz", allow_pickle=False)
    kp = markers["coco17_feet"]
    assert kp.shape == (3, 23, 3)
    kernel = np.ones((5, 5), np.uint8)
    for name, cam in _cameras(capture).items():
        for frame in range(3):
            mask = cv2.imread(str(capture / "mask" / name / f"{frame:06d}.png"), cv2.IMREAD_GRAYSCALE)
            grown = cv2.dilate(mask, kernel) > 0
            uv = np.rint(cam.project(kp[frame])).astype(int)
            assert np.all((uv >= 0) & (uv < [cam.width, cam.height])), (name, frame)
            inside = grown[uv[:, 1], uv[:, 0]]
            assert inside.all(), f"{name} frame {frame}: markers {np.flatnonzero(~inside)} outside"
            # The whole person stays in view: the silhouette never touches the border.
            assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def test_masks_equal_the_gt_mesh_silhouette(capture):
    cams = _cameras(capture)
    for frame in range(3):
        vertices, faces = _mesh(capture, frame)
        frags = rasterize(vertices, faces, list(cams.values()), cull_backfaces=True)
        for k, name in enumerate(cams):
            mask = cv2.imread(str(capture / "mask" / name / f"{frame:06d}.png"), cv2.IMREAD_GRAYSCALE)
            assert set(np.unique(mask)) <= {0, 255}
            np.testing.assert_array_equal(mask > 0, frags.mask[k])


def test_gt_texture_matches_the_image_at_visible_pixels(capture):
    from dynahuman_tools.body import load_body_model

    body = load_body_model("anny")
    frame = 1
    vertices, faces = _mesh(capture, frame)
    errors = gt_texture_errors(capture, frame, vertices, faces, _cameras(capture),
                               body.uv.numpy(), body.face_uv.numpy())
    assert len(errors) > 1000
    assert np.median(errors) < 0.03, np.median(errors)
    assert np.percentile(errors, 90) < 0.08, np.percentile(errors, 90)


def _clip(elbow: np.ndarray, fps: float) -> MotionClip:
    t = np.arange(len(elbow)) / fps
    ch = {k: np.zeros_like(t) for k in BODY_CHANNELS + ROOT_CHANNELS}
    ch["shoulder_abd_l"] = ch["shoulder_abd_r"] = np.full_like(t, -0.65)
    ch["elbow_l"] = elbow
    return MotionClip(times=t, channels=ch)


def test_cloth_state_lags_and_depends_on_velocity():
    fps = 30.0
    fast = _clip(np.concatenate([np.linspace(0, 1.2, 6), np.full(30, 1.2)]), fps)
    slow = _clip(np.linspace(0, 1.2, 36), fps)
    amp_fast, b_fast = dynamics.cloth_states(fast)["elbow_l"]
    amp_slow, b_slow = dynamics.cloth_states(slow)["elbow_l"]
    # Both clips reach 1.2 rad; right there the fast one's folds are more helical (it moved
    # faster) and right after stopping the fast one still relaxes (lag).
    assert abs(b_fast[5]) > abs(b_slow[35]) + 0.3
    assert amp_fast[5] > amp_fast[29] + 0.05
    # With the pose held, the state settles to the pose-only value.
    target = 1.2 / dynamics.REGIONS[0].max_angle
    assert amp_fast[-1] == pytest.approx(target, abs=0.02)
    # Same pose (0.48 rad) reached at different speeds → different cloth states.
    i_fast, i_slow = 2, 14
    assert fast.channels["elbow_l"][i_fast] == pytest.approx(slow.channels["elbow_l"][i_slow], abs=0.03)
    assert abs(amp_fast[i_fast] - amp_slow[i_slow]) > 0.05 or abs(b_fast[i_fast] - b_slow[i_slow]) > 0.2


def test_cloth_displacement_changes_with_pose(capture):
    cloth = np.load(capture / "gt" / "cloth.npz", allow_pickle=False)["cloth"]
    change = np.linalg.norm(cloth[2] - cloth[0], axis=1)
    assert change.max() > 5e-4
    clip = blend_sequence(["squat"], 40, 30.0)
    states = dynamics.cloth_states(clip)
    knee_amp = states["knee_l"][0]
    assert knee_amp[-1] > knee_amp[0] + 0.3  # deeper squat → stronger knee folds


def test_ingest_easymocap_accepts_the_capture(capture, tmp_path):
    from dynahuman_tools.ingest import ingest

    ds = ingest(capture, tmp_path / "dataset", format="easymocap")
    assert list(ds.camera_names) == ["cam00", "cam01", "cam02", "cam03"]
    assert list(ds.frames) == [0, 1, 2]
    cameras = json.loads((tmp_path / "dataset" / "cameras.json").read_text())
    original = _cameras(capture)
    for name, cam in original.items():
        np.testing.assert_allclose(cameras[name]["K"], cam.K, atol=1e-6)
        np.testing.assert_allclose(cameras[name]["t"], cam.t, atol=1e-6)
    mask = cv2.imread(str(tmp_path / "dataset" / "masks" / "cam00" / "000001.png"), cv2.IMREAD_GRAYSCALE)
    src = cv2.imread(str(capture / "mask" / "cam00" / "000001.png"), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(mask > 127, src > 127)


def test_cli_rejects_unknown_motion(tmp_path):
    import cli.synth

    app = typer.Typer()
    cli.synth.register(app)
    app.command("noop")(lambda: None)
    help_text = CliRunner().invoke(app, ["synth", "--help"]).output
    assert "Example" in help_text and "dyna synth" in help_text
    result = CliRunner().invoke(app, ["synth", str(tmp_path / "x"), "--motion", "walk,moonwalk"])
    assert result.exit_code != 0
    assert "moonwalk" in str(result.exception)


def test_distorted_cameras_keep_markers_inside_the_masks(tmp_path):
    out = tmp_path / "dist"
    synthesize(out, preset("test", frames=1, seed=2, distortion=True))
    kp = np.load(out / "gt" / "markers3d.npz", allow_pickle=False)["coco17_feet"][0]
    cams = _cameras(out)
    assert all(cam.has_distortion for cam in cams.values())
    for name, cam in cams.items():
        mask = cv2.imread(str(out / "mask" / name / "000000.png"), cv2.IMREAD_GRAYSCALE)
        grown = cv2.dilate(mask, np.ones((5, 5), np.uint8)) > 0
        uv = np.rint(cam.project(kp)).astype(int)
        assert grown[uv[:, 1], uv[:, 0]].all(), name


def test_every_motion_gives_a_finite_pose_with_feet_on_the_floor():
    from dynahuman_tools.body import load_body_model
    from dynahuman_tools.synth import MOTIONS
    from dynahuman_tools.synth.capture import _forward
    from dynahuman_tools.synth.motions import anny_pose

    body = load_body_model("anny")
    shape = body.default_shape().numpy()
    rest_j = body.rest_joints(body.default_shape()[None])[0].double().numpy()
    for name in MOTIONS:
        clip = blend_sequence([name, "walk"], 20, 15.0)
        pose = anny_pose(clip, body.joint_names, rest_j)
        assert np.isfinite(pose).all() and np.abs(pose).max() < 2 * np.pi, name
        out = _forward(body, pose, shape, np.repeat(rest_j[:1], 20, 0))
        height = out.vertices[..., 2].max(1).values - out.vertices[..., 2].min(1).values
        assert (height > 0.9).all(), name  # the body stays upright, never folds flat


def test_ply_writer_writes_the_bytes_plyfile_writes():
    import io

    from plyfile import PlyElement

    from dynahuman_tools.synth.capture import _ply_bytes

    rng = np.random.default_rng(0)
    vertices, faces = rng.normal(size=(50, 3)), rng.integers(0, 50, (80, 3))
    v = np.empty(len(vertices), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = vertices.astype(np.float32).T
    f = np.empty(len(faces), dtype=[("vertex_indices", "<i4", (3,))])
    f["vertex_indices"] = faces
    reference = io.BytesIO()
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")],
            text=False, byte_order="<").write(reference)
    assert _ply_bytes(vertices, faces) == reference.getvalue()
