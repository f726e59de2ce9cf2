"""Sliced Wasserstein distance on Laplacian-pyramid patches (`avatardyn_models.metrics.swd`).

A direct loop implementation (scipy pyramid, one patch and one direction at a time, W1 from
the CDFs) checks the vectorised one; the rest checks that the distance grows with what it
should see (colour shift, blur, wrong time order) and not with what it should not.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scipy.ndimage

from avatardyn_models.metrics.swd import laplacian_pyramid, swd, video_swd, wasserstein_1d

# SWD × 10³ of two samples of one distribution — the same 8 images of 64² in another order,
# so other patches — is 53 (1024 descriptors per level); identical sets score exactly 0.
NOISE_FLOOR = 60.0


def texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """[3, h, w] float32 in [0, 1] with structure at several scales."""
    layers = [cv2.resize(rng.random((h // s + 1, w // s + 1, 3), dtype=np.float32), (w, h),
                         interpolation=cv2.INTER_CUBIC) for s in (16, 4, 1)]
    image = 0.5 * layers[0] + 0.3 * layers[1] + 0.2 * layers[2]
    return np.clip(image, 0, 1).transpose(2, 0, 1)


def image_set(seed: int, n: int = 8, size: int = 64) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([texture(rng, size, size) for _ in range(n)])


def moving_video(start: int, frames: int = 16, size: int = 64) -> np.ndarray:
    """[T, 3, size, size]: a window sliding 1 px per frame over one fixed texture."""
    big = texture(np.random.default_rng(7), size + 64, size + 64)
    return np.stack([big[:, 8:8 + size, start + t:start + t + size] for t in range(frames)])


# ---- direct implementation -----------------------------------------------------------

_KERNEL = np.outer([1, 4, 6, 4, 1], [1, 4, 6, 4, 1]) / 256.0


def naive_pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    """[C, H, W] → Laplacian levels (scipy 'mirror' borders, zero-insert upsampling)."""
    out = [image.astype(np.float64)]
    for _ in range(levels - 1):
        fine = out[-1]
        coarse = np.stack([scipy.ndimage.convolve(c, _KERNEL, mode="mirror")[::2, ::2] for c in fine])
        up = np.zeros_like(fine)
        up[:, ::2, ::2] = coarse
        out[-1] = fine - np.stack([scipy.ndimage.convolve(c, 4 * _KERNEL, mode="mirror") for c in up])
        out.append(coarse)
    return out


def naive_w1(a: np.ndarray, b: np.ndarray) -> float:
    """1-Wasserstein distance of two 1D samples as ∫ |F_a(x) − F_b(x)| dx."""
    xs = np.sort(np.concatenate([a, b]))
    fa = np.searchsorted(np.sort(a), xs[:-1], side="right") / len(a)
    fb = np.searchsorted(np.sort(b), xs[:-1], side="right") / len(b)
    return float((np.abs(fa - fb) * np.diff(xs)).sum())


def naive_swd(real, fake, span, levels, patch, per_level, directions, repeats, seed) -> list[float]:
    pyr = [[naive_pyramid(im, levels) for im in video] for video in (real, fake)]
    counts = [len(real) - span + 1, len(fake) - span + 1]
    r, out = patch // 2, []
    for level in range(levels):
        h, w = pyr[0][0][level].shape[1:]
        rng = np.random.default_rng([seed, level, 0])
        ys = rng.integers(r, h - r, (max(counts), per_level))
        xs = rng.integers(r, w - r, (max(counts), per_level))
        sets = []
        for frames, count in zip(pyr, counts):
            desc = []
            for k in range(count):
                for j in range(per_level):
                    y, x = ys[k, j] - r, xs[k, j] - r
                    p = [frames[k + dt][level][:, y:y + patch, x:x + patch] for dt in range(span)]
                    desc.append(np.concatenate([p[0]] + [p[i] - p[i - 1] for i in range(1, span)]))
            sets.append(np.stack(desc))  # [K, ch, p, p]
        mean = sets[0].mean((0, 2, 3), keepdims=True)
        std = np.maximum(sets[0].std((0, 2, 3), keepdims=True), 1 / 255)
        a, b = [((s - mean) / std).reshape(len(s), -1) for s in sets]
        total = 0.0
        for k in range(repeats):
            dirs = np.random.default_rng([seed, level, 1 + k]).standard_normal((a.shape[1], directions))
            for d in range(directions):
                u = dirs[:, d] / np.linalg.norm(dirs[:, d])
                total += naive_w1(a @ u, b @ u)
        out.append(1e3 * total / (repeats * directions))
    return out


@pytest.mark.parametrize("sizes", [(3, 3), (3, 2)])
def test_swd_matches_a_direct_implementation(sizes):
    real, fake = image_set(1, sizes[0], 32), image_set(2, sizes[1], 32)
    args = dict(patch=7, per_level=5, directions=6, repeats=2, seed=3)
    result = swd(real, fake, **args)
    assert result.sizes == [(32, 32), (16, 16)]
    assert result.levels == pytest.approx(naive_swd(real, fake, 1, 2, **args), rel=1e-4)
    assert result.mean == pytest.approx(np.mean(result.levels))


def test_video_swd_matches_a_direct_implementation():
    real, fake = moving_video(0, 5, 32), moving_video(9, 4, 32)[::-1]
    args = dict(patch=5, per_level=4, directions=5, repeats=2, seed=1)
    result = video_swd(real, fake, frames=3, **args)
    assert result.levels == pytest.approx(naive_swd(real, fake, 3, 2, **args), rel=1e-4)


def test_pyramid_matches_scipy_and_w1_of_unequal_sets():
    image = image_set(4, 1, 32)[0]
    ours = laplacian_pyramid(image.transpose(1, 2, 0)[None], min_size=8)
    for a, b in zip(ours, naive_pyramid(image, 3)):
        np.testing.assert_allclose(a[0].transpose(2, 0, 1), b, atol=1e-5)
    rng = np.random.default_rng(0)
    a, b = np.sort(rng.normal(size=(2, 7))), np.sort(rng.normal(size=(2, 4)) + 0.5)
    assert wasserstein_1d(a, b) == pytest.approx([naive_w1(a[i], b[i]) for i in range(2)])


def test_swd_zero_for_identical_sets_and_grows_with_shift_and_blur():
    real = image_set(10)
    assert swd(real, real).mean == 0.0 and swd(real, real).levels == [0.0] * 3
    shuffled = swd(real, real[::-1])  # same images, other patches: the sampling noise
    assert 0 < shuffled.mean < NOISE_FLOOR
    shifts = [swd(real, np.clip(real + s, 0, 1)).mean for s in (0.04, 0.08, 0.16)]
    assert NOISE_FLOOR < shifts[0] < shifts[1] < shifts[2]
    blurs = [swd(real, np.stack([cv2.GaussianBlur(im.transpose(1, 2, 0), (0, 0), s).transpose(2, 0, 1)
                                 for im in real])) for s in (0.7, 1.5)]
    assert NOISE_FLOOR < blurs[0].mean < blurs[1].mean
    assert blurs[0].levels[0] > 10 * blurs[0].levels[-1]  # blur is seen in the fine levels
    again = swd(real, np.clip(real + 0.08, 0, 1))
    assert again.mean == shifts[1]  # seeded: the same numbers every call
    assert swd(real, np.clip(real + 0.08, 0, 1), seed=1).mean != shifts[1]


def test_video_swd_sees_wrong_time_order_that_frame_swd_cannot():
    real, other = moving_video(0), moving_video(20)  # the same motion over other texture
    order = np.random.default_rng(0).permutation(len(other))
    shuffled, frozen = other[order], np.repeat(other[:1], len(other), 0)
    frame = {name: swd(real, v).mean for name, v in (("other", other), ("shuffled", shuffled))}
    video = {name: video_swd(real, v).mean
             for name, v in (("other", other), ("shuffled", shuffled), ("frozen", frozen))}
    assert video_swd(real, real).mean == 0.0
    assert abs(frame["shuffled"] - frame["other"]) < NOISE_FLOOR  # same frames: no change
    assert video["shuffled"] > 5 * video["other"] and video["frozen"] > 2 * video["other"]


def test_bad_shapes_are_refused():
    real = image_set(0, 2, 32)
    with pytest.raises(ValueError, match=r"\[N, 3, H, W\]"):
        swd(real[:, :2], real[:, :2])
    with pytest.raises(ValueError, match="differ in size"):
        swd(real, real[..., :24])
    with pytest.raises(ValueError, match="at least 16"):
        swd(real[..., :12, :12], real[..., :12, :12])
    with pytest.raises(ValueError, match="at least that long"):
        video_swd(real, real, frames=3)
