"""Subjects: an Anny phenotype, garments and a procedural albedo, all drawn from a seed.

Body parts come from the LBS weights: each vertex's weights summed over bone groups
(head, neck, torso, pelvis, upper arm, lower arm, hand, thigh, shin, foot) give soft part
memberships. Garments are parts cut by planes measured from the rest skeleton: a shirt is
torso (+ sleeves cut along the arm at a sleeve length) above a hem height; trousers are
pelvis + legs above a length cut; a dress is torso + pelvis + thighs above a hem, with short
sleeves or none. Part memberships are interpolated per point (pixels and texels use the
same barycentric interpolation of the same vertex attributes), so every point of the
surface has exactly one albedo however it is sampled.

The albedo is a *solid* texture: a function of the canonical rest position, so patterns
(stripes, checks, printed dots, fabric noise) are continuous across UV seams. It is linear
RGB; `shading.linear_to_srgb` encodes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dynahuman_tools.synth.shading import srgb_to_linear

GROUPS = ("head", "neck", "torso", "pelvis", "upperarm", "lowerarm", "hand", "thigh", "shin",
          "foot")


def _anny_group(bone: str) -> str:
    base = bone.split(".")[0]
    if base in ("neck02", "neck03", "head", "eye"):
        return "head"
    if base == "neck01":
        return "neck"
    if base.startswith("spine") or base in ("clavicle", "shoulder01"):
        return "torso"
    if base in ("root", "pelvis"):
        return "pelvis"
    if base.startswith("upperarm"):
        return "upperarm"
    if base.startswith("lowerarm"):
        return "lowerarm"
    if base.startswith(("wrist", "finger", "metacarpal")):
        return "hand"
    if base.startswith("upperleg"):
        return "thigh"
    if base.startswith("lowerleg"):
        return "shin"
    return "foot"


def part_weights(joint_names: Sequence[str], lbs_weights: np.ndarray) -> np.ndarray:
    """[V, J] LBS weights → [V, G] soft memberships of the `GROUPS` (rows sum to 1)."""
    groups = np.zeros((len(joint_names), len(GROUPS)))
    for j, name in enumerate(joint_names):
        groups[j, GROUPS.index(_anny_group(name))] = 1.0
    return (lbs_weights @ groups).astype(np.float32)


SKIN_TONES_SRGB = np.array([
    [0.96, 0.80, 0.69], [0.90, 0.70, 0.57], [0.80, 0.59, 0.46], [0.66, 0.47, 0.34],
    [0.50, 0.34, 0.24], [0.36, 0.24, 0.17],
])
FABRIC_SRGB = np.array([
    [0.12, 0.16, 0.33], [0.62, 0.10, 0.12], [0.88, 0.87, 0.84], [0.48, 0.49, 0.52],
    [0.16, 0.16, 0.18], [0.80, 0.62, 0.18], [0.28, 0.40, 0.62], [0.78, 0.70, 0.56],
    [0.45, 0.10, 0.22], [0.86, 0.55, 0.62], [0.85, 0.42, 0.14], [0.36, 0.22, 0.48],
])
HAIR_SRGB = np.array([[0.09, 0.07, 0.06], [0.24, 0.15, 0.09], [0.45, 0.30, 0.16],
                      [0.72, 0.58, 0.36], [0.55, 0.53, 0.51]])
PATTERNS = ("stripes", "checks", "prints", "noise")


@dataclass
class ValueNoise:
    """Smooth 3D value noise on a hashed integer lattice (deterministic for a seed)."""

    table: np.ndarray = field(repr=False)

    @classmethod
    def from_rng(cls, rng: np.random.Generator) -> ValueNoise:
        return cls(rng.random(4096))

    def __call__(self, p: np.ndarray, scale: float) -> np.ndarray:
        """[N, 3] points → [N] values in [0, 1], features of size ~`scale` meters."""
        q = p / scale
        i = np.floor(q).astype(np.int64)
        f = q - i
        f = f * f * (3 - 2 * f)
        out = np.zeros(len(p))
        for corner in range(8):
            o = np.array([(corner >> k) & 1 for k in range(3)])
            w = np.prod(np.where(o, f, 1 - f), axis=1)
            out += w * self.table[self._hash(i + o)]
        return out

    def _hash(self, c: np.ndarray) -> np.ndarray:
        h = (c[:, 0] * 73856093) ^ (c[:, 1] * 19349663) ^ (c[:, 2] * 83492791)
        return np.mod(h, len(self.table))

    def fbm(self, p: np.ndarray, scale: float, octaves: int = 3) -> np.ndarray:
        total, norm, amp = np.zeros(len(p)), 0.0, 1.0
        for k in range(octaves):
            total += amp * self(p + 17.0 * k, scale / 2**k)
            norm += amp
            amp *= 0.5
        return total / norm


@dataclass
class Fabric:
    """A garment's look: base and accent colours (linear), pattern kind and period."""

    base: np.ndarray
    accent: np.ndarray
    pattern: str
    period: float
    tilt: float

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Fabric:
        a, b = rng.choice(len(FABRIC_SRGB), size=2, replace=False)
        jitter = lambda c: np.clip(c * rng.uniform(0.9, 1.1, 3), 0.02, 0.95)
        return cls(base=srgb_to_linear(jitter(FABRIC_SRGB[a])),
                   accent=srgb_to_linear(jitter(FABRIC_SRGB[b])),
                   pattern=str(rng.choice(PATTERNS)), period=float(rng.uniform(0.035, 0.09)),
                   tilt=float(rng.uniform(-0.5, 0.5)))

    def albedo(self, p: np.ndarray, noise: ValueNoise) -> np.ndarray:
        """[N, 3] canonical points → [N, 3] linear albedo."""
        def soft(x):  # square wave from a sine with edges ~15% of a period: printed fabric
            return np.clip(0.5 + 1.2 * x, 0.0, 1.0)  # edges are soft, and a 256² texture resolves them

        u = p[:, 2] + self.tilt * p[:, 0]
        if self.pattern == "stripes":
            mix = soft(np.sin(2 * np.pi * u / self.period))
        elif self.pattern == "checks":
            v = np.arctan2(p[:, 0], p[:, 1]) * 0.12 + p[:, 0]
            mix = soft(np.sin(2 * np.pi * u / self.period) * np.sin(2 * np.pi * v / self.period))
        elif self.pattern == "prints":
            cell = np.floor(p / self.period)
            centre = (cell + 0.25 + 0.5 * noise.table[noise._hash(cell.astype(np.int64))][:, None])
            r = np.linalg.norm(p / self.period - centre, axis=1)
            mix = np.clip((0.3 - r) / 0.06, 0.0, 1.0)
        else:
            mix = np.clip((noise.fbm(p, self.period) - 0.35) * 2.0, 0.0, 1.0)
        # weave: ±6% albedo variation with ~2.5 cm features — finer grain would sit below
        # what a 384² dome capture resolves (a pixel spans ~8 mm of the body there)
        weave = 0.94 + 0.12 * noise(p * 2.0, 0.05)
        return ((1 - mix)[:, None] * self.base + mix[:, None] * self.accent) * weave[:, None]


