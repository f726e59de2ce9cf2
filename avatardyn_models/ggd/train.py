"""Training the Generalized Gaussian Decoder (`dyna train ggd`).

Each step samples (dataset by mixing weight, frame, `views` training cameras), decodes the
frame's texture into texel Gaussians on the posed body, renders the cropped views and
minimises  L1 + λ_SSIM (1 − SSIM) + λ_IDMRF ID-MRF + λ_reg ‖δ / offset_scale‖²
(defaults 1, 0.1, 0.01, 0.005) with AdamW (lr 1e-4), batch 1 frame.

Run folder `runs/<name>/`:

    run.json                      model + training config and the data sources
    metrics.jsonl                 one JSON object per logged step ("train") / validation ("val")
    loss.png                      loss curve (+ validation PSNR)
    checkpoints/<step:08d>/       config.json, model.safetensors, optimizer.safetensors,
                                  optimizer.json, rng.safetensors, state.json
    latest.json                   the newest complete checkpoint (written after it)
    val/<step:08d>/*.png          validation renders: ground truth | prediction per view
    final/                        config.json + model.safetensors of the last step

A non-finite loss stops training before the optimizer touches the weights, naming the
step and the batch; checkpoints already written stay as they are.

Under `torchrun --nproc-per-node N` (see `avatardyn_models.distributed`) each rank trains
on its own frame per step (global batch N frames, gradients averaged by DDP); rank r
samples from a generator seeded with `rank_seed(seed, r)` (rank 0: `seed`, so one process
is the run it always was). Rank 0 logs, validates and writes every file; a checkpoint
holds every rank's generator. Resuming on the same N continues every stream exactly; on
another N, ranks the checkpoint has continue theirs and new ranks start fresh streams
seeded from (seed, rank, step) — weights, optimizer and rank 0's stream carry over, but
the run then differs from the one that would have continued on N ranks (another global
batch: same lr, other frames).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor

from avatardyn_models.distributed import (
    DistInfo,
    all_gather,
    all_reduce_mean,
    any_rank,
    barrier,
    init_distributed,
    rank_seed,
    unwrap,
    wrap_ddp,
)
from avatardyn_models.gaussians import render
from dynahuman_tools.errors import DynaError, StageError
from dynahuman_tools.io import atomic_path, write_bytes, write_json, write_text

from .data import FrameSample, GGDData, GGDSource
from .losses import IDMRFLoss, l1, offset_regularizer, psnr, ssim
from .model import GGDConfig, GGDecoder
from .texel_gaussians import TexelGaussians, TexelParams

BACKGROUNDS = ("random", "black", "white")


@dataclass
class TrainConfig:
    """Optimisation, logging and data-sampling settings of one run (see the module doc)."""

    name: str = "ggd"
    runs_dir: str = "runs"
    steps: int = 2000
    lr: float = 1e-4
    weight_decay: float = 0.01
    views: int = 2
    val_cameras: int | list[str] = 2
    val_frame_step: int = 10
    image_scale: float = 1.0
    lambda_l1: float = 1.0
    lambda_ssim: float = 0.1
    lambda_idmrf: float = 0.01
    lambda_reg: float = 0.005
    vgg19_weights: str | None = None
    background: str = "random"
    log_every: int = 10
    checkpoint_every: int = 250
    val_every: int = 250
    val_images: int = 4
    max_seconds: float | None = None
    seed: int = 0
    backend: str = "auto"

    def __post_init__(self):
        if self.background not in BACKGROUNDS:
            raise ValueError(f"background={self.background!r}: expected one of {BACKGROUNDS}")


@dataclass
class TrainResult:
    """run_dir; step reached; seconds spent in training steps over the whole run (resumed
    parts included; validation and checkpoint writing excluded); wall_seconds of this call."""

    run_dir: Path
    step: int
    seconds: float
    resumed_from: int | None
    last_loss: float | None
    validation: dict = field(default_factory=dict)
    checkpoint: Path | None = None
    idmrf_enabled: bool = False
    wall_seconds: float = 0.0


@dataclass
class StepOutput:
    loss: Tensor
    terms: dict[str, float]
    pred: Tensor
    target: Tensor


def decode(model: GGDecoder, texels: TexelGaussians, x: Tensor, vertices: Tensor,
           transforms: Tensor) -> tuple[TexelParams, list]:
    """Decoder input x [B,6,R,R] on posed bodies (vertices [B,V,3], transforms [B,J,4,4])
    → (per-texel params, one `Gaussians` per frame). model may be DDP-wrapped."""
    params = unwrap(model).texel_params(model(x), x, texels)
    return params, texels.build(params, vertices, transforms)


def render_sample(model: GGDecoder, texels: TexelGaussians, sample: FrameSample, background: Tensor,
                  backend: str = "auto") -> tuple[TexelParams, Tensor]:
    """Decode and render the sample's views → (params, rgb [V,S,S,3])."""
    params, gaussians = decode(model, texels, sample.input[None], sample.vertices[None],
                               sample.transforms[None])
    size = sample.views.size
    out = render(gaussians[0], sample.views.cameras, size, size, background=background, backend=backend)
    return params, out.rgb


