"""Body tracking: kinematics, initialisation, fitting, chunk blending, the stage, export."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dynahuman_tools.body.lbs import axis_angle_to_matrix
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError, StageError
from dynahuman_tools.track.config import TrackConfig
from dynahuman_tools.track.fit import Motion
from dynahuman_tools.track.init import initial_global, kabsch
from dynahuman_tools.track.io import fill_missing_markers
from dynahuman_tools.track.kinematics import FitBody, voxel_subsample
from dynahuman_tools.track.priors import free_joints
from dynahuman_tools.track.step1 import fit_step1, initial_motion, key_frame_rows
from dynahuman_tools.track.step2 import fit_step2
from dynahuman_tools.track.step3 import blend_chunks, blend_weights, chunk_ranges, fit_step3
from dynahuman_tools.track.synthetic import synthetic_sequence

LAYOUT = "coco17_feet"
FAST = TrackConfig(step1_iterations=120, shape_points_iterations=20, step2_iterations=10,
                   step2_rounds=2, step3_iterations=10, step3_rounds=1)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """As the stage does: small tensors are ~10× slower with intra-op threads on 2 busy cores."""
    from dynahuman_tools.track.stage import single_threaded

    with single_threaded():
        yield


@pytest.fixture(scope="module")
def fit_body(anny_body):
    rest = anny_body.rest_vertices(anny_body.default_shape()[None])[0].detach().numpy()
    return FitBody(anny_body, LAYOUT, torch.from_numpy(voxel_subsample(rest, FAST.surface_spacing)))


def _names(body):
    return body.marker_layouts()[LAYOUT]


def _mpjpe_mm(body, motion, shape, gt_joints):
    with torch.no_grad():
        out = body(torch.tensor(motion.pose(), dtype=torch.float32), torch.as_tensor(shape)[None],
                   torch.tensor(motion.transl, dtype=torch.float32))
    return float(np.linalg.norm(out.joints.numpy() - gt_joints, axis=-1).mean() * 1000)


def test_fit_body_matches_forward(anny_body, fit_body):
    torch.manual_seed(0)
    pose = 0.3 * torch.randn(4, anny_body.num_joints, 3)
    shape = (anny_body.default_shape() + 0.1 * torch.randn(anny_body.shape_dim))[None]
    transl = torch.randn(4, 3)
    out = anny_body(pose, shape, transl)
    rest = fit_body.rest_state(shape)
    joints, transforms = fit_body.transforms(axis_angle_to_matrix(pose), rest, transl)
    assert torch.allclose(transforms, out.transforms[:, :, :3], atol=1e-5)
    assert torch.allclose(joints, out.joints, atol=1e-5)
    marker_error = (fit_body.markers(transforms, rest) - anny_body.markers(LAYOUT, out)).abs().max()
    assert marker_error < 1e-4, marker_error  # float32 sums in another order: < 0.1 mm
    points, normals = fit_body.surface(transforms, rest)
    assert torch.allclose(points, out.vertices[:, fit_body.sample_ids], atol=1e-5)
    assert torch.allclose(normals.norm(dim=-1), torch.ones(()), atol=1e-4)


def test_voxel_subsample_is_even():
    rng = np.random.default_rng(0)
    dense = rng.random((20000, 3)) * [0.1, 1.0, 1.0]  # a dense slab
    ids = voxel_subsample(dense, 0.1)
    assert len(ids) == len(np.unique(np.floor(dense / 0.1), axis=0))
    assert np.all(np.diff(ids) > 0)


def test_kabsch_recovers_a_rotation_from_coplanar_points():
    rng = np.random.default_rng(1)
    source = np.array([[0.2, 0.0, 0.5], [-0.2, 0.0, 0.5], [0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]])
    rotation = Rotation.random(random_state=2).as_matrix()
    target = source @ rotation.T + [1.0, 2.0, 3.0]
    r, t = kabsch(source, target + rng.normal(0, 1e-4, target.shape), np.ones(4))
    assert np.abs(r - rotation).max() < 2e-3
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.abs(t - [1.0, 2.0, 3.0]).max() < 2e-3


@pytest.mark.parametrize("name, rotation", [
    ("lying on its back", Rotation.from_euler("x", -90, degrees=True)),
    ("facing +x", Rotation.from_euler("z", 90, degrees=True)),
    ("upside down, turned", Rotation.from_euler("xz", [180, 135], degrees=True)),
])
def test_global_init_for_any_orientation(anny_body, fit_body, name, rotation):
    seq = synthetic_sequence(anny_body, 3, ("walk",), marker_noise=0.005, points=10,
                             world_rotation=rotation.as_matrix())
    track = fill_missing_markers(seq.frames, seq.markers[..., :3], seq.markers[..., 3], FAST)
    motion = initial_motion(fit_body, track, _names(anny_body), anny_body.default_shape())
    gt_root = Rotation.from_rotvec(seq.pose[:, 0].astype(np.float64))
    error = (Rotation.from_matrix(motion.root) * gt_root.inv()).magnitude()
    assert np.degrees(error).max() < 12, name
    assert np.abs(motion.transl - seq.transl).max() < 0.08, name


def test_initial_global_translation_convention():
    # forward rotates about the root joint r0: x = R (m − r0) + r0 + t.
    rest = np.array([[0.2, 0.0, 0.5], [-0.2, 0.0, 0.5], [0.1, 0.0, 0.0], [-0.1, 0.0, 0.0], [0.0, -0.1, 0.7]])
    names = ["left_shoulder", "right_shoulder", "left_hip", "right_hip", "nose"]
    root = np.array([0.0, 0.0, 0.1])
    rotation = Rotation.from_euler("y", 40, degrees=True).as_matrix()
    transl = np.array([0.5, -1.0, 2.0])
    observed = (rest - root) @ rotation.T + root + transl
    r, t = initial_global(observed[None], np.ones((1, 5)), rest, names, root)
    assert np.allclose(r[0], rotation, atol=1e-9) and np.allclose(t[0], transl, atol=1e-9)


def test_missing_markers_are_interpolated_and_flagged():
    frames = np.arange(10)
    positions = np.zeros((10, 8, 3))
    positions[..., 0] = frames[:, None] * 0.1  # every marker moves along x
    confidence = np.ones((10, 8))
    confidence[3:5, 2] = 0.05  # weak → missing
    confidence[7] = 0.0  # the whole frame missing
    positions[7] = np.nan
    config = TrackConfig(min_markers=4)
    track = fill_missing_markers(frames, positions, confidence, config)
    assert track.interpolated[3:5, 2].all() and track.interpolated[7].all()
    assert track.interpolated.sum() == 2 + 8
    assert np.allclose(track.positions[:, :, 0], frames[:, None] * 0.1, atol=1e-6)
    assert np.allclose(track.confidence[track.interpolated], config.interpolated_confidence)
    assert list(np.flatnonzero(track.frames_interpolated)) == [3, 4, 7]
    with pytest.raises(StageError, match="no frame has 4 markers"):
        fill_missing_markers(frames, positions, np.zeros((10, 8)), config)


def test_recover_known_pose_and_shape(anny_body, fit_body):
    shape = np.array([0.6, 0.4, 0.5, 0.45, 0.65, 0.5], np.float32)
    seq = synthetic_sequence(anny_body, 24, ("walk",), shape=shape, marker_noise=0.005, points=1500, seed=3)
    track = fill_missing_markers(seq.frames, seq.markers[..., :3], seq.markers[..., 3], FAST)
    free = free_joints(anny_body, LAYOUT)
    rows = key_frame_rows(np.ones(24, bool), FAST.shape_points_frames)
    step1 = fit_step1(fit_body, free, FAST, track, _names(anny_body), {int(r): seq.scans[r] for r in rows})
    mpjpe1 = _mpjpe_mm(anny_body, step1.motion, step1.shape, seq.joints)
    step2 = fit_step2(fit_body, free, FAST, step1.motion, step1.shape, track, seq.scans)
    mpjpe2 = _mpjpe_mm(anny_body, step2, step1.shape, seq.joints)
    assert mpjpe1 < 25 and mpjpe2 < 20, (mpjpe1, mpjpe2)
    # What shape mostly decides is the skeleton: rest joints within a centimetre.
    with torch.no_grad():
        est = anny_body.rest_joints(step1.shape[None])[0]
        gt = anny_body.rest_joints(torch.as_tensor(shape)[None])[0]
    assert float((est - gt).norm(dim=-1).mean()) < 0.012


def test_chunk_ranges_cover_with_overlap():
    assert chunk_ranges(50, 120, 20) == [(0, 50)]
    for frames in (121, 220, 300, 1000):
        ranges = chunk_ranges(frames, 120, 20)
        assert ranges[0][0] == 0 and ranges[-1][1] == frames
        assert all(b - a == 120 for a, b in ranges)
        assert all(r0[1] - r1[0] >= 20 for r0, r1 in zip(ranges, ranges[1:]))


def test_blend_weights_are_linear_ramps_summing_to_one():
    ranges = [(0, 120), (100, 220)]
    w = blend_weights(ranges, 220)
    assert np.allclose(w.sum(0), 1.0)
    assert np.allclose(w[0, :100], 1.0) and np.allclose(w[1, 120:], 1.0)
    ramp = w[1, 100:120]
    assert np.allclose(np.diff(ramp), 1.0 / 21) and 0 < ramp[0] < 0.1


def test_blending_two_disagreeing_chunks_has_no_jump():
    # Two chunk solutions that differ by a constant offset: the blend moves from one to the
    # other in equal steps across the overlap instead of jumping at one frame.
    frames, ranges = 220, [(0, 120), (100, 220)]
    chunks = []
    for offset, (a, b) in zip((0.0, 0.05), ranges):
        n = b - a
        root = Rotation.from_rotvec(np.tile([0.0, 0.0, 10.0 * offset], (n, 1))).as_matrix()
        chunks.append(Motion(root, np.full((n, 3, 3), offset), np.full((n, 3), offset)))
    blended = blend_chunks(chunks, ranges, frames)
    steps = np.abs(np.diff(blended.transl[:, 0]))
    assert steps.max() <= 0.05 / 21 + 1e-9
    assert np.allclose(blended.transl[:100], 0.0) and np.allclose(blended.transl[120:], 0.05)
    assert np.allclose(np.linalg.det(blended.root), 1.0)


def test_two_chunk_step3_is_continuous(anny_body, fit_body):
    config = TrackConfig(chunk_frames=30, chunk_overlap=8, step3_iterations=8, step3_rounds=1)
    seq = synthetic_sequence(anny_body, 52, ("walk",), marker_noise=0.005, points=600, seed=5)
    track = fill_missing_markers(seq.frames, seq.markers[..., :3], seq.markers[..., 3], config)
    free = free_joints(anny_body, LAYOUT)
    shape = torch.as_tensor(seq.shape)
    noisy = Motion.from_pose(seq.pose + np.random.default_rng(0).normal(0, 0.03, seq.pose.shape), seq.transl)
    ranges = chunk_ranges(52, config.chunk_frames, config.chunk_overlap)
    assert len(ranges) == 2
    chunks = []
    for a, b in ranges:
        rows = np.arange(a, b)
        guarded = fit_step3(fit_body, free, config, noisy.take(rows), shape, track.take(rows),
                            [seq.scans[r] for r in rows], 30.0)
        chunks.append(guarded.motion)
    blended = blend_chunks(chunks, ranges, 52)
    with torch.no_grad():
        out = anny_body(torch.tensor(blended.pose(), dtype=torch.float32), shape[None],
                        torch.tensor(blended.transl, dtype=torch.float32))
    motion = out.vertices.diff(dim=0).norm(dim=-1).mean(1).numpy()  # [F-1] per-step vertex motion
    borders = [ranges[1][0] - 1, ranges[1][0], ranges[0][1] - 1, ranges[0][1]]
    elsewhere = np.delete(motion, borders)
    assert motion[borders].max() <= 2.0 * np.median(elsewhere)


def test_free_joints_are_closed_under_parents(anny_body):
    free = set(free_joints(anny_body, LAYOUT).tolist())
    parents = anny_body.parents.tolist()
    assert 0 not in free
    assert all(parents[j] in free or parents[j] == 0 for j in free)
    names = {anny_body.joint_names[j] for j in free}
    assert {"upperleg01.L", "lowerleg01.R", "upperarm01.L", "lowerarm01.R", "neck01"} <= names


def _small_dataset(root, body, frames=14, missing_cloud=(5,), missing_markers=(9,), garbled_markers=()):
    """A dataset built by hand: one camera, GT-derived markers and point clouds; the markers
    of `garbled_markers` frames are 8 cm off (a detector gone wrong)."""
    from dynahuman_tools.camera import look_at
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.io import write_npz
    from dynahuman_tools.recon.ply import write_point_cloud
    from dynahuman_tools.recon.surface import PointCloud

    seq = synthetic_sequence(body, frames, ("walk",), marker_noise=0.004, points=1200, seed=7)
    camera = look_at("cam0", np.array([0.0, -4.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]),
                     focal=300.0, width=64, height=64)
    ds = Dataset.create(root, subject="synthetic", fps=30.0, frames=list(range(frames)),
                        cameras={"cam0": camera}, source={"kind": "test"}, up_axis="+z")
    markers = seq.markers.copy()
    for f in missing_markers:
        markers[f, :, 3] = 0.0
    for f in garbled_markers:
        markers[f, :, :3] += 0.08 * np.random.default_rng(f).choice([-1.0, 1.0], markers[f, :, :3].shape) / np.sqrt(3)
    write_npz(root / "markers" / "markers3d.npz", frames=seq.frames, markers=markers,
              names=np.array(_names(body)), layout=np.array(LAYOUT))
    for f in range(frames):
        if f not in missing_cloud:
            scan = seq.scans[f]
            write_point_cloud(root / "recon" / f"{f:06d}.ply",
                              PointCloud(scan.points, scan.normals, np.zeros_like(scan.points, np.uint8)))
    return ds, seq


def test_track_stage_end_to_end(anny_body, tmp_path):
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.track import export_meshes, read_track_result, track

    ds, seq = _small_dataset(tmp_path / "ds", anny_body, garbled_markers=(12,))
    config = TrackConfig(step1_iterations=90, shape_points_frames=3, shape_points_iterations=10,
                         step2_iterations=8, step2_rounds=2, step2_batch=5, step3_iterations=8,
                         step3_rounds=1, chunk_frames=8, chunk_overlap=2)
    report = track(ds, config, progress=False)
    assert report.ok, report.steps
    assert [report.steps[s].done for s in ("step1", "step2", "step3")] == [1, 3, 2]
    result = read_track_result(tmp_path / "ds" / "track" / "body.npz")
    assert result.body_model == "anny" and result.body_config == "anny"
    assert result.topology_id == anny_body.topology_id
    assert result.pose.shape == (14, anny_body.num_joints, 3) and result.pose.dtype == np.float32
    assert list(result.frames) == list(range(14))
    for step in (1, 2, 3):
        assert result.residuals[f"residual_markers_step{step}"].shape == (14,)
    points3 = result.residuals["residual_points_step3"]
    assert np.isnan(points3[5]) and np.isfinite(np.delete(points3, 5)).all()
    assert list(np.flatnonzero(result.flags["frames_without_points"])) == [5]
    assert list(np.flatnonzero(result.flags["frames_markers_interpolated"])) == [9]
    assert np.nanmedian(result.residuals["residual_markers_step3"]) < 0.02
    assert (tmp_path / "ds" / "track" / "residuals.png").stat().st_size > 10000
    mpjpe = _mpjpe_mm(anny_body, Motion.from_pose(result.pose, result.transl), result.shape, seq.joints)
    assert mpjpe < 30, mpjpe
    record = Dataset.open(tmp_path / "ds").stage("track")
    assert record["status"] == "done" and record["summary"]["chunks"] == 2
    assert record["params"]["config"]["chunk_frames"] == 8 and record["params"]["fps"] == 30.0
    # the frame with garbled markers is flagged, in body.npz, the record and `dyna info`
    assert list(np.flatnonzero(result.flags["frames_flagged"])) == [12]
    assert record["summary"]["flagged"] == [12]
    guarded = set(record["summary"]["step3_resolved"]) | set(record["summary"]["step3_fallback"])
    assert guarded == set(np.flatnonzero(result.flags["frames_step3_resolved"] | result.flags["frames_step3_fallback"]))
    for kind in ("markers", "points"):  # the guard's limit; NaN where a frame has no such residual
        step2 = result.residuals[f"residual_{kind}_step2"]
        assert not (result.residuals[f"residual_{kind}_step3"] > np.maximum(1.25 * step2, step2 + 0.003) + 1e-6).any()
    _assert_info_shows_flagged(tmp_path / "ds", [12])

    again = track(Dataset.open(tmp_path / "ds"), config, progress=False)
    assert [again.steps[s].skipped for s in ("step1", "step2", "step3")] == [1, 3, 2]
    assert all(r.done == 0 for r in again.steps.values())

    written = export_meshes(ds, tmp_path / "meshes", frames=[0, 13])
    from plyfile import PlyData

    ply = PlyData.read(str(written[1]))
    xyz = np.stack([ply["vertex"][c] for c in "xyz"], 1)
    assert {"s", "t"} <= set(ply["vertex"].data.dtype.names)
    assert len(xyz) >= anny_body.num_vertices and len(ply["face"].data) == len(anny_body.faces)
    with torch.no_grad():
        out = anny_body(torch.tensor(result.pose[13:]), torch.tensor(result.shape)[None],
                        torch.tensor(result.transl[13:]))
    assert np.abs(np.sort(xyz[:, 2])[[0, -1]] - np.sort(out.vertices[0, :, 2].numpy())[[0, -1]]).max() < 1e-5


def _assert_info_shows_flagged(root, frames):
    import typer
    from typer.testing import CliRunner

    import cli.info

    app = typer.Typer()
    cli.info.register(app)
    app.command("noop", hidden=True)(lambda: None)  # keep `info` a named subcommand
    result = CliRunner().invoke(app, ["info", str(root)], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert f"track: {len(frames)} frame(s) flagged" in result.output
    assert str(frames) in result.output and "--overlay-frames flagged" in result.output


def test_track_stage_bad_inputs(anny_body, tmp_path):
    from dynahuman_tools.camera import look_at
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.track import track

    camera = look_at("cam0", np.array([0.0, -4.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]),
                     focal=300.0, width=64, height=64)
    ds = Dataset.create(tmp_path / "ds", subject="s", fps=30.0, frames=[0, 1], cameras={"cam0": camera},
                        source={"kind": "test"}, up_axis="+z")
    with pytest.raises(StageError, match="markers3d.npz.*markers file not found.*dyna markers"):
        track(ds, progress=False)
    with pytest.raises(DynaError, match="SMPL-X needs its model files.*--body anny"):
        track(ds, body="smplx", progress=False)


def test_smplx_backend_run_completes_on_the_test_model(synth_test_dataset, smplx_test_model_dir, tmp_path):
    """The issue's SMPL-X check: the stage runs end to end (a random model: quality not measured)."""
    import shutil

    from dynahuman_tools.markers.stage import MarkersConfig, run_markers
    from dynahuman_tools.track import track
    from dynahuman_tools.track.io import read_track_result

    root = tmp_path / "ds"
    shutil.copytree(synth_test_dataset, root)
    ds = Dataset.open(root)
    run_markers(ds, MarkersConfig(detector="gt"), progress=False)
    report = track(Dataset.open(root), body="smplx", body_model_path=smplx_test_model_dir, progress=False)
    assert report.ok
    result = read_track_result(root / "track" / "body.npz")
    assert result.body_model == "smplx" and result.pose.shape[0] == len(ds.frames)
    assert np.isfinite(result.pose).all() and np.isfinite(result.transl).all()


