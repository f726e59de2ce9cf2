"""`dyna synth` cloth: folds where joints bend and never on skin, a hidden cloth state that
changes the folds and nothing else, slow fps-independent state walks, hem swing, fold
shading in the photos and GT colour/height that agree with them."""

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

from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.calib.easymocap import read_easymocap
from dynahuman_tools.raster import rasterize
from dynahuman_tools.synth import PRESETS, dynamics, preset, synthesize
from dynahuman_tools.synth.capture import build_scene
from dynahuman_tools.synth.garments import anny_landmarks, make_subject, part_weights
from dynahuman_tools.synth.motions import BODY_CHANNELS, ROOT_CHANNELS, MotionClip
from dynahuman_tools.synth.render import render_frame
from dynahuman_tools.texture.exr import read_exr

sys.path.insert(0, str(Path(__file__).parent))
from photo_checks import gt_texture_errors  # noqa: E402

# Subject 5 wears a long-sleeved shirt and trousers; jogging bends elbows and knees. The
# cameras are framed like the demo's (the test preset keeps the loose box framing).
DEMO = PRESETS["demo"]
CLOTH = dict(frames=2, motions=("jog",), seed=5, atlas_resolution=256,
             framing_margin=DEMO.framing_margin, camera_distance=DEMO.camera_distance,
             ring_elevations=DEMO.ring_elevations)


@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> tuple[Path, Path]:
    """Two `test`-preset captures of the same jog, cloth seeds 5 (default) and 99."""
    root = tmp_path_factory.mktemp("cloth")
    synthesize(root / "a", preset("test", **CLOTH))
    synthesize(root / "b", preset("test", cloth_seed=99, **CLOTH))
    return root / "a", root / "b"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _clip(elbow: float, frames: int = 10, fps: float = 30.0) -> MotionClip:
    t = np.arange(frames) / fps
    ch = {k: np.zeros_like(t) for k in BODY_CHANNELS + ROOT_CHANNELS}
    ch["shoulder_abd_l"] = ch["shoulder_abd_r"] = np.full_like(t, -0.65)
    ch["elbow_l"] = np.full_like(t, elbow)
    return MotionClip(times=t, channels=ch)


@pytest.fixture(scope="module")
def long_sleeves(anny_body):
    """(rest vertices, part memberships, garment mask, fade, rest joints) of subject 5."""
    shape = anny_body.default_shape()[None]
    rest = anny_body.rest_vertices(shape)[0].double().numpy()
    rest_j = anny_body.rest_joints(shape)[0].double().numpy()
    subject = make_subject(5, shape[0].numpy(), anny_landmarks(anny_body.joint_names, rest_j))
    parts = part_weights(anny_body.joint_names, anny_body.lbs_weights.numpy())
    garment = subject.garment_weight(rest, parts)
    fade = dynamics.garment_fade(garment, anny_body.faces.numpy())
    joints = {n: rest_j[i] for i, n in enumerate(anny_body.joint_names)}
    return rest, parts, garment, fade, joints


def test_folds_deepen_at_a_bent_elbow_and_are_zero_on_skin(long_sleeves):
    rest, parts, garment, fade, joints = long_sleeves
    near_elbow = np.linalg.norm(rest - joints["lowerarm01.L"], axis=1) < 0.07
    assert garment[near_elbow].mean() > 0.9  # the sleeve covers the elbow
    depth = {}
    for elbow in (0.0, 1.8):
        clip = _clip(elbow)
        cloth = dynamics.ClothState.draw(clip.times, np.random.default_rng(0))
        points = dynamics.fold_points(rest, parts, fade, joints, cloth, np.zeros(len(rest)))
        h = dynamics.fold_heights(points, dynamics.cloth_states(clip), cloth)
        assert h.shape == (10, len(rest)) and h.dtype == np.float32
        assert np.all(h[:, garment == 0] == 0.0)  # skin, hair and shoes never fold
        assert np.abs(h).max() <= dynamics.MAX_FOLD
        depth[elbow] = np.abs(h[-1, near_elbow]).max()
    assert depth[1.8] > 0.006  # a fully bent elbow: folds many millimetres deep
    assert depth[1.8] > 4 * depth[0.0]  # a straight arm keeps only shallow folds


