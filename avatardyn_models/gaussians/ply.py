"""INRIA 3DGS `.ply` files: read and write `Gaussians` in the layout splat viewers expect.

Layout: one `vertex` element, float32 properties `x y z nx ny nz f_dc_0..2 f_rest_0..
opacity scale_0..2 rot_0..3`, stored pre-activation: logit opacity, log scale,
unnormalized quaternion (w first). `f_rest` is channel-major (all red coefficients, then
green, then blue). Without `f_rest` (e.g. LHM exports) colours are read as RGB
`0.5 + SH_C0 · f_dc`; with it, as SH coefficients [N, K, 3].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement, PlyParseError

from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import atomic_path
from dynahuman_tools.ply_header import check_ply_size

from .container import SH_C0, Gaussians

_GEOMETRY = ["x", "y", "z"] + [f"f_dc_{i}" for i in range(3)] + ["opacity"] + [
    f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
_PLY_FIX = "pass a 3DGS .ply (binary_little_endian, vertex element)"
_OPACITY_EPS = 1e-6  # opacities are clamped to [eps, 1 − eps] so the logit stays finite


def read_ply(path: str | Path, device: torch.device | str = "cpu") -> Gaussians:
    """Read an INRIA-layout Gaussian `.ply` (binary or ASCII) into activated `Gaussians`."""
    path = Path(path)
    check_ply_size(path, _PLY_FIX)
    try:
        ply = PlyData.read(str(path))
    except (OSError, ValueError, IndexError, PlyParseError) as err:
        raise DynaError(f"cannot read as PLY ({err})", path=path, fix=_PLY_FIX) from err
    if "vertex" not in ply:
        raise DynaError("no 'vertex' element", path=path, fix="pass a 3DGS Gaussian .ply")
    vertex = ply["vertex"].data
    names = vertex.dtype.names
    missing = [name for name in _GEOMETRY if name not in names]
    if missing:
        raise DynaError(
            f"not a 3DGS Gaussian file: properties {', '.join(missing)} missing",
            path=path, fix="export with the INRIA layout (x y z f_dc_* opacity scale_* rot_*)")

    def columns(keys: list[str]) -> np.ndarray:
        return np.stack([np.asarray(vertex[k], np.float32) for k in keys], 1)

    rest_keys = sorted((k for k in names if k.startswith("f_rest_")), key=lambda k: int(k[7:]))
    f_dc = columns([f"f_dc_{i}" for i in range(3)])
    if rest_keys:
        colors = _sh_from_rest(f_dc, columns(rest_keys), path)
    else:
        colors = 0.5 + SH_C0 * f_dc
    arrays = {
        "means": columns(["x", "y", "z"]),
        "quats": columns([f"rot_{i}" for i in range(4)]),
        "scales": np.exp(columns([f"scale_{i}" for i in range(3)])),
        "opacities": 1.0 / (1.0 + np.exp(-np.asarray(vertex["opacity"], np.float32))),
        "colors": colors,
    }
    return Gaussians(**{k: torch.as_tensor(v.astype(np.float32), device=device)
                        for k, v in arrays.items()})


def _sh_from_rest(f_dc: np.ndarray, f_rest: np.ndarray, path: Path) -> np.ndarray:
    """f_dc [N, 3] + channel-major f_rest [N, 3 (K − 1)] → SH coefficients [N, K, 3]."""
    per_channel = f_rest.shape[1] // 3
    k = per_channel + 1
    if f_rest.shape[1] % 3 or int(round(k**0.5)) ** 2 != k:
        raise DynaError(f"{f_rest.shape[1]} f_rest properties do not form SH of any degree",
                        path=path, fix="expected 3·((degree + 1)² − 1): 9, 24 or 45")
    rest = f_rest.reshape(-1, 3, per_channel).transpose(0, 2, 1)
    return np.concatenate([f_dc[:, None, :], rest], 1)


def nonfinite_summary(gaussians: Gaussians) -> str | None:
    """"k of N Gaussians have non-finite means, scales" when any parameter is NaN or inf,
    else None: such a `.ply` would load as a valid file and render black."""
    n = len(gaussians)
    if n == 0:
        return None
    bad = {name: (~torch.isfinite(getattr(gaussians, name))).reshape(n, -1).any(1)
           for name in ("means", "quats", "scales", "opacities", "colors")}
    rows = torch.stack(list(bad.values())).any(0)
    if not rows.any():
        return None
    names = ", ".join(name for name, b in bad.items() if b.any())
    return f"{int(rows.sum())} of {n} Gaussians have non-finite {names}"


def write_ply(gaussians: Gaussians, path: str | Path) -> None:
    """Write `gaussians` as a binary little-endian INRIA-layout `.ply`, atomically.

    RGB colours become `f_dc = (rgb − 0.5) / SH_C0` without `f_rest`; SH colours write
    their coefficients. Normals are written as zeros (viewers expect the properties).
    """
    problem = nonfinite_summary(gaussians)
    if problem is not None:
        raise DynaError(f"{problem}; refusing to write them", path=path,
                        fix="check the inputs and the decoder's weights for NaN or inf")
    g = gaussians.detach().to("cpu", torch.float32)
    n = len(g)
    if g.sh_degree is None:
        f_dc, f_rest = (g.colors.numpy() - 0.5) / SH_C0, np.zeros((n, 0), np.float32)
    else:
        sh = g.colors.numpy()
        f_dc, f_rest = sh[:, 0], sh[:, 1:].transpose(0, 2, 1).reshape(n, -1)
    opacity = np.clip(g.opacities.numpy(), _OPACITY_EPS, 1.0 - _OPACITY_EPS)
    columns = {
        **dict(zip(["x", "y", "z"], g.means.numpy().T)),
        **{name: np.zeros(n, np.float32) for name in ("nx", "ny", "nz")},
        **{f"f_dc_{i}": f_dc[:, i] for i in range(3)},
        **{f"f_rest_{i}": f_rest[:, i] for i in range(f_rest.shape[1])},
        "opacity": np.log(opacity) - np.log1p(-opacity),
        **{f"scale_{i}": np.log(g.scales.numpy()[:, i]) for i in range(3)},
        **{f"rot_{i}": g.quats.numpy()[:, i] for i in range(4)},
    }
    data = np.empty(n, dtype=[(name, "<f4") for name in columns])
    for name, values in columns.items():
        data[name] = values
    with atomic_path(path) as tmp:
        PlyData([PlyElement.describe(data, "vertex")], byte_order="<").write(str(tmp))
