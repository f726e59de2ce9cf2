"""`dyna dynamize`: bring a static avatar to life with the trained DTG and GGD."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cli.common import BODY_MODEL_PATH_HELP


def dynamize(
    avatar: Annotated[Path, typer.Option(help="Static avatar: a still multi-view capture or dataset "
                                         "folder, a 3DGS .ply (body zero pose) or a textured mesh.")],
    motion: Annotated[str, typer.Option(help="motion.npz (ours or AMASS SMPL-X), a track/body.npz, "
                                        "or `dyna synth` motions such as walk+reach.")],
    ggd: Annotated[Path, typer.Option(help="Run of `dyna train ggd` (dynamic textures).")],
    dtg: Annotated[Path, typer.Option(help="Run of `dyna train dtg`.")],
    out: Annotated[Path, typer.Option(help="Output folder.")],
    static_ggd: Annotated[Path | None, typer.Option(
        help="Run of `dyna train ggd --static-texture`: adds the static-texture decoder baseline.")] = None,
    cameras: Annotated[Path | None, typer.Option(
        help="Calibration or dataset to render from (default: an orbit around the avatar).")] = None,
    camera_names: Annotated[str | None, typer.Option(help="Cameras of --cameras, e.g. cam00,cam04.")] = None,
    camera_scale: Annotated[float, typer.Option(min=0.05, max=4.0, help="Render size factor.")] = 1.0,
    orbit_size: Annotated[int, typer.Option(min=32, help="Orbit image size (pixels).")] = 512,
    reference: Annotated[Path | None, typer.Option(
        help="Dataset holding the motion's reference dynamic textures (adds reference + GGD).")] = None,
    reference_textures: Annotated[Path | None, typer.Option(
        help="Its texture folder (default REFERENCE/textures).")] = None,
    reference_body: Annotated[str, typer.Option(help="Its body source: auto | track | deform | gt.")] = "auto",
    frames: Annotated[int | None, typer.Option(min=1, help="Use the first N motion frames.")] = None,
    motion_frames: Annotated[int, typer.Option(min=1, help="Length of a `dyna synth` motion.")] = 60,
    steps: Annotated[int | None, typer.Option(min=1, help="DTG sampling steps (default: the run's).")] = None,
    window: Annotated[int, typer.Option(min=1, help="DTG window in frames.")] = 49,
    overlap: Annotated[int, typer.Option(min=0, help="DTG window overlap in frames.")] = 5,
    lora_scale: Annotated[float | None, typer.Option(help="Wan LoRA scale (paper: 1.0 LHM, 0.8 multi-view).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the DTG noise.")] = 0,
    head_replacement: Annotated[bool, typer.Option(help="Keep the static avatar's head Gaussians.")] = True,
    ply: Annotated[bool, typer.Option(help="Write per-frame .ply of ours and static LBS.")] = True,
    detector: Annotated[str, typer.Option(help="Keypoint detector of the identity fitting.")] = "mediapipe",
    body: Annotated[str, typer.Option(help="Body model of the identity fitting and the models: "
                                      "anny | smplx.")] = "anny",
    body_model_path: Annotated[Path | None, typer.Option(help=BODY_MODEL_PATH_HELP)] = None,
    texture_resolution: Annotated[int, typer.Option(help="Identity texture resolution.")] = 256,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes of the identity fitting.")] = 1,
) -> None:
    """Dynamize a static avatar: identity fitting → DTG texture video → GGD → renders and videos.

    Writes OUT/video.mp4, OUT/side_by_side.mp4 (static LBS | ours), OUT/renders/<method>/,
    OUT/ply/<method>/, OUT/textures/ and OUT/dynamize.json.

    Example:  dyna dynamize --avatar captures/s02_still --motion walk+reach --ggd runs/ggd --dtg runs/dtg --out out/s02
    """
    from avatardyn_models.dynamize import DynamizeConfig
    from avatardyn_models.dynamize import dynamize as run_dynamize

    names = None if camera_names is None else [c.strip() for c in camera_names.split(",") if c.strip()]
    config = DynamizeConfig(
        avatar=str(avatar), motion=str(motion), ggd=str(ggd), dtg=str(dtg), out=str(out),
        static_ggd=None if static_ggd is None else str(static_ggd),
        reference=None if reference is None else str(reference),
        reference_textures=None if reference_textures is None else str(reference_textures),
        reference_body=reference_body, cameras=None if cameras is None else str(cameras),
        camera_names=names, camera_scale=camera_scale, orbit_size=orbit_size, frames=frames,
        motion_frames=motion_frames, steps=steps, window=window, overlap=overlap, seed=seed,
        lora_scale=lora_scale, head_replacement=head_replacement, ply=ply,
        pipeline={"detector": detector, "body": body,
                  "body_model_path": None if body_model_path is None else str(body_model_path),
                  "texture_resolution": texture_resolution, "workers": workers})
    console = Console()
    result = run_dynamize(config, console=Console(stderr=True))
    table = Table("method", "texture dynamics", "decoded colour dynamics", "decoded offset dynamics (mm)",
                  title="dynamics (texel space)")
    for method, values in result.dynamics.items():
        table.add_row(method, *(_cell(values.get(k)) for k in ("texture_dynamics", "color_dynamics",
                                                               "offset_dynamics_mm")))
    console.print(table)
    console.print("dynamize: " + ", ".join(f"{k} {v:.1f} s" for k, v in result.seconds.items()))
    console.print(f"  video: {result.video}\n  side by side: {result.side_by_side}\n  renders: {out / 'renders'}")


def _cell(value: float | None) -> str:
    return "–" if value is None else f"{value:.4f}"


def register(app: typer.Typer) -> None:
    app.command("dynamize")(dynamize)
