"""`TextureVideo` and the texture folder files: round trip, windows, refusals, prefetching."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from dynahuman_tools.errors import DynaError
from dynahuman_tools.texture.exr import write_exr
from dynahuman_tools.texture.video import (
    TextureIndex,
    TextureVideo,
    read_texture_index,
    read_valid_mask,
    write_texture_index,
    write_valid_mask,
)

R = 16
TOPOLOGY = "toy-100-0123abcd"
FRAMES = [3, 4, 5, 7, 8]


def frame_layers(frame: int):
    rng = np.random.default_rng(frame)
    color = rng.uniform(0, 1, (R, R, 3)).astype(np.float32)
    normal = rng.normal(size=(R, R, 3)).astype(np.float32)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    weight = rng.uniform(0, 5, (R, R, 1)).astype(np.float32)
    return color, normal, weight


@pytest.fixture
def folder(tmp_path):
    out = tmp_path / "textures"
    for f in FRAMES:
        color, normal, weight = frame_layers(f)
        write_exr(out / f"{f:06d}.exr", {"color": color, "normal": normal, "weight": (weight, "Y")})
    write_exr(out / "identity.exr", {"color": frame_layers(3)[0], "normal": frame_layers(3)[1],
                                     "weight": (frame_layers(3)[2], "Y")})
    valid = np.zeros((R, R), bool)
    valid[2:-2, 3:-3] = True
    write_valid_mask(out, valid)
    write_texture_index(out, TextureIndex(resolution=R, body_model="toy", topology_id=TOPOLOGY,
                                          frames=FRAMES))
    return out


def test_round_trip_values_and_layers(folder):
    video = TextureVideo(folder, body=SimpleNamespace(topology_id=TOPOLOGY, name="toy"), resolution=R)
    assert len(video) == 5 and video.frames == FRAMES and video.channels == 6
    for k, f in enumerate(FRAMES):
        color, normal, _ = frame_layers(f)
        expected = np.concatenate([color, normal], -1).transpose(2, 0, 1)
        np.testing.assert_allclose(video[k].numpy(), expected, atol=2e-3)  # half floats
    np.testing.assert_array_equal(video[-1].numpy(), video[4].numpy())
    np.testing.assert_array_equal(video.frame(7).numpy(), video[3].numpy())
    np.testing.assert_array_equal(video.identity().numpy(), video[0].numpy())
    assert video.valid().dtype == torch.bool and int(video.valid().sum()) == 12 * 10
    weights = TextureVideo(folder, layers=("weight", "color"))
    assert weights.channels == 4
    np.testing.assert_allclose(weights[0][0].numpy(), frame_layers(3)[2][..., 0], rtol=1e-3)


def test_window_shapes_and_bounds(folder):
    video = TextureVideo(folder)
    window = video.window(1, 3)
    assert window.shape == (3, 6, R, R) and window.dtype == torch.float32
    np.testing.assert_array_equal(window[0].numpy(), video[1].numpy())
    assert video.window(0, 5).shape == (5, 6, R, R)
    with pytest.raises(IndexError):
        video.window(3, 3)
    with pytest.raises(IndexError):
        video[5]


def test_prefetching_returns_the_same_frames(folder):
    plain = TextureVideo(folder)
    with TextureVideo(folder, prefetch=3) as fetched:
        for start in range(0, 4):
            np.testing.assert_array_equal(fetched.window(start, 2).numpy(), plain.window(start, 2).numpy())
        np.testing.assert_array_equal(fetched[0].numpy(), plain[0].numpy())


def test_wrong_topology_or_resolution_is_refused(folder):
    with pytest.raises(DynaError, match=r"index\.json.*topology 'toy-100-0123abcd'.*'anny-13718-x'"):
        TextureVideo(folder, body=SimpleNamespace(topology_id="anny-13718-x", name="anny"))
    with pytest.raises(DynaError, match=r"16², expected 256²"):
        TextureVideo(folder, resolution=256)
    with pytest.raises(DynaError, match=r"no layer\(s\) \['albedo'\]"):
        TextureVideo(folder, layers=("albedo",))


def test_missing_frame_is_named(folder):
    (folder / "000005.exr").unlink()
    with pytest.raises(DynaError, match=r"000005\.exr"):
        TextureVideo(folder)


def test_frame_deleted_after_opening_is_named(folder):
    video = TextureVideo(folder)
    (folder / "000008.exr").unlink()
    with pytest.raises(DynaError, match=r"000008\.exr"):
        video[4]


def test_index_and_mask_round_trip_and_errors(folder, tmp_path):
    index = read_texture_index(folder)
    assert index.resolution == R and index.topology_id == TOPOLOGY and index.frames == FRAMES
    assert index.layers == {"color": ["R", "G", "B"], "normal": ["X", "Y", "Z"], "weight": ["Y"]}
    assert read_valid_mask(folder).sum() == 120
    with pytest.raises(DynaError, match=r"index\.json.*embed-textures"):
        read_texture_index(tmp_path)
    (tmp_path / "index.json").write_text("{not json")
    with pytest.raises(DynaError, match="not a valid texture index"):
        read_texture_index(tmp_path)


def test_synthetic_gt_index_is_readable(tmp_path):
    """The synth GT folder's index.json (extra keys, same core) reads as a TextureIndex."""
    import json

    (tmp_path / "index.json").write_text(json.dumps({
        "resolution": 8, "body_model": "anny", "topology_id": "t", "frames": [0],
        "layers": {"color": list("RGB"), "normal": list("XYZ"), "albedo": list("RGB")},
        "color_space": "srgb", "compression": "zip", "dtype": "float16", "extra": 1}))
    index = read_texture_index(tmp_path)
    assert index.layers["albedo"] == ["R", "G", "B"] and index.frames == [0]
