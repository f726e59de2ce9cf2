"""Fold-scale texture dynamics of a finished demo: the generated texture video vs the reference.

The demo's "texture dynamics" column is the temporal std of the whole residual, which at
our resolutions is dominated by low-frequency shading (the body turning under fixed
lights). This script isolates the wrinkles: on garment texels (the GT wrinkle height field
is non-zero there in some frame), the residual of each texture video to its own temporal
mean is band-passed at the fold scale (`metrics.wrinkles.wrinkle_energy`, default band)
and high-passed below 4 texels (`high_frequency_energy`), for `dynamize/textures` (ours)
and the held-out capture's GT textures (reference). The static methods have no temporal
residual, so they score 0 by construction. Prints the energies and ours/reference ratios;
issue 17's target is a wrinkle ratio ≥ 0.6.

The second table is the DTG's training data: the training subject's *embedded* textures
(`dataset/textures`, what the DTG learns from) against its GT textures, on the same
measure. A ratio far above 1 means the embedded videos' fold-band energy is mostly
misregistration (texels sliding over the cloth), not folds.

    PYTHONPATH=. python bench/demo_wrinkles.py demo_out
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from avatardyn_models.metrics.wrinkles import high_frequency_energy, wrinkle_energy  # noqa: E402
from dynahuman_tools.texture.exr import read_exr  # noqa: E402

SHARPNESS_CUTOFF = 4.0  # texels


def texture_video(folder: Path, frames: list[str]) -> torch.Tensor:
    """[T,3,R,R] colour layers of `folder/<frame>.exr`."""
    colors = [read_exr(folder / f"{f}.exr", ["color"])["color"] for f in frames]
    return torch.from_numpy(np.stack(colors)).permute(0, 3, 1, 2)


def garment_texels(gt: Path, frames: list[str]) -> torch.Tensor:
    """[R,R] long: 1 on valid texels whose GT wrinkle height is non-zero in some frame."""
    height = np.stack([read_exr(gt / f"{f}.exr", ["height"])["height"][..., 0] for f in frames])
    valid = cv2.imread(str(gt / "valid.png"), cv2.IMREAD_GRAYSCALE) > 0
    return torch.from_numpy(valid & (np.abs(height).max(0) > 1e-4)).long()


def fold_dynamics(video: torch.Tensor, regions: torch.Tensor) -> tuple[float, float]:
    """(fold-band energy, energy below SHARPNESS_CUTOFF) of the residual to the temporal mean."""
    mean = video.mean(0)
    return (wrinkle_energy(video, mean, regions).overall,
            high_frequency_energy(video, mean, regions, SHARPNESS_CUTOFF))


def compare(ours_dir: Path, gt_dir: Path, names: tuple[str, str]) -> None:
    """Print the fold-band and < 4-texel energies of two texture videos and their ratio."""
    frames = sorted(p.stem for p in ours_dir.glob("[0-9]*.exr"))
    regions = garment_texels(gt_dir, frames)
    ours = fold_dynamics(texture_video(ours_dir, frames), regions)
    reference = fold_dynamics(texture_video(gt_dir, frames), regions)
    print(f"{len(frames)} frames, {int(regions.sum())} garment texels")
    print(f"{'':10s} {'wrinkle band':>14s} {'< 4 texels':>12s}")
    for name, (band, high) in zip(names, (ours, reference)):
        print(f"{name:10s} {band:14.3e} {high:12.3e}")
    print(f"{'ratio':10s} {ours[0] / reference[0]:14.3f} {ours[1] / reference[1]:12.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo_out", type=Path, help="the --out folder of a finished `dyna demo`")
    args = parser.parse_args()
    print("held-out motion: generated (ours) vs GT (reference)")
    compare(args.demo_out / "dynamize" / "textures", args.demo_out / "heldout_motion" / "gt" / "textures",
            ("ours", "reference"))
    print("\ntraining subject: embedded (the DTG's data) vs GT")
    compare(args.demo_out / "dataset" / "textures", args.demo_out / "capture" / "gt" / "textures",
            ("embedded", "GT"))


if __name__ == "__main__":
    main()
