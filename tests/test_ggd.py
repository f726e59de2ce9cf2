"""The Generalized Gaussian Decoder: texel Gaussians, UNet, losses, training, rendering."""

from __future__ import annotations

import json
import math
import shutil
import warnings

import numpy as np
import pytest
import torch

from avatardyn_models.gaussians import read_ply
from avatardyn_models.gaussians.reference import quat_to_rotmat
from avatardyn_models.ggd.baseline import static_config
from avatardyn_models.ggd.data import GGDData, GGDSource, downsample_texture
from avatardyn_models.ggd.losses import IDMRFLoss, VGG19Features, load_vgg19, psnr, ssim
from avatardyn_models.ggd.model import GGDConfig, GGDecoder
from avatardyn_models.ggd.texel_gaussians import (
    NUM_PARAM_CHANNELS,
    TexelGaussians,
    TexelParams,
    rotmat_to_quat,
)
from avatardyn_models.ggd.train import TrainConfig, step_loss, train_ggd
from dynahuman_tools.errors import DynaError, StageError

R = 32
TINY = dict(resolution=R, base_channels=32, channel_mults=[1, 2])


@pytest.fixture(scope="module")
def posed(anny_body):
    g = torch.Generator().manual_seed(1)
    pose = torch.randn(1, anny_body.num_joints, 3, generator=g) * 0.15
    out = anny_body(pose, anny_body.default_shape()[None].float(), torch.tensor([[0.1, -0.2, 0.9]]))
    return out


@pytest.fixture(scope="module")
def texels(anny_body):
    return TexelGaussians.for_body(anny_body, R)


def _params(n: int, seed: int = 0, zero: bool = True) -> TexelParams:
    g = torch.Generator().manual_seed(seed)
    r = (lambda *s: torch.zeros(*s)) if zero else (lambda *s: torch.randn(*s, generator=g))
    rot = torch.tensor([1.0, 0, 0, 0]) + (0 if zero else 0.3) * torch.randn(1, n, 4, generator=g)
    return TexelParams(r(1, n, 3) * 0.01, rot, r(1, n, 3), r(1, n), r(1, n, 3))


# ---- texel Gaussians ---------------------------------------------------------------------
def test_texel_gaussians_sit_on_posed_surface(anny_body, posed, texels):
    """δ = 0: every mean lies on (inside, in the plane of) its own posed triangle."""
    g = texels.build(_params(texels.num_texels), posed.vertices, posed.transforms)[0]
    tri = anny_body.faces[torch.as_tensor(texels.tmap.texel_tri, dtype=torch.long)]
    p0, p1, p2 = (posed.vertices[0][tri[:, k]].double() for k in range(3))
    e1, e2, d = p1 - p0, p2 - p0, g.means.double() - p0
    normal = torch.nn.functional.normalize(torch.linalg.cross(e1, e2, dim=-1), dim=-1)
    assert (d * normal).sum(-1).abs().max() < 1e-6  # distance to the triangle's plane (m)
    # Barycentrics solved from the 3D point (least squares on the two edges): inside.
    gram = torch.stack([torch.stack([(e1 * e1).sum(-1), (e1 * e2).sum(-1)], -1),
                        torch.stack([(e1 * e2).sum(-1), (e2 * e2).sum(-1)], -1)], -2)
    rhs = torch.stack([(d * e1).sum(-1), (d * e2).sum(-1)], -1)
    w12 = torch.linalg.solve(gram, rhs[..., None])[..., 0]
    bary = torch.cat([1 - w12.sum(-1, keepdim=True), w12], -1)
    assert bary.min() > -1e-4
    torch.testing.assert_close(bary.float(), torch.as_tensor(texels.tmap.texel_bary), atol=1e-3, rtol=0)


def test_offsets_are_skinned_with_texel_weights(anny_body, posed, texels):
    """means(δ) − means(0) = LBS(c + δ) − LBS(c) with the texel's blended LBS weights."""
    n = texels.num_texels
    params = _params(n, seed=3, zero=False)
    moved = texels.build(params, posed.vertices, posed.transforms)[0].means
    still = texels.surface_points(posed.vertices)[0]
    weights = texels.tmap.interpolate_texels(anny_body.lbs_weights.float())
    canonical = torch.randn(1, n, 3)
    lbs = anny_body.skin_points(canonical + params.offset, weights, posed.transforms)
    lbs0 = anny_body.skin_points(canonical, weights, posed.transforms)
    torch.testing.assert_close(moved - still, (lbs - lbs0)[0], atol=2e-5, rtol=1e-4)


