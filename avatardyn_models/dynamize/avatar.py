"""Static avatar inputs of `dyna dynamize`: recognise the file, load it, and render it into a
multi-view capture that `dyna run` processes like a real one (identity fitting, part 1).

Avatar kinds (`detect_avatar_kind`):

- ``gaussians``: an INRIA 3DGS `.ply` (`x y z f_dc_* opacity scale_* rot_*`, e.g. an LHM
  export), read with `avatardyn_models.gaussians.read_ply`;
- ``mesh``: `.obj` / `.glb` / `.gltf` / `.ply` with faces and either UVs + a texture image
  (sampled per pixel) or vertex colours (unwrapped with xatlas and baked into a texture, so
  one textured-mesh render path serves both);
- ``dataset``: a folder that already is a multi-view capture: an ingested dataset
  (`dataset.json`) or a capture layout `dyna ingest` reads (`detect_capture_layout`).

Frame of the avatar: the body model's world frame, as `dyna synth` captures it — meters,
+z up, facing −y (a Y-up avatar such as a glTF or SMPL-X/LHM export is rotated with
``up="+y"``). Standing on z = 0 is expected but not required: the cameras look at the
avatar's bounding box. A box whose height is not a person's in meters (0.5–2.5 m) is an
error that names the height and the likely unit or axis fix.

Capture written by `render_avatar_capture` (the EasyMocap layout of `dyna synth`, so
`dyna ingest --format easymocap` / `dyna run` read it):

    intri.yml, extri.yml      cameras cam00… (pinhole, no distortion, world = avatar frame)
    images/<cam>/%06d.jpg     sRGB JPEG (4:4:4), unlit avatar colours over a flat backdrop
    mask/<cam>/%06d.png       uint8, 255 = avatar
    avatar.json               source file, kind, bounds, rotation applied, renderer, cameras
                              (written last: its presence marks a complete capture)

Every frame of a capture is the same still image (the temporal stages need a few frames).
"""

from __future__ import annotations

import hashlib
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch

from avatardyn_models.dynamize.virtual_dome import (
    BACKGROUND_SRGB,
    MASK_ALPHA,
    TexturedMesh,
    avatar_dome,
    render_gaussian_views,
    render_mesh_views,
)
from avatardyn_models.gaussians import Gaussians, read_ply
from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.calib.easymocap import write_easymocap
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import write_bytes, write_json

AVATAR_KINDS = ("gaussians", "mesh", "dataset")
MESH_EXTS = (".obj", ".glb", ".gltf", ".ply")
GAUSSIAN_PROPERTIES = ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                       "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")
PERSON_HEIGHT_M = (0.5, 2.5)
UP_AXES = ("+z", "+y")
# +y up, facing +z (glTF, SMPL-X, LHM) → +z up, facing −y: +90° about x.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
CAPTURE_FORMAT = "dyna-avatar-capture"

_PLY_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2,
              "ushort": 2, "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4,
              "float": 4, "float32": 4, "double": 8, "float64": 8}
_PLY_HEADER_BYTES = 1 << 16
_KINDS_FIX = ("pass a 3DGS .ply, a textured or vertex-coloured mesh (.obj/.glb/.gltf/.ply), "
              "or a multi-view capture folder")


# ---- what kind of avatar ------------------------------------------------------------


def detect_avatar_kind(path: str | Path) -> str:
    """"gaussians", "mesh" or "dataset" for an avatar input; cheap (reads a PLY header only).

    Raises DynaError naming the file, what was found and the fix for a missing path, an
    unknown extension, a broken, truncated or empty `.ply`, or a folder that is no capture.
    """
    path = Path(path)
    if path.is_dir():
        detect_capture_layout(path)
        return "dataset"
    if not path.is_file():
        raise DynaError("the avatar file does not exist", path=path, fix=_KINDS_FIX)
    suffix = path.suffix.lower()
    if suffix not in MESH_EXTS:
        raise DynaError(f"unknown avatar file kind '{suffix or '(no extension)'}'", path=path,
                        fix=_KINDS_FIX)
    if path.stat().st_size == 0:
        raise DynaError("the avatar file is empty (0 bytes)", path=path, fix=_KINDS_FIX)
    return _ply_kind(path) if suffix == ".ply" else "mesh"


