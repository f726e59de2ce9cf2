"""Metrics: image (PSNR, SSIM, LPIPS), generative (FID, FVD; SWD and ST-SWD in `swd.py`),
texture dynamics (`dynamics.py`, `wrinkles.py`), `evaluate`.

LPIPS, FID and FVD read their networks from local files the user supplies (nothing is
downloaded); see `lpips.py` and `generative.py` for the accepted files. SWD, ST-SWD and the
texture metrics need no weights.
"""

from .evaluate import EvalTable, evaluate
from .generative import feature_distance, frechet_distance, load_detector
from .image import psnr, ssim
from .lpips import LPIPS, load_lpips

__all__ = [
    "LPIPS",
    "EvalTable",
    "evaluate",
    "feature_distance",
    "frechet_distance",
    "load_detector",
    "load_lpips",
    "psnr",
    "ssim",
]
