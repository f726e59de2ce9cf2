"""Static avatar inputs: kind detection, loading, virtual-dome captures that ingest reads."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from avatardyn_models.dynamize.avatar import (
    Y_UP_TO_Z_UP,
    avatar_bounds,
    detect_avatar_kind,
    detect_capture_layout,
    load_gaussian_avatar,
    load_mesh_avatar,
    render_avatar_capture,
)
from avatardyn_models.dynamize.virtual_dome import avatar_dome, render_mesh_views
from avatardyn_models.gaussians import Gaussians, write_ply
from dynahuman_tools.calib.easymocap import read_easymocap
from dynahuman_tools.errors import DynaError
from dynahuman_tools.raster import rasterize

CAMS, RES = 4, 128


@pytest.fixture(scope="module")
def standing(anny_body):
    """The Anny A-pose mesh standing on z = 0: vertices [V, 3] float64, faces [F, 3]."""
    body = anny_body
    with torch.no_grad():
        out = body(body.a_pose()[None].float(), body.default_shape()[None].float(), torch.zeros(1, 3))
    v = out.vertices[0].double().numpy()
    v[:, 2] -= v[:, 2].min()
    return v, body.faces.numpy().astype(np.int64)


def position_colors(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """A smooth colour field over the body: sRGB 0.15–0.85 along x, y, z of the box."""
    return 0.15 + 0.7 * (points - lo) / (hi - lo)


def surface_samples(v: np.ndarray, f: np.ndarray, n: int, rng) -> np.ndarray:
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(f), n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n))[:, None], rng.random(n)[:, None]
    t = tri[pick]
    return (1 - r1) * t[:, 0] + r1 * (1 - r2) * t[:, 1] + r1 * r2 * t[:, 2]


@pytest.fixture(scope="module")
def gaussian_avatar(standing, tmp_path_factory):
    v, f = standing
    points = surface_samples(v, f, 12000, np.random.default_rng(0))
    colors = position_colors(points, v.min(0), v.max(0))
    n = len(points)
    g = Gaussians(means=torch.as_tensor(points, dtype=torch.float32),
                  quats=torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
                  scales=torch.full((n, 3), 0.012), opacities=torch.full((n,), 0.99),
                  colors=torch.as_tensor(colors, dtype=torch.float32))
    path = tmp_path_factory.mktemp("gs") / "avatar.ply"
    write_ply(g, path)
    return path, points, colors


@pytest.fixture(scope="module")
def vertex_color_mesh(standing, tmp_path_factory):
    v, f = standing
    colors = position_colors(v, v.min(0), v.max(0))
    path = tmp_path_factory.mktemp("vc") / "avatar.ply"
    rgba = np.concatenate([np.rint(colors * 255), np.full((len(v), 1), 255)], 1).astype(np.uint8)
    trimesh.Trimesh(v, f, vertex_colors=rgba, process=False).export(path)
    return path, colors


def uv_gradient(h: int, w: int) -> np.ndarray:
    """[H, W, 3] sRGB texture whose colour is (u, v, 0.3) at every texel centre."""
    u = (np.arange(w) + 0.5) / w
    vv = 1.0 - (np.arange(h) + 0.5) / h
    return np.stack(np.broadcast_arrays(u[None, :], vv[:, None], np.full((1, 1), 0.3)), -1)


@pytest.fixture(scope="module")
def textured_obj(standing, anny_body, tmp_path_factory):
    """The Anny mesh split at its UV seams, with its own UVs and a (u, v, 0.3) texture."""
    v, f = standing
    face_uv = anny_body.face_uv.numpy()
    uv = anny_body.uv.numpy().astype(np.float64)
    uv_vertex = np.zeros(len(uv), np.int64)
    uv_vertex[face_uv.ravel()] = f.ravel()
    image = Image.fromarray(np.rint(uv_gradient(256, 256) * 255).astype(np.uint8))
    # White diffuse: trimesh writes it as the glTF base-colour factor, which multiplies.
    material = trimesh.visual.material.SimpleMaterial(image=image, diffuse=[255, 255, 255, 255])
    mesh = trimesh.Trimesh(v[uv_vertex], face_uv, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))
    folder = tmp_path_factory.mktemp("obj")
    mesh.export(folder / "avatar.obj")
    mesh.export(folder / "avatar.glb")
    seam = np.bincount(uv_vertex, minlength=len(v))[uv_vertex] > 1
    return folder / "avatar.obj", v[uv_vertex], uv, seam


def read_capture(root):
    cams = read_easymocap(root / "intri.yml", root / "extri.yml")
    images = {c: cv2.imread(str(root / "images" / c / "000000.jpg"))[..., ::-1] for c in cams}
    masks = {c: cv2.imread(str(root / "mask" / c / "000000.png"), cv2.IMREAD_UNCHANGED) for c in cams}
    return cams, images, masks


def projected_pixels(cam, points):
    uv = np.rint(cam.project(points)).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    return uv, inside


def check_mask_matches_points(cam, mask, points, tolerance_px=0):
    """Projected avatar points land on the mask (within `tolerance_px`: mesh vertices lie on
    the silhouette itself), and the mask stays on the projected points."""
    uv, inside = projected_pixels(cam, points)
    assert inside.all(), f"{cam.name}: the avatar leaves the image"
    grown = cv2.dilate(mask, np.ones((2 * tolerance_px + 1,) * 2, np.uint8))
    on_mask = grown[uv[:, 1], uv[:, 0]] == 255
    assert on_mask.mean() > 0.98, f"{cam.name}: {on_mask.mean():.3f} of the points on the mask"
    hit = np.zeros_like(mask)
    hit[uv[:, 1], uv[:, 0]] = 255
    near = cv2.dilate(hit, np.ones((5, 5), np.uint8)) == 255
    assert (near[mask == 255]).mean() > 0.97, f"{cam.name}: mask pixels far from the avatar"


def visible_colors(cam, image, mask, points, mesh_v, mesh_f):
    """(rendered sRGB [N, 3], index [N]) at points on the visible surface, off the silhouette."""
    frags = rasterize(mesh_v, mesh_f, [cam])
    uv, _ = projected_pixels(cam, points)
    depth = frags.depth[0][uv[:, 1], uv[:, 0]]
    interior = cv2.erode(mask, np.ones((5, 5), np.uint8))[uv[:, 1], uv[:, 0]] == 255
    keep = np.flatnonzero(interior & (cam.depth(points) <= depth + 0.01))
    return image[uv[keep, 1], uv[keep, 0]] / 255.0, keep


def test_gaussian_capture_masks_colours_and_ingest(gaussian_avatar, standing, tmp_path):
    path, points, colors = gaussian_avatar
    assert detect_avatar_kind(path) == "gaussians"
    calls = []
    out = render_avatar_capture(path, tmp_path / "capture", cameras=CAMS, resolution=RES,
                                frames=2, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (CAMS, CAMS)
    cams, images, masks = read_capture(out)
    assert list(cams) == [f"cam{k:02d}" for k in range(CAMS)]
    assert (out / "images" / "cam03" / "000001.jpg").read_bytes() == \
        (out / "images" / "cam03" / "000000.jpg").read_bytes()
    # cam00 stands in front of the avatar (on -y), as dyna synth's dome.
    assert cams["cam00"].center[1] < -1.0
    meta = json.loads((out / "avatar.json").read_text())
    assert meta["source"]["kind"] == "gaussians" and meta["source"]["gaussians"] == len(points)
    assert meta["frames"] == [0, 1] and abs(meta["bounds"]["height"] - np.ptp(points[:, 2])) < 0.02
    errors = []
    for name, cam in cams.items():
        check_mask_matches_points(cam, masks[name], points)
        seen, keep = visible_colors(cam, images[name], masks[name], points, *standing)
        assert len(keep) > 500
        errors.append(np.abs(seen - colors[keep]))
    err = np.concatenate(errors)
    assert np.median(err) < 0.03 and np.quantile(err, 0.9) < 0.08, (np.median(err), np.quantile(err, 0.9))

    from dynahuman_tools.ingest import ingest

    ds = ingest(out, tmp_path / "dataset", format="easymocap", progress=False)
    assert ds.camera_names == list(cams) and ds.frames == [0, 1]
    assert ds.source["masks"]["method"] == "copy"
    np.testing.assert_array_equal(ds.read_mask("cam01", 1), masks["cam01"] == 255)
    assert detect_capture_layout(out) == "easymocap" and detect_avatar_kind(out) == "dataset"
    assert detect_capture_layout(ds.root) == "dataset"


def test_vertex_colour_mesh_is_baked_and_rendered(vertex_color_mesh, standing):
    path, colors = vertex_color_mesh
    v, f = standing
    assert detect_avatar_kind(path) == "mesh"
    mesh = load_mesh_avatar(path, bake_resolution=512)
    assert mesh.baked and mesh.texture.shape == (512, 512, 3)
    # The bake reproduces the vertex colours: face centroids read the corners' mean colour.
    third = np.full((len(f), 3), 1 / 3, np.float32)
    centroid = mesh.sample(np.arange(len(f)), third)
    assert np.median(np.abs(centroid - colors[f].mean(1))) < 0.01
    # One xatlas unwrap per test: render the loaded mesh as render_avatar_capture does
    # (the capture files of the mesh path are checked with the textured OBJ below).
    cams = avatar_dome(*avatar_bounds(mesh), CAMS, RES)
    images, masks = render_mesh_views(mesh, cams)
    errors = []
    for k, cam in enumerate(cams):
        check_mask_matches_points(cam, masks[k], v, tolerance_px=1)
        seen, keep = visible_colors(cam, images[k], masks[k], v, v, f)
        errors.append(np.abs(seen - colors[keep]))
    err = np.concatenate(errors)
    assert np.median(err) < 0.03 and np.quantile(err, 0.9) < 0.07, (np.median(err), np.quantile(err, 0.9))


def test_textured_obj_samples_its_texture(textured_obj, standing, tmp_path):
    path, verts, uv, seam = textured_obj
    _, f = standing
    assert detect_avatar_kind(path) == "mesh"
    assert not load_mesh_avatar(path).baked
    out = render_avatar_capture(path, tmp_path / "capture", cameras=CAMS, resolution=RES)
    cams, images, masks = read_capture(out)
    expected = np.concatenate([uv, np.full((len(uv), 1), 0.3)], 1)
    errors = []
    for name, cam in cams.items():
        check_mask_matches_points(cam, masks[name], verts, tolerance_px=1)
        seen, keep = visible_colors(cam, images[name], masks[name], verts, standing[0], f)
        inner = ~seam[keep]
        errors.append(np.abs(seen[inner] - expected[keep[inner]]))
    err = np.concatenate(errors)
    assert len(err) > 1000
    assert np.median(err) < 0.02 and np.quantile(err, 0.9) < 0.06, (np.median(err), np.quantile(err, 0.9))


def test_glb_matches_obj_and_applies_its_base_colour_factor(textured_obj, tmp_path):
    obj = load_mesh_avatar(textured_obj[0])
    glb_path = textured_obj[0].with_suffix(".glb")
    assert detect_avatar_kind(glb_path) == "mesh"
    glb = load_mesh_avatar(glb_path)
    # The loaders may index vertices differently; the triangles themselves must agree.
    np.testing.assert_allclose(glb.vertices[glb.faces], obj.vertices[obj.faces], atol=1e-6)
    np.testing.assert_allclose(glb.corner_uv, obj.corner_uv, atol=1e-3)
    np.testing.assert_allclose(glb.texture, obj.texture, atol=1e-6)
    scene = trimesh.load(glb_path, force="mesh", process=False)
    scene.visual.material.baseColorFactor = np.array([255, 128, 255, 255], np.uint8)
    scene.export(tmp_path / "half_green.glb")
    half = load_mesh_avatar(tmp_path / "half_green.glb").texture
    lin = lambda c: np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(lin(half[..., 1]), lin(obj.texture[..., 1]) * 128 / 255, atol=1e-4)
    np.testing.assert_allclose(half[..., 0], obj.texture[..., 0], atol=1e-6)


def test_existing_capture_needs_overwrite(gaussian_avatar, tmp_path):
    out = render_avatar_capture(gaussian_avatar[0], tmp_path / "cap", cameras=4, resolution=64)
    with pytest.raises(DynaError, match=r"cap: the output folder already holds an avatar capture"):
        render_avatar_capture(gaussian_avatar[0], out, cameras=2, resolution=64)
    render_avatar_capture(gaussian_avatar[0], out, cameras=2, resolution=64, overwrite=True)
    assert sorted(p.name for p in (out / "images").iterdir()) == ["cam00", "cam01"]
    assert json.loads((out / "avatar.json").read_text())["cameras"] == ["cam00", "cam01"]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("keep me")
    with pytest.raises(DynaError, match=r"other: the output folder is not empty and holds no avatar"):
        render_avatar_capture(gaussian_avatar[0], tmp_path / "other", cameras=2, resolution=64)


def test_y_up_avatar_is_rotated_or_refused(gaussian_avatar, tmp_path):
    path, points, _ = gaussian_avatar
    g = load_gaussian_avatar(path)
    quats = torch.nn.functional.normalize(torch.randn(len(g), 4, generator=torch.Generator().manual_seed(0)))
    rot = torch.as_tensor(Y_UP_TO_Z_UP, dtype=torch.float32)
    y_up = Gaussians(g.means @ rot, quats, g.scales * torch.tensor([1.0, 2.0, 3.0]), g.opacities, g.colors)
    write_ply(y_up, tmp_path / "y_up.ply")
    back = load_gaussian_avatar(tmp_path / "y_up.ply", up="+y")
    torch.testing.assert_close(back.means, g.means, atol=1e-5, rtol=0)
    # Covariances rotate with the centres: Σ' = R Σ Rᵀ.
    cov = lambda q, s: quat_matrix(q) @ torch.diag_embed(s**2) @ quat_matrix(q).transpose(1, 2)
    torch.testing.assert_close(cov(back.quats, back.scales), rot @ cov(y_up.quats, y_up.scales) @ rot.T,
                               atol=1e-6, rtol=1e-4)
    with pytest.raises(DynaError, match=r"y_up\.ply.*tall along \+z.*y-up"):
        render_avatar_capture(tmp_path / "y_up.ply", tmp_path / "capture", cameras=CAMS, resolution=RES)
    assert not (tmp_path / "capture" / "avatar.json").exists()


def quat_matrix(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = torch.nn.functional.normalize(q, dim=1).unbind(1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1).reshape(-1, 3, 3)


def test_mesh_in_millimetres_is_refused(standing, tmp_path):
    v, f = standing
    path = tmp_path / "mm.ply"
    rgba = np.full((len(v), 4), 200, np.uint8)
    trimesh.Trimesh(v * 1000.0, f, vertex_colors=rgba, process=False).export(path)
    height = np.ptp(v[:, 2]) * 1000
    with pytest.raises(DynaError, match=rf"mm\.ply.*{height:.4g}.*millimetres.*0\.001"):
        render_avatar_capture(path, tmp_path / "capture", cameras=CAMS, resolution=RES)
    assert not (tmp_path / "capture").exists()


def test_unknown_broken_and_empty_files(gaussian_avatar, tmp_path):
    with pytest.raises(DynaError, match=r"notes\.txt.*unknown avatar file kind '\.txt'.*Fix"):
        (tmp_path / "notes.txt").write_text("hello")
        detect_avatar_kind(tmp_path / "notes.txt")
    with pytest.raises(DynaError, match=r"missing\.ply.*does not exist"):
        detect_avatar_kind(tmp_path / "missing.ply")
    data = gaussian_avatar[0].read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[: len(data) // 2])
    with pytest.raises(DynaError, match=rf"cut\.ply.*truncated.*{len(data) // 2} bytes"):
        detect_avatar_kind(tmp_path / "cut.ply")
    (tmp_path / "junk.ply").write_bytes(b"\x00\x01 not a ply")
    with pytest.raises(DynaError, match=r"junk\.ply.*broken.*does not start with 'ply'"):
        detect_avatar_kind(tmp_path / "junk.ply")
    (tmp_path / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\n"
                                        "property float x\nend_header\n")
    with pytest.raises(DynaError, match=r"empty\.ply.*no vertices"):
        detect_avatar_kind(tmp_path / "empty.ply")
    (tmp_path / "cloud.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                        "property float y\nproperty float z\nend_header\n0 0 0\n")
    with pytest.raises(DynaError, match=r"cloud\.ply.*point cloud.*no faces"):
        detect_avatar_kind(tmp_path / "cloud.ply")
    with pytest.raises(DynaError, match=r"neither a dataset.*Fix: ingest"):
        detect_avatar_kind(tmp_path)


def test_mesh_without_colours_is_refused(standing, tmp_path):
    v, f = standing
    path = tmp_path / "plain.obj"
    trimesh.Trimesh(v, f, process=False).export(path)
    assert detect_avatar_kind(path) == "mesh"
    with pytest.raises(DynaError, match=r"plain\.obj.*neither UVs with a texture image nor vertex colours"):
        render_avatar_capture(path, tmp_path / "capture", cameras=CAMS, resolution=RES)