def test_tangent_frames_orthonormal_and_outward(anny_body, posed, texels):
    frames = texels.tangent_frames(posed.vertices)[0]
    eye = torch.eye(3).expand_as(frames)
    torch.testing.assert_close(frames.transpose(1, 2) @ frames, eye, atol=1e-5, rtol=0)
    assert torch.linalg.det(frames).min() > 0.9999
    tri = anny_body.faces[torch.as_tensor(texels.tmap.texel_tri, dtype=torch.long)]
    p = posed.vertices[0][tri]
    face_n = torch.nn.functional.normalize(torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), dim=-1)
    assert (frames[..., 2] * face_n).sum(-1).min() > 0.9999


def test_rotation_scale_opacity_color(posed, texels):
    n = texels.num_texels
    params = _params(n, seed=5, zero=False)
    g = texels.build(params, posed.vertices, posed.transforms)[0]
    frames = texels.tangent_frames(posed.vertices)[0]
    torch.testing.assert_close(quat_to_rotmat(g.quats), frames @ quat_to_rotmat(params.rotation[0]),
                               atol=1e-5, rtol=0)
    footprint = texels.tmap.footprint(posed.vertices)[0]
    torch.testing.assert_close(g.scales, params.log_scale[0].exp() * footprint[:, None])
    torch.testing.assert_close(g.opacities, torch.sigmoid(params.opacity_logit[0]))
    torch.testing.assert_close(g.colors, torch.sigmoid(params.color_logit[0]))


def test_rotmat_to_quat_round_trip_near_180_degrees():
    g = torch.Generator().manual_seed(0)
    q = torch.nn.functional.normalize(torch.randn(500, 4, generator=g), dim=-1)
    q[:100, 0] = 1e-4  # rotations of almost 180°
    q = torch.nn.functional.normalize(q, dim=-1)
    back = rotmat_to_quat(quat_to_rotmat(q))
    sign = torch.sign((back * q).sum(-1, keepdim=True))
    torch.testing.assert_close(back * sign, q, atol=1e-5, rtol=0)


# ---- UNet --------------------------------------------------------------------------------
def test_unet_shapes_and_initial_gaussians(texels):
    model = GGDecoder(GGDConfig(**TINY))
    x = torch.rand(2, 6, R, R)
    raw = model(x)
    assert raw.shape == (2, NUM_PARAM_CHANNELS, R, R)
    params = model.texel_params(raw, x, texels)
    n = texels.num_texels
    assert params.offset.shape == (2, n, 3) and params.rotation.shape == (2, n, 4)
    assert params.log_scale.shape == (2, n, 3) and params.opacity_logit.shape == (2, n)
    # The zero-initialised head starts on the surface with the input texture's colours.
    assert params.offset.abs().max() == 0
    rgb = texels.gather(x[:, :3]).clamp(1e-3, 1 - 1e-3)
    torch.testing.assert_close(params.color_logit.sigmoid(), rgb, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="expects"):
        model(torch.rand(1, 6, 2 * R, 2 * R))
    with pytest.raises(ValueError, match="divisible"):
        GGDConfig(resolution=30, channel_mults=[1, 2, 4])


def test_save_load_round_trip_and_refusals(tmp_path):
    torch.manual_seed(0)
    config = GGDConfig(**TINY, topology_id="anny-13718-x", body_model="anny")
    model = GGDecoder(config)
    torch.nn.init.normal_(model.head.weight, std=0.01)
    model.save_pretrained(tmp_path / "ckpt")
    assert json.loads((tmp_path / "ckpt" / "config.json").read_text())["resolution"] == R
    loaded = GGDecoder.from_pretrained(tmp_path / "ckpt", expect=config)
    x = torch.rand(1, 6, R, R)
    torch.testing.assert_close(loaded(x), model(x), atol=0, rtol=0)

    with pytest.raises(DynaError, match="resolution: checkpoint 32, expected 64") as e:
        GGDecoder.from_pretrained(tmp_path / "ckpt", expect={"resolution": 64})
    assert "config.json" in str(e.value)
    with pytest.raises(DynaError, match="topology_id"):
        GGDecoder.from_pretrained(tmp_path / "ckpt", expect={"topology_id": "smplx-10475-y"})
    # Weights that do not fit the config beside them.
    GGDecoder(GGDConfig(resolution=R, base_channels=16, channel_mults=[1, 2])).save_pretrained(tmp_path / "other")
    shutil.copy(tmp_path / "other" / "model.safetensors", tmp_path / "ckpt" / "model.safetensors")
    with pytest.raises(DynaError, match="do not fit") as e:
        GGDecoder.from_pretrained(tmp_path / "ckpt")
    assert "model.safetensors" in str(e.value)