def test_gt_height_marks_folds_at_the_bent_elbow_and_is_zero_on_skin(captures, anny_body):
    capture, _ = captures
    config = preset("test", **CLOTH)
    scene = build_scene(config)
    # The render atlas: h is exactly 0 wherever the albedo is not a garment.
    surface = scene.shading.surface
    points = surface.interpolate(scene.rest)
    memberships = np.clip(surface.interpolate(scene.parts.astype(np.float64)), 0, 1)
    masks = scene.subject.garment_masks(points, memberships)
    heights, _ = dynamics.fold_height(scene.shading.points, scene.seq.drive,
                                      scene.seq.cloth_state, 1)
    assert np.all(heights[~(masks["top"] | masks["bottom"])] == 0.0)
    # The GT layer (meters): deep at the bent elbows, 0 inside skin areas.
    height = read_exr(capture / "gt" / "textures" / "000001.exr")["height"][..., 0]
    tmap = TexelMap.for_body(anny_body, config.texture_resolution)
    texel_p = tmap.interpolate(scene.rest)
    texel_parts = np.clip(tmap.interpolate(scene.parts.astype(np.float64)), 0, 1)
    gt_masks = scene.subject.garment_masks(texel_p.reshape(-1, 3), texel_parts.reshape(-1, 10))
    garment = (gt_masks["top"] | gt_masks["bottom"]).reshape(tmap.valid.shape)
    skin = tmap.valid & (cv2.dilate(garment.astype(np.uint8), np.ones((3, 3), np.uint8)) == 0)
    assert skin.sum() > 1000 and np.all(height[skin] == 0.0)
    for joint in ("lowerarm01.L", "lowerarm01.R"):
        elbow = tmap.valid & (np.linalg.norm(texel_p - scene.seq.joints[joint], axis=-1) < 0.07)
        assert np.abs(height[elbow]).max() > 0.004, joint
    assert np.abs(height).max() <= dynamics.MAX_FOLD + 1e-4


def test_cloth_seed_changes_the_folds_and_nothing_else(captures):
    a, b = captures
    for name in ("intri.yml", "extri.yml", "gt/body.npz", "gt/markers3d.npz"):
        assert _digest(a / name) == _digest(b / name), name
    state_a = np.load(a / "gt" / "cloth_state.npz", allow_pickle=False)
    state_b = np.load(b / "gt" / "cloth_state.npz", allow_pickle=False)
    assert list(state_a["regions"]) == [r.name for r in dynamics.REGIONS]
    assert state_a["phase"].shape == (len(dynamics.REGIONS), 2)
    assert int(state_a["cloth_seed"]) == 5 and int(state_b["cloth_seed"]) == 99
    assert np.abs(state_a["phase"] - state_b["phase"]).max() > 0.5
    height_a = read_exr(a / "gt" / "textures" / "000001.exr")["height"]
    height_b = read_exr(b / "gt" / "textures" / "000001.exr")["height"]
    assert np.abs(height_a - height_b).max() > 0.004  # different folds …
    assert np.abs(height_a).max() == pytest.approx(np.abs(height_b).max(), rel=0.5)  # … as deep
    cloth_a = np.load(a / "gt" / "cloth.npz")["cloth"]
    cloth_b = np.load(b / "gt" / "cloth.npz")["cloth"]
    assert np.abs(cloth_a - cloth_b).max() > 1e-3
    jpg = "images/cam00/000001.jpg"
    assert _digest(a / jpg) != _digest(b / jpg)


