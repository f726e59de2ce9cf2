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

The fast motions (`FAST_MOTIONS`: `arm_swing`, `kick`, `fast_turn`, `fast_jump`) reach
9–16 rad/s on some channel, as fast as or faster than the arm swing of issue 18's capture
(±35° at 2.5 Hz, 9.6 rad/s), and stay smooth: their channels are sines and raised-cosine
bumps, so a lower frame rate samples the same motion more coarsely and nothing jumps
between two frames (unlike `jump`, whose in-air pose switches on in one frame).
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


def _bump(t: np.ndarray, start: float, duration: float) -> np.ndarray:
    """Raised cosine 0 → 1 → 0 over [start, start + duration], 0 elsewhere: smooth (C¹), so
    its fastest rate, π / duration per second, is the motion's real peak speed."""
    x = (t - start) / duration
    return np.where((x > 0) & (x < 1), 0.5 - 0.5 * np.cos(2 * np.pi * x), 0.0)


SWING_HZ = 2.5
SWING_AMPLITUDE = 0.70  # rad (40°)


def arm_swing(t: np.ndarray) -> Channels:
    """Arms swinging ±40° in antiphase at 2.5 Hz (peak 11 rad/s), the forward arm's elbow
    bending 50° more, one knee then the other bending 35° at half that rate, and the root
    and spine turning with the swing (yaw ±14°, twist ±7°)."""
    ch = _neutral(t)
    w = 2 * np.pi * SWING_HZ
    swing = np.sin(w * t)
    for s, sign in (("l", 1.0), ("r", -1.0)):
        ch[f"shoulder_flex_{s}"] = sign * SWING_AMPLITUDE * swing
        ch[f"elbow_{s}"] = 0.15 + 0.87 * (0.5 + 0.5 * sign * swing)
        bend = 0.5 - 0.5 * sign * np.cos(w * t / 2)
        ch[f"hip_flex_{s}"] = 0.3 * bend
        ch[f"knee_{s}"] = 0.61 * bend
        ch[f"ankle_{s}"] = -0.15 * bend
    ch["spine_twist"] = 0.12 * swing
    ch["yaw_rate"] = 0.25 * (w / 2) * np.cos(w * t / 2)
    return ch


def kick(t: np.ndarray) -> Channels:
    """Front snap kicks, left then right, every 1.2 s: the hip flexes 83° in 0.25 s (peak
    9 rad/s) while the knee chambers and snaps straight (peak 16 rad/s), then re-chambers;
    fists up in a guard, the other arm punching forward, the trunk leaning back."""
    ch = _neutral(t)
    u = np.mod(t, 1.2)
    for s, other, start in (("l", "r", 0.05), ("r", "l", 0.65)):
        hip = _bump(u, start, 0.5)
        ch[f"hip_flex_{s}"] = 0.05 + 1.45 * hip
        ch[f"knee_{s}"] = 0.12 + 1.3 * _bump(u, start, 0.25) + 1.0 * _bump(u, start + 0.25, 0.25)
        ch[f"ankle_{s}"] = 0.4 * hip
        ch[f"shoulder_flex_{other}"] = 0.55 + 0.5 * hip
        ch["spine_flex"] = ch["spine_flex"] - 0.15 * hip
    for s in "lr":
        ch[f"shoulder_abd_{s}"] = np.full_like(t, RELAXED_ARMS + 0.3)
        ch[f"elbow_{s}"] = np.full_like(t, 1.6)
    return ch


def fast_turn(t: np.ndarray) -> Channels:
    """Half turns to the left, each in 0.65 s (yaw rate up to 9.7 rad/s) then a 0.35 s
    pause: two pivot steps per turn, the trunk leading by up to 11°, the arms lifting out."""
    ch = _neutral(t)
    u = np.mod(t, 1.0)
    turning = _bump(u, 0.1, 0.65)
    ch["yaw_rate"] = (2 * np.pi / 0.65) * turning
    ch["spine_twist"] = 0.2 * _bump(u, 0.05, 0.7)
    for s, start in (("l", 0.1), ("r", 0.45)):
        step = _bump(u, start, 0.35)
        ch[f"hip_flex_{s}"] = 0.35 * step
        ch[f"knee_{s}"] = 0.7 * step
        ch[f"shoulder_abd_{s}"] = RELAXED_ARMS + 0.45 * turning
    return ch


def fast_jump(t: np.ndarray) -> Channels:
    """A countermovement jump every second, all of it smooth: crouch with the arms swung
    back, take off at 0.42 s with the arms swinging up (peak 16 rad/s), fly 0.3 s (11 cm),
    land into a crouch and stand up. (`jump` switches its in-air pose on in one frame.)"""
    ch = _neutral(t)
    u = np.mod(t, 1.0)
    crouch, land = _bump(u, 0.0, 0.45), _bump(u, 0.70, 0.3)
    air = u - 0.42
    flight = 0.3
    ch["lift"] = np.where((air > 0) & (air < flight), 4.905 * air * (flight - air), 0.0)
    pointed = _bump(u, 0.36, 0.4)
    arms = -0.6 * crouch + 2.0 * _bump(u, 0.2, 0.55)
    for s in "lr":
        ch[f"hip_flex_{s}"] = 0.05 + 1.0 * crouch + 0.7 * land
        ch[f"knee_{s}"] = 0.1 + 1.3 * crouch + 0.9 * land
        ch[f"ankle_{s}"] = -0.45 * crouch - 0.3 * land + 0.4 * pointed
        ch[f"shoulder_flex_{s}"] = arms
        ch[f"elbow_{s}"] = 0.15 + 0.3 * crouch
    ch["spine_flex"] = 0.35 * crouch + 0.25 * land
    return ch


MOTIONS: dict[str, Callable[[np.ndarray], Channels]] = {
    "walk": walk, "jog": jog, "squat": squat, "arm_raise": arm_raise, "wave": wave,
    "turn": turn, "jump": jump, "reach": reach, "stand": stand,
    "arm_swing": arm_swing, "kick": kick, "fast_turn": fast_turn, "fast_jump": fast_jump,
}
# The fast motions of the `fast*` presets: at least as fast as a real capture on which
# tracking failed (issue 18: arms ±35° at 2.5 Hz).
FAST_MOTIONS = ("arm_swing", "kick", "fast_turn", "fast_jump")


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
