"""3D Gaussians: the `Gaussians` container, INRIA 3DGS `.ply` I/O and the differentiable
renderer (`cpu` numba kernels, `cuda` gsplat, a pure-torch reference).

    g = read_ply("avatar.ply")
    out = render(g, cameras, width, height, background=torch.ones(3))
    out.rgb  # [B, H, W, 3]
"""

from .cameras import CameraBatch
from .container import SH_C0, Gaussians
from .ply import read_ply, write_ply
from .render import BACKENDS, RenderOutput, render

__all__ = ["BACKENDS", "SH_C0", "CameraBatch", "Gaussians", "RenderOutput", "read_ply",
           "render", "write_ply"]
