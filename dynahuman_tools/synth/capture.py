"""`synthesize`: a complete synthetic multi-view capture with exact ground truth.

Layout written under `out/` (EasyMocap, so `dyna ingest --format easymocap` reads it):

    intri.yml, extri.yml              cameras cam00… (OpenCV, world Z up, meters)
    images/<cam>/%06d.jpg             sRGB JPEG (4:4:4, no chroma subsampling)
    mask/<cam>/%06d.png               uint8, 255 = person (silhouette at pixel centres)
    gt/body.npz                       body_model, topology_id, shape [S], pose [F,J,3]
                                      (axis-angle, `BodyModel` convention), transl [F,3], frames [F]
    gt/markers3d.npz                  per layout: <layout> [F,K,3], <layout>_names [K]
                                      (markers of the unclothed body)
    gt/cloth.npz                      cloth [F,V,3] canonical displacements, frames [F]
    gt/textures/%06d.exr              color (sRGB of albedo × Lambert shading of that frame),
                                      normal (posed, root-normalized), albedo (sRGB)
    gt/textures/identity.exr          A-pose (zero pose, facing −Y, loose fit without folds):
                                      its albedo × its shading, same layers
    gt/textures/index.json, valid.png
    gt/meshes/%06d.ply                posed clothed GT mesh (binary PLY, float32)
    synth.json                        config, subject, lights, colour spaces (written last)
    preview.png                       with `preview`: all views of the middle frame

Images read the albedo bilinearly from an `atlas_resolution` bake of the subject's solid
texture; the GT albedo is that atlas box-filtered to the texture resolution (what the
images can tell at that resolution; with atlas = texture resolution, the images sample
exactly the GT albedo). Frames are rendered
one after another with the views of a frame in parallel (the
rasterizer's numba threads). Everything derives from the seeds, so a config gives
byte-identical files.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from plyfile import PlyData, PlyElement
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from dynahuman_tools.body import load_body_model
from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.body.uv_maps import posed_normal_map, vertex_normals
from dynahuman_tools.calib.easymocap import write_easymocap
from dynahuman_tools.camera import Camera
from dynahuman_tools.io import write_bytes, write_json, write_npz
from dynahuman_tools.synth import dynamics
from dynahuman_tools.synth.dome import dome_cameras
from dynahuman_tools.synth.garments import (
    GROUPS,
    Subject,
    anny_landmarks,
    draw_shape,
    make_subject,
    part_weights,
)
from dynahuman_tools.synth.motions import anny_pose, blend_sequence, root_trajectory
from dynahuman_tools.synth.presets import SynthConfig
from dynahuman_tools.synth.preview import write_contact_sheet
from dynahuman_tools.synth.render import AlbedoAtlas, render_frame, undistortion_maps
from dynahuman_tools.synth.shading import (
    AMBIENT,
    BACKDROP_SRGB,
    LIGHTS,
    backdrop,
    linear_to_srgb,
    shade,
    srgb_to_linear,
)
from dynahuman_tools.texture.exr import write_exr

TEXTURE_LAYERS = {"color": "RGB", "normal": "XYZ", "albedo": "RGB"}


@dataclass
class PosedSequence:
    """The posed sequence: everything per frame that the renderer and the GT need."""

    pose: np.ndarray  # [F, J, 3]
    transl: np.ndarray  # [F, 3]
    cloth: np.ndarray  # [F, V, 3]
    vertices: np.ndarray  # [F, V, 3] clothed, posed
    normals: np.ndarray  # [F, V, 3]
    root: np.ndarray  # [F, 4, 4] root transforms
    markers: dict[str, np.ndarray]  # layout → [F, K, 3]


@dataclass
class SynthResult:
    out: Path
    cameras: list[Camera]
    frames: list[int]
    subject: Subject
    render_seconds: list[float]  # per frame: rasterize + shade + composite
    frame_seconds: list[float]  # per frame: render + encode + write every file
    total_seconds: float


def _forward(body, pose, shape, transl, displacement=None):
    with torch.no_grad():
        return body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(shape)[None],
                    torch.as_tensor(transl, dtype=torch.float32),
                    None if displacement is None else torch.as_tensor(displacement))


def pose_sequence(body, config: SynthConfig, shape: np.ndarray, subject: Subject,
                  rng: np.random.Generator) -> PosedSequence:
    """Motion → pose with ground contact → cloth dynamics → clothed posed meshes."""
    shape_t = torch.as_tensor(shape)[None]
    rest_v = body.rest_vertices(shape_t)[0].double().numpy()
    rest_j = body.rest_joints(shape_t)[0].double().numpy()
    names = body.joint_names
    clip = blend_sequence(config.motions, config.frames, config.fps)
    pose = anny_pose(clip, names, rest_j)
    _, path = root_trajectory(clip)
    transl = rest_j[0][None] + path
    # Feet on the floor (z = 0): lift the body by its lowest point, plus the jump height.
    bare = _forward(body, pose, shape, transl)
    lowest = bare.vertices[..., 2].min(dim=1).values.double().numpy()
    transl[:, 2] += clip.channels["lift"] - lowest
    bare = _forward(body, pose, shape, transl)
    markers = {layout: body.markers(layout, bare).numpy() for layout in config.marker_layouts}

    faces = body.faces.numpy()
    parts = part_weights(names, body.lbs_weights.numpy())
    garment = dynamics.smooth_mask(subject.garment_weight(rest_v, parts), faces)
    rest_normals = vertex_normals(torch.as_tensor(rest_v)[None], body.faces)[0].numpy()
    basis = dynamics.fold_basis(rest_v, {n: rest_j[i] for i, n in enumerate(names)},
                                {g: parts[:, k].astype(np.float64) for k, g in enumerate(GROUPS)},
                                garment, rng)
    cloth = dynamics.cloth_displacements(basis, dynamics.cloth_states(clip), rest_normals, garment)
    out = _forward(body, pose, shape, transl, cloth)
    normals = vertex_normals(out.vertices, body.faces)
    return PosedSequence(pose=pose.astype(np.float32), transl=transl.astype(np.float32), cloth=cloth,
                     vertices=out.vertices.double().numpy(), normals=normals.double().numpy(),
                     root=out.transforms[:, 0].numpy(), markers=markers)


def _ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    v = np.empty(len(vertices), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = vertices.astype(np.float32).T
    f = np.empty(len(faces), dtype=[("vertex_indices", "<i4", (3,))])
    f["vertex_indices"] = faces.astype(np.int32)
    buf = io.BytesIO()
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")],
            text=False, byte_order="<").write(buf)
    return buf.getvalue()


def _encode(ext: str, image: np.ndarray, params: list[int] | None = None) -> bytes:
    ok, buf = cv2.imencode(ext, image, params or [])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {ext} image of shape {image.shape}")
    return buf.tobytes()


def box_filtered_albedo(point: AlbedoAtlas, render: AlbedoAtlas, valid_hi: np.ndarray) -> np.ndarray:
    """[R, R, 3] the render atlas averaged over each GT texel (where it is defined).

    The images sample the (finer) render atlas, so the texture a perfect embedding can
    recover at R is its box filter, not the albedo function point-sampled at R; texels the
    fine atlas barely covers keep the point sample.
    """
    R = point.image.shape[0]
    weight = valid_hi.astype(np.float32)
    num = cv2.resize(render.image * weight[..., None], (R, R), interpolation=cv2.INTER_AREA)
    den = cv2.resize(weight, (R, R), interpolation=cv2.INTER_AREA)[..., None]
    return np.where(den > 0.25, num / np.maximum(den, 1e-6), point.image).astype(np.float64)


class _TextureWriter:
    """GT textures in UV space: per-texel albedo is fixed, shading follows each frame."""

    def __init__(self, body, subject: Subject, rest: np.ndarray, parts: np.ndarray, resolution: int,
                 atlas_resolution: int):
        self.body = body
        self.tmap = TexelMap.for_body(body, resolution)
        uv, face_uv = body.uv.numpy(), body.face_uv.numpy()
        self.atlas = AlbedoAtlas.bake(subject, self.tmap, rest, parts, uv, face_uv)
        if atlas_resolution == resolution:
            self.render_atlas = self.atlas
            self.albedo = self.atlas.image.astype(np.float64)
        else:
            fine = TexelMap.for_body(body, atlas_resolution)
            self.render_atlas = AlbedoAtlas.bake(subject, fine, rest, parts, uv, face_uv)
            self.albedo = box_filtered_albedo(self.atlas, self.render_atlas, fine.valid)

    def layers(self, vertices: np.ndarray, normals: np.ndarray, root: np.ndarray) -> dict:
        valid = self.tmap.valid
        color = np.zeros_like(self.albedo)
        texel_normals = self.tmap.interpolate(normals)[valid]
        color[valid] = linear_to_srgb(shade(self.albedo[valid], texel_normals))
        normal = posed_normal_map(torch.as_tensor(vertices, dtype=torch.float32)[None],
                                  self.body.faces, self.tmap, torch.as_tensor(root)[None])
        albedo = np.where(valid[..., None], linear_to_srgb(self.albedo), 0.0)
        return {"color": (color.astype(np.float32), "RGB"),
                "normal": (normal[0].permute(1, 2, 0).numpy(), "XYZ"),
                "albedo": (albedo.astype(np.float32), "RGB")}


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


def _texture_index(body, config: SynthConfig, frames, tmap: TexelMap) -> dict:
    return {
        "resolution": config.texture_resolution,
        "body_model": body.name,
        "topology_id": body.topology_id,
        "layers": {k: list(v) for k, v in TEXTURE_LAYERS.items()},
        "color_space": "srgb",
        "color_space_note": (
            "color = sRGB encoding of clip(albedo_linear × Lambert shading of that frame's "
            "posed clothed normals), the same encoding as the images before JPEG; albedo = "
            "sRGB of the linear albedo; normal = posed unit normals in the root joint's frame"),
        "compression": "zip",
        "dtype": "float16",
        "uv_origin": "bottom-left (texel row = (1 - v) * R)",
        "valid_texels": int(tmap.valid.sum()),
        "identity": "identity.exr",
        "identity_note": "zero (A-)pose facing -Y, garments with their loose fit but no folds",
        "frames": [int(f) for f in frames],
    }


def synthesize(out: str | Path, config: SynthConfig, *, progress: bool = False) -> SynthResult:
    """Write the synthetic capture of `config` to `out` (see the module docstring)."""
    start = time.perf_counter()
    out = Path(out)
    body = load_body_model("anny")
    shape = draw_shape(np.random.default_rng([config.subject, 0]), body.shape_names)
    rest_j = body.rest_joints(torch.as_tensor(shape)[None])[0].double().numpy()
    subject = make_subject(config.subject, shape, anny_landmarks(body.joint_names, rest_j))
    rng = np.random.default_rng([config.seed, 2])
    seq = pose_sequence(body, config, shape, subject, np.random.default_rng([config.subject, 3]))
    frames = list(range(config.frames))
    step = max(1, config.frames // 12)
    cameras = dome_cameras(seq.vertices[::step, ::5].reshape(-1, 3), config.cameras,
                           config.resolution, rng, distortion=config.distortion)
    backdrops = np.stack([backdrop(config.resolution, config.resolution, rng) for _ in cameras])
    backgrounds = srgb_to_linear(backdrops).astype(np.float32)
    warp_maps = [undistortion_maps(c) if c.has_distortion else None for c in cameras]

    faces = body.faces.numpy()
    rest_v = body.rest_vertices(torch.as_tensor(shape)[None])[0].double().numpy()
    parts = part_weights(body.joint_names, body.lbs_weights.numpy())
    textures = _TextureWriter(body, subject, rest_v, parts, config.texture_resolution,
                              config.atlas_resolution)
    atlas = textures.render_atlas

    write_easymocap({c.name: c for c in cameras}, out / "intri.yml", out / "extri.yml")
    _write_ground_truth(out, body, config, shape, seq, frames)
    tex_dir = out / "gt" / "textures"
    write_json(tex_dir / "index.json", _texture_index(body, config, frames, textures.tmap))
    write_bytes(tex_dir / "valid.png", _encode(".png", textures.tmap.valid.astype(np.uint8) * 255))
    identity = _identity_mesh(body, shape, subject, rest_v, parts)
    write_exr(tex_dir / "identity.exr", textures.layers(*identity), compression="zip")

    render_seconds, frame_seconds = [], []
    preview_frame = frames[len(frames) // 2]
    columns = (TextColumn("[bold]synth[/] frame {task.completed}/{task.total}"), BarColumn(),
               MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task("frames", total=len(frames))
        for i, frame in enumerate(frames):
            t0 = time.perf_counter()
            images = render_frame(atlas, faces, seq.vertices[i], seq.normals[i], cameras,
                                  backgrounds, ssaa=config.ssaa, warp_maps=warp_maps)
            render_seconds.append(time.perf_counter() - t0)
            for cam, rgb, mask in zip(cameras, images.rgb, images.mask):
                jpg = _encode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                              [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality,
                               cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
                write_bytes(out / "images" / cam.name / f"{frame:06d}.jpg", jpg)
                write_bytes(out / "mask" / cam.name / f"{frame:06d}.png", _encode(".png", mask))
            write_exr(tex_dir / f"{frame:06d}.exr",
                      textures.layers(seq.vertices[i], seq.normals[i], seq.root[i]),
                      compression="zip")
            write_bytes(out / "gt" / "meshes" / f"{frame:06d}.ply", _ply_bytes(seq.vertices[i], faces))
            if config.preview and frame == preview_frame:
                write_contact_sheet(out / "preview.png", list(images.rgb),
                                    [f"{c.name}  frame {frame}" for c in cameras])
            frame_seconds.append(time.perf_counter() - t0)
            bar.advance(task)

    total = time.perf_counter() - start
    write_json(out / "synth.json", _metadata(config, subject, cameras, frames))
    return SynthResult(out=out, cameras=cameras, frames=frames, subject=subject,
                       render_seconds=render_seconds, frame_seconds=frame_seconds,
                       total_seconds=total)


def _identity_mesh(body, shape, subject: Subject, rest: np.ndarray, parts: np.ndarray):
    """(vertices, normals, root) of the A-pose with the static loose fit only."""
    faces = body.faces.numpy()
    garment = dynamics.smooth_mask(subject.garment_weight(rest, parts), faces)
    rest_normals = vertex_normals(torch.as_tensor(rest)[None], body.faces)[0].numpy()
    loose = (dynamics.LOOSE_FIT * garment[:, None] * rest_normals).astype(np.float32)[None]
    rest_root = body.rest_joints(torch.as_tensor(shape)[None])[0, 0].double().numpy()
    out = _forward(body, np.zeros((1, body.num_joints, 3)), shape, rest_root[None], loose)
    normals = vertex_normals(out.vertices, body.faces)
    return out.vertices[0].double().numpy(), normals[0].double().numpy(), out.transforms[0, 0].numpy()


def _metadata(config: SynthConfig, subject: Subject, cameras, frames) -> dict:
    return {
        "format": "dyna-synth",
        "version": 1,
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
        "lighting": {
            "model": "lambert + ambient, fixed in the world frame",
            "ambient": AMBIENT,
            "directional": [{"towards_light": (d / np.linalg.norm(d)).round(6).tolist(),
                             "intensity": i} for d, i in LIGHTS],
        },
        "color": {
            "images": "sRGB JPEG of clip(albedo_linear × shading); shading and albedo are linear",
            "gt_textures": "sRGB (same encoding as the images), see gt/textures/index.json",
            "backdrop_srgb": BACKDROP_SRGB.tolist(),
        },
        "ssaa": config.ssaa,
    }
