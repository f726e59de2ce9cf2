"""Cloth deformation: recovery of known displacements, chunk blending, bounds, bad input, stage."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

from dynahuman_tools.body.uv_maps import vertex_normals
from dynahuman_tools.deform.blend import blend_chunks, blend_weights, border_rows, chunk_ranges
from dynahuman_tools.deform.config import DeformConfig
from dynahuman_tools.deform.fit import blend_rotations, fit_displacements
from dynahuman_tools.deform.hair import head_mask
from dynahuman_tools.deform.laplacian import bilaplacian
from dynahuman_tools.errors import StageError
from dynahuman_tools.track.io import Scan

# ---------------------------------------------------------------- synthetic fits


def _posed(body, pose_frames: int):
    pose = torch.zeros(pose_frames, body.num_joints, 3)
    pose[:, body.joint_index("upperarm01.L"), 1] = torch.linspace(0.0, 0.3, pose_frames)
    pose[:, 0, 2] = 0.4
    shape = body.default_shape()[None]
    transl = torch.tensor([[0.1, -0.2, 1.0]]).expand(pose_frames, 3)
    return pose, shape, transl


def _smooth_field(body) -> np.ndarray:
    """[V, 3] a smooth bump along the rest normals on the torso, 8 mm at its centre."""
    rest = body.rest_vertices(body.default_shape()[None])
    normals = vertex_normals(rest, body.faces)[0].numpy()
    rest = rest[0].numpy()
    centre = np.array([0.0, -0.12, 0.25])
    amplitude = 0.008 * np.exp(-np.sum((rest - centre) ** 2, 1) / (2 * 0.1**2))
    return (amplitude[:, None] * normals).astype(np.float32)


def _sample_scan(vertices: np.ndarray, faces: np.ndarray, keep: np.ndarray, count: int, seed: int) -> Scan:
    """Points spread over the faces whose vertices are all `keep`, with face normals."""
    rng = np.random.default_rng(seed)
    faces = faces[keep[faces].all(1)]
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.random((2, count))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normal = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return Scan(points.astype(np.float32), normal.astype(np.float32))


@pytest.fixture(scope="module")
def synthetic_fit(anny_body):
    """Three frames of a body displaced by a known field; frame 1 has no cloud; the left
    leg below the knee is cut out of every cloud (no support there)."""
    body = anny_body
    truth = _smooth_field(body)
    pose, shape, transl = _posed(body, 3)
    with torch.no_grad():
        bare = body(pose, shape, transl)
        dressed = body(pose, shape, transl, torch.as_tensor(truth)[None].expand(3, -1, -1))
    lower_leg = sum(body.lbs_weights[:, body.joint_index(n)] for n in
                    ("lowerleg01.L", "lowerleg02.L", "foot.L")).numpy() > 0.3
    faces = body.faces.numpy()
    scans = [_sample_scan(dressed.vertices[f].numpy(), faces, ~lower_leg, 40000, f) for f in range(3)]
    scans[1] = None
    config = DeformConfig()
    free = ~head_mask(body, config)
    fit = fit_displacements(bare.vertices, blend_rotations(body.lbs_weights, bare.transforms), body.faces,
                            scans, free, bilaplacian(body.topology_id, body.faces, body.num_vertices), config)
    return body, truth, fit, lower_leg, free


def test_recovers_smooth_displacement(synthetic_fit):
    body, truth, fit, lower_leg, free = synthetic_fit
    bump = np.linalg.norm(truth, axis=1) > 0.004
    error = np.linalg.norm(fit.displacement[0] - truth, axis=1)
    assert bump.sum() > 100
    assert np.median(error[bump]) < 0.0015, np.median(error[bump])
    assert np.median(error[free]) < 0.001
    assert fit.error_after[0] < 0.5 * fit.error_before[0]


def test_unsupported_vertices_stay_at_zero(synthetic_fit):
    body, truth, fit, lower_leg, _ = synthetic_fit
    scan, vertices = synthetic_fit_scan_and_vertices(body, truth)
    from scipy.spatial import cKDTree

    far = lower_leg & (cKDTree(scan.points).query(vertices)[0] > 0.05)
    assert far.sum() > 50
    assert not fit.supported[0][far].any()
    length = np.linalg.norm(fit.displacement[0][far], axis=1)
    assert np.percentile(length, 95) < 2e-4 and length.max() < 1e-3  # only smoothness bleeds in


def synthetic_fit_scan_and_vertices(body, truth):
    """Frame 0's cloud and displaced posed vertices, as built by `synthetic_fit`."""
    pose, shape, transl = _posed(body, 3)
    with torch.no_grad():
        dressed = body(pose, shape, transl, torch.as_tensor(truth)[None].expand(3, -1, -1))
    lower_leg = sum(body.lbs_weights[:, body.joint_index(n)] for n in
                    ("lowerleg01.L", "lowerleg02.L", "foot.L")).numpy() > 0.3
    vertices = dressed.vertices[0].numpy()
    return _sample_scan(vertices, body.faces.numpy(), ~lower_leg, 40000, 0), vertices


