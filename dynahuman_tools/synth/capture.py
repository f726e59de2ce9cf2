"""`synthesize`: a complete synthetic multi-view capture with exact ground truth.

Layout written under `out/` (EasyMocap, so `dyna ingest --format easymocap` reads it):

    intri.yml, extri.yml              cameras cam00… (OpenCV, world Z up, meters)
    images/<cam>/%06d.jpg             sRGB JPEG (4:4:4, no chroma subsampling)
    mask/<cam>/%06d.png               uint8, 255 = person (silhouette at pixel centres)
    gt/body.npz                       body_model, topology_id, shape [S], pose [F,J,3]
                                      (axis-angle, `BodyModel` convention), transl [F,3], frames [F]
    gt/markers3d.npz                  per layout: <layout> [F,K,3], <layout>_names [K]
                                      (markers of the unclothed body)
    gt/cloth.npz                      cloth [F,V,3] canonical displacements of the GT mesh
                                      (loose fit + swing + the folds the mesh resolves), frames [F]
    gt/cloth_state.npz                the hidden cloth state (`dynamics.ClothState`): regions [R],
                                      kinds [R], phase (rad) / wavelength (m) / offset (m) [R,F],
                                      twist_count, cloth_seed, frames [F]
    gt/textures/%06d.exr              color (sRGB of albedo × shading of the wrinkled surface in
                                      that frame), normal (posed GT-mesh normals, root-normalized),
                                      albedo (sRGB), height (fold height h in meters, 0 on skin)
    gt/textures/identity.exr          A-pose (zero pose, facing −Y, loose fit without folds):
                                      its albedo × its shading, same layers (height 0)
    gt/textures/index.json, valid.png
    gt/meshes/%06d.ply                posed clothed GT mesh (binary PLY, float32)
    synth.json                        config, subject, cloth, lights, colour spaces, framing
                                      (written last)
    preview.png                       with `preview`: all views of the middle frame

Shading is done in texture space on the `atlas_resolution` atlas (`synth.wrinkles`): per
frame the fold heights at its texels give the wrinkled surface's normals and cavities, and
the radiance atlas albedo × Lambert × cavity is what the images read (bilinearly, per
sample) and what the GT colour is: that atlas box-filtered to the texture resolution (what
the images can tell at that resolution; with atlas = texture resolution the images sample
exactly the GT colour). The GT height and albedo are box-filtered the same way. The mesh
carries the motion, the loose fit, the swing of loose parts and the folds its vertex
spacing resolves (`dynamics`). Frames are rendered one after another with the views of a
frame in parallel (the rasterizer's numba threads). Everything derives from the seeds, so a
config gives byte-identical files.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from dynahuman_tools.body import load_body_model
from dynahuman_tools.body.model import BodyModel
from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.body.uv_maps import vertex_normals
from dynahuman_tools.calib.easymocap import write_easymocap
from dynahuman_tools.camera import Camera
from dynahuman_tools.io import write_bytes, write_json, write_npz
from dynahuman_tools.synth import dynamics
from dynahuman_tools.synth.dome import dome_cameras
from dynahuman_tools.synth.garments import (
    Subject,
    anny_landmarks,
    draw_shape,
    make_subject,
    part_weights,
)
from dynahuman_tools.synth.motions import anny_pose, blend_sequence, root_trajectory
from dynahuman_tools.synth.presets import SynthConfig
from dynahuman_tools.synth.preview import write_contact_sheet
from dynahuman_tools.synth.render import UVAtlas, render_frame, sample_buffers, undistortion_maps
from dynahuman_tools.synth.shading import (
    AMBIENT,
    BACKDROP_SRGB,
    LIGHTS,
    backdrop,
    linear_to_srgb,
    normalize,
    srgb_to_linear,
)
from dynahuman_tools.synth.wrinkles import CAVITY_GAIN, CAVITY_MIN, TexelSurface
from dynahuman_tools.texture.exr import write_exr

TEXTURE_LAYERS = {"color": "RGB", "normal": "XYZ", "albedo": "RGB", "height": "Y"}
# Cameras are framed on the cloth-free surface pushed out by this much (m): the folds the
# mesh carries stay inside it whatever the cloth seed, so cameras do not depend on it.
FRAMING_ENVELOPE = 0.02


@dataclass
class PosedSequence:
    """The posed sequence: everything per frame that the renderer and the GT need."""

    pose: np.ndarray  # [F, J, 3]
    transl: np.ndarray  # [F, 3]
    cloth: np.ndarray  # [F, V, 3] canonical displacement of the GT mesh
    vertices: np.ndarray  # [F, V, 3] clothed, posed (the GT mesh)
    normals: np.ndarray  # [F, V, 3]
    base_vertices: np.ndarray  # [F, V, 3] posed with loose fit and swing, without folds
    base_normals: np.ndarray  # [F, V, 3]
    root: np.ndarray  # [F, 4, 4] root transforms
    markers: dict[str, np.ndarray]  # layout → [F, K, 3]
    cloth_state: dynamics.ClothState
    drive: dict[str, tuple[np.ndarray, np.ndarray]]  # `dynamics.cloth_states`
    joints: dict[str, np.ndarray]  # rest joints
    fade: np.ndarray  # [V] garment fade


@dataclass
class SynthResult:
    out: Path
    cameras: list[Camera]
    frames: list[int]
    subject: Subject
    render_seconds: list[float]  # per frame: cloth shading + rasterize + composite
    frame_seconds: list[float]  # per frame: render + encode + write every file
    total_seconds: float
    height_fraction: float  # median over cameras and frames of the mask's height / image height


def _forward(body, pose, shape, transl, displacement=None):
    with torch.no_grad():
        return body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(shape)[None],
                    torch.as_tensor(transl, dtype=torch.float32),
                    None if displacement is None else torch.as_tensor(displacement))


def pose_sequence(body, config: SynthConfig, shape: np.ndarray, subject: Subject) -> PosedSequence:
    """Motion → pose with ground contact → cloth dynamics → clothed posed meshes."""
    shape_t = torch.as_tensor(shape)[None]
    rest_v = body.rest_vertices(shape_t)[0].double().numpy()
    rest_j = body.rest_joints(shape_t)[0].double().numpy()
    names = body.joint_names
    clip = blend_sequence(config.motions, config.frames, config.fps)
    pose = anny_pose(clip, names, rest_j)
    yaw, path = root_trajectory(clip)
    transl = rest_j[0][None] + path
    # Feet on the floor (z = 0): lift the body by its lowest point, plus the jump height.
    bare = _forward(body, pose, shape, transl)
    lowest = bare.vertices[..., 2].min(dim=1).values.double().numpy()
    transl[:, 2] += clip.channels["lift"] - lowest
    bare = _forward(body, pose, shape, transl)
    markers = {layout: body.markers(layout, bare).numpy() for layout in config.marker_layouts}

    faces = body.faces.numpy()
    parts = part_weights(names, body.lbs_weights.numpy())
    fade = dynamics.garment_fade(subject.garment_weight(rest_v, parts), faces)
    rest_normals = vertex_normals(torch.as_tensor(rest_v)[None], body.faces)[0].numpy()
    joints = {n: rest_j[i] for i, n in enumerate(names)}
    cloth_state = dynamics.ClothState.draw(clip.times, np.random.default_rng([config.cloth, 4]))
    drive = dynamics.cloth_states(clip)
    points = dynamics.fold_points(rest_v, parts, fade, joints, cloth_state,
                                  dynamics.MESH_BLUR * dynamics.mean_edge_length(rest_v, faces))
    heights = dynamics.fold_heights(points, drive, cloth_state)
    swing = dynamics.swing_displacements(clip, transl, yaw, rest_v,
                                         dynamics.hem_weight(subject, rest_v, parts),
                                         float(joints["upperleg01.L"][2]), subject.kind == "dress")
    base_d = (dynamics.LOOSE_FIT * fade)[None, :, None] * rest_normals[None] + swing
    cloth = (base_d + heights[..., None] * rest_normals[None]).astype(np.float32)
    base = _forward(body, pose, shape, transl, base_d.astype(np.float32))
    out = _forward(body, pose, shape, transl, cloth)
    return PosedSequence(
        pose=pose.astype(np.float32), transl=transl.astype(np.float32), cloth=cloth,
        vertices=out.vertices.double().numpy(),
        normals=vertex_normals(out.vertices, body.faces).double().numpy(),
        base_vertices=base.vertices.double().numpy(),
        base_normals=vertex_normals(base.vertices, body.faces).double().numpy(),
        root=out.transforms[:, 0].numpy(), markers=markers, cloth_state=cloth_state,
        drive=drive, joints=joints, fade=fade)


def framing_points(seq: PosedSequence) -> np.ndarray:
    """[F·V, 3] what every camera must see: the cloth-free surface of every frame, pushed
    out by `FRAMING_ENVELOPE`."""
    return (seq.base_vertices + FRAMING_ENVELOPE * seq.base_normals).reshape(-1, 3)


def _ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Binary little-endian PLY (float x y z; uchar-counted int vertex_indices), the bytes
    plyfile writes, without its per-face Python loop."""
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    face_rows = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    face_rows["n"] = 3
    face_rows["v"] = faces
    return (header.encode("ascii") + np.ascontiguousarray(vertices, "<f4").tobytes()
            + face_rows.tobytes())


