"""Tracking problems with known answers, without rendering: for tests and the benchmark.

The motion comes from `dynahuman_tools.synth.motions` (the same procedural motions as
`dyna synth`, Anny only); markers are the body's regressed markers plus Gaussian noise,
scans are noisy posed vertices with their normals. An extra global rotation puts the
whole capture in another world frame (lying down, facing +x, ...).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dynahuman_tools.body import BodyModel
from dynahuman_tools.synth.motions import anny_pose, blend_sequence, root_trajectory
from dynahuman_tools.track.io import Scan
from dynahuman_tools.track.kinematics import vertex_normals


@dataclass
class SyntheticSequence:
    """Ground truth and observations of F frames.

    frames [F]; pose [F, J, 3]; shape [S]; transl [F, 3]; joints [F, J, 3] and
    vertices [F, V, 3] (GT, float32); markers [F, K, 4] (x, y, z, confidence, noisy);
    scans: per frame a noisy `Scan`.
    """

    frames: np.ndarray
    pose: np.ndarray
    shape: np.ndarray
    transl: np.ndarray
    joints: np.ndarray
    vertices: np.ndarray
    markers: np.ndarray
    scans: list[Scan]


def synthetic_sequence(
    body: BodyModel,
    frames: int = 60,
    motions: tuple[str, ...] = ("walk", "reach"),
    *,
    fps: float = 30.0,
    shape: np.ndarray | None = None,
    marker_noise: float = 0.01,
    point_noise: float = 0.003,
    points: int = 2000,
    world_rotation: np.ndarray | None = None,
    layout: str = "coco17_feet",
    seed: int = 0,
) -> SyntheticSequence:
    """A moving Anny body with noisy markers and scans (see the module docstring)."""
    if body.name != "anny":
        raise ValueError("synthetic_sequence uses the Anny motions of `dynahuman_tools.synth`")
    rng = np.random.default_rng(seed)
    shape = body.default_shape().numpy() if shape is None else np.asarray(shape, np.float32)
    shape_t = torch.as_tensor(shape, dtype=torch.float32)[None]
    rest_joints = body.rest_joints(shape_t)[0].double().numpy()
    clip = blend_sequence(motions, frames, fps)
    pose = anny_pose(clip, body.joint_names, rest_joints)
    _, path = root_trajectory(clip)
    transl = rest_joints[0][None] + path + np.array([0.0, 0.0, 0.9])
    if world_rotation is not None:
        from scipy.spatial.transform import Rotation

        world = Rotation.from_matrix(world_rotation)
        pose[:, 0] = (world * Rotation.from_rotvec(pose[:, 0])).as_rotvec()
        transl = transl @ np.asarray(world_rotation).T
    with torch.no_grad():
        out = body(torch.as_tensor(pose, dtype=torch.float32), shape_t,
                   torch.as_tensor(transl, dtype=torch.float32))
        markers = body.markers(layout, out).double().numpy()
        normals = torch.stack([vertex_normals(v, body.faces) for v in out.vertices]).numpy()
    vertices = out.vertices.numpy()
    noisy = markers + rng.normal(0.0, marker_noise, markers.shape)
    markers4 = np.concatenate([noisy, np.ones(markers.shape[:2] + (1,))], -1).astype(np.float32)
    scans = []
    for f in range(frames):
        pick = rng.choice(vertices.shape[1], size=points, replace=False)
        noise = rng.normal(0.0, point_noise, (points, 3))
        scans.append(Scan((vertices[f, pick] + noise).astype(np.float32), normals[f, pick].astype(np.float32)))
    return SyntheticSequence(np.arange(frames), pose.astype(np.float32), shape.astype(np.float32),
                             transl.astype(np.float32), out.joints.numpy(), vertices, markers4, scans)
