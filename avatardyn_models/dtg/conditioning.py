"""Motion conditioning of the DTG: posed, root-normalized normal maps of the *bare* body.

    motion = load_motion("motion.npz")            # or "walk+reach" (a `dyna synth` blend)
    normals = motion_normal_maps(body, motion, resolution=256)   # [F, 3, R, R]
    rotations = motion_root_rotations(body, motion)              # [F, 3, 3]

Training conditions on the same maps computed from the tracked (or GT) pose, not on the
texture files' `normal` layer: that layer is the normal of the *clothed* surface, so it
already shows the folds the DTG has to generate, and at sampling time only a pose exists.
Root normalization removes the global rotation and translation (see
`dynahuman_tools.body.uv_maps`), so `transl` does not change the maps.

The root rotation is kept beside them (`motion_root_rotations`): texture videos embedded
from a capture carry its *fixed* lighting, so a texel's colour follows its normal in the
capture (world) frame. On the `dyna synth` held-out jog (1.5 rad of yaw in 2 s) the
bare-body Lambert shading from world normals reproduces the per-region residual energy of
the GT textures at 32² with correlation 1.00, from root-normalized normals −0.17: without
the rotation the DTG cannot know which side of the body faces the key light.
`light_frame_normals` rotates the maps back for the backbone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.body.uv_maps import posed_normal_map
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import read_npz

_MOTION_FIX = ("pass a motion .npz with `pose` [F,J,3] axis-angle (+ optional `transl` [F,3], "
               "`shape` [S], `frames` [F]), e.g. `gt/body.npz` or `track/body.npz`, or a "
               "`dyna synth` motion name such as walk or walk+reach")


@dataclass
class Motion:
    """A pose sequence: pose [F,J,3] axis-angle, transl [F,3], shape [S] or None
    (the body's default), frames [F] frame numbers, fps, and the body model it was made
    for (None: unknown, only the joint count is checked)."""

    pose: np.ndarray
    transl: np.ndarray
    shape: np.ndarray | None
    frames: np.ndarray
    fps: float = 30.0
    body_model: str | None = None


def load_motion(source: str | Path, body=None, *, frames: int = 60, fps: float = 30.0) -> Motion:
    """A motion from an .npz file (ours: `pose` [F,J,3]; or AMASS: `poses` [F,156|165]), or
    from `dyna synth` motion names joined by '+' (Anny only; `frames` at `fps`).

    Every motion is checked before use (`check_motion`): finite values, fps > 0, matching
    lengths and, with `body`, the body model, its joint count and its shape size.
    DynaError names the file, the value and the fix.
    """
    path = Path(source)
    if path.suffix == ".npz" or path.is_file():
        motion = _motion_file(path)
    else:
        motion, path = _synth_motion(str(source), body, frames, fps), None
    check_motion(motion, path)
    if body is not None:
        check_motion_body(motion, body, path)
    return motion


def check_motion(motion: Motion, path: Path | None) -> None:
    """DynaError unless `motion` is usable: pose [F,J,3] with F ≥ 1, transl [F,3],
    frames [F], all values finite, fps finite and positive."""
    if motion.pose.ndim != 3 or motion.pose.shape[-1] != 3 or len(motion.pose) < 1:
        raise DynaError(f"`pose` has shape {motion.pose.shape}, expected [F,J,3] with F ≥ 1",
                        path=path, fix=_MOTION_FIX)
    F = len(motion.pose)
    for name, array, expected in (("transl", motion.transl, (F, 3)), ("frames", motion.frames, (F,))):
        if array.shape != expected:
            raise DynaError(f"`{name}` has shape {array.shape}, expected {list(expected)} "
                            f"(one row per `pose` frame)", path=path, fix=_MOTION_FIX)
    arrays = {"pose": motion.pose, "transl": motion.transl}
    if motion.shape is not None:
        arrays["shape"] = motion.shape
    for name, array in arrays.items():
        bad = ~np.isfinite(array)
        if bad.any():
            where = "" if name == "shape" else f", the first in frame {motion.frames[np.argwhere(bad)[0][0]]}"
            raise DynaError(f"`{name}` holds {int(bad.sum())} non-finite value(s){where}",
                            path=path, fix="pass a motion with finite values (no NaN or inf)")
    if not np.isfinite(motion.fps) or motion.fps <= 0:
        raise DynaError(f"fps is {motion.fps}, expected a positive frame rate", path=path,
                        fix="store the frame rate in `fps` (e.g. 30), or leave it out for 30")


def check_motion_body(motion: Motion, body, path: Path | None) -> None:
    """DynaError when `motion` was made for another body model than `body`: its name, its
    joint count or its shape size."""
    if motion.body_model and motion.body_model != body.name:
        raise DynaError(f"the motion is for the '{motion.body_model}' body model, not '{body.name}'",
                        path=path, fix=f"pass a {body.name} motion (or use --body {motion.body_model})")
    if motion.pose.shape[1] != body.num_joints:
        raise DynaError(f"the motion has {motion.pose.shape[1]} joints, {body.name} has "
                        f"{body.num_joints}", path=path,
                        fix=f"pass a motion of the {body.name} body model")
    if motion.shape is not None and len(motion.shape) != body.shape_dim:
        raise DynaError(f"the motion's `shape` has {len(motion.shape)} values, {body.name} takes "
                        f"{body.shape_dim}", path=path,
                        fix=f"pass {body.shape_dim} shape values, or leave `shape` out for the default")


# Arrays a motion file may hold that we read: ours, then AMASS; others are never loaded.
_MOTION_KEYS = {"pose", "transl", "shape", "frames", "fps", "body_model",
                "poses", "trans", "mocap_frame_rate", "mocap_framerate"}


def _motion_file(path: Path) -> Motion:
    if not path.is_file():
        raise DynaError("motion file not found", path=path, fix=_MOTION_FIX)
    z = read_npz(path, fix=_MOTION_FIX, keys=_MOTION_KEYS)
    if "pose" not in z and "poses" in z:
        return _amass_motion(z, path)
    if "pose" not in z:
        raise DynaError(f"motion file has no `pose` array (motion arrays found: {sorted(z)})",
                        path=path, fix=_MOTION_FIX)
    pose = _floats(z, "pose", path)
    F = len(pose) if pose.ndim else 0  # `check_motion` then refuses the shape
    transl = _floats(z, "transl", path) if "transl" in z else np.zeros((F, 3), np.float32)
    shape = _floats(z, "shape", path).reshape(-1) if "shape" in z else None
    frame_ids = _numbers(z, "frames", path).astype(np.int64) if "frames" in z else np.arange(F)
    fps = _scalar(z, "fps", path) if "fps" in z else 30.0
    body_model = str(z["body_model"]) if "body_model" in z else None
    return Motion(pose, transl, shape, frame_ids, fps, body_model)


def _numbers(z: dict, key: str, path: Path) -> np.ndarray:
    """`z[key]`, DynaError unless it holds numbers (not text, not bytes)."""
    array = z[key]
    if array.dtype.kind not in "biuf":
        raise DynaError(f"`{key}` holds {array.dtype} values, expected numbers", path=path, fix=_MOTION_FIX)
    return array


def _floats(z: dict, key: str, path: Path) -> np.ndarray:
    return _numbers(z, key, path).astype(np.float32)


def _scalar(z: dict, key: str, path: Path) -> float:
    array = _numbers(z, key, path)
    if array.size != 1:
        raise DynaError(f"`{key}` has shape {array.shape}, expected one number", path=path, fix=_MOTION_FIX)
    return float(array.reshape(()))


def _amass_motion(z: dict, path: Path) -> Motion:
    """AMASS: `poses` [F,165] (SMPL-X: 55 joints) or [F,156] (SMPL+H: 52 joints, the jaw
    and eyes then stay at rest), `trans` [F,3], `betas`, `mocap_frame_rate`; z-up meters
    like our world. Only the SMPL-X body model takes it."""
    poses = _floats(z, "poses", path)
    if poses.ndim != 2 or poses.shape[1] not in (156, 165):
        raise DynaError(f"AMASS `poses` has shape {poses.shape}, expected [F,165] (SMPL-X) or "
                        "[F,156] (SMPL+H)", path=path, fix="pass an AMASS SMPL-X (or SMPL+H) .npz")
    F = len(poses)
    pose = poses.reshape(F, -1, 3)
    if pose.shape[1] == 52:
        pose = np.concatenate([pose[:, :22], np.zeros((F, 3, 3), np.float32), pose[:, 22:]], 1)
    transl = _floats(z, "trans", path) if "trans" in z else np.zeros((F, 3), np.float32)
    rate = next((_scalar(z, k, path) for k in ("mocap_frame_rate", "mocap_framerate") if k in z), 30.0)
    return Motion(pose, transl, None, np.arange(F), rate, "smplx")


def _synth_motion(names: str, body, frames: int, fps: float) -> Motion:
    from dynahuman_tools.synth.motions import MOTIONS, anny_pose, blend_sequence

    parts = [n for n in names.split("+") if n]
    unknown = [n for n in parts if n not in MOTIONS]
    if unknown or not parts:
        raise DynaError(f"'{names}' is neither a motion file nor `dyna synth` motions "
                        f"(unknown: {unknown or names}; known: {', '.join(MOTIONS)})",
                        path=Path(names), fix=_MOTION_FIX)
    if body is None or body.name != "anny":
        raise DynaError(f"synth motions drive the Anny body, not {getattr(body, 'name', None)}",
                        path=Path(names), fix="use --body anny or pass a motion .npz")
    shape = body.default_shape()[None]
    rest = body.rest_joints(shape.to(body.dtype))[0].double().numpy()
    pose = anny_pose(blend_sequence(parts, frames, fps), body.joint_names, rest).astype(np.float32)
    return Motion(pose, np.zeros((frames, 3), np.float32), None, np.arange(frames), fps, "anny")


@torch.no_grad()
def motion_root_rotations(body, motion: Motion, *, chunk: int = 32) -> torch.Tensor:
    """[F, 3, 3] float32 world rotation of the root joint per frame (x_world = R x_root)."""
    shape = _motion_shape(body, motion)
    rots = []
    for s in range(0, len(motion.pose), chunk):
        out = body(torch.as_tensor(motion.pose[s:s + chunk]).to(body.dtype), shape,
                   torch.as_tensor(motion.transl[s:s + chunk]).to(body.dtype))
        rots.append(out.transforms[:, 0, :3, :3].float())
    return torch.cat(rots)


def light_frame_normals(normals: torch.Tensor, root_rotation: torch.Tensor) -> torch.Tensor:
    """Root-normalized normal maps [..., T, 3, R, R] → world-frame ones, given the root
    rotations [..., T, 3, 3] (zeros stay zeros)."""
    return torch.einsum("...ij,...jhw->...ihw", root_rotation.to(normals.dtype), normals)


def _motion_shape(body, motion: Motion) -> torch.Tensor:
    shape = body.default_shape() if motion.shape is None else torch.as_tensor(motion.shape)
    shape = shape.to(body.dtype).reshape(1, -1)
    if shape.shape[1] != body.shape_dim:
        raise DynaError(f"motion shape has {shape.shape[1]} parameters, {body.name} takes {body.shape_dim}",
                        path=None, fix="pass the shape of the same body model")
    if motion.pose.shape[1] != body.num_joints:
        raise DynaError(f"motion pose has {motion.pose.shape[1]} joints, {body.name} has {body.num_joints}",
                        path=None, fix="pass a pose of the same body model")
    return shape


@torch.no_grad()
def motion_normal_maps(body, motion: Motion, resolution: int, *, chunk: int = 32) -> torch.Tensor:
    """[F, 3, R, R] posed root-normalized normal maps of the bare body (zeros off-chart)."""
    tmap = TexelMap.for_body(body, resolution)
    shape = _motion_shape(body, motion)
    maps = []
    for s in range(0, len(motion.pose), chunk):
        pose = torch.as_tensor(motion.pose[s:s + chunk]).to(body.dtype)
        transl = torch.as_tensor(motion.transl[s:s + chunk]).to(body.dtype)
        out = body(pose, shape, transl)
        maps.append(posed_normal_map(out.vertices.float(), body.faces, tmap, out.transforms[:, 0].float()))
    return torch.cat(maps)
