"""Visual hull reconstruction on analytic shapes with known surfaces."""

from pathlib import Path

import numpy as np
import pytest

from dynahuman_tools.camera import look_at
from dynahuman_tools.errors import StageError
from dynahuman_tools.recon import ReconConfig, reconstruct_frame, silhouette_sdf

RADIUS = 0.3


def dome_cameras(n_ring=8, size=192):
    cams = []
    for ring, (height, count) in enumerate([(0.0, n_ring), (1.6, n_ring // 2), (-1.4, n_ring // 2)]):
        for i in range(count):
            a = 2 * np.pi * (i + 0.5 * ring) / count
            eye = np.array([2.5 * np.cos(a), 2.5 * np.sin(a), height])
            cams.append(look_at(f"c{len(cams):02d}", eye, [0, 0, 0], [0, 0, 1], focal=240, width=size, height=size))
    return cams


def sphere_mask(cam, center=np.zeros(3), radius=RADIUS):
    """Exact silhouette of a sphere: pixels whose ray passes within `radius` of the centre."""
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    pix = np.stack([u.ravel(), v.ravel()], axis=1).astype(float)
    origin, dirs = cam.rays(pix)
    to_c = center - origin
    closest = np.linalg.norm(to_c - (dirs @ to_c)[:, None] * dirs, axis=1)
    return (closest <= radius).reshape(cam.height, cam.width)


def test_silhouette_sdf_sign_and_scale():
    mask = np.zeros((21, 21), bool)
    mask[5:16, 5:16] = True
    sdf = silhouette_sdf(mask)
    assert sdf[10, 10] < 0 and sdf[0, 0] > 0
    # one pixel centre outside the square's edge sits half a pixel from the boundary
    assert sdf[10, 16] == pytest.approx(0.5)
    assert sdf[10, 15] == pytest.approx(-0.5)


def test_sphere_points_lie_on_the_sphere():
    cams = dome_cameras()
    masks = [sphere_mask(c) for c in cams]
    images = [np.full((c.height, c.width, 3), 200, np.uint8) for c in cams]
    cloud, mesh, info = reconstruct_frame(cams, images, masks, ReconConfig(voxel=0.01, points=5000))
    r = np.linalg.norm(cloud.points, axis=1)
    err = r - RADIUS
    # A visual hull contains the object: points lie outside it up to the carving error
    # of views ~45° apart (r (1/cos 22.5° − 1) ≈ 25 mm), and inside it by at most the
    # masks' quantisation to whole pixels (half a pixel = 5.2 mm at 2.5 m, f = 240).
    assert err.min() > -0.0055
    assert np.median(np.abs(err)) < 0.01
    assert err.max() < 0.035
    # normals point outward
    radial = cloud.points / r[:, None]
    assert np.median(np.einsum("nd,nd->n", radial, cloud.normals)) > 0.95
    assert info["views_used"] == len(cams)
    assert mesh.is_watertight


def test_missing_view_tolerated_with_max_misses():
    cams = dome_cameras()
    masks = [sphere_mask(c) for c in cams]
    masks[3] = sphere_mask(cams[3], center=np.array([0.0, 0.0, 0.25]))  # a mask shifted up
    images = [np.zeros((c.height, c.width, 3), np.uint8) for c in cams]
    strict, _, _ = reconstruct_frame(cams, images, masks, ReconConfig(voxel=0.01, points=3000))
    robust, _, _ = reconstruct_frame(cams, images, masks, ReconConfig(voxel=0.01, points=3000, max_misses=1))
    lost = np.percentile(RADIUS - np.linalg.norm(strict.points, axis=1), 95)
    kept = np.percentile(RADIUS - np.linalg.norm(robust.points, axis=1), 95)
    assert lost > 0.02  # the bad view carved into the sphere
    assert kept < 0.005


def test_colors_come_from_a_facing_view():
    cams = dome_cameras()
    masks = [sphere_mask(c) for c in cams]
    images = [np.full((c.height, c.width, 3), 10 * k, np.uint8) for k, c in enumerate(cams)]
    cloud, _, _ = reconstruct_frame(cams, images, masks, ReconConfig(voxel=0.01, points=2000))
    chosen = cloud.colors[:, 0] // 10
    facing = np.array([[np.dot(n, (c.center - p) / np.linalg.norm(c.center - p)) for c in cams]
                       for p, n in zip(cloud.points[:200], cloud.normals[:200])])
    assert np.mean(chosen[:200] == facing.argmax(axis=1)) > 0.9


def test_too_few_views_is_a_clear_error():
    cams = dome_cameras()
    masks = [np.zeros((c.height, c.width), bool) for c in cams]
    masks[0] = sphere_mask(cams[0])
    images = [np.zeros((c.height, c.width, 3), np.uint8) for c in cams]
    with pytest.raises(StageError, match="only 1 view"):
        reconstruct_frame(cams, images, masks)


def test_kernel_matches_numpy_reference():
    from dynahuman_tools.recon.hull import visual_hull_sdf, visual_hull_sdf_reference

    cams = dome_cameras()
    masks = [sphere_mask(c) for c in cams]
    masks[2][:, :10] = True  # one silhouette cut by the border: that view abstains off-image
    sdfs = [silhouette_sdf(m) for m in masks]
    points = np.random.default_rng(0).normal(size=(20000, 3)) * 1.5
    for misses in (0, 1, 3):
        fast = visual_hull_sdf(points, cams, sdfs, misses)
        slow = visual_hull_sdf_reference(points, cams, sdfs, misses)
        np.testing.assert_allclose(fast, slow, atol=1e-5)


def test_stage_on_synthetic_capture(synth_test_dataset, tmp_path):
    import shutil

    import trimesh
    from scipy.spatial import cKDTree

    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.recon.ply import read_point_cloud
    from dynahuman_tools.recon.stage import cloud_path, reconstruct

    root = tmp_path / "ds"
    shutil.copytree(synth_test_dataset, root)
    ds = Dataset.open(root)
    report = reconstruct(ds, ReconConfig(points=4000), frames=ds.frames[:2], progress=False)
    assert report.done == 2 and not report.failed
    again = reconstruct(Dataset.open(root), ReconConfig(points=4000), frames=ds.frames[:2], progress=False)
    assert again.done == 0 and again.skipped == 2
    cloud = read_point_cloud(cloud_path(ds, ds.frames[0]))
    assert len(cloud.points) == 4000
    gt_mesh = Path(ds.source["path"]) / "gt" / "meshes" / f"{ds.frames[0]:06d}.ply"
    surface, _ = trimesh.sample.sample_surface_even(trimesh.load(gt_mesh, process=False), 100_000, seed=0)
    dist, _ = cKDTree(surface).query(cloud.points)
    # 4 views at 128² carve a coarse hull: the bound is loose but catches a wrong frame
    assert np.median(dist) < 0.03


def test_offset_masks_of_one_camera_are_flagged(synth_test_dataset, tmp_path):
    import shutil

    import cv2

    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.recon.stage import reconstruct

    root = tmp_path / "ds"
    shutil.copytree(synth_test_dataset, root)
    ds = Dataset.open(root)
    bad = ds.camera_names[1]
    for frame in ds.frames[:2]:
        path = ds.mask_path(bad, frame)
        mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(path), np.roll(mask, 12, axis=1))
    reconstruct(ds, ReconConfig(points=2000), frames=ds.frames[:2], progress=False)
    summary = Dataset.open(root).stage("recon")["summary"]
    assert len(summary["warnings"]) == 1 and f"'{bad}'" in summary["warnings"][0]


def test_poisson_mesh_of_sphere_points_is_watertight_and_on_the_sphere():
    from dynahuman_tools.recon.stage import poisson_mesh

    rng = np.random.default_rng(0)
    normals = rng.normal(size=(8000, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    mesh = poisson_mesh((normals * RADIUS).astype(np.float32), normals.astype(np.float32), depth=6)
    assert mesh.is_watertight
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(r - RADIUS).max() < 0.01
    assert mesh.volume > 0
