"""`dyna synth`: write a synthetic multi-view capture with ground truth."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from dynahuman_tools.errors import DynaError


def synth(
    out: Annotated[Path, typer.Argument(help="Output capture folder (EasyMocap layout + gt/).")],
    preset_name: Annotated[str, typer.Option("--preset", help=(
        "demo | test | bench | fast10 | fast15 | fast25 | fast30 | fast60 (2.4 s of fast "
        "motion — arm swing, kicks, fast turns, jumps — at that frame rate, 12 cameras, 320²)."
    ))] = "demo",
    seed: Annotated[int | None, typer.Option(
        help="Seed of cameras and backdrop, and of subject and cloth unless given (default 0).")] = None,
    subject_seed: Annotated[int | None, typer.Option(
        help="Seed of the subject: body, garments, colours (default: --seed).")] = None,
    cloth_seed: Annotated[int | None, typer.Option(
        help="Seed of the hidden cloth state: fold phase, count, position (default: --seed); "
        "another value gives other folds for the same body and motion.")] = None,
    motion: Annotated[str | None, typer.Option(
        help="Comma-separated motions played in order, from walk, jog, squat, arm_raise, "
        "wave, turn, jump, reach, stand (A-pose, still: an identity capture), and the fast "
        "arm_swing (2.5 Hz), kick, fast_turn, fast_jump.")] = None,
    frames: Annotated[int | None, typer.Option(
        help="Number of frames (motions are functions of time).")] = None,
    fps: Annotated[float | None, typer.Option(
        help="Frame rate; without --frames the preset's duration is kept (frames = fps × "
        "seconds).")] = None,
    cameras: Annotated[int | None, typer.Option(help="Number of dome cameras.")] = None,
    resolution: Annotated[int | None, typer.Option(
        help="Image width and height in pixels.")] = None,
    distortion: Annotated[bool | None, typer.Option(
        "--distortion/--no-distortion", help="Give the cameras small lens distortion.")] = None,
    preview: Annotated[bool, typer.Option(
        "--preview", help="Also write OUT/preview.png, all views of the middle frame.")] = False,
) -> None:
    """Render an Anny subject in procedural clothes moving in a camera dome.

    Writes intri.yml, extri.yml, images/<cam>/%06d.jpg, mask/<cam>/%06d.png and exact
    ground truth in OUT/gt (pose, markers, cloth displacements and state, UV textures with
    the fold height, meshes).
    The same options give byte-identical files.

    Example:  dyna synth captures/synth01 --preset demo --seed 3 --motion walk,squat --preview
              dyna synth captures/fast15 --preset fast15   (fast motion at 15 fps)
    """
    from dynahuman_tools.synth import MOTIONS, PRESETS, preset, synthesize
    from dynahuman_tools.synth.presets import at_fps

    if preset_name not in PRESETS:
        raise DynaError(f"unknown preset '{preset_name}'", fix=f"use one of {', '.join(PRESETS)}")
    motions = None
    if motion:
        motions = tuple(m.strip() for m in motion.split(",") if m.strip())
        unknown = [m for m in motions if m not in MOTIONS]
        if unknown:
            raise DynaError(f"unknown motion(s) {', '.join(unknown)} in --motion '{motion}'",
                            fix=f"choose from {', '.join(MOTIONS)}")
    for name, value in (("--frames", frames), ("--cameras", cameras), ("--resolution", resolution)):
        if value is not None and value < 1:
            raise DynaError(f"{name} {value} must be at least 1", fix=f"pass a positive {name}")
    if fps is not None and not (fps > 0 and math.isfinite(fps)):
        raise DynaError(f"--fps {fps} must be positive", fix="pass a frame rate such as 30")
    config = preset(preset_name, seed=seed, subject_seed=subject_seed, cloth_seed=cloth_seed,
                    motions=motions, cameras=cameras, resolution=resolution,
                    distortion=distortion, preview=preview or None)
    if fps is not None:
        config = at_fps(config, fps)
    if frames is not None:
        config = replace(config, frames=frames)
    result = synthesize(out, config, progress=True)
    console = Console()
    console.print(
        f"wrote {len(result.cameras)} cameras × {len(result.frames)} frames to {result.out} "
        f"({result.subject.kind}, motions {', '.join(config.motions)}) in "
        f"{result.total_seconds:.1f} s ({sum(result.render_seconds) / len(result.frames):.2f} s/frame render); "
        f"the subject spans {100 * result.height_fraction:.0f}% of the image height (median)"
    )
    if config.preview:
        console.print(f"contact sheet: {result.out / 'preview.png'}")


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)