def test_track_overlay_draws_the_body_over_the_photos(synth_test_dataset, tmp_path):
    import shutil

    import cv2

    from dynahuman_tools.io import read_npz, write_npz
    from dynahuman_tools.markers.stage import MarkersConfig, run_markers
    from dynahuman_tools.track import track
    from dynahuman_tools.track.overlay import write_track_overlays

    root = tmp_path / "ds"
    shutil.copytree(synth_test_dataset, root)
    ds = Dataset.open(root)
    run_markers(ds, MarkersConfig(detector="gt"), progress=False)
    # a detector gone wrong on one frame: its markers scattered by 8 cm, so it gets flagged
    markers_file = root / "markers" / "markers3d.npz"
    arrays = read_npz(markers_file, fix="-")
    bad = len(ds.frames) - 2
    arrays["markers"][bad, :, :3] += 0.08 * np.random.default_rng(0).choice([-1.0, 1.0], (arrays["markers"].shape[1], 3))
    write_npz(markers_file, **arrays)
    assert track(Dataset.open(root), progress=False).ok
    cam, frame = ds.camera_names[0], ds.frames[0]
    flagged = write_track_overlays(Dataset.open(root), cameras=[cam], flagged=True)
    assert flagged == [root / "track" / "overlay" / cam / f"{ds.frames[bad]:06d}.jpg"]
    written = write_track_overlays(Dataset.open(root), frames=[frame], cameras=[cam])
    assert written == [root / "track" / "overlay" / cam / f"{frame:06d}.jpg"]
    drawn = cv2.imread(str(written[0]))[..., ::-1].astype(int)
    photo = ds.read_image(cam, frame).astype(int)
    changed = np.abs(drawn - photo).max(axis=-1) > 40
    mask = ds.read_mask(cam, frame)
    # the drawing covers the person, not the background
    assert changed[mask].mean() > 0.5 and changed[~mask].mean() < 0.05
    with pytest.raises(StageError, match="not in the dataset"):
        write_track_overlays(Dataset.open(root), cameras=["nope"])