def test_cloth_state_walks_have_a_one_second_memory_at_any_fps():
    for fps in (10.0, 40.0):
        times = np.arange(int(3000 * fps)) / fps
        z = dynamics.ou_walks(times, np.random.default_rng(1), 1, dynamics.TAU_CLOTH)[0]
        lag = int(fps)  # one second
        assert z.var() == pytest.approx(1.0, abs=0.15), fps
        assert np.corrcoef(z[:-lag], z[lag:])[0, 1] == pytest.approx(np.exp(-1.0), abs=0.06), fps
        assert np.corrcoef(z[:-1], z[1:])[0, 1] > 0.9  # slow from frame to frame
    state = dynamics.ClothState.draw(np.arange(300) / 30.0, np.random.default_rng(2))
    assert state.wavelength.min() >= 0.03 and state.wavelength.max() <= 0.08
    assert 0.005 < state.offset.std() < 0.04


def test_loose_hem_lags_and_swings_after_the_root_stops_accelerating():
    fps, frames = 30.0, 120
    t = np.arange(frames) / fps
    clip = MotionClip(times=t, channels={k: np.zeros_like(t) for k in BODY_CHANNELS + ROOT_CHANNELS})
    accelerating = t < 0.6
    speed = np.where(accelerating, 2.0 * t, 1.2)  # 2 m/s² along −y for 0.6 s, then coasting
    transl = np.zeros((frames, 3))
    transl[:, 1] = -np.cumsum(speed) / fps
    rest = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.3]])
    swing = dynamics.swing_displacements(clip, transl, np.zeros(frames), rest,
                                         np.array([0.0, 1.0]), 0.0, skirt=False)
    assert np.all(swing[:, 0] == 0.0)  # a vertex that does not swing
    y = swing[:, 1, 1]
    start = int(0.5 * fps)
    assert y[start] > 0.02  # accelerating forward (−y), the hem hangs back (+y)
    after = y[int(0.6 * fps):]
    assert after.min() < -0.005  # released, it swings past its rest place (overshoot) …
    assert np.abs(y[-15:]).max() < 0.3 * y[start]  # … and settles


def _detail(rgb: np.ndarray) -> np.ndarray:
    """[B, H, W] luminance minus its 5 × 5 local mean: the shading's fine detail (smooth
    shading of the limbs' roundness and the lighting cancel)."""
    lum = (rgb.astype(np.float32) @ np.array([0.2126, 0.7152, 0.0722], np.float32)) / 255.0
    return np.stack([view - cv2.blur(view, (5, 5)) for view in lum])


