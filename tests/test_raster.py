"""The numba rasterizer against the float64 ray-casting reference, and its conventions."""

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from dynahuman_tools.camera import Camera, look_at
from dynahuman_tools.raster import Fragments, interpolate, rasterize, rasterize_reference


def _camera(width=96, height=80, focal=90.0, eye=(0.0, -3.0, 0.4)) -> Camera:
    cam = look_at("c", eye, [0, 0, 0], [0, 0, 1], focal=focal, width=width, height=height)
    K = cam.K.copy()
    K[0, 1] = 0.7  # skew and an off-centre principal point exercise the full K
    K[0, 2] += 3.3
    K[1, 1] *= 1.1
    return replace(cam, K=K)


def _soup(seed: int, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Random overlapping, interpenetrating triangles around the origin."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-0.8, 0.8, (n, 1, 3))
    verts = (centres + rng.normal(0, 0.25, (n, 3, 3))).reshape(-1, 3)
    return verts, np.arange(3 * n).reshape(n, 3)


def _sphere(perturb: float) -> tuple[np.ndarray, np.ndarray]:
    ico = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(3)
    verts = ico.vertices * (1 + perturb * rng.uniform(-1, 1, (len(ico.vertices), 1)))
    return verts, ico.faces


MESHES = {
    "soup0": _soup(0),
    "soup1": _soup(1),
    "soup2": _soup(2, n=300),
    "icosphere": _sphere(0.0),
    "bumpy_sphere": _sphere(0.08),
}


@pytest.mark.parametrize("name", list(MESHES))
def test_matches_reference(name):
    verts, faces = MESHES[name]
    cam = _camera()
    fast, ref = rasterize(verts, faces, [cam]), rasterize_reference(verts, faces, cam)
    assert fast.tri_id.shape == (1, 80, 96) and fast.bary.shape == (1, 80, 96, 3)
    covered = (ref.tri_id >= 0).mean()
    assert 0.1 < covered < 0.9
    same = fast.tri_id == ref.tri_id
    assert same.mean() >= 0.999
    both = same & (ref.tri_id >= 0)
    np.testing.assert_allclose(fast.bary[both], ref.bary[both], atol=1e-4)
    np.testing.assert_allclose(fast.depth[both], ref.depth[both], rtol=1e-4)
    assert np.all(np.isinf(fast.depth[fast.tri_id < 0]))
    assert np.all(fast.bary[fast.tri_id < 0] == 0)


def test_barycentrics_reproduce_pixel_centres():
    verts, faces = MESHES["bumpy_sphere"]
    cam = _camera()
    frags = rasterize(verts, faces, [cam])
    m = frags.mask[0]
    np.testing.assert_allclose(frags.bary[0][m].sum(-1), 1.0, atol=1e-6)
    assert frags.bary[0][m].min() > -1e-5
    world = interpolate(frags, faces, verts.astype(np.float64))[0][m]
    v, u = np.nonzero(m)
    np.testing.assert_allclose(cam.project(world), np.stack([u, v], 1), atol=1e-3)


def test_interpolated_depth_matches_depth():
    verts, faces = MESHES["soup2"]
    cams = [_camera(), _camera(eye=(2.5, -1.5, -0.5))]
    frags = rasterize(verts, faces, cams)
    z = np.stack([c.depth(verts) for c in cams])[..., None]  # [B, V, 1]
    zi = interpolate(frags, faces, z)[..., 0]
    m = frags.mask
    np.testing.assert_allclose(zi[m], frags.depth[m], rtol=1e-5)
    assert np.all(zi[~m] == 0)


def test_batched_meshes_equal_single_views():
    verts, faces = MESHES["bumpy_sphere"]
    rng = np.random.default_rng(7)
    per_view = np.stack([verts + rng.normal(0, 0.2, 3), verts * 0.8, verts])
    cams = [_camera(), _camera(eye=(3.0, 0.5, 0.0)), _camera(eye=(0.0, 2.0, 2.5))]
    batched = rasterize(per_view, faces, cams)
    shared = rasterize(verts, faces, cams)
    for b, cam in enumerate(cams):
        single = rasterize(per_view[b], faces, [cam])
        np.testing.assert_array_equal(batched.tri_id[b], single.tri_id[0])
        np.testing.assert_array_equal(batched.bary[b], single.bary[0])
        np.testing.assert_array_equal(batched.depth[b], single.depth[0])
        alone = rasterize(verts, faces, [cam])
        np.testing.assert_array_equal(shared.tri_id[b], alone.tri_id[0])


def test_culling_keeps_closed_convex_mesh_and_drops_inside_view():
    verts, faces = MESHES["icosphere"]
    cam = _camera()
    plain = rasterize(verts, faces, [cam])
    culled = rasterize(verts, faces, [cam], cull_backfaces=True)
    np.testing.assert_array_equal(culled.tri_id, plain.tri_id)
    np.testing.assert_array_equal(culled.depth, plain.depth)
    # From the centre of the sphere every face turns away from the camera.
    inside = look_at("in", [0, 0, 0], [0, 1, 0], [0, 0, 1], focal=40, width=96, height=80)
    assert rasterize(verts, faces, [inside]).mask.mean() > 0.9
    assert not rasterize(verts, faces, [inside], cull_backfaces=True).mask.any()


def test_culling_uses_outward_winding():
    cam = look_at("c", [0, -2, 0], [0, 0, 0], [0, 0, 1], focal=50, width=32, height=32)
    tri = np.array([[-0.5, 0, -0.5], [0.5, 0, -0.5], [0, 0, 0.5]])  # normal −y: towards the camera
    normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    assert normal @ (cam.center - tri[0]) > 0
    front, back = np.array([[0, 1, 2]]), np.array([[0, 2, 1]])
    assert rasterize(tri, front, [cam], cull_backfaces=True).mask.sum() > 100
    assert not rasterize(tri, back, [cam], cull_backfaces=True).mask.any()
    np.testing.assert_array_equal(
        rasterize(tri, back, [cam]).mask, rasterize(tri, front, [cam]).mask
    )


def test_shared_edges_cover_each_pixel_once():
    """A grid whose vertices sit exactly on pixel centres: every tie goes to one face."""
    cam = look_at("c", [0, 0, -1], [0, 0, 0], [0, -1, 0], focal=10, width=40, height=40)
    n = 6
    g = (np.arange(n + 1) * 5 + 5 - cam.cx) / cam.fx  # pixel columns 5, 10, ..., 35
    xs, ys = np.meshgrid(g, g)
    verts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)]).reshape(-1, 3)
    faces[::3] = faces[::3, ::-1]  # mixed windings
    # View k keeps only face k in front of the camera.
    behind = np.arange(len(faces))[:, None] != np.arange(len(faces))[None]
    per_face = np.repeat(verts[None], len(faces), 0)
    for k in range(len(faces)):
        moved = np.unique(faces[behind[k]])
        moved = moved[~np.isin(moved, faces[k])]
        per_face[k, moved, 2] = -5.0
    frags = rasterize(per_face, faces, [cam] * len(faces))
    counts = frags.mask.sum(0)
    np.testing.assert_array_equal(counts[5:35, 5:35], 1)
    assert counts.sum() == 30 * 30
    whole = rasterize(verts, faces, [cam]).mask[0]
    assert whole[5:35, 5:35].all() and whole.sum() == 30 * 30