# ---- issue 18: physical-unit smoothing, the step-3 guard, flagged frames -------------------

def _sampled_joints(fps: float, seconds: float = 2.0) -> torch.Tensor:
    """[F, 3, 3] three 'joints' on one continuous trajectory (sinusoids of 0.7–1.3 Hz, 5–20 cm)."""
    t = np.arange(0.0, seconds, 1.0 / fps)[:, None, None]
    freq = np.array([0.7, 1.0, 1.3])[:, None]
    amplitude = np.array([0.2, 0.1, 0.05])[:, None]
    phase = np.arange(9).reshape(3, 3)
    return torch.tensor(amplitude * np.sin(2 * np.pi * freq * t + phase), dtype=torch.float32)


def test_acceleration_term_is_per_second_squared():
    from dynahuman_tools.track.losses import acceleration

    for scale in (float("inf"), 1.0):  # quadratic, and Charbonnier well inside its linear part
        low, high = (float(acceleration(_sampled_joints(fps), fps, scale)) for fps in (15.0, 60.0))
        assert abs(low / high - 1) < 0.03, (scale, low, high)
    # At 30 fps the quadratic part (Charbonnier well below its scale) with τ = 1/30 s is the
    # frame-unit term (weight 1) that step 3 was tuned with.
    values = _sampled_joints(30.0)
    frame_units = (values[2:] - 2 * values[1:-1] + values[:-2]).square().sum(-1).mean()
    physical = TrackConfig().smooth_joints ** 4 * acceleration(values, 30.0, float("inf"))
    assert torch.isclose(physical, frame_units, rtol=1e-4), (physical, frame_units)
    small = 1e-3 * values  # ≤ 4 mm/s²: Charbonnier is quadratic there
    assert torch.isclose(acceleration(small, 30.0, TrackConfig().accel_scale), acceleration(small, 30.0, float("inf")),
                         rtol=1e-4)