# ---- losses ------------------------------------------------------------------------------
def test_ssim_and_psnr_against_closed_forms():
    a = torch.full((1, 16, 16, 3), 0.3)
    b = torch.full((1, 16, 16, 3), 0.6)
    c1 = 0.01**2
    expect = (2 * 0.3 * 0.6 + c1) / (0.3**2 + 0.6**2 + c1)  # constant images: structure term 1
    assert math.isclose(float(ssim(a, b)), expect, rel_tol=1e-5)
    noisy = torch.rand(2, 24, 24, 3, generator=torch.Generator().manual_seed(0))
    assert math.isclose(float(ssim(noisy, noisy)), 1.0, rel_tol=1e-6)
    assert math.isclose(float(psnr(a, b)[0]), -10 * math.log10(0.09), rel_tol=1e-5)


def _random_vgg_file(path):
    torch.manual_seed(0)
    state = {k: v for k, v in VGG19Features().state_dict().items() if k.startswith("features.")}
    state["features.24.weight"] = torch.zeros(512, 512, 3, 3)  # later torchvision layers: ignored
    state["classifier.0.weight"] = torch.zeros(4, 4)
    torch.save(state, path)


def test_idmrf_with_local_weights(tmp_path):
    _random_vgg_file(tmp_path / "vgg19.pth")
    loss = IDMRFLoss.from_weights(tmp_path / "vgg19.pth")
    assert loss.enabled
    g = torch.Generator().manual_seed(1)
    x = torch.rand(1, 48, 40, 3, generator=g)
    y = torch.rand(1, 48, 40, 3, generator=g)
    same, other = float(loss(x, x)), float(loss(x, y))
    assert math.isfinite(other) and same < 0.1 * other
    pred = x.clone().requires_grad_(True)
    loss(pred, y).backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0


def test_idmrf_without_weights_warns_and_is_off(tmp_path):
    with pytest.warns(UserWarning, match="ID-MRF loss disabled.*--vgg19-weights"):
        loss = IDMRFLoss.from_weights(None)
    assert not loss.enabled and float(loss(torch.rand(1, 8, 8, 3), torch.rand(1, 8, 8, 3))) == 0.0
    torch.save({"features.0.weight": torch.zeros(3, 3)}, tmp_path / "bad.pth")
    with pytest.raises(DynaError, match="not VGG19 feature weights") as e:
        load_vgg19(tmp_path / "bad.pth")
    assert "bad.pth" in str(e.value)
    with pytest.raises(DynaError, match="not found"):
        load_vgg19(tmp_path / "missing.pth")


# ---- data --------------------------------------------------------------------------------
def test_dataset_without_textures_names_embed_textures(synth_test_dataset):
    with pytest.raises(DynaError, match="dyna embed-textures") as e:
        GGDSource.open(synth_test_dataset, body_source="gt")
    assert "textures" in str(e.value)


def test_downsample_texture_averages_valid_texels():
    tex = torch.zeros(6, 4, 4)
    tex[:3, 0, 0], tex[:3, 0, 1] = 1.0, 0.5
    tex[5] = 1.0
    valid = torch.zeros(4, 4, dtype=torch.bool)
    valid[0, 0] = valid[0, 1] = True
    out = downsample_texture(tex, valid, 2)
    torch.testing.assert_close(out[:3, 0, 0], torch.full((3,), 0.75))
    torch.testing.assert_close(out[3:, 0, 0], torch.tensor([0.0, 0.0, 1.0]))
    assert out[:, 1, 1].abs().max() == 0


def _source(capture, dataset):
    return GGDSource.open(dataset, textures=capture / "gt" / "textures", body_source="gt")


