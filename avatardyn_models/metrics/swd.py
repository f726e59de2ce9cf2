"""Sliced Wasserstein distance (SWD) on Laplacian-pyramid patches: a distribution distance
between sets of frames (`swd`) and between videos (`video_swd`, ST-SWD) that needs no
network weights. Lower is better; identical inputs score exactly 0.

Frames, after Karras et al. 2018 ("Progressive Growing of GANs", §5 and appendix D, and
their `metrics/sliced_wasserstein.py`):

- Laplacian pyramid of each image (cv2.pyrDown/pyrUp: 5×5 binomial filter, [1 4 6 4 1]/16
  per axis, reflected borders; upsampling zero-inserts and filters with 4× the kernel),
  from full resolution down to the last level whose sides
  are ≥ `min_size` = 16 px (256² → 256, 128, 64, 32, 16: five levels; a 512² crop has six).
  The coarsest level is the Gaussian (colour and shape), the others are band-pass detail.
- Per level, `per_level` = 128 descriptors per image: `patch`×`patch`×3 (7×7×3) neighbourhoods
  at random positions where the patch fits.
- Normalisation: each channel of a level's descriptors is centred and scaled by the mean and
  std of the *reference* (`real`) set's descriptors (std floored at `STD_FLOOR`, one 8-bit
  step), and the same affine map is applied to the other set. Karras normalises each set by
  its own statistics, which removes what this metric is for here: a colour shift (the mean
  of the coarse level) and a loss of detail contrast (the std of the band-pass levels, e.g.
  blurred wrinkles). One scale per reference also keeps every method compared with it in
  one unit.
- SWD: `repeats` × `directions` random unit directions (Karras: 4 × 128); per direction the
  1-Wasserstein distance between the two sets' projections — the mean |difference| of the
  sorted projections for sets of equal size, the exact ∫₀¹ |F⁻¹(u) − G⁻¹(u)| du of the
  empirical quantile functions otherwise — averaged over directions and repeats and
  multiplied by 10³ as in the paper. `SWDResult.mean` is the mean over levels.

Videos (ST-SWD): the same on space-time descriptors. A descriptor is taken in a window of
`frames` (T_p = 3) consecutive frames at one position of one pyramid level: the patch in
the window's first frame and the patch's change to each next frame (T_p − 1 temporal
differences), 3·T_p channels, each normalised by the reference's statistics as above — so
appearance and motion weigh alike. Every window start t = 0 … T − T_p gives `per_level`
descriptors. Frames that are each right but wrongly ordered (shuffled), frozen (zero
change) or jittering (too much change) move the difference channels' distribution, which
the frame SWD of the same frames cannot see.

Randomness is seeded and documented so results are reproducible: at level l the positions
come from `numpy.random.default_rng([seed, l, 0])` — `integers(r, h − r, (K, P))` for the
rows, then the same for the columns (r = patch // 2, K = the larger of the two sets' image
or window counts, P = per_level), and image (window) i of *both* sets uses row i, so
identical inputs give identical descriptors; the directions of repeat k come from
`default_rng([seed, l, 1 + k]).standard_normal((d, directions))`, columns normalised.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

STD_FLOOR = 1.0 / 255.0
SCALE = 1e3
PATCH, PER_LEVEL, DIRECTIONS, REPEATS, MIN_SIZE = 7, 128, 128, 4, 16  # Karras et al.'s values

Frames = torch.Tensor | np.ndarray


@dataclass(frozen=True)
class SWDResult:
    """SWD × 10³ per pyramid level (finest first), the levels' (H, W), and their mean."""

    levels: list[float]
    sizes: list[tuple[int, int]]
    mean: float


