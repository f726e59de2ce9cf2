"""Texture embedding: the solver against dense least squares, recovery of a known texture
from synthetic renders, bad input, and the stage on a `dyna synth --preset test` capture."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from dynahuman_tools.camera import look_at
from dynahuman_tools.errors import StageError
from dynahuman_tools.texture import exr
from dynahuman_tools.texture.color import linear_to_srgb, srgb_to_linear
from dynahuman_tools.texture.embed import SolveConfig, embed_mesh
from dynahuman_tools.texture.fill import push_pull
from dynahuman_tools.texture.rerender import render_texture
from dynahuman_tools.texture.solve import (
    Samples,
    apply_system,
    normal_equations,
    sample_texture,
    solve_texture,
)
from dynahuman_tools.texture.views import corner_texel_coords, select_views


def psnr(a, b):
    return -10 * np.log10(np.mean((np.asarray(a, np.float64) - b) ** 2))


def dense_operator(x, y, R):
    """[N, R·R] border-clamped bilinear interpolation matrix (the obviously-correct form)."""
    A = np.zeros((len(x), R * R))
    for n, (xf, yf) in enumerate(zip(x, y)):
        x0, y0 = int(np.floor(xf)), int(np.floor(yf))
        fx, fy = xf - x0, yf - y0
        for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                          (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            i, j = np.clip(y0 + dy, 0, R - 1), np.clip(x0 + dx, 0, R - 1)
            A[n, i * R + j] += w
    return A


def random_samples(rng, R, n):
    return Samples(x=rng.uniform(-0.4, R - 0.6, n).astype(np.float32),
                   y=rng.uniform(-0.4, R - 0.6, n).astype(np.float32),
                   weight=rng.uniform(0.0, 1.0, n).astype(np.float32),
                   color=rng.uniform(0.0, 1.0, (n, 3)).astype(np.float32),
                   view=np.zeros(n, np.int16))


@pytest.mark.parametrize("prior", [0.0, 0.7])
def test_solver_matches_dense_least_squares(prior):
    rng = np.random.default_rng(0)
    R, damping = 6, 0.01
    s = random_samples(rng, R, 70)
    A = dense_operator(s.x.astype(np.float64), s.y.astype(np.float64), R)
    W = np.diag(s.weight.astype(np.float64))
    eq = normal_equations(s, R)
    np.testing.assert_allclose(eq.weight.ravel(), A.T @ s.weight, atol=1e-9)
    D = np.diag(prior * (A.T @ s.weight) + damping)  # the pull toward the splat per texel

    X = rng.normal(size=(R, R, 3))
    dense = (A.T @ W @ A + D) @ X.reshape(R * R, 3)
    np.testing.assert_allclose(apply_system(eq, damping, X, prior=prior).reshape(-1, 3), dense,
                               atol=1e-9)

    splat = eq.splat().reshape(-1, 3)
    rhs = A.T @ W @ s.color.astype(np.float64) + D @ splat
    expected = np.linalg.solve(A.T @ W @ A + D, rhs)
    solved = solve_texture(eq, prior=prior, damping=damping, iterations=R * R)
    np.testing.assert_allclose(solved.reshape(-1, 3), expected, atol=1e-6)
    # A few steps already beat the splat on the objective.
    def objective(T):
        r = A @ T.reshape(-1, 3) - s.color
        pull = (T.reshape(-1, 3) - splat) ** 2 * np.diag(D)[:, None]
        return float((s.weight[:, None] * r**2).sum() + pull.sum())
    assert objective(solve_texture(eq, prior=prior, damping=damping, iterations=3)) < objective(eq.splat())


def test_relative_prior_does_not_depend_on_the_number_of_views():
    """Seeing every sample twice (twice the views) leaves the μ-regularised texture as it is;
    an absolute λ alone lets the same texels drift further from the splat."""
    rng = np.random.default_rng(3)
    R = 8
    s = random_samples(rng, R, 150)
    twice = Samples(*(np.concatenate([getattr(s, k)] * 2) for k in ("x", "y", "weight", "color", "view")))
    once_eq, twice_eq = normal_equations(s, R), normal_equations(twice, R)
    kw = dict(prior=1.0, damping=1e-9, iterations=R * R)
    np.testing.assert_allclose(solve_texture(once_eq, **kw), solve_texture(twice_eq, **kw), atol=1e-5)
    fixed = dict(prior=0.0, damping=0.15, iterations=R * R)
    gap = np.abs(solve_texture(once_eq, **fixed) - solve_texture(twice_eq, **fixed)).max()
    assert gap > 1e-2


def test_sample_texture_is_the_dense_operator():
    rng = np.random.default_rng(1)
    R = 5
    s = random_samples(rng, R, 40)
    T = rng.uniform(size=(R, R, 3)).astype(np.float32)
    A = dense_operator(s.x.astype(np.float64), s.y.astype(np.float64), R)
    np.testing.assert_allclose(sample_texture(T, s.x, s.y), A @ T.reshape(-1, 3), atol=1e-5)


def test_push_pull_keeps_known_texels_and_fills_smoothly():
    rng = np.random.default_rng(2)
    image = rng.uniform(size=(32, 32, 3)).astype(np.float32)
    known = rng.uniform(size=(32, 32)) < 0.3
    known[10:20, 10:20] = False
    filled = push_pull(image, known)
    np.testing.assert_allclose(filled[known], image[known], atol=1e-6)
    hole = filled[12:18, 12:18]
    assert hole.min() >= image[known].min() - 1e-6 and hole.max() <= image[known].max() + 1e-6
    # Filled texels are a local blend: far less variation than the data.
    assert np.abs(np.diff(hole, axis=0)).mean() < 0.25 * np.abs(np.diff(image, axis=0)).mean()


def uv_sphere(n_lat=24, n_lon=48, radius=0.5):
    """A sphere with a lat-long UV layout over the whole [0,1]² square (seam column doubled)."""
    lat = np.linspace(0, np.pi, n_lat + 1)
    lon = np.linspace(0, 2 * np.pi, n_lon + 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    verts = radius * np.stack([np.sin(la) * np.cos(lo), np.sin(la) * np.sin(lo), np.cos(la)], -1)
    uv = np.stack([lo / (2 * np.pi), 1 - la / np.pi], -1)
    idx = np.arange((n_lat + 1) * (n_lon + 1)).reshape(n_lat + 1, n_lon + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    # Counter-clockwise seen from outside.
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts.reshape(-1, 3) + np.array([0.0, 0.0, 1.0]), faces, uv.reshape(-1, 2)


def sphere_cameras(n, size=160):
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        elevation = 0.8 * np.sin(3 * a)
        eye = np.array([2.2 * np.cos(a), 2.2 * np.sin(a), 1.0 + elevation])
        cams.append(look_at(f"cam{k:02d}", eye, np.array([0, 0, 1.0]), np.array([0, 0, 1.0]),
                            focal=size * 1.6, width=size, height=size))
    return cams


def known_texture(R):
    yy, xx = np.mgrid[0:R, 0:R] / R
    return np.stack([0.5 + 0.35 * np.sin(2 * np.pi * 3 * xx) * np.cos(2 * np.pi * 2 * yy),
                     0.5 + 0.3 * np.cos(2 * np.pi * 5 * xx + 1.0),
                     0.4 + 0.3 * yy], -1).astype(np.float32)


def test_recovers_a_known_texture_from_synthetic_renders():
    R = 64
    verts, faces, uv = uv_sphere()
    corner_xy = corner_texel_coords(uv, faces, R)
    texture = known_texture(R)
    cameras = sphere_cameras(8)
    rendered, covered = render_texture(texture, verts, faces, corner_xy, cameras)
    images = [np.rint(im * 255).astype(np.uint8) for im in rendered]
    valid = np.ones((R, R), bool)
    out = embed_mesh(verts, faces, corner_xy, cameras, images, list(covered), valid,
                     SolveConfig(damping=0.005, iterations=8, prior=0.0))
    observed = out.weight > 0
    well = out.weight >= 1
    assert out.views_used == 8
    assert observed.mean() > 0.8 and well.mean() > 0.5
    assert psnr(out.color[well], texture[well]) > 38
    assert psnr(out.color[observed], texture[observed]) > 33
    # The solve beats its own starting point (the splat) on the same texels.
    splat = embed_mesh(verts, faces, corner_xy, cameras, images, list(covered), valid,
                       SolveConfig(damping=0.005, iterations=0, prior=0.0))
    assert psnr(out.color[well], texture[well]) > psnr(splat.color[well], texture[well]) + 3
    assert np.all(out.color[~valid] == 0)


def test_sub_texel_edges_recover_the_texel_averages():
    """Photos point-sampling a 4× finer texture with sharp stripes (as the demo capture's
    are): the default solve (μ = 1) is much closer to the fine texture box-filtered to R
    than the plain fit (μ = 0), which over-shoots at the edges, about as close as the splat,
    and re-renders the photos better than the (blurrier) splat."""
    R, fine_r = 48, 192
    verts, faces, uv = uv_sphere()
    yy, xx = np.mgrid[0:fine_r, 0:fine_r] / fine_r
    stripes = (np.sin(2 * np.pi * 9 * (xx + 0.6 * yy)) > 0).astype(np.float32)
    fine = np.stack([0.15 + 0.7 * stripes, 0.6 - 0.4 * stripes, 0.3 + 0.2 * yy], -1).astype(np.float32)
    box = linear_to_srgb(srgb_to_linear(fine).reshape(R, 4, R, 4, 3).mean((1, 3)))
    cameras = sphere_cameras(12, size=128)
    rendered, covered = render_texture(fine, verts, faces, corner_texel_coords(uv, faces, fine_r), cameras)
    images = [np.rint(im * 255).astype(np.uint8) for im in rendered]
    corner_xy = corner_texel_coords(uv, faces, R)
    valid = np.ones((R, R), bool)

    def embed(**kw):
        return embed_mesh(verts, faces, corner_xy, cameras, images, list(covered), valid,
                          SolveConfig(**kw))

    ours, plain, splat = embed(), embed(prior=0.0, damping=0.005, iterations=8), embed(iterations=0)
    well = ours.weight >= 1
    assert well.mean() > 0.3
    score = {name: psnr(t.color[well], box[well]) for name, t in
             (("ours", ours), ("plain", plain), ("splat", splat))}
    assert score["ours"] > score["plain"] + 3, score
    assert score["ours"] > score["splat"] - 1.0, score
    photos = np.stack(images).astype(np.float32) / 255
    mask = np.stack(covered)

    def rerender(t):
        return psnr(render_texture(t.color, verts, faces, corner_xy, cameras)[0][mask], photos[mask])

    assert rerender(ours) > rerender(splat) + 0.5, (rerender(ours), rerender(splat))


def test_masked_background_pixels_do_not_leak_into_the_texture():
    """Pixels the mesh covers but the person mask excludes carry no weight."""
    R = 64
    verts, faces, uv = uv_sphere()
    corner_xy = corner_texel_coords(uv, faces, R)
    texture = known_texture(R)
    cameras = sphere_cameras(8)
    rendered, covered = render_texture(texture, verts, faces, corner_xy, cameras)
    images = [np.rint(im * 255).astype(np.uint8) for im in rendered]
    masks = [c.copy() for c in covered]
    for im, m in zip(images, masks):
        im[:80][m[:80]] = (255, 0, 255)  # the top half of every view shows "background"
        m[:80] = False
    out = embed_mesh(verts, faces, corner_xy, cameras, images, masks, np.ones((R, R), bool),
                     SolveConfig(damping=0.005, iterations=8, prior=0.0))
    well = out.weight >= 1
    assert well.mean() > 0.2
    assert psnr(out.color[well], texture[well]) > 35


def test_frame_without_a_usable_view_is_a_clear_error():
    verts, faces, uv = uv_sphere()
    R = 32
    away = [look_at("away", np.array([3.0, 0, 1]), np.array([6.0, 0, 1]), np.array([0, 0, 1.0]),
                    focal=100, width=64, height=64)]
    with pytest.raises(StageError, match=r"frame 7 has 0 usable view\(s\) of 1"):
        embed_mesh(verts, faces, corner_texel_coords(uv, faces, R), away,
                   [np.zeros((64, 64, 3), np.uint8)], [None], np.ones((R, R), bool), frame=7)


def test_select_views_spreads_over_the_ring():
    cams = sphere_cameras(16)
    picked = select_views(cams, 4)
    assert len(picked) == 4 and picked == sorted(picked)
    angles = np.sort(np.array(picked) * 360 / 16)
    gaps = np.diff(np.concatenate([angles, [angles[0] + 360]]))
    assert gaps.min() >= 45  # roughly every 90°
    assert select_views(cams, 40) == list(range(16))


def test_color_conversions_round_trip():
    x = np.linspace(0, 1, 101, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-6)
    assert abs(float(linear_to_srgb(np.float32(0.5))) - 0.7354) < 1e-3


# ---- the stage on a synthetic capture ---------------------------------------------------


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from dynahuman_tools.synth import preset, synthesize

    out = tmp_path_factory.mktemp("texsynth") / "cap"
    synthesize(out, preset("test", frames=3, seed=4))
    return out


def ingest_copy(capture, root):
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.ingest import ingest

    ingest(capture, root, format="easymocap", progress=False)
    return Dataset.open(root)


def test_stage_on_a_synthetic_capture_with_gt_body(capture, tmp_path):
    from dynahuman_tools.texture.stage import EmbedConfig, run_embed_textures
    from dynahuman_tools.texture.video import TextureVideo, read_texture_index, read_valid_mask

    ds = ingest_copy(capture, tmp_path / "ds")
    result = run_embed_textures(ds, EmbedConfig(resolution=128, body_source="gt"), preview=True,
                                progress=False)
    assert result.report.ok and result.frames == [0, 1, 2]
    folder = ds.root / "textures"
    index = read_texture_index(folder)
    assert index.resolution == 128 and index.frames == [0, 1, 2] and index.color_space == "srgb"
    assert set(exr.exr_layers(folder / "000001.exr")) == {"color", "normal", "weight"}
    assert (folder / "identity.exr").read_bytes() == (folder / "000000.exr").read_bytes()
    assert (folder / "preview.png").stat().st_size > 0 and (folder / "preview.mp4").stat().st_size > 0
    gt_dir = capture / "gt" / "textures"
    np.testing.assert_array_equal(read_valid_mask(folder), read_valid_mask(gt_dir))
    video = TextureVideo(folder)
    gt = TextureVideo(gt_dir)
    valid = video.valid().numpy()
    for k in range(3):
        mine, truth = video[k].numpy(), gt[k].numpy()
        weight = exr.read_exr(folder / f"{k:06d}.exr", ("weight",))["weight"][..., 0]
        observed = valid & (weight > 0)
        assert observed.sum() > 0.4 * valid.sum()
        # 4 cameras at 128² see most texels with under one pixel each: ~24.5 dB here.
        assert psnr(mine[:3, observed], truth[:3, observed]) > 22
        np.testing.assert_allclose(mine[3:, valid], truth[3:, valid], atol=2e-3)  # normal maps
    # A second run finds every frame done.
    again = run_embed_textures(ds, EmbedConfig(resolution=128, body_source="gt"), progress=False)
    assert again.report.skipped == 3 and again.report.done == 0


def test_disk_full_leaves_no_partial_file(capture, tmp_path, monkeypatch):
    from dynahuman_tools.texture.stage import EmbedConfig, run_embed_textures

    ds = ingest_copy(capture, tmp_path / "ds")
    real = exr._encode
    calls = []

    def failing(path, header, channels):
        calls.append(path)
        if len(calls) == 3:
            path.write_bytes(b"\x76\x2f\x31\x01partial")
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, header, channels)

    monkeypatch.setattr(exr, "_encode", failing)
    result = run_embed_textures(ds, EmbedConfig(resolution=64, body_source="gt"), progress=False)
    folder = ds.root / "textures"
    assert set(result.report.failed) == {"000002"}
    assert "No space left" in result.report.failed["000002"]
    assert not (folder / "000002.exr").exists()
    assert not list(folder.glob(".tmp-*"))
    for f in (0, 1):
        assert exr.read_exr(folder / f"{f:06d}.exr")["color"].shape == (64, 64, 3)
    assert result.frames == [0, 1]
    assert ds.stage("textures")["status"] == "failed"


def test_missing_body_source_names_the_file(capture, tmp_path):
    from dynahuman_tools.texture.stage import EmbedConfig, run_embed_textures

    ds = ingest_copy(capture, tmp_path / "ds")
    with pytest.raises(StageError, match=r"track/body\.npz.*dyna track"):
        run_embed_textures(ds, EmbedConfig(resolution=64), progress=False)
    with pytest.raises(StageError, match=r"nowhere/body\.npz"):
        run_embed_textures(ds, EmbedConfig(resolution=64, body_source="gt",
                                           gt_path=str(tmp_path / "nowhere")), progress=False)


def test_cli_solver_defaults_are_the_library_defaults():
    import inspect

    from cli.embed_textures import embed_textures
    from dynahuman_tools.texture.embed import SolveConfig

    params = inspect.signature(embed_textures).parameters
    defaults = SolveConfig()
    for name in ("prior", "damping", "iterations"):
        assert params[name].default == getattr(defaults, name), name