def test_empty_and_hidden_scenes():
    cam = _camera(width=16, height=12)
    empty = rasterize(np.zeros((0, 3)), np.zeros((0, 3), int), [cam, cam])
    assert empty.tri_id.shape == (2, 12, 16) and np.all(empty.tri_id == -1)
    assert np.all(np.isinf(empty.depth)) and np.all(empty.bary == 0)
    verts, faces = MESHES["icosphere"]
    behind = cam.center + 3 * (cam.center / np.linalg.norm(cam.center))
    assert not rasterize(verts + behind, faces, [cam]).mask.any()


def test_faces_crossing_the_near_plane_are_skipped():
    cam = look_at("c", [0, -2, 0], [0, 0, 0], [0, 0, 1], focal=50, width=32, height=32)
    tri = np.array([[-0.5, 0, -0.5], [0.5, 0, -0.5], [0, -1.5, 0.5]])  # apex 0.5 m from camera
    faces = np.array([[0, 1, 2]])
    assert rasterize(tri, faces, [cam], near=0.4).mask.any()
    assert not rasterize(tri, faces, [cam], near=0.6).mask.any()


def test_distortion_is_ignored():
    verts, faces = MESHES["icosphere"]
    cam = replace(_camera(), dist=np.array([0.2, -0.1, 0.01, 0.0]))
    a, b = rasterize(verts, faces, [cam]), rasterize(verts, faces, [cam.undistorted()])
    np.testing.assert_array_equal(a.tri_id, b.tri_id)


