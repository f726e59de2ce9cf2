"""Dynamic Texture Generator: flow objective, sampler, backbones (tiny + tiny Wan), window
blending, data, training/resume, dynamics metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from avatardyn_models.dtg.backbones import build_backbone
from avatardyn_models.dtg.flow import (
    euler_sample,
    flow_loss,
    frame_noise,
    noisy_sample,
    sample_sigmas,
    sigma_schedule,
    velocity_target,
)
from avatardyn_models.dtg.sample import blended_velocity, sample_latents, window_weights
from avatardyn_models.metrics.dynamics import (
    dynamics_energy,
    flicker,
    kid,
    region_correlation,
)
from dynahuman_tools.errors import DynaError

TINY = {"resolution": 16, "patch": 1, "channels": [8, 16, 32], "heads": 2, "latent_scale": 0.05}


def gaussian_velocity(mu: float, s: float):
    """Exact rectified-flow velocity E[ε − x0 | x_t] for x0 ~ N(mu, s²), ε ~ N(0, 1)."""
    def v(x, sigma):
        sg = sigma.reshape(-1, *([1] * (x.dim() - 1)))
        var = (1 - sg) ** 2 * s**2 + sg**2
        d = x - (1 - sg) * mu
        return sg / var * d - mu - (1 - sg) * s**2 / var * d
    return v


def test_euler_with_exact_velocity_recovers_gaussian_target():
    noise = torch.randn(20000, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    x = euler_sample(gaussian_velocity(0.7, 0.3), noise, steps=200, shift=3.0)
    assert abs(float(x.mean()) - 0.7) < 0.01
    assert abs(float(x.std()) - 0.3) < 0.01


def test_flow_objective_pieces():
    x0, eps = torch.randn(3, 5), torch.randn(3, 5)
    sigma = torch.tensor([0.0, 0.5, 1.0])
    xt = noisy_sample(x0, eps, sigma)
    assert torch.allclose(xt[0], x0[0]) and torch.allclose(xt[2], eps[2])
    assert torch.allclose(xt[1], 0.5 * (x0[1] + eps[1]))
    assert flow_loss(velocity_target(x0, eps), x0, eps) == 0
    s = sample_sigmas(4000, shift=3.0, generator=torch.Generator().manual_seed(0))
    assert 0 < s.min() and s.max() < 1 and float(s.median()) > 0.6  # shift > 1 favours noise
    sched = sigma_schedule(10, 3.0)
    assert sched[0] == 1 and sched[-1] == 0 and (sched[1:] < sched[:-1]).all()
    n = frame_noise((2000, 2, 8), shared=0.5, generator=torch.Generator().manual_seed(1))
    corr = torch.corrcoef(torch.stack([n[:, 0].flatten(), n[:, 1].flatten()]))[0, 1]
    assert abs(float(corr) - 0.5) < 0.03 and abs(float(n.std()) - 1) < 0.02
    with pytest.raises(ValueError, match="1.5"):
        frame_noise((1, 2), shared=1.5)


def test_tiny_backbone_shapes_and_zero_init():
    b = build_backbone("tiny", TINY)
    color, ident, nrm = torch.rand(2, 5, 3, 64, 64), torch.rand(2, 3, 64, 64), torch.rand(2, 5, 3, 64, 64)
    z, cond = b.encode(color, ident), b.condition(ident, ident, nrm)
    assert z.shape == (2, 5, 3, 16, 16) and cond.shape == (2, 5, 9, 16, 16)
    v = b.velocity(z, torch.rand(2), cond)
    assert v.shape == z.shape and v.abs().max() == 0  # zero-initialised output layer
    torch.nn.init.normal_(b.unet.conv_out.weight, std=0.1)
    loss = b.velocity(z, torch.rand(2), cond).square().mean()
    loss.backward()
    assert all(p.grad is not None for p in b.parameters())
    assert b.decode(z, ident).shape == (2, 5, 3, 64, 64)
    # Decoding the encoded residual returns the identity + upsampled residual: at 16² exact.
    small = build_backbone("tiny", {**TINY, "resolution": 16})
    c16, i16 = torch.rand(1, 2, 3, 16, 16), torch.rand(1, 3, 16, 16)
    assert torch.allclose(small.decode(small.encode(c16, i16), i16), c16, atol=1e-6)


def _window_dependent(part_offsets: dict):
    """A velocity whose value depends on which window asked (to expose window borders)."""
    def velocity(x, sigma, part):
        return -x + part_offsets.setdefault(part.start, float(len(part_offsets)))
    return velocity


def test_window_blending_single_window_equals_direct_path():
    b = build_backbone("tiny", TINY)
    torch.nn.init.normal_(b.unet.conv_out.weight, std=0.1)
    cond = torch.rand(1, 7, 9, 16, 16)
    one = sample_latents(b, cond, latent_shape=(1, 7, 3, 16, 16), steps=3, window=49, overlap=5,
                         generator=torch.Generator().manual_seed(0))
    noise = frame_noise((1, 7, 3, 16, 16), generator=torch.Generator().manual_seed(0))
    direct = euler_sample(lambda x, s: b.velocity(x, s, cond), noise, 3)
    assert torch.equal(one, direct)


def test_window_weights_partition_unity_and_borders_continuous():
    starts, w = window_weights(30, 10, 4)
    total = torch.zeros(30)
    for s, wk in zip(starts, w):
        total[s:s + 10] += wk
    assert starts[0] == 0 and starts[-1] == 20
    assert torch.all(total > 0)
    x = torch.zeros(1, 30, 1)
    hard = torch.cat([torch.full((10,), 0.0), torch.full((10,), 1.0), torch.full((10,), 2.0)])
    v = blended_velocity(_window_dependent({}), x, torch.ones(1), 10, 4)[0, :, 0]
    # Without blending the per-window offsets would jump by 1 at a border; ramps of 4
    # frames spread each jump over the overlap: steps of at most 1/(overlap+1)·(overlap/...).
    assert (hard[1:] - hard[:-1]).abs().max() == 1
    assert (v[1:] - v[:-1]).abs().max() <= 0.5 + 1e-6
    assert torch.all(v[1:] >= v[:-1] - 1e-6)  # monotone hand-over, no overshoot


@pytest.fixture(scope="module")
def tiny_wan(tmp_path_factory):
    from avatardyn_models.dtg.backbones.wan import write_random_pretrained

    return write_random_pretrained(tmp_path_factory.mktemp("wan") / "pretrained")


def test_wan_tiny_offline_zero_init_and_lora_roundtrip(tiny_wan, tmp_path):
    from diffusers import WanTransformer3DModel

    from avatardyn_models.dtg.backbones.wan import WanBackbone, load_trainable, save_trainable

    b = WanBackbone.from_pretrained(tiny_wan, resolution=32, gradient_checkpointing=False)
    assert b.transformer.config.in_channels == 48
    col, ident = torch.rand(1, 5, 3, 32, 32), torch.rand(1, 3, 32, 32)
    z, cond = b.encode(col, ident), b.condition(ident, ident, torch.rand(1, 5, 3, 32, 32) * 2 - 1)
    assert z.shape == (1, 2, 16, 4, 4) and cond.shape == (1, 2, 32, 4, 4)
    sigma = torch.tensor([0.4])
    v = b.velocity(z, sigma, cond)
    base = WanTransformer3DModel.from_pretrained(tiny_wan, subfolder="transformer", local_files_only=True)
    ref = base(z.permute(0, 2, 1, 3, 4), timestep=sigma * 1000,
               encoder_hidden_states=torch.zeros(1, 512, 32), return_dict=False)[0].permute(0, 2, 1, 3, 4)
    assert torch.allclose(v, ref, atol=1e-6)
    v.square().mean().backward()
    assert b.transformer.patch_embedding.weight.grad is not None
    with torch.no_grad():  # a trained-looking LoRA + conditions that matter
        for name, p in b.transformer.named_parameters():
            if "lora_B" in name or "patch_embedding" in name:
                p.add_(0.05 * torch.randn_like(p))
    trained = b.velocity(z, sigma, cond).detach()
    assert not torch.allclose(trained, ref, atol=1e-4)
    path = save_trainable(tmp_path / "lora.safetensors", b.trainable_state_dict())
    fresh = WanBackbone.from_pretrained(tiny_wan, resolution=32, gradient_checkpointing=False)
    fresh.load_trainable_state_dict(load_trainable(path))
    assert torch.allclose(fresh.velocity(z, sigma, cond), trained, atol=1e-6)
    fresh.lora_scale = 0.0
    off = fresh.velocity(z, sigma, cond)
    assert not torch.allclose(off, trained, atol=1e-4)
    assert b.decode(z, ident).shape == (1, 5, 3, 32, 32)
    with pytest.raises(ValueError, match="4k\\+1"):
        b.encode(torch.rand(1, 4, 3, 32, 32), ident)
    with pytest.raises(DynaError, match="transformer"):
        WanBackbone.from_pretrained(tmp_path / "nowhere")


def test_metrics_on_known_videos():
    T, R = 20, 16
    ident = torch.full((3, R, R), 0.5)
    regions = torch.zeros(R, R, dtype=torch.long)
    regions[:8], regions[8:] = 1, 2
    assert dynamics_energy(ident[None].repeat(T, 1, 1, 1), ident, regions) == 0
    t = torch.linspace(0, 1, T)
    amp = torch.sin(6 * t)[:, None, None, None]
    video = ident + 0.1 * amp * torch.ones(T, 3, R, R)
    assert abs(flicker(video, regions) - float((0.1 * amp[1:] - 0.1 * amp[:-1]).abs().mean())) < 1e-6
    assert region_correlation(video * 1.0, ident + 0.2 * amp * torch.ones(T, 3, R, R), ident, regions) > 0.99
    x = torch.randn(500, 8, generator=torch.Generator().manual_seed(0))
    y = torch.randn(500, 8, generator=torch.Generator().manual_seed(1))
    assert abs(kid(x, y)) < 0.05 and kid(x, y + 1.0) > 10 * abs(kid(x, y))


def test_data_sources_and_training_resume(synth_test_capture, anny_body, tmp_path):
    from avatardyn_models.dtg.data import WindowSampler, load_sequence, resolve_source
    from avatardyn_models.dtg.train import DTGConfig, load_run, train_dtg

    with pytest.raises(DynaError, match=str(tmp_path)):
        resolve_source(tmp_path)
    seq = load_sequence(synth_test_capture, anny_body, 16)
    assert seq.color.shape == (6, 3, 16, 16) and seq.normals.shape == (6, 3, 16, 16)
    from avatardyn_models.dtg.backbones.tiny import resize_texture
    from dynahuman_tools.texture.video import TextureVideo

    # The bare-body normals (recomputed from gt/body.npz) agree with the clothed GT normal
    # layer up to the folds and the loose fit.
    with TextureVideo(synth_test_capture / "gt" / "textures", layers=("normal",)) as video:
        clothed = resize_texture(video.window(0, 6), 16)
    cos = torch.nn.functional.cosine_similarity(seq.normals, clothed, dim=1)[:, seq.valid]
    assert float(cos.mean()) > 0.95
    with pytest.raises(DynaError, match="window of 7"):
        WindowSampler([seq], 7)

    cfg = dict(backbone_config=dict(TINY), window=3, batch=2, lr=3e-3, warmup=1, log_every=1,
               checkpoint_every=4, sample_every=0, jitter=0.05)
    full = train_dtg([synth_test_capture], tmp_path / "full", DTGConfig(steps=8, **cfg), body=anny_body)
    losses = full.losses
    assert np.mean(losses[-3:]) < np.mean(losses[:3])
    train_dtg([synth_test_capture], tmp_path / "resumed", DTGConfig(steps=8, **cfg), body=anny_body, until=4)
    resumed = train_dtg([synth_test_capture], tmp_path / "resumed", DTGConfig(steps=8, **cfg), body=anny_body)
    assert resumed.step == 8 and len(resumed.losses) == 4
    # CPU convolution backward is not bit-reproducible across runs (threaded reductions), so
    # compare with a tolerance: a restart from scratch would sit near the first losses.
    assert np.allclose(resumed.losses, losses[4:], rtol=0.03)
    assert resumed.losses[0] < losses[0] - 0.05
    lines = [json.loads(x) for x in (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == list(range(1, 9))
    model, config = load_run(tmp_path / "resumed")
    assert config.steps == 8 and model.config()["resolution"] == 16
