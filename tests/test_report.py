"""The self-contained HTML report: structure, escaping, embedding, and a real chromium load."""

from __future__ import annotations

import base64
import io
from html.parser import HTMLParser
from pathlib import Path

import av
import numpy as np
import pytest
from browser import chromium_page
from PIL import Image as PILImage

from avatardyn_models.report import (
    Html,
    Image,
    ImageStrip,
    Plot,
    Report,
    Section,
    Table,
    Video,
    VideoRow,
    render_html,
    series_plot,
    write_report,
)
from avatardyn_models.report.embed import video_uri
from avatardyn_models.report.page import format_cell, render_item
from dynahuman_tools.errors import DynaError
from dynahuman_tools.ingest.video import write_video

FPS, FRAMES = 15, 15  # every test video lasts exactly 1 s


class _Elements(HTMLParser):
    """Start tags (name, attrs) and the text inside each <td>/<th>/<figcaption>/<p>/<h1>/<h2>."""

    TEXT_TAGS = {"td", "th", "figcaption", "p", "h1", "h2", "title"}

    def __init__(self, html: str):
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.texts: list[tuple[str, dict, str]] = []
        self._open: list[tuple[str, dict, list[str]]] = []
        self.feed(html)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag in self.TEXT_TAGS:
            self._open.append((tag, dict(attrs), []))

    def handle_data(self, data):
        if self._open:
            self._open[-1][2].append(data)

    def handle_endtag(self, tag):
        if self._open and self._open[-1][0] == tag:
            name, attrs, parts = self._open.pop()
            self.texts.append((name, attrs, "".join(parts)))

    def text_of(self, tag: str) -> list[str]:
        return [t for name, _, t in self.texts if name == tag]


def _moving_square(width: int = 64, height: int = 48, colour=(255, 140, 0)) -> np.ndarray:
    """[FRAMES, H, W, 3] uint8: a square sliding right over a grey gradient."""
    frames = np.repeat(np.linspace(20, 120, width, dtype=np.uint8)[None, None, :, None], height, 1)
    frames = np.repeat(np.repeat(frames, 3, 3), FRAMES, 0).copy()
    for i in range(FRAMES):
        frames[i, 10:26, 3 * i : 3 * i + 16] = colour
    return frames


def _decode(uri: str, tmp_path: Path) -> tuple[str, str, np.ndarray]:
    """(codec, pix_fmt, frames [N, H, W, 3]) of a data:video/mp4 URI."""
    path = tmp_path / "decoded.mp4"
    path.write_bytes(base64.b64decode(uri.split(",", 1)[1]))
    with av.open(str(path)) as c:
        ctx = c.streams.video[0].codec_context
        frames = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
        return ctx.name, ctx.pix_fmt, frames


# ---------------------------------------------------------------- structure (no browser)


def test_table_prints_values_and_highlights_best_per_column():
    table = Table(
        ["method", "PSNR", "LPIPS", "FID", "frames"],
        [
            ["static LBS", 27.514, 0.0912, None, 40],
            ["ours", 28.2049, 0.0801, 41.5, 40],
            ["reference", 28.2049, float("nan"), 39.25, 40],
        ],
        caption="held-out subject",
        best={"PSNR": "max", "LPIPS": "min", "FID": "min"},
        formats={"PSNR": ".2f"},
    )
    doc = _Elements(render_item(table))
    assert doc.text_of("th") == ["method", "PSNR", "LPIPS", "FID", "frames"]
    cells = [(attrs.get("class"), text) for name, attrs, text in doc.texts if name == "td"]
    assert [t for _, t in cells] == [
        "static LBS", "27.51", "0.0912", "\u2014", "40",
        "ours", "28.20", "0.0801", "41.5", "40",
        "reference", "28.20", "\u2014", "39.25", "40",
    ]  # fmt: skip
    best = {t for cls, t in cells if cls == "best"}
    # a tie (28.20 twice) highlights both; NaN and None never win; unranked columns stay plain
    assert [t for cls, t in cells if cls == "best"] == ["28.20", "0.0801", "28.20", "39.25"]
    assert "40" not in best
    assert doc.text_of("figcaption") == ["held-out subject"]


def test_format_cell():
    assert format_cell(0.123456) == "0.1235"
    assert format_cell(31.4159) == "31.42"
    assert format_cell(123456.7) == "123,457"
    assert format_cell(np.float32(2.5), ".1f") == "2.5"
    assert format_cell(7) == "7"
    assert format_cell(None) == format_cell(float("nan")) == "\u2014"


