"""The Gaussian renderer: cpu (numba) and cuda (gsplat) backends against the pure-torch reference.

Tolerances: the cpu kernels run in float32 and are compared with the reference in
float64 on the same (float32-representable) parameters, so forward values agree to
float32 rounding: 1e-5 absolute + 1e-5 relative (depth is in meters, ~3 here). Gradients are sums over
pixels, some of which cancel; they are compared with rtol 1e-4 plus an absolute floor of
1e-5 × the largest reference gradient of that parameter (float32 accumulation error).
Scenes are checked to hold no pixel–Gaussian pair within 1e-4 of a discontinuity (the
1/255 threshold, the 0.99 clamp, the 1e-4 transmittance stop), where float32 and float64
may legitimately decide differently.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatardyn_models.gaussians import CameraBatch, Gaussians, render
from avatardyn_models.gaussians.cuda import gsplat_intrinsics
from avatardyn_models.gaussians.reference import (
    ALPHA_MAX,
    ALPHA_MIN,
    EPS2D,
    NEAR_PLANE,
    T_MIN,
    project,
    render_reference,
)
from dynahuman_tools.camera import look_at

W, H = 64, 48
PARAMS = ("means", "quats", "scales", "opacities", "colors")


def cameras(width: int = W, height: int = H):
    return [
        look_at("front", [0.0, -3.0, 0.2], [0, 0, 0], [0, 0, 1], focal=55, width=width,
                height=height),
        look_at("side", [2.4, -1.6, 0.6], [0.1, 0, 0], [0, 0, 1], focal=65, width=width,
                height=height),
    ]


def random_scene(n: int, seed: int) -> Gaussians:
    """Gaussians of 1–10 px spread wider than the view (some partially off-screen) plus
    a dense core of near-opaque ones where α clamps at 0.99 and pixels stop early."""
    g = torch.Generator().manual_seed(seed)
    core = n // 3
    spread = torch.ones(n, 3) * torch.tensor([1.3, 0.5, 0.9])
    spread[:core] = 0.08
    opacities = torch.rand(n, generator=g) * 0.95 + 0.04
    opacities[:core] = 0.97 + 0.03 * torch.rand(core, generator=g)
    return Gaussians(
        means=torch.randn(n, 3, generator=g) * spread,
        quats=torch.randn(n, 4, generator=g),
        scales=torch.rand(n, 3, generator=g) * 0.07 + 0.004,
        opacities=opacities,
        colors=torch.rand(n, 3, generator=g),
    )


def margin_to_discontinuities(gs: Gaussians, cams) -> tuple[float, int, int]:
    """Smallest relative distance of any pixel–Gaussian pair to a decision threshold,
    the number of pairs clamped at 0.99 and the number of pixels that stop early."""
    gs = gs.to(torch.float64)
    batch = CameraBatch.from_cameras(cams, dtype=torch.float64)
    rows, cols = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    pix = torch.stack([cols, rows], -1).reshape(-1, 2).double()
    worst, clamped, stopped = np.inf, 0, 0
    for b in range(len(cams)):
        xy, conic, z, valid, _ = project(gs.means, gs.quats, gs.scales, batch.viewmats[b],
                                         batch.Ks[b], W, H)
        order = torch.sort(z, stable=True).indices
        order = order[valid[order]]
        d = pix[:, None] - xy[order][None]
        a, bb, c = conic[order].unbind(-1)
        raw = gs.opacities[order] * torch.exp(
            -(0.5 * (a * d[..., 0] ** 2 + c * d[..., 1] ** 2) + bb * d[..., 0] * d[..., 1]))
        alpha = torch.where(raw >= ALPHA_MIN, raw.clamp(max=ALPHA_MAX), 0 * raw)
        trans = torch.cumprod(1 - alpha, 1)
        clamped += int((raw > ALPHA_MAX).sum())
        stopped += int((trans[:, -1] < T_MIN).sum())
        worst = min(worst, (raw / ALPHA_MIN - 1).abs().min().item(),
                    (raw / ALPHA_MAX - 1).abs().min().item(),
                    (trans / T_MIN - 1).abs().min().item())
    return worst, clamped, stopped


@pytest.fixture(scope="module")
def scene() -> Gaussians:
    for seed in range(20):  # deterministic: the first seed with a safe margin
        gs = random_scene(300, seed)
        if margin_to_discontinuities(gs, cameras())[0] > 1e-4:
            return gs
    raise AssertionError("no random scene without pairs at a threshold")


def loss_and_grads(gs: Gaussians, cams, backend: str, dtype: torch.dtype):
    params = [getattr(gs, k).detach().to(dtype).requires_grad_() for k in PARAMS]
    out = render(Gaussians(*params), cams, W, H, backend=backend)
    g = torch.Generator().manual_seed(7)
    loss = sum((x * torch.rand(x.shape, generator=g, dtype=torch.float64).to(dtype)).sum()
               for x in out)
    loss.backward()
    return out, {k: p.grad for k, p in zip(PARAMS, params)}


def assert_grads_close(actual: dict, expected: dict):
    for k in PARAMS:
        ref = expected[k].double()
        floor = 1e-5 * ref.abs().max().item()
        torch.testing.assert_close(actual[k].double(), ref, rtol=1e-4, atol=floor,
                                   msg=lambda m, k=k: f"d loss / d {k}: {m}")


def test_scene_exercises_overlap_offscreen_and_early_stop(scene):
    out = render(scene.to(torch.float64), cameras(), W, H, backend="reference")
    _, clamped, stopped = margin_to_discontinuities(scene, cameras())
    assert clamped > 0 and stopped > 50  # α clamped at 0.99; pixels stopping at T < 1e-4
    assert ((out.alpha > 0.02) & (out.alpha < 0.5)).sum() > 100  # partial coverage
    xy = torch.stack([torch.as_tensor(c.project(scene.means.double().numpy())) for c in cameras()])
    outside = ((xy[..., 0] < -0.5) | (xy[..., 0] > W - 0.5) | (xy[..., 1] < -0.5)
               | (xy[..., 1] > H - 0.5))
    near = (xy[..., 0] > -8) & (xy[..., 0] < W + 8) & (xy[..., 1] > -8) & (xy[..., 1] < H + 8)
    assert (outside & near).sum() > 10  # centres off-screen, footprints on it


def test_cpu_forward_matches_reference(scene):
    cpu = render(scene, cameras(), W, H, backend="cpu")
    ref = render(scene.to(torch.float64), cameras(), W, H, backend="reference")
    for name, a, b in zip(("rgb", "alpha", "depth"), cpu, ref):
        assert a.shape == b.shape == (2, H, W, 1 if name != "rgb" else 3)
        torch.testing.assert_close(a.double(), b, rtol=1e-5, atol=1e-5,
                                   msg=lambda m, name=name: f"{name}: {m}")


def test_cpu_gradients_match_reference_autograd(scene):
    _, g_cpu = loss_and_grads(scene, cameras(), "cpu", torch.float32)
    _, g_ref = loss_and_grads(scene, cameras(), "reference", torch.float64)
    assert all(g.abs().max() > 0 for g in g_cpu.values())
    assert_grads_close(g_cpu, g_ref)


def test_reference_gradcheck_float64():
    """gradcheck the reference (the cpu kernels are float32-only and are compared with
    the reference's autograd above)."""
    gs = random_scene(6, 3).to(torch.float64)
    gs.scales = gs.scales * 2
    cams = CameraBatch.from_cameras(cameras(12, 10), dtype=torch.float64)
    params = [getattr(gs, k).clone().requires_grad_() for k in PARAMS]

    def fn(*p):
        return render_reference(*p[:4], p[4][None].expand(2, -1, -1), cams.viewmats, cams.Ks,
                                12, 10)

    assert torch.autograd.gradcheck(fn, params, eps=1e-6, atol=1e-5, fast_mode=True)


def test_background_and_tensor_cameras(scene):
    cams = cameras()
    bg = torch.tensor([0.2, 0.5, 1.0])
    plain = render(scene, cams, W, H, backend="cpu")
    out = render(scene, CameraBatch.from_cameras(cams), W, H, background=bg, backend="auto")
    torch.testing.assert_close(out.rgb, plain.rgb + (1 - plain.alpha) * bg)
    empty = out.alpha[..., 0] == 0
    assert empty.any() and torch.equal(out.rgb[empty], bg.expand(int(empty.sum()), 3))


def test_gaussians_behind_near_plane_are_culled():
    cam = cameras()[0]
    centre = torch.as_tensor(cam.center, dtype=torch.float32)
    forward = torch.as_tensor(cam.viewing_direction, dtype=torch.float32)
    means = torch.stack([centre - 0.5 * forward, centre + 0.005 * forward])
    gs = Gaussians(means, torch.tensor([[1.0, 0, 0, 0]] * 2), torch.full((2, 3), 0.3),
                   torch.full((2,), 0.9), torch.ones(2, 3))
    for backend in ("cpu", "reference"):
        assert render(gs, [cam], W, H, backend=backend).alpha.abs().max() == 0


def test_sh_colors_are_view_dependent():
    gs = random_scene(50, 1)
    sh = torch.zeros(50, 4, 3)
    sh[:, 0] = (gs.colors - 0.5) / 0.28209479177387814
    rgb = render(gs, cameras(), W, H, backend="cpu").rgb
    torch.testing.assert_close(render(Gaussians(gs.means, gs.quats, gs.scales, gs.opacities, sh),
                                      cameras(), W, H, backend="cpu").rgb, rgb, atol=1e-6, rtol=0)
    sh[:, 1:, :] = 0.5
    tilted = render(Gaussians(gs.means, gs.quats, gs.scales, gs.opacities, sh), cameras(), W, H,
                    backend="cpu").rgb
    assert (tilted - rgb).abs().max() > 0.05


def test_wrong_camera_size_names_camera_and_fix(scene):
    with pytest.raises(ValueError, match=r"camera 'front' is 32×24.*resized\(64, 48\)"):
        render(scene, cameras(32, 24), W, H)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU for gsplat")
def test_cuda_matches_cpu(scene):
    # gsplat clamps α at 0.999 (ours 0.99): keep every Gaussian below the clamp.
    gs = Gaussians(scene.means, scene.quats, scene.scales, scene.opacities.clamp(max=0.95),
                   scene.colors)
    cpu_out, g_cpu = loss_and_grads(gs, cameras(), "cpu", torch.float32)
    cuda_out, g_cuda = loss_and_grads(gs.to("cuda"), cameras(), "cuda", torch.float32)
    for a, b in zip(cuda_out, cpu_out):
        torch.testing.assert_close(a.cpu(), b, rtol=0, atol=1e-4)
    assert_grads_close({k: v.cpu() for k, v in g_cuda.items()}, g_cpu)


def test_cameras_handed_to_gsplat_project_where_ours_do(scene):
    """Runs without a GPU. gsplat's pure-torch projection (the definition its CUDA kernels
    are tested against) of the cameras as `render_cuda` passes them lands exactly on ours:
    same quaternion order and normalisation, view matrices, half-pixel shift, 0.3 px
    low-pass and Jacobian clamp beyond the field of view."""
    gsplat_torch = pytest.importorskip("gsplat.cuda._torch_impl")
    gs = scene.to(torch.float64)
    batch = CameraBatch.from_cameras(cameras(), dtype=torch.float64)
    covars, _ = gsplat_torch._quat_scale_to_covar_preci(gs.quats, gs.scales, compute_preci=False)
    radii, means2d, depths, conics, _ = gsplat_torch._fully_fused_projection(
        gs.means, covars, batch.viewmats, gsplat_intrinsics(batch.Ks), W, H,
        eps2d=EPS2D, near_plane=NEAR_PLANE)
    for b in range(len(cameras())):
        xy, conic, z, valid, _ = project(gs.means, gs.quats, gs.scales, batch.viewmats[b],
                                         batch.Ks[b], W, H)
        drawn = (radii[b] > 0).any(-1)
        assert drawn.sum() > 100 and not (drawn & ~valid).any()
        far_off_screen = (xy[:, 0] < -0.3 * W) | (xy[:, 0] > 1.3 * W)
        assert (far_off_screen & valid).any()  # where the Jacobian clamp acts
        torch.testing.assert_close(means2d[b][valid] - 0.5, xy[valid], rtol=1e-12, atol=1e-9)
        torch.testing.assert_close(conics[b][valid], conic[valid], rtol=1e-9, atol=1e-12)
        torch.testing.assert_close(depths[b][valid], z[valid], rtol=1e-12, atol=1e-12)
