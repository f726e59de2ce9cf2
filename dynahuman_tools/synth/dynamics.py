"""Synthetic cloth: fold height fields driven by pose, velocity and a hidden cloth state.

The garment surface is the body surface pushed out along its rest normal by a constant
loose fit plus a *fold height field* h (meters, > 0 outwards, exactly 0 on skin), and, on
loose parts, a swing displacement. Everything is a function of the canonical (rest)
surface point, so h can be evaluated wherever the surface is sampled.

Fold regions (`REGIONS`), each a window on the garment around a joint:

- *compression* folds where a joint bends (elbows, knees, hips, the waist, the armpits):
  folds across the limb axis on the inner side of the bend. Around the joint a point has
  an along-axis coordinate `s` and an azimuth `φ` (φ = 0 on the inner side); the phase is
  θ = k (s − o) + ψ + wobble, the pattern (1 − |b|) G(θ) + |b| G(θ + 2 sign(b) φ) — rings
  that turn helical when the joint moves fast (`b` follows the angular velocity). G is a
  three-harmonic profile with narrow valleys (−1) and broad ridges (+0.52), like buckled
  fabric; valleys up to `depth` × 1.35 ≈ 1.8–2.3 cm deep, peak to valley up to ~3.5 cm.
- *tension* folds running diagonally across the torso from a lifted arm's armpit to the
  opposite hip (a symmetric sinusoid across the diagonal), once the arm is lifted more
  than `TENSION_ONSET`.
- *twist*: helical folds around the torso when the spine twists, cos(k s + n φ + ψ) with
  an integer n (continuous around the body), its handedness the twist's sign.

Drive: a first-order low pass of the normalised joint angle plus a share of its angular
speed (`TAU_AMPLITUDE`) sets the amplitude, a slower one of the signed velocity the
helicity (`TAU_ORIENTATION`): the same pose reached at different speeds shows different
cloth. Compression folds keep a small base amplitude when relaxed; tension folds vanish.

Hidden cloth state (`ClothState`, from its own seed): per region, the fold phase ψ, the
wavelength λ (3–8 cm; with the window it sets the fold count) and the window's offset o
along the axis follow Ornstein–Uhlenbeck walks with a 1 s time constant (exact in
seconds, whatever the frame rate); static value noise bends the fold lines ("wobble") and
modulates their depth along them ("patchiness": folds fade in and out, some break up).
The same pose history with another cloth seed gives different, equally plausible folds;
the body itself does not change.

Resolution. Anny's vertices are 1–2 cm apart, too coarse for 3 cm folds, so h is
evaluated at two sampling densities: at texel resolution for shading (`synth.wrinkles`
builds normal and cavity atlases from it) and at the vertices for geometry. Each harmonic
of each region is band-limited to its sampling: multiplied by exp(−(m k σ)² / 2), the
response of a Gaussian of width σ = `MESH_BLUR` × local edge length (vertices) or
`TEXEL_BLUR` × texel size (texels). So the mesh carries the folds it can resolve
(silhouettes, the GT mesh) without aliasing, and the texel field carries the rest.

Loose parts: a shirt's lowest 12 cm and a dress's skirt (hip to hem) swing like a damped
pendulum (1 Hz, ζ = 0.25) driven by the root's horizontal acceleration, and a skirt's hem
lags the thighs (the same oscillator filters the hip flexion). These displacements are
tangential, a pure function of the motion, and part of the mesh only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from dynahuman_tools.synth.garments import GROUPS, Subject, ValueNoise
from dynahuman_tools.synth.motions import RELAXED_ARMS, MotionClip

TAU_AMPLITUDE = 0.12  # s
TAU_ORIENTATION = 0.22  # s
SPEED_SHARE = 0.08  # s: angular speed (rad/s) × this adds to the normalised angle
OMEGA_SCALE = 3.0  # rad/s at which folds are ~76% helical
BASE_DRIVE = 0.15  # compression folds of relaxed cloth, as a share of full flexion
LOOSE_FIT = 0.003  # m
MAX_FOLD = 0.03  # m, |h| never exceeds this
MAX_SWING = 0.04  # m
MAX_DISPLACEMENT = LOOSE_FIT + MAX_FOLD + MAX_SWING  # m, bound of every vertex displacement
PROFILE = (1.0, 0.35, 0.12)  # harmonic weights of the compression fold profile G
TAU_CLOTH = 1.0  # s, time constant of the hidden state's random walks
PHASE_WANDER = 1.2  # rad, stationary std of the fold phase walk
WAVELENGTH_WANDER = 0.2  # stationary std of log wavelength
OFFSET_WANDER = 0.02  # m, stationary std of the window offset
WAVELENGTH_RANGE = (0.03, 0.08)  # m
WOBBLE = 3.0  # rad, peak-to-peak phase bend of fold lines
WOBBLE_SCALE = 0.09  # m, feature size of the wobble noise (two octaves)
PATCH_SCALE = 0.06  # m, feature size of the depth modulation along the folds
PATCH_FLOOR = 0.15  # the shallowest a fold gets, as a share of its depth
MESH_BLUR = 0.75  # × mean incident edge length
TEXEL_BLUR = 0.5  # × texel edge length
SWING_HZ, SWING_DAMPING = 1.0, 0.25
SHIRT_TAIL = 0.12  # m above the shirt hem that swings
TENSION_ONSET = 0.6  # rad of arm lift before the torso's fabric is pulled taut


@dataclass(frozen=True)
class FoldRegion:
    """One fold region: its kind, centre joint and axis, extent, depth and drive scale."""

    name: str
    kind: str  # "compression" | "tension" | "twist"
    joint: str
    child: str  # the axis points to this joint (tension: the diagonal's far end)
    side: float  # +1 left (x > 0), −1 right, 0 both
    parts: tuple[str, ...]
    sigma: float  # m, window half-width along the axis (tension: along the diagonal)
    radius: float  # m, radial extent (tension: half-width across the diagonal)
    depth: float  # m, valley depth at full drive
    max_angle: float  # rad that counts as full drive
    wavelength: tuple[float, float]  # m, range of the sequence's mean wavelength


def _compression(name, joint, child, side, parts, sigma, radius, depth, max_angle, wavelength):
    return FoldRegion(name, "compression", joint, child, side, parts, sigma, radius, depth,
                      max_angle, wavelength)


REGIONS = (
    _compression("elbow_l", "lowerarm01.L", "wrist.L", 1, ("upperarm", "lowerarm"), 0.065, 0.07,
                 0.017, 2.0, (0.035, 0.055)),
    _compression("elbow_r", "lowerarm01.R", "wrist.R", -1, ("upperarm", "lowerarm"), 0.065, 0.07,
                 0.017, 2.0, (0.035, 0.055)),
    _compression("shoulder_l", "upperarm01.L", "lowerarm01.L", 1, ("upperarm", "torso"), 0.08,
                 0.09, 0.013, 2.0, (0.04, 0.06)),
    _compression("shoulder_r", "upperarm01.R", "lowerarm01.R", -1, ("upperarm", "torso"), 0.08,
                 0.09, 0.013, 2.0, (0.04, 0.06)),
    _compression("spine", "spine03", "spine01", 0, ("torso", "pelvis"), 0.10, 0.22, 0.017, 0.6,
                 (0.045, 0.07)),
    _compression("hip_l", "upperleg01.L", "lowerleg01.L", 1, ("pelvis", "thigh"), 0.09, 0.10,
                 0.013, 1.5, (0.045, 0.07)),
    _compression("hip_r", "upperleg01.R", "lowerleg01.R", -1, ("pelvis", "thigh"), 0.09, 0.10,
                 0.013, 1.5, (0.045, 0.07)),
    _compression("knee_l", "lowerleg01.L", "foot.L", 1, ("thigh", "shin"), 0.075, 0.08, 0.017,
                 2.0, (0.04, 0.065)),
    _compression("knee_r", "lowerleg01.R", "foot.R", -1, ("thigh", "shin"), 0.075, 0.08, 0.017,
                 2.0, (0.04, 0.065)),
    FoldRegion("tension_l", "tension", "upperarm01.L", "upperleg01.R", 0, ("torso", "pelvis"),
               0.20, 0.11, 0.010, 1.4, (0.05, 0.08)),
    FoldRegion("tension_r", "tension", "upperarm01.R", "upperleg01.L", 0, ("torso", "pelvis"),
               0.20, 0.11, 0.010, 1.4, (0.05, 0.08)),
    FoldRegion("twist", "twist", "spine02", "spine04", 0, ("torso", "pelvis"), 0.14, 0.0, 0.010,
               0.3, (0.05, 0.08)),
)
TORSO_RADIUS = 0.14  # m: twist folds run at ~45° for this radius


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
        lift = np.hypot(np.maximum(raise_, 0.0), np.maximum(ch[f"shoulder_flex_{s}"], 0.0))
        lift = np.maximum(lift - TENSION_ONSET, 0.0)  # an arm swinging while walking pulls no folds
        out[f"tension_{s}"] = (lift, rate(lift))
        out[f"hip_{s}"] = (np.abs(ch[f"hip_flex_{s}"]), rate(ch[f"hip_flex_{s}"]))
        out[f"knee_{s}"] = (np.abs(ch[f"knee_{s}"]), rate(ch[f"knee_{s}"]))
    out["spine"] = (np.hypot(ch["spine_flex"], ch["spine_side"]),
                    rate(ch["spine_flex"]) + rate(ch["spine_twist"]))
    out["twist"] = (np.abs(ch["spine_twist"]), rate(ch["spine_twist"]))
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
    """{region: (amplitude state [F] in ~[0, 1.2], orientation b [F] in (−1, 1))}.

    For compression regions b is the helicity (from the angular velocity), for the twist
    the handedness (from the twist angle), for tension regions 0.
    """
    t = clip.times
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    drivers = region_drivers(clip)
    states = {}
    for r in REGIONS:
        angle, velocity = drivers[r.name]
        target = np.clip(angle / r.max_angle + SPEED_SHARE * np.abs(velocity), 0.0, 1.2)
        amp = low_pass(target, dt, TAU_AMPLITUDE)
        if r.kind == "compression":
            b = np.tanh(low_pass(velocity, dt, TAU_ORIENTATION) / OMEGA_SCALE)
        elif r.kind == "twist":
            b = np.tanh(low_pass(clip.channels["spine_twist"], dt, TAU_AMPLITUDE) / 0.02)
        else:
            b = np.zeros_like(amp)
        states[r.name] = (amp, b)
    return states


def ou_walks(times: np.ndarray, rng: np.random.Generator, count: int, tau: float) -> np.ndarray:
    """[count, F] Ornstein–Uhlenbeck paths of unit stationary variance and time constant
    `tau` seconds, sampled exactly at `times` (so their statistics do not depend on fps)."""
    noise = rng.standard_normal((count, len(times)))
    z = np.empty_like(noise)
    z[:, 0] = noise[:, 0]
    decay = np.exp(-np.diff(times) / tau)
    for i, a in enumerate(decay, start=1):
        z[:, i] = a * z[:, i - 1] + np.sqrt(1.0 - a * a) * noise[:, i]
    return z


@dataclass
class ClothState:
    """The hidden cloth state of one sequence, per region (`REGIONS` order) and frame."""

    phase: np.ndarray  # [R, F] rad, ψ
    wavelength: np.ndarray  # [R, F] m, λ
    offset: np.ndarray  # [R, F] m, o: shift of the fold window along its axis
    twist_count: int  # n of the twist folds (folds around the torso)
    noise: ValueNoise  # the static wobble and patchiness of the folds

    @classmethod
    def draw(cls, times: np.ndarray, rng: np.random.Generator) -> ClothState:
        """Mean wavelengths and initial phases uniform, then 1 s OU walks (module doc)."""
        R = len(REGIONS)
        mean = np.array([rng.uniform(*r.wavelength) for r in REGIONS])
        phase0 = rng.uniform(0.0, 2 * np.pi, R)
        z = ou_walks(times, rng, 3 * R, TAU_CLOTH).reshape(3, R, len(times))
        twist = next(i for i, r in enumerate(REGIONS) if r.kind == "twist")
        return cls(phase=phase0[:, None] + PHASE_WANDER * z[0],
                   wavelength=np.clip(mean[:, None] * np.exp(WAVELENGTH_WANDER * z[1]),
                                      *WAVELENGTH_RANGE),
                   offset=OFFSET_WANDER * z[2],
                   twist_count=max(1, round(2 * np.pi * TORSO_RADIUS / mean[twist])),
                   noise=ValueNoise.from_rng(rng))

    def arrays(self) -> dict[str, np.ndarray]:
        """What `gt/cloth_state.npz` stores (float32 per region × frame, names, n)."""
        return {"regions": np.array([r.name for r in REGIONS]),
                "kinds": np.array([r.kind for r in REGIONS]),
                "phase": self.phase.astype(np.float32),
                "wavelength": self.wavelength.astype(np.float32),
                "offset": self.offset.astype(np.float32),
                "twist_count": np.int32(self.twist_count)}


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


def garment_fade(garment: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """[V] 1 inside the garment, falling to 0 over ~3 vertex rings *inside* its edges,
    0 on skin: folds fade out at hems and cuffs and never reach the skin."""
    return np.clip(2.0 * smooth_mask(garment, faces) - 1.0, 0.0, 1.0) * (garment > 0)


def mean_edge_length(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """[V] mean length of the edges incident to each vertex (the mesh's local spacing)."""
    total = np.zeros(len(vertices))
    count = np.zeros(len(vertices))
    for a, b in ((0, 1), (1, 2), (2, 0)):
        length = np.linalg.norm(vertices[faces[:, a]] - vertices[faces[:, b]], axis=1)
        for k in (a, b):
            np.add.at(total, faces[:, k], length)
            np.add.at(count, faces[:, k], 1.0)
    return total / np.maximum(count, 1.0)


@dataclass
class FoldPoints:
    """Static fold coordinates of N surface points, per region on that region's support.

    index[r]: ids of the points region r can reach; window[r]: their static window (parts,
    side, radial fall-off, inner-side weight, garment fade); s[r]: the coordinate the folds
    run across (along the axis; tension: across the diagonal); t[r]: the coordinate the
    moving window is centred on (s; tension: along the diagonal); phi[r]: azimuth.
    """

    index: list[np.ndarray]
    window: list[np.ndarray]
    s: list[np.ndarray]
    t: list[np.ndarray]
    phi: list[np.ndarray]
    wobble: np.ndarray  # [N] rad
    patch: np.ndarray  # [N] depth modulation in [PATCH_FLOOR, 1]
    blur: np.ndarray  # [N] m, the band-limiting Gaussian's width
    count: int


def _region_frame(r: FoldRegion, joints: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """(centre, axis d, inner direction) of a region in the rest frame."""
    forward = np.array([0.0, -1.0, 0.0])
    down = np.array([0.0, 0.0, -1.0])
    c = joints[r.joint]
    d = joints[r.child] - c
    if r.kind == "tension":  # the diagonal, in the coronal (x–z) plane
        d = d * np.array([1.0, 0.0, 1.0])
        c = 0.5 * (joints[r.joint] + joints[r.child])
    d = d / np.linalg.norm(d)
    if r.name.startswith("knee"):
        inner = -forward  # the fold gathers behind the knee
    elif r.name.startswith("shoulder"):
        inner = forward + down  # front and below: flexion and a lifted arm both gather there
    else:
        inner = forward
    inner = inner - (inner @ d) * d
    return c, d, inner / np.linalg.norm(inner)


def fold_points(
    rest_points: np.ndarray,
    parts: np.ndarray,
    fade: np.ndarray,
    joints: dict[str, np.ndarray],
    cloth: ClothState,
    blur: np.ndarray,
) -> FoldPoints:
    """Fold coordinates of N canonical surface points [N, 3] for all `REGIONS`.

    parts: [N, G] part memberships (`garments.GROUPS`); fade: [N] garment fade (0 on
    skin); joints: rest joint name → [3]; blur: [N] band-limit widths (m).
    """
    p = rest_points.astype(np.float64)
    group = {g: parts[:, k].astype(np.float64) for k, g in enumerate(GROUPS)}
    index, window, s_all, t_all, phi_all = [], [], [], [], []
    on_garment = fade > 0
    for r in REGIONS:
        c, d, inner = _region_frame(r, joints)
        third = np.cross(d, inner)
        rel = p - c
        s = rel @ d
        radial = rel - s[:, None] * d
        phi = np.arctan2(radial @ third, radial @ inner)
        w = np.clip(sum(group[g] for g in r.parts), 0.0, 1.0) * fade
        if r.side:
            w = w / (1.0 + np.exp(-r.side * p[:, 0] / 0.015))
        if r.kind == "tension":
            across = rel @ np.cross(d, [0.0, 1.0, 0.0])  # in the coronal plane, ⟂ d
            w = w * np.exp(-(across / r.radius) ** 2)
            fold_s, window_t = across, s
        else:
            if r.kind == "compression":
                r_len = np.linalg.norm(radial, axis=1)
                w = w * np.exp(-(np.maximum(r_len - r.radius, 0) / 0.04) ** 2)
                w = w * (0.2 + 0.8 * (0.5 + 0.5 * np.cos(phi)) ** 1.5)
            fold_s, window_t = s, s
        # Reach of the moving window: ±3 offset stds beyond its Gaussian.
        reach = np.exp(-(np.maximum(np.abs(window_t) - 3 * OFFSET_WANDER, 0) / r.sigma) ** 2)
        keep = np.flatnonzero(on_garment & (w * reach > 1e-3))
        index.append(keep)
        window.append(w[keep].astype(np.float32))
        s_all.append(fold_s[keep].astype(np.float32))
        t_all.append(window_t[keep].astype(np.float32))
        phi_all.append(phi[keep].astype(np.float32))
    wobble = WOBBLE * (cloth.noise.fbm(p, WOBBLE_SCALE, octaves=2) - 0.5)
    patch = np.clip(2.0 * cloth.noise(p + 31.0, PATCH_SCALE) - 0.3, PATCH_FLOOR, 1.0)
    return FoldPoints(index=index, window=window, s=s_all, t=t_all, phi=phi_all,
                      wobble=wobble.astype(np.float32), patch=patch.astype(np.float32), blur=np.asarray(blur, np.float32),
                      count=len(p))


def _profile(theta: np.ndarray, damp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compression profile (G(θ), G''(θ)), valleys at θ = 0, each harmonic m band-limited by
    damp^(m²)."""
    c1 = np.cos(theta)
    c2 = 2 * c1 * c1 - 1
    c3 = (4 * c1 * c1 - 3) * c1
    d4 = damp**4
    w1, w2, w3 = (np.float32(w / sum(PROFILE)) for w in PROFILE)
    t1, t2, t3 = w1 * damp * c1, w2 * d4 * c2, w3 * d4 * d4 * damp * c3
    return -(t1 + t2 + t3), t1 + 4 * t2 + 9 * t3


def fold_height(points: FoldPoints, states: dict[str, tuple[np.ndarray, np.ndarray]],
                cloth: ClothState, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """([N] fold height h (m), [N] its Laplacian Δh (1/m)) of `points` at `frame`, float32.

    Δh is the folds' own: amplitude × |∇θ|² × the profile's second derivative, the window
    taken as locally constant (its scale is several wavelengths). Finite differences of h
    over a piecewise-linear mesh would add spikes along every triangle edge instead.
    """
    h = np.zeros(points.count, np.float32)
    lap = np.zeros(points.count, np.float32)
    for i, r in enumerate(REGIONS):
        idx = points.index[i]
        if not len(idx):
            continue
        amp, b = (float(x[frame]) for x in states[r.name])
        drive = amp + (BASE_DRIVE if r.kind == "compression" else 0.0)
        if drive <= 0:
            continue
        k = np.float32(2 * np.pi / cloth.wavelength[i, frame])
        offset = np.float32(cloth.offset[i, frame])
        window = points.window[i] * np.exp(-((points.t[i] - offset) / np.float32(r.sigma)) ** 2)
        theta = k * (points.s[i] - offset) + np.float32(cloth.phase[i, frame]) + points.wobble[idx]
        damp = np.exp(np.float32(-0.5) * (k * points.blur[idx]) ** 2)
        if r.kind == "compression":
            helix = theta + np.float32(2 * np.sign(b)) * points.phi[i]
            (g_ring, c_ring), (g_helix, c_helix) = _profile(theta, damp), _profile(helix, damp)
            pattern = (1 - abs(b)) * g_ring + abs(b) * g_helix
            curvature = k * k * ((1 - abs(b)) * c_ring + abs(b) * c_helix)
        else:
            k2 = k * k
            if r.kind == "twist":
                theta = theta + np.float32(np.sign(b) * cloth.twist_count) * points.phi[i]
                k2 = k2 + np.float32((cloth.twist_count / TORSO_RADIUS) ** 2)
            pattern = damp * np.cos(theta)
            curvature = -k2 * pattern
        scale = np.float32(r.depth * drive) * window * points.patch[idx]
        h[idx] += scale * pattern
        lap[idx] += scale * curvature
    return np.clip(h, -MAX_FOLD, MAX_FOLD), lap


def fold_heights(points: FoldPoints, states, cloth: ClothState) -> np.ndarray:
    """[F, N] float32 fold heights of every frame."""
    n_frames = cloth.phase.shape[1]
    return np.stack([fold_height(points, states, cloth, f)[0] for f in range(n_frames)])


def _oscillate(drive: np.ndarray, dt: float, substeps: int = 8) -> np.ndarray:
    """[F, ...] response x of x'' = ω²(drive − x) − 2ζω x' (starting at rest on drive[0]),
    semi-implicit Euler with `substeps` per frame: a lagging, overshooting follower."""
    omega = 2 * np.pi * SWING_HZ
    x, v = drive[0].astype(np.float64), np.zeros_like(drive[0], np.float64)
    out = np.empty(drive.shape, np.float64)
    h = dt / substeps
    for i, target in enumerate(drive):
        for _ in range(substeps):
            v = v + h * (omega**2 * (target - x) - 2 * SWING_DAMPING * omega * v)
            x = x + h * v
        out[i] = x
    return out


def hem_weight(subject: Subject, rest: np.ndarray, parts: np.ndarray) -> np.ndarray:
    """[V] 0..1 how freely each vertex swings: a shirt's tail, a dress's skirt (hip → hem)."""
    z = rest[:, 2]
    masks = subject.garment_masks(rest, parts)
    if subject.kind == "dress":
        top = subject.landmarks["pelvis"][2] - 0.02
        span = max(top - subject.dress_hem, 1e-3)
        u = (top - z) / span
    else:
        trunk = (parts[:, GROUPS.index("torso")] + parts[:, GROUPS.index("pelvis")]) > 0.5
        u = np.where(trunk, (subject.shirt_hem + SHIRT_TAIL - z) / SHIRT_TAIL, 0.0)
    u = np.clip(u, 0.0, 1.0)
    return np.where(masks["top"], u * u * (3 - 2 * u), 0.0)


def swing_displacements(clip: MotionClip, transl: np.ndarray, yaw: np.ndarray,
                        rest: np.ndarray, weight: np.ndarray, hip_z: float,
                        skirt: bool) -> np.ndarray:
    """[F, V, 3] canonical swing of loose parts (module doc).

    transl: [F, 3] world root positions; yaw: [F] root yaw (rad); weight: `hem_weight`;
    hip_z: rest height of the hip joints; skirt: whether the hem also lags the thighs.
    """
    t = clip.times
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    F = len(t)
    if F > 2:
        accel = np.gradient(np.gradient(transl[:, :2], dt, axis=0), dt, axis=0)
    else:
        accel = np.zeros((F, 2))
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.stack([c * accel[:, 0] + s * accel[:, 1], -s * accel[:, 0] + c * accel[:, 1]], -1)
    # A pendulum hangs against the acceleration: steady state −a/ω².
    pendulum = _oscillate(-local / (2 * np.pi * SWING_HZ) ** 2, dt)
    out = np.zeros((F, len(rest), 3))
    out[..., :2] = pendulum[:, None, :]
    if skirt:
        for side, name in ((1.0, "l"), (-1.0, "r")):
            flex = clip.channels[f"hip_flex_{name}"]
            lag = _oscillate(flex, dt) - flex  # < 0 while the thigh swings forward
            length = np.clip(hip_z - rest[:, 2], 0.0, None)
            leg = 1.0 / (1.0 + np.exp(-side * rest[:, 0] / 0.02))
            out[..., 1] -= lag[:, None] * (length * leg)[None]  # forward is −y
    out *= weight[None, :, None]
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    return out * np.minimum(1.0, MAX_SWING / np.maximum(norm, 1e-12))