def test_text_and_captions_are_escaped():
    evil = '<script>alert("x")</script> & <b>'
    report = Report(
        title=evil,
        subtitle=evil,
        sections=[
            Section(evil, text=f"{evil}\n\nsecond paragraph", items=[
                Image(np.zeros((4, 4, 3), np.uint8), caption=evil),
                Table([evil], [[evil]], caption=evil),
            ]),
        ],
    )
    html = render_html(report)
    assert "alert" in html and '<script>alert("x")' not in html and "<b>" not in html
    doc = _Elements(html)
    assert doc.text_of("h1") == doc.text_of("h2") == doc.text_of("title") == [evil]
    assert doc.text_of("p") == [evil, evil, "second paragraph"]  # subtitle, then two paragraphs
    assert doc.text_of("figcaption") == [evil, evil]
    assert doc.text_of("td") == doc.text_of("th") == [evil]
    assert [a["alt"] for tag, a in doc.tags if tag == "img"] == [evil]
    assert sum(tag == "script" for tag, _ in doc.tags) == 1  # only the report's own script


def test_html_item_round_trips_through_srcdoc():
    raw = '<!DOCTYPE html><p class="x">a &amp; b "quoted" \'single\'</p><script>let s = "</p>";</script>'
    doc = _Elements(render_item(Html(raw, caption="viewer", height=300)))
    (frame,) = [a for tag, a in doc.tags if tag == "iframe"]
    assert frame["srcdoc"] == raw
    assert frame["sandbox"] == "allow-scripts"
    assert "height: 300px" in frame["style"]
    fragment = render_item(Html("<em>inline</em>", iframe=False))
    assert "<em>inline</em>" in fragment and "iframe" not in fragment


def test_bad_items_name_the_problem(tmp_path):
    missing = tmp_path / "nope.png"
    with pytest.raises(DynaError, match="nope.png.*not found"):
        render_item(Image(missing))
    with pytest.raises(DynaError, match=r"\.tiff"):
        render_item(Image(tmp_path / "a.tiff"))
    with pytest.raises(DynaError, match=r"not \[2, 3, 4, 5\]"):
        render_item(Image(np.zeros((2, 3, 4, 5))))
    with pytest.raises(DynaError, match="column 'SSIM'.*PSNR"):
        render_item(Table(["method", "PSNR"], [["ours", 1.0]], best={"SSIM": "max"}))
    with pytest.raises(DynaError, match="row 1 has 1 cells"):
        render_item(Table(["method", "PSNR"], [["ours", 1.0], ["lbs"]]))
    with pytest.raises(DynaError, match="3 images but 2 labels"):
        render_item(ImageStrip([np.zeros((2, 2))] * 3, labels=["a", "b"]))
    with pytest.raises(DynaError, match="cannot hold a str"):
        render_item("text")
    with pytest.raises(DynaError, match="clip.mp4.*not found"):
        render_item(Video(tmp_path / "clip.mp4"))
    (tmp_path / "broken.mp4").write_bytes(b"not a video")
    with pytest.raises(DynaError, match="broken.mp4: cannot read the video"):
        render_item(Video(tmp_path / "broken.mp4"))
    with pytest.raises(DynaError, match=r"\[4, 8, 8\] uint8"):
        render_item(Video(np.zeros((4, 8, 8), np.uint8)))


def test_image_pixels_embed_as_png():
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    (src,) = [a["src"] for tag, a in _Elements(render_item(Image(rgb))).tags if tag == "img"]
    assert src.startswith("data:image/png;base64,")
    decoded = np.asarray(PILImage.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1]))))
    np.testing.assert_array_equal(decoded, rgb)
    grey = np.array([[0.0, 0.5], [1.0, 2.0]], np.float32)  # float in [0, 1], clipped
    (src,) = [a["src"] for tag, a in _Elements(render_item(Image(grey))).tags if tag == "img"]
    decoded = np.asarray(PILImage.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1]))))
    np.testing.assert_array_equal(decoded, [[0, 128], [255, 255]])


def test_playable_mp4_is_embedded_byte_for_byte(tmp_path):
    path = tmp_path / "clip.mp4"
    write_video(path, _moving_square(), fps=FPS)
    uri = video_uri(path, fps=30)
    assert uri.startswith("data:video/mp4;base64,")
    assert base64.b64decode(uri.split(",", 1)[1]) == path.read_bytes()