def _residuals(body, config, shape, motion, track, scans):
    from dynahuman_tools.track.evaluate import residuals
    from dynahuman_tools.track.guard import Residuals

    return Residuals.of(*residuals(body, config.layout, shape.numpy(), motion.pose(), motion.transl, track, scans))


def _step2_near_truth(fit_body, config, seq, track, seed=0):
    """Step 2 from the true pose perturbed by ~3°: what step 1 gives, without its cost."""
    free = free_joints(fit_body.body, LAYOUT)
    noise = np.random.default_rng(seed).normal(0.0, 0.05, seq.pose.shape)
    start = Motion.from_pose(seq.pose + noise, seq.transl)
    return fit_step2(fit_body, free, config, start, torch.as_tensor(seq.shape), track, seq.scans)


def test_body_smoothing_terms_are_the_same_in_seconds_at_15_and_60_fps(anny_body, fit_body):
    # Issue 18's swing (arms, elbow, knee, turning root) at 1 Hz as one continuous motion,
    # sampled at 15 and at 60 fps over one period of inner frames: every temporal term of
    # the fit costs the same (up to the 3 % by which a second difference at 15 fps
    # underestimates a 1 Hz acceleration), so the trade-off against the data terms
    # (means over frames too) is the same in seconds.
    from dynahuman_tools.track.fit import BodyFit, Observations, Smoothing
    from dynahuman_tools.track.synthetic import clip_sequence, swing_clip

    free = free_joints(anny_body, LAYOUT)
    config = TrackConfig()

    def terms(fps):
        seq = clip_sequence(anny_body, swing_clip(int(fps) + 2, fps, frequency=1.0), marker_noise=0.0, points=10)
        obs = Observations(torch.from_numpy(seq.markers[..., :3]), torch.from_numpy(seq.markers[..., 3]))
        fit = BodyFit(fit_body, free, config, Motion.from_pose(seq.pose, seq.transl), torch.as_tensor(seq.shape),
                      obs, smoothing=Smoothing(fps))
        with torch.no_grad():
            _, parts = fit.objective(optimize_shape=False, marker_scale=config.marker_scale, use_points=False)
        return parts

    low, high = terms(15.0), terms(60.0)
    for name in ("smooth_joints", "smooth_root"):
        assert low[name] > 1e-6 and abs(low[name] / high[name] - 1) < 0.05, (name, low[name], high[name])


