"""Texel maps and posed UV maps: counts vs analytic areas, exact interpolation, coverage,
dilation, differentiability, caching, and root-normalized normal maps of the real body."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import roma
import torch

from dynahuman_tools.body.texel_map import TexelMap, cache_dir
from dynahuman_tools.body.uv_maps import (
    posed_normal_map,
    posed_position_map,
    root_normalize,
    vertex_normals,
)


def texel_centres(R: int) -> np.ndarray:
    """[R,R,2] UV of each texel centre (row i top-down, v = 1 near row 0)."""
    i, j = np.meshgrid(np.arange(R), np.arange(R), indexing="ij")
    return np.stack([(j + 0.5) / R, 1.0 - (i + 0.5) / R], -1)


def square_mesh(lo: float = 0.0, hi: float = 1.0):
    """A planar quad whose UVs span [lo,hi]²; 3D point = (2u, 3v - u, 0.5) (affine in UV)."""
    uv = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]])
    verts = np.stack([2 * uv[:, 0], 3 * uv[:, 1] - uv[:, 0], np.full(4, 0.5)], -1)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    return verts, faces, uv, faces.copy()


def cube_mesh(R: int):
    """A [-1,1]³ cube whose 6 faces are separate UV charts in a 3×2 grid of cells.

    Each chart is inset by 2 texels at resolution R (R divisible by 12), so a chart spans
    (R/3 - 4) × (R/2 - 4) texels. Returns verts [8,3], faces [12,3], uv [24,2],
    face_uv [12,3], and the per-chart affine maps (origin, du-axis, dv-axis) in 3D.
    """
    verts = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    index = {tuple(v): k for k, v in enumerate(verts.astype(int))}
    sides = []
    for axis in range(3):
        for sign in (-1, 1):
            a, b = [k for k in range(3) if k != axis]
            origin = np.zeros(3)
            origin[axis], origin[a], origin[b] = sign, -1, -1
            ea, eb = np.zeros(3), np.zeros(3)
            ea[a], eb[b] = 2, 2
            if sign < 0:  # keep the triangles counter-clockwise seen from outside
                ea, eb = eb, ea
            sides.append((origin, ea, eb))
    faces, uv, face_uv, charts = [], [], [], []
    m = 2.0 / R
    for c, (origin, ea, eb) in enumerate(sides):
        u0, v0 = (c % 3) / 3 + m, (c // 3) / 2 + m
        du, dv = 1 / 3 - 2 * m, 1 / 2 - 2 * m
        corners3d = [origin, origin + ea, origin + ea + eb, origin + eb]
        ids = [index[tuple(p.astype(int))] for p in corners3d]
        base = len(uv)
        uv += [[u0, v0], [u0 + du, v0], [u0 + du, v0 + dv], [u0, v0 + dv]]
        for tri in ((0, 1, 2), (0, 2, 3)):
            faces.append([ids[k] for k in tri])
            face_uv.append([base + k for k in tri])
        charts.append((u0, v0, du, dv, origin, ea, eb))
    return verts, np.array(faces), np.array(uv), np.array(face_uv), charts


def test_square_counts_and_uv_reproduction():
    R = 16
    verts, faces, uv, face_uv = square_mesh()
    tmap = TexelMap.build(faces, uv, face_uv, R, topology_id="square")
    assert tmap.inside.sum() == R * R and tmap.valid.sum() == R * R
    assert tmap.num_texels == R * R and tmap.num_inside == R * R
    # Per-vertex UVs (vertex k has UV uv[k] here) interpolate to the texel centres.
    np.testing.assert_allclose(tmap.interpolate(uv), texel_centres(R), atol=1e-6)
    # Planar mesh, 3D point affine in UV: interpolation is exact.
    c = texel_centres(R)
    expected = np.stack([2 * c[..., 0], 3 * c[..., 1] - c[..., 0], np.full((R, R), 0.5)], -1)
    np.testing.assert_allclose(tmap.interpolate(verts), expected, atol=1e-6)
    rows, cols = tmap.texel_rows, tmap.texel_cols
    np.testing.assert_allclose(tmap.interpolate_texels(verts), expected[rows, cols], atol=1e-6)


def test_dilation_ring_count_and_values():
    R = 16
    _, faces, uv, face_uv = square_mesh(0.25, 0.75)
    tmap = TexelMap.build(faces, uv, face_uv, R, dilation=2, topology_id="square")
    assert tmap.inside.sum() == 8 * 8
    # Texels within Euclidean distance 2 of an 8×8 block: 12×12 minus 3 per corner.
    assert tmap.valid.sum() == 12 * 12 - 4 * 3
    ring = tmap.valid & ~tmap.inside
    assert np.all(tmap.tri_id[ring] >= 0)
    assert np.all(tmap.bary[ring] >= 0) and np.allclose(tmap.bary[ring].sum(-1), 1, atol=1e-6)
    image = tmap.interpolate(uv)
    assert np.isfinite(image).all()
    # Clamped extrapolation lands on the chart: ring UVs stay within the chart's bounds.
    ring_uv = image[ring]
    assert ring_uv.min() >= 0.25 - 1e-6 and ring_uv.max() <= 0.75 + 1e-6
    assert np.all(image[~tmap.valid] == 0)
    undilated = TexelMap.build(faces, uv, face_uv, R, dilation=0, topology_id="square")
    assert undilated.valid.sum() == 64


def test_cube_charts_counts_and_exact_positions():
    R = 48
    verts, faces, uv, face_uv, charts = cube_mesh(R)
    tmap = TexelMap.build(faces, uv, face_uv, R, dilation=2, topology_id="cube")
    per_chart = (R // 3 - 4) * (R // 2 - 4)
    assert tmap.inside.sum() == 6 * per_chart
    uv_area = sum(du * dv for _, _, du, dv, *_ in charts)
    assert tmap.inside.sum() == round(uv_area * R * R)
    assert tmap.valid.sum() == 6 * ((R // 3) * (R // 2) - 4 * 3)
    inside_uv = texel_centres(R)[tmap.inside]
    # With one vertex per UV corner (faces = face_uv), vertex UVs give the texel centres.
    wedges = TexelMap.build(face_uv, uv, face_uv, R, topology_id="cube-wedges")
    np.testing.assert_allclose(wedges.interpolate(uv)[wedges.inside], inside_uv, atol=1e-6)
    positions = tmap.interpolate(verts)[tmap.inside]
    expected = np.zeros_like(positions)
    for u0, v0, du, dv, origin, ea, eb in charts:
        sel = ((inside_uv[:, 0] > u0) & (inside_uv[:, 0] < u0 + du)
               & (inside_uv[:, 1] > v0) & (inside_uv[:, 1] < v0 + dv))
        s = (inside_uv[sel, 0] - u0) / du
        t = (inside_uv[sel, 1] - v0) / dv
        expected[sel] = origin + s[:, None] * ea + t[:, None] * eb
    np.testing.assert_allclose(positions, expected, atol=1e-5)
    assert np.isfinite(tmap.interpolate(verts)).all()


def test_seam_vertex_appears_in_both_charts():
    R = 48
    _, faces, uv, face_uv, _ = cube_mesh(R)
    tmap = TexelMap.build(faces, uv, face_uv, R, topology_id="cube")
    # Every cube vertex sits on three charts: its one-hot attribute reaches three charts.
    hot = np.zeros((8, 1))
    hot[0] = 1.0
    touched = tmap.interpolate(hot)[..., 0] > 0.5
    charts_hit = {(i // (R // 2), j // (R // 3)) for i, j in zip(*np.nonzero(touched))}
    assert len(charts_hit) == 3


def test_every_triangle_owns_a_texel_with_tiny_triangles():
    # A 40×40 grid of quads (3200 triangles) in UV [0.1,0.9]² at R=16: most own no centre.
    n, R = 40, 16
    g = np.linspace(0.1, 0.9, n + 1)
    uv = np.stack(np.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    k = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()
    lower, upper = np.stack([k, k + 1, k + n + 2], 1), np.stack([k, k + n + 2, k + n + 1], 1)
    faces = np.concatenate([lower, upper])
    tmap = TexelMap.build(faces, uv, faces, R, topology_id="grid")
    owned = np.zeros(len(faces), bool)
    owned[tmap.texel_tri] = True
    assert owned.all()
    assert tmap.num_inside < len(faces) < tmap.num_texels + 1
    assert tmap.valid[tmap.texel_rows, tmap.texel_cols].all()
    extra = slice(tmap.num_inside, None)
    centroids = uv[faces[tmap.texel_tri[extra]]].mean(1)
    np.testing.assert_allclose(tmap.interpolate_texels(uv)[extra], centroids, atol=1e-6)
    # The extra entry's host texel is the texel containing its centroid.
    host_uv = texel_centres(R)[tmap.texel_rows[extra], tmap.texel_cols[extra]]
    assert np.abs(host_uv - centroids).max() <= 0.5 / R + 1e-9


def test_isolated_tiny_triangle_gets_a_valid_host():
    R = 16
    uv = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.8, 0.8], [0.801, 0.8], [0.8, 0.801]])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    tmap = TexelMap.build(faces, uv, faces, R, dilation=1, topology_id="tiny")
    assert tmap.num_texels == tmap.num_inside + 1 and tmap.texel_tri[-1] == 1
    i, j = tmap.texel_rows[-1], tmap.texel_cols[-1]
    assert tmap.valid[i, j] and not tmap.inside[i, j] and tmap.tri_id[i, j] == 1


def test_torch_path_matches_numpy_and_is_differentiable():
    R = 4
    _, faces, uv, face_uv = square_mesh(0.1, 0.9)
    tmap = TexelMap.build(faces, uv, face_uv, R, dilation=1, topology_id="square")
    attr = np.random.default_rng(0).normal(size=(2, 4, 3))
    out_t = tmap.interpolate(torch.from_numpy(attr))
    assert isinstance(out_t, torch.Tensor) and out_t.shape == (2, R, R, 3)
    np.testing.assert_allclose(out_t.numpy(), tmap.interpolate(attr), atol=1e-12)
    np.testing.assert_allclose(tmap.interpolate_texels(torch.from_numpy(attr)).numpy(),
                               tmap.interpolate_texels(attr), atol=1e-12)
    x = torch.from_numpy(attr).requires_grad_()
    assert torch.autograd.gradcheck(tmap.interpolate, (x,))
    assert torch.autograd.gradcheck(tmap.interpolate_texels, (x,))


def test_footprint_is_texel_size_in_meters():
    R = 8
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    verts = np.concatenate([2.0 * uv, np.zeros((4, 1))], 1)  # 2 m square over the whole atlas
    tmap = TexelMap.build(faces, uv, faces, R, topology_id="square")
    np.testing.assert_allclose(tmap.footprint(verts), np.full(R * R, 2.0 / R), rtol=1e-6)
    batched = tmap.footprint(torch.from_numpy(np.stack([verts, 3 * verts])))
    np.testing.assert_allclose(batched.numpy(), [[2.0 / R] * R * R, [6.0 / R] * R * R], rtol=1e-6)


def test_for_body_caches_in_memory_and_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("AVATARDYN_CACHE", str(tmp_path))
    monkeypatch.setattr(TexelMap, "_memory", {})
    _, faces, uv, face_uv, _ = cube_mesh(24)
    body = SimpleNamespace(faces=torch.from_numpy(faces), uv=torch.from_numpy(uv),
                           face_uv=torch.from_numpy(face_uv), topology_id="cube-8-test")
    first = TexelMap.for_body(body, 24)
    path = tmp_path / "texelmap" / "cube-8-test_24.npz"
    assert cache_dir() == tmp_path / "texelmap" and path.is_file()
    assert not list(path.parent.glob(".tmp-*"))
    assert TexelMap.for_body(body, 24) is first
    monkeypatch.setattr(TexelMap, "_memory", {})

    def no_build(*args, **kwargs):
        raise AssertionError("rebuilt although the disk cache was current")

    monkeypatch.setattr(TexelMap, "build", no_build)
    loaded = TexelMap.for_body(body, 24)
    assert loaded is not first and loaded.topology_id == "cube-8-test"
    for name in ("tri_id", "bary", "inside", "valid", "texel_rows", "texel_tri", "texel_bary"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(first, name))
    with np.load(path, allow_pickle=False) as z:
        assert z["bary"].dtype == np.float32


def test_for_body_rebuilds_a_stale_or_corrupt_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AVATARDYN_CACHE", str(tmp_path))
    monkeypatch.setattr(TexelMap, "_memory", {})
    _, faces, uv, face_uv = square_mesh()
    path = tmp_path / "texelmap" / "sq_8.npz"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not an npz")
    body = SimpleNamespace(faces=faces, uv=uv, face_uv=face_uv, topology_id="sq")
    assert TexelMap.for_body(body, 8).inside.sum() == 64
    monkeypatch.setattr(TexelMap, "_memory", {})
    shifted = SimpleNamespace(faces=faces, uv=uv * 0.5, face_uv=face_uv, topology_id="sq")
    assert TexelMap.for_body(shifted, 8).inside.sum() == 16


def test_vertex_normals_are_area_weighted():
    # Two triangles sharing the edge (0,0,0)-(0,1,0): one in z=0 (area 1), one in x=0 (area 2).
    verts = torch.tensor([[[0.0, 0, 0], [0, 1, 0], [2, 0, 0], [0, 0, 4]]])
    faces = torch.tensor([[0, 2, 1], [0, 1, 3]])
    n = vertex_normals(verts, faces)[0]
    torch.testing.assert_close(n[2], torch.tensor([0.0, 0, 1]))
    torch.testing.assert_close(n[3], torch.tensor([1.0, 0, 0]))
    shared = torch.tensor([2.0, 0, 1]) / math.sqrt(5)
    torch.testing.assert_close(n[0], shared)
    torch.testing.assert_close(n[1], shared)


def test_root_normalize_points_and_directions():
    rot = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90° about z
    T = torch.eye(4)
    T[:3, :3], T[:3, 3] = rot, torch.tensor([1.0, 2, 3])
    x = torch.tensor([[[1.0, 3, 3]]])
    torch.testing.assert_close(root_normalize(x, T[None], is_direction=False),
                               torch.tensor([[[1.0, 0, 0]]]))
    torch.testing.assert_close(root_normalize(x, T[None], is_direction=True),
                               torch.tensor([[[3.0, -1, 3]]]))


def test_maps_refuse_a_texel_map_of_another_topology():
    _, faces, uv, face_uv = square_mesh()
    tmap = TexelMap.build(faces, uv, face_uv, 8, topology_id="square")
    verts = torch.zeros(1, 8, 3)
    other = torch.tensor([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    with pytest.raises(ValueError, match="do not match the texel map of topology 'square'"):
        posed_normal_map(verts, other, tmap, torch.eye(4)[None])


def texel_map_of(body, resolution: int) -> TexelMap:
    return TexelMap.build(body.faces, body.uv, body.face_uv, resolution,
                          topology_id=body.topology_id)


def test_anny_every_uv_triangle_owns_a_texel(anny_body):
    tmap = texel_map_of(anny_body, 256)
    owned = np.zeros(anny_body.faces.shape[0], bool)
    owned[tmap.texel_tri] = True
    assert owned.mean() == 1.0
    face_uv = anny_body.uv.detach().double().numpy()[anny_body.face_uv.numpy()]
    e1, e2 = face_uv[:, 1] - face_uv[:, 0], face_uv[:, 2] - face_uv[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert abs(tmap.num_inside - uv_area * 256**2) < 0.002 * tmap.num_inside
    assert tmap.valid[tmap.texel_rows, tmap.texel_cols].all()


def rigid(rotvec: list[float], t: list[float]) -> torch.Tensor:
    M = torch.eye(4, dtype=torch.float64)
    M[:3, :3] = roma.rotvec_to_rotmat(torch.tensor(rotvec, dtype=torch.float64))
    M[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return M


def test_anny_maps_invariant_to_global_rigid_motion(anny_body):
    R = 64
    tmap = texel_map_of(anny_body, R)
    pose = 0.3 * torch.randn(1, anny_body.num_joints, 3, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        out = anny_body(pose.to(anny_body.dtype), anny_body.default_shape()[None],
                   torch.tensor([[0.1, -0.2, 0.9]], dtype=anny_body.dtype))
    verts, root = out.vertices.double(), out.transforms[:, 0].double()
    M = rigid([0.4, -1.1, 2.0], [1.5, -3.0, 0.25])
    moved, moved_root = verts @ M[:3, :3].T + M[:3, 3], M @ root
    na = posed_normal_map(verts, anny_body.faces, tmap, root)
    nb = posed_normal_map(moved, anny_body.faces, tmap, moved_root)
    assert na.shape == (1, 3, R, R)
    assert (na - nb).abs().max() < 1e-5
    pa = posed_position_map(verts, anny_body.faces, tmap, root)
    pb = posed_position_map(moved, anny_body.faces, tmap, moved_root)
    assert (pa - pb).abs().max() < 1e-5
    valid = torch.from_numpy(tmap.valid)
    norms = na[0].norm(dim=0)
    assert torch.all(norms[~valid] == 0) and torch.all(pa[0][:, ~valid] == 0)
    assert (norms[valid] - 1).abs().max() < 1e-6
    # Not the world-frame map: the raw normals of the moved body differ.
    raw = posed_normal_map(moved, anny_body.faces, tmap, torch.eye(4, dtype=torch.float64)[None])
    assert (raw - nb).abs().max() > 0.5


def test_anny_normal_map_same_for_globally_moved_pose(anny_body):
    """Through the body model's own forward: moving the root rotation and translation.

    float32 vertices carry ~1e-7 m rounding and Anny's shortest edges are 0.25 mm, so
    normals of the smallest triangles differ by up to ~1e-4; the typical texel by ~1e-6.
    """
    R = 64
    tmap = texel_map_of(anny_body, R)
    dtype = anny_body.dtype
    pose = 0.3 * torch.randn(1, anny_body.num_joints, 3, generator=torch.Generator().manual_seed(1))
    pose, transl = pose.to(dtype), torch.tensor([[0.1, -0.2, 0.9]], dtype=dtype)
    M = rigid([0.4, -1.1, 2.0], [1.5, -3.0, 0.25]).to(dtype)
    moved_pose = pose.clone()
    moved_pose[0, 0] = roma.rotmat_to_rotvec(M[:3, :3] @ roma.rotvec_to_rotmat(pose[0, 0]))
    shape = anny_body.default_shape()[None]
    with torch.no_grad():
        a = anny_body(pose, shape, transl)
        b = anny_body(moved_pose, shape, transl @ M[:3, :3].T + M[:3, 3])
    torch.testing.assert_close(b.vertices, a.vertices @ M[:3, :3].T + M[:3, 3], atol=1e-5, rtol=0)
    na = posed_normal_map(a.vertices, anny_body.faces, tmap, a.transforms[:, 0])
    nb = posed_normal_map(b.vertices, anny_body.faces, tmap, b.transforms[:, 0])
    diff = (na - nb).abs().amax(1)[0][torch.from_numpy(tmap.valid)]
    assert diff.max() < 1e-3 and diff.median() < 1e-5


def test_anny_normal_map_is_differentiable(anny_body):
    tmap = texel_map_of(anny_body, 32)
    pose = torch.zeros(1, anny_body.num_joints, 3, dtype=anny_body.dtype, requires_grad=True)
    out = anny_body(pose, anny_body.default_shape()[None], torch.zeros(1, 3, dtype=anny_body.dtype))
    nmap = posed_normal_map(out.vertices, anny_body.faces, tmap, out.transforms[:, 0])
    nmap[:, 0].sum().backward()
    assert torch.isfinite(pose.grad).all() and pose.grad.abs().sum() > 0


def test_smplx_normal_map_same_for_globally_moved_pose(smplx_test_model_dir):
    """SMPL-X's root transform pivots about the rest pelvis; the map still does not move."""
    from dynahuman_tools.body import load_body_model

    body = load_body_model("smplx", smplx_test_model_dir)
    tmap = texel_map_of(body, 32)
    gen = torch.Generator().manual_seed(2)
    pose = 0.3 * torch.randn(1, body.num_joints, 3, generator=gen, dtype=body.dtype)
    shape = torch.zeros(1, body.shape_dim, dtype=body.dtype)
    transl = torch.tensor([[0.1, 0.9, -0.2]], dtype=body.dtype)
    M = rigid([-0.7, 0.3, 1.2], [0.5, 1.0, -2.0]).to(body.dtype)
    with torch.no_grad():
        a = body(pose, shape, transl)
        pelvis = a.joints[:, 0]
        moved_pose = pose.clone()
        moved_pose[0, 0] = roma.rotmat_to_rotvec(M[:3, :3] @ roma.rotvec_to_rotmat(pose[0, 0]))
        # Same posed pelvis after the motion: transl shifts by the pelvis displacement.
        b = body(moved_pose, shape, transl + pelvis @ M[:3, :3].T + M[:3, 3] - pelvis)
    torch.testing.assert_close(b.vertices, a.vertices @ M[:3, :3].T + M[:3, 3], atol=1e-5, rtol=0)
    na = posed_normal_map(a.vertices, body.faces, tmap, a.transforms[:, 0])
    nb = posed_normal_map(b.vertices, body.faces, tmap, b.transforms[:, 0])
    diff = (na - nb).abs().amax(1)[0][torch.from_numpy(tmap.valid)]
    assert diff.max() < 1e-3 and diff.median() < 1e-5
