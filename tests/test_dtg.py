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
    assert z.shape == (2, 5, 3, 16, 16) and cond.shape == (2, 5, 12, 16, 16)
    # Without root rotations the world-frame normals are the root-frame ones.
    assert torch.equal(cond[:, :, 9:], cond[:, :, 6:9])
    assert build_backbone("tiny", {**TINY, "world_normals": False}).condition(ident, ident, nrm).shape[2] == 9
    sigma = torch.rand(2) * 0.9 + 0.05
    v = b.velocity(z, sigma, cond)
    # Zero-initialised output: x̂0 = 0, so the velocity points from x_t straight to it …
    assert v.shape == z.shape and torch.allclose(v, z / sigma[:, None, None, None, None])
    velocity_net = build_backbone("tiny", {**TINY, "prediction": "velocity"})
    assert velocity_net.velocity(z, sigma, velocity_net.condition(ident, ident, nrm)).abs().max() == 0
    # … and an untrained net samples the identity texture itself, never the noise.
    from avatardyn_models.dtg.sample import generate

    video = generate(b, ident[:1], ident[:1], nrm[:1], steps=4, seed=3)
    assert torch.allclose(video, ident[:1, None].expand_as(video), atol=1e-5)
    # The σ²-weighted velocity loss of a sample-predicting net is its x̂0 error.
    x0, eps = torch.randn_like(z), torch.randn_like(z)
    xt = noisy_sample(x0, eps, sigma)
    x0_hat = torch.randn_like(z)
    v_hat = (xt - x0_hat) / sigma[:, None, None, None, None]
    assert torch.allclose(flow_loss(v_hat, x0, eps, sample_weight=b.sigma_weight(sigma)),
                          (x0_hat - x0).square().mean(), rtol=1e-4)
    with pytest.raises(ValueError, match="'noise'"):
        build_backbone("tiny", {**TINY, "prediction": "noise"})
    torch.nn.init.normal_(b.unet.conv_out.weight, std=0.1)
    loss = b.velocity(z, torch.rand(2), cond).square().mean()
    loss.backward()
    assert all(p.grad is not None for p in b.parameters())
    assert b.decode(z, ident).shape == (2, 5, 3, 64, 64)
    # Decoding the encoded residual returns the identity + upsampled residual: at 16² exact.
    small = build_backbone("tiny", {**TINY, "resolution": 16})
    c16, i16 = torch.rand(1, 2, 3, 16, 16), torch.rand(1, 3, 16, 16)
    assert torch.allclose(small.decode(small.encode(c16, i16), i16), c16, atol=1e-6)


def test_tiny_at_the_decoders_128_patchified_forward_backward():
    """The demo's layout: 128² latents, pixel-unshuffled by 4 (colour and condition alike)
    to a 32² UNet, pixel-shuffled back."""
    b = build_backbone("tiny", {**TINY, "resolution": 128, "patch": 4})
    assert b.unet.conv_in.in_channels == 15 * 16 and b.unet.conv_out.out_channels == 3 * 16
    color, ident = torch.rand(1, 3, 3, 256, 256), torch.rand(1, 3, 256, 256)
    nrm = torch.rand(1, 3, 3, 256, 256)
    z, cond = b.encode(color, ident), b.condition(ident, ident, nrm)
    assert z.shape == (1, 3, 3, 128, 128) and cond.shape == (1, 3, 12, 128, 128)
    sigma = torch.tensor([0.5])
    assert torch.allclose(b.velocity(z, sigma, cond), z / 0.5)  # zero-initialised: x̂0 = 0
    torch.nn.init.normal_(b.unet.conv_out.weight, std=0.1)
    v = b.velocity(z, sigma, cond)
    assert v.shape == z.shape and torch.isfinite(v).all()
    v.square().mean().backward()
    assert all(p.grad is not None for p in b.parameters())
    assert b.unet.conv_in.weight.grad.abs().sum() > 0 and b.unet.conv_out.weight.grad.abs().sum() > 0
    # The condition enters texel by texel: two bumps inside one 4×4 patch act differently
    # (a 32² net would see only the patch's mean).
    def bumped(y: int, x: int) -> torch.Tensor:
        c = cond.clone()
        c[0, :, 6:9, y, x] += 1.0
        return b.velocity(z, sigma, c).detach()

    assert (bumped(61, 61) - bumped(62, 62)).abs().max() > 1e-3
    with pytest.raises(ValueError, match="4·patch = 16"):
        build_backbone("tiny", {**TINY, "resolution": 120, "patch": 4})
    # Unset, the patch keeps the UNet at 32² (64² → 2, the default before; 256² → 8).
    assert [build_backbone("tiny", {"resolution": r, "channels": [8, 16, 32]}).patch for r in (32, 64, 128, 256)] \
        == [1, 2, 4, 8]


