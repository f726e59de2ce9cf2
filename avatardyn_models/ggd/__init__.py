"""The Generalized Gaussian Decoder: UV texture + normal map → texel-aligned 3D Gaussians.

    texels = TexelGaussians.for_body(body, 256)
    model = GGDecoder.from_pretrained("runs/ggd/final")
    params, [gaussians] = decode(model, texels, x[None], vertices[None], transforms[None])

Training: `train_ggd` (`dyna train ggd`); the static-texture baseline: `baseline`;
rendering a trained decoder: `render_ggd` (`dyna render-ggd`).
"""

from .data import FrameSample, GGDData, GGDSource
from .model import GGDConfig, GGDecoder
from .texel_gaussians import TexelGaussians, TexelParams
from .train import TrainConfig, TrainResult, decode, evaluate, train_ggd

__all__ = ["FrameSample", "GGDConfig", "GGDData", "GGDSource", "GGDecoder", "TexelGaussians",
           "TexelParams", "TrainConfig", "TrainResult", "decode", "evaluate", "train_ggd"]
