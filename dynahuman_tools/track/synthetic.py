"""Tracking problems with known answers, without rendering: for tests and the benchmark.

The motion comes from `dynahuman_tools.synth.motions` (the same procedural motions as
`dyna synth`, Anny only) or from a clip of channels such as `swing_clip` (issue 18's
fast cycle); markers are the body's regressed markers plus Gaussian noise,
scans are noisy posed vertices with their normals. An extra global rotation puts the
whole capture in another world frame (lying down, facing +x, ...).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dynahuman_tools.body import BodyModel
from dynahuman_tools.synth.motions import (
    BODY_CHANNELS,
    RELAXED_ARMS,
    ROOT_CHANNELS,
    MotionClip,
    anny_pose,
    blend_sequence,
    root_trajectory,
)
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
    return clip_sequence(body, blend_sequence(motions, frames, fps), shape=shape, marker_noise=marker_noise,
                         point_noise=point_noise, points=points, world_rotation=world_rotation,
                         layout=layout, seed=seed)


def swing_clip(frames: int, fps: float, *, frequency: float = 2.5, arms: float = np.radians(35.0),
               elbow: float = np.radians(50.0), knee: float = np.radians(35.0),
               turn: float = np.radians(20.0)) -> MotionClip:
    """One fast cycle-type motion (issue 18's capture): the arms swinging ±`arms` in
    opposition at `frequency` Hz, the left forearm bending by `elbow`, the left knee by
    `knee` and the root turning ±`turn`, all in phase."""
    t = np.arange(frames, dtype=np.float64) / fps
    phase = 2 * np.pi * frequency * t
    bend = 0.5 - 0.5 * np.cos(phase)
    ch = {name: np.zeros_like(t) for name in BODY_CHANNELS + ROOT_CHANNELS}
    ch["shoulder_abd_l"] = ch["shoulder_abd_r"] = np.full_like(t, RELAXED_ARMS)
    ch["shoulder_flex_l"] = arms * np.sin(phase)
    ch["shoulder_flex_r"] = -arms * np.sin(phase)
    ch["elbow_l"] = 0.15 + elbow * bend
    ch["elbow_r"] = np.full_like(t, 0.15)
    ch["knee_l"] = knee * bend
    ch["hip_flex_l"] = 0.5 * knee * bend
    ch["yaw_rate"] = turn * 2 * np.pi * frequency * np.cos(phase)
    return MotionClip(times=t, channels=ch)


def clip_sequence(
    body: BodyModel,
    clip: MotionClip,
    *,
    shape: np.ndarray | None = None,
    marker_noise: float = 0.01,
    point_noise: float = 0.003,
    points: int = 2000,
    world_rotation: np.ndarray | None = None,
    layout: str = "coco17_feet",
    seed: int = 0,
) -> SyntheticSequence:
    """The Anny body playing `clip`, with noisy markers and scans (see the module docstring)."""
    if body.name != "anny":
        raise ValueError("synthetic sequences use the Anny motions of `dynahuman_tools.synth`")
    rng = np.random.default_rng(seed)
    frames = len(clip.times)
    shape = body.default_shape().numpy() if shape is None else np.asarray(shape, np.float32)
    shape_t = torch.as_tensor(shape, dtype=torch.float32)[None]
    rest_joints = body.rest_joints(shape_t)[0].double().numpy()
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
