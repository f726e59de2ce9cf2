"""LPIPS perceptual distance (Zhang et al. 2018) with every weight read from local files.

d(x, y) = Σ_l mean_{h,w} ‖ w_l ⊙ (f̂_l(x) − f̂_l(y)) ‖², where f_l are the activations of
five ReLU layers of an ImageNet backbone (AlexNet or VGG16 `features`), f̂ is f unit-
normalised over channels at every pixel, and w_l ≥ 0 are learned per-channel weights (a
1×1 convolution without bias). Inputs are scaled to [-1, 1] and then shifted/scaled by
LPIPS's fixed per-channel constants before the backbone.

No weights ship with the project and none are downloaded. The layer indices follow
torchvision's `features` Sequential, so these files load as they are (several files are
merged, e.g. a backbone file and a linear-layer file):

- a torchvision backbone state dict (`features.<i>.weight|bias`; `classifier.*` ignored),
- the `lpips` package's linear layers (`lin<k>.model.1.weight`, e.g. weights/v0.1/alex.pth),
- a whole `lpips.LPIPS` state dict (`net.slice<s>.<i>.*` + `lin<k>.model.1.weight`),
- this module's own `state_dict()` (`features.<i>.*`, `lin<k>.weight`), e.g. as safetensors.

Files are read with safetensors or `torch.load(weights_only=True)`: never with pickle.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from dynahuman_tools.errors import DynaError

# torchvision `features` layouts: (out_channels, kernel, stride, padding) per conv (each
# followed by a ReLU), "M" a max-pool; taps are the indices of the ReLUs LPIPS reads.
_ALEX = [(64, 11, 4, 2), "M", (192, 5, 1, 2), "M", (384, 3, 1, 1), (256, 3, 1, 1), (256, 3, 1, 1)]
_VGG16 = [
    (c, 3, 1, 1) if c != "M" else "M"
    for c in [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512]
]
NETS = {
    "alex": (_ALEX, (1, 4, 7, 9, 11), {"kernel_size": 3, "stride": 2}),
    "vgg": (_VGG16, (3, 8, 15, 22, 29), {"kernel_size": 2, "stride": 2}),
}
# LPIPS's ScalingLayer constants (inputs already in [-1, 1]).
_SHIFT = (-0.030, -0.088, -0.188)
_SCALE = (0.458, 0.448, 0.450)

WEIGHTS_FIX = (
    "pass the backbone's torchvision state dict (e.g. alexnet-owt-7be5be79.pth) and the LPIPS "
    "linear layers (e.g. the lpips package's weights/v0.1/alex.pth) as two --lpips-weights "
    "files, or one merged .safetensors file with keys features.<i>.weight|bias and lin<k>.weight"
)


def _features(layout: list, taps: tuple[int, ...], pool: dict) -> tuple[nn.Sequential, list[int]]:
    """torchvision-indexed conv/ReLU/max-pool stack up to the last tap; channels at each tap."""
    layers: list[nn.Module] = []
    c_in, outs = 3, {}
    for item in layout:
        if item == "M":
            layers.append(nn.MaxPool2d(**pool))
            continue
        c_out, k, s, p = item
        layers += [nn.Conv2d(c_in, c_out, k, s, p), nn.ReLU(inplace=False)]
        outs[len(layers) - 1] = c_in = c_out
    channels = [outs[t] for t in taps]
    return nn.Sequential(*layers[: taps[-1] + 1]), channels


class LPIPS(nn.Module):
    """LPIPS distance with an AlexNet or VGG16 backbone (weights random until loaded).

    forward(x [B,3,H,W], y [B,3,H,W], values in [0, 1]) → [B] distances (0 for x == y).
    """

    def __init__(self, net: str = "alex"):
        super().__init__()
        if net not in NETS:
            raise ValueError(f"unknown LPIPS backbone {net!r}; choose one of {sorted(NETS)}")
        layout, self.taps, pool = NETS[net]
        self.net = net
        self.features, channels = _features(layout, self.taps, pool)
        for k, c in enumerate(channels):
            self.add_module(f"lin{k}", nn.Conv2d(c, 1, 1, bias=False))
        self.register_buffer("shift", torch.tensor(_SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(_SCALE).view(1, 3, 1, 1), persistent=False)

    def activations(self, x: torch.Tensor) -> list[torch.Tensor]:
        """[B,3,H,W] in [0, 1] → the tapped ReLU activations, unit-normalised over channels."""
        h = ((2 * x.to(self.shift.dtype) - 1) - self.shift) / self.scale
        out = []
        for i, layer in enumerate(self.features):
            h = layer(h)
            if i in self.taps:
                out.append(h / (h.square().sum(1, keepdim=True).sqrt() + 1e-10))
        return out

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        fx, fy = self.activations(x), self.activations(y)
        total = x.new_zeros(x.shape[0])
        for k, (a, b) in enumerate(zip(fx, fy)):
            total = total + getattr(self, f"lin{k}")((a - b).square()).mean((1, 2, 3))
        return total


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise DynaError("LPIPS weights file not found", path=path, fix=WEIGHTS_FIX)
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            return load_file(str(path))
        state = torch.load(path, map_location="cpu", weights_only=True)
    except ImportError:
        raise DynaError(
            "reading .safetensors needs the safetensors package",
            path=path,
            fix="pip install safetensors",
        ) from None
    except Exception as e:  # any unreadable or non-tensor file: say which one, not a traceback
        raise DynaError(
            f"cannot read LPIPS weights ({type(e).__name__}: {e})", path=path, fix=WEIGHTS_FIX
        ) from None
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DynaError("not a state dict of tensors", path=path, fix=WEIGHTS_FIX)
    return state


def canonical_key(key: str) -> str:
    """Map the published LPIPS / torchvision key spellings onto this module's names."""
    key = key.removeprefix("module.")
    key = re.sub(r"^net\.slice\d+\.", "features.", key)
    return re.sub(r"^lin(\d+)\.model\.\d+\.", r"lin\1.", key)


