"""Pose- and velocity-dependent cloth wrinkles as canonical per-vertex displacements.

Each fold region sits at a joint (elbows, shoulders, spine/waist, hips, knees). Around it,
a vertex has a coordinate `s` along the limb axis and an azimuth `φ` about it (φ = 0 on the
inner side of flexion). The fold pattern is

    (1 − |b|) cos(k s + ψ0) + |b| cos(k s + 2 sign(b) φ + ψ1)

— rings across the limb that turn into helical folds as `b` grows — weighted towards the
inner side, windowed along the axis, and multiplied by the subject's garment mask (smoothed
over the mesh so folds fade out at hems). Two first-order low-pass states per region drive
it: the amplitude follows the normalised joint angle plus a share of its angular speed
(time constant `TAU_AMPLITUDE`), and `b` follows the signed angular velocity (time constant
`TAU_ORIENTATION`). So the same pose reached at different speeds, or just after a fast
move, shows different cloth. The wavelength is 5–7 cm (Anny's vertices are ~1–2 cm
apart), displacements stay within ±1.5 cm. The displacement is along the canonical (rest)
vertex normal and is exactly what `BodyModel.forward(..., displacement=d)` consumes; a
constant 3 mm loose-fit offset over the garments is included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from dynahuman_tools.synth.motions import RELAXED_ARMS, MotionClip

TAU_AMPLITUDE = 0.12  # s
TAU_ORIENTATION = 0.22  # s
SPEED_SHARE = 0.08  # s: angular speed (rad/s) × this adds to the normalised angle
OMEGA_SCALE = 3.0  # rad/s at which folds are ~76% helical
LOOSE_FIT = 0.003  # m
MAX_DISPLACEMENT = 0.015  # m


@dataclass(frozen=True)
class FoldRegion:
    """One fold region: the joint, its limb axis and the channel that drives it."""

    name: str
    joint: str
    child: str
    side: float  # +1 left (x > 0), −1 right, 0 both
    parts: tuple[str, ...]
    sigma: float  # m, window half-width along the axis
    radius: float  # m, radial extent before the window falls off
    amplitude: float  # m
    max_angle: float  # rad that counts as "fully flexed"


REGIONS = (
    FoldRegion("elbow_l", "lowerarm01.L", "wrist.L", 1, ("upperarm", "lowerarm"), 0.07, 0.07, 0.008, 2.0),
    FoldRegion("elbow_r", "lowerarm01.R", "wrist.R", -1, ("upperarm", "lowerarm"), 0.07, 0.07, 0.008, 2.0),
    FoldRegion("shoulder_l", "upperarm01.L", "lowerarm01.L", 1, ("upperarm", "torso"), 0.09, 0.09, 0.007, 2.0),
    FoldRegion("shoulder_r", "upperarm01.R", "lowerarm01.R", -1, ("upperarm", "torso"), 0.09, 0.09, 0.007, 2.0),
    FoldRegion("spine", "spine03", "spine01", 0, ("torso", "pelvis"), 0.12, 0.22, 0.010, 0.6),
    FoldRegion("hip_l", "upperleg01.L", "lowerleg01.L", 1, ("pelvis", "thigh"), 0.10, 0.10, 0.008, 1.5),
    FoldRegion("hip_r", "upperleg01.R", "lowerleg01.R", -1, ("pelvis", "thigh"), 0.10, 0.10, 0.008, 1.5),
    FoldRegion("knee_l", "lowerleg01.L", "foot.L", 1, ("thigh", "shin"), 0.08, 0.08, 0.009, 2.0),
    FoldRegion("knee_r", "lowerleg01.R", "foot.R", -1, ("thigh", "shin"), 0.08, 0.08, 0.009, 2.0),
)


def region_drivers(clip: MotionClip) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{region: (angle [F] rad ≥ 0, signed angular velocity [F] rad/s)} from the channels."""
    ch, t = clip.channels, clip.times
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0

    def rate(x):
        return np.gradient(x, dt) if len(x) > 1 else np.zeros_like(x)

    out = {}
    for s in "lr":
        out[f"elbow_{s}"] = (np.abs(ch[f"elbow_{s}"]), rate(ch[f"elbow_{s}"]))
        raise_ = ch[f"shoulder_abd_{s}"] - RELAXED_ARMS
        out[f"shoulder_{s}"] = (np.hypot(raise_, ch[f"shoulder_flex_{s}"]),
                                rate(raise_) + rate(ch[f"shoulder_flex_{s}"]))
        out[f"hip_{s}"] = (np.abs(ch[f"hip_flex_{s}"]), rate(ch[f"hip_flex_{s}"]))
        out[f"knee_{s}"] = (np.abs(ch[f"knee_{s}"]), rate(ch[f"knee_{s}"]))
    out["spine"] = (np.hypot(ch["spine_flex"], ch["spine_side"]),
                    rate(ch["spine_flex"]) + rate(ch["spine_twist"]))
    return out


