"""Training the DTG: rectified flow on random texture-video windows (`dyna train dtg`).

Run folder:

    config.json          DTGConfig (with the backbone's own config) — what `sample-dtg` rebuilds
    checkpoint.pt        weights, EMA, optimizer, step, RNG states (resume; loaded with
                         `weights_only=True`: tensors and plain containers only)
    ema.safetensors      EMA of the trainable tensors (tiny: all; Wan: LoRA + patch embedding)
    metrics.jsonl        one JSON line per logged step: step, loss, lr, seconds
    samples/step_%06d.mp4  generated | ground truth on a fixed window, every `sample_every` steps

Under `torchrun --nproc-per-node N` (see `avatardyn_models.distributed`) `batch` is per rank
and the global batch is N × batch. All ranks draw the whole global batch (windows, noise,
σ) from the same generators and each keeps its slice, so N ranks × batch b train the same
run as one process with batch N·b (up to float summation order), and a checkpoint resumes
on any N with the same trajectory as long as N × batch stays the same (with another global
batch it continues the same streams, drawn in different-sized batches). Rank 0 writes every
file. The price: each rank assembles (not encodes) the global batch's windows.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from avatardyn_models.distributed import (
    DistInfo,
    all_reduce_mean,
    any_rank,
    barrier,
    init_distributed,
    shard,
    wrap_ddp,
)
from avatardyn_models.dtg.backbones import Backbone, build_backbone
from avatardyn_models.dtg.data import Batch, TextureSequence, WindowSampler, load_sequence
from avatardyn_models.dtg.flow import flow_loss, frame_noise, noisy_sample, sample_sigmas
from avatardyn_models.dtg.sample import generate
from avatardyn_models.dtg.video import write_comparison
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import atomic_path, write_json


@dataclass
class DTGConfig:
    """Everything that determines a DTG training run."""

    backbone: str = "tiny"
    backbone_config: dict = field(default_factory=dict)
    window: int = 49
    batch: int = 4
    steps: int = 2000
    lr: float = 1e-3
    weight_decay: float = 0.01
    warmup: int = 50
    grad_clip: float = 1.0
    ema: float = 0.999
    objective: str = "flow"  # "flow" | "regression" (the deterministic baseline)
    sigma_mode: str = "logit_normal"
    sigma_mean: float = 0.0
    sigma_std: float = 1.0
    sigma_shift: float = 1.0
    shared_noise: float = 0.3
    jitter: float = 0.1
    sample_steps: int = 20
    sample_shift: float = 1.0
    log_every: int = 10
    checkpoint_every: int = 200
    sample_every: int = 500
    max_minutes: float | None = None
    seed: int = 0
    device: str = "cpu"


@dataclass
class TrainResult:
    run: Path
    step: int
    losses: list[float]
    seconds: float


def working_resolution(config: DTGConfig) -> int:
    """The texture resolution the data are loaded at for this backbone."""
    return int(config.backbone_config.get("resolution", 64 if config.backbone == "tiny" else 256))


def residual_scale(sequences: list[TextureSequence]) -> float:
    """Std of the colour residual to the identity over valid texels (tiny's latent scale)."""
    values = torch.cat([(s.color - s.identity)[:, :, s.valid].flatten() for s in sequences])
    return max(float(values.std()), 1e-3)


def build_from_config(config: DTGConfig, sequences: list[TextureSequence] | None = None) -> Backbone:
    """The backbone of a config; tiny's `latent_scale` is measured on the data when unset."""
    if config.backbone == "tiny" and "latent_scale" not in config.backbone_config and sequences:
        config.backbone_config["latent_scale"] = residual_scale(sequences)
    backbone = build_backbone(config.backbone, config.backbone_config)
    config.backbone_config = backbone.config()
    return backbone


class EMA:
    """Exponential moving average of named tensors, with the usual (1+n)/(10+n) warm-up."""

    def __init__(self, state: dict[str, torch.Tensor], decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().float().clone() for k, v in state.items()}

    def update(self, state: dict[str, torch.Tensor], step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        for k, v in state.items():
            self.shadow[k].mul_(d).add_(v.detach().float(), alpha=1 - d)


class Velocity(nn.Module):
    """`backbone.velocity` as a module's forward, the call DDP wraps to sync gradients."""

    def __init__(self, backbone: Backbone):
        super().__init__()
        self.backbone = backbone

    def forward(self, latents: torch.Tensor, sigma: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.backbone.velocity(latents, sigma, cond)


def step_loss(backbone: Backbone, batch: Batch, config: DTGConfig, generator: torch.Generator, *,
              info: DistInfo = DistInfo(), velocity: nn.Module | None = None) -> torch.Tensor:
    """The flow (or regression) loss of one batch, weighted to the valid texels.

    info: the batch is this rank's share of a global batch of world_size × B; noise and σ
    are drawn for the global batch and sliced alike. velocity: the (DDP-wrapped) forward."""
    with torch.no_grad():
        z0 = backbone.encode(batch.color, batch.identity)
        cond = backbone.condition(batch.identity, batch.identity_normal, batch.normals, batch.root_rotation)
        weight = backbone.loss_weight(batch.valid[0]).to(z0)
    B = z0.shape[0]
    if config.objective == "regression":
        noise, sigma = torch.zeros_like(z0), torch.ones(B)
    else:
        total = B * info.world_size
        noise = shard(frame_noise((total, *z0.shape[1:]), shared=config.shared_noise,
                                  generator=generator), info).to(z0)
        sigma = shard(sample_sigmas(total, mode=config.sigma_mode, mean=config.sigma_mean,
                                    std=config.sigma_std, shift=config.sigma_shift, generator=generator), info)
    sigma = sigma.to(z0.device)
    v = (velocity or backbone.velocity)(noisy_sample(z0, noise, sigma), sigma, cond)
    return flow_loss(v, z0, noise, weight, backbone.sigma_weight(sigma))


def _lr(config: DTGConfig, step: int) -> float:
    warm = min(1.0, (step + 1) / max(1, config.warmup))
    return config.lr * warm * 0.5 * (1 + math.cos(math.pi * min(1.0, step / max(1, config.steps))))


def load_run(run: str | Path, *, ema: bool = True, **backbone_overrides) -> tuple[Backbone, DTGConfig]:
    """Rebuild a run's backbone with its EMA (or raw) trainable weights."""
    run = Path(run)
    path = run / "config.json"
    if not path.is_file():
        raise DynaError("not a DTG run folder (no config.json)", path=path,
                        fix="pass the folder `dyna train dtg --out RUN` wrote")
    data = json.loads(path.read_text(encoding="utf-8"))
    config = DTGConfig(**{k: v for k, v in data.items() if k in DTGConfig.__dataclass_fields__})
    if config.backbone == "tiny":  # runs from before world-frame normals were conditioned on
        config.backbone_config.setdefault("world_normals", False)
        config.backbone_config.setdefault("prediction", "velocity")
    config.backbone_config.update(backbone_overrides)
    backbone = build_backbone(config.backbone, config.backbone_config)
    weights = run / "ema.safetensors"
    if ema and weights.is_file():
        backbone.load_trainable_state_dict(load_file(str(weights)))
    else:
        ckpt = _load_checkpoint(run / "checkpoint.pt")
        backbone.load_trainable_state_dict(ckpt["model"])
    return backbone.eval(), config


def _load_checkpoint(path: Path) -> dict:
    if not path.is_file():
        raise DynaError("no checkpoint in the run folder", path=path, fix="train first with `dyna train dtg`")
    return torch.load(path, map_location="cpu", weights_only=True)


def _resume_weights(run: Path, backbone: Backbone, state: dict[str, torch.Tensor]) -> None:
    """Load a checkpoint's weights to resume; DynaError when they do not fit the backbone
    (the folder holds a run of another configuration, e.g. an older demo's 32² DTG)."""
    try:
        backbone.load_trainable_state_dict(state)
    except RuntimeError as e:
        saved = run / "config.json"
        before = json.loads(saved.read_text(encoding="utf-8")) if saved.is_file() else {}
        old = before.get("backbone_config", {})
        changes = ", ".join(f"{k} {old[k]} → {v}" for k, v in backbone.config().items()
                            if k in old and old[k] != v)
        raise DynaError(f"the checkpoint is of another {backbone.name} backbone "
                        f"({changes or 'other weights'}); resuming it would mix two runs", path=run / "checkpoint.pt",
                        fix="train into a new --out folder (or delete this one to start over)") from e


def _save(run: Path, backbone: Backbone, ema: EMA, opt, step: int, sampler: WindowSampler,
          generator: torch.Generator, info: DistInfo = DistInfo()) -> None:
    """Rank 0 writes (the generators are the same on every rank); all ranks wait for it."""
    if info.is_main:
        _write_checkpoint(run, backbone, ema, opt, step, sampler, generator)
    barrier()


def _write_checkpoint(run: Path, backbone: Backbone, ema: EMA, opt, step: int, sampler: WindowSampler,
                      generator: torch.Generator) -> None:
    state = {"model": {k: v.detach().cpu() for k, v in backbone.trainable_state_dict().items()},
             "ema": ema.shadow, "optimizer": opt.state_dict(), "step": step,
             "sampler_rng": sampler.state(), "noise_rng": generator.get_state()}
    with atomic_path(run / "checkpoint.pt") as tmp:
        torch.save(state, tmp)
    with atomic_path(run / "ema.safetensors") as tmp:
        save_file({k: v.contiguous() for k, v in ema.shadow.items()}, str(tmp))


def _preview(run: Path, backbone: Backbone, ema: EMA, seq: TextureSequence, config: DTGConfig, step: int) -> None:
    """Generated | GT mp4 of the first window of `seq`, with the EMA weights."""
    live = {k: v.detach().clone() for k, v in backbone.trainable_state_dict().items()}
    backbone.load_trainable_state_dict({k: v.to(live[k].dtype) for k, v in ema.shadow.items()})
    T = config.window
    with torch.no_grad():
        video = generate(backbone, seq.identity[None], seq.identity_normal[None], seq.normals[None, :T],
                         root_rotation=seq.root_rotation[None, :T], steps=config.sample_steps, shift=config.sample_shift, window=config.window,
                         shared_noise=config.shared_noise, regression=config.objective == "regression")
    backbone.load_trainable_state_dict(live)
    mask = seq.valid.to(video.dtype)
    write_comparison(run / "samples" / f"step_{step:06d}.mp4", video[0] * mask, seq.color[:T] * mask)


def train_dtg(data: list[str | Path], run: str | Path, config: DTGConfig, *, body=None,
              resume: bool = True, until: int | None = None, log=None) -> TrainResult:
    """Train (or resume) a DTG run on texture-video sources (see `data.resolve_source`).

    until: stop after this step (the schedule still spans `config.steps`), e.g. to split
    a run over several sessions; log: called with each metrics line (rank 0 only)."""
    from dynahuman_tools.body import load_body_model

    info = init_distributed(config.device)
    run = Path(run)
    body = body or load_body_model("anny")
    sequences = [load_sequence(p, body, working_resolution(config)) for p in data]
    backbone = build_from_config(config, sequences).to(info.device)
    backbone.check_frames(config.window)
    run.mkdir(parents=True, exist_ok=True)  # only once the data are known to be usable
    params = [p for p in backbone.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    sampler = WindowSampler(sequences, config.window, jitter=config.jitter, seed=config.seed)
    generator = torch.Generator().manual_seed(config.seed + 1)
    ema = EMA(backbone.trainable_state_dict(), config.ema)
    step = 0
    if resume and (run / "checkpoint.pt").is_file():
        ckpt = _load_checkpoint(run / "checkpoint.pt")
        _resume_weights(run, backbone, ckpt["model"])
        ema.shadow = ckpt["ema"]
        opt.load_state_dict(ckpt["optimizer"])
        step = int(ckpt["step"])
        sampler.set_state(ckpt["sampler_rng"])
        generator.set_state(ckpt["noise_rng"])
    if info.is_main:  # only now: a run of another configuration is refused, not overwritten
        write_json(run / "config.json", asdict(config))
    velocity = wrap_ddp(Velocity(backbone), info)
    start, losses = time.perf_counter(), []
    backbone.train()
    with _metrics_file(run, info) as metrics:
        while step < min(config.steps, until or config.steps):
            if any_rank(config.max_minutes is not None and time.perf_counter() - start > 60 * config.max_minutes):
                break
            for group in opt.param_groups:
                group["lr"] = _lr(config, step)
            batch = _shard_batch(sampler.sample(config.batch * info.world_size), info)
            loss = step_loss(backbone, _to(batch, info.device), config, generator, info=info, velocity=velocity)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
            opt.step()
            step += 1
            ema.update(backbone.trainable_state_dict(), step)
            losses.append(all_reduce_mean(loss.detach()).item())
            if info.is_main and (step % config.log_every == 0 or step == config.steps):
                line = {"step": step, "loss": sum(losses[-config.log_every:]) / len(losses[-config.log_every:]),
                        "lr": _lr(config, step - 1), "seconds": round(time.perf_counter() - start, 2)}
                metrics.write(json.dumps(line) + "\n")
                metrics.flush()
                if log:
                    log(line)
            if step % config.checkpoint_every == 0:
                _save(run, backbone, ema, opt, step, sampler, generator, info)
            if info.is_main and config.sample_every and step % config.sample_every == 0:
                backbone.eval()
                _preview(run, backbone, ema, sequences[0], config, step)
                backbone.train()
    _save(run, backbone, ema, opt, step, sampler, generator, info)
    return TrainResult(run, step, losses, time.perf_counter() - start)


def _metrics_file(run: Path, info: DistInfo):
    return open(run / "metrics.jsonl", "a", encoding="utf-8") if info.is_main else contextlib.nullcontext()


def _shard_batch(batch: Batch, info: DistInfo) -> Batch:
    return Batch(*(shard(getattr(batch, f), info) for f in Batch.__dataclass_fields__))


def _to(batch: Batch, device: str | torch.device) -> Batch:
    return Batch(*(getattr(batch, f).to(device) for f in Batch.__dataclass_fields__))
