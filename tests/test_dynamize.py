"""`dyna dynamize`, `dyna demo` end to end (test sizes), the report in a real browser, and the
dynamize building blocks (LBS of Gaussians, head joints, orbit cameras, motion files)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from avatardyn_models.dynamize import animate
from avatardyn_models.dynamize.cameras import orbit_path
from avatardyn_models.gaussians import Gaussians
from dynahuman_tools.errors import DynaError

METHODS = ["static_lbs", "static_texture", "ours", "reference"]


def test_demo_writes_every_method_for_every_frame_and_camera(demo_run):
    out = demo_run.out / "dynamize"
    manifest = json.loads((out / "dynamize.json").read_text())
    assert manifest["methods"] == METHODS
    frames, cameras = manifest["frames"], manifest["cameras"]
    assert len(frames) == 8 and len(cameras) == 4
    for method in METHODS:
        for cam in cameras:
            pngs = sorted((out / "renders" / method / cam).glob("*.png"))
            assert [int(p.stem) for p in pngs] == frames, (method, cam)
            assert (out / "renders" / method / f"{cam}.mp4").stat().st_size > 1000
    for method in ("ours", "static_lbs"):
        assert len(list((out / "ply" / method).glob("*.ply"))) == len(frames)
    index = json.loads((out / "textures" / "index.json").read_text())
    assert index["frames"] == frames
    assert (out / "video.mp4").stat().st_size > 1000 and (out / "side_by_side.mp4").stat().st_size > 1000
    assert set(manifest["seconds"]) >= {"check", "identity", "textures", "decode", "render"}


def test_demo_renders_the_held_out_subject_where_the_photos_show_it(demo_run):
    """The dynamized avatar overlaps the reference photo's silhouette (a wrong pose, shape or
    camera convention would not) and its colours are close where it does."""
    import cv2

    from dynahuman_tools.dataset import Dataset

    ds = Dataset.open(demo_run.out / "heldout_dataset")
    out = demo_run.out / "dynamize" / "renders" / "ours"
    frame, ious = ds.frames[4], []
    for cam in ds.camera_names:
        render = cv2.imread(str(out / cam / f"{frame:06d}.png"))
        ious.append(_iou(render.sum(2) > 30, ds.read_mask(cam, frame)))
    assert min(ious) > 0.5, ious


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_demo_eval_table_shows_ours_more_dynamic_than_the_baselines(demo_run):
    table = json.loads((demo_run.out / "eval" / "eval.json").read_text())
    rows = table["methods"]
    assert list(rows) == METHODS
    for method in METHODS:
        assert 15.0 < rows[method]["psnr"] < 60.0 and 0.3 < rows[method]["ssim"] <= 1.0, method
    assert rows["ours"]["texture dynamics"] > 0.0 and rows["reference"]["texture dynamics"] > 1e-3
    assert rows["static_lbs"]["texture dynamics"] == rows["static_texture"]["texture dynamics"] == 0.0
    assert rows["static_lbs"]["decoded dynamics"] == 0.0 and rows["ours"]["decoded dynamics"] > 0.0
    assert "eval.md" in str(demo_run.eval_table) and "| ours |" in demo_run.eval_table.read_text()


def test_demo_report_loads_in_chromium_with_every_image_and_video(demo_run):
    from browser import chromium_page

    html = demo_run.report
    assert html.is_file() and html.stat().st_size > 50_000
    with chromium_page(1100, 900) as page:
        page.goto(html.as_uri())
        page.wait_for_function("[...document.querySelectorAll('video')].every(v => v.readyState >= 2)",
                               timeout=30_000)
        broken = page.evaluate("[...document.images].filter(i => !i.complete || i.naturalWidth === 0).length")
        videos = page.evaluate("document.querySelectorAll('video').length")
        closeups = page.evaluate(
            "[...[...document.querySelectorAll('section')].find(s => s.querySelector('h2').textContent === "
            "'Close-ups').querySelectorAll('video')].map(v => [v.readyState, v.videoWidth, v.duration])")
        text = page.inner_text("body")
        page.locator("iframe").scroll_into_view_if_needed()
        viewer = next(f for f in page.frames if f != page.main_frame)
        viewer.wait_for_function("window.viewerReady === true", timeout=60_000)
        renderer = viewer.evaluate("window.viewer.rendererInfo()")
        shot = page.screenshot(full_page=True)
        assert page.console_errors == [] and page.outside_requests == []
    assert broken == 0 and videos >= 5
    assert len(closeups) == 5  # one per region, every method's tile side by side
    for ready, width, duration in closeups:
        assert ready >= 2 and width == 160 * len(METHODS) and duration > 0
    assert "static-texture decoder" in text and "Metrics" in text
    assert "SwiftShader" in str(renderer)  # the embedded 4D viewer runs real WebGL
    import cv2

    image = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
    assert image.std() > 10


def test_dynamize_refuses_mismatched_inputs_before_any_work(demo_run, tmp_path):
    from avatardyn_models.dynamize import DynamizeConfig, dynamize

    runs = demo_run.out / "runs"
    base = dict(avatar=str(demo_run.out / "heldout_still"), motion="walk", ggd=str(runs / "ggd"),
                dtg=str(runs / "dtg"), out=str(tmp_path / "out"), pipeline={"texture_resolution": 128})
    junk = tmp_path / "avatar.xyz"
    junk.write_text("not an avatar")
    with pytest.raises(DynaError, match="avatar.xyz"):
        dynamize(DynamizeConfig(**{**base, "avatar": str(junk)}), progress=False)
    with pytest.raises(DynaError, match="not a multiple"):
        dynamize(DynamizeConfig(**{**base, "pipeline": {"texture_resolution": 96}}), progress=False)
    with pytest.raises(DynaError, match="static-texture|dynamic-texture|'static'"):
        dynamize(DynamizeConfig(**{**base, "ggd": str(runs / "ggd_static")}), progress=False)
    motion = tmp_path / "smplx_motion.npz"
    np.savez(motion, pose=np.zeros((10, 55, 3), np.float32), body_model=np.array("smplx"))
    with pytest.raises(DynaError, match="smplx"):
        dynamize(DynamizeConfig(**{**base, "motion": str(motion)}), progress=False)
    assert not (tmp_path / "out").exists()


def _gaussians(n: int = 50, seed: int = 0) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    return Gaussians(torch.randn(n, 3, generator=g), torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1),
                     torch.rand(n, 3, generator=g) * 0.01 + 0.001, torch.rand(n, generator=g), torch.rand(n, 3, generator=g))


def _rotation_z(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_skin_gaussians_moves_with_a_rigid_joint_and_keeps_scales():
    g = _gaussians()
    J = 3
    weights = torch.zeros(len(g), J)
    weights[:, 1] = 1.0
    source = torch.eye(4).repeat(J, 1, 1)
    target = source.clone()
    target[1, :3, :3] = _rotation_z(0.7)
    target[1, :3, 3] = torch.tensor([0.1, -0.2, 0.3])
    moved = animate.skin_gaussians(g, weights, source, target)
    expected = g.means @ _rotation_z(0.7).T + torch.tensor([0.1, -0.2, 0.3])
    torch.testing.assert_close(moved.means, expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(moved.scales, g.scales)
    # The Gaussian's axes rotate with the joint: compare the rotation matrices.
    from avatardyn_models.gaussians.reference import quat_to_rotmat

    torch.testing.assert_close(quat_to_rotmat(moved.quats), _rotation_z(0.7) @ quat_to_rotmat(g.quats),
                               atol=1e-5, rtol=0)


def test_skin_gaussians_from_a_posed_source_back_to_rest_is_the_inverse():
    """Exact for Gaussians on one joint each (blended LBS matrices have no exact inverse)."""
    g = _gaussians(seed=1)
    weights = torch.nn.functional.one_hot(torch.arange(len(g)) % 2, 2).float()
    rest = torch.eye(4).repeat(2, 1, 1)
    posed = rest.clone()
    posed[0, :3, :3], posed[1, :3, :3] = _rotation_z(0.3), _rotation_z(-0.2)
    there = animate.skin_gaussians(g, weights, rest, posed)
    back = animate.skin_gaussians(there, weights, posed, rest)
    torch.testing.assert_close(back.means, g.means, atol=1e-5, rtol=0)
    torch.testing.assert_close(back.quats * back.quats[:, :1].sign(), g.quats * g.quats[:, :1].sign(),
                               atol=1e-5, rtol=0)


def test_head_joints_of_anny_are_the_head_and_its_children(anny_body):
    names = [anny_body.joint_names[i] for i in animate.head_joint_ids(anny_body)]
    assert "head" in names and "eye.L" in names and "eye.R" in names
    assert not any(n.startswith(("neck", "upperarm", "pelvis")) for n in names)


def test_orbit_cameras_circle_the_subject_and_keep_it_centred():
    points = np.random.default_rng(0).uniform([-0.3, -0.2, 0.0], [0.3, 0.2, 1.8], (500, 3))
    cams = orbit_path(points, 12, size=256)
    centre = (points.min(0) + points.max(0)) / 2
    eyes = np.array([c.center for c in cams])
    radii = np.linalg.norm(eyes[:, :2] - centre[:2], axis=1)
    assert np.ptp(radii) < 1e-6
    angles = np.unwrap(np.arctan2(eyes[:, 1] - centre[1], eyes[:, 0] - centre[0]))
    assert abs(angles[-1] - angles[0] - 2 * math.pi * 11 / 12) < 1e-6
    for cam in cams:
        uv = cam.project(points)
        assert np.allclose(cam.project(centre[None])[0], [127.5, 127.5], atol=1e-6)
        assert (uv >= 0).all() and (uv < 256).all()


def test_amass_motion_files_load_as_smplx_and_are_refused_by_anny(tmp_path, anny_body):
    from avatardyn_models.dtg.conditioning import load_motion

    path = tmp_path / "amass.npz"
    poses = np.random.default_rng(0).normal(0, 0.1, (7, 156)).astype(np.float32)
    np.savez(path, poses=poses, trans=np.ones((7, 3), np.float32), mocap_framerate=np.array(60.0))
    motion = load_motion(path)
    assert motion.pose.shape == (7, 55, 3) and motion.body_model == "smplx" and motion.fps == 60.0
    np.testing.assert_array_equal(motion.pose[:, 22:25], 0.0)  # jaw + eyes at rest
    np.testing.assert_array_equal(motion.pose[:, 25:].reshape(7, -1), poses[:, 66:])
    with pytest.raises(DynaError, match="amass.npz") as err:
        load_motion(path, anny_body)
    assert "smplx" in str(err.value)


def _zero_pose_avatar(demo_run, path):
    """A 3DGS avatar of the held-out subject in its identity (A-)pose: the trained GGD's
    decoding of its identity texture, exported like an LHM avatar."""
    from avatardyn_models.dynamize.identity import load_identity
    from avatardyn_models.gaussians import write_ply
    from avatardyn_models.ggd.model import GGDecoder
    from avatardyn_models.ggd.render_ggd import resolve_checkpoint
    from avatardyn_models.ggd.texel_gaussians import TexelGaussians

    identity = load_identity(demo_run.out / "dynamize" / "identity")
    ggd = GGDecoder.from_pretrained(resolve_checkpoint(demo_run.out / "runs" / "ggd")).eval()
    R = ggd.config.resolution
    texels = TexelGaussians.for_body(identity.body, R)
    x = animate.decoder_inputs("dynamic", identity.texture[None, :3], identity.texture[None, 3:6], identity, R)
    params = animate.decode_params(ggd, texels, x)
    with torch.no_grad():
        body = identity.body(identity.pose[None], identity.shape[None], identity.transl[None],
                             identity.displacement[None])
    gaussians = texels.build(params, body.vertices.float(), body.transforms.float())[0]
    write_ply(gaussians, path)
    return gaussians


def test_dynamize_a_3dgs_avatar_skins_its_own_gaussians_and_keeps_its_head(demo_run, tmp_path):
    import cv2

    from avatardyn_models.dynamize import DynamizeConfig, dynamize
    from avatardyn_models.gaussians import read_ply
    from dynahuman_tools.dataset import Dataset

    avatar = _zero_pose_avatar(demo_run, tmp_path / "avatar.ply")
    runs, out = demo_run.out / "runs", tmp_path / "out"
    reference = demo_run.out / "heldout_dataset"
    result = dynamize(DynamizeConfig(
        avatar=str(tmp_path / "avatar.ply"), motion=str(demo_run.out / "heldout_motion" / "gt" / "body.npz"),
        ggd=str(runs / "ggd"), dtg=str(runs / "dtg"), out=str(out), cameras=str(reference),
        frames=4, steps=2, avatar_cameras=6, avatar_resolution=256,
        pipeline={"texture_resolution": 128, "detector": "mediapipe"}), progress=False)
    assert result.methods == ["static_lbs", "ours"]
    still = read_ply(out / "ply" / "static_lbs" / f"{result.frames[0]:06d}.ply")
    ours = read_ply(out / "ply" / "ours" / f"{result.frames[0]:06d}.ply")
    assert len(still) == len(avatar)  # the avatar's own Gaussians, skinned
    # Head replacement: ours holds some of the very Gaussians of the skinned avatar (the head),
    # the rest is decoded from the generated texture.
    skinned = {tuple(m) for m in still.means.tolist()}
    kept = sum(tuple(m) in skinned for m in ours.means.tolist())
    assert 0.02 * len(ours) < kept < 0.5 * len(ours)
    ds = Dataset.open(reference)
    frame = result.frames[-1]
    for cam in ds.camera_names:
        render = cv2.imread(str(out / "renders" / "static_lbs" / cam / f"{frame:06d}.png"))
        assert _iou(render.sum(2) > 30, ds.read_mask(cam, frame)) > 0.5, cam