def _train_config(tmp_path, name, steps, **kw):
    base = dict(name=name, runs_dir=str(tmp_path / "runs"), steps=steps, lr=3e-3, views=2,
                val_cameras=1, image_scale=0.5, log_every=1, checkpoint_every=100, val_every=100,
                val_images=1, val_frame_step=3)
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def ggd_source(synth_test_capture, synth_test_dataset):
    return _source(synth_test_capture, synth_test_dataset)


def _quiet_train(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return train_ggd(*args, progress=False, **kwargs)


def test_sampling_crops_and_static_input(ggd_source):
    data = GGDData([ggd_source], resolution=R, views=2, val_cameras=1, image_scale=0.5)
    train, val = data.splits[ggd_source.name]
    assert len(train) == 3 and len(val) == 1 and not set(train) & set(val)
    sample = data.sample(torch.Generator().manual_seed(0))
    assert sample.input.shape == (6, R, R) and set(sample.views.names) <= set(train)
    s = sample.views.size
    assert sample.views.image.shape == (2, s, s, 3) and s <= 64
    assert sample.views.mask.sum() > 0.1 * s * s
    static = GGDData([ggd_source], resolution=R, kind="static", views=2, val_cameras=1)
    frame = ggd_source.frames[2]
    x_static = static.sources[0].decoder_input(frame, R, "static")
    x_dynamic = ggd_source.decoder_input(frame, R, "dynamic")
    torch.testing.assert_close(x_static[3:], x_dynamic[3:])
    identity = downsample_texture(ggd_source.textures.identity(), ggd_source.textures.valid(), R)
    torch.testing.assert_close(x_static[:3], identity[:3])


def test_dataset_mixing_weights(synth_test_capture, synth_test_dataset):
    a, b = (GGDSource.open(synth_test_dataset, textures=synth_test_capture / "gt" / "textures",
                           body_source="gt", weight=w, name=n) for n, w in (("a", 0.8), ("b", 0.2)))
    data = GGDData([a, b], resolution=R, views=1, val_cameras=1, image_scale=0.25)
    g = torch.Generator().manual_seed(0)
    picks = [data.sample(g).source for _ in range(100)]
    assert 65 <= picks.count("a") <= 93  # binomial(100, 0.8): ±3.5σ


# ---- training ----------------------------------------------------------------------------
def test_training_reduces_loss_and_writes_run(tmp_path, ggd_source):
    config = _train_config(tmp_path, "fit", steps=12, background="black")
    result = _quiet_train([ggd_source], GGDConfig(**TINY), config)
    run = result.run_dir
    for name in ("run.json", "metrics.jsonl", "loss.png", "latest.json", "final/model.safetensors",
                 "checkpoints/00000012/optimizer.safetensors"):
        assert (run / name).is_file(), name
    assert list((run / "val" / "00000012").glob("*.png"))
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if r["kind"] == "train"] == list(range(1, 13))
    assert any(r["kind"] == "val" and r["val_psnr"] > 10 for r in records)

    # The same fixed batch, before and after training.
    data = GGDData([ggd_source], resolution=R, views=2, val_cameras=1, image_scale=0.5)
    sample = data.validation()[0]
    black = torch.zeros(len(sample.views.names), 3)
    torch.manual_seed(config.seed)
    before = GGDecoder(result_config(run))
    after = GGDecoder.from_pretrained(run / "final")
    off = IDMRFLoss(None)
    with torch.no_grad():
        loss0 = float(step_loss(before, data_texels(data), sample, black, config, off).loss)
        loss1 = float(step_loss(after, data_texels(data), sample, black, config, off).loss)
    assert loss1 < 0.9 * loss0


def result_config(run):
    return GGDConfig.from_dict(json.loads((run / "final" / "config.json").read_text()))


def data_texels(data):
    return TexelGaussians.for_body(data.body, data.resolution)


