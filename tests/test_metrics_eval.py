"""Image metrics (PSNR, SSIM, LPIPS), Fréchet distances (FID, FVD) and `dyna eval`.

LPIPS weights and detectors are random (saved to tmp_path): the tests check the formulas,
the file handling and the protocol, not published numbers.
"""

from __future__ import annotations

import json
import math
import warnings

import cv2
import numpy as np
import pytest
import scipy.linalg
import torch
import typer
from safetensors.torch import save_file
from skimage.metrics import structural_similarity
from typer.testing import CliRunner

import cli.eval
from avatardyn_models.metrics import generative
from avatardyn_models.metrics.evaluate import evaluate, subject_box
from avatardyn_models.metrics.image import psnr, ssim
from avatardyn_models.metrics.lpips import LPIPS, load_lpips
from dynahuman_tools.camera import look_at
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError
from dynahuman_tools.track.io import TrackResult, write_track_result

W, H, NUM_CAMS, NUM_FRAMES = 96, 80, 6, 12


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """These tensors are tiny: on a busy 2-core machine two OpenMP threads waiting on each
    other made the small convolutions ~50x slower than one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def smooth_image(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """[h, w, 3] float in [0, 1] with structure at several scales."""
    coarse = rng.random((h // 8 + 1, w // 8 + 1, 3)).astype(np.float32)
    x = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(0.6 * x + 0.4 * rng.random((h, w, 3)), 0, 1).astype(np.float32)


# ---- PSNR / SSIM -------------------------------------------------------------------------
def test_psnr_of_constant_error_and_identical_images():
    rng = np.random.default_rng(0)
    a = torch.from_numpy(smooth_image(rng, 32, 40)).permute(2, 0, 1)[None] * 0.8
    d = 0.05
    signs = torch.from_numpy(rng.choice([-1.0, 1.0], a.shape)).float()
    out = psnr(torch.cat([a, a]), torch.cat([a + d * signs, a]))
    assert out[0].item() == pytest.approx(20 * math.log10(1 / d), abs=1e-4)
    assert math.isinf(out[1].item())


def test_ssim_matches_skimage_gaussian_ssim():
    rng = np.random.default_rng(1)
    a = smooth_image(rng, 40, 52)
    b = np.clip(a + rng.normal(0, 0.08, a.shape), 0, 1).astype(np.float32)
    expected = structural_similarity(
        a,
        b,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=1.0,
        channel_axis=-1,
    )
    t = lambda x: torch.from_numpy(x).permute(2, 0, 1)[None]
    assert ssim(t(a), t(b)).item() == pytest.approx(expected, abs=1e-6)
    assert ssim(t(a), t(a)).item() == pytest.approx(1.0, abs=1e-12)
    assert 0.2 < expected < 0.95  # the pair is a real test, neither identical nor unrelated


# ---- LPIPS -------------------------------------------------------------------------------
def random_lpips(net: str = "alex", seed: int = 0) -> LPIPS:
    torch.manual_seed(seed)
    model = LPIPS(net)
    with torch.no_grad():
        for k in range(5):  # LPIPS's learned weights are non-negative
            getattr(model, f"lin{k}").weight.abs_()
    return model


@pytest.fixture(scope="module")
def lpips_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("lpips") / "alex_random.safetensors"
    save_file({k: v.contiguous() for k, v in random_lpips().state_dict().items()}, str(path))
    return path


@pytest.mark.parametrize("net", ["alex", "vgg"])
def test_lpips_zero_for_identical_and_monotone_in_noise(net, tmp_path):
    path = tmp_path / f"{net}.safetensors"
    save_file({k: v.contiguous() for k, v in random_lpips(net).state_dict().items()}, str(path))
    model = load_lpips(path)
    assert model.net == net  # inferred from the first conv's kernel
    rng = np.random.default_rng(2)
    size = 64 if net == "alex" else 32  # VGG16 is ~10x the compute of AlexNet
    x = torch.from_numpy(smooth_image(rng, size, size)).permute(2, 0, 1)[None]
    noise = torch.from_numpy(rng.normal(0, 1, x.shape)).float()
    levels = [0.0, 0.02, 0.05, 0.1, 0.2]
    noisy = torch.cat([(x + s * noise).clamp(0, 1) for s in levels])
    with torch.inference_mode():
        d = model(x.expand(len(levels), -1, -1, -1), noisy).tolist()
    assert d[0] == pytest.approx(0.0, abs=1e-9)
    assert all(a < b for a, b in zip(d, d[1:])), d


def test_lpips_loads_published_key_layouts(tmp_path, lpips_file):
    """A torchvision backbone file + an lpips-package linear file == our own layout."""
    ours = load_lpips(lpips_file)
    state = random_lpips().state_dict()
    backbone = {k: v for k, v in state.items() if k.startswith("features.")}
    backbone["classifier.1.weight"] = torch.zeros(4, 4)  # torchvision files carry the classifier
    lins = {
        k.replace(".weight", ".model.1.weight"): v for k, v in state.items() if k.startswith("lin")
    }
    torch.save(backbone, tmp_path / "alexnet.pth")
    torch.save(lins, tmp_path / "alex.pth")
    merged = load_lpips([tmp_path / "alexnet.pth", tmp_path / "alex.pth"])
    whole = {k.replace("features.", "net.slice1.", 1): v for k, v in backbone.items()} | lins
    torch.save(whole, tmp_path / "lpips_whole.pth")
    as_lpips_module = load_lpips(tmp_path / "lpips_whole.pth")
    x, y = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    with torch.inference_mode():
        assert torch.allclose(merged(x, y), ours(x, y))
        assert torch.allclose(as_lpips_module(x, y), ours(x, y))


def test_lpips_bad_files_name_the_file_and_the_fix(tmp_path, lpips_file):
    missing = tmp_path / "nope.safetensors"
    with pytest.raises(DynaError, match="nope.safetensors.*not found.*Fix:"):
        load_lpips(missing)
    state = random_lpips().state_dict()
    torch.save(
        {k: v for k, v in state.items() if not k.startswith("lin")}, tmp_path / "backbone.pth"
    )
    with pytest.raises(
        DynaError, match=r"backbone.pth.*5 of 15 LPIPS-alex weights are missing.*lin0"
    ):
        load_lpips(tmp_path / "backbone.pth")
    torch.save(
        {"features.0.weight": torch.zeros(64, 3, 11, 11), "note": object()},
        tmp_path / "pickled.pth",
    )
    with pytest.raises(DynaError, match="pickled.pth: cannot read LPIPS weights"):
        load_lpips(tmp_path / "pickled.pth")  # weights_only refuses arbitrary objects
    bad = dict(state)
    bad["lin2.weight"] = torch.zeros(1, 7, 1, 1)
    save_file({k: v.contiguous() for k, v in bad.items()}, str(tmp_path / "shape.safetensors"))
    with pytest.raises(DynaError, match=r"shape.safetensors.*lin2.weight \(1, 7, 1, 1\)"):
        load_lpips(tmp_path / "shape.safetensors")


# ---- Fréchet distance and detectors ------------------------------------------------------
def test_frechet_distance_matches_scipy_sqrtm_formula():
    rng = np.random.default_rng(3)
    a = rng.normal(0, 1, (200, 6)) @ rng.normal(0, 1, (6, 6))
    b = rng.normal(0.5, 1, (150, 6)) @ rng.normal(0, 1, (6, 6))
    mu1, s1, mu2, s2 = a.mean(0), np.cov(a, rowvar=False), b.mean(0), np.cov(b, rowvar=False)
    expected = np.sum((mu1 - mu2) ** 2) + np.trace(s1 + s2 - 2 * scipy.linalg.sqrtm(s1 @ s2).real)
    assert generative.feature_distance(a, b) == pytest.approx(expected, rel=1e-9)
    assert generative.feature_distance(a, a) == pytest.approx(0.0, abs=1e-9)
    few = rng.normal(0, 1, (5, 20))  # fewer samples than dimensions: singular covariances
    assert generative.feature_distance(few, few) == pytest.approx(0.0, abs=1e-5)
    assert generative.feature_distance(few, few + 1.0) == pytest.approx(20.0, rel=1e-6)


class TinyInception(torch.nn.Module):
    """Stands in for the TorchScript Inception: logits unless asked for features."""

    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 8, 9, stride=9)

    def forward(self, x, return_features: bool = False):
        if x.shape[-1] != 299 or x.shape[-2] != 299:
            raise ValueError("expected 299x299 inputs")
        f = torch.tanh(self.conv(x / 255.0)).mean((2, 3))
        return f if return_features else f.sum(1, keepdim=True)


class TinyI3D(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv3d(3, 6, (2, 16, 16), stride=(2, 16, 16))

    def forward(self, x, rescale: bool = True, resize: bool = True, return_features: bool = False):
        if x.shape[-1] != 224 or float(x.min()) < -1.0 or float(x.max()) > 1.0:
            raise ValueError("expected 224x224 clips in [-1, 1]")
        f = torch.tanh(self.conv(x)).mean((2, 3, 4))
        return f if return_features else f[:, :1]


@pytest.fixture(scope="module")
def detectors(tmp_path_factory):
    folder = tmp_path_factory.mktemp("detectors")
    torch.manual_seed(0)
    with warnings.catch_warnings():  # torch deprecates TorchScript; published detectors use it
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(torch.jit.script(TinyInception()), str(folder / "inception.pt"))
        torch.jit.save(torch.jit.script(TinyI3D()), str(folder / "i3d.pt"))
    return folder / "inception.pt", folder / "i3d.pt"


def test_detectors_get_their_documented_input_and_options(detectors, tmp_path):
    inception = generative.load_detector(detectors[0], "inception")
    assert inception.options == {"return_features": True}
    rng = np.random.default_rng(4)
    frames = (rng.random((5, 40, 40, 3)) * 255).astype(np.uint8)
    assert generative.inception_features(inception, frames, batch=2).shape == (5, 8)
    i3d = generative.load_detector(detectors[1], "i3d")
    assert generative.i3d_features(i3d, np.concatenate([frames] * 2), clip=4).shape == (2, 6)
    with pytest.raises(
        DynaError, match="missing.pt: inception detector file not found.*Fix: give --inception"
    ):
        generative.load_detector(tmp_path / "missing.pt", "inception")
    torch.save({"w": torch.zeros(2)}, tmp_path / "state.pt")
    with pytest.raises(DynaError, match="state.pt: not a TorchScript file"):
        generative.load_detector(tmp_path / "state.pt", "i3d")
    with pytest.raises(DynaError, match="inception.pt: the i3d detector failed"):
        generative.i3d_features(generative.load_detector(detectors[0], "i3d"), frames, clip=2)


# ---- the evaluation protocol -------------------------------------------------------------
def ring_cameras() -> dict:
    cams = {}
    for i in range(NUM_CAMS):
        a = 2 * np.pi * i / NUM_CAMS
        dist = np.array([0.05, 0.0, 0.0, 0.0]) if i == 2 else None  # one distorted camera
        cams[f"cam{i:02d}"] = look_at(
            f"cam{i:02d}",
            [3 * np.cos(a), 3 * np.sin(a), 1.0],
            [0, 0, 1],
            [0, 0, 1],
            focal=70.0,
            width=W,
            height=H,
            dist=dist,
        )
    return cams


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A 6-camera, 12-frame dataset: textured images, an ellipse 'subject' moving per frame."""
    root = tmp_path_factory.mktemp("eval") / "reference"
    ds = Dataset.create(
        root,
        subject="s",
        fps=25,
        frames=list(range(NUM_FRAMES)),
        cameras=ring_cameras(),
        source={"layout": "test"},
        up_axis="+z",
    )
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[:H, :W]
    for c, name in enumerate(ds.camera_names):
        for f in ds.frames:
            image = (20 + 180 * smooth_image(rng, H, W)).astype(np.uint8)
            cx, cy = 30 + 3 * f + 2 * c, 40 + (f % 3)
            mask = ((xx - cx) / 18.0) ** 2 + ((yy - cy) / 30.0) ** 2 <= 1
            ds.write_image(name, f, image, ext=".png")
            ds.write_mask(name, f, mask)
    return ds