@pytest.mark.parametrize(
    "name,codec,options",
    [("lossless.mkv", "ffv1", None), ("rgb.mp4", "libx264rgb", {"qp": "0"})],
)
def test_unplayable_video_is_transcoded_to_h264(tmp_path, name, codec, options):
    frames = _moving_square()
    write_video(tmp_path / name, frames, fps=FPS, codec=codec, options=options)
    codec_name, pix_fmt, decoded = _decode(video_uri(tmp_path / name, fps=30), tmp_path)
    assert (codec_name, pix_fmt) == ("h264", "yuv420p")
    assert decoded.shape == frames.shape
    assert np.abs(decoded.astype(int) - frames).mean() < 4.0


def test_frames_with_odd_size_are_padded_to_even(tmp_path):
    frames = _moving_square(width=33, height=21)
    _, _, decoded = _decode(video_uri(frames, fps=FPS), tmp_path)
    assert decoded.shape == (FRAMES, 22, 34, 3)
    assert np.abs(decoded[:, :21, :33].astype(int) - frames).mean() < 4.0


def test_series_plot_renders_a_png():
    plot = series_plot(
        {"train": np.linspace(1, 0.1, 50), "val": (np.arange(0, 50, 10), [0.9, 0.5, 0.3, 0.2, 0.2])},
        title="GGD loss", log_y=True, size=(4.0, 2.5), dpi=100,
    )
    image = np.asarray(PILImage.open(io.BytesIO(plot.source)).convert("RGB"))
    assert 200 < image.shape[0] < 300 and 350 < image.shape[1] < 450  # bbox tight trims a little
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 20


def test_write_report_is_atomic_and_returns_the_path(tmp_path):
    report = Report("r", sections=[Section("s", text="hello")])
    out = write_report(tmp_path / "sub" / "report.html", report)
    assert out == tmp_path / "sub" / "report.html"
    assert out.read_text(encoding="utf-8") == render_html(report)
    assert [p.name for p in out.parent.iterdir()] == ["report.html"]


# ---------------------------------------------------------------- in headless chromium


def _full_report(tmp_path: Path) -> Report:
    frames = _moving_square()
    lbs, ours, mkv = tmp_path / "lbs.mp4", tmp_path / "ours.mp4", tmp_path / "ref.mkv"
    write_video(lbs, frames, fps=FPS)
    write_video(ours, frames[:, ::-1], fps=FPS)
    write_video(mkv, frames[:, :, ::-1], fps=FPS, codec="ffv1")
    png = tmp_path / "avatar.png"
    PILImage.fromarray(frames[0]).save(png)
    from matplotlib.figure import Figure

    figure = Figure(figsize=(3, 2))
    figure.add_subplot().bar(["a", "b"], [1, 2])
    # what the 4D viewer will need inside the report's policy: WebGL2, WebAssembly, a
    # worker from a blob: URL; it says 'ready' once all three work
    viewer = (
        "<!DOCTYPE html><body style='margin:0;background:#123'>"
        "<canvas id='c' width='120' height='60'></canvas><p id='state'>loading</p><script>"
        "const g = document.getElementById('c').getContext('2d'); g.fillStyle = '#f80';"
        "g.fillRect(10, 10, 100, 40);"
        "const gl = document.createElement('canvas').getContext('webgl2');"
        "const wasm = WebAssembly.instantiate(new Uint8Array([0, 97, 115, 109, 1, 0, 0, 0]));"
        "const w = new Worker(URL.createObjectURL(new Blob(['postMessage(7)'])));"
        "const fromWorker = new Promise((ok) => { w.onmessage = (e) => ok(e.data); });"
        "Promise.all([wasm, fromWorker]).then(([, n]) => {"
        "  document.getElementById('state').textContent = gl && n === 7 ? 'ready' : 'broken'; });"
        "</script></body>"
    )
    textures = [frames[i] for i in range(0, FRAMES, 5)]
    return Report(
        title="Dynamize: held-out subject",
        subtitle="tiny test run",
        sections=[
            Section("Input avatar", text="The static avatar.", items=[
                Image(png, caption="front view"), Image(frames[7], caption="from an array"),
            ]),
            Section("Texture video", items=[
                ImageStrip(textures, labels=[f"frame {i}" for i in range(0, FRAMES, 5)]),
            ]),
            Section("Renders", items=[
                Video(ours, caption="ours"),
                VideoRow([Video(lbs, "static LBS"), Video(ours, "ours"), Video(mkv, "reference")],
                         caption="side by side"),
            ]),
            Section("Metrics", items=[
                Table(["method", "PSNR"], [["static LBS", 27.5], ["ours", 28.1]], best={"PSNR": "max"}),
            ]),
            Section("Training", items=[
                series_plot({"loss": np.exp(-np.linspace(0, 4, 40))}, title="loss"),
                Plot(figure, caption="a figure"),
            ]),
            Section("Viewer", items=[Html(viewer, caption="embedded page", height=120)]),
        ],
    )


