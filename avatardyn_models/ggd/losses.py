"""Image losses of the decoder: L1, SSIM (Gaussian window), ID-MRF on VGG19 features, δ regulariser.

Images are [B, H, W, C] in [0, 1] (the renderer's layout) unless said otherwise.

ID-MRF (Wang et al., "Image Inpainting via Generative Multi-column CNNs", 2018) compares
the *distributions* of deep features: for every target feature it finds how strongly its
best-matching rendered feature prefers it over the other targets (relative cosine
distance, exponentiated and normalised), and penalises −log of the mean of those
matches. It tolerates small misalignments that L1 punishes, which keeps wrinkles sharp.
The VGG19 weights come only from a local file (`load_vgg19`); nothing is downloaded.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from dynahuman_tools.errors import DynaError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# torchvision's vgg19().features up to relu4_2: conv widths, "M" = 2×2 max-pool.
_VGG19_PREFIX = [64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512]
VGG19_LAYERS = {"relu3_2": 13, "relu4_2": 22}


def l1(pred: Tensor, target: Tensor) -> Tensor:
    """Mean absolute error."""
    return (pred - target).abs().mean()


def psnr(pred: Tensor, target: Tensor) -> Tensor:
    """Peak signal-to-noise ratio in dB for images in [0, 1] → [B]."""
    mse = (pred - target).square().flatten(1).mean(1)
    return -10.0 * torch.log10(mse.clamp_min(1e-12))


def _gaussian_window(size: int, sigma: float, channels: int, like: Tensor) -> Tensor:
    x = torch.arange(size, dtype=like.dtype, device=like.device) - (size - 1) / 2
    g = torch.exp(-(x * x) / (2 * sigma * sigma))
    g = g / g.sum()
    return g.expand(channels, 1, 1, size)


def ssim(pred: Tensor, target: Tensor, *, window: int = 11, sigma: float = 1.5,
         reduce: bool = True) -> Tensor:
    """Structural similarity (Wang et al. 2004) with a Gaussian window, data range 1.

    pred, target: [B, H, W, C]; statistics use a separable `window`-tap Gaussian of std
    `sigma`, over the 'valid' region (no padding). Returns the mean SSIM (scalar), or
    per image [B] with `reduce=False`. H and W must be at least `window`.
    """
    if min(pred.shape[1:3]) < window:
        raise ValueError(f"ssim needs images of at least {window}×{window}, got "
                         f"{pred.shape[2]}×{pred.shape[1]}")
    x, y = pred.permute(0, 3, 1, 2), target.permute(0, 3, 1, 2)
    c = x.shape[1]
    g = _gaussian_window(window, sigma, c, x)

    def blur(z: Tensor) -> Tensor:
        z = nn.functional.conv2d(z, g, groups=c)
        return nn.functional.conv2d(z, g.transpose(2, 3), groups=c)

    mu_x, mu_y = blur(x), blur(y)
    var_x = blur(x * x) - mu_x * mu_x
    var_y = blur(y * y) - mu_y * mu_y
    cov = blur(x * y) - mu_x * mu_y
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mu_x * mu_y + c1) * (2 * cov + c2)) / ((mu_x**2 + mu_y**2 + c1) * (var_x + var_y + c2))
    return s.mean() if reduce else s.flatten(1).mean(1)


def offset_regularizer(offset: Tensor, scale: float) -> Tensor:
    """Mean ‖δ / scale‖² over texels: [B, N, 3] offsets in meters, scale in meters."""
    return (offset / scale).square().sum(-1).mean()


class VGG19Features(nn.Module):
    """torchvision's VGG19 `features` up to relu4_2, with the same module indices, so a
    torchvision state dict (`features.<i>.weight|bias`) loads into it directly."""

    def __init__(self):
        super().__init__()
        layers: list[nn.Module] = []
        c = 3
        for v in _VGG19_PREFIX:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers += [nn.Conv2d(c, v, 3, padding=1), nn.ReLU(inplace=False)]
                c = v
        self.features = nn.Sequential(*layers)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).reshape(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).reshape(1, 3, 1, 1))

    def forward(self, images: Tensor) -> dict[str, Tensor]:
        """[B, H, W, 3] in [0, 1] → {"relu3_2": [B,256,H/4,W/4], "relu4_2": [B,512,H/8,W/8]}."""
        h = (images.permute(0, 3, 1, 2) - self.mean) / self.std
        out, wanted = {}, {i: name for name, i in VGG19_LAYERS.items()}
        for i, layer in enumerate(self.features):
            h = layer(h)
            if i in wanted:
                out[wanted[i]] = h
        return out


def load_vgg19(path: str | Path, device: torch.device | str = "cpu") -> VGG19Features:
    """VGG19 features from a local torchvision-format state dict (.pth or .safetensors).

    Keys `features.<i>.weight|bias` (a `state_dict` wrapper is unwrapped, classifier and
    later layers ignored). DynaError naming the file when it is missing or does not fit.
    """
    path = Path(path)
    fix = ("pass a torchvision VGG19 state dict (e.g. vgg19-dcbb9e9d.pth, converted to "
           ".safetensors or as is) with keys features.<i>.weight|bias")
    if not path.is_file():
        raise DynaError("VGG19 weights file not found", path=path, fix=fix)
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    else:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # a corrupt or non-tensor file: torch raises many kinds
            raise DynaError(f"cannot read as a state dict ({e})", path=path, fix=fix) from None
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    model = VGG19Features()
    mine = model.state_dict()
    needed = {k: v for k, v in state.items() if k in mine}
    wrong = [k for k in mine if k.startswith("features.")
             and (k not in needed or needed[k].shape != mine[k].shape)]
    if wrong:
        raise DynaError(f"not VGG19 feature weights: {len(wrong)} tensors missing or mis-shaped, "
                        f"e.g. '{wrong[0]}'", path=path, fix=fix)
    model.load_state_dict({**mine, **needed})
    return model.to(device).eval().requires_grad_(False)


def _limit_positions(f: Tensor, max_positions: int) -> Tensor:
    """Average-pool [B,C,H,W] features so H·W ≤ max_positions (the cost is (H·W)²)."""
    h, w = f.shape[2:]
    if h * w <= max_positions:
        return f
    k = math.ceil(math.sqrt(h * w / max_positions))
    return nn.functional.avg_pool2d(f, k, ceil_mode=True)


def mrf_loss(gen: Tensor, tar: Tensor, *, bandwidth: float = 0.5, max_positions: int = 2048) -> Tensor:
    """ID-MRF term of one feature layer: gen, tar [B, C, H, W] → scalar (summed over B)."""
    gen, tar = _limit_positions(gen, max_positions), _limit_positions(tar, max_positions)
    mean_t = tar.mean(dim=(0, 2, 3), keepdim=True)
    g = nn.functional.normalize((gen - mean_t).flatten(2), dim=1)  # [B,C,Pg]
    t = nn.functional.normalize((tar - mean_t).flatten(2), dim=1)  # [B,C,Pt]
    dist = (1.0 - t.transpose(1, 2) @ g) / 2.0  # [B,Pt,Pg] cosine distance in [0, 1]
    relative = dist / (dist.min(dim=1, keepdim=True).values + 1e-5)
    weights = torch.softmax((1.0 - relative) / bandwidth, dim=1)  # normalised over targets
    best = weights.max(dim=2).values.mean(dim=1)  # [B]
    return -torch.log(best).sum()


class IDMRFLoss(nn.Module):
    """ID-MRF over VGG19 relu3_2 + relu4_2 (weight 1 each), or a disabled term (zero).

    vgg: loaded features, or None: then `enabled` is False and the loss is 0 — build it
    with `IDMRFLoss.from_weights(path)`, which warns when no path is given.
    """

    def __init__(self, vgg: VGG19Features | None):
        super().__init__()
        self.vgg = vgg

    @property
    def enabled(self) -> bool:
        return self.vgg is not None

    @classmethod
    def from_weights(cls, path: str | Path | None, device: torch.device | str = "cpu") -> IDMRFLoss:
        if path is None:
            warnings.warn("ID-MRF loss disabled: no VGG19 weights given (--vgg19-weights PATH to "
                          "a local torchvision vgg19 state dict); nothing is downloaded",
                          UserWarning, stacklevel=2)
            return cls(None)
        return cls(load_vgg19(path, device))

    def forward(self, pred: Tensor, target: Tensor) -> Tensor:
        """pred, target [B, H, W, 3] in [0, 1] → scalar."""
        if self.vgg is None:
            return pred.new_zeros(())
        fp, ft = self.vgg(pred), self.vgg(target.detach())
        return sum(mrf_loss(fp[name], ft[name]) for name in VGG19_LAYERS)