def write_method(ds: Dataset, folder, transform=None, cameras=None, frames=None):
    """Renders = the protocol's reference view (undistorted, black outside the mask), transformed."""
    rng = np.random.default_rng(6)
    for name in cameras or ds.camera_names:
        cam = ds.cameras[name]
        for f in frames if frames is not None else ds.frames:
            image = cam.undistort_image(ds.read_image(name, f))
            mask = cam.undistort_image(ds.read_mask(name, f).astype(np.uint8) * 255) >= 128
            out = np.where(mask[..., None], image, 0).astype(np.uint8)
            if transform is not None:
                out = transform(out, rng)
            (folder / name).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / name / f"{f:06d}.png"), cv2.cvtColor(out, cv2.COLOR_RGB2BGR))
    return folder


OFFSET = 8


def plus_minus(image: np.ndarray, rng) -> np.ndarray:
    """±OFFSET per pixel (+ where − would clip): every crop's MSE is exactly OFFSET²."""
    signs = rng.choice([-1, 1], image.shape)
    signs[image < OFFSET] = 1
    return (image.astype(np.int16) + OFFSET * signs).astype(np.uint8)


@pytest.fixture(scope="module")
def methods(reference, tmp_path_factory):
    root = tmp_path_factory.mktemp("renders")
    return {
        "perfect": write_method(reference, root / "perfect"),
        "noisy": write_method(reference, root / "noisy", plus_minus),
    }