def step_loss(model: GGDecoder, texels: TexelGaussians, sample: FrameSample, background: Tensor,
              config: TrainConfig, idmrf: IDMRFLoss) -> StepOutput:
    """The training objective on one sample (see the module docstring)."""
    params, pred = render_sample(model, texels, sample, background, config.backend)
    target = sample.views.target(background)
    terms = {"l1": l1(pred, target), "ssim": 1.0 - ssim(pred, target),
             "reg": offset_regularizer(params.offset, unwrap(model).config.offset_scale)}
    loss = config.lambda_l1 * terms["l1"] + config.lambda_ssim * terms["ssim"] + config.lambda_reg * terms["reg"]
    if idmrf.enabled:
        terms["idmrf"] = idmrf(pred, target)
        loss = loss + config.lambda_idmrf * terms["idmrf"]
    return StepOutput(loss, {k: float(v.detach()) for k, v in terms.items()}, pred, target)


def _background(kind: str, views: int, generator: torch.Generator) -> Tensor:
    if kind == "random":
        return torch.rand(views, 3, generator=generator)
    return torch.full((views, 3), 1.0 if kind == "white" else 0.0)


def train_ggd(sources: list[GGDSource], model_config: GGDConfig, config: TrainConfig, *,
              resume: bool = False, init_weights: str | Path | None = None,
              progress: bool = True) -> TrainResult:
    """Train a decoder on `sources` into `runs/<name>/` (see the module docstring).

    model_config.input picks the decoder input ("dynamic" or the "static" baseline);
    its topology_id/body_model are filled in from the data when empty (and must match it
    otherwise). resume: continue from `latest.json` (the checkpoint's config must match);
    init_weights: a decoder checkpoint folder to start from (same config).
    """
    info = init_distributed()
    data = GGDData(sources, resolution=model_config.resolution, kind=model_config.input,
                   views=config.views, val_cameras=config.val_cameras,
                   image_scale=config.image_scale, val_frame_step=config.val_frame_step)
    body = data.body
    model_config = _with_topology(model_config, body)
    run_dir = Path(config.runs_dir) / config.name
    latest = _latest(run_dir)
    if latest is not None and not resume:
        raise DynaError(f"run '{config.name}' already has checkpoints (step {latest[0]})", path=run_dir,
                        fix="pass --resume to continue it, or choose another --name")

    texels = TexelGaussians.for_body(body, model_config.resolution)
    torch.manual_seed(config.seed)
    model = GGDecoder(model_config)
    if init_weights is not None:
        model.load_state_dict(GGDecoder.from_pretrained(init_weights, expect=model_config).state_dict())
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    generator = torch.Generator().manual_seed(rank_seed(config.seed, info.rank))
    idmrf = IDMRFLoss.from_weights(config.vgg19_weights)

    start, elapsed, records = 0, 0.0, []
    if resume and latest is not None:
        start, elapsed = _load_checkpoint(run_dir / latest[1], model, optimizer, generator, model_config, info)
        records = [r for r in _read_metrics(run_dir) if r["step"] <= start]
    net = wrap_ddp(model, info)
    main = info.is_main
    if main:
        write_json(run_dir / "run.json", {"model": model_config.to_dict(), "train": asdict(config),
                                          "sources": [_describe_source(s) for s in sources]})
    validation = data.validation() if main else []
    wall0, seconds = time.perf_counter(), elapsed  # seconds: time spent in steps, cumulative
    last_loss, checkpoint, val_metrics, step = None, None, {}, start
    bar = _Bar(progress and main, config.steps, start)
    try:
        for step in range(start + 1, config.steps + 1):
            t_step = time.perf_counter()
            sample = data.sample(generator)
            background = _background(config.background, len(sample.views.names), generator)
            net.train()
            out = step_loss(net, texels, sample, background, config, idmrf)
            last_loss = float(all_reduce_mean(out.loss.detach()))  # every rank stops on a bad one
            if not math.isfinite(last_loss):
                raise _non_finite(last_loss, step, sample, run_dir)
            optimizer.zero_grad(set_to_none=True)
            out.loss.backward()
            optimizer.step()
            seconds += time.perf_counter() - t_step
            if step % config.log_every == 0 or step == start + 1:
                records.append({"kind": "train", "step": step, "loss": last_loss, **out.terms,
                                "seconds": round(seconds, 3)})
            over_time = any_rank(config.max_seconds is not None and seconds >= config.max_seconds)
            final = step == config.steps or over_time
            if main and (step % config.val_every == 0 or final):
                val_metrics = _validate(model, texels, validation, config, run_dir / "val" / f"{step:08d}")
                if val_metrics:
                    records.append({"kind": "val", "step": step, **val_metrics})
            if step % config.checkpoint_every == 0 or final:
                checkpoint = _save_checkpoint(run_dir, step, seconds, model, optimizer, generator, info)
                if main:
                    _write_metrics(run_dir, records)
                    _plot(run_dir, records)
            bar.advance(last_loss)
            if over_time:
                break
    finally:
        bar.close()
        if records and main:
            _write_metrics(run_dir, records)
    if main:
        model.save_pretrained(run_dir / "final")
    barrier()
    return TrainResult(run_dir, step, seconds, start if resume and latest else None, last_loss,
                       val_metrics, checkpoint, idmrf.enabled, time.perf_counter() - wall0)