def pyramid_sizes(size: tuple[int, int], min_size: int = MIN_SIZE) -> list[tuple[int, int]]:
    """(H, W) of each pyramid level, full resolution first: halved (rounding up) while both
    sides stay ≥ min_size."""
    if min(size) < min_size:
        raise ValueError(f"SWD needs images of at least {min_size}² px, got {tuple(size)}")
    sizes = [tuple(size)]
    while min((s + 1) // 2 for s in sizes[-1]) >= min_size:
        sizes.append(tuple((s + 1) // 2 for s in sizes[-1]))
    return sizes


def laplacian_pyramid(images: np.ndarray, min_size: int = MIN_SIZE) -> list[np.ndarray]:
    """[N, H, W, C] float32 → levels [N, h, w, C] of `pyramid_sizes`; every level but the
    last is band-pass (the image minus the upsampled next level)."""
    levels = [np.ascontiguousarray(images, dtype=np.float32)]
    for h, w in pyramid_sizes(images.shape[1:3], min_size)[1:]:
        fine = levels[-1]
        coarse = np.stack([cv2.pyrDown(im) for im in fine]).reshape(len(fine), h, w, -1)
        up = [cv2.pyrUp(im, dstsize=(fine.shape[2], fine.shape[1])) for im in coarse]
        levels[-1] = fine - np.stack(up).reshape(fine.shape)
        levels.append(coarse)
    return levels


def _positions(seed: int, level: int, count: int, per_level: int, size: tuple[int, int],
               patch: int) -> tuple[np.ndarray, np.ndarray]:
    """[count, per_level] top-left rows and columns of the level's patches (module docstring)."""
    r = patch // 2
    rng = np.random.default_rng([seed, level, 0])
    ys = rng.integers(r, size[0] - r, (count, per_level))
    xs = rng.integers(r, size[1] - r, (count, per_level))
    return ys - r, xs - r


def _descriptors(frames: np.ndarray, count: int, ys: np.ndarray, xs: np.ndarray, patch: int,
                 span: int) -> np.ndarray:
    """[count·P, span·C, p, p] descriptors of windows k < count of `span` frames at
    (ys[k, j], xs[k, j]): the patch in frame k, then its change to each next frame (span 1:
    the patch)."""
    windows = np.lib.stride_tricks.sliding_window_view(frames, (patch, patch), axis=(1, 2))
    t = np.repeat(np.arange(count), ys.shape[1])  # [K·P]
    y, x = ys[:count].reshape(-1), xs[:count].reshape(-1)
    parts = [windows[t, y, x]]  # [K·P, C, p, p] each
    parts += [windows[t + dt, y, x] - windows[t + dt - 1, y, x] for dt in range(1, span)]
    return np.concatenate(parts, 1) if span > 1 else parts[0]


def _normalise(real: np.ndarray, fake: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[K, ch, p, p] × 2 → [K, ch·p²] × 2, both mapped by the real set's per-channel mean/std."""
    mean = real.mean((0, 2, 3))
    std = np.maximum(real.std((0, 2, 3)), STD_FLOOR)
    scale, shift = (1 / std)[:, None, None], (mean / std)[:, None, None]
    return tuple((d * scale - shift).reshape(len(d), -1) for d in (real, fake))


def wasserstein_1d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[D, n] and [D, m] sorted rows → [D] 1-Wasserstein distances of the empirical
    distributions: ∫₀¹ |A⁻¹(u) − B⁻¹(u)| du over the intervals where both quantile
    functions are constant (for n = m, the mean |a − b|)."""
    n, m = a.shape[1], b.shape[1]
    if n == m:
        return np.abs(a - b).mean(1, dtype=np.float64)
    edges = np.unique(np.concatenate([np.arange(n + 1) / n, np.arange(m + 1) / m]))
    mid, width = (edges[1:] + edges[:-1]) / 2, np.diff(edges)
    ia = np.minimum((mid * n).astype(np.int64), n - 1)
    ib = np.minimum((mid * m).astype(np.int64), m - 1)
    return (np.abs(a[:, ia] - b[:, ib]) * width).sum(1)


def sliced_wasserstein(a: np.ndarray, b: np.ndarray, directions: int, repeats: int, seed: int,
                       level: int) -> float:
    """Mean over random unit directions of the 1-Wasserstein distance between the
    projections of descriptor sets [n, d] and [m, d] (module docstring)."""
    total = 0.0
    for k in range(repeats):
        dirs = np.random.default_rng([seed, level, 1 + k]).standard_normal((a.shape[1], directions))
        dirs = (dirs / np.linalg.norm(dirs, axis=0, keepdims=True)).astype(np.float32)
        pa, pb = dirs.T @ a.T, dirs.T @ b.T  # [D, n]: rows contiguous, so sorting them is fast
        pa.sort(axis=1)
        pb.sort(axis=1)
        total += float(wasserstein_1d(pa, pb).mean())
    return total / repeats


def _channels_last(frames: Frames, name: str) -> np.ndarray:
    x = frames.detach().cpu().numpy() if isinstance(frames, torch.Tensor) else np.asarray(frames)
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"{name} must be [N, 3, H, W], got shape {x.shape}")
    return np.ascontiguousarray(np.moveaxis(x, 1, 3), dtype=np.float32)


def _distance(real: Frames, fake: Frames, span: int, *, patch: int, per_level: int,
              directions: int, repeats: int, seed: int, min_size: int) -> SWDResult:
    """SWD over windows of `span` consecutive frames (span 1: single images)."""
    real, fake = _channels_last(real, "real"), _channels_last(fake, "fake")
    if real.shape[1:] != fake.shape[1:]:
        raise ValueError(f"real and fake frames differ in size: {real.shape[1:3]} vs {fake.shape[1:3]}")
    counts = [len(v) - span + 1 for v in (real, fake)]
    levels, sizes = [], []
    pyramids = zip(laplacian_pyramid(real, min_size), laplacian_pyramid(fake, min_size))
    for level, pair in enumerate(pyramids):
        ys, xs = _positions(seed, level, max(counts), per_level, pair[0].shape[1:3], patch)
        a, b = _normalise(*(_descriptors(v, k, ys, xs, patch, span) for v, k in zip(pair, counts)))
        levels.append(SCALE * sliced_wasserstein(a, b, directions, repeats, seed, level))
        sizes.append(pair[0].shape[1:3])
    return SWDResult(levels, sizes, float(np.mean(levels)))


def swd(real: Frames, fake: Frames, *, patch: int = PATCH, per_level: int = PER_LEVEL,
        directions: int = DIRECTIONS, repeats: int = REPEATS, seed: int = 0,
        min_size: int = MIN_SIZE) -> SWDResult:
    """SWD × 10³ between image sets real [N, 3, H, W] and fake [M, 3, H, W] (float in
    [0, 1], tensor or array; N, M ≥ 1; H, W ≥ min_size), per pyramid level and averaged
    (module docstring)."""
    return _distance(real, fake, 1, patch=patch, per_level=per_level, directions=directions,
                     repeats=repeats, seed=seed, min_size=min_size)


def video_swd(real: Frames, fake: Frames, *, frames: int = 3, patch: int = PATCH,
              per_level: int = PER_LEVEL, directions: int = DIRECTIONS, repeats: int = REPEATS,
              seed: int = 0, min_size: int = MIN_SIZE) -> SWDResult:
    """Spatio-temporal SWD × 10³ between videos real [T, 3, H, W] and fake [T', 3, H, W]
    (float in [0, 1]; T, T' ≥ frames ≥ 2) on windows of `frames` consecutive frames (module
    docstring)."""
    if frames < 2 or min(len(real), len(fake)) < frames:
        raise ValueError(f"video_swd needs windows of ≥ 2 frames and videos at least that long; "
                         f"got frames={frames}, T={len(real)}, T'={len(fake)}")
    return _distance(real, fake, frames, patch=patch, per_level=per_level, directions=directions,
                     repeats=repeats, seed=seed, min_size=min_size)