def test_evaluate_perfect_and_known_noise(reference, methods, lpips_file, detectors, tmp_path):
    calls = []
    table = evaluate(
        reference.root,
        methods,
        tmp_path / "out",
        frame_step=3,
        views=3,
        crop=64,
        lpips_weights=lpips_file,
        inception=detectors[0],
        i3d=detectors[1],
        fvd_clip=4,
        extra={"noisy": {"dynamics energy": 0.0123}},
        progress=lambda *a: calls.append(a),
    )
    p = table.protocol
    assert p["frames"] == [0, 3, 6, 9] and p["cameras"] == ["cam00", "cam02", "cam04"]
    assert p["generative_frames"] == list(range(NUM_FRAMES))
    perfect, noisy = table.rows["perfect"], table.rows["noisy"]
    assert math.isinf(perfect["psnr"]) and perfect["ssim"] == pytest.approx(1.0)
    assert (
        perfect["lpips"] == pytest.approx(0.0, abs=1e-9)
        and abs(perfect["fid"]) < 1e-9
        and abs(perfect["fvd"]) < 1e-9
    )
    assert noisy["psnr"] == pytest.approx(20 * math.log10(255 / OFFSET), abs=1e-6)
    assert (
        noisy["ssim"] < 0.99 and noisy["lpips"] > 0 and noisy["fid"] > 1e-6 and noisy["fvd"] > 1e-6
    )
    assert perfect["swd"] == 0.0 and perfect["st_swd"] == 0.0
    assert noisy["swd"] > 1.0 and noisy["st_swd"] > 1.0
    assert perfect["dynamics energy"] is None and noisy["dynamics energy"] == 0.0123
    assert ("reconstruction", 12, 12) in calls and ("generative", 12, 12) in calls

    saved = json.loads((tmp_path / "out" / "eval.json").read_text())
    assert saved["methods"]["perfect"]["psnr"] == "inf"
    assert saved["methods"]["noisy"]["psnr"] == pytest.approx(noisy["psnr"])
    assert [c["label"] for c in saved["columns"]] == [
        "PSNR↑",
        "SSIM↑",
        "LPIPS↓",
        "FID↓",
        "FVD↓",
        "SWD↓",
        "ST-SWD↓",
        "dynamics energy",
    ]
    levels = saved["swd_levels"]["noisy"]
    assert saved["protocol"]["swd"]["levels"] == [[64, 64], [32, 32], [16, 16]]
    assert len(levels["swd"]) == len(levels["st_swd"]) == 3
    assert np.mean(levels["swd"]) == pytest.approx(noisy["swd"])
    md = (tmp_path / "out" / "eval.md").read_text()
    assert (
        "| Method | PSNR↑ | SSIM↑ | LPIPS↓ | FID↓ | FVD↓ | SWD↓ | ST-SWD↓ | dynamics energy |" in md
    )
    assert "| perfect | ∞ | 1.000 | 0.000 |" in md and f"| noisy | {noisy['psnr']:.2f} |" in md
    assert "subject crops" in md and "first common camera" in md
    assert "mean over pyramid levels 64…16 px" in md


