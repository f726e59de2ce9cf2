"""Procedural motions as functions of time, turned into body-model poses.

A motion is a set of anatomical *channels* (radians) sampled at any times: hip/knee/ankle
flexion, hip abduction, shoulder flexion/abduction, elbow flexion, spine flexion/twist/side
bend, neck flexion, plus root channels (yaw rate, forward speed, extra height). Channels of
a sequence of motions are cross-faded with a smoothstep, then mapped to per-joint
axis-angles in the body model's convention (world-aligned axes of the reference skeleton,
see `BodyModel`): with Anny's canonical frame (Z up, facing −Y, left at +X)

- flexion of a limb with rest direction d turns its distal end forward, about
  `normalize(d × forward)` (knee flexion uses the opposite sign: the foot goes back);
- abduction turns a left limb outwards about −Y (a right one about +Y);
- twist/yaw is about +Z.

Shoulder abduction is relative to the rest pose: Anny's zero pose is an A-pose with the
arms ~47° below horizontal, so a relaxed stance uses about −0.65 rad.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

Channels = dict[str, np.ndarray]

BODY_CHANNELS = (
    "hip_flex_l", "hip_flex_r", "hip_abd_l", "hip_abd_r", "knee_l", "knee_r",
    "ankle_l", "ankle_r", "shoulder_flex_l", "shoulder_flex_r", "shoulder_abd_l",
    "shoulder_abd_r", "elbow_l", "elbow_r", "spine_flex", "spine_twist", "spine_side",
    "neck_flex",
)
ROOT_CHANNELS = ("yaw_rate", "speed", "lift")
RELAXED_ARMS = -0.65

# Anny bones that carry each joint's rotation; spine rotations are spread over 4 bones.
ANNY_JOINTS = {
    "hip_l": "upperleg01.L", "hip_r": "upperleg01.R", "knee_l": "lowerleg01.L",
    "knee_r": "lowerleg01.R", "ankle_l": "foot.L", "ankle_r": "foot.R",
    "shoulder_l": "upperarm01.L", "shoulder_r": "upperarm01.R",
    "elbow_l": "lowerarm01.L", "elbow_r": "lowerarm01.R", "neck": "neck01",
}
ANNY_SPINE = ("spine04", "spine03", "spine02", "spine01")
# The child joint that gives each limb joint's rest direction.
ANNY_LIMB_CHILD = {
    "hip_l": "lowerleg01.L", "hip_r": "lowerleg01.R", "knee_l": "foot.L", "knee_r": "foot.R",
    "shoulder_l": "lowerarm01.L", "shoulder_r": "lowerarm01.R",
    "elbow_l": "wrist.L", "elbow_r": "wrist.R",
}
FORWARD = np.array([0.0, -1.0, 0.0])
UP = np.array([0.0, 0.0, 1.0])


def _neutral(t: np.ndarray) -> Channels:
    ch = {name: np.zeros_like(t) for name in BODY_CHANNELS + ROOT_CHANNELS}
    ch["shoulder_abd_l"] = ch["shoulder_abd_r"] = np.full_like(t, RELAXED_ARMS)
    ch["elbow_l"] = ch["elbow_r"] = np.full_like(t, 0.15)
    return ch


def stand(t: np.ndarray) -> Channels:
    """Standing still in the A-pose (every channel zero): a static avatar's identity capture,
    with the arms away from the body so the sides are seen."""
    return {name: np.zeros_like(t) for name in BODY_CHANNELS + ROOT_CHANNELS}


def _gait(t: np.ndarray, cadence: float, scale: float, speed: float, radius: float) -> Channels:
    """A walking/jogging cycle on a circle of `radius` meters (turning left)."""
    ch = _neutral(t)
    w = 2 * np.pi * cadence
    for side, phase in (("l", 0.0), ("r", np.pi)):
        p = w * t + phase
        other = "r" if side == "l" else "l"
        ch[f"hip_flex_{side}"] = scale * (0.12 + 0.38 * np.sin(p))
        ch[f"knee_{side}"] = scale * (0.12 + 0.55 * np.clip(np.sin(p - 1.3), 0, None) ** 1.5 * 1.8)
        ch[f"ankle_{side}"] = scale * 0.15 * np.sin(p - 0.5)
        ch[f"shoulder_flex_{other}"] = scale * 0.32 * np.sin(p)
        ch[f"elbow_{side}"] = 0.25 + scale * (0.2 + 0.12 * np.sin(p + np.pi))
    ch["spine_twist"] = 0.07 * scale * np.sin(w * t)
    ch["spine_flex"] = np.full_like(t, 0.05 * scale)
    ch["lift"] = 0.015 * scale * np.cos(2 * w * t)
    ch["speed"] = np.full_like(t, speed)
    ch["yaw_rate"] = np.full_like(t, speed / radius)
    return ch


def walk(t: np.ndarray) -> Channels:
    return _gait(t, cadence=0.9, scale=1.0, speed=0.8, radius=0.9)


def jog(t: np.ndarray) -> Channels:
    ch = _gait(t, cadence=1.35, scale=1.6, speed=1.5, radius=1.0)
    ch["elbow_l"] = ch["elbow_l"] + 0.9
    ch["elbow_r"] = ch["elbow_r"] + 0.9
    return ch


def squat(t: np.ndarray) -> Channels:
    ch = _neutral(t)
    depth = 0.5 - 0.5 * np.cos(2 * np.pi * t / 2.4)
    for s in "lr":
        ch[f"hip_flex_{s}"] = 1.5 * depth
        ch[f"knee_{s}"] = 1.9 * depth
        ch[f"ankle_{s}"] = -0.55 * depth
        ch[f"hip_abd_{s}"] = 0.15 * depth
        ch[f"shoulder_flex_{s}"] = 1.3 * depth
        ch[f"shoulder_abd_{s}"] = RELAXED_ARMS + 0.45 * depth
    ch["spine_flex"] = 0.35 * depth
    return ch


def arm_raise(t: np.ndarray) -> Channels:
    ch = _neutral(t)
    up = 0.5 - 0.5 * np.cos(2 * np.pi * t / 3.0)
    for s in "lr":
        ch[f"shoulder_abd_{s}"] = RELAXED_ARMS + 2.1 * up
        ch[f"elbow_{s}"] = 0.15 + 0.2 * up
    ch["spine_flex"] = -0.06 * up
    return ch


def wave(t: np.ndarray) -> Channels:
    ch = _neutral(t)
    ch["shoulder_abd_r"] = np.full_like(t, 1.25)
    ch["shoulder_flex_r"] = 0.3 + 0.25 * np.sin(2 * np.pi * 1.6 * t)
    ch["elbow_r"] = 1.0 + 0.45 * np.sin(2 * np.pi * 1.6 * t + 0.5)
    ch["spine_side"] = -0.05 * np.sin(2 * np.pi * 1.6 * t)
    ch["neck_flex"] = np.full_like(t, -0.08)
    return ch


def turn(t: np.ndarray) -> Channels:
    ch = _neutral(t)
    w = 2 * np.pi * 1.1
    for s, phase in (("l", 0.0), ("r", np.pi)):
        step = np.clip(np.sin(w * t + phase), 0, None)
        ch[f"hip_flex_{s}"] = 0.3 * step
        ch[f"knee_{s}"] = 0.55 * step
    ch["spine_twist"] = 0.12 * np.sin(2 * np.pi * t / 2.5)
    ch["yaw_rate"] = np.full_like(t, 1.6)
    return ch


def jump(t: np.ndarray) -> Channels:
    """Crouch, take off, fly ~0.3 s, land and recover, every 1.6 s."""
    ch = _neutral(t)
    period, flight = 1.6, 0.32
    u = np.mod(t, period)
    crouch = np.exp(-(((u - 0.45) / 0.16) ** 2)) + 0.8 * np.exp(-(((u - 1.05) / 0.14) ** 2))
    air_t = u - 0.6
    in_air = (air_t > 0) & (air_t < flight)
    ch["lift"] = np.where(in_air, 4.9 * air_t * (flight - air_t), 0.0)
    for s in "lr":
        ch[f"hip_flex_{s}"] = 1.0 * crouch + 0.15 * in_air
        ch[f"knee_{s}"] = 1.35 * crouch + 0.2 * in_air
        ch[f"ankle_{s}"] = -0.45 * crouch + 0.35 * in_air
        ch[f"shoulder_flex_{s}"] = -0.5 * crouch + 1.6 * in_air
        ch[f"elbow_{s}"] = 0.15 + 0.4 * crouch
    ch["spine_flex"] = 0.3 * crouch
    return ch


def reach(t: np.ndarray) -> Channels:
    ch = _neutral(t)
    cycle = 2 * np.pi * t / 3.2
    left = np.clip(np.sin(cycle), 0, None)
    right = np.clip(-np.sin(cycle), 0, None)
    for s, amount in (("l", left), ("r", right)):
        ch[f"shoulder_flex_{s}"] = 1.5 * amount
        ch[f"shoulder_abd_{s}"] = RELAXED_ARMS + 0.35 * amount
        ch[f"elbow_{s}"] = 0.15 + 0.1 * amount
        ch[f"hip_flex_{s}"] = 0.3 * (left + right)
        ch[f"knee_{s}"] = 0.25 * (left + right)
    ch["spine_flex"] = 0.55 * (left + right)
    ch["spine_twist"] = 0.25 * (right - left)
    return ch


MOTIONS: dict[str, Callable[[np.ndarray], Channels]] = {
    "walk": walk, "jog": jog, "squat": squat, "arm_raise": arm_raise, "wave": wave,
    "turn": turn, "jump": jump, "reach": reach, "stand": stand,
}


@dataclass(frozen=True)
class MotionClip:
    """Per-frame motion: channels [F] each, plus the frame times [F] in seconds."""

    times: np.ndarray
    channels: Channels


def blend_sequence(names: Sequence[str], frames: int, fps: float, fade: float = 0.5) -> MotionClip:
    """Play `names` one after another over `frames` frames, cross-fading `fade` seconds.

    Each motion gets an equal share of the duration and its own local clock, so a motion
    always starts from its phase 0 (e.g. a squat starts standing).
    """
    unknown = [n for n in names if n not in MOTIONS]
    if unknown or not names:
        raise ValueError(f"unknown motion(s) {unknown or names}; choose from {sorted(MOTIONS)}")
    t = np.arange(frames, dtype=np.float64) / fps
    duration = max(frames / fps, 1e-6)
    share = duration / len(names)
    starts = np.arange(len(names)) * share
    weights = np.stack([_window(t, s, s + share, fade, i == 0, i == len(names) - 1)
                        for i, s in enumerate(starts)])
    weights /= weights.sum(0, keepdims=True)
    out = {k: np.zeros_like(t) for k in BODY_CHANNELS + ROOT_CHANNELS}
    for w, s, name in zip(weights, starts, names):
        ch = MOTIONS[name](np.maximum(t - s + fade / 2, 0.0))
        for k in out:
            out[k] += w * ch[k]
    return MotionClip(times=t, channels=out)


def _window(t, start, end, fade, first, last) -> np.ndarray:
    """Smoothstep rise at `start` and fall at `end` (open ends for the first/last clip)."""
    def smooth(x):
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3 - 2 * x)

    rise = np.ones_like(t) if first else smooth((t - start + fade / 2) / fade)
    fall = np.ones_like(t) if last else 1 - smooth((t - end + fade / 2) / fade)
    return np.maximum(rise * fall, 1e-9)


def flexion_axis(direction: np.ndarray) -> np.ndarray:
    """[3] the axis that turns a limb of rest `direction` forward (its distal end to −Y)."""
    axis = np.cross(direction, FORWARD)
    return axis / np.linalg.norm(axis)


def anny_rest_directions(joint_names: Sequence[str], rest_joints: np.ndarray) -> dict[str, np.ndarray]:
    """Unit rest direction of each limb joint (hip, knee, shoulder, elbow), [3] each."""
    idx = {n: i for i, n in enumerate(joint_names)}
    out = {}
    for joint, child in ANNY_LIMB_CHILD.items():
        d = rest_joints[idx[child]] - rest_joints[idx[ANNY_JOINTS[joint]]]
        out[joint] = d / np.linalg.norm(d)
    return out


def joint_rotvecs(ch: Channels, directions: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Channels → {joint: [F, 3] world-axis rotation vector} (limbs, spine per bone, neck)."""
    x, y, z = np.eye(3)
    rot: dict[str, np.ndarray] = {}

    def rv(axis, angle):
        return angle[:, None] * axis[None]

    for s, abd_axis in (("l", -y), ("r", y)):
        hip = Rotation.from_rotvec(rv(flexion_axis(directions[f"hip_{s}"]), ch[f"hip_flex_{s}"]))
        hip = Rotation.from_rotvec(rv(abd_axis, ch[f"hip_abd_{s}"])) * hip
        rot[f"hip_{s}"] = hip.as_rotvec()
        rot[f"knee_{s}"] = rv(-flexion_axis(directions[f"knee_{s}"]), ch[f"knee_{s}"])
        rot[f"ankle_{s}"] = rv(x, -ch[f"ankle_{s}"])
        sh = Rotation.from_rotvec(rv(abd_axis, ch[f"shoulder_abd_{s}"]))
        sh = Rotation.from_rotvec(rv(flexion_axis(directions[f"shoulder_{s}"]),
                                     ch[f"shoulder_flex_{s}"])) * sh
        rot[f"shoulder_{s}"] = sh.as_rotvec()
        rot[f"elbow_{s}"] = rv(flexion_axis(directions[f"elbow_{s}"]), ch[f"elbow_{s}"])
    n = len(ANNY_SPINE)
    spine = (Rotation.from_rotvec(rv(z, ch["spine_twist"] / n))
             * Rotation.from_rotvec(rv(y, ch["spine_side"] / n))
             * Rotation.from_rotvec(rv(x, ch["spine_flex"] / n)))
    rot["spine"] = spine.as_rotvec()
    rot["neck"] = rv(x, ch["neck_flex"])
    return rot