def _non_finite(loss: float, step: int, sample: FrameSample, run_dir: Path) -> StageError:
    done = _latest(run_dir)
    kept = f"the last good checkpoint is {run_dir / done[1]}" if done else "no checkpoint was written yet"
    return StageError(f"loss is {loss} at step {step} ({sample.describe()}); training stopped "
                      "before the update", path=run_dir,
                      fix=f"{kept}; check that batch's inputs or lower --lr, then continue with --resume")


def _with_topology(config: GGDConfig, body) -> GGDConfig:
    for key, value in (("topology_id", body.topology_id), ("body_model", body.name)):
        have = getattr(config, key)
        if have and have != value:
            raise DynaError(f"decoder {key} '{have}' differs from the data's '{value}'",
                            fix="train a decoder for this body topology (a new --name)")
        config = replace(config, **{key: value})
    return config


def _describe_source(s: GGDSource) -> dict:
    return {"name": s.name, "dataset": str(s.dataset.root), "textures": str(s.textures.folder),
            "weight": s.weight, "frames": len(s.frames)}


@torch.no_grad()
def evaluate(model: GGDecoder, texels: TexelGaussians, samples: list[FrameSample], *,
             backend: str = "auto", save_to: Path | None = None, save_count: int = 0) -> dict:
    """Mean PSNR/SSIM over all views of `samples`, background black → {"psnr", "ssim",
    "views"}; the first `save_count` samples are saved as comparisons under `save_to`."""
    model.eval()
    psnrs, ssims = [], []
    for i, sample in enumerate(samples):
        black = torch.zeros(len(sample.views.names), 3)
        _, pred = render_sample(model, texels, sample, black, backend)
        target = sample.views.target(black)
        psnrs += psnr(pred, target).tolist()
        ssims += ssim(pred, target, reduce=False).tolist()
        if save_to is not None and i < save_count:
            save_comparison(save_to / f"{sample.source}_{sample.frame:06d}.png", target, pred)
    return {"psnr": float(np.mean(psnrs)), "ssim": float(np.mean(ssims)), "views": len(psnrs)}


def _validate(model, texels, samples: list[FrameSample], config: TrainConfig, folder: Path) -> dict:
    if not samples:
        return {}
    m = evaluate(model, texels, samples, backend=config.backend, save_to=folder,
                 save_count=config.val_images)
    return {"val_psnr": m["psnr"], "val_ssim": m["ssim"], "val_views": m["views"]}


def save_comparison(path: Path, target: Tensor, pred: Tensor) -> None:
    """One PNG: a row per view, ground truth left, prediction right."""
    rows = torch.cat([target, pred], 2).reshape(-1, target.shape[2] * 2, 3)
    rgb = (rows.clamp(0, 1) * 255 + 0.5).to(torch.uint8).numpy()
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if ok:
        write_bytes(path, buf.tobytes())


# ---- checkpoints -----------------------------------------------------------------------
def _latest(run_dir: Path) -> tuple[int, str] | None:
    path = run_dir / "latest.json"
    if not path.is_file():
        return None
    info = json.loads(path.read_text(encoding="utf-8"))
    return int(info["step"]), str(info["path"])