def _encode(ext: str, image: np.ndarray, params: list[int] | None = None) -> bytes:
    ok, buf = cv2.imencode(ext, image, params or [])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {ext} image of shape {image.shape}")
    return buf.tobytes()


class _Downsampler:
    """Render-atlas images → GT texture resolution: each GT texel is the mean of the
    valid atlas texels it covers; GT texels the atlas barely covers (< 25%) read the atlas
    bilinearly at their own surface point instead."""

    def __init__(self, fine: TexelMap, coarse: TexelMap, fine_corner_xy: np.ndarray):
        self.valid = coarse.valid
        self.size = coarse.resolution
        self.same = fine.resolution == coarse.resolution
        self.weight = fine.valid.astype(np.float32)
        self.den = cv2.resize(self.weight, (self.size, self.size), interpolation=cv2.INTER_AREA)
        self.fallback = coarse.valid & (self.den <= 0.25)
        self.tri = coarse.tri_id[self.fallback]
        self.bary = coarse.bary[self.fallback]
        self.corner_xy = fine_corner_xy

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """[Rf, Rf, C] → [R, R, C] float32, zeros off the GT `valid`."""
        channels = image.shape[2]
        if self.same:
            out = image.astype(np.float32, copy=True)
        else:
            size = (self.size, self.size)
            num = cv2.resize(image * self.weight[..., None], size, interpolation=cv2.INTER_AREA)
            out = (num.reshape(self.size, self.size, channels)
                   / np.maximum(self.den, 1e-6)[..., None]).astype(np.float32)
            out[self.fallback] = UVAtlas(image, self.corner_xy).sample(self.tri, self.bary)
        out[~self.valid] = 0.0
        return out