def test_guard_keeps_step2_fit_on_fast_motion(anny_body, fit_body):
    # Issue 18's capture: arms swinging ±35° at 2.5 Hz, elbow, knee, root turning; 12 frames
    # at 30 fps, 1 cm marker noise.
    from dynahuman_tools.track.fit import Smoothing
    from dynahuman_tools.track.guard import breaches
    from dynahuman_tools.track.step2 import refine
    from dynahuman_tools.track.synthetic import clip_sequence, swing_clip

    config = TrackConfig()
    seq = clip_sequence(anny_body, swing_clip(12, 30.0), marker_noise=0.01, points=1000, seed=1)
    track = fill_missing_markers(seq.frames, seq.markers[..., :3], seq.markers[..., 3], config)
    shape = torch.as_tensor(seq.shape)
    free = free_joints(anny_body, LAYOUT)
    step2 = _step2_near_truth(fit_body, config, seq, track)
    reference = _residuals(anny_body, config, shape, step2, track, seq.scans)
    # Step 3 as it was: the same weights at 30 fps, quadratic in the acceleration, unguarded.
    quadratic = TrackConfig(accel_scale=float("inf"), root_accel_scale=float("inf"))
    before = refine(fit_body, free, quadratic, step2, shape, track, seq.scans, smoothing=Smoothing(30.0),
                    rounds=config.step3_rounds, iterations=config.step3_iterations)
    assert breaches(_residuals(anny_body, config, shape, before, track, seq.scans), reference, config).any()

    guarded = fit_step3(fit_body, free, config, step2, shape, track, seq.scans, 30.0, reference)
    after = _residuals(anny_body, config, shape, guarded.motion, track, seq.scans)
    assert not breaches(after, reference, config).any()
    assert np.allclose(after.markers, guarded.residuals.markers, atol=1e-5)
    assert guarded.fallback.sum() <= 2  # re-solving, not step 2's poses, keeps the fit
    assert _mpjpe_mm(anny_body, guarded.motion, seq.shape, seq.joints) < _mpjpe_mm(anny_body, before, seq.shape,
                                                                                    seq.joints)
    # The guard on its own (quadratic smoothing) holds the fit too, by re-solving frames.
    held = fit_step3(fit_body, free, quadratic, step2, shape, track, seq.scans, 30.0, reference)
    assert held.retries.any() and held.fallback.sum() <= 2
    assert not breaches(_residuals(anny_body, config, shape, held.motion, track, seq.scans), reference, config).any()