def test_decode_feeds_the_decoder_the_generated_residual_itself():
    """A 128² residual decoded onto a 256² identity and downsampled to a 128² GGD's input
    (what dynamize does) is the residual itself — a plain bilinear upsample would hand the
    decoder a blurred one (a checkerboard at a quarter of its amplitude)."""
    from types import SimpleNamespace

    from avatardyn_models.dtg.backbones.tiny import resize_texture, upsample_residual
    from avatardyn_models.dynamize.animate import decoder_inputs
    from avatardyn_models.ggd.data import downsample_texture

    b = build_backbone("tiny", {**TINY, "resolution": 128, "patch": 4})
    z = torch.randn(1, 2, 3, 128, 128, generator=torch.Generator().manual_seed(0))
    texture = torch.cat([torch.rand(3, 256, 256), torch.nn.functional.normalize(torch.randn(3, 256, 256), dim=0)])
    identity = SimpleNamespace(texture=texture, valid=torch.ones(256, 256, dtype=torch.bool))
    colors = b.decode(z, texture[None, :3])[0]
    assert colors.shape == (2, 3, 256, 256)
    seen = decoder_inputs("dynamic", colors, texture[3:].expand(2, -1, -1, -1), identity, 128)[:, :3]
    residual = seen - downsample_texture(texture, identity.valid, 128)[:3]
    assert torch.allclose(residual, 0.05 * z[0], atol=1e-5)
    # Same resolution: no resampling at all.
    ident128 = torch.rand(1, 3, 128, 128)
    assert torch.equal(b.decode(z, ident128), ident128[:, None] + z * 0.05)
    # The bilinear upsample this replaced: texel-scale detail blurred on its way to the decoder.
    blurred = resize_texture(resize_texture(z[0] * 0.05, 256), 128)
    assert (blurred - 0.05 * z[0]).abs().max() > 0.1
    # An old 32² run's smooth residual on a 256² identity stays close to bilinear (no blocks).
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 32), torch.linspace(0, 1, 32), indexing="ij")
    smooth = torch.sin(6 * xx + 3 * yy)[None, None]
    assert (upsample_residual(smooth, 256) - resize_texture(smooth, 256)).abs().max() < 0.05
    assert torch.allclose(resize_texture(upsample_residual(smooth, 256), 32), smooth, atol=1e-5)


@pytest.mark.parametrize(("resolution", "patch", "learned"), [(128, 4, True), (32, 1, False)])
def test_dtg_at_128_learns_and_generates_texel_scale_detail(resolution, patch, learned):
    """A few training steps on a residual with a one-texel checkerboard at 128²: the 128²
    patchified net generates it at full amplitude; the old 32² layout (bilinear-upsampled)
    cannot represent it at all."""
    from avatardyn_models.dtg.data import Batch
    from avatardyn_models.dtg.sample import generate
    from avatardyn_models.dtg.train import DTGConfig, step_loss

    torch.manual_seed(0)
    b = build_backbone("tiny", {**TINY, "resolution": resolution, "patch": patch, "latent_scale": 0.1})
    R = 128
    yy, xx = torch.meshgrid(torch.arange(R), torch.arange(R), indexing="ij")
    checker = ((xx + yy) % 2 * 2 - 1).float()
    ident = torch.full((1, 3, R, R), 0.5)
    normals = torch.randn(1, 2, 3, R, R, generator=torch.Generator().manual_seed(1))
    normals = torch.nn.functional.normalize(normals, dim=2)
    color = (ident[:, None] + 0.1 * checker).expand(1, 2, 3, R, R)
    batch = Batch(color, normals, ident, ident, torch.ones(1, R, R, dtype=torch.bool), torch.eye(3).expand(1, 2, 3, 3))
    opt = torch.optim.Adam(b.parameters(), lr=1e-2)
    generator, config = torch.Generator().manual_seed(0), DTGConfig(shared_noise=0.0)
    for _ in range(15):
        loss = step_loss(b, batch, config, generator)
        opt.zero_grad()
        loss.backward()
        opt.step()
    video = generate(b.eval(), ident, ident, normals, steps=4)
    assert video.shape == (1, 2, 3, R, R)
    amplitude = float(((video - ident[:, None]) * checker).mean() / 0.1)
    if learned:
        assert 0.5 < amplitude < 1.5
    else:
        assert abs(amplitude) < 0.05