@dataclass
class Subject:
    """One synthetic person: body shape, garment layout and appearance.

    shape: [S] Anny phenotype. `kind` is "shirt_trousers" or "dress". Heights and lengths are
    meters in the canonical rest frame (Z up).
    """

    seed: int
    shape: np.ndarray
    kind: str
    sleeve: float
    shirt_hem: float
    trouser_cut: float
    dress_hem: float
    skin: np.ndarray
    hair: np.ndarray
    shoe: np.ndarray
    top: Fabric
    bottom: Fabric
    noise: ValueNoise = field(repr=False)
    landmarks: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def garment_masks(self, p: np.ndarray, parts: np.ndarray) -> dict[str, np.ndarray]:
        """[N, 3] canonical points + [N, G] part memberships → {"top", "bottom"}: [N] bool."""
        g = {name: parts[:, i] for i, name in enumerate(GROUPS)}
        lm = self.landmarks
        arm = g["upperarm"] + g["lowerarm"]
        side = np.where(p[:, 0] >= 0, 1.0, -1.0)
        shoulder = np.where(side[:, None] > 0, lm["shoulder_l"], lm["shoulder_r"])
        arm_dir = np.where(side[:, None] > 0, lm["arm_dir_l"], lm["arm_dir_r"])
        along_arm = np.einsum("nk,nk->n", p - shoulder, arm_dir)
        sleeve = (arm > 0.5) & (along_arm < self.sleeve)
        trunk = (g["torso"] + g["pelvis"] + 0.6 * g["neck"]) > 0.5
        leg = (g["thigh"] + g["shin"] + g["pelvis"]) > 0.5
        if self.kind == "dress":
            skirt = (leg | trunk) & (p[:, 2] > self.dress_hem)
            top = (trunk & (p[:, 2] > self.dress_hem)) | sleeve | skirt
            return {"top": top, "bottom": np.zeros(len(p), bool)}
        top = (trunk & (p[:, 2] > self.shirt_hem)) | sleeve
        bottom = (leg | trunk) & ~top & (p[:, 2] > self.trouser_cut)
        return {"top": top, "bottom": bottom}

    def albedo(self, p: np.ndarray, parts: np.ndarray) -> np.ndarray:
        """[N, 3] canonical points + [N, G] part memberships → [N, 3] linear albedo."""
        masks = self.garment_masks(p, parts)
        skin_var = 0.92 + 0.16 * self.noise.fbm(p, 0.08)
        out = self.skin[None] * skin_var[:, None]
        head = parts[:, GROUPS.index("head")] > 0.5
        lm = self.landmarks
        hairline = (p[:, 2] - lm["eyes"][2]) + 0.7 * (p[:, 1] - lm["eyes"][1] - 0.07)
        hair = head & (hairline > 0.045)
        strands = 0.8 + 0.4 * self.noise(p * np.array([1.0, 1.0, 0.25]), 0.006)
        out[hair] = self.hair * strands[hair, None]
        feet = parts[:, GROUPS.index("foot")] > 0.5
        out[feet] = self.shoe
        out[masks["bottom"]] = self.bottom.albedo(p[masks["bottom"]], self.noise)
        out[masks["top"]] = self.top.albedo(p[masks["top"]], self.noise)
        return np.clip(out, 0.0, 1.0)

    def garment_weight(self, p: np.ndarray, parts: np.ndarray) -> np.ndarray:
        """[N] 1 on garments, 0 on skin/hair/shoes (per-vertex mask of the cloth dynamics)."""
        m = self.garment_masks(p, parts)
        return (m["top"] | m["bottom"]).astype(np.float64)