def test_folds_show_as_shading_contrast_in_the_photos():
    config = preset("test", **{**CLOTH, "resolution": 224, "atlas_resolution": 512})
    scene = build_scene(config)
    seq, faces, frame = scene.seq, scene.body.faces.numpy(), 1
    scene.shading.texel_albedo[:] = 0.5  # plain grey cloth: what varies is the shading
    folded, _ = scene.shading.frame(seq, frame)
    flat_h = np.zeros(scene.shading.surface.count, np.float32)
    flat = scene.shading.radiance(flat_h, flat_h, seq.base_vertices[frame], seq.base_normals[frame])
    images = [render_frame(atlas, faces, seq.vertices[frame], scene.cameras, scene.backgrounds,
                           ssaa=config.ssaa).rgb for atlas in (folded, flat)]
    # Pixels that see the sleeves around the elbows and the trousers around the hips (rest
    # positions within 8 cm of the joints), away from silhouette edges.
    frags = rasterize(seq.vertices[frame], faces, scene.cameras, cull_backfaces=True)
    covered = frags.tri_id >= 0
    rest = np.einsum("nk,nkc->nc", frags.bary[covered], scene.rest[faces[frags.tri_id[covered]]])
    interior = np.stack([cv2.erode(c.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                         for c in covered])
    for joints in (("lowerarm01.L", "lowerarm01.R"), ("upperleg01.L", "upperleg01.R")):
        near = np.zeros(len(rest), bool)
        for joint in joints:
            near |= np.linalg.norm(rest - seq.joints[joint], axis=1) < 0.08
        region = np.zeros(covered.shape, bool)
        region[covered] = near
        region &= interior
        assert region.sum() > 150, joints
        contrast = [_detail(im)[region].std() for im in images]
        assert contrast[0] > 1.3 * contrast[1], (joints, contrast)
    # Skin does not fold: the face and hands look the same either way.
    head = np.zeros(covered.shape, bool)
    head[covered] = rest[:, 2] > seq.joints["neck01"][2] + 0.05
    assert head.sum() > 100
    np.testing.assert_array_equal(images[0][head], images[1][head])


def test_gt_colour_matches_the_photos_on_folded_cloth(captures, anny_body):
    capture, _ = captures
    cams = read_easymocap(capture / "intri.yml", capture / "extri.yml")
    frame = 1
    ply = PlyData.read(str(capture / "gt" / "meshes" / f"{frame:06d}.ply"))
    vertices = np.stack([ply["vertex"][k] for k in "xyz"], 1).astype(np.float64)
    faces = np.stack(ply["face"]["vertex_indices"]).astype(np.int32)

    def folded(layers, x, y):
        return np.abs(cv2.remap(layers["height"], x, y, cv2.INTER_LINEAR)[0]) > 0.002

    errors = gt_texture_errors(capture, frame, vertices, faces, cams, anny_body.uv.numpy(),
                               anny_body.face_uv.numpy(), select=folded)
    assert len(errors) > 150
    # The same tolerances as on the whole body (tests/test_synth.py).
    assert np.median(errors) < 0.03, np.median(errors)
    assert np.percentile(errors, 90) < 0.08, np.percentile(errors, 90)


def test_subject_fills_most_of_the_image_height(captures):
    capture, _ = captures
    framing = json.loads((capture / "synth.json").read_text())["framing"]
    assert framing["median_mask_height_fraction"] >= 0.8
    fractions = []
    for mask_path in sorted((capture / "mask").rglob("*.png")):
        mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) > 0
        rows = np.flatnonzero(mask.any(1))
        fractions.append((rows[-1] - rows[0] + 1) / mask.shape[0])
        assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    assert np.median(fractions) == pytest.approx(framing["median_mask_height_fraction"], abs=1e-3)


def test_cli_cloth_seed_reaches_the_capture(tmp_path):
    import cli.synth

    app = typer.Typer()
    cli.synth.register(app)
    app.command("noop")(lambda: None)  # a second command keeps `synth` a subcommand
    out = tmp_path / "cap"
    result = CliRunner().invoke(app, ["synth", str(out), "--preset", "test", "--frames", "1",
                                      "--cameras", "1", "--cloth-seed", "7"])
    assert result.exit_code == 0, result.output
    assert "image height" in result.output
    config = json.loads((out / "synth.json").read_text())["config"]
    assert config["cloth_seed"] == 7 and config["seed"] == 0
    assert int(np.load(out / "gt" / "cloth_state.npz")["cloth_seed"]) == 7


@pytest.mark.parametrize("distortion", [False, True])
def test_zoomed_dome_fills_the_frame_and_keeps_every_point_inside(distortion):
    from dynahuman_tools.synth.dome import dome_cameras

    rng = np.random.default_rng(3)
    # A walking person's envelope: 1.8 m tall, drifting 0.6 m sideways.
    points = rng.uniform([-0.3, -0.2, 0.0], [0.9, 0.2, 1.8], (4000, 3))
    cameras = dome_cameras(points, 12, 256, np.random.default_rng(0), distortion=distortion,
                           fit_margin=0.02, distance=(4.5, 5.5), elevations_deg=(2.0, 14.0, 26.0))
    for cam in cameras:
        uv = cam.project(points)
        assert uv.min() >= 0.02 * 256 - 1e-6 and uv.max() <= 256 - 1 - 0.02 * 256 + 1e-6, cam.name
        span = (uv.max(0) - uv.min(0)) / 256
        assert span.max() > 0.9, (cam.name, span)  # zoomed until one direction is nearly full