class ClothShading:
    """The render atlas's texels as the wrinkled garment surface: per frame its fold heights
    and radiance atlas (`synth.wrinkles`)."""

    def __init__(self, body, subject: Subject, rest: np.ndarray, parts: np.ndarray,
                 seq: PosedSequence, resolution: int):
        tmap = TexelMap.for_body(body, resolution)
        uv, face_uv = body.uv.numpy(), body.face_uv.numpy()
        self.surface = TexelSurface.build(tmap, rest, uv, face_uv)
        self.albedo = UVAtlas.bake(subject, tmap, rest, parts, uv, face_uv)
        self.texel_albedo = self.albedo.image.reshape(-1, 3)[self.surface.pix]
        points = self.surface.interpolate(rest)
        memberships = np.clip(self.surface.interpolate(parts.astype(np.float64)), 0.0, 1.0)
        masks = subject.garment_masks(points, memberships)
        fade = np.clip(self.surface.interpolate(seq.fade[:, None])[:, 0], 0.0, 1.0)
        fade *= masks["top"] | masks["bottom"]
        self.points = dynamics.fold_points(points, memberships, fade, seq.joints, seq.cloth_state,
                                           dynamics.TEXEL_BLUR * self.surface.footprint)

    def radiance(self, heights: np.ndarray, laplacian: np.ndarray, vertices: np.ndarray,
                 normals: np.ndarray) -> UVAtlas:
        """The linear radiance atlas of the surface `vertices`/`normals` wrinkled by
        `heights` ([N] per texel, with their Laplacian)."""
        shading = self.surface.shading(heights, laplacian, vertices, normals)
        texels = np.clip(self.texel_albedo * shading[:, None], 0.0, 1.0)
        return UVAtlas(self.surface.image(texels), self.albedo.corner_uv)

    def frame(self, seq: PosedSequence, i: int) -> tuple[UVAtlas, np.ndarray]:
        """(radiance atlas, [R, R, 1] fold height image) of frame index `i`."""
        heights, laplacian = dynamics.fold_height(self.points, seq.drive, seq.cloth_state, i)
        atlas = self.radiance(heights, laplacian, seq.base_vertices[i], seq.base_normals[i])
        return atlas, self.surface.image(heights[:, None])


