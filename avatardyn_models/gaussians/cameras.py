"""`CameraBatch`: the tensor form of pinhole cameras the renderer consumes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from dynahuman_tools.camera import Camera


@dataclass(frozen=True)
class CameraBatch:
    """B pinhole cameras as tensors, so training code can batch without Python objects.

    Attributes:
        viewmats: [B, 4, 4] world→camera transforms (OpenCV axes: +x right, +y down, +z
            forward), `x_cam = viewmat[:3, :3] @ x_world + viewmat[:3, 3]`.
        Ks: [B, 3, 3] intrinsics in our convention: pixel (0, 0) is the *centre* of the
            top-left pixel (so an image W wide spans x ∈ [-0.5, W - 0.5]).

    Lens distortion is not modelled by the splatter: render undistorted cameras
    (`Camera.undistorted()`) and compare against undistorted images.
    """

    viewmats: Tensor
    Ks: Tensor

    def __post_init__(self):
        b = self.viewmats.shape[0]
        if self.viewmats.shape != (b, 4, 4) or self.Ks.shape != (b, 3, 3):
            raise ValueError(
                f"CameraBatch expects viewmats [B,4,4] and Ks [B,3,3], got "
                f"{tuple(self.viewmats.shape)} and {tuple(self.Ks.shape)}"
            )

    def __len__(self) -> int:
        return int(self.viewmats.shape[0])

    @classmethod
    def from_cameras(
        cls,
        cameras: Sequence[Camera],
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> CameraBatch:
        """Stack `Camera` objects (distortion dropped, see the class docstring)."""
        viewmats = np.stack([cam.world_to_camera for cam in cameras])
        Ks = np.stack([cam.K for cam in cameras])
        return cls(
            torch.as_tensor(viewmats, dtype=dtype, device=device),
            torch.as_tensor(Ks, dtype=dtype, device=device),
        )

    def to(self, *args, **kwargs) -> CameraBatch:
        return CameraBatch(self.viewmats.to(*args, **kwargs), self.Ks.to(*args, **kwargs))

    def centers(self) -> Tensor:
        """[B, 3] camera centres in world coordinates, `-R^T t`."""
        R, t = self.viewmats[:, :3, :3], self.viewmats[:, :3, 3]
        return -(R.transpose(1, 2) @ t[:, :, None])[:, :, 0]