def test_frame_without_cloud_follows_neighbours_and_is_flagged(synthetic_fit):
    _, truth, fit, _, _ = synthetic_fit
    assert fit.without_points.tolist() == [False, True, False]
    assert np.isnan(fit.error_after[1])
    neighbours = 0.5 * (fit.displacement[0] + fit.displacement[2])
    assert np.abs(fit.displacement[1] - neighbours).max() < 1e-3
    bump = np.linalg.norm(truth, axis=1) > 0.004
    assert np.median(np.linalg.norm(fit.displacement[1] - truth, axis=1)[bump]) < 0.002


def test_magnitude_bound_is_respected(anny_body):
    body = anny_body
    truth = _smooth_field(body) * 4.0  # 32 mm bump
    pose, shape, transl = _posed(body, 1)
    with torch.no_grad():
        bare = body(pose, shape, transl)
        dressed = body(pose, shape, transl, torch.as_tensor(truth)[None])
    keep = np.ones(body.num_vertices, bool)
    scan = _sample_scan(dressed.vertices[0].numpy(), body.faces.numpy(), keep, 30000, 0)
    config = DeformConfig(max_offset=0.01, rounds=3, max_distance=0.05, min_normal_cos=0.5)
    fit = fit_displacements(bare.vertices, blend_rotations(body.lbs_weights, bare.transforms), body.faces,
                            [scan], ~head_mask(body, config),
                            bilaplacian(body.topology_id, body.faces, body.num_vertices), config)
    length = np.linalg.norm(fit.displacement[0], axis=1)
    assert length.max() <= 0.01 + 1e-6
    assert length.max() > 0.009  # it did push against the bound


def test_head_mask_is_the_head(anny_body):
    mask = head_mask(anny_body, DeformConfig())
    rest = anny_body.rest_vertices(anny_body.default_shape()[None])[0].numpy()
    assert 3000 < mask.sum() < 6000
    assert np.median(rest[mask, 2]) > np.percentile(rest[~mask, 2], 95)
    assert not head_mask(anny_body, DeformConfig(head_bone="no_such_bone")).any()

# ---------------------------------------------------------------- chunks and blending


def test_chunk_ranges_cover_with_overlap():
    assert chunk_ranges(6, 20, 4) == [(0, 6)]
    assert chunk_ranges(20, 20, 4) == [(0, 20)]
    for n in (21, 36, 60, 101):
        ranges = chunk_ranges(n, 20, 4)
        assert ranges[0][0] == 0 and ranges[-1][1] == n
        assert all(b - a == 20 for a, b in ranges)
        assert all(prev[1] - nxt[0] >= 4 for prev, nxt in zip(ranges, ranges[1:]))


def test_blend_is_continuous_across_the_overlap():
    ranges = [(0, 10), (6, 16)]
    weights = blend_weights(ranges, 16)
    np.testing.assert_allclose(weights.sum(0), 1.0)
    np.testing.assert_allclose(weights[1, 6:10], [0.2, 0.4, 0.6, 0.8])
    first, second = np.zeros((10, 2), np.float32), np.ones((6 + 4, 2), np.float32)
    blended = blend_chunks([first, second], ranges, 16)
    steps = np.abs(np.diff(blended[:, 0]))
    assert steps.max() <= 0.2 + 1e-6  # a unit jump spread evenly over the 4 overlap frames (+1)
    assert blended[0, 0] == 0 and blended[-1, 0] == 1
    assert border_rows(ranges).tolist() == [5, 6, 7, 8, 9]

# ---------------------------------------------------------------- the stage on a synthetic capture


# Fewer points, rounds and iterations: the stage tests check the plumbing, and the 4-view
# hull of the test capture supports no finer fit anyway.
LIGHT = DeformConfig(points_per_frame=8000, rounds=2, cg_iterations=30)