class _TextureWriter:
    """GT textures in UV space: the render atlases box-filtered to the texture resolution."""

    def __init__(self, body, shading: ClothShading, resolution: int):
        self.tmap = TexelMap.for_body(body, resolution)
        self.down = _Downsampler(shading.surface.tmap, self.tmap, shading.albedo.corner_uv)
        self.albedo = self.down(shading.albedo.image)

    def layers(self, radiance: UVAtlas, height: np.ndarray, normals: np.ndarray,
               root: np.ndarray) -> dict:
        """The EXR layers of one frame: radiance atlas, [R, R, 1] height image, [V, 3] GT
        mesh vertex normals (world) and [4, 4] root transform."""
        valid = self.tmap.valid[..., None]
        color = np.where(valid, linear_to_srgb(self.down(radiance.image)), 0.0)
        # Root-normalized normals: the world normals rotated into the root joint's frame.
        local = (normals @ root[:3, :3]).astype(np.float32)
        normal = normalize(self.tmap.interpolate(local))
        albedo = np.where(valid, linear_to_srgb(self.albedo), 0.0)
        return {"color": (color.astype(np.float32), "RGB"),
                "normal": (normal, "XYZ"),
                "albedo": (albedo.astype(np.float32), "RGB"),
                "height": (self.down(height), "Y")}


def _write_ground_truth(out: Path, body, config: SynthConfig, shape, seq: PosedSequence, frames):
    gt = out / "gt"
    frames_a = np.asarray(frames, dtype=np.int32)
    write_npz(gt / "body.npz", body_model=np.array(body.name), topology_id=np.array(body.topology_id),
              shape=shape.astype(np.float32), pose=seq.pose, transl=seq.transl, frames=frames_a,
              joint_names=np.array(body.joint_names), fps=np.float32(config.fps))
    marker_arrays = {}
    for layout, m in seq.markers.items():
        marker_arrays[layout] = m.astype(np.float32)
        marker_arrays[f"{layout}_names"] = np.array(body.marker_layouts()[layout])
    write_npz(gt / "markers3d.npz", frames=frames_a, layouts=np.array(list(seq.markers)),
              **marker_arrays)
    write_npz(gt / "cloth.npz", cloth=seq.cloth, frames=frames_a)
    write_npz(gt / "cloth_state.npz", frames=frames_a, cloth_seed=np.int64(config.cloth),
              **seq.cloth_state.arrays())


def _texture_index(body, config: SynthConfig, frames, tmap: TexelMap) -> dict:
    return {
        "resolution": config.texture_resolution,
        "body_model": body.name,
        "topology_id": body.topology_id,
        "layers": {k: list(v) for k, v in TEXTURE_LAYERS.items()},
        "color_space": "srgb",
        "color_space_note": (
            "color = sRGB encoding of clip(albedo_linear × Lambert shading × fold cavity) of "
            "that frame's wrinkled surface, box-filtered from the render atlas: the same "
            "encoding as the images before JPEG; albedo = sRGB of the linear albedo; normal = "
            "posed unit normals of the GT mesh in the root joint's frame (the folds finer than "
            "the mesh are in height only); height = fold height along the surface normal in "
            "meters (0 on skin; the loose fit and swing are not included)"),
        "compression": "zip",
        "dtype": "float16",
        "uv_origin": "bottom-left (texel row = (1 - v) * R)",
        "valid_texels": int(tmap.valid.sum()),
        "identity": "identity.exr",
        "identity_note": "zero (A-)pose facing -Y, garments with their loose fit but no folds",
        "frames": [int(f) for f in frames],
    }


