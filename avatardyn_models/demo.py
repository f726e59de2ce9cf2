"""The end-to-end demo behind `dyna demo` / `make demo`: the whole method on synthetic subjects.

Every step runs the real code; only sizes are small (`DemoSizes`):

1. synth: a training subject (seed 0, walk → turn → reach), and a held-out subject (seed 1) twice:
   standing still in the A-pose (its "static avatar": a still multi-view capture) and
   performing a motion neither subject was captured in (jog → wave: the reference).
2. `dyna run` on the training capture (ingest → … → embed-textures).
3. train the GGD (dynamic textures), the static-texture decoder baseline and the tiny DTG
   on the training subject's *embedded* textures and *tracked* body.
4. `dyna dynamize` the held-out subject's still capture with the reference motion, rendered
   into the reference capture's cameras, with every baseline (static LBS, static-texture
   decoder, reference textures + GGD).
5. `dyna eval` against the reference photos → eval.md / eval.json.
6. the report (`report.html`): inputs, texture strips, videos side by side, the metrics
   table, training and tracking plots.

Re-running resumes: captures, stages and finished training runs are kept.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console

from dynahuman_tools.io import write_json
from dynahuman_tools.run.pipeline import PipelineOptions, run_pipeline
from dynahuman_tools.synth import preset as synth_preset
from dynahuman_tools.synth import synthesize

# The turn matters: textures keep the capture's fixed lighting, so the DTG must see the body
# face the lights from many angles (the jog turns; walk → reach alone gave 0.76× the
# reference's texture dynamics in the demo, walk → turn → reach 0.87×).
TRAIN_MOTIONS = ("walk", "turn", "reach")
HELD_OUT_MOTIONS = ("jog", "wave")


@dataclass(frozen=True)
class DemoSizes:
    """Sizes of one demo preset (captures, training budgets, renders)."""

    capture: str = "demo"
    still_frames: int = 4
    reference_frames: int = 49
    reference_cameras: int = 8
    texture_resolution: int = 256
    ggd_resolution: int = 128
    ggd_steps: int = 300
    static_steps: int = 300
    ggd_image_scale: float = 0.5
    dtg_resolution: int = 128  # the GGD's: the residual it decodes is the DTG's own, texel for texel
    dtg_patch: int = 4  # the UNet at 32², like the 32² DTG this replaced (0.61 vs 0.49 s a step)
    dtg_window: int = 16
    dtg_minutes: float = 8.0  # a cap only: training is bound by steps, see SIZES
    dtg_steps: int = 180  # ~2 min on 2 quiet cores
    sample_steps: int = 20
    eval_frame_step: int = 6


# DTG training is bound by steps, not time (minutes are only a cap), so a loaded machine gets
# the same model, only later: bound by 2 minutes, a demo on a busy machine trained 13 steps
# instead of 176 and its "ours" came out static (and 12 s at the test preset, no step at all).
SIZES = {
    "demo": DemoSizes(),
    "test": DemoSizes(capture="test", still_frames=3, reference_frames=8, reference_cameras=4,
                      texture_resolution=128, ggd_resolution=64, ggd_steps=12, static_steps=8,
                      ggd_image_scale=1.0, dtg_resolution=64, dtg_window=4, dtg_minutes=3.0,
                      dtg_steps=12, sample_steps=3, eval_frame_step=2),
}


@dataclass
class DemoReport:
    out: Path
    dataset: Path
    seconds: dict[str, float] = field(default_factory=dict)
    failed: dict[str, dict[str, str]] = field(default_factory=dict)
    report: Path | None = None
    video: Path | None = None
    eval_table: Path | None = None


def run_demo(out: str | Path, *, preset: str = "demo", seed: int = 0, workers: int = 2,
             detector: str = "mediapipe", console: Console | None = None) -> DemoReport:
    """Run the demo into `out` (module docstring); returns timings and where things are."""
    sizes = SIZES[preset]
    console = console or Console(stderr=True)
    out = Path(out)
    paths = _Paths(out)
    report = DemoReport(out=out, dataset=paths.dataset)
    options = PipelineOptions(detector=detector, workers=workers, texture_resolution=sizes.texture_resolution)
    with _step(report.seconds, console, "synth"):
        _synthesize_subjects(paths, sizes, seed)
    with _step(report.seconds, console, "dyna run (training subject)"):
        pipeline = run_pipeline(paths.capture, paths.dataset, options, console=console)
    report.failed = pipeline.failed
    if not pipeline.ok:
        return report
    with _step(report.seconds, console, "ingest (reference)"):
        _ingest_reference(paths, workers)
    with _step(report.seconds, console, "train ggd"):
        _train_ggd(paths, sizes, static=False)
    with _step(report.seconds, console, "train ggd (static texture)"):
        _train_ggd(paths, sizes, static=True)
    with _step(report.seconds, console, "train dtg"):
        _train_dtg(paths, sizes, seed)
    with _step(report.seconds, console, "dynamize"):
        result = _dynamize(paths, sizes, options, console)
    with _step(report.seconds, console, "eval"):
        table = _evaluate(paths, sizes, result)
    with _step(report.seconds, console, "report"):
        report.report = _write_report(paths, result, table, report.seconds)
    report.video, report.eval_table = result.side_by_side, paths.eval / "eval.md"
    write_json(out / "demo.json", {"seconds": report.seconds, "report": str(report.report),
                                   "video": str(report.video), "eval": str(report.eval_table)})
    return report


class _Paths:
    def __init__(self, out: Path):
        self.out = out
        self.capture, self.dataset = out / "capture", out / "dataset"
        self.still = out / "heldout_still"
        self.reference_capture, self.reference = out / "heldout_motion", out / "heldout_dataset"
        self.runs, self.dynamize, self.eval = out / "runs", out / "dynamize", out / "eval"


@contextmanager
def _step(seconds: dict[str, float], console: Console, name: str):
    console.rule(f"[bold cyan]demo: {name}")
    start = time.perf_counter()
    yield
    seconds[name] = round(time.perf_counter() - start, 1)


def _synthesize_subjects(paths: _Paths, sizes: DemoSizes, seed: int) -> None:
    jobs = [
        (paths.capture, synth_preset(sizes.capture, seed=seed, motions=TRAIN_MOTIONS, preview=True)),
        (paths.still, synth_preset(sizes.capture, seed=seed + 1, motions=("stand",),
                                   frames=sizes.still_frames, preview=True)),
        (paths.reference_capture, synth_preset(sizes.capture, seed=seed + 1, motions=HELD_OUT_MOTIONS,
                                               frames=sizes.reference_frames,
                                               cameras=sizes.reference_cameras)),
    ]
    for folder, config in jobs:
        if not (folder / "synth.json").is_file():
            synthesize(folder, config, progress=True)


def _ingest_reference(paths: _Paths, workers: int) -> None:
    from dynahuman_tools.ingest import ingest

    if not (paths.reference / "dataset.json").is_file():
        ingest(paths.reference_capture, paths.reference, format="easymocap", workers=workers)


def _train_ggd(paths: _Paths, sizes: DemoSizes, *, static: bool) -> Path:
    from avatardyn_models.ggd.data import GGDSource
    from avatardyn_models.ggd.model import GGDConfig
    from avatardyn_models.ggd.train import TrainConfig, train_ggd

    name = "ggd_static" if static else "ggd"
    run = paths.runs / name
    if (run / "final" / "config.json").is_file():
        return run
    steps = sizes.static_steps if static else sizes.ggd_steps
    model = GGDConfig(resolution=sizes.ggd_resolution, base_channels=16, channel_mults=[1, 2, 2, 4],
                      input="static" if static else "dynamic")
    train = TrainConfig(name=name, runs_dir=str(paths.runs), steps=steps, lr=5e-4, views=2, val_cameras=2,
                        image_scale=sizes.ggd_image_scale, checkpoint_every=steps, val_every=steps)
    train_ggd([GGDSource.open(paths.dataset)], model, train, resume=(run / "latest.json").is_file())
    return run


def _train_dtg(paths: _Paths, sizes: DemoSizes, seed: int) -> Path:
    from avatardyn_models.dtg.train import DTGConfig, train_dtg

    run = paths.runs / "dtg"
    if (run / "done.json").is_file():
        return run
    backbone = {"resolution": sizes.dtg_resolution, "patch": sizes.dtg_patch, "channels": [32, 64, 128]}
    config = DTGConfig(backbone_config=backbone,
                       window=sizes.dtg_window, batch=2, steps=sizes.dtg_steps, lr=1e-3, warmup=50, ema=0.99,
                       sample_every=0, checkpoint_every=200, max_minutes=sizes.dtg_minutes,
                       sample_steps=sizes.sample_steps, seed=seed)
    result = train_dtg([paths.dataset], run, config)
    write_json(run / "done.json", {"steps": result.step, "seconds": round(result.seconds, 1)})
    return run


def _dynamize(paths: _Paths, sizes: DemoSizes, options: PipelineOptions, console: Console):
    from avatardyn_models.dynamize import DynamizeConfig, dynamize

    config = DynamizeConfig(
        avatar=str(paths.still), motion=str(paths.reference_capture / "gt" / "body.npz"),
        ggd=str(paths.runs / "ggd"), dtg=str(paths.runs / "dtg"), out=str(paths.dynamize),
        static_ggd=str(paths.runs / "ggd_static"), reference=str(paths.reference),
        reference_textures=str(paths.reference_capture / "gt" / "textures"), reference_body="gt",
        cameras=str(paths.reference), steps=sizes.sample_steps,
        pipeline={"detector": options.detector, "workers": options.workers,
                  "texture_resolution": options.texture_resolution})
    return dynamize(config, console=console)


def _evaluate(paths: _Paths, sizes: DemoSizes, result):
    from avatardyn_models.metrics.evaluate import evaluate

    methods = {m: result.out / "renders" / m for m in result.methods}
    extra = {m: {"texture dynamics": v["texture_dynamics"], **({"decoded dynamics": v["color_dynamics"]}
                                                            if "color_dynamics" in v else {})}
             for m, v in result.dynamics.items() if m in result.methods}
    return evaluate(paths.reference, methods, paths.eval, frame_step=sizes.eval_frame_step, views=4,
                    extra=extra)


def _write_report(paths: _Paths, result, table, seconds: dict[str, float]) -> Path:
    from avatardyn_models.report import write_report
    from avatardyn_models.report.dynamize import dynamize_report

    report = dynamize_report(
        paths.dynamize, eval_table=table, viewer_html=_viewer_page(paths.dynamize), tracked=paths.dataset,
        avatar_preview=paths.still / "preview.png",
        reference_textures=paths.reference_capture / "gt" / "textures", seconds=seconds,
        runs={"GGD": paths.runs / "ggd", "static-texture GGD": paths.runs / "ggd_static", "DTG": paths.runs / "dtg"},
        title="AvatarDynamizer demo")
    return write_report(paths.out / "report.html", report)


def _viewer_page(folder: Path) -> str | None:
    """The self-contained `dyna view` page of the dynamize output's "ours" (the static LBS
    sequence is left to `dyna view`, to keep the report's size down: ~12 bytes per Gaussian
    and frame), or None, with a note, when the viewer's JavaScript bundle was not built."""
    from avatardyn_models.viewer.server import page_html, prepare_site
    from dynahuman_tools.errors import DynaError

    try:
        return page_html(prepare_site(folder, methods=["ours"]), embed=True)
    except DynaError as e:
        Console(stderr=True).print(f"[yellow]report without the 4D viewer:[/] {e}")
        return None