def draw_shape(rng: np.random.Generator, shape_names: Sequence[str]) -> np.ndarray:
    """[S] an adult Anny phenotype: gender, age, muscle, weight, height, proportions."""
    ranges = {"gender": (0.0, 1.0), "age": (0.45, 0.8), "muscle": (0.3, 0.7),
              "weight": (0.3, 0.7), "height": (0.3, 0.8), "proportions": (0.4, 0.6)}
    return np.array([rng.uniform(*ranges.get(n, (0.45, 0.55))) for n in shape_names],
                    dtype=np.float32)


def anny_landmarks(joint_names: Sequence[str], rest_joints: np.ndarray) -> dict[str, np.ndarray]:
    """Canonical rest positions/directions the garment cuts are measured from."""
    j = {n: rest_joints[i] for i, n in enumerate(joint_names)}
    unit = lambda v: v / np.linalg.norm(v)
    return {
        "shoulder_l": j["upperarm01.L"], "shoulder_r": j["upperarm01.R"],
        "arm_dir_l": unit(j["wrist.L"] - j["upperarm01.L"]),
        "arm_dir_r": unit(j["wrist.R"] - j["upperarm01.R"]),
        "pelvis": j["root"], "knee": 0.5 * (j["lowerleg01.L"] + j["lowerleg01.R"]),
        "ankle": 0.5 * (j["foot.L"] + j["foot.R"]), "eyes": 0.5 * (j["eye.L"] + j["eye.R"]),
        "arm_length": np.array(np.linalg.norm(j["wrist.L"] - j["upperarm01.L"])),
    }


def make_subject(seed: int, shape: np.ndarray, landmarks: dict[str, np.ndarray]) -> Subject:
    """Draw garments and colours for a subject of `shape` (landmarks from its rest skeleton)."""
    rng = np.random.default_rng([seed, 1])
    kind = "dress" if rng.random() < 0.3 else "shirt_trousers"
    arm = float(landmarks["arm_length"])
    pelvis_z, knee_z, ankle_z = landmarks["pelvis"][2], landmarks["knee"][2], landmarks["ankle"][2]
    sleeve_choice = rng.choice([0.0, 0.3, 0.45, 1.1] if kind == "dress" else [0.3, 0.45, 1.1])
    skin = SKIN_TONES_SRGB[rng.integers(len(SKIN_TONES_SRGB))] * rng.uniform(0.96, 1.04, 3)
    return Subject(
        seed=seed, shape=shape, kind=kind,
        sleeve=float(sleeve_choice * arm) if sleeve_choice > 0 else -1.0,
        shirt_hem=float(pelvis_z - rng.uniform(0.02, 0.10)),
        trouser_cut=float(rng.choice([ankle_z + 0.04, knee_z - 0.03, ankle_z + 0.04])),
        dress_hem=float(knee_z + rng.uniform(0.0, 0.18)),
        skin=srgb_to_linear(np.clip(skin, 0, 1)),
        hair=srgb_to_linear(HAIR_SRGB[rng.integers(len(HAIR_SRGB))]),
        shoe=srgb_to_linear(FABRIC_SRGB[rng.choice([0, 3, 4, 7])] * 0.7),
        top=Fabric.draw(rng), bottom=Fabric.draw(rng),
        noise=ValueNoise.from_rng(rng), landmarks=landmarks,
    )