def detect_capture_layout(folder: str | Path) -> str:
    """"dataset" for an ingested dataset (`dataset.json`), else the `dyna ingest` format of
    the capture in `folder` (easymocap, zju, colmap, actorshq, mvhumanpp), by its files.

    The `folders` layout needs an explicit calibration and is never guessed.
    """
    folder = Path(folder)
    for name, present in _LAYOUT_FILES.items():
        if present(folder):
            return name
    raise DynaError(
        "the folder is neither a dataset (no dataset.json) nor a capture layout dyna ingest "
        "recognises (no intri.yml+extri.yml, annots.npy, sparse/, calibration.csv, cameras/)",
        path=folder,
        fix="ingest the capture first (`dyna ingest SRC DATASET --format ...`) and pass the "
            "dataset, or pass an avatar file")


_LAYOUT_FILES: dict[str, Callable[[Path], bool]] = {
    "dataset": lambda p: (p / "dataset.json").is_file(),
    "easymocap": lambda p: (p / "intri.yml").is_file() and (p / "extri.yml").is_file(),
    "zju": lambda p: (p / "annots.npy").is_file(),
    "colmap": lambda p: (p / "sparse").is_dir() and (p / "images").is_dir(),
    "actorshq": lambda p: (p / "calibration.csv").is_file(),
    "mvhumanpp": lambda p: (p / "cameras").is_dir() and (p / "images").is_dir(),
}


def _ply_kind(path: Path) -> str:
    elements, fmt, header_bytes = _ply_header(path)
    vertex = elements.get("vertex")
    if vertex is None or vertex[0] == 0:
        raise DynaError("the .ply holds no vertices (empty 'vertex' element)", path=path,
                        fix=_KINDS_FIX)
    if fmt != "ascii":
        _check_ply_length(path, elements, header_bytes)
    names = set(vertex[1])
    missing = [p for p in GAUSSIAN_PROPERTIES if p not in names]
    if not missing:
        return "gaussians"
    if elements.get("face", (0,))[0] > 0:
        return "mesh"
    if any(p in names for p in GAUSSIAN_PROPERTIES[3:]):
        raise DynaError(f"an incomplete 3DGS .ply: properties {', '.join(missing)} missing",
                        path=path, fix="export with the INRIA layout "
                                       "(x y z f_dc_* opacity scale_* rot_*)")
    raise DynaError(f"a point cloud of {vertex[0]} points: no faces and no 3DGS properties",
                    path=path, fix=_KINDS_FIX)


def _ply_header(path: Path) -> tuple[dict[str, tuple[int, list[str], int | None]], str, int]:
    """element name → (count, property names, bytes per row or None with list properties),
    the format and the header's length in bytes."""
    with open(path, "rb") as f:
        head = f.read(_PLY_HEADER_BYTES)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        what = "does not start with 'ply'" if not head.startswith(b"ply") else "has no end_header"
        raise DynaError(f"a broken .ply: the file {what}", path=path,
                        fix="re-export the file (a binary little-endian PLY)")
    header_bytes = head.index(b"\n", end) + 1 if b"\n" in head[end:] else len(head)
    elements: dict[str, tuple[int, list[str], int | None]] = {}
    fmt, current = "", None
    for line in head[:end].decode("ascii", errors="replace").splitlines():
        words = line.split()
        try:
            if words[:1] == ["format"]:
                fmt = words[1]
            elif words[:1] == ["element"]:
                current = words[1]
                elements[current] = (int(words[2]), [], 0)
            elif words[:1] == ["property"] and current is not None:
                count, props, row = elements[current]
                size = None if words[1] == "list" or row is None else row + _PLY_SIZES[words[1]]
                elements[current] = (count, props + [words[-1]], size)
        except (IndexError, ValueError, KeyError) as err:
            raise DynaError(f"a broken .ply header line '{line.strip()}'", path=path,
                            fix="re-export the file (a binary little-endian PLY)") from err
    return elements, fmt, header_bytes


def _check_ply_length(path: Path, elements: dict, header_bytes: int) -> None:
    """A binary PLY must hold at least the bytes of its fixed-size leading elements."""
    needed = header_bytes
    for count, _, row in elements.values():
        if row is None:
            break
        needed += count * row
    size = path.stat().st_size
    if size < needed:
        raise DynaError(f"a truncated .ply: {size} bytes, its header promises at least {needed}",
                        path=path, fix="the file was cut off (interrupted copy/download?): "
                                       "copy or export it again")


# ---- loading ------------------------------------------------------------------------


