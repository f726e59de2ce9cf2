"""`dyna dynamize`: a static avatar + a motion + the two trained models → a dynamic 4D avatar.

    result = dynamize(DynamizeConfig(avatar="static/", motion="walk+reach", ggd="runs/ggd",
                                     dtg="runs/dtg", out="out/s02"))

Steps (timed in `dynamize.json`): check every input (before any long work) → identity
fitting (`identity.fit_identity`) → pose the identity along the motion → DTG texture video
→ GGD decoding of each method (`animate`) → renders, videos, per-frame .ply. Output layout:

    OUT/dynamize.json                    settings, inputs, seconds per step, frames, methods,
                                         texel-space dynamics per method
    OUT/cameras.json | orbit.json        the render cameras (fixed ones | one per frame)
    OUT/identity/                        the identity-fitting dataset
    OUT/textures/                        the generated texture video (+ preview.mp4)
    OUT/renders/<method>/<camera>/%06d.png, renders/<method>/<camera>.mp4
    OUT/joints.npz                       the posed body's markers per frame (world, metres)
    OUT/ply/<method>/%06d.ply            per-frame Gaussians (ours, static_lbs)
    OUT/video.mp4                        ours, first camera (or the orbit)
    OUT/side_by_side.mp4                 static LBS | ours
"""

from __future__ import annotations

import functools
import json
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from avatardyn_models.gaussians import Gaussians, read_ply, render, write_ply
from avatardyn_models.gaussians.ply import nonfinite_summary
from avatardyn_models.ggd.model import GGDecoder, read_config
from avatardyn_models.ggd.render_ggd import resolve_checkpoint
from avatardyn_models.ggd.texel_gaussians import TexelGaussians
from avatardyn_models.metrics.dynamics import dynamics_energy
from dynahuman_tools.errors import DynaError
from dynahuman_tools.imaging import write_rgb_png
from dynahuman_tools.io import write_json, write_npz

from . import animate
from .cameras import ORBIT, load_render_cameras, orbit_path
from .identity import Identity, fit_identity

METHOD_LABELS = {"static_lbs": "static avatar + LBS", "static_texture": "static-texture decoder",
                 "ours": "ours (DTG + GGD)", "reference": "reference textures + GGD"}
JOINTS = "joints.npz"
JOINT_LAYOUT = "coco17_feet"


@dataclass
class DynamizeConfig:
    """Inputs and settings of one dynamize run.

    avatar: a still capture / processed dataset folder, a 3DGS .ply or a textured mesh;
    motion: motion .npz (ours, AMASS SMPL-X, a track/body.npz) or `dyna synth` motion names;
    ggd / dtg: their training runs; static_ggd: a static-texture decoder run (baseline);
    reference: a dataset with the motion's reference dynamic textures (`reference_textures`,
    body from `reference_body`) for the "reference textures + GGD" upper bound; cameras: a
    calibration or dataset to render from (`camera_names`, resized by `camera_scale`), None:
    an orbit of `orbit_size`² images; frames: use the first N motion frames; steps / window /
    overlap / seed / lora_scale: DTG sampling; head_replacement: keep the static avatar's head
    Gaussians; avatar_cameras / avatar_resolution / avatar_frames: the virtual dome an
    avatar file is rendered from; pipeline: `PipelineOptions` fields for the identity fitting.
    """

    avatar: str
    motion: str
    ggd: str
    dtg: str
    out: str
    static_ggd: str | None = None
    reference: str | None = None
    reference_textures: str | None = None
    reference_body: str = "auto"
    cameras: str | None = None
    camera_names: list[str] | None = None
    camera_scale: float = 1.0
    orbit_size: int = 512
    frames: int | None = None
    motion_frames: int = 60
    steps: int | None = None
    window: int = 49
    overlap: int = 5
    seed: int = 0
    lora_scale: float | None = None
    head_replacement: bool = True
    avatar_cameras: int = 16
    avatar_resolution: int = 384
    avatar_frames: int = 2
    ply: bool = True
    backend: str = "auto"
    pipeline: dict = field(default_factory=dict)