def root_trajectory(clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    """Integrate yaw rate and forward speed: (yaw [F] radians, horizontal position [F, 3]).

    The subject starts at the origin facing −Y; position uses the midpoint rule so the
    path does not depend on the frame rate beyond discretisation.
    """
    t = clip.times
    dt = np.diff(t, prepend=t[:1])
    yaw = np.cumsum(clip.channels["yaw_rate"] * dt)
    heading = yaw - 0.5 * clip.channels["yaw_rate"] * dt
    forward = np.stack([np.sin(heading), -np.cos(heading), np.zeros_like(heading)], -1)
    position = np.cumsum(forward * (clip.channels["speed"] * dt)[:, None], axis=0)
    return yaw, position


def anny_pose(clip: MotionClip, joint_names: Sequence[str], rest_joints: np.ndarray) -> np.ndarray:
    """[F, J, 3] Anny axis-angle pose of a clip: joint rotations + root yaw."""
    idx = {n: i for i, n in enumerate(joint_names)}
    rot = joint_rotvecs(clip.channels, anny_rest_directions(joint_names, rest_joints))
    pose = np.zeros((len(clip.times), len(joint_names), 3))
    for joint, bone in ANNY_JOINTS.items():
        pose[:, idx[bone]] = rot[joint]
    for bone in ANNY_SPINE:
        pose[:, idx[bone]] = rot["spine"]
    yaw, _ = root_trajectory(clip)
    pose[:, idx["root"], 2] = yaw
    return pose
