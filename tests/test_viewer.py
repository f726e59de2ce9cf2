"""`dyna view`: the `.dstream` format round trip, the viewer's scale floor, and the page in
headless chromium (SwiftShader).

The browser tests play a sequence where a static block (x < 0) stands still and a second
block (x > 0) moves up and down, so frame-to-frame screenshot differences must sit on the
right half of the view only. At the viewer's default size (1000×800) they also check that a
sheet of texel-like Gaussians shows no holes, that every camera preset frames a body walking
sideways, and the loading progress bar.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import threading

import numpy as np
import pytest
import torch
from PIL import Image
from scipy import ndimage

from avatardyn_models.gaussians import Gaussians, write_ply
from avatardyn_models.viewer import server as viewer_server
from avatardyn_models.viewer import stream
from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.errors import DynaError

N_STATIC, N_MOVING, N_FRAMES = 2500, 1500, 4
WIDTH, HEIGHT = 480, 400
DEFAULT_SIZE = {"width": 1000, "height": 800}  # the viewer's default window (issue 17)


def block_sequence(folder, n_frames=N_FRAMES, moving=True, changing_colours=False, seed=0):
    """Write `%06d.ply` frames: a red block at x < 0 standing still, a green block at x > 0
    moving along z by 0.25 sin(f) (when `moving`). Returns the float arrays written."""
    rng = np.random.default_rng(seed)
    still = np.c_[rng.uniform(-0.45, -0.1, N_STATIC), rng.uniform(-0.1, 0.1, N_STATIC),
                  rng.uniform(0.0, 1.7, N_STATIC)]
    block = np.c_[rng.uniform(0.1, 0.45, N_MOVING), rng.uniform(-0.1, 0.1, N_MOVING),
                  rng.uniform(0.5, 1.0, N_MOVING)]
    n = N_STATIC + N_MOVING
    red = np.c_[rng.uniform(0.6, 1, N_STATIC), rng.uniform(0, 0.3, (N_STATIC, 2))]
    green = np.c_[rng.uniform(0, 0.3, N_MOVING), rng.uniform(0.6, 1, N_MOVING),
                  rng.uniform(0, 0.3, N_MOVING)]
    colours = np.r_[red, green]
    quats = rng.normal(size=(n, 4))
    scales = np.exp(rng.uniform(-4.5, -3.5, (n, 3)))
    for f in range(n_frames):
        lift = 0.25 * np.sin(f) if moving else 0.0
        means = np.r_[still, block + [0.0, 0.0, lift]]
        rgb = np.clip(colours + (0.1 * f if changing_colours else 0.0), 0, 1)
        g = Gaussians(*(torch.tensor(a, dtype=torch.float32) for a in
                        (means, quats, scales, np.full(n, 0.9), rgb)))
        write_ply(g, folder / f"{f:06d}.ply")


def write_frames(folder, means, quats, scales, rgb, opacity=0.95):
    """Write per-frame `%06d.ply` of [F, N, 3] `means` and N shared quats/scales/colours."""
    folder.mkdir(parents=True, exist_ok=True)
    n = means.shape[1]
    for f, m in enumerate(means):
        g = Gaussians(*(torch.tensor(np.asarray(a), dtype=torch.float32) for a in
                        (m, quats, scales, np.full(n, opacity), rgb)))
        write_ply(g, folder / f"{f:06d}.ply")


def texel_sheet(spacing=0.01, tangential=0.25, radius=0.2, height=1.7):
    """Texel-like Gaussians on the front half of a Z-up cylinder facing −Y, on a grid of
    `spacing` m along the surface: flat (across: 0.1 × spacing, local y), `tangential` ×
    spacing along it (local x round the cylinder, local z up), as a decoder trained at low
    resolution may make them. Returns means [N, 3], quats [N, 4], scales [N, 3]."""
    angle, z = np.meshgrid(np.arange(-np.pi / 2, np.pi / 2, spacing / radius),
                           np.arange(0.0, height, spacing), indexing="ij")
    angle, z = angle.ravel(), z.ravel()
    means = np.c_[radius * np.sin(angle), -radius * np.cos(angle), z]
    # rotation about z by `angle`: local x → the tangent round, local y → −normal, z → up
    quats = np.c_[np.cos(angle / 2), np.zeros((len(angle), 2)), np.sin(angle / 2)]
    scales = np.tile(spacing * np.array([tangential, 0.1, tangential]), (len(angle), 1))
    return means, quats, scales


# ---- stream format -------------------------------------------------------------------------

def test_stream_round_trip_within_stated_error(tmp_path):
    block_sequence(tmp_path / "ply")
    original = stream.read_frames(tmp_path / "ply", fps=25.0)
    header = stream.convert(tmp_path / "ply", tmp_path / "s.dstream", fps=25.0)
    decoded = stream.read_stream(tmp_path / "s.dstream")
    assert decoded.frames == list(range(N_FRAMES)) and decoded.fps == 25.0
    assert not header["dynamic_rgba"]
    assert header["frame_bytes"] == 24 + 12 * (N_STATIC + N_MOVING)
    # 12 bytes per frame + the 4 static RGBA bytes shared by the 4 frames (+ headers)
    assert stream.bytes_per_gaussian_frame(tmp_path / "s.dstream") < 12 + 4 / N_FRAMES + 0.1
    err = stream.quantisation_error(original, decoded)
    extent = (original.means.max(1) - original.means.min(1)).max()
    assert err["position_mm"]["max"] <= 1000 * extent * np.sqrt(3) / 131070 + 1e-3
    assert err["rotation_deg"]["max"] < 2.5 and err["rotation_deg"]["p99"] < 1.6
    lo, hi = header["ln_scale_range"]
    assert err["scale_pct"]["max"] <= 100 * (np.exp((hi - lo) / 508) - 1) + 1e-3
    assert err["rgba"]["max"] <= 0.5 / 255 + 1e-6
    boxes = stream.frame_boxes(tmp_path / "s.dstream")
    np.testing.assert_allclose(boxes[:, 0], original.means.min(1), atol=1e-6)


def test_stream_keeps_changing_colours_per_frame(tmp_path):
    block_sequence(tmp_path / "ply", changing_colours=True)
    original = stream.read_frames(tmp_path / "ply")
    header = stream.write_stream(original, tmp_path / "s.dstream")
    decoded = stream.read_stream(tmp_path / "s.dstream")
    assert header["dynamic_rgba"] and header["frame_bytes"] == 24 + 16 * len(original.means[0])
    np.testing.assert_allclose(decoded.rgba, original.rgba.clip(0, 1), atol=0.5 / 255 + 1e-6)


def test_stream_rejects_frames_of_different_sizes(tmp_path):
    block_sequence(tmp_path / "ply", n_frames=2)
    g = Gaussians(torch.zeros(3, 3), torch.tensor([[1.0, 0, 0, 0]] * 3), torch.ones(3, 3) * 0.01,
                  torch.full((3,), 0.5), torch.zeros(3, 3))
    write_ply(g, tmp_path / "ply" / "000002.ply")
    with pytest.raises(DynaError, match=r"000002\.ply: 3 Gaussians, but 000000\.ply has 4000"):
        stream.read_frames(tmp_path / "ply")


# ---- scale floor ---------------------------------------------------------------------------

def theta_of(points):
    """Angle round the Z axis from −Y (the middle of `texel_sheet`)."""
    return np.arctan2(points[:, 0], -points[:, 1])


def test_neighbour_spacing_is_the_texels_longer_edge():
    """Texel points of a curved patch whose texels are 1.25:1 in the world (π·0.2 m round,
    0.5 m up): the centres' neighbour spacing (what the stream measures) is the longer
    texel edge, `TexelMap.footprint` (√area, what the decoder scales by) × √1.25."""
    R, n = 64, 17
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    uv = np.c_[u.ravel(), v.ravel()]
    theta = np.pi * (uv[:, 0] - 0.5)
    verts = np.c_[0.2 * np.sin(theta), -0.2 * np.cos(theta), 0.2 * np.pi / 1.25 * uv[:, 1]]
    quads = np.array([[i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1]
                      for i in range(n - 1) for j in range(n - 1)])
    faces = np.r_[quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]
    tmap = TexelMap.build(faces, uv, faces, R, topology_id="cylinder-patch")
    points = tmap.interpolate_texels(verts)
    spacing = stream.neighbour_spacing(points, stream.nearest_neighbours(points, 8))
    interior = (np.abs(points[:, 2] - 0.25) < 0.2) & (np.abs(theta_of(points)) < 1.2)
    ratio = spacing[interior] / (tmap.footprint(verts)[interior] * np.sqrt(1.25))
    assert interior.sum() > 1000
    assert 0.97 < np.median(ratio) < 1.03 and np.percentile(np.abs(ratio - 1), 95) < 0.05


def test_floor_raises_only_the_scales_along_the_surface():
    spacing = 0.01
    means, quats, scales = texel_sheet(spacing, tangential=0.25, height=0.3)
    n = len(means)
    frames = stream.Frames(np.stack([means, means * [1.0, 1.0, 1.5]]).astype(np.float32),
                           np.tile(quats, (2, 1, 1)).astype(np.float32),
                           np.tile(scales, (2, 1, 1)).astype(np.float32), np.ones((2, n, 4), np.float32),
                           [0, 1], 30.0)
    floored = stream.floor_tangent_scales(frames, 0.55)
    inner = (np.abs(theta_of(means)) < 1.3) & (means[:, 2] > 0.02) & (means[:, 2] < 0.27)
    # frame 0: 0.55 × the spacing round and up; across the sheet (local y) untouched
    np.testing.assert_allclose(floored.scales[0, inner][:, [0, 2]], 0.55 * spacing, rtol=0.03)
    np.testing.assert_array_equal(floored.scales[:, :, 1], frames.scales[:, :, 1])
    # frame 1 is stretched 1.5× up: its spacing (neighbours at s round, 1.5 s up) is 1.5 s
    np.testing.assert_allclose(floored.scales[1, inner][:, [0, 2]], 0.55 * 1.5 * spacing, rtol=0.03)
    # a scale already above the floor is kept
    big = dataclasses.replace(frames, scales=frames.scales * 5)
    np.testing.assert_array_equal(stream.floor_tangent_scales(big, 0.55).scales, big.scales)


def test_floor_finds_the_normal_of_round_gaussians_and_spares_floaters():
    """Isotropic Gaussians on the plane z = 0, rotated 90° about x (local y → world z): the
    axis across the surface (local y) comes from the neighbours' plane and is kept; a
    floater 1 m away grows at most `FLOOR_MAX_GROWTH` ×."""
    s = 0.01
    x, y = np.meshgrid(np.arange(20) * s, np.arange(20) * s, indexing="ij")
    means = np.r_[np.c_[x.ravel(), y.ravel(), np.zeros(400)], [[1.0, 1.0, 1.0]]]
    quats = np.tile([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0], (401, 1))
    scales = np.full((401, 3), 0.2 * s)
    frames = stream.Frames(*(a[None].astype(np.float32) for a in (means, quats, scales)),
                           np.ones((1, 401, 4), np.float32), [0], 30.0)
    out = stream.floor_tangent_scales(frames, 0.55).scales[0]
    inner = (np.abs(x.ravel() - 0.095) < 0.08) & (np.abs(y.ravel() - 0.095) < 0.08)
    np.testing.assert_allclose(out[:400][inner][:, [0, 2]], 0.55 * s, rtol=1e-3)
    np.testing.assert_array_equal(out[:, 1], frames.scales[0, :, 1])
    np.testing.assert_allclose(out[400], [0.8 * s, 0.2 * s, 0.8 * s], rtol=1e-6)


def test_viewer_streams_are_floored_and_keyed_by_the_floor(tmp_path, monkeypatch):
    means, quats, scales = texel_sheet(height=0.2)
    write_frames(tmp_path / "ply", means[None], quats, scales, np.full((len(means), 3), 0.8))
    path = viewer_server.cached_stream(tmp_path / "ply", tmp_path / "cache", "ours", 30.0)
    header, _ = stream.read_header(path.read_bytes())
    assert header["scale_floor"] == stream.SCALE_FLOOR
    shown = stream.read_stream(path).scales[0]
    assert np.median(shown[:, 0]) > 0.5 * 0.01 > np.median(scales[:, 0])  # raised ~2.2×
    raw = stream.convert(tmp_path / "ply", tmp_path / "raw.dstream")
    assert raw["scale_floor"] is None
    np.testing.assert_allclose(stream.read_stream(tmp_path / "raw.dstream").scales[0], scales, rtol=0.02)
    monkeypatch.setattr(stream, "SCALE_FLOOR", 0.7)
    assert viewer_server.stream_cache_path(tmp_path / "ply", tmp_path / "cache", "ours", 30.0) != path


def test_missing_bundle_names_the_build_command(tmp_path, monkeypatch):
    monkeypatch.setattr(viewer_server, "BUNDLE", tmp_path / "viewer.js")
    with pytest.raises(DynaError, match="make setup"):
        viewer_server.require_bundle()


# ---- the page in chromium ------------------------------------------------------------------

def require_bundle():
    if not viewer_server.BUNDLE.is_file():
        pytest.skip(f"viewer bundle {viewer_server.BUNDLE} not built: run `make setup` "
                    "(npm ci + npm run build in viewer/)")


@pytest.fixture(scope="module")
def avatar_out(tmp_path_factory):
    """A dynamize-like output: ply/ours (moving), ply/static_lbs (still), cameras.json."""
    require_bundle()
    from dynahuman_tools.calib.cameras_json import write_cameras_json
    from dynahuman_tools.camera import look_at

    root = tmp_path_factory.mktemp("dynamize_out")
    for method, moving in (("ours", True), ("static_lbs", False)):
        (root / "ply" / method).mkdir(parents=True)
        block_sequence(root / "ply" / method, moving=moving)
    cam = look_at("cam00", np.array([0.0, -3.5, 0.85]), np.array([0.0, 0.0, 0.85]),
                  np.array([0.0, 0.0, 1.0]), focal=500.0, width=400, height=400)
    write_cameras_json({"cam00": cam}, root / "cameras.json")
    from dynahuman_tools.ingest.video import write_video

    ramp = np.linspace(0, 255, N_FRAMES).astype(np.uint8)
    write_video(root / "textures" / "preview.mp4",
                np.broadcast_to(ramp[:, None, None, None], (N_FRAMES, 32, 32, 3)), fps=30)
    return root


@pytest.fixture(scope="module")
def browser_page(avatar_out):
    """One chromium page for the module, opened on the served viewer of `avatar_out`."""
    from browser import chromium_page

    site = viewer_server.prepare_site(avatar_out)
    server = viewer_server.make_server(site, port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        with chromium_page(WIDTH, HEIGHT) as p:
            p.served_url = f"http://127.0.0.1:{server.server_address[1]}/"
            p.goto(p.served_url)
            wait_ready(p)
            yield p
    finally:
        server.shutdown()
        server.server_close()


@pytest.fixture
def page(browser_page):
    """The served viewer at WIDTH × HEIGHT (navigated back to when a test left it)."""
    if browser_page.url != browser_page.served_url:
        browser_page.set_viewport_size({"width": WIDTH, "height": HEIGHT})
        browser_page.goto(browser_page.served_url)
        wait_ready(browser_page)
    return browser_page


def wait_ready(p):
    p.wait_for_function("window.viewerReady === true || window.viewerError !== undefined",
                        timeout=45_000)
    assert p.evaluate("window.viewerError || null") is None


def shot(p, frame: int) -> np.ndarray:
    p.evaluate(f"window.viewer.setFrame({frame})")
    png = p.locator("#view").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float32)


def view_pixels(p) -> np.ndarray:
    """[H, W, 3] float pixels the canvas last drew (the WebGL image alone: no labels)."""
    url = p.evaluate("document.getElementById('view').toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float32)


def hole_fraction(img: np.ndarray, lit: float = 60.0) -> float:
    """Background pixels inside the silhouette of a convex bright shape on black, as a
    fraction of it: inside = lit pixels on both sides along the row and along the column,
    shrunk by 3 px (the soft rim is no hole)."""
    mask = img.max(-1) > lit

    def between(axis):
        return (np.cumsum(mask, axis) > 0) & (np.flip(np.cumsum(np.flip(mask, axis), axis), axis) > 0)

    inside = ndimage.binary_erosion(between(0) & between(1), iterations=3)
    return float((inside & ~mask).sum() / max(inside.sum(), 1))


def lit_box(img: np.ndarray, lit: float = 40.0) -> tuple[int, int, int, int]:
    """(top, left, bottom, right) pixel rows/columns of what is drawn on the black pane."""
    rows, cols = np.nonzero(img.max(-1) > lit)
    return int(rows.min()), int(cols.min()), int(rows.max()), int(cols.max())


def static_page(browser_page, html, size=DEFAULT_SIZE):
    """The module's page on `html` (file://) at `size`, ready (the `page` fixture takes it
    back to the served viewer; a second tab would halve the speed: the viewer draws every
    animation frame)."""
    browser_page.set_viewport_size(size)
    browser_page.goto(html.as_uri())
    wait_ready(browser_page)
    return browser_page


@pytest.fixture(scope="module")
def sheet_out(tmp_path_factory):
    """ply/ours: one frame of the texel-like sheet (1 cm grid, tangential scales 0.25 cm)."""
    require_bundle()
    root = tmp_path_factory.mktemp("sheet_out")
    means, quats, scales = texel_sheet()
    write_frames(root / "ply" / "ours", means[None], quats, scales, np.tile([0.95, 0.8, 0.6], (len(means), 1)))
    return root


@pytest.fixture(scope="module")
def walker_out(tmp_path_factory):
    """A 1.7 m box body walking 1.2 m along +x in 3 frames, a camera framing where it starts
    (cameras.json) and a texture video, so the side panel takes a third of the page."""
    require_bundle()
    from dynahuman_tools.calib.cameras_json import write_cameras_json
    from dynahuman_tools.camera import look_at
    from dynahuman_tools.ingest.video import write_video

    root = tmp_path_factory.mktemp("walker_out")
    rng = np.random.default_rng(1)
    body = rng.uniform([-0.25, -0.12, 0.0], [0.25, 0.12, 1.7], (1500, 3))
    walk = np.stack([body + [0.6 * f, 0.0, 0.0] for f in range(3)])
    write_frames(root / "ply" / "ours", walk, np.tile([1.0, 0, 0, 0], (1500, 1)), np.full((1500, 3), 0.02),
                 rng.uniform(0.5, 1.0, (1500, 3)))
    cam = look_at("cam00", np.array([0.0, -3.0, 0.85]), np.array([0.0, 0.0, 0.85]),
                  np.array([0.0, 0.0, 1.0]), focal=600.0, width=640, height=480)
    write_cameras_json({"cam00": cam}, root / "cameras.json")
    write_video(root / "textures" / "preview.mp4", np.full((3, 32, 32, 3), 128, np.uint8), fps=30)
    return root


def test_webgl_runs_on_swiftshader(page):
    info = page.evaluate("window.viewer.rendererInfo()")
    assert info["webgl2"] and "SwiftShader" in info["renderer"]


def test_screenshots_change_only_where_the_block_moves(page):
    a, b = shot(page, 0), shot(page, 1)
    diff = np.abs(a - b).max(-1)
    w = diff.shape[1]
    still, moving = diff[:, : int(0.45 * w)], diff[:, int(0.55 * w):]
    assert np.mean(moving > 30) > 0.02, "the moving block did not move on screen"
    assert np.mean(still > 30) < 0.002 and still.mean() < 1.0, "the still block changed"


def test_screenshot_is_not_flat(page):
    img = shot(page, 2)
    assert img.std() > 20
    lit = img.max(-1) > 40
    assert 0.05 < lit.mean() < 0.9
    reds, greens = img[..., 0] > img[..., 1] + 60, img[..., 1] > img[..., 0] + 60
    assert reds.mean() > 0.02 and greens.mean() > 0.01


def test_compare_toggle_shows_the_static_sequence(page):
    page.evaluate("window.viewer.show('static_lbs')")
    try:
        assert np.abs(shot(page, 0) - shot(page, 1)).max() < 40
    finally:
        page.evaluate("window.viewer.show('ours')")


def test_playback_advances_and_presets_come_from_cameras_json(page):
    presets = page.evaluate("[...document.getElementById('views').options].map(o => o.text)")
    assert presets == ["cam00", "front"]
    page.evaluate("window.viewer.setFrame(0)")
    page.evaluate("window.viewer.play(2)")
    page.wait_for_function("window.viewer.frame() !== 0", timeout=10_000)
    page.evaluate("window.viewer.pause()")


def test_texture_video_is_shown_beside_the_avatar(page):
    assert page.evaluate("document.getElementById('side').hidden") is False
    assert page.evaluate("document.getElementById('texture').src").startswith("blob:")


def test_no_request_leaves_localhost(page):
    assert page.outside_requests == []
    assert page.console_errors == []


def test_static_html_opens_from_file(avatar_out, page, tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    out = tmp_path / "avatar.html"
    result = CliRunner().invoke(app, ["view", str(avatar_out), "--static-html", str(out)])
    assert result.exit_code == 0, result.output
    text = out.read_text()
    assert "viewer.js" not in text.split("</style>")[0] and 'src="' not in text
    config = json.loads(text.split('id="dyna-config" type="application/json">')[1].split("</script>")[0])
    assert all(s["embed"] for s in config["sequences"])
    served = shot(page, 1)
    # Playwright allows one sync session per thread: reuse the page (its route still
    # aborts and records non-local requests), then return it to the served viewer.
    try:
        page.goto(out.as_uri())
        wait_ready(page)
        offline = shot(page, 1)
        assert page.outside_requests == [] and page.console_errors == []
        bar = page.evaluate("(() => { const b = document.getElementById('progress'); "
                            "return [b.value, b.max, document.getElementById('loading').hidden]; })()")
        assert bar == [config["bytes"], config["bytes"], True]  # filled while parsed, then hidden
    finally:
        page.goto(page.served_url)
        wait_ready(page)
    assert np.abs(offline - served).mean() < 2.0


def test_progress_bar_counts_every_byte_then_hides(page):
    """Served: the bar counted the streams' and the video's bytes as they were fetched."""
    config = json.loads(page.evaluate("document.getElementById('dyna-config').textContent"))
    bar = page.evaluate("(() => { const b = document.getElementById('progress'); "
                        "return [b.value, b.max, document.getElementById('loading').hidden]; })()")
    assert config["bytes"] == sum(s["bytes"] for s in config["sequences"]) + config["video"]["bytes"]
    assert bar == [config["bytes"], config["bytes"], True]


def test_static_html_moves_the_progress_bar_while_it_is_parsed(avatar_out, tmp_path):
    """Each embedded block is followed by a `dynaProgress(bytes so far)` call; the blocks
    decode back to the streams and video, and the calls climb to the total."""
    site = viewer_server.prepare_site(avatar_out)
    config, blocks = viewer_server.embedded_config(site)
    assert '<div id="loading">' in viewer_server.page_html(site, embed=False)  # shown from the start
    calls = [int(v) for v in blocks.split("dynaProgress(")[1:] for v in [v.split(")")[0]]]
    assert calls == sorted(calls) and len(set(calls)) == len(calls) and calls[-1] == config["bytes"]
    for entry, path in [*zip(config["sequences"], site.streams.values()), (config["video"], site.video)]:
        embed = entry["embed"]
        parts = [blocks.split(f'<script id="{embed["id"]}-{k}" type="application/octet-stream">')[1]
                 .split("</script>")[0] for k in range(embed["blocks"])]
        assert b"".join(base64.b64decode(b) for b in parts) == path.read_bytes()


def test_texel_surface_is_closed_at_default_size_and_2x_zoom(browser_page, sheet_out, tmp_path, monkeypatch):
    """The sheet's Gaussians are 0.25 × their spacing: without the floor the background shows
    between them (chain mail); with it the surface is closed, seen whole and 2× closer."""
    holes = {}
    for floor in (None, stream.SCALE_FLOOR):
        monkeypatch.setattr(stream, "SCALE_FLOOR", floor)
        site = viewer_server.prepare_site(sheet_out, cache_dir=tmp_path / "cache")
        html = viewer_server.write_static_html(site, tmp_path / f"sheet-{floor}.html")
        p = static_page(browser_page, html)  # drawn from "front", the only preset
        whole = view_pixels(p)
        p.evaluate("window.viewer.zoom(2)")
        holes[floor] = (hole_fraction(whole), hole_fraction(view_pixels(p)))
    raw, floored = holes[None], holes[stream.SCALE_FLOOR]
    assert min(raw) > 0.1, f"the unfloored sheet should show chain mail: {raw}"
    assert max(floored) < 0.005, f"holes in the floored sheet: {floored}"


def test_every_preset_frames_the_whole_walk(browser_page, walker_out, tmp_path):
    """At 1000×800 beside the texture video, each preset shows the body in its first and
    last frame inside the 3D pane (clear of its edges), and large enough to see."""
    html = viewer_server.write_static_html(viewer_server.prepare_site(walker_out), tmp_path / "walk.html")
    p = static_page(browser_page, html)
    pane = p.evaluate("(() => { const v = document.getElementById('view').getBoundingClientRect(); "
                      "const s = document.getElementById('side').getBoundingClientRect(); "
                      "return [v.right, s.left, v.width, v.height]; })()")
    assert pane[0] <= pane[1] and pane[2] < 0.7 * DEFAULT_SIZE["width"]
    presets = p.evaluate("[...document.getElementById('views').options].map(o => o.text)")
    assert presets == ["cam00", "front"]
    for k, name in enumerate(presets):
        p.evaluate(f"window.viewer.setView({k})")
        for frame in ((0, 2) if k % 2 == 0 else (2, 0)):  # the frame shown first needs no seek
            if frame != p.evaluate("window.viewer.frame()"):
                p.evaluate(f"window.viewer.setFrame({frame})")
            img = view_pixels(p)
            top, left, bottom, right = lit_box(img)
            h, w = img.shape[:2]
            assert top >= 3 and left >= 3 and bottom <= h - 4 and right <= w - 4, \
                f"{name}, frame {frame}: body at rows {top}..{bottom}, cols {left}..{right} of {h}×{w}"
            assert bottom - top > 0.3 * h, f"{name}, frame {frame}: body only {bottom - top} px tall"