@dataclass
class DynamizeResult:
    out: Path
    frames: list[int]
    cameras: list[str]
    methods: list[str]
    seconds: dict[str, float]
    dynamics: dict[str, dict[str, float]]
    video: Path
    side_by_side: Path


@dataclass
class _Inputs:
    """Everything loaded and checked before the long work starts."""

    body: object
    motion: object
    ggd: GGDecoder
    static_ggd: GGDecoder | None
    dtg: tuple
    avatar_kind: str
    cameras: dict | None


def dynamize(config: DynamizeConfig, *, console=None, progress: bool = True) -> DynamizeResult:
    """Run every step (module docstring); returns where things are and the timings."""
    from rich.console import Console

    console = console or Console(stderr=True)
    out = Path(config.out)
    seconds: dict[str, float] = {}
    with _timed(seconds, "check"):
        inputs = _check_inputs(config)
    with _timed(seconds, "identity"):
        console.rule("[bold]dynamize: identity fitting")
        identity = fit_identity(config.avatar, out, options=_pipeline_options(config), console=console,
                                render_capture=_dome_renderer(config))
        _check_identity(identity, inputs, config)
    with _timed(seconds, "pose"):
        motion = _trim_motion(inputs.motion, config.frames, inputs.dtg[0])
        posed = animate.pose_motion(identity, motion)
        write_joints(out / JOINTS, identity.body, posed)
    with _timed(seconds, "textures"):
        console.print(f"dynamize: generating the texture video ({len(posed.frames)} frames)")
        backbone, dtg_config = inputs.dtg
        colors = animate.generate_textures(backbone, dtg_config, identity, posed, steps=config.steps,
                                           window=config.window, overlap=config.overlap, seed=config.seed)
        _write_textures(out / "textures", identity, posed, colors, config, motion.fps)
    with _timed(seconds, "decode"):
        methods, params = _decode_methods(inputs, identity, posed, colors, config)
    with _timed(seconds, "render"):
        cams = _render_cameras(inputs.cameras, posed, config)
        names, first = _render_methods(methods, posed, cams, out, motion.fps, config, progress)
        if config.reference:
            names.append(_render_reference(config, posed.frames, cams))
    with _timed(seconds, "videos"):
        video, side = _write_summary_videos(out, first, motion.fps)
    dynamics = _dynamics(params, identity, methods["texels"])
    for method, value in _texture_dynamics(colors, identity, config, posed.frames, names).items():
        dynamics.setdefault(method, {})["texture_dynamics"] = value
    result = DynamizeResult(out, posed.frames, list(cams), names, seconds, dynamics, video, side)
    _write_manifest(out, config, result, inputs, identity, cams)
    return result


@contextmanager
def _timed(seconds: dict[str, float], name: str):
    start = time.perf_counter()
    yield
    seconds[name] = round(time.perf_counter() - start, 2)


def _dome_renderer(config: DynamizeConfig):
    from .avatar import render_avatar_capture

    return functools.partial(render_avatar_capture, cameras=config.avatar_cameras,
                             resolution=config.avatar_resolution, frames=config.avatar_frames)


def _pipeline_options(config: DynamizeConfig):
    from dynahuman_tools.run.pipeline import PipelineOptions

    return PipelineOptions(**config.pipeline)


def _check_inputs(config: DynamizeConfig) -> _Inputs:
    """Load the models, the motion, the cameras and the avatar's kind; DynaError on anything
    that does not fit together (body topology, texture resolution, motion's body model)."""
    from avatardyn_models.dtg.conditioning import load_motion
    from avatardyn_models.dtg.train import load_run
    from dynahuman_tools.body import load_body_model

    from .avatar import detect_avatar_kind

    options = _pipeline_options(config)
    _check_reference(config)
    kind = detect_avatar_kind(config.avatar)
    body = load_body_model(options.body, options.body_model_path)
    ggd = _load_decoder(config.ggd, body, options.texture_resolution, "dynamic")
    static = _load_decoder(config.static_ggd, body, options.texture_resolution, "static") if config.static_ggd else None
    motion = load_motion(config.motion, body, frames=config.motion_frames)
    dtg = load_run(config.dtg)
    if config.lora_scale is not None and hasattr(dtg[0], "lora_scale"):
        dtg[0].lora_scale = float(config.lora_scale)
    cameras = None
    if config.cameras:
        cameras = load_render_cameras(config.cameras, config.camera_names, scale=config.camera_scale)
    return _Inputs(body, motion, ggd, static, dtg, kind, cameras)