def test_report_loads_in_chromium_with_every_asset(tmp_path):
    path = write_report(tmp_path / "report.html", _full_report(tmp_path))
    with chromium_page(width=1100, height=800) as page:
        page.goto(path.as_uri())
        page.wait_for_function("[...document.images].every((i) => i.complete)", timeout=10_000)
        page.wait_for_function(
            "[...document.querySelectorAll('video')].every((v) => v.readyState >= 2)", timeout=15_000
        )
        images = page.evaluate("[...document.images].map((i) => i.naturalWidth)")
        videos = page.evaluate(
            "[...document.querySelectorAll('video')].map((v) => [v.readyState, v.duration, v.videoWidth])"
        )
        viewer = next(f for f in page.frames if f != page.main_frame)
        viewer.wait_for_function(
            "document.getElementById('state').textContent === 'ready'", timeout=10_000
        )

        # the row's first video drives the others: pause and seek it, they follow
        page.evaluate(
            "() => { const v = document.querySelector('.video-row video'); v.pause(); v.currentTime = 0.5; }"
        )
        page.wait_for_function(
            "[...document.querySelectorAll('.video-row video')]"
            ".every((v) => v.paused && Math.abs(v.currentTime - 0.5) < 0.02)",
            timeout=5_000,
        )
        shot, frame_shot = tmp_path / "report.png", tmp_path / "viewer.png"
        page.screenshot(path=str(shot), full_page=True)
        # an out-of-process iframe paints only once scrolled into view
        iframe = page.query_selector("iframe")
        iframe.scroll_into_view_if_needed()
        iframe.screenshot(path=str(frame_shot))
        errors, outside = list(page.console_errors), list(page.outside_requests)

    assert errors == []
    assert outside == []
    assert len(images) == 1 + 1 + 3 + 2 and all(w > 0 for w in images)  # avatar, array, strip, plots
    assert len(videos) == 4
    for ready, duration, width in videos:
        assert ready >= 2 and width == 64
        assert duration == pytest.approx(FRAMES / FPS, abs=0.02)
    pixels = np.asarray(PILImage.open(shot).convert("RGB"))
    assert pixels.shape[0] > 800  # full page, longer than the viewport
    assert pixels.reshape(-1, 3).std(0).max() > 20
    assert len(np.unique(pixels.reshape(-1, 3)[::7], axis=0)) > 100
    embedded = np.asarray(PILImage.open(frame_shot).convert("RGB")).astype(int)
    assert abs(embedded.shape[0] - 120) <= 1  # Html.height (sub-pixel layout rounds)
    orange = np.abs(embedded - (255, 136, 0)).max(-1) < 8  # the embedded page's canvas drew
    assert orange.sum() == pytest.approx(100 * 40, rel=0.1)  # its 100×40 rectangle


def test_content_policy_blocks_network_even_from_raw_html(tmp_path):
    fragment = '<img id="ext" src="http://example.com/x.png">'
    path = write_report(tmp_path / "report.html", Report("r", sections=[
        Section("s", items=[Html(fragment, iframe=False)]),
    ]))
    with chromium_page() as page:
        page.goto(path.as_uri())
        page.wait_for_function("document.getElementById('ext').complete")
        errors, outside = list(page.console_errors), list(page.outside_requests)
    assert outside == []  # the browser never even asked: the policy refused it
    assert any("Content Security Policy" in e for e in errors)


# ---------------------------------------------------------------- the demo report's close-ups