def test_reconstruction_uses_a_subject_crop():
    mask = np.zeros((200, 300), bool)
    mask[50:150, 100:140] = True  # 100 x 40 box
    assert subject_box(mask) == (40, 160, 88, 152)  # +10 % per side, width raised to 64 px
    assert subject_box(np.zeros((20, 30), bool)) == (0, 20, 0, 30)


def test_frontal_camera_from_the_tracked_facing(reference, methods, tmp_path):
    import shutil

    root = tmp_path / "tracked"
    shutil.copytree(reference.root, root)
    F = NUM_FRAMES
    pose = np.zeros((F, 104, 3), np.float32)
    pose[:, 0] = [0.0, 0.0, -np.pi / 2]  # Anny faces −Y; −90° about Z turns it to −X (cam03)
    write_track_result(
        root / "track" / "body.npz",
        TrackResult(
            body_model="anny",
            body_config="anny",
            topology_id="t",
            layout="coco17_feet",
            shape=np.zeros(6, np.float32),
            frames=np.arange(F),
            pose=pose,
            transl=np.tile(np.float32([0, 0, 1]), (F, 1)),
        ),
    )
    table = evaluate(root, methods, tmp_path / "out", frame_step=6, views=2)
    assert table.protocol["generative_camera"] == "cam03"
    assert "track/body.npz" in table.protocol["generative_camera_choice"]
    assert any("FID skipped" in n for n in table.notes) and any(
        "LPIPS skipped" in n for n in table.notes
    )
    assert table.rows["noisy"]["fid"] is None
    assert table.rows["perfect"]["swd"] == 0.0 and table.rows["noisy"]["swd"] > 1.0  # no weights
    assert table.rows["noisy"]["st_swd"] > 1.0