def test_invalid_inputs_name_the_problem():
    verts, faces = MESHES["icosphere"]
    small = replace(_camera(), name="side", width=48)
    with pytest.raises(ValueError, match="side 48x80"):
        rasterize(verts, faces, [_camera(), small])
    with pytest.raises(ValueError, match="642 vertices"):
        rasterize(verts, faces + 1, [_camera()])
    with pytest.raises(ValueError, match="one mesh per camera"):
        rasterize(np.stack([verts] * 3), faces, [_camera(), _camera()])
    with pytest.raises(ValueError, match="no cameras"):
        rasterize(verts, faces, [])
    frags = Fragments(
        np.full((1, 2, 2), -1, np.int32),
        np.zeros((1, 2, 2, 3), np.float32),
        np.zeros((1, 2, 2), np.float32),
    )
    with pytest.raises(ValueError, match="expected"):
        interpolate(frags, faces, np.zeros((2, 5, len(verts), 1)))


def test_out_buffers_are_overwritten():
    verts, faces = MESHES["bumpy_sphere"]
    cams = [_camera(), _camera(eye=(3.0, 0.5, 0.0))]
    fresh = rasterize(verts, faces, cams)
    out = Fragments(
        np.full((2, 80, 96), 7, np.int32),
        np.full((2, 80, 96, 3), 9, np.float32),
        np.ones((2, 80, 96), np.float32),
    )
    assert rasterize(verts, faces, cams, out=out) is out
    for name in ("tri_id", "bary", "depth"):
        np.testing.assert_array_equal(getattr(out, name), getattr(fresh, name))
    with pytest.raises(ValueError, match=r"out.bary is float64\[2, 80, 96, 3\]"):
        rasterize(
            verts, faces, cams, out=Fragments(out.tri_id, out.bary.astype(np.float64), out.depth)
        )


def test_non_finite_vertices_are_rejected():
    verts, faces = MESHES["icosphere"]
    verts = verts.copy()
    verts[17, 1] = np.nan
    with pytest.raises(ValueError, match=r"vertex \(0, 17\) is not finite"):
        rasterize(verts, faces, [_camera()])


@pytest.mark.slow
def test_anny_mesh_is_outward_so_culling_keeps_the_visible_surface():
    anny = pytest.importorskip("anny")
    model = anny.Anny()
    verts = model()["vertices"][0].detach().cpu().numpy().astype(np.float64)
    faces = model.faces.cpu().numpy()
    assert trimesh.Trimesh(verts, faces, process=False).volume > 0  # counter-clockwise outside
    cams = [
        look_at(
            f"c{i}",
            3 * np.array([np.sin(a), -np.cos(a), 0.1]),
            [0, 0, 0],
            [0, 0, 1],
            focal=150,
            width=128,
            height=128,
        )
        for i, a in enumerate(np.linspace(0, 2 * np.pi, 4, endpoint=False))
    ]
    plain = rasterize(verts, faces, cams)
    culled = rasterize(verts, faces, cams, cull_backfaces=True)
    assert plain.mask.mean() > 0.05
    assert (culled.tri_id == plain.tri_id).mean() > 0.999