def load_lpips(
    paths: Path | Sequence[Path], net: str | None = None, device: str | torch.device = "cpu"
) -> LPIPS:
    """An `LPIPS` in eval mode with all weights from `paths` (merged in order).

    `net`: "alex" | "vgg"; `None` infers it from the first conv's kernel (11 → alex, 3 → vgg).
    Raises DynaError naming the file when one is missing or unreadable, or weights are
    missing or of the wrong shape.
    """
    paths = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not paths:
        raise DynaError("no LPIPS weights file given", fix=WEIGHTS_FIX)
    state: dict[str, torch.Tensor] = {}
    for path in paths:
        state.update({canonical_key(k): v for k, v in _read_state_dict(path).items()})
    where = paths[0] if len(paths) == 1 else Path(", ".join(map(str, paths)))
    if net is None:
        first = state.get("features.0.weight")
        net = "alex" if first is None or first.shape[-1] == 11 else "vgg"
    model = LPIPS(net)
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    if missing:
        raise DynaError(
            f"{len(missing)} of {len(expected)} LPIPS-{net} weights are missing "
            f"(e.g. {', '.join(missing[:3])})",
            path=where,
            fix=WEIGHTS_FIX,
        )
    wrong = [
        f"{k} {tuple(state[k].shape)} (expected {tuple(v.shape)})"
        for k, v in expected.items()
        if state[k].shape != v.shape
    ]
    if wrong:
        raise DynaError(
            f"LPIPS-{net} weights of the wrong shape: {'; '.join(wrong[:3])}",
            path=where,
            fix=WEIGHTS_FIX,
        )
    model.load_state_dict({k: state[k].float() for k in expected})
    return model.to(device).eval().requires_grad_(False)