def _save_checkpoint(run_dir: Path, step: int, seconds: float, model: GGDecoder,
                     optimizer: torch.optim.Optimizer, generator: torch.Generator,
                     info: DistInfo = DistInfo()) -> Path:
    """Rank 0 writes the checkpoint (with every rank's generator), then all ranks wait."""
    rel = f"checkpoints/{step:08d}"
    folder = run_dir / rel
    states = all_gather(generator.get_state())
    if info.is_main:
        model.save_pretrained(folder)
        tensors, meta = _optimizer_to_tensors(optimizer)
        with atomic_path(folder / "optimizer.safetensors") as tmp:
            save_file(tensors, str(tmp))
        write_json(folder / "optimizer.json", meta)
        rng = {"generator": states[0], "torch": torch.get_rng_state()}
        rng.update({f"generator.{r}": s for r, s in enumerate(states) if r > 0})
        with atomic_path(folder / "rng.safetensors") as tmp:
            save_file(rng, str(tmp))
        write_json(folder / "state.json", {"step": step, "seconds": seconds})
        write_json(run_dir / "latest.json", {"step": step, "path": rel})
    barrier()
    return folder


def _load_checkpoint(folder: Path, model: GGDecoder, optimizer: torch.optim.Optimizer,
                     generator: torch.Generator, expect: GGDConfig,
                     info: DistInfo = DistInfo()) -> tuple[int, float]:
    """Restore the weights, optimizer and this rank's generator (a rank the checkpoint
    has no generator for seeds a fresh one from (seed, rank, step))."""
    loaded = GGDecoder.from_pretrained(folder, expect=expect)
    model.load_state_dict(loaded.state_dict())
    missing = [n for n in ("optimizer.safetensors", "optimizer.json", "rng.safetensors", "state.json")
               if not (folder / n).is_file()]
    if missing:
        raise DynaError(f"incomplete checkpoint (no {', '.join(missing)})", path=folder,
                        fix="delete this checkpoint folder and point latest.json at an older one")
    meta = json.loads((folder / "optimizer.json").read_text(encoding="utf-8"))
    optimizer.load_state_dict(_optimizer_from_tensors(load_file(str(folder / "optimizer.safetensors")), meta))
    rng = load_file(str(folder / "rng.safetensors"))
    state = json.loads((folder / "state.json").read_text(encoding="utf-8"))
    key = "generator" if info.rank == 0 else f"generator.{info.rank}"
    if key in rng:
        generator.set_state(rng[key])
    else:
        generator.manual_seed(rank_seed(generator.initial_seed(), info.rank, int(state["step"])))
    torch.set_rng_state(rng["torch"])
    return int(state["step"]), float(state["seconds"])


def _optimizer_to_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, Tensor], dict]:
    """Optimizer state as flat tensors + JSON (no pickles)."""
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for index, state in sd["state"].items():
        for key, value in state.items():
            if isinstance(value, Tensor):
                tensors[f"{index}.{key}"] = value.detach().contiguous().cpu()
            else:
                scalars[f"{index}.{key}"] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _optimizer_from_tensors(tensors: dict[str, Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for name, value in list(tensors.items()) + list(meta["scalars"].items()):
        index, key = name.split(".", 1)
        state.setdefault(int(index), {})[key] = value
    return {"state": state, "param_groups": meta["param_groups"]}


# ---- logging ---------------------------------------------------------------------------
def _read_metrics(run_dir: Path) -> list[dict]:
    path = run_dir / "metrics.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _write_metrics(run_dir: Path, records: list[dict]) -> None:
    write_text(run_dir / "metrics.jsonl", "".join(json.dumps(r) + "\n" for r in records))


def _plot(run_dir: Path, records: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [r for r in records if r["kind"] == "train"]
    val = [r for r in records if r["kind"] == "val"]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot([r["step"] for r in train], [r["loss"] for r in train], lw=1, label="train loss")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    if val:
        ax2 = ax.twinx()
        ax2.plot([r["step"] for r in val], [r["val_psnr"] for r in val], "o-", color="C1",
                 label="val PSNR")
        ax2.set_ylabel("val PSNR (dB)")
    ax.set_title(run_dir.name)
    fig.tight_layout()
    with atomic_path(run_dir / "loss.png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


class _Bar:
    """A rich progress bar showing the loss (or nothing when disabled)."""

    def __init__(self, enabled: bool, total: int, start: int):
        self.progress = None
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self.progress = Progress(TextColumn("[bold]train ggd[/]"), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("loss {task.fields[loss]}"), TimeElapsedColumn())
            self.progress.start()
            self.task = self.progress.add_task("steps", total=total, completed=start, loss="–")

    def advance(self, loss: float) -> None:
        if self.progress is not None:
            self.progress.update(self.task, advance=1, loss=f"{loss:.4f}")

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()
