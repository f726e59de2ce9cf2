"""Distribution metrics of generated frames and videos: FID and FVD.

Both are the Fréchet distance between Gaussian fits of detector features,
d² = ‖μ₁ − μ₂‖² + tr(Σ₁ + Σ₂ − 2 (Σ₁ Σ₂)^½), with tr (Σ₁ Σ₂)^½ computed as the sum of the
square roots of the eigenvalues of the symmetric PSD matrix Σ₁^½ Σ₂ Σ₁^½ (same spectrum,
stable even when the covariances are singular, as they are with fewer samples than
feature dimensions).

Detectors are TorchScript files the user already has (nothing is downloaded); they are
loaded with `torch.jit.load` and called as `module(x, **options)`, where the options are
those of `DETECTORS` that the module's `forward` declares:

- FID, an Inception-v3 (e.g. the `inception-2015-12-05.pt` of the StyleGAN/ADM FID code):
  input float32 [N, 3, 299, 299] RGB in [0, 255]; output [N, D] pool features (D = 2048);
  option `return_features=True`.
- FVD, an I3D (e.g. the `i3d_torchscript.pt` of the StyleGAN-V FVD code): input float32
  [N, 3, T, 224, 224] RGB in [-1, 1], T = 16 frames per clip; output [N, D] (D = 400);
  options `rescale=False, resize=False, return_features=True`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from dynahuman_tools.errors import DynaError

DETECTORS = {
    "inception": {"size": 299, "options": {"return_features": True}, "flag": "--inception"},
    "i3d": {
        "size": 224,
        "options": {"rescale": False, "resize": False, "return_features": True},
        "flag": "--i3d",
    },
}
FVD_CLIP = 16


def gaussian_fit(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[N, D] features (N ≥ 2) → mean [D] and covariance [D, D] (float64, N − 1 normalised)."""
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2 or len(x) < 2:
        raise ValueError(f"a Gaussian fit needs [N ≥ 2, D] features, got shape {x.shape}")
    return x.mean(0), np.cov(x, rowvar=False).reshape(x.shape[1], x.shape[1])


def _psd_sqrt(s: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh((s + s.T) / 2)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def frechet_distance(
    mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray
) -> float:
    """Squared Fréchet distance between N(μ₁, Σ₁) and N(μ₂, Σ₂) (module docstring)."""
    root1 = _psd_sqrt(sigma1)
    cross = np.sqrt(np.clip(np.linalg.eigvalsh(root1 @ sigma2 @ root1), 0.0, None)).sum()
    d2 = np.square(mu1 - mu2).sum() + np.trace(sigma1) + np.trace(sigma2) - 2 * cross
    return float(max(d2, 0.0))  # rounding can leave a tiny negative value for equal sets


def feature_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between the Gaussian fits of feature sets [N, D] and [M, D]."""
    return frechet_distance(*gaussian_fit(a), *gaussian_fit(b))


@dataclass
class Detector:
    """A TorchScript feature network of `kind` ("inception" | "i3d") loaded from `path`."""

    path: Path
    kind: str
    module: torch.jit.ScriptModule
    options: dict

    @torch.inference_mode()
    def features(self, x: torch.Tensor) -> np.ndarray:
        """Network input (module docstring) → [N, D] float64 features."""
        try:
            out = self.module(x, **self.options)
        except Exception as e:  # a scripted module raises its own error types
            raise DynaError(
                f"the {self.kind} detector failed on input {tuple(x.shape)} "
                f"({type(e).__name__}: {str(e).splitlines()[0]})",
                path=self.path,
                fix=_fix(self.kind),
            ) from None
        if not isinstance(out, torch.Tensor) or out.ndim != 2 or len(out) != len(x):
            shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
            raise DynaError(
                f"the {self.kind} detector returned {shape} for {len(x)} inputs; "
                "expected [N, D] features",
                path=self.path,
                fix=_fix(self.kind),
            )
        return out.double().cpu().numpy()


def _fix(kind: str) -> str:
    size = DETECTORS[kind]["size"]
    shape = (
        f"[N, 3, 16, {size}, {size}] in [-1, 1]"
        if kind == "i3d"
        else f"[N, 3, {size}, {size}] in [0, 255]"
    )
    return (
        f"give {DETECTORS[kind]['flag']} a TorchScript .pt mapping {shape} to [N, D] features "
        "(see avatardyn_models/metrics/generative.py)"
    )


def load_detector(path: str | Path, kind: str) -> Detector:
    """`torch.jit.load` a user-given detector on CPU; DynaError naming the file if it fails."""
    path = Path(path)
    if not path.is_file():
        raise DynaError(f"{kind} detector file not found", path=path, fix=_fix(kind))
    try:
        with warnings.catch_warnings():
            # torch deprecates TorchScript, but the published FID/FVD detectors are TorchScript.
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path), map_location="cpu").eval()
    except Exception as e:  # not a TorchScript archive (e.g. a plain state dict)
        raise DynaError(
            f"not a TorchScript file ({type(e).__name__}: {str(e).splitlines()[0]})",
            path=path,
            fix=_fix(kind),
        ) from None
    declared = {a.name for a in module.forward.schema.arguments}
    options = {k: v for k, v in DETECTORS[kind]["options"].items() if k in declared}
    return Detector(path, kind, module, options)


def _to_tensor(frames: np.ndarray, size: int) -> torch.Tensor:
    """[N, H, W, 3] uint8 → [N, 3, size, size] float in [0, 1] (bilinear, antialiased)."""
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 255.0
    return F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)


def inception_features(detector: Detector, frames: np.ndarray, batch: int = 16) -> np.ndarray:
    """[N, H, W, 3] uint8 frames → [N, D] Inception features."""
    size = DETECTORS["inception"]["size"]
    return np.concatenate(
        [
            detector.features(_to_tensor(frames[i : i + batch], size) * 255.0)
            for i in range(0, len(frames), batch)
        ]
    )


def video_clips(num_frames: int, clip: int = FVD_CLIP) -> list[slice]:
    """Non-overlapping windows of `clip` consecutive frames (a shorter tail is dropped)."""
    return [slice(s, s + clip) for s in range(0, num_frames - clip + 1, clip)]


def i3d_features(detector: Detector, video: np.ndarray, clip: int = FVD_CLIP) -> np.ndarray:
    """[T, H, W, 3] uint8 video → [T // clip, D] I3D features of its clips."""
    size = DETECTORS["i3d"]["size"]
    feats = []
    for window in video_clips(len(video), clip):
        x = _to_tensor(video[window], size) * 2.0 - 1.0  # [T, 3, S, S]
        feats.append(detector.features(x.permute(1, 0, 2, 3)[None]))
    return np.concatenate(feats)


def fid(detector: Detector, reference: np.ndarray, frames: np.ndarray) -> float:
    """FID between two sets of [N, H, W, 3] uint8 frames (N ≥ 2 each)."""
    return feature_distance(
        inception_features(detector, reference), inception_features(detector, frames)
    )


def fvd(
    detector: Detector, reference: np.ndarray, video: np.ndarray, clip: int = FVD_CLIP
) -> float:
    """FVD between the clips of two [T, H, W, 3] uint8 videos (T ≥ 2 clip each)."""
    return feature_distance(
        i3d_features(detector, reference, clip), i3d_features(detector, video, clip)
    )