def test_world_normals_enter_the_tiny_condition():
    from avatardyn_models.dtg.conditioning import light_frame_normals

    b = build_backbone("tiny", TINY)
    ident, nrm = torch.rand(1, 3, 16, 16), torch.nn.functional.normalize(torch.randn(1, 4, 3, 16, 16), dim=2)
    yaw = torch.tensor([0.0, 0.5, 1.0, 1.5])
    c, s = yaw.cos(), yaw.sin()
    rot = torch.stack([torch.stack([c, -s, 0 * c], -1), torch.stack([s, c, 0 * c], -1),
                       torch.tensor([[0.0, 0.0, 1.0]]).expand(4, 3)], 1)[None]  # [1,4,3,3] about +Z
    cond = b.condition(ident, ident, nrm, rot)
    world = cond[0, :, 9:]
    assert torch.allclose(world[0], nrm[0, 0])  # yaw 0: world = root frame
    expected_x = c[:, None, None] * nrm[0, :, 0] - s[:, None, None] * nrm[0, :, 1]
    assert torch.allclose(world[:, 0], expected_x, atol=1e-6) and torch.allclose(world[:, 2], nrm[0, :, 2])
    assert torch.allclose(light_frame_normals(nrm, rot), world[None], atol=1e-6)
    # A body that only turns: the root-frame channels stay the same, the world-frame ones
    # change, so the model can tell which side faces the capture's fixed lights.
    turning = b.condition(ident, ident, nrm[:, :1].expand(-1, 4, -1, -1, -1), rot)[0]
    assert torch.equal(turning[0, 6:9], turning[3, 6:9])
    assert float((turning[0, 9:] - turning[3, 9:]).abs().max()) > 0.5


def test_window_1_trains_and_samples_each_frame_on_its_own():
    """The "w/o TI" ablation (bench_dtg --ablation window): with one-frame windows the tiny
    UNet's temporal layers see a single frame, so frames sampled as a batch of one-frame
    clips are exactly frames sampled one at a time."""
    from avatardyn_models.dtg.data import Batch
    from avatardyn_models.dtg.sample import generate
    from avatardyn_models.dtg.train import DTGConfig, step_loss

    torch.manual_seed(0)
    b = build_backbone("tiny", TINY)
    with torch.no_grad():  # wake the zero-initialised temporal layers and output
        for p in b.parameters():
            if not p.any():
                p.normal_(std=0.1)
    x, cond, sigma = torch.randn(1, 4, 3, 16, 16), torch.randn(1, 4, 12, 16, 16), torch.tensor([0.5])
    with torch.no_grad():
        window = b.velocity(x, sigma, cond)
        batched = b.velocity(x.transpose(0, 1), sigma.expand(4), cond.transpose(0, 1)).transpose(0, 1)
        alone = torch.cat([b.velocity(x[:, t:t + 1], sigma, cond[:, t:t + 1]) for t in range(4)], 1)
    assert float((window - alone).abs().max()) > 0.1  # in a 4-frame window the frames interact
    assert torch.allclose(batched, alone, atol=1e-5)
    R = 16
    data = Batch(torch.rand(3, 1, 3, R, R), torch.rand(3, 1, 3, R, R), torch.rand(3, 3, R, R),
                 torch.rand(3, 3, R, R), torch.ones(3, R, R, dtype=torch.bool), torch.eye(3).expand(3, 1, 3, 3))
    loss = step_loss(b, data, DTGConfig(window=1), torch.Generator().manual_seed(0))
    loss.backward()
    assert torch.isfinite(loss) and all(p.grad is not None and torch.isfinite(p.grad).all() for p in b.parameters())
    assert b.unet.tattn1.qkv.weight.grad.abs().sum() > 0  # one-frame attention still trains (as v's projection)
    video = generate(b, data.identity, data.identity_normal, data.normals, steps=2, window=1, overlap=0,
                     shared_noise=0.3, root_rotation=data.root_rotation)
    assert video.shape == (3, 1, 3, R, R) and torch.isfinite(video).all()


def test_garment_regions_drop_small_parts():
    from avatardyn_models.metrics.dynamics import garment_regions

    parts = torch.tensor([[1, 1, 2, 2], [1, 1, 2, 2], [3, 3, 0, 4], [3, 3, 0, 4]])
    garment = torch.ones(4, 4, dtype=torch.bool)
    garment[0, 0] = False
    labels = garment_regions(parts, garment, min_texels=3)
    # part 1 keeps 3 garment texels, 2 and 3 keep 4, part 4 has 2 (< 3): dropped
    assert labels.tolist() == [[0, 1, 2, 2], [1, 1, 2, 2], [3, 3, 0, 0], [3, 3, 0, 0]]
    assert int(garment_regions(parts, garment, min_texels=5).max()) == 0