@pytest.fixture(scope="module")
def recon_dataset(tmp_path_factory):
    """A `dyna synth --preset test` capture ingested and reconstructed (6 frames, 4 cameras)."""
    from dynahuman_tools.ingest import ingest
    from dynahuman_tools.recon.frame import ReconConfig
    from dynahuman_tools.recon.stage import reconstruct
    from dynahuman_tools.synth import preset, synthesize

    root = tmp_path_factory.mktemp("deform")
    synthesize(root / "capture", preset("test"))
    dataset = ingest(root / "capture", root / "dataset", format="easymocap", progress=False)
    reconstruct(dataset, ReconConfig(points=20000), progress=False)
    return dataset


def test_stage_run_on_a_test_capture(recon_dataset, tmp_path):
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.deform import (
        deformed_vertices,
        export_deform_meshes,
        read_cloth,
        run_deform,
    )

    dataset = Dataset.open(shutil.copytree(recon_dataset.root, tmp_path / "ds"))
    gt_cloth = np.load(recon_dataset.source["path"] + "/gt/cloth.npz")["cloth"]
    result = run_deform(dataset, LIGHT, body_source="gt", progress=False)
    assert result.report.ok and result.report.done == 1  # 6 frames < one chunk → one unit
    assert (dataset.root / "deform" / "chunks" / "000000-000005.npz").is_file()
    assert result.plot.is_file()
    cloth = read_cloth(result.cloth)
    assert cloth.cloth.shape == (6, 13718, 3) and cloth.cloth.dtype == np.float32
    assert cloth.frames.tolist() == list(range(6)) and cloth.body_source == "gt"
    assert np.all(cloth.error_after < cloth.error_before)
    garment = np.linalg.norm(gt_cloth, axis=-1) > 0.002
    before = np.linalg.norm(gt_cloth, axis=-1)[garment]
    after = np.linalg.norm(cloth.cloth - gt_cloth, axis=-1)[garment]
    # 4 views of 128² carve a coarse hull: closer to the GT cloth than none, no more.
    assert np.median(after) < np.median(before)
    assert Dataset.open(dataset.root).stage("deform")["summary"]["chunks"] == 1
    (dataset.root / "deform" / "chunks" / "000000-000005.npz").unlink()
    again = run_deform(dataset, LIGHT, body_source="gt", progress=False)
    assert again.report.redone == {"000000-000005": "deform/chunks/000000-000005.npz missing"}
    assert again.report.skipped == 0 and again.report.done == 1  # the lost file refitted
    np.testing.assert_allclose(read_cloth(again.cloth).cloth, cloth.cloth, atol=1e-6)
    body, frames, vertices = deformed_vertices(dataset, [2])
    written = export_deform_meshes(dataset, tmp_path / "meshes", frames=[2])
    assert frames == [2] and vertices.shape == (1, body.num_vertices, 3)
    assert written[0].name == "000002.ply"


def test_two_chunks_and_a_missing_cloud(recon_dataset, tmp_path):
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.deform import read_cloth, run_deform

    dataset = Dataset.open(shutil.copytree(recon_dataset.root, tmp_path / "ds"))
    (dataset.root / "recon" / "000004.ply").unlink()
    config = replace(LIGHT, chunk_frames=4, chunk_overlap=2)
    result = run_deform(dataset, config, body_source="gt", progress=False, overlay=True,
                        overlay_cameras=["cam00"], overlay_frames=[1])
    assert result.report.done == 2
    cloth = read_cloth(result.cloth)
    assert cloth.frames_without_points.tolist() == [False] * 4 + [True, False]
    assert result.summary["frames_without_points"] == [4]
    # No jump where the chunks hand over: the blended frame-to-frame change stays within
    # 2x the largest change inside either chunk on its own.
    chunks = [np.load(dataset.root / "deform" / "chunks" / f"{n}.npz")["cloth"]
              for n in ("000000-000003", "000002-000005")]
    inside = max(np.abs(np.diff(c, axis=0)).mean((1, 2)).max() for c in chunks)
    blended = np.abs(np.diff(cloth.cloth, axis=0)).mean((1, 2))
    assert blended[border_rows(chunk_ranges(6, 4, 2))].max() <= 2.0 * inside + 1e-7
    assert [p.name for p in result.overlays] == ["000001.jpg"]


def test_missing_inputs_name_the_file(recon_dataset, tmp_path):
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.deform import run_deform

    dataset = Dataset.open(shutil.copytree(recon_dataset.root, tmp_path / "ds"))
    with pytest.raises(StageError, match="track/body.npz"):
        run_deform(dataset, body_source="track", progress=False)
    shutil.rmtree(dataset.root / "recon")
    with pytest.raises(StageError, match="dyna reconstruct"):
        run_deform(dataset, body_source="gt", progress=False)