def test_demo_report_closeups_one_synced_video_per_region_centred_on_the_joints(demo_run, tmp_path):
    """Each region's video has every method for every frame, its crop boxes hold the joint
    (projected here independently, with OpenCV) at their centre, and the reference's tile is
    the reference render cropped there."""
    import json

    import cv2

    from avatardyn_models.report.closeup import LABEL_BAR, REGIONS, TILE
    from dynahuman_tools.calib import read_cameras_json

    out = demo_run.out / "dynamize"
    manifest = json.loads((out / "dynamize.json").read_text())
    info = json.loads((out / "closeup" / "closeup.json").read_text())
    frames, methods = manifest["frames"], manifest["methods"]
    assert list(info["regions"]) == list(REGIONS) == ["left_elbow", "right_elbow", "torso", "left_knee", "right_knee"]
    assert info["methods"] == methods and methods[-1] == "reference" and info["frames"] == frames

    html = demo_run.report.read_text(encoding="utf-8")
    panel = html.split("<h2>Close-ups</h2>", 1)[1].split("</section>", 1)[0]
    uris = [a["src"] for tag, a in _Elements(panel).tags if tag == "video"]
    assert len(uris) == len(REGIONS)
    assert sum(tag == "img" for tag, _ in _Elements(panel).tags) == 1  # the wrinkle-band strip
    codec, pix_fmt, embedded = _decode(uris[0], tmp_path)
    assert (codec, pix_fmt) == ("h264", "yuv420p") and len(embedded) == len(frames)

    camera = read_cameras_json(out / "cameras.json")[info["camera"]]
    joints = np.load(out / "joints.npz")
    names = [str(n) for n in joints["names"]]
    k = len(frames) // 2
    row = list(joints["frames"]).index(frames[k])
    reference = cv2.cvtColor(cv2.imread(str(out / "renders" / "reference" / info["camera"] / f"{frames[k]:06d}.png")),
                             cv2.COLOR_BGR2RGB)
    subject = np.nonzero(reference.sum(2) > 30)[0]
    assert 0.14 < info["side"] / np.ptp(subject) < 0.25  # ≈ 20 % of the subject's height
    for region, markers in REGIONS.items():
        capture = cv2.VideoCapture(str(out / "closeup" / f"{region}.mp4"))
        assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == len(frames), region
        assert (capture.get(cv2.CAP_PROP_FRAME_WIDTH), capture.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (
            TILE * len(methods), TILE + LABEL_BAR)
        capture.set(cv2.CAP_PROP_POS_FRAMES, k)
        ok, frame = capture.read()
        assert ok, region
        world = joints["world"][row, [names.index(m) for m in markers]].astype(np.float64).mean(0)
        (u, v), = cv2.projectPoints(world[None], cv2.Rodrigues(camera.R)[0], camera.t, camera.K,
                                    camera.dist)[0][:, 0]
        x0, y0, side = info["regions"][region]["boxes"][k]
        assert x0 <= u < x0 + side and y0 <= v < y0 + side, region
        assert abs(u - (x0 + side / 2)) <= 1 or x0 in (0, camera.width - side), region
        assert abs(v - (y0 + side / 2)) <= 1 or y0 in (0, camera.height - side), region
        assert reference[int(round(v)), int(round(u))].sum() > 30, region  # the joint is on the body
        tile = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)[LABEL_BAR:, -TILE:].astype(int)
        expected = cv2.resize(reference[y0:y0 + side, x0:x0 + side], (TILE, TILE), interpolation=cv2.INTER_CUBIC)
        assert np.abs(tile - expected).mean() < 6.0, region

    band = np.asarray(PILImage.open(out / "closeup" / "wrinkle_band.png").convert("L")).astype(int)
    generated, gt = np.split(band, 2, axis=0)
    assert generated.shape == gt.shape and generated.shape[1] > generated.shape[0]
    assert gt.std() > 3  # the reference's folds show on the shared scale


def test_video_row_columns_fix_how_many_videos_share_a_line(tmp_path):
    path = tmp_path / "clip.mp4"
    write_video(path, _moving_square(), fps=FPS)
    row = [Video(path, "a"), Video(path, "b")]
    (stacked,) = [a for tag, a in _Elements(render_item(VideoRow(row, columns=1))).tags
                  if a.get("class") == "video-row"]
    assert stacked["style"] == "grid-template-columns: repeat(1, 1fr)"
    (fitted,) = [a for tag, a in _Elements(render_item(VideoRow(row))).tags if a.get("class") == "video-row"]
    assert "style" not in fitted  # the stylesheet's auto-fit