def _joint_jitter(body, motion, shape, gt_joints, fps):
    """Mean ‖acceleration‖ (m/s²) of the joint error, est − GT: what smoothing should remove."""
    with torch.no_grad():
        out = body(torch.tensor(motion.pose(), dtype=torch.float32), torch.as_tensor(shape)[None],
                   torch.tensor(motion.transl, dtype=torch.float32))
    error = out.joints.numpy() - gt_joints
    return float(np.linalg.norm((error[2:] - 2 * error[1:-1] + error[:-2]) * fps ** 2, axis=-1).mean())


def test_step3_halves_joint_jitter(anny_body, fit_body):
    # 1 cm marker noise plus jittery detections: in every 5th frame three markers jump 3 cm.
    config = TrackConfig()
    seq = synthetic_sequence(anny_body, 30, ("walk",), marker_noise=0.01, points=1000, seed=4)
    rng = np.random.default_rng(4)
    for f in range(0, 30, 5):
        jump = rng.normal(0.0, 1.0, (3, 3))
        seq.markers[f, rng.choice(seq.markers.shape[1], 3, replace=False), :3] += (
            0.03 * jump / np.linalg.norm(jump, axis=1, keepdims=True))
    track = fill_missing_markers(seq.frames, seq.markers[..., :3], seq.markers[..., 3], config)
    step2 = _step2_near_truth(fit_body, config, seq, track)
    step3 = fit_step3(fit_body, free_joints(anny_body, LAYOUT), config, step2, torch.as_tensor(seq.shape), track,
                      seq.scans, 30.0).motion
    before = _joint_jitter(anny_body, step2, seq.shape, seq.joints, 30.0)
    after = _joint_jitter(anny_body, step3, seq.shape, seq.joints, 30.0)
    assert before / after >= 2.0, (before, after)