def test_training_with_local_vgg19_weights_uses_idmrf(tmp_path, ggd_source):
    """`--vgg19-weights` in a real training run: the term is on, logged finite and
    positive every step, part of the loss, and the run records the weights file."""
    weights = tmp_path / "vgg19.pth"
    _random_vgg_file(weights)
    config = _train_config(tmp_path, "mrf", steps=3, vgg19_weights=str(weights), lambda_idmrf=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # no "ID-MRF loss disabled" warning
        result = train_ggd([ggd_source], GGDConfig(**TINY), config, progress=False)
    assert result.idmrf_enabled
    records = [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in records if r["kind"] == "train"]
    assert len(train) == 3
    for r in train:
        assert math.isfinite(r["idmrf"]) and r["idmrf"] > 0
        parts = r["l1"] + 0.1 * r["ssim"] + 0.005 * r["reg"] + 0.01 * r["idmrf"]
        assert math.isclose(r["loss"], parts, rel_tol=1e-4)
    run = json.loads((result.run_dir / "run.json").read_text())
    assert run["train"]["vgg19_weights"] == str(weights)


def test_resume_reproduces_next_step_loss(tmp_path, ggd_source):
    straight = _quiet_train([ggd_source], GGDConfig(**TINY), _train_config(tmp_path, "a", steps=4))
    _quiet_train([ggd_source], GGDConfig(**TINY), _train_config(tmp_path, "b", steps=3))
    resumed = _quiet_train([ggd_source], GGDConfig(**TINY), _train_config(tmp_path, "b", steps=4),
                           resume=True)
    assert resumed.resumed_from == 3
    assert resumed.last_loss == straight.last_loss  # bit for bit

    with pytest.raises(DynaError, match="--resume"):
        _quiet_train([ggd_source], GGDConfig(**TINY), _train_config(tmp_path, "b", steps=5))
    wider = GGDConfig(resolution=R, base_channels=16, channel_mults=[1, 2])
    with pytest.raises(DynaError, match="base_channels: checkpoint 32, expected 16"):
        _quiet_train([ggd_source], wider, _train_config(tmp_path, "b", steps=5), resume=True)


def test_nan_loss_stops_and_keeps_last_good_checkpoint(tmp_path, synth_test_capture, synth_test_dataset):
    from dynahuman_tools.texture.exr import read_exr, write_exr

    textures = tmp_path / "textures"
    shutil.copytree(synth_test_capture / "gt" / "textures", textures)
    source = GGDSource.open(synth_test_dataset, textures=textures, body_source="gt")
    _quiet_train([source], GGDConfig(**TINY), _train_config(tmp_path, "nan", steps=2, checkpoint_every=1))
    for path in textures.glob("0*.exr"):
        layers = read_exr(path, ("color", "normal"))
        write_exr(path, {"color": (np.full_like(layers["color"], np.nan), "RGB"),
                         "normal": (layers["normal"], "XYZ")})
    source = GGDSource.open(synth_test_dataset, textures=textures, body_source="gt")
    with pytest.raises(StageError, match=r"loss is nan at step 3 \(dataset .*frame \d+, cameras") as e:
        _quiet_train([source], GGDConfig(**TINY), _train_config(tmp_path, "nan", steps=4), resume=True)
    assert "checkpoints/00000002" in str(e.value)
    run = tmp_path / "runs" / "nan"
    assert json.loads((run / "latest.json").read_text())["step"] == 2
    good = GGDecoder.from_pretrained(run / "checkpoints" / "00000002")
    assert all(torch.isfinite(p).all() for p in good.parameters())


def test_static_baseline_trains_and_cli_renders(tmp_path, synth_test_capture, synth_test_dataset,
                                                ggd_source):
    from typer.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    args = ["train", "ggd", "--data", str(synth_test_dataset), "--textures",
            str(synth_test_capture / "gt" / "textures"), "--body-source", "gt", "--name", "static",
            "--runs-dir", str(tmp_path / "runs"), "--steps", "2", "--resolution", str(R),
            "--base-channels", "32", "--channel-mults", "1,2", "--val-cameras", "1",
            "--image-scale", "0.5", "--static-texture"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "ID-MRF loss disabled" in res.output and "step 2" in res.output
    run = tmp_path / "runs" / "static"
    assert result_config(run) == static_config(GGDConfig(**TINY, topology_id=result_config(run).topology_id,
                                                          body_model="anny"))
    out = tmp_path / "render"
    res = runner.invoke(app, ["render-ggd", str(run), str(synth_test_dataset), "--out", str(out),
                              "--frames", "0,3", "--cameras", "cam00", "--textures",
                              str(synth_test_capture / "gt" / "textures"), "--body-source", "gt",
                              "--scale", "0.5"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (out / "cam00").iterdir()) == ["000000.png", "000003.png"]
    assert (out / "cam00.mp4").stat().st_size > 0
    g = read_ply(out / "ply" / "000003.ply")
    assert len(g) == TexelGaussians.for_body(ggd_source.body, R).num_texels