def _window_dependent(part_offsets: dict):
    """A velocity whose value depends on which window asked (to expose window borders)."""
    def velocity(x, sigma, part):
        return -x + part_offsets.setdefault(part.start, float(len(part_offsets)))
    return velocity


def test_window_blending_single_window_equals_direct_path():
    b = build_backbone("tiny", TINY)
    torch.nn.init.normal_(b.unet.conv_out.weight, std=0.1)
    cond = torch.rand(1, 7, 12, 16, 16)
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


def test_wan_bfloat16_keeps_trained_tensors_float32_and_matches_float32(tiny_wan):
    """GPU training runs in bfloat16: frozen weights bfloat16, LoRA + patch embedding
    float32 (an AdamW step of 1e-4 on a weight of 0.05 rounds away in bfloat16), and the
    velocity agrees with the float32 model's to bfloat16 precision."""
    from avatardyn_models.dtg.backbones.wan import WanBackbone

    half = WanBackbone.from_pretrained(tiny_wan, resolution=32, dtype="bfloat16")
    full = WanBackbone.from_pretrained(tiny_wan, resolution=32)
    trained = {n: p.dtype for n, p in half.transformer.named_parameters() if p.requires_grad}
    frozen = {n: p.dtype for n, p in half.transformer.named_parameters() if not p.requires_grad}
    assert any("lora_A" in n for n in trained) and "patch_embedding.weight" in trained
    assert set(trained.values()) == {torch.float32}
    assert frozen["blocks.0.attn1.to_q.base_layer.weight"] == torch.bfloat16
    col, ident = torch.rand(1, 5, 3, 32, 32), torch.rand(1, 3, 32, 32)
    normals = torch.rand(1, 5, 3, 32, 32) * 2 - 1
    sigma = torch.tensor([0.4])
    v = {}
    for name, b in (("half", half), ("full", full)):
        z, cond = b.encode(col, ident), b.condition(ident, ident, normals)
        v[name] = b.velocity(z, sigma, cond)
    assert v["half"].dtype == torch.float32
    # At step 0 (the pretrained model) bfloat16 is 0.4 % off here; random trained-looking
    # LoRAs make this tiny random net chaotic enough that no tolerance would mean much.
    assert (v["half"] - v["full"]).abs().max() < 0.02 * v["full"].abs().max()
    v["half"].square().mean().backward()
    assert half.transformer.patch_embedding.weight.grad.dtype == torch.float32


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_wan_step_benchmark_runs_the_training_step_at_test_size(dtype):
    """bench/bench_wan.py (the GPU measurement of issue 8) on the tiny configs on CPU, also
    in the bfloat16 it runs in on CUDA (mixed dtypes would only fail there otherwise)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "bench_wan.py"
    spec = importlib.util.spec_from_file_location("bench_wan", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = bench.main(["--tiny", "--repeats", "1", "--dtype", dtype])
    assert out["device"] == "cpu" and out["latents"] == [2, 16, 4, 4] and out["dtype"] == dtype
    assert 0 < out["trainable_params"] < out["params"] and np.isfinite(out["loss"])
    for part in ("step", "vae_encode", "transformer_fwd_bwd"):
        assert out[part]["median_s"] > 0 and out[part]["repeats"] == 1
    assert out["peak_memory_gib"] is None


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
    # The root rotations bring the root-frame maps back to the world frame the lights live in.
    from avatardyn_models.dtg.conditioning import light_frame_normals, load_motion
    from dynahuman_tools.body.texel_map import TexelMap
    from dynahuman_tools.body.uv_maps import posed_normal_map

    motion = load_motion(synth_test_capture / "gt" / "body.npz")
    out = anny_body(torch.as_tensor(motion.pose).to(anny_body.dtype),
                    torch.as_tensor(motion.shape).to(anny_body.dtype)[None],
                    torch.as_tensor(motion.transl).to(anny_body.dtype))
    tmap = TexelMap.for_body(anny_body, 32)
    world = posed_normal_map(out.vertices.float(), anny_body.faces, tmap, torch.eye(4).expand(len(motion.pose), 4, 4))
    local = posed_normal_map(out.vertices.float(), anny_body.faces, tmap, out.transforms[:, 0].float())
    assert seq.root_rotation.shape == (6, 3, 3)
    back = light_frame_normals(local[:6], seq.root_rotation)
    valid = torch.as_tensor(tmap.valid)
    assert float((back - world[:6]).abs()[:, :, valid].max()) < 1e-4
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
    # CPU training is not bit-reproducible across runs (even with one thread and deterministic
    # algorithms, two runs from scratch drift apart by up to ~15 % of the x̂0 loss in 8 steps),
    # so the resumed run must continue nearer the full run's step-5 loss than the first loss,
    # where a restart from scratch would sit (~1.8× higher), and stay well below it.
    assert abs(resumed.losses[0] - losses[4]) < abs(resumed.losses[0] - losses[0])
    assert max(resumed.losses) < 0.8 * losses[0]
    lines = [json.loads(x) for x in (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == list(range(1, 9))
    model, config = load_run(tmp_path / "resumed")
    assert config.steps == 8 and model.config()["resolution"] == 16


def test_resuming_a_run_of_another_configuration_is_refused_and_keeps_it(synth_test_capture, anny_body,
                                                                          tmp_path):
    """An old demo's interrupted 16² run, re-run at the new layout: a DynaError naming the
    change, and the old run's files stay as they were (config.json is not overwritten)."""
    from avatardyn_models.dtg.train import DTGConfig, load_run, train_dtg

    common = dict(window=3, batch=1, steps=4, warmup=1, sample_every=0, checkpoint_every=1)
    run = tmp_path / "run"
    train_dtg([synth_test_capture], run, DTGConfig(backbone_config=dict(TINY), **common), body=anny_body, until=1)
    before = {f.name: f.read_bytes() for f in run.iterdir()}
    new = DTGConfig(backbone_config={**TINY, "resolution": 32, "patch": 2}, **common)
    with pytest.raises(DynaError, match="resolution 16 → 32, patch 1 → 2.*new --out"):
        train_dtg([synth_test_capture], run, new, body=anny_body)
    assert {f.name: f.read_bytes() for f in run.iterdir()} == before
    assert load_run(run)[0].config()["resolution"] == 16