def low_pass(x: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """First-order low-pass y' = (x − y)/τ, exact for piecewise-constant input; y0 = x0."""
    alpha = 1.0 - np.exp(-dt / tau)
    y = np.empty_like(x)
    state = x[0]
    for i, v in enumerate(x):
        state = state + alpha * (v - state)
        y[i] = state
    return y


def cloth_states(clip: MotionClip) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{region: (amplitude state [F] in ~[0, 1.2], orientation b [F] in (−1, 1))}."""
    t = clip.times
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    drivers = region_drivers(clip)
    states = {}
    for r in REGIONS:
        angle, velocity = drivers[r.name]
        target = np.clip(angle / r.max_angle + SPEED_SHARE * np.abs(velocity), 0.0, 1.2)
        amp = low_pass(target, dt, TAU_AMPLITUDE)
        b = np.tanh(low_pass(velocity, dt, TAU_ORIENTATION) / OMEGA_SCALE)
        states[r.name] = (amp, b)
    return states


def smooth_mask(mask: np.ndarray, faces: np.ndarray, iterations: int = 6) -> np.ndarray:
    """[V] mask averaged over mesh neighbours `iterations` times (soft garment edges)."""
    V = len(mask)
    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]])
    A = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(V, V)).tocsr()
    A.data[:] = 1.0
    A = A + sp.identity(V, format="csr")
    A = sp.diags(1.0 / np.asarray(A.sum(1)).ravel()) @ A
    m = mask.astype(np.float64)
    for _ in range(iterations):
        m = A @ m
    return m


@dataclass
class FoldBasis:
    """Per-vertex fold geometry of every region: window w, along-axis s and azimuth φ."""

    window: np.ndarray  # [R, V]
    s: np.ndarray  # [R, V]
    phi: np.ndarray  # [R, V]
    wavenumber: np.ndarray  # [R]
    phase: np.ndarray  # [R, 2]


def fold_basis(
    rest_vertices: np.ndarray,
    rest_joints: dict[str, np.ndarray],
    parts: dict[str, np.ndarray],
    garment: np.ndarray,
    rng: np.random.Generator,
) -> FoldBasis:
    """Fold coordinates of the rest mesh [V, 3] for all `REGIONS`.

    rest_joints: joint name → [3]; parts: part group → [V] membership; garment: [V] smooth
    garment mask in [0, 1].
    """
    p = rest_vertices.astype(np.float64)
    forward = np.array([0.0, -1.0, 0.0])
    window, s_all, phi_all = [], [], []
    for r in REGIONS:
        c = rest_joints[r.joint]
        d = rest_joints[r.child] - c
        d /= np.linalg.norm(d)
        if r.name.startswith("knee"):
            inner = -forward  # the fold gathers behind the knee
        elif r.name == "spine":
            inner = forward
        else:
            inner = forward - (forward @ d) * d
        inner = inner - (inner @ d) * d
        inner /= np.linalg.norm(inner)
        third = np.cross(d, inner)
        rel = p - c
        s = rel @ d
        radial = rel - s[:, None] * d
        r_len = np.linalg.norm(radial, axis=1)
        phi = np.arctan2(radial @ third, radial @ inner)
        w = np.exp(-((s / r.sigma) ** 2)) * np.exp(-(np.maximum(r_len - r.radius, 0) / 0.04) ** 2)
        w *= np.clip(sum(parts[g] for g in r.parts), 0.0, 1.0)
        if r.side:
            w *= 1.0 / (1.0 + np.exp(-r.side * p[:, 0] / 0.015))
        window.append(w * garment * (0.35 + 0.65 * (0.5 + 0.5 * np.cos(phi))))
        s_all.append(s)
        phi_all.append(phi)
    wavelength = rng.uniform(0.05, 0.07, size=len(REGIONS))
    return FoldBasis(window=np.stack(window), s=np.stack(s_all), phi=np.stack(phi_all),
                     wavenumber=2 * np.pi / wavelength,
                     phase=rng.uniform(0, 2 * np.pi, size=(len(REGIONS), 2)))


def cloth_displacements(
    basis: FoldBasis,
    states: dict[str, tuple[np.ndarray, np.ndarray]],
    rest_normals: np.ndarray,
    garment: np.ndarray,
) -> np.ndarray:
    """[F, V, 3] float32 canonical displacements (loose fit + folds) along the rest normals."""
    n_frames = len(next(iter(states.values()))[0])
    height = np.tile(LOOSE_FIT * garment, (n_frames, 1))
    for i, r in enumerate(REGIONS):
        amp, b = states[r.name]
        ks = basis.wavenumber[i] * basis.s[i]
        rings = np.cos(ks + basis.phase[i, 0])
        helix = np.cos(ks[None] + 2 * np.sign(b)[:, None] * basis.phi[i][None] + basis.phase[i, 1])
        pattern = (1 - np.abs(b))[:, None] * rings[None] + np.abs(b)[:, None] * helix
        height += r.amplitude * (0.15 + amp)[:, None] * basis.window[i][None] * pattern
    height = np.clip(height, -MAX_DISPLACEMENT, MAX_DISPLACEMENT)
    return (height[..., None] * rest_normals[None]).astype(np.float32)