def _check_reference(config: DynamizeConfig) -> None:
    """The reference dataset, its texture video and the cameras it needs: rendered last, so
    checked first, before any work or output."""
    if not config.reference:
        return
    from avatardyn_models.ggd.data import textures_missing_error
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.texture.video import INDEX

    dataset = Dataset.open(config.reference)
    folder = Path(config.reference_textures) if config.reference_textures else dataset.root / "textures"
    if not (folder / INDEX).is_file():
        raise textures_missing_error(dataset.root, folder)
    if not config.cameras:
        raise DynaError("the reference method renders into given cameras", path=Path(config.reference),
                        fix="pass --cameras (e.g. the reference dataset itself)")


def _load_decoder(run: str, body, texture_resolution: int, kind: str) -> GGDecoder:
    checkpoint = resolve_checkpoint(run)
    cfg = read_config(checkpoint)
    path = checkpoint / "config.json"
    if cfg.topology_id and cfg.topology_id != body.topology_id:
        raise DynaError(f"the decoder was trained on body topology {cfg.topology_id}, the avatar uses "
                        f"{body.name} ({body.topology_id})", path=path,
                        fix="use a decoder trained for this body model (or pass its --body)")
    if texture_resolution % cfg.resolution:
        raise DynaError(f"the decoder works at {cfg.resolution}² texels, the identity texture will be "
                        f"{texture_resolution}² (not a multiple)", path=path,
                        fix=f"use --texture-resolution {cfg.resolution * max(1, texture_resolution // cfg.resolution)}"
                        " or a decoder trained at a divisor of it")
    if cfg.input != kind:
        raise DynaError(f"expected a {kind}-texture decoder, this one takes '{cfg.input}' input", path=path,
                        fix="--ggd takes a dynamic-texture run, --static-ggd a --static-texture run")
    return GGDecoder.from_pretrained(checkpoint).eval()


def _check_identity(identity: Identity, inputs: _Inputs, config: DynamizeConfig) -> None:
    if identity.body.topology_id != inputs.body.topology_id:
        raise DynaError(f"the identity dataset was tracked with {identity.body.name}, the models use "
                        f"{inputs.body.name}", path=identity.dataset / "track" / "body.npz",
                        fix="re-run its tracking with the models' body (--body)")
    R = inputs.ggd.config.resolution
    if identity.resolution % R:
        raise DynaError(f"the identity texture is {identity.resolution}², the decoder {R}²",
                        path=identity.dataset / "textures" / "index.json",
                        fix=f"re-embed the identity dataset at a multiple of {R}")


def write_joints(path: Path, body, posed) -> None:
    """The body's `JOINT_LAYOUT` markers along the motion as an .npz: frames [F], names [K]
    and world [F,K,3] metres (regressed from the clothed vertices the renders show), so the
    report can find the elbows and knees in every render without the body model. A body
    without those markers (an SMPL-X mesh of another topology) gets none: the report says so."""
    try:
        regressor = body.marker_regressor(JOINT_LAYOUT).to(posed.vertices.dtype)
    except (KeyError, DynaError):
        path.unlink(missing_ok=True)  # an earlier run's joints would not match these renders
        return
    world = torch.einsum("kv,fvd->fkd", regressor, posed.vertices)
    write_npz(path, frames=np.asarray(posed.frames, np.int64), names=np.asarray(body.marker_layouts()[JOINT_LAYOUT]),
              world=world.numpy().astype(np.float32))


def _trim_motion(motion, frames: int | None, backbone):
    """The first `frames` motion frames, cut to a length the DTG generates."""
    n = len(motion.pose) if frames is None else min(frames, len(motion.pose))
    n = animate.usable_frames(backbone, n)
    if n < 1:
        raise DynaError(f"the motion is too short for the DTG ({len(motion.pose)} frames)",
                        path=None, fix="pass a longer motion")
    motion.pose, motion.transl, motion.frames = motion.pose[:n], motion.transl[:n], motion.frames[:n]
    return motion