def load_gaussian_avatar(path: str | Path, *, up: str = "+z") -> Gaussians:
    """A 3DGS `.ply` as `Gaussians` in the +z-up avatar frame (rotated from `up`).

    Raises DynaError for an unreadable file, non-finite centres, or a size that is not a
    person's in meters (`check_person_extent`)."""
    path = Path(path)
    gaussians = read_ply(path)
    if not bool(torch.isfinite(gaussians.means).all()):
        raise DynaError("some Gaussian centres are NaN or infinite", path=path,
                        fix="remove the non-finite Gaussians and export again")
    if up != "+z":
        rotation = torch.as_tensor(_up_rotation(up), dtype=torch.float32)
        gaussians = Gaussians(gaussians.means @ rotation.T, _rotate_quats(gaussians.quats, rotation),
                              gaussians.scales, gaussians.opacities, gaussians.colors)
    check_person_extent(*avatar_bounds(gaussians), path)
    return gaussians


def load_mesh_avatar(path: str | Path, *, up: str = "+z", bake_resolution: int = 1024) -> TexturedMesh:
    """A textured or vertex-coloured mesh as a `TexturedMesh` in the +z-up avatar frame.

    UVs + a texture image are used as they are (a glTF base-colour factor multiplies the
    texture in linear light, as the glTF spec says; an OBJ's Kd beside its map_Kd is
    ignored, as most importers do); vertex (or face) colours without a texture are baked into a
    `bake_resolution`² texture over an xatlas unwrap. A mesh with neither, or one that is
    not a person's size in meters (`check_person_extent`, checked before baking), is a
    DynaError.
    """
    import trimesh

    path = Path(path)
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:  # trimesh raises many types for malformed files
        raise DynaError(f"cannot read the mesh ({type(err).__name__}: {err})", path=path,
                        fix="re-export it as .obj (with its .mtl and texture) or .glb") from err
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64)
    if len(faces) == 0:
        raise DynaError("the mesh has no faces", path=path, fix=_KINDS_FIX)
    vertices = np.asarray(mesh.vertices, np.float64) @ _up_rotation(up).T
    if not np.isfinite(vertices).all():
        raise DynaError("some mesh vertices are NaN or infinite", path=path,
                        fix="clean the mesh and export it again")
    check_person_extent(vertices.min(0), vertices.max(0), path)
    texture = _texture_image(mesh)
    uv = getattr(mesh.visual, "uv", None)
    if texture is not None and uv is not None and len(uv) == len(vertices):
        return TexturedMesh.from_uv(vertices, faces, np.asarray(uv, np.float64), faces, texture)
    if getattr(mesh.visual, "kind", None) in ("vertex", "face"):
        colors = np.asarray(mesh.visual.vertex_colors, np.float64)[:, :3] / 255.0
        return bake_vertex_colors(vertices, faces, colors, bake_resolution)
    raise DynaError("the mesh has neither UVs with a texture image nor vertex colours",
                    path=path, fix="export it with its texture (.obj + .mtl + image, or .glb) "
                                   "or with vertex colours")


def bake_vertex_colors(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray,
                       resolution: int = 1024) -> TexturedMesh:
    """Unwrap a mesh with xatlas and bake per-vertex sRGB colours [V, 3] into an R² texture.

    vertices [V, 3], faces [F, 3]. Texels outside the charts within 4 texels of one take
    the nearest chart's colours, so bilinear reads at chart borders stay on the surface.
    """
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = int(resolution)
    pack.padding = 2
    atlas.generate(pack_options=pack)
    _, face_uv, uv = atlas[0]
    # xatlas keeps the face order and corner order: faces == vmapping[face_uv].
    tmap = TexelMap.build(faces, uv, face_uv, resolution, dilation=4, topology_id="avatar-bake")
    texture = tmap.interpolate(np.asarray(colors, np.float64))
    return TexturedMesh.from_uv(vertices, faces, uv.astype(np.float64), face_uv,
                                np.clip(texture, 0.0, 1.0), baked=True)


def _texture_image(mesh) -> np.ndarray | None:
    """[H, W, 3] float32 sRGB base colour of a trimesh TextureVisuals, or None."""
    material = getattr(mesh.visual, "material", None)
    if material is None:
        return None
    image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
    if image is None:
        return None
    srgb = np.asarray(image.convert("RGB"), np.float32) / 255.0
    factor = getattr(material, "baseColorFactor", None)
    if factor is not None and not np.all(np.asarray(factor)[:3] >= 255):
        # glTF multiplies the (sRGB-decoded) texture by a linear factor.
        linear = _srgb_to_linear(srgb) * (np.asarray(factor, np.float32)[:3] / 255.0)
        srgb = _linear_to_srgb(linear)
    return srgb.astype(np.float32)


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def _up_rotation(up: str) -> np.ndarray:
    if up not in UP_AXES:
        raise DynaError(f"up axis '{up}' is not supported", fix=f"use one of {', '.join(UP_AXES)}")
    return np.eye(3) if up == "+z" else Y_UP_TO_Z_UP


