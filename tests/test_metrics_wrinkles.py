"""Wrinkle (fold-band) energy and sharpness of texture residuals
(`avatardyn_models.metrics.wrinkles`, reported by `dynamics.dynamics_report`)."""

from __future__ import annotations

import math

import pytest
import torch

from avatardyn_models.metrics.dynamics import dynamics_report
from avatardyn_models.metrics.wrinkles import (
    HALF_RESPONSE,
    band_sigmas,
    masked_blur,
    wrinkle_energy,
    wrinkle_report,
)

R, T = 48, 10
BAND = (3.0, 8.0)


def grid(size: int = R) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.meshgrid(torch.arange(size).double(), torch.arange(size).double(), indexing="ij")


@pytest.fixture(scope="module")
def scene():
    """A smooth identity, two garment regions, and a GT video whose folds (wavelength ~4
    texels, travelling, amplitude following a 'pose') live only in the regions."""
    yy, xx = grid()
    identity = torch.stack([0.5 + 0.1 * torch.sin(xx / 15), 0.4 + 0.1 * yy / R, 0.3 + 0 * xx])
    regions = torch.zeros(R, R, dtype=torch.long)
    regions[4:22, 4:44], regions[26:44, 4:44] = 1, 2
    amp = 0.5 + 0.5 * torch.sin(torch.arange(T) / 2.0)
    folds = torch.stack([a * 0.1 * torch.sin(2 * math.pi * (xx + 0.7 * yy + t) / 5.0) * (regions > 0)
                         for t, a in enumerate(amp)])
    gt = identity[None] + folds[:, None] * torch.tensor([1.0, 0.8, 0.6]).double()[:, None, None]
    return gt.float(), identity.float(), regions


def blurred(video: torch.Tensor, sigma: float) -> torch.Tensor:
    """Every frame blurred (what a regression that averages the fold phase produces)."""
    return masked_blur(video.double(), torch.ones(R, R, dtype=torch.bool), sigma).float()


def test_gt_against_itself_scores_one(scene):
    gt, identity, regions = scene
    r = wrinkle_report(gt, gt, identity, regions, BAND)
    assert r["wrinkle_energy"] > 1e-4
    assert r["wrinkle_energy_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert r["wrinkle_energy_ratio_regions"] == pytest.approx([1.0, 1.0], abs=1e-12)
    assert r["sharpness_ratio"] == pytest.approx(1.0, abs=1e-12)


def test_blur_lowers_wrinkle_energy_and_sharpness(scene):
    gt, identity, regions = scene
    mild, strong = (wrinkle_report(blurred(gt, s), gt, identity, regions, BAND) for s in (0.8, 1.6))
    for r in (mild, strong):
        assert 0 < r["wrinkle_energy_ratio"] < 1 and 0 < r["sharpness_ratio"] < 1
        assert all(0 < v < 1 for v in r["wrinkle_energy_ratio_regions"])
    assert strong["wrinkle_energy_ratio"] < mild["wrinkle_energy_ratio"]
    assert strong["sharpness_ratio"] < mild["sharpness_ratio"]


def test_static_identity_has_no_wrinkles(scene):
    gt, identity, regions = scene
    static = identity[None].expand(T, -1, -1, -1)
    r = wrinkle_report(static, gt, identity, regions, BAND)
    assert r["wrinkle_energy"] == 0.0 and r["sharpness"] == 0.0 and r["wrinkle_energy_ratio"] == 0.0


def test_texels_outside_the_regions_do_not_leak(scene):
    gt, identity, regions = scene
    noisy = gt.clone()
    noise = torch.rand(gt.shape, generator=torch.Generator().manual_seed(0))
    noisy[:, :, regions == 0] = noise[:, :, regions == 0]
    assert wrinkle_report(noisy, gt, identity, regions, BAND) == wrinkle_report(gt, gt, identity, regions, BAND)


def test_band_keeps_fold_wavelengths_and_rejects_shading():
    size = 96
    yy, xx = grid(size)
    everywhere = torch.ones(size, size, dtype=torch.long)
    identity = torch.zeros(3, size, size)

    def energy(wavelength: float) -> float:
        wave = 0.1 * torch.sin(2 * math.pi * xx / wavelength).float()
        return wrinkle_energy(wave.expand(1, 3, -1, -1), identity, everywhere, BAND).overall

    assert energy(4.5) > 100 * energy(48.0) and energy(4.5) > 2 * energy(2.2)
    # a Gaussian of σ = c·λ halves the amplitude of the wavelength λ (module docstring)
    wave = torch.sin(2 * math.pi * xx / 12.0)[None, None]
    out = masked_blur(wave, torch.ones(size, size, dtype=torch.bool), HALF_RESPONSE * 12.0)
    inner = slice(24, 72)
    assert float(out[..., inner, inner].abs().max()) == pytest.approx(0.5, abs=0.01)
    with pytest.raises(ValueError, match="0 < λ_min < λ_max"):
        band_sigmas((8.0, 3.0))


def test_dynamics_report_includes_wrinkles(scene):
    gt, identity, regions = scene
    r = dynamics_report(blurred(gt, 1.2), gt, identity, regions, fold_band=BAND)
    assert {"energy_ratio", "kid", "wrinkle_energy_ratio", "sharpness_ratio"} <= set(r)
    assert r["wrinkle_energy_ratio"] < 1 and len(r["wrinkle_energy_ratio_regions"]) == 2
