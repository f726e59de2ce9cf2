"""The `Camera` type: OpenCV pinhole + distortion, world→camera extrinsics.

Convention (DESIGN.md): meters, `x_cam = R @ x_world + t`, pixel (0, 0) is the centre
of the top-left pixel, image rows top-down, distortion `k1 k2 p1 p2 k3 [k4 k5 k6]`.
"""

from dynahuman_tools.camera.camera import Camera, look_at

__all__ = ["Camera", "look_at"]
