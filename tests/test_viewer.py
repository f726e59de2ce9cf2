"""`dyna view`: the `.dstream` format round trip and the page in headless chromium (SwiftShader).

The browser tests play a sequence where a static block (x < 0) stands still and a second
block (x > 0) moves up and down, so frame-to-frame screenshot differences must sit on the
right half of the view only.
"""

from __future__ import annotations

import io
import json
import threading

import numpy as np
import pytest
import torch
from PIL import Image

from avatardyn_models.gaussians import Gaussians, write_ply
from avatardyn_models.viewer import server as viewer_server
from avatardyn_models.viewer import stream
from dynahuman_tools.errors import DynaError

N_STATIC, N_MOVING, N_FRAMES = 2500, 1500, 4
WIDTH, HEIGHT = 480, 400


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
def page(avatar_out):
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


def wait_ready(p):
    p.wait_for_function("window.viewerReady === true || window.viewerError !== undefined",
                        timeout=45_000)
    assert p.evaluate("window.viewerError || null") is None


def shot(p, frame: int) -> np.ndarray:
    p.evaluate(f"window.viewer.setFrame({frame})")
    png = p.locator("#view").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float32)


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
    finally:
        page.goto(page.served_url)
        wait_ready(page)
    assert np.abs(offline - served).mean() < 2.0