def test_bad_inputs_name_the_file(reference, tmp_path):
    ok = write_method(reference, tmp_path / "ok", cameras=["cam00", "cam01"], frames=[0, 1])
    gap = write_method(reference, tmp_path / "gap", cameras=["cam00", "cam01"], frames=[0, 1])
    (gap / "cam01" / "000001.png").unlink()
    with pytest.raises(
        DynaError, match=r"gap/cam01/000001.png: render of camera 'cam01' frame 1 is missing"
    ):
        evaluate(reference.root, {"ok": ok, "gap": gap}, tmp_path / "o", frame_step=1, views=2)

    other = tmp_path / "other" / "front"
    other.mkdir(parents=True)
    with pytest.raises(
        DynaError, match=r"no camera of the reference .* render folder in every method"
    ):
        evaluate(reference.root, {"ok": ok, "other": other.parent}, tmp_path / "o")

    small = tmp_path / "small" / "cam00"
    small.mkdir(parents=True)
    for f in (0, 1):
        cv2.imwrite(str(small / f"{f:06d}.png"), np.zeros((H // 2, W // 2, 3), np.uint8))
    with pytest.raises(
        DynaError,
        match=r"small/cam00/000000.png: render is 48x40 but the reference "
        r"camera 'cam00' is 96x80",
    ):
        evaluate(reference.root, {"small": small.parent}, tmp_path / "o")
    with pytest.raises(DynaError, match=r"missing_dir: render folder of method 'x' not found"):
        evaluate(reference.root, {"x": tmp_path / "missing_dir"}, tmp_path / "o")
    with pytest.raises(
        DynaError, match=r"none of the frames \[50, 51\] is in the reference \(0..11\)"
    ):
        evaluate(reference.root, {"ok": ok}, tmp_path / "o", frames=[50, 51])
    with pytest.raises(DynaError, match=r"crop 8 px is too small for SWD.*at least 16 px"):
        evaluate(reference.root, {"ok": ok}, tmp_path / "o", crop=8)
    assert not (tmp_path / "o" / "eval.json").exists()


def test_cli_eval_end_to_end(reference, methods, lpips_file, tmp_path):
    app = typer.Typer()
    cli.eval.register(app)
    app.command("noop", hidden=True)(lambda: None)  # keep `eval` a named subcommand
    extra = tmp_path / "extra.json"
    extra.write_text(json.dumps({"perfect": {"dynamics energy": 0.5}}))
    args = [
        "eval",
        "--reference",
        str(reference.root),
        "--method",
        f"perfect={methods['perfect']}",
        "--method",
        f"noisy={methods['noisy']}",
        "--out",
        str(tmp_path / "out"),
        "--frames",
        "0:11",
        "--frame-step",
        "4",
        "--views",
        "2",
        "--lpips-weights",
        str(lpips_file),
        "--extra",
        str(extra),
    ]
    result = CliRunner().invoke(app, args, terminal_width=160)
    assert result.exit_code == 0, result.output
    assert "perfect" in result.output and "∞" in result.output and "FID skipped" in result.output
    saved = json.loads((tmp_path / "out" / "eval.json").read_text())
    assert saved["protocol"]["frames"] == [0, 4, 8] and saved["protocol"]["cameras"] == [
        "cam00",
        "cam03",
    ]
    assert saved["methods"]["perfect"]["dynamics energy"] == 0.5
    assert saved["protocol"]["generative_frames"] == list(range(11))
    bad = CliRunner().invoke(
        app,
        [
            "eval",
            "--reference",
            str(reference.root),
            "--method",
            "oops",
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert bad.exit_code == 2 and "NAME=RENDER_DIR" in bad.output
