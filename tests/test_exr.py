"""EXR texture files: value round trip, layer/channel names, compression, attributes,
errors naming the file, and atomic writes."""

from __future__ import annotations

import numpy as np
import OpenEXR
import pytest

from dynahuman_tools.errors import DynaError
from dynahuman_tools.texture import exr
from dynahuman_tools.texture.exr import exr_layers, read_exr, read_exr_attributes, write_exr


def smooth_texture(h: int = 64, w: int = 96) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    return np.stack([0.5 + 0.5 * np.sin(6 * x), y, 0.5 + 0.4 * np.cos(5 * x * y)], -1)


def random_normals(h: int = 64, w: int = 96) -> np.ndarray:
    n = np.random.default_rng(0).normal(size=(h, w, 3))
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def test_round_trip_half_and_float(tmp_path):
    color, normal = smooth_texture(), random_normals()
    write_exr(tmp_path / "a.exr", {"color": color, "normal": normal})
    back = read_exr(tmp_path / "a.exr")
    assert set(back) == {"color", "normal"}
    for name, ref in (("color", color), ("normal", normal)):
        assert back[name].dtype == np.float32 and back[name].shape == ref.shape
        # float16 keeps 11 significant bits: relative error ≤ 2⁻¹¹.
        np.testing.assert_allclose(back[name], ref, rtol=2**-11, atol=2**-24)
        assert np.abs(back[name] - ref).max() > 0  # really stored as half
    write_exr(tmp_path / "f.exr", {"normal": normal}, half=False)
    np.testing.assert_array_equal(read_exr(tmp_path / "f.exr")["normal"], normal.astype(np.float32))


def test_layer_and_channel_names(tmp_path):
    path = tmp_path / "t.exr"
    mask = np.ones((8, 8, 1))
    write_exr(path, {"color": smooth_texture(8, 8), "normal": random_normals(8, 8),
                     "valid": (mask, "Y"), "uvw": (random_normals(8, 8), ["u", "v", "w"])})
    names = sorted(ch.name for ch in OpenEXR.File(str(path), header_only=True).header()["channels"])
    assert names == ["color.B", "color.G", "color.R", "normal.X", "normal.Y", "normal.Z",
                     "uvw.u", "uvw.v", "uvw.w", "valid.Y"]
    assert exr_layers(path) == {"color": ("R", "G", "B"), "normal": ("X", "Y", "Z"),
                                "valid": ("Y",), "uvw": ("u", "v", "w")}
    only = read_exr(path, ["normal"])
    assert list(only) == ["normal"]
    np.testing.assert_allclose(only["normal"], random_normals(8, 8), rtol=2**-11, atol=2**-24)


def test_channel_order_is_kept(tmp_path):
    bgr = smooth_texture(8, 8)
    write_exr(tmp_path / "bgr.exr", {"image": (bgr, "BGR")})
    assert exr_layers(tmp_path / "bgr.exr") == {"image": ("B", "G", "R")}
    np.testing.assert_allclose(read_exr(tmp_path / "bgr.exr")["image"], bgr, rtol=2**-11)


def test_foreign_plain_rgb_file(tmp_path):
    rgb = smooth_texture(8, 8).astype(np.float32)
    path = tmp_path / "plain.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {c: rgb[..., k].copy() for k, c in enumerate("RGB")}).write(str(path))
    assert exr_layers(path) == {"": ("R", "G", "B")}
    np.testing.assert_array_equal(read_exr(path)[""], rgb)


def test_compression_choices(tmp_path):
    color = smooth_texture(128, 128)
    sizes, errors = {}, {}
    for comp in ("none", "zip", "dwab"):
        path = tmp_path / f"{comp}.exr"
        write_exr(path, {"color": color}, compression=comp)
        header = OpenEXR.File(str(path), header_only=True).header()
        assert header["compression"] == exr.COMPRESSIONS[comp]
        sizes[comp] = path.stat().st_size
        errors[comp] = np.abs(read_exr(path)["color"] - color).max()
    half = color.astype(np.float16).astype(np.float32)
    # ZIP and none are lossless on top of the half rounding.
    np.testing.assert_array_equal(read_exr(tmp_path / "zip.exr")["color"], half)
    assert errors["zip"] == errors["none"] <= 2**-11
    # DWAB is lossy but small on a smooth [0,1] texture (measured: ~4e-3).
    assert 2**-11 < errors["dwab"] < 0.02
    assert sizes["zip"] < sizes["none"] and sizes["dwab"] < sizes["none"]
    with pytest.raises(ValueError, match="compression 'lzma'"):
        write_exr(tmp_path / "x.exr", {"color": color}, compression="lzma")


def test_attributes_round_trip(tmp_path):
    path = tmp_path / "a.exr"
    attrs = {"colorSpace": "linear-srgb", "frame": "000012", "topology": "anny-13718-abcd"}
    write_exr(path, {"color": smooth_texture(4, 4)}, attributes=attrs)
    assert read_exr_attributes(path) == attrs
    with pytest.raises(ValueError, match="'compression' is reserved"):
        write_exr(path, {"color": smooth_texture(4, 4)}, attributes={"compression": "zip"})


def test_invalid_layers_are_refused(tmp_path):
    path = tmp_path / "bad.exr"
    with pytest.raises(ValueError, match="layer 'color' has shape"):
        write_exr(path, {"color": np.zeros((4, 4, 4))})
    with pytest.raises(ValueError, match="layer 'depth' needs channel names"):
        write_exr(path, {"depth": np.zeros((4, 4, 1))})
    with pytest.raises(ValueError, match="beyond"):
        write_exr(path, {"color": np.full((4, 4, 3), 1e6)})
    with pytest.raises(ValueError, match="other layers are"):
        write_exr(path, {"color": np.zeros((4, 4, 3)), "normal": np.zeros((4, 5, 3))})
    assert not list(tmp_path.iterdir())


def test_missing_corrupt_and_truncated_files_name_the_file(tmp_path):
    missing = tmp_path / "nope.exr"
    with pytest.raises(DynaError, match="nope.exr: EXR file not found"):
        read_exr(missing)
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"definitely not an exr")
    with pytest.raises(DynaError, match="junk.exr: not a readable EXR"):
        read_exr(junk)
    good = tmp_path / "good.exr"
    write_exr(good, {"color": smooth_texture()})
    cut = tmp_path / "cut.exr"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DynaError, match="cut.exr"):
        read_exr(cut)
    with pytest.raises(DynaError, match=r"good.exr: EXR has no layer\(s\) \['normal'\]"):
        read_exr(good, ["normal"])


def test_failed_write_leaves_no_file_and_no_temp(tmp_path, monkeypatch):
    path = tmp_path / "tex" / "000001.exr"
    write_exr(path, {"color": np.zeros((4, 4, 3))})
    before = path.read_bytes()

    def crash_midway(tmp, header, channels):
        tmp.write_bytes(b"v/1\x01half-written")
        raise OSError("disk full")

    monkeypatch.setattr(exr, "_encode", crash_midway)
    with pytest.raises(OSError, match="disk full"):
        write_exr(path, {"color": np.ones((4, 4, 3))})
    with pytest.raises(OSError):
        write_exr(tmp_path / "tex" / "000002.exr", {"color": np.ones((4, 4, 3))})
    assert sorted(p.name for p in path.parent.iterdir()) == ["000001.exr"]
    assert path.read_bytes() == before