def _rotate_quats(quats: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """[N, 4] (w, x, y, z) rotations pre-multiplied by the rotation matrix [3, 3]."""
    w, x, y, z = _matrix_quat(rotation.double().numpy())
    a = quats.double()
    out = torch.stack([
        w * a[:, 0] - x * a[:, 1] - y * a[:, 2] - z * a[:, 3],
        w * a[:, 1] + x * a[:, 0] + y * a[:, 3] - z * a[:, 2],
        w * a[:, 2] - x * a[:, 3] + y * a[:, 0] + z * a[:, 1],
        w * a[:, 3] + x * a[:, 2] - y * a[:, 1] + z * a[:, 0],
    ], 1)
    return out.to(quats.dtype)


def _matrix_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a proper rotation matrix with trace > −1 (true for Y_UP_TO_Z_UP)."""
    w = 0.5 * np.sqrt(1.0 + np.trace(R))
    return (w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
            (R[1, 0] - R[0, 1]) / (4 * w))


# ---- bounds -------------------------------------------------------------------------


def avatar_bounds(avatar: Gaussians | TexturedMesh) -> tuple[np.ndarray, np.ndarray]:
    """(lo [3], hi [3]) of the avatar: a mesh's vertex box; for Gaussians, the 0.1–99.9 %
    quantiles of the visible (opacity > 0.05) centres, so a few floaters do not shrink
    the person in every view."""
    if isinstance(avatar, TexturedMesh):
        return avatar.vertices.min(0), avatar.vertices.max(0)
    means = avatar.means.detach().cpu().double().numpy()
    visible = avatar.opacities.detach().cpu().numpy() > 0.05
    points = means[visible] if visible.sum() >= 10 else means
    return np.quantile(points, 0.001, axis=0), np.quantile(points, 0.999, axis=0)


def check_person_extent(lo: np.ndarray, hi: np.ndarray, path: str | Path) -> None:
    """DynaError unless the box [lo, hi] stands `PERSON_HEIGHT_M` tall along +z (meters),
    with the likely unit or axis fix."""
    extent = np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
    height = float(extent[2])
    low, high = PERSON_HEIGHT_M
    if low <= height <= high:
        return
    fix = (f"the avatar must be in meters, +z up (a person is {low}–{high} m tall): "
           "scale or rotate it before exporting")
    for factor, unit in ((0.001, "millimetres"), (0.01, "centimetres"), (0.0254, "inches")):
        if low <= height * factor <= high:
            fix = f"it looks like {unit}: scale it by {factor:g} to meters"
            break
    else:
        axis = int(np.argmax(extent[:2]))
        if low <= extent[axis] <= high and extent[axis] > 1.5 * max(height, 1e-9):
            fix = (f"it looks {'xy'[axis]}-up: rotate it so +z is up"
                   + (" (or declare up='+y')" if axis == 1 else ""))
    raise DynaError(
        f"the avatar is {height:.4g} tall along +z (box {np.round(extent, 3).tolist()}), "
        f"not a person in meters ({low}–{high})", path=path, fix=fix)


# ---- the capture --------------------------------------------------------------------


def render_avatar_capture(
    avatar_path: str | Path,
    out_dir: str | Path,
    *,
    cameras: int = 16,
    resolution: int = 384,
    frames: int = 1,
    seed: int = 0,
    up: str = "+z",
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Render a static avatar file from a virtual dome into an EasyMocap capture in `out_dir`.

    avatar_path: a "gaussians" or "mesh" avatar (see `detect_avatar_kind`; a "dataset"
    is already a capture: ingest it instead). cameras: dome cameras cam00… (cam00 in
    front, on −y); resolution: square image size in pixels; frames: how many (identical)
    frames 000000… to write; seed: the dome's random distances, fields of view and ring
    offsets; up: the avatar file's up axis ("+z", or "+y" for glTF/SMPL-X/LHM exports,
    rotated to +z up facing −y); overwrite: replace an earlier avatar capture in
    `out_dir`. `progress(done, total)` is called per camera written.

    Returns `out_dir`. Every check (file kind, loading, size in meters, output folder)
    runs before anything is rendered or written.
    """
    avatar_path, out = Path(avatar_path), Path(out_dir)
    kind = detect_avatar_kind(avatar_path)
    if kind == "dataset":
        raise DynaError("this avatar is already a multi-view capture; nothing to render",
                        path=avatar_path, fix="ingest it directly (its layout: "
                        f"{detect_capture_layout(avatar_path)})")
    _check_settings(cameras, resolution, frames)
    _check_output(out, overwrite)
    started = time.perf_counter()
    if kind == "gaussians":
        avatar = load_gaussian_avatar(avatar_path, up=up)
    else:
        avatar = load_mesh_avatar(avatar_path, up=up)
    lo, hi = avatar_bounds(avatar)
    dome = avatar_dome(lo, hi, cameras, resolution, seed)
    render_views = render_gaussian_views if kind == "gaussians" else render_mesh_views
    rgb, mask = render_views(avatar, dome)
    render_seconds = time.perf_counter() - started
    _clear_output(out)
    write_easymocap({c.name: c for c in dome}, out / "intri.yml", out / "extri.yml")
    for k, cam in enumerate(dome):
        _write_views(out, cam.name, rgb[k], mask[k], frames)
        if progress is not None:
            progress(k + 1, len(dome))
    write_json(out / "avatar.json", _metadata(avatar_path, kind, avatar, up, lo, hi, dome,
                                              frames, seed, render_seconds))
    return out


def _check_settings(cameras: int, resolution: int, frames: int) -> None:
    for name, value, least in (("cameras", cameras, 2), ("resolution", resolution, 32),
                               ("frames", frames, 1)):
        if int(value) < least:
            raise DynaError(f"{name}={value} is too small", fix=f"use {name} >= {least}")


def _check_output(out: Path, overwrite: bool) -> None:
    if not out.exists() or not any(out.iterdir()):
        return
    if not (out / "avatar.json").is_file():
        raise DynaError("the output folder is not empty and holds no avatar capture", path=out,
                        fix="pass an empty or new folder")
    if not overwrite:
        raise DynaError("the output folder already holds an avatar capture", path=out,
                        fix="pass overwrite=True (--overwrite) or a new folder")


def _clear_output(out: Path) -> None:
    # Only what this module writes is removed: stale cameras would otherwise stay.
    for name in ("images", "mask"):
        shutil.rmtree(out / name, ignore_errors=True)
    for name in ("avatar.json", "intri.yml", "extri.yml"):
        (out / name).unlink(missing_ok=True)


def _write_views(out: Path, camera: str, rgb: np.ndarray, mask: np.ndarray, frames: int) -> None:
    jpg = _encode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                  [cv2.IMWRITE_JPEG_QUALITY, 95,
                   cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
    png = _encode(".png", mask)
    for frame in range(frames):
        write_bytes(out / "images" / camera / f"{frame:06d}.jpg", jpg)
        write_bytes(out / "mask" / camera / f"{frame:06d}.png", png)


def _encode(ext: str, image: np.ndarray, params: list[int] | None = None) -> bytes:
    ok, buf = cv2.imencode(ext, image, params or [])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {ext} image of shape {image.shape}")
    return buf.tobytes()


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _metadata(path: Path, kind: str, avatar, up: str, lo, hi, dome, frames: int, seed: int,
              seconds: float) -> dict:
    if kind == "gaussians":
        stats = {"gaussians": len(avatar), "sh_degree": avatar.sh_degree}
        renderer = (f"avatardyn_models.gaussians.render, backend cpu, colours as sRGB, "
                    f"mask = alpha > {MASK_ALPHA}")
    else:
        stats = {"vertices": int(len(avatar.vertices)), "faces": int(len(avatar.faces)),
                 "texture": list(avatar.texture.shape[:2]),
                 "colors": "vertex colours baked over an xatlas unwrap" if avatar.baked
                 else "UV texture"}
        renderer = "dynahuman_tools.raster, unlit texture colour, mask = face coverage at pixel centres"
    return {
        "format": CAPTURE_FORMAT,
        "version": 1,
        "source": {"path": str(path.resolve()), "kind": kind, "bytes": path.stat().st_size,
                   "sha256": _sha256(path), **stats},
        "world": {"up": "+z", "units": "meters", "faces": "-y", "source_up": up,
                  "world_from_source": _up_rotation(up).tolist()},
        "bounds": {"min": np.round(lo, 5).tolist(), "max": np.round(hi, 5).tolist(),
                   "height": round(float(hi[2] - lo[2]), 5)},
        "render": {"renderer": renderer, "shading": "unlit (the avatar's colours as they are)",
                   "background_srgb": BACKGROUND_SRGB.round(4).tolist(),
                   "load_and_render_seconds": round(seconds, 3)},
        "cameras": [c.name for c in dome],
        "resolution": int(dome[0].width),
        "frames": list(range(frames)),
        "seed": int(seed),
        "note": "every frame is the same still image of the static avatar",
    }
