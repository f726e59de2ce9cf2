"""A compact per-sequence stream of Gaussians for the browser viewer (`.dstream`).

A sequence of per-frame Gaussian sets with a fixed count N: colour and opacity are stored
once; per frame only what moves, quantised to 12 bytes per Gaussian:

    centres    3 × uint16   relative to the frame's bounding box (24-byte header per frame)
    rotation   3 × uint8    octahedral axis (u, v) + angle, Spark's `PackedSplats` encoding
    log-scale  3 × uint8    1..255 over the sequence's [ln_min, ln_max], 0 = zero scale

The rotation and scale bytes are exactly the bytes Spark's 16-byte packed splat holds, so
the page copies them in; only the centres are converted (to float16 around the frame
centre, Spark's centre format). If colours or opacities change between frames (beyond
their 8-bit quantisation) each frame also stores its 4-byte RGBA (16 bytes per Gaussian).

File layout (little endian, every block 4-byte aligned):

    b"DYNSTRM1" | uint32 header length | JSON header (space padded)
    static RGBA            uint8 [N, 4]                  (absent if `dynamic_rgba`)
    frame f, f = 0..F−1:   float32 [2, 3] bbox lo, hi
                           uint16 [N, 3] centres
                           uint8 [N, 6]  (rot u, rot v, rot angle, scale x, y, z)
                           uint8 [N, 4]  RGBA            (only if `dynamic_rgba`)

Quantisation error, worst case: centres extent/131070 per axis (0.015 mm on a 2 m box);
rotations ≈ 1° (8-bit octahedral axis, π/255 angle steps); scales ±(ln_max − ln_min)/508
in log space (±1.2 % for a 6-nepers range). `quantisation_error` measures it.

Scale floor (`floor_tangent_scales`, applied by `dyna view`, recorded as the header's
`scale_floor`): the decoder was trained on renders (192²) in which a texel covers less than
a pixel, so it may give texel Gaussians tangential scales well below the texel spacing; in
the viewer, where the body is ~3× larger, they show as dots with gaps ("chain mail"). Each
Gaussian's two axes along the surface are raised to ≥ `SCALE_FLOOR` × the local spacing of
the centres (a sum of Gaussians σ ≥ 0.5 × their spacing apart is nearly flat, so the
surface closes at any zoom). It is done here, on the way to the screen, not in the decoder
(`TexelGaussians`): there it would change the training renders and the exported `.ply`
(renders, metrics) too. The stream only sees `.ply` files, not the texel map, so the
spacing is measured on the centres themselves: texel Gaussians sit on the posed texel
grid (+ the small offset δ), so the largest distance to the 4 nearest centres is the
texel's longer edge on the posed surface (median 1.03–1.08 × `TexelMap.footprint`, the
square root of its area, for Anny's texels at 128² and 256²; taking the longer edge
closes the gaps of stretched texels, which the mean left as rings on the arms).
Neighbours are picked in the first frame and measured in each frame.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import atomic_path

MAGIC = b"DYNSTRM1"
FORMAT_VERSION = 1
LN_SCALE_ZERO = -30.0  # Spark treats scales below e^-30 as exactly zero (byte 0)
_BBOX_BYTES = 24
SCALE_FLOOR = 0.55  # tangential scales ≥ this × the local spacing of the centres
FLOOR_NEIGHBOURS = 8  # the 4 nearest give the spacing, all 8 the surface plane
# A floor never grows an axis beyond this × the Gaussian's largest scale: an isolated
# Gaussian (a floater, far from the others) stays small instead of becoming a blob.
FLOOR_MAX_GROWTH = 4.0


@dataclass
class Frames:
    """A decoded (or to-be-encoded) sequence of F frames of N Gaussians, float32 numpy.

    Attributes:
        means: [F, N, 3] centres, meters.
        quats: [F, N, 4] unit quaternions (w, x, y, z).
        scales: [F, N, 3] standard deviations, meters.
        rgba: [F, N, 4] colour in [0, 1] and opacity.
        frames: [F] frame indices (from the `%06d.ply` names).
        fps: playback rate.
    """

    means: np.ndarray
    quats: np.ndarray
    scales: np.ndarray
    rgba: np.ndarray
    frames: list[int]
    fps: float


def frame_plys(ply_dir: str | Path) -> list[Path]:
    """The `%06d.ply` files of a folder, in frame order; DynaError if there are none."""
    ply_dir = Path(ply_dir)
    files = sorted((p for p in ply_dir.glob("*.ply") if p.stem.isdigit()), key=lambda p: int(p.stem))
    if not files:
        raise DynaError("no per-frame %06d.ply files", path=ply_dir,
                        fix="pass a dynamize ply/<method>/ folder or a render-ggd ply/ folder")
    return files


def read_frames(ply_dir: str | Path, fps: float = 30.0) -> Frames:
    """Read a folder of per-frame INRIA `.ply` into `Frames` (all frames must have equal N)."""
    from avatardyn_models.gaussians import SH_C0, read_ply

    files = frame_plys(ply_dir)
    means, quats, scales, rgba = [], [], [], []
    for path in files:
        g = read_ply(path)
        if means and len(g) != means[0].shape[0]:
            raise DynaError(f"{len(g)} Gaussians, but {files[0].name} has {means[0].shape[0]}",
                            path=path, fix="every frame of a sequence needs the same Gaussians")
        colors = g.colors.numpy()
        rgb = colors if colors.ndim == 2 else 0.5 + SH_C0 * colors[:, 0]
        means.append(g.means.numpy())
        quats.append(g.quats.numpy())
        scales.append(g.scales.numpy())
        rgba.append(np.concatenate([rgb, g.opacities.numpy()[:, None]], 1))
    return Frames(np.stack(means), _unit(np.stack(quats)), np.stack(scales), np.stack(rgba),
                  [int(p.stem) for p in files], float(fps))


def write_stream(frames: Frames, path: str | Path, *, scale_floor: float | None = None) -> dict:
    """Quantise `frames` and write them as a `.dstream` file, atomically; returns its header.
    `scale_floor`: what `floor_tangent_scales` was applied with (recorded in the header)."""
    n_frames, n = frames.means.shape[:2]
    rgba_bytes = _unorm8(frames.rgba)
    dynamic_rgba = bool(np.any(rgba_bytes != rgba_bytes[:1]))
    ln_range = _ln_scale_range(frames.scales)
    header = {
        "format": "dyna-stream", "version": FORMAT_VERSION, "count": int(n),
        "frames": [int(f) for f in frames.frames], "fps": float(frames.fps),
        "ln_scale_range": ln_range, "dynamic_rgba": dynamic_rgba,
        "frame_bytes": _BBOX_BYTES + (16 if dynamic_rgba else 12) * n,
        "scale_floor": scale_floor,
    }
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(_header_bytes(header))
        if not dynamic_rgba:
            f.write(rgba_bytes[0].tobytes())
        for i in range(n_frames):
            lo, hi = _bbox(frames.means[i])
            f.write(np.concatenate([lo, hi]).astype("<f4").tobytes())
            f.write(_quantise_centres(frames.means[i], lo, hi).tobytes())
            rot_scale = np.concatenate([encode_quats(frames.quats[i]),
                                        encode_ln_scales(frames.scales[i], ln_range)], 1)
            f.write(rot_scale.tobytes())
            if dynamic_rgba:
                f.write(rgba_bytes[i].tobytes())
    return header


def convert(ply_dir: str | Path, path: str | Path, fps: float = 30.0, *,
            scale_floor: float | None = None) -> dict:
    """Folder of per-frame `.ply` → `.dstream` at `path`; returns the stream header.
    With `scale_floor` (e.g. `SCALE_FLOOR`) the tangential scales are floored at that many
    local spacings first (`floor_tangent_scales`); None keeps the scales as read."""
    frames = read_frames(ply_dir, fps)
    if scale_floor is not None:
        frames = floor_tangent_scales(frames, scale_floor)
    return write_stream(frames, path, scale_floor=scale_floor)


def floor_tangent_scales(frames: Frames, ratio: float = SCALE_FLOOR) -> Frames:
    """`frames` with each Gaussian's two axes along the surface raised to at least `ratio` ×
    the local spacing of the centres in that frame (module doc), at most
    `FLOOR_MAX_GROWTH` × its largest scale. Fewer Gaussians than `FLOOR_NEIGHBOURS` + 1 give
    no surface to measure: returned as they are."""
    if frames.means.shape[1] <= FLOOR_NEIGHBOURS:
        return frames
    ids = nearest_neighbours(frames.means[0], FLOOR_NEIGHBOURS)
    normal = neighbour_normals(frames.means[0], ids)
    tangential = np.arange(3) != normal_axes(frames.quats[0], frames.scales[0], normal)[:, None]
    scales = frames.scales.copy()
    for f in range(len(scales)):
        spacing = neighbour_spacing(frames.means[f], ids)
        floor = np.minimum(ratio * spacing, FLOOR_MAX_GROWTH * scales[f].max(1))[:, None]
        scales[f] = np.where(tangential, np.maximum(scales[f], floor), scales[f])
    return dataclasses.replace(frames, scales=scales)


def normal_axes(quats: np.ndarray, scales: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """[N] which local axis (0, 1, 2) of each Gaussian is across the surface: its thinnest
    when it is flat (thinnest < ½ the middle one: the decoder laid it on the surface),
    else the one nearest the surface `normal` [N, 3]. Chosen once, in the first frame: the
    Gaussians turn with the body."""
    ordered = np.sort(scales, 1)
    flat = ordered[:, 0] < 0.5 * ordered[:, 1]
    nearest = np.abs(np.einsum("nij,ni->nj", quat_axes(quats), normal)).argmax(1)
    return np.where(flat, scales.argmin(1), nearest)


def nearest_neighbours(points: np.ndarray, k: int) -> np.ndarray:
    """[N, k] indices of each point's k nearest other points, nearest first."""
    from scipy.spatial import cKDTree

    return cKDTree(points).query(points, k + 1)[1][:, 1:]


