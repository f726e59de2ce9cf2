"""Media readers: sRGB transfer, 8/16-bit images, EXR, RAW parameters, truncation, videos."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
import pytest

from dynahuman_tools.errors import IngestError
from dynahuman_tools.ingest import media
from dynahuman_tools.ingest.media import (
    RAW_LINEAR_PARAMS,
    check_complete,
    image_size,
    linear16_to_srgb8,
    linear_float_to_srgb8,
    linear_to_srgb,
    raw_to_linear16,
    read_image,
    srgb_to_linear,
)
from dynahuman_tools.ingest.video import VideoFile, read_video_frame, write_video

sys.path.insert(0, str(Path(__file__).parent))
from capture_fixtures import draw_index, read_index


def test_srgb_transfer_matches_the_standard():
    # IEC 61966-2-1 reference points: the linear segment, the knee and mid-grey.
    x = np.array([0.0, 0.001, 0.0031308, 0.18, 0.5, 1.0])
    expected = np.array([0.0, 0.01292, 0.04045, 0.461356, 0.735357, 1.0])
    np.testing.assert_allclose(linear_to_srgb(x), expected, atol=2e-5)
    y = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(y)), y, atol=1e-12)


def test_16bit_lut_equals_the_formula():
    v = np.arange(0, 65536, 7, dtype=np.uint16)
    expected = np.round(linear_to_srgb(v / 65535.0) * 255).astype(np.uint8)
    np.testing.assert_array_equal(linear16_to_srgb8(v), expected)
    assert linear16_to_srgb8(np.array([65535], np.uint16))[0] == 255


def test_png_8_and_16_bit_gray_and_alpha(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), rgb[:, :, ::-1])
    np.testing.assert_array_equal(read_image(tmp_path / "a.png"), rgb)
    rgba = np.concatenate([rgb[:, :, ::-1], np.full((5, 7, 1), 9, np.uint8)], axis=2)
    cv2.imwrite(str(tmp_path / "alpha.png"), rgba)
    np.testing.assert_array_equal(read_image(tmp_path / "alpha.png"), rgb)
    cv2.imwrite(str(tmp_path / "gray.png"), rgb[:, :, 0])
    np.testing.assert_array_equal(read_image(tmp_path / "gray.png"), np.repeat(rgb[:, :, :1], 3, axis=2))
    sixteen = (rgb.astype(np.uint16) * 257)[:, :, ::-1]  # 257·v is v scaled to 16 bits
    sixteen[0, 0] = (32896, 0, 65535)
    cv2.imwrite(str(tmp_path / "16.png"), sixteen)
    out = read_image(tmp_path / "16.png")
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out[1:], rgb[1:])
    assert tuple(out[0, 0]) == (255, 0, 128)
    assert image_size(tmp_path / "16.png") == (7, 5)


def _write_exr(path: Path, channels: dict[str, np.ndarray]) -> None:
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    # OpenEXR reads the buffer as C-contiguous: strided channel views must be copied.
    channels = {k: np.ascontiguousarray(v) for k, v in channels.items()}
    OpenEXR.File(header, channels).write(str(path))


def test_exr_linear_to_srgb_and_layers(tmp_path):
    lin = np.random.default_rng(1).uniform(0, 1.3, (6, 9, 3)).astype(np.float32)
    lin[0, 0] = (np.nan, -1.0, 0.5)
    _write_exr(tmp_path / "rgb.exr", {c: lin[:, :, i] for i, c in enumerate("RGB")})
    out = read_image(tmp_path / "rgb.exr")
    expected = np.round(linear_to_srgb(np.nan_to_num(lin, nan=0.0)) * 255).astype(np.uint8)
    np.testing.assert_array_equal(out, expected)
    assert tuple(out[0, 0]) == (0, 0, 188)  # NaN → 0, negative → 0, 0.5 linear → 188 sRGB
    half = lin.astype(np.float16)
    _write_exr(tmp_path / "layer.exr", {f"color.{c}": half[:, :, i] for i, c in enumerate("RGB")}
               | {"normal.X": half[:, :, 0]})
    np.testing.assert_array_equal(read_image(tmp_path / "layer.exr"), linear_float_to_srgb8(half))
    assert image_size(tmp_path / "layer.exr") == (9, 6)
    _write_exr(tmp_path / "depth.exr", {"Z": lin[:, :, 0]})
    with pytest.raises(IngestError, match=r"depth\.exr.*no colour channels.*Fix:"):
        read_image(tmp_path / "depth.exr")


class _FakeRaw:
    """Stands in for `rawpy.RawPy`: no RAW file can be made offline, so this checks the
    parameters we hand to LibRaw and the linear → sRGB conversion after it."""

    def __init__(self, rgb16: np.ndarray):
        self.rgb16, self.calls = rgb16, []

    def postprocess(self, **kw):
        self.calls.append(kw)
        return self.rgb16


def test_raw_linear_parameters_and_conversion():
    rgb16 = np.array([[[0, 32768, 65535], [100, 1000, 10000]]], np.uint16)
    raw = _FakeRaw(rgb16)
    out = raw_to_linear16(raw)
    assert raw.calls == [RAW_LINEAR_PARAMS]
    assert raw.calls[0]["gamma"] == (1, 1) and raw.calls[0]["no_auto_bright"] is True
    assert raw.calls[0]["output_bps"] == 16 and raw.calls[0]["adjust_maximum_thr"] == 0.0
    assert raw.calls[0]["use_camera_wb"] is True and raw.calls[0]["use_auto_wb"] is False
    srgb = linear16_to_srgb8(out)
    expected = np.round(linear_to_srgb(rgb16 / 65535.0) * 255).astype(np.uint8)
    np.testing.assert_array_equal(srgb, expected)
    raw_to_linear16(raw, white_balance=(2.0, 1.0, 1.5, 1.0))
    assert raw.calls[1]["use_camera_wb"] is False and raw.calls[1]["user_wb"] == [2.0, 1.0, 1.5, 1.0]


def test_raw_read_path_uses_the_linear_conversion(monkeypatch, tmp_path):
    import rawpy

    rgb16 = np.full((2, 3, 3), 13107, np.uint16)  # 0.2 linear
    fake = _FakeRaw(rgb16)

    class _Ctx:
        def __enter__(self):
            return fake

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(rawpy, "imread", lambda path: _Ctx())
    out = read_image(tmp_path / "frame.CR2")
    assert out.shape == (2, 3, 3) and np.all(out == round(float(linear_to_srgb(0.2)) * 255))


def test_unreadable_raw_names_the_file(tmp_path):
    p = tmp_path / "broken.dng"
    p.write_bytes(np.random.default_rng(0).bytes(4000))
    with pytest.raises(IngestError, match=r"broken\.dng.*RAW.*Fix:"):
        read_image(p)


def test_truncated_and_corrupt_images_are_named(tmp_path):
    rgb = np.random.default_rng(2).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    for ext in (".jpg", ".png"):
        good = tmp_path / f"good{ext}"
        cv2.imwrite(str(good), rgb)
        check_complete(good)
        cut = tmp_path / f"cut{ext}"
        cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
        with pytest.raises(IngestError, match=rf"cut\{ext}.*truncated.*Fix: re-export"):
            check_complete(cut)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image at all")
    with pytest.raises(IngestError, match=r"junk\.png.*cannot read the image header"):
        image_size(junk)
    with pytest.raises(IngestError, match=r"junk\.png.*cannot decode"):
        read_image(junk)
    with pytest.raises(IngestError, match=r"unsupported image type '\.gif'"):
        read_image(tmp_path / "x.gif")


def _index_frames(n: int) -> np.ndarray:
    return np.stack([draw_index(i) for i in range(n)])


@pytest.mark.parametrize(
    "codec, options, ext",
    [("ffv1", {}, ".mkv"), ("libx264", {"g": "7", "bf": "3"}, ".mp4"), ("mpeg4", {"g": "5"}, ".mp4")],
)
def test_video_frame_accurate_sequential_and_random(tmp_path, codec, options, ext):
    frames = _index_frames(40)
    path = tmp_path / f"cam{ext}"
    write_video(path, frames, fps=25, codec=codec, options=options)
    with VideoFile(path) as v:
        assert (v.frame_count, v.width, v.height, float(v.fps)) == (40, 64, 48, 25.0)
        seq = list(v.frames())
        assert [i for i, _ in seq] == list(range(40))
        assert [read_index(img) for _, img in seq] == list(range(40))
        # Random access lands on the exact frame, across GOP boundaries and B-frames.
        for i in (17, 3, 39, 0, 21, 20, 6):
            assert read_index(v.frame(i)) == i
        sub = list(v.frames(13, 19))
        assert [i for i, _ in sub] == list(range(13, 19))
        assert [read_index(img) for _, img in sub] == list(range(13, 19))
        if codec == "ffv1":  # lossless: the pixels themselves survive
            np.testing.assert_array_equal(seq[11][1], frames[11])
            np.testing.assert_array_equal(v.frame(29), frames[29])
        with pytest.raises(IngestError, match="outside the video's 40 frames"):
            v.frame(40)
    assert read_index(read_video_frame(path, 33)) == 33


def test_truncated_video_is_named(tmp_path):
    path = tmp_path / "cam.mp4"
    write_video(path, _index_frames(30), codec="libx264")
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(IngestError, match=r"cut\.mp4.*Fix: re-copy the video"), VideoFile(cut) as v:
        list(v.frames())
    with pytest.raises(IngestError, match=r"nothing\.mp4.*not found"):
        VideoFile(tmp_path / "nothing.mp4")


def test_media_module_lists_every_extension_once():
    assert len(set(media.IMAGE_EXTS)) == len(media.IMAGE_EXTS)


def test_jpeg_reads_as_rgb_like_a_bgr_decode(tmp_path):
    rgb = np.random.default_rng(3).integers(0, 256, (16, 24, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "a.jpg"), rgb[:, :, ::-1])
    np.testing.assert_array_equal(read_image(tmp_path / "a.jpg"), cv2.imread(str(tmp_path / "a.jpg"))[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "g.jpg"), rgb[:, :, 0])
    gray = read_image(tmp_path / "g.jpg")
    assert gray.shape == (16, 24, 3) and (gray[:, :, 0] == gray[:, :, 2]).all()