def _translation_motion(offsets):
    """A motion that only translates: [F] x offsets (m), identity rotations."""
    frames = len(offsets)
    return Motion(np.tile(np.eye(3), (frames, 1, 1)), np.zeros((frames, 2, 3)),
                  np.stack([offsets, np.zeros(frames), np.zeros(frames)], 1))


def _x_residuals(truth):
    """evaluate(motion, rows) for the guard: marker residual = |x − truth|, no points."""
    from dynahuman_tools.track.guard import Residuals

    def evaluate(motion, rows):
        return Residuals(np.abs(motion.transl[rows, 0] - truth[rows]), np.full(len(rows), np.nan))

    return evaluate


def test_guard_resolves_with_relaxed_weights_around_bad_frames():
    from dynahuman_tools.track.guard import Residuals, keep_step2_fit

    config = TrackConfig()
    truth = np.zeros(20)
    step2 = _translation_motion(np.full(20, 0.01))  # 10 mm everywhere: the limit is 13 mm
    step3 = _translation_motion(np.where(np.arange(20) == 9, 0.03, 0.005))
    calls = []

    def solve(rows, start, relax, hold):  # a solver that fits the data once smoothing is relaxed
        calls.append((rows.copy(), relax.copy(), hold.copy()))
        fitted = start.transl[:, 0].copy()
        fitted[relax < 1] = truth[rows][relax < 1]
        return _translation_motion(fitted)

    guarded = keep_step2_fit(step2, step3, Residuals(np.full(20, 0.01), np.full(20, np.nan)), solve,
                             _x_residuals(truth), config)
    assert len(calls) == 1
    rows, relax, hold = calls[0]
    # frame 9 and its neighbours relaxed ×0.1, 3 more frames free each side, 2 held beyond
    assert list(rows) == list(range(3, 16)) and list(rows[hold]) == [3, 4, 14, 15]
    assert list(rows[relax < 1]) == [8, 9, 10] and np.allclose(relax[relax < 1], config.guard_relax)
    assert list(np.flatnonzero(guarded.retries)) == [9] and not guarded.fallback.any()
    assert np.nanmax(guarded.residuals.markers) <= 0.013