def _write_textures(folder: Path, identity: Identity, posed, colors, config, fps: float) -> None:
    from avatardyn_models.dtg.video import to_uint8
    from dynahuman_tools.ingest.video import write_video
    from dynahuman_tools.texture.video import write_generated_textures

    write_generated_textures(folder, identity.body, posed.frames, colors, posed.clothed_normals,
                             identity.texture, identity.valid.numpy(),
                             f"identity fitted in {identity.dataset}; frames generated by the DTG run {config.dtg}")
    write_video(folder / "preview.mp4", to_uint8(colors, 256), fps=max(1, round(fps)))


def _decode_methods(inputs: _Inputs, identity: Identity, posed, colors, config: DynamizeConfig):
    """({"texels", "builders": {method: frame k → Gaussians}}, {method: TexelParams})."""
    R = inputs.ggd.config.resolution
    texels = TexelGaussians.for_body(identity.body, R)
    ours = animate.decode_params(inputs.ggd, texels, animate.decoder_inputs(
        "dynamic", colors, posed.clothed_normals, identity, R))
    static_input = animate.decoder_inputs("dynamic", identity.texture[None, :3], identity.texture[None, 3:6],
                                          identity, R)
    still = animate.decode_params(inputs.ggd, texels, static_input)
    params = {"ours": ours, "static_lbs": still}
    builders = {"static_lbs": _static_builder(inputs, identity, posed, texels, still, config)}
    if inputs.static_ggd is not None:
        params["static_texture"] = animate.decode_params(inputs.static_ggd, texels, animate.decoder_inputs(
            "static", colors, posed.clothed_normals, identity, R))
        builders["static_texture"] = _texel_builder(texels, params["static_texture"], posed)
    builders["ours"] = _texel_builder(texels, ours, posed)
    if config.head_replacement:
        builders["ours"] = _with_static_head(builders["ours"], builders["static_lbs"], texels, inputs, identity, config)
    return {"texels": texels, "builders": builders}, params


def _texel_builder(texels, params, posed):
    return lambda k: animate.build_frame(texels, animate.params_at(params, k), posed, k)


def _static_builder(inputs, identity, posed, texels, still, config):
    """Frame k → the static avatar under LBS: the input 3DGS avatar's own Gaussians skinned
    from the identity pose, or the identity texture decoded once and carried by the body."""
    if inputs.avatar_kind != "gaussians":
        return lambda k: animate.build_frame(texels, still, posed, k)
    gaussians = read_ply(config.avatar)
    source = _identity_transforms(identity)
    rest = _identity_vertices(identity)
    weights = animate.nearest_vertex_weights(gaussians.means.float(), rest, identity.body.lbs_weights.float())
    return lambda k: animate.skin_gaussians(gaussians, weights, source, posed.transforms[k])


@torch.no_grad()
def _identity_output(identity: Identity):
    body = identity.body
    return body(identity.pose[None].to(body.dtype), identity.shape[None].to(body.dtype),
                identity.transl[None].to(body.dtype), identity.displacement[None].to(body.dtype))


def _identity_transforms(identity: Identity) -> torch.Tensor:
    return _identity_output(identity).transforms[0].float()


def _identity_vertices(identity: Identity) -> torch.Tensor:
    return _identity_output(identity).vertices[0].float()


def _with_static_head(ours, static, texels, inputs, identity, config):
    """Head replacement: ours everywhere but the head, whose Gaussians the static avatar gives."""
    body = identity.body
    head = animate.head_texels(texels, body)
    if inputs.avatar_kind == "gaussians":
        gaussians = read_ply(config.avatar)
        rest = _identity_vertices(identity)
        weights = animate.nearest_vertex_weights(gaussians.means.float(), rest, body.lbs_weights.float())
        static_head = weights[:, animate.head_joint_ids(body)].sum(1) > 0.5
    else:
        static_head = head
    return lambda k: animate.merge(ours(k), ~head, static(k), static_head)