def height_fraction(mask: np.ndarray) -> float:
    """Rows spanned by the silhouette of a [H, W] mask, as a fraction of H (0 if empty)."""
    rows = np.flatnonzero(mask.any(1))
    return float(rows[-1] - rows[0] + 1) / mask.shape[0] if len(rows) else 0.0


@dataclass
class Scene:
    """Everything a capture is rendered from (all determined by the config's seeds)."""

    body: BodyModel  # Anny
    shape: np.ndarray
    subject: Subject
    rest: np.ndarray  # [V, 3] rest vertices
    parts: np.ndarray  # [V, G] part memberships
    seq: PosedSequence
    cameras: list[Camera]
    backgrounds: np.ndarray  # [C, H, W, 3] linear
    warp_maps: list
    shading: ClothShading


def build_scene(config: SynthConfig) -> Scene:
    """Subject, motion, cloth, cameras, backdrops and the cloth shading of `config`."""
    body = load_body_model("anny")
    shape = draw_shape(np.random.default_rng([config.subject, 0]), body.shape_names)
    rest_j = body.rest_joints(torch.as_tensor(shape)[None])[0].double().numpy()
    subject = make_subject(config.subject, shape, anny_landmarks(body.joint_names, rest_j))
    rng = np.random.default_rng([config.seed, 2])
    seq = pose_sequence(body, config, shape, subject)
    cameras = dome_cameras(framing_points(seq), config.cameras, config.resolution, rng,
                           distortion=config.distortion, fit_margin=config.framing_margin,
                           distance=config.camera_distance, elevations_deg=config.ring_elevations)
    backdrops = np.stack([backdrop(config.resolution, config.resolution, rng) for _ in cameras])
    rest = body.rest_vertices(torch.as_tensor(shape)[None])[0].double().numpy()
    parts = part_weights(body.joint_names, body.lbs_weights.numpy())
    return Scene(body=body, shape=shape, subject=subject, rest=rest, parts=parts, seq=seq,
                 cameras=cameras, backgrounds=srgb_to_linear(backdrops).astype(np.float32),
                 warp_maps=[undistortion_maps(c) if c.has_distortion else None for c in cameras],
                 shading=ClothShading(body, subject, rest, parts, seq, config.atlas_resolution))