def test_guard_falls_back_to_step2_with_a_ramp():
    from dynahuman_tools.track.guard import Residuals, keep_step2_fit

    config = TrackConfig()
    truth = np.zeros(20)
    step2 = _translation_motion(np.full(20, 0.01))
    step3 = _translation_motion(np.where((np.arange(20) >= 9) & (np.arange(20) <= 10), 0.05, 0.0))
    calls = []

    def stubborn(rows, start, relax, hold):  # keeps the bad frames bad whatever the weights
        calls.append(relax.copy())
        return step3.take(rows)

    guarded = keep_step2_fit(step2, step3, Residuals(np.full(20, 0.01), np.full(20, np.nan)), stubborn,
                             _x_residuals(truth), config)
    assert len(calls) == config.guard_retries
    assert np.allclose(calls[-1][calls[-1] < 1].min(), config.guard_relax ** config.guard_retries)
    assert list(np.flatnonzero(guarded.fallback)) == [9, 10]
    x = guarded.motion.transl[:, 0]
    assert np.allclose(x[9:11], 0.01)  # step 2's pose
    assert np.allclose(x[[7, 8, 11, 12]], [0.01 / 3, 0.02 / 3, 0.02 / 3, 0.01 / 3])  # ramps
    assert np.nanmax(guarded.residuals.markers) <= 0.013


def test_flagged_frames_stand_out_and_pass_the_floor():
    from dynahuman_tools.track.evaluate import flagged_frames

    rng = np.random.default_rng(0)
    markers = 0.015 + 0.002 * rng.standard_normal(40)
    markers[7] = 0.06  # far above the others and above the 30 mm floor
    markers[20] = 0.028  # above median + 5 MAD, below the floor
    markers[30] = np.nan  # no markers seen
    points = 0.004 + 0.0005 * rng.standard_normal(40)
    points[33] = 0.02
    points[5] = np.nan
    flagged = flagged_frames(markers, points, TrackConfig())
    assert list(np.flatnonzero(flagged)) == [7, 33]
    assert not flagged_frames(np.full(5, 0.02), np.full(5, np.nan), TrackConfig()).any()


def _mean_vertex_error_mm(body, motion, shape, gt_vertices):
    """[F] mean vertex distance (mm) of each frame of `motion` against the GT vertices."""
    with torch.no_grad():
        out = body(torch.tensor(motion.pose(), dtype=torch.float32), torch.as_tensor(shape)[None],
                   torch.tensor(motion.transl, dtype=torch.float32))
    return np.linalg.norm(out.vertices.numpy() - gt_vertices, axis=-1).mean(1) * 1000


def test_step2_restarts_a_frame_stuck_with_a_flipped_arm(anny_body, fit_body):
    # Issue 18's fast swing at 15 fps; step 1 is near the truth except in frame 4, where the
    # left arm is twisted 150° and the forearm bent backwards (what step 1 left at the swing's
    # extremes). A per-frame fit from there stays stuck; restarted (wide robust scales, the
    # neighbours' poses) it comes back to the others' accuracy (6–11 mm).
    from dynahuman_tools.track.synthetic import clip_sequence, swing_clip

    seq = clip_sequence(anny_body, swing_clip(8, 15.0), marker_noise=0.005, points=1000, seed=2)
    config = TrackConfig()
    track = fill_missing_markers(seq.frames, seq.markers[..., :3], seq.markers[..., 3], config)
    pose = seq.pose + np.random.default_rng(0).normal(0.0, 0.05, seq.pose.shape)
    names, bad = anny_body.joint_names, 4
    for joint, rotvec in (("upperarm01.L", [0.0, 0.0, 2.6]), ("lowerarm01.L", [0.0, 0.0, -1.5])):
        j = names.index(joint)
        pose[bad, j] = (Rotation.from_rotvec(rotvec) * Rotation.from_rotvec(pose[bad, j])).as_rotvec()
    start = Motion.from_pose(pose, seq.transl)
    free, shape = free_joints(anny_body, LAYOUT), torch.as_tensor(seq.shape)

    stuck = fit_step2(fit_body, free, TrackConfig(restart_passes=0), start, shape, track, seq.scans)
    restarted = fit_step2(fit_body, free, config, start, shape, track, seq.scans)
    stuck_error = _mean_vertex_error_mm(anny_body, stuck, seq.shape, seq.vertices)
    error = _mean_vertex_error_mm(anny_body, restarted, seq.shape, seq.vertices)
    assert stuck_error[bad] > 35.0, stuck_error
    assert error[bad] < 20.0, error
    others = np.arange(len(error)) != bad
    assert np.allclose(error[others], stuck_error[others], atol=1.0)  # good frames are left alone