def neighbour_spacing(points: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """[N] largest distance of each of [N, 3] `points` to its first 4 neighbours of `ids`
    [N, k ≥ 4]. For texel Gaussians: the texel's longer world edge (its grid neighbours
    along both surface directions, for texels up to 2:1), so the floor closes the gap along
    the coarser direction too."""
    return np.linalg.norm(points[ids[:, :4]] - points[:, None], axis=-1).max(1)


def neighbour_normals(points: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """[N, 3] unit normal of the least-squares plane through each point's neighbours `ids`."""
    near = points[ids]
    centred = near - near.mean(1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    return vectors[:, :, 0]  # eigh sorts ascending: the direction they spread least along


def quat_axes(quats: np.ndarray) -> np.ndarray:
    """[N, 4] unit quaternions (w, x, y, z) → [N, 3, 3] rotation matrices (columns: the
    Gaussians' local axes, scaled by scales[:, 0], [:, 1], [:, 2])."""
    w, x, y, z = _unit(np.asarray(quats, np.float64)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def read_header(data: bytes) -> tuple[dict, int]:
    """The JSON header of a stream and the byte offset where its blocks start."""
    if data[:8] != MAGIC:
        raise DynaError(f"not a dyna stream (starts with {data[:8]!r})",
                        fix="write it with avatardyn_models.viewer.stream.write_stream")
    (length,) = struct.unpack("<I", data[8:12])
    return json.loads(data[12:12 + length]), 12 + length


def read_stream(path: str | Path) -> Frames:
    """Decode a `.dstream` file back to float `Frames` (what the viewer shows)."""
    path = Path(path)
    data = path.read_bytes()
    try:
        header, offset = read_header(data)
    except DynaError as err:
        raise DynaError(str(err), path=path, fix="re-run `dyna view` to rebuild it") from None
    n, n_frames = header["count"], len(header["frames"])
    dynamic = header["dynamic_rgba"]
    static_rgba = None
    if not dynamic:
        static_rgba = np.frombuffer(data, np.uint8, 4 * n, offset).reshape(n, 4)
        offset += 4 * n
    means, quats, scales, rgba = [], [], [], []
    for _ in range(n_frames):
        box = np.frombuffer(data, "<f4", 6, offset)
        centres = np.frombuffer(data, "<u2", 3 * n, offset + _BBOX_BYTES).reshape(n, 3)
        rot_scale = np.frombuffer(data, np.uint8, 6 * n, offset + _BBOX_BYTES + 6 * n).reshape(n, 6)
        means.append(box[:3] + centres.astype(np.float32) / 65535.0 * (box[3:] - box[:3]))
        quats.append(decode_quats(rot_scale[:, :3]))
        scales.append(decode_ln_scales(rot_scale[:, 3:], header["ln_scale_range"]))
        frame_rgba = static_rgba
        if dynamic:
            frame_rgba = np.frombuffer(data, np.uint8, 4 * n, offset + _BBOX_BYTES + 12 * n)
        rgba.append(np.asarray(frame_rgba, np.float32).reshape(n, 4) / 255.0)
        offset += header["frame_bytes"]
    return Frames(np.stack(means), np.stack(quats), np.stack(scales), np.stack(rgba),
                  header["frames"], header["fps"])


def frame_boxes(path: str | Path) -> np.ndarray:
    """[F, 2, 3] per-frame bounding boxes (lo, hi) of a stream, without decoding it."""
    data = Path(path).read_bytes()
    header, offset = read_header(data)
    if not header["dynamic_rgba"]:
        offset += 4 * header["count"]
    starts = offset + header["frame_bytes"] * np.arange(len(header["frames"]))
    return np.stack([np.frombuffer(data, "<f4", 6, int(s)).reshape(2, 3) for s in starts])


def bytes_per_gaussian_frame(path: str | Path) -> float:
    """Size of a stream file divided by N · F (static blocks and headers amortised in)."""
    data = Path(path).read_bytes()
    header, _ = read_header(data)
    return len(data) / (header["count"] * len(header["frames"]))


def quantisation_error(original: Frames, decoded: Frames) -> dict:
    """Max and 99th-percentile errors of a round trip: centres (mm), rotations (deg, geodesic),
    scales (% relative), colour/opacity (absolute)."""
    position_mm = np.linalg.norm(decoded.means - original.means, axis=-1) * 1000.0
    dot = np.abs(np.sum(_unit(original.quats) * decoded.quats, -1)).clip(0.0, 1.0)
    rotation_deg = np.degrees(2.0 * np.arccos(dot))
    scale_pct = np.abs(decoded.scales / original.scales - 1.0) * 100.0
    rgba = np.abs(decoded.rgba - original.rgba.clip(0.0, 1.0))

    def stats(values: np.ndarray) -> dict:
        return {"max": float(values.max()), "p99": float(np.percentile(values, 99))}

    return {"position_mm": stats(position_mm), "rotation_deg": stats(rotation_deg),
            "scale_pct": stats(scale_pct), "rgba": stats(rgba)}


def encode_quats(quats: np.ndarray) -> np.ndarray:
    """[N, 4] quaternions (w, x, y, z) → [N, 3] uint8 (octahedral axis u, v; angle), Spark's
    `OctXy88R8`: the axis of the w ≥ 0 quaternion folded onto the octahedron, θ in π/255."""
    q = _unit(np.asarray(quats, np.float64))
    q = np.where(q[:, :1] < 0, -q, q)
    theta = 2.0 * np.arccos(q[:, 0].clip(-1.0, 1.0))
    xyz = q[:, 1:]
    norm = np.linalg.norm(xyz, axis=1, keepdims=True)
    axis = np.where(norm < 1e-6, np.array([1.0, 0.0, 0.0]), xyz / np.maximum(norm, 1e-12))
    p = axis[:, :2] / np.abs(axis).sum(1, keepdims=True)
    sign = np.where(p >= 0, 1.0, -1.0)
    folded = (1.0 - np.abs(p[:, ::-1])) * sign
    p = np.where(axis[:, 2:] < 0, folded, p)
    uv = np.round((p * 0.5 + 0.5) * 255.0)
    angle = np.round(theta * (255.0 / math.pi))
    return np.concatenate([uv, angle[:, None]], 1).astype(np.uint8)


def decode_quats(codes: np.ndarray) -> np.ndarray:
    """[N, 3] uint8 codes of `encode_quats` → [N, 4] unit quaternions (w, x, y, z)."""
    codes = np.asarray(codes, np.float64)
    f = (codes[:, :2] / 255.0 - 0.5) * 2.0
    fz = 1.0 - np.abs(f).sum(1)
    t = np.maximum(-fz, 0.0)[:, None]
    f = f - np.where(f >= 0, t, -t)
    axis = np.concatenate([f, fz[:, None]], 1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    half = codes[:, 2] / 255.0 * math.pi * 0.5
    return np.concatenate([np.cos(half)[:, None], axis * np.sin(half)[:, None]], 1).astype(np.float32)


def encode_ln_scales(scales: np.ndarray, ln_range: list[float]) -> np.ndarray:
    """[N, 3] scales → [N, 3] uint8: 1..255 linear in ln(scale) over `ln_range`, 0 for ≈ 0."""
    lo, hi = ln_range
    ln = np.log(np.maximum(scales, 1e-30))
    codes = np.clip(np.round((ln - lo) * (254.0 / (hi - lo))) + 1, 1, 255)
    return np.where(ln < LN_SCALE_ZERO, 0, codes).astype(np.uint8)


def decode_ln_scales(codes: np.ndarray, ln_range: list[float]) -> np.ndarray:
    """[N, 3] uint8 codes of `encode_ln_scales` → [N, 3] scales (0 for code 0)."""
    lo, hi = ln_range
    codes = np.asarray(codes, np.float32)
    scales = np.exp(lo + (codes - 1.0) * ((hi - lo) / 254.0))
    return np.where(codes == 0, 0.0, scales).astype(np.float32)


def _ln_scale_range(scales: np.ndarray) -> list[float]:
    ln = np.log(np.maximum(scales, 1e-30))
    ln = ln[ln >= LN_SCALE_ZERO]
    if ln.size == 0:
        return [LN_SCALE_ZERO, LN_SCALE_ZERO + 1.0]
    lo, hi = float(ln.min()), float(ln.max())
    return [lo, max(hi, lo + 1e-3)]  # a constant scale still needs a non-empty range


def _bbox(means: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = means.min(0), means.max(0)
    return lo, np.maximum(hi, lo + 1e-6)  # a flat axis still needs a non-zero extent


def _quantise_centres(means: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    unit = (means - lo) / (hi - lo)
    return np.round(unit.clip(0.0, 1.0) * 65535.0).astype("<u2")


def _unorm8(values: np.ndarray) -> np.ndarray:
    return np.round(np.clip(values, 0.0, 1.0) * 255.0).astype(np.uint8)


def _unit(quats: np.ndarray) -> np.ndarray:
    return quats / np.maximum(np.linalg.norm(quats, axis=-1, keepdims=True), 1e-12)


def _header_bytes(header: dict) -> bytes:
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * (-(12 + len(text)) % 4)
    return MAGIC + struct.pack("<I", len(text)) + text