def _render_cameras(cameras: dict | None, posed, config: DynamizeConfig) -> dict:
    """{name: Camera} fixed cameras, or {"orbit": [Camera per frame]}."""
    if cameras is not None:
        return cameras
    points = posed.vertices[:, ::7].reshape(-1, 3).numpy()
    return {ORBIT: orbit_path(points, len(posed.frames), size=config.orbit_size)}


def _camera_at(cam, k: int):
    return cam[k] if isinstance(cam, list) else cam


def _render_methods(methods, posed, cams: dict, out: Path, fps: float, config: DynamizeConfig,
                    progress: bool) -> tuple[list[str], dict[str, np.ndarray]]:
    """Render every method into every camera (PNGs, mp4s, .ply) → (methods, {method: the
    first camera's frames [F,H,W,3]})."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    from dynahuman_tools.ingest.video import write_video

    builders = methods["builders"]
    order = [m for m in ("static_lbs", "static_texture", "ours") if m in builders]
    movies = {(m, c): [] for m in order for c in cams}
    columns = (TextColumn("[bold]dynamize[/] render {task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())
    with Progress(*columns, disable=not progress) as bar:
        task = bar.add_task("frames", total=len(posed.frames) * len(order))
        for method in order:
            bar.update(task, description=method)
            for k, frame in enumerate(posed.frames):
                gaussians = builders[method](k)
                check_finite_gaussians(gaussians, method, frame, out / "ply" / method / f"{frame:06d}.ply")
                if config.ply and method in ("ours", "static_lbs"):
                    write_ply(gaussians, out / "ply" / method / f"{frame:06d}.ply")
                for name, cam in cams.items():
                    image = render_image(gaussians, _camera_at(cam, k), config.backend)
                    write_rgb_png(out / "renders" / method / name / f"{frame:06d}.png", image)
                    movies[(method, name)].append(image)
                bar.advance(task)
    for (method, name), images in movies.items():
        write_video(out / "renders" / method / f"{name}.mp4", _even(np.stack(images)), fps=max(1, round(fps)))
    first = next(iter(cams))
    return order, {m: np.stack(movies[(m, first)]) for m in order}


def check_finite_gaussians(gaussians: Gaussians, method: str, frame: int, path: Path) -> None:
    """DynaError, before anything of the frame is written, when a Gaussian of it has a
    non-finite parameter: its .ply would hold NaN and its renders be black, yet look written."""
    problem = nonfinite_summary(gaussians)
    if problem is not None:
        raise DynaError(f"method '{method}', frame {frame}: {problem}; refusing to write them", path=path,
                        fix="check the motion and the --ggd / --dtg runs (NaN in their weights or "
                        "inputs); the frames before it stay written")


def render_image(gaussians: Gaussians, camera, backend: str = "auto") -> np.ndarray:
    """[H,W,3] uint8 render of `gaussians` in an undistorted `camera`, black background."""
    with torch.no_grad():
        rgb = render(gaussians, [camera], camera.width, camera.height, backend=backend).rgb[0]
    return (rgb.clamp(0, 1) * 255 + 0.5).to(torch.uint8).numpy()


def _render_reference(config: DynamizeConfig, frames: list[int], cams: dict) -> str:
    """Reference dynamic textures decoded by the GGD, rendered with `render_ggd`."""
    from avatardyn_models.ggd.render_ggd import render_ggd

    render_ggd(config.ggd, config.reference, Path(config.out) / "renders" / "reference", frames=frames,
               cameras=list(cams), textures=config.reference_textures, body_source=config.reference_body,
               body_model_path=_pipeline_options(config).body_model_path, scale=config.camera_scale,
               ply=False, backend=config.backend)
    return "reference"


def _write_summary_videos(out: Path, first: dict[str, np.ndarray], fps: float) -> tuple[Path, Path]:
    """video.mp4 (ours, first camera) and side_by_side.mp4 (static LBS | ours, labelled)."""
    from dynahuman_tools.ingest.video import write_video

    ours, still = first["ours"], first["static_lbs"]
    write_video(out / "video.mp4", _even(ours), fps=max(1, round(fps)))
    pairs = [np.concatenate([_label(a, METHOD_LABELS["static_lbs"]), _label(b, METHOD_LABELS["ours"])], 1)
             for a, b in zip(still, ours)]
    write_video(out / "side_by_side.mp4", _even(np.stack(pairs)), fps=max(1, round(fps)))
    return out / "video.mp4", out / "side_by_side.mp4"


def _label(image: np.ndarray, text: str) -> np.ndarray:
    image = np.ascontiguousarray(image).copy()
    scale = max(0.4, image.shape[0] / 900)
    cv2.putText(image, text, (8, int(24 * scale / 0.6)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255),
                max(1, round(scale * 1.5)), cv2.LINE_AA)
    return image


def _even(stack: np.ndarray) -> np.ndarray:
    h, w = stack.shape[1] - stack.shape[1] % 2, stack.shape[2] - stack.shape[2] % 2
    return np.ascontiguousarray(stack[:, :h, :w])


def _dynamics(params: dict, identity: Identity, texels) -> dict[str, dict[str, float]]:
    """Texel-space dynamics of the decoded Gaussians per method: the temporal std of their
    colours (`dynamics_energy` against the static avatar's colours; it includes the shading a
    decoder learns from the normal maps) and of their offsets (mm)."""
    still = animate.texel_color_video(texels, params["static_lbs"])[0]
    valid = torch.zeros(texels.resolution ** 2, dtype=torch.long)
    valid[texels.pixels] = 1
    regions = valid.reshape(texels.resolution, texels.resolution)
    out = {"static_lbs": {"color_dynamics": 0.0, "offset_dynamics_mm": 0.0}}
    for method in ("static_texture", "ours"):
        if method in params:
            video = animate.texel_color_video(texels, params[method])
            offsets = params[method].offset.std(0, unbiased=False).norm(dim=-1).mean()
            out[method] = {"color_dynamics": round(dynamics_energy(video, still, regions), 5),
                           "offset_dynamics_mm": round(float(offsets) * 1000, 3)}
    return out


def _texture_dynamics(colors, identity: Identity, config: DynamizeConfig, frames: list[int],
                      methods: list[str]) -> dict[str, float]:
    """`dynamics_energy` of each method's *input* texture video against its identity texture:
    the DTG's video for ours, the reference textures for the reference, none (0) for the
    static methods, whose input never changes."""
    valid = identity.valid.long()
    out = {m: 0.0 for m in methods if m in ("static_lbs", "static_texture")}
    out["ours"] = round(dynamics_energy(colors, identity.texture[:3], valid), 5)
    if "reference" in methods and config.reference_textures:
        from dynahuman_tools.texture.video import TextureVideo

        with TextureVideo(config.reference_textures, identity.body, layers=("color",)) as video:
            keep = [f for f in frames if f in video.frames]
            ref = torch.stack([video.frame(f) for f in keep])
            out["reference"] = round(dynamics_energy(ref, video.identity(), video.valid().long()), 5)
    return out


def _write_manifest(out: Path, config: DynamizeConfig, result: DynamizeResult, inputs: _Inputs,
                    identity: Identity, cams: dict) -> None:
    from dynahuman_tools.calib import write_cameras_json

    if ORBIT in cams and isinstance(cams[ORBIT], list):
        write_json(out / "orbit.json", {"frames": result.frames,
                                        "cameras": {c.name: c.to_dict() for c in cams[ORBIT]}})
    else:
        write_cameras_json(cams, out / "cameras.json")
    write_json(out / "dynamize.json", {
        "config": asdict(config), "avatar_kind": inputs.avatar_kind, "identity_dataset": str(identity.dataset),
        "frames": result.frames, "cameras": result.cameras, "methods": result.methods,
        "labels": {m: METHOD_LABELS[m] for m in result.methods}, "seconds": result.seconds,
        "dynamics": result.dynamics, "video": result.video.name, "side_by_side": result.side_by_side.name,
        "fps": float(inputs.motion.fps),
    })


def read_manifest(out: str | Path) -> dict:
    """`OUT/dynamize.json` of a finished run; DynaError when the run did not finish."""
    path = Path(out) / "dynamize.json"
    if not path.is_file():
        raise DynaError("not a finished dynamize output (no dynamize.json)", path=path,
                        fix="run `dyna dynamize ... --out` to the end first")
    return json.loads(path.read_text(encoding="utf-8"))