def synthesize(out: str | Path, config: SynthConfig, *, progress: bool = False) -> SynthResult:
    """Write the synthetic capture of `config` to `out` (see the module docstring)."""
    start = time.perf_counter()
    out = Path(out)
    scene = build_scene(config)
    body, shape, subject, seq, cameras = (scene.body, scene.shape, scene.subject, scene.seq,
                                          scene.cameras)
    shading, rest_v = scene.shading, scene.rest
    frames = list(range(config.frames))
    faces = body.faces.numpy()
    textures = _TextureWriter(body, shading, config.texture_resolution)

    write_easymocap({c.name: c for c in cameras}, out / "intri.yml", out / "extri.yml")
    _write_ground_truth(out, body, config, shape, seq, frames)
    tex_dir = out / "gt" / "textures"
    write_json(tex_dir / "index.json", _texture_index(body, config, frames, textures.tmap))
    write_bytes(tex_dir / "valid.png", _encode(".png", textures.tmap.valid.astype(np.uint8) * 255))
    identity_v, identity_n, identity_root = _identity_mesh(body, shape, rest_v, seq.fade)
    flat = np.zeros(shading.surface.count, np.float32)
    write_exr(tex_dir / "identity.exr",
              textures.layers(shading.radiance(flat, flat, identity_v, identity_n),
                              shading.surface.image(flat[:, None]), identity_n, identity_root),
              compression="zip")

    render_seconds, frame_seconds, fractions = [], [], []
    buffers = sample_buffers(cameras, config.ssaa)
    preview_frame = frames[len(frames) // 2]
    columns = (TextColumn("[bold]synth[/] frame {task.completed}/{task.total}"), BarColumn(),
               MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task("frames", total=len(frames))
        for i, frame in enumerate(frames):
            t0 = time.perf_counter()
            radiance, height = shading.frame(seq, i)
            images = render_frame(radiance, faces, seq.vertices[i], cameras, scene.backgrounds,
                                  ssaa=config.ssaa, warp_maps=scene.warp_maps, fragments=buffers)
            render_seconds.append(time.perf_counter() - t0)
            for cam, rgb, mask in zip(cameras, images.rgb, images.mask):
                jpg = _encode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                              [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality,
                               cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
                write_bytes(out / "images" / cam.name / f"{frame:06d}.jpg", jpg)
                write_bytes(out / "mask" / cam.name / f"{frame:06d}.png", _encode(".png", mask))
                fractions.append(height_fraction(mask))
            write_exr(tex_dir / f"{frame:06d}.exr",
                      textures.layers(radiance, height, seq.normals[i], seq.root[i]),
                      compression="zip")
            write_bytes(out / "gt" / "meshes" / f"{frame:06d}.ply", _ply_bytes(seq.vertices[i], faces))
            if config.preview and frame == preview_frame:
                write_contact_sheet(out / "preview.png", list(images.rgb),
                                    [f"{c.name}  frame {frame}" for c in cameras])
            frame_seconds.append(time.perf_counter() - t0)
            bar.advance(task)

    total = time.perf_counter() - start
    framing = float(np.median(fractions))
    write_json(out / "synth.json", _metadata(config, subject, cameras, frames, framing))
    return SynthResult(out=out, cameras=cameras, frames=frames, subject=subject,
                       render_seconds=render_seconds, frame_seconds=frame_seconds,
                       total_seconds=total, height_fraction=framing)


def _identity_mesh(body, shape, rest: np.ndarray, fade: np.ndarray):
    """(vertices, normals, root) of the A-pose with the static loose fit only."""
    rest_normals = vertex_normals(torch.as_tensor(rest)[None], body.faces)[0].numpy()
    loose = (dynamics.LOOSE_FIT * fade[:, None] * rest_normals).astype(np.float32)[None]
    rest_root = body.rest_joints(torch.as_tensor(shape)[None])[0, 0].double().numpy()
    out = _forward(body, np.zeros((1, body.num_joints, 3)), shape, rest_root[None], loose)
    normals = vertex_normals(out.vertices, body.faces)
    return out.vertices[0].double().numpy(), normals[0].double().numpy(), out.transforms[0, 0].numpy()


def _metadata(config: SynthConfig, subject: Subject, cameras, frames, framing: float) -> dict:
    return {
        "format": "dyna-synth",
        "version": 2,
        "config": config.to_dict(),
        "fps": config.fps,
        "frames": [int(f) for f in frames],
        "cameras": [c.name for c in cameras],
        "world": {"up": "+z", "units": "meters", "floor": "z = 0", "subject_faces_at_start": "-y"},
        "subject": {
            "seed": subject.seed, "shape": [float(s) for s in subject.shape],
            "garments": subject.kind, "top_pattern": subject.top.pattern,
            "bottom_pattern": subject.bottom.pattern,
        },
        "cloth": {
            "seed": config.cloth,
            "regions": [{"name": r.name, "kind": r.kind, "joint": r.joint} for r in dynamics.REGIONS],
            "state": "gt/cloth_state.npz",
            "max_fold_m": dynamics.MAX_FOLD,
        },
        "lighting": {
            "model": "lambert + ambient, fixed in the world frame, times a fold cavity factor",
            "ambient": AMBIENT,
            "directional": [{"towards_light": (d / np.linalg.norm(d)).round(6).tolist(),
                             "intensity": i} for d, i in LIGHTS],
            "cavity": f"clip(1 - {CAVITY_GAIN} m * max(0, laplacian of fold height), {CAVITY_MIN}, 1)",
        },
        "color": {
            "images": "sRGB JPEG of clip(albedo_linear × shading × cavity); all linear",
            "gt_textures": "sRGB (same encoding as the images), see gt/textures/index.json",
            "backdrop_srgb": BACKDROP_SRGB.tolist(),
        },
        "ssaa": config.ssaa,
        "framing": {"median_mask_height_fraction": round(framing, 4),
                    "margin": config.framing_margin},
    }