def test_a_run_of_the_old_32_demo_layout_still_loads_and_decodes_to_the_texture(tmp_path):
    """The demo's DTG before it moved to the decoder's 128²: 32², patch 1."""
    from dataclasses import asdict

    from safetensors.torch import save_file

    from avatardyn_models.dtg.sample import generate
    from avatardyn_models.dtg.train import DTGConfig, load_run

    old = build_backbone("tiny", {**TINY, "resolution": 32, "patch": 1})
    torch.nn.init.normal_(old.unet.conv_out.weight, std=0.1)
    (tmp_path / "config.json").write_text(json.dumps(asdict(DTGConfig(backbone_config=old.config()))))
    save_file({k: v.contiguous() for k, v in old.state_dict().items()}, str(tmp_path / "ema.safetensors"))
    model, _ = load_run(tmp_path)
    assert (model.resolution, model.patch) == (32, 1)
    ident, nrm = torch.rand(1, 3, 256, 256), torch.rand(1, 2, 3, 256, 256)
    video = generate(model, ident, ident, nrm, steps=2)
    assert video.shape == (1, 2, 3, 256, 256)
    assert torch.equal(video, generate(old, ident, ident, nrm, steps=2))


def test_load_run_of_a_run_from_before_world_normals_and_sample_prediction(tmp_path):
    from dataclasses import asdict

    from safetensors.torch import save_file

    from avatardyn_models.dtg.train import DTGConfig, load_run

    old = build_backbone("tiny", {**TINY, "world_normals": False, "prediction": "velocity"})
    torch.nn.init.normal_(old.unet.conv_out.weight, std=0.1)
    config = dict(TINY)  # what runs wrote before the option existed
    (tmp_path / "config.json").write_text(json.dumps(asdict(DTGConfig(backbone_config=config))))
    save_file({k: v.contiguous() for k, v in old.state_dict().items()}, str(tmp_path / "ema.safetensors"))
    model, _ = load_run(tmp_path)
    assert not model.world_normals and model.prediction == "velocity"
    ident, nrm, z = torch.rand(1, 3, 16, 16), torch.rand(1, 2, 3, 16, 16), torch.randn(1, 2, 3, 16, 16)
    cond = model.condition(ident, ident, nrm)
    assert torch.allclose(model.velocity(z, torch.full((1,), 0.5), cond),
                          old.velocity(z, torch.full((1,), 0.5), old.condition(ident, ident, nrm)))
