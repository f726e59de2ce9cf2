"""Texture alignment (`texture.align`) and temporal stability (`texture.stability`) on
generated texture videos with a known slide, and the `--align` flag through the CLI."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from dynahuman_tools.texture.align import (
    AlignConfig,
    align_colors,
    apply_flow,
    chart_labels,
    nearest_fill,
)
from dynahuman_tools.texture.stability import DRIFT_WARN_TEXELS, texture_drift

R = 96
FRAMES = 8
FOLD_WAVELENGTH = 12.0  # texels: the shading bands, longer than the flow's smoothing


def two_charts() -> np.ndarray:
    """[R, R] int32: chart 1 on the left, chart 2 on the right, a 6-texel gap between."""
    charts = np.zeros((R, R), np.int32)
    charts[6:90, 6:45] = 1
    charts[6:90, 51:90] = 2
    return charts


def pattern(seed: int = 0) -> np.ndarray:
    """[R, R, 3] float32 cloth pattern in [0.15, 0.85]: blurred colour noise plus stripes,
    detail at every scale from 2 to ~10 texels (a flow is determined in both directions)."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.standard_normal((R, R, 3)).astype(np.float32), (0, 0), 1.2)
    y, x = np.mgrid[0:R, 0:R].astype(np.float32)
    stripes = np.sin(2 * np.pi * (x + 0.6 * y) / 7.0)[..., None]
    base = 0.5 + 0.12 * noise / noise.std() + 0.12 * stripes
    return np.clip(base, 0.15, 0.85).astype(np.float32)


def slide(t: int) -> np.ndarray:
    """[R, R, 2] the known smooth slide (texels) of frame t: chart 1 moves along x by up to
    ±2.4 texels with a gentle gradient over y, chart 2 along y by up to ±1.8."""
    y, x = np.mgrid[0:R, 0:R].astype(np.float32)
    field = np.zeros((R, R, 2), np.float32)
    a = 2.0 * np.sin(0.9 * t)
    field[..., 0] = np.where(x < 48, a * (1.0 + 0.2 * np.sin(2 * np.pi * y / R)), 0.0)
    field[..., 1] = np.where(x >= 48, 1.8 * np.cos(0.7 * t + 0.3), 0.0)
    return field


def shading(t: int) -> np.ndarray:
    """[R, R] fold-like shading on the cloth: bands of `FOLD_WAVELENGTH` texels at fixed
    places whose depth changes from frame to frame, from none to ±15 % (an intensity
    change the alignment must keep)."""
    y, x = np.mgrid[0:R, 0:R].astype(np.float32)
    depth = 0.15 * (0.5 + 0.5 * np.sin(0.9 * t + 1.0))
    return 1.0 + depth * np.sin(2 * np.pi * (y - 0.3 * x) / FOLD_WAVELENGTH)


def lookup(image: np.ndarray, at: np.ndarray) -> np.ndarray:
    """image [R, R, C] sampled at the texel coordinates at [R, R, 2] (bilinear)."""
    out = cv2.remap(image.astype(np.float32), at[..., 0].astype(np.float32), at[..., 1].astype(np.float32),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return out.reshape(image.shape)


def cloth_video(slides: list[np.ndarray], shaded: bool) -> tuple[np.ndarray, np.ndarray]:
    """Frames [T, R, R, 3] of the pattern (× the fold shading, fixed on the cloth) moved by
    `slides` [R, R, 2] each: frame_t(p) = cloth_t(p − slide_t(p)); and the valid mask."""
    base = pattern()
    charts = two_charts()
    valid = charts > 0
    y, x = np.mgrid[0:R, 0:R].astype(np.float32)
    grid = np.stack([x, y], -1)
    frames = []
    for t, field in enumerate(slides):
        cloth = base * (shading(t)[..., None] if shaded else 1.0)
        frames.append(np.where(valid[..., None], lookup(cloth, grid - field), 0.0))
    return np.clip(np.stack(frames), 0, 1).astype(np.float32), valid


def test_alignment_recovers_a_known_slide_and_keeps_the_shading():
    slides = [slide(t) for t in range(FRAMES)]
    colors, valid = cloth_video(slides, shaded=True)
    observed = np.repeat(valid[None], FRAMES, 0)
    charts = two_charts()
    result = align_colors(colors, observed, valid, charts, AlignConfig())
    # The gauge: only the slide relative to the sequence's mean registration is recovered.
    truth = np.stack(slides) - np.mean(slides, axis=0)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    residual = np.linalg.norm(result.flows - truth, axis=-1)[:, inner]
    assert np.median(residual) < 0.15, np.median(residual)  # 0.04 measured
    assert np.percentile(residual, 90) < 0.3  # 0.13 measured
    before = np.linalg.norm(truth, axis=-1)[:, inner]
    assert np.median(before) > 1.0  # the test slides by more than a texel

    # The fold shading stays: in the aligned frames, each frame's deviation from the
    # canonical texture follows the shading change (slope ≈ 1, high correlation).
    aligned = np.stack([apply_flow(colors[t], result.flows[t], valid) for t in range(FRAMES)])
    mean_shift = np.mean(slides, axis=0)
    y, x = np.mgrid[0:R, 0:R].astype(np.float32)
    at_cloth = np.stack([x, y], -1) - mean_shift  # canonical texel → cloth point
    shade = np.stack([lookup(shading(t)[..., None], at_cloth)[..., 0] for t in range(FRAMES)])
    luma, shade = aligned.mean(-1)[:, inner], shade[:, inner]
    measured = np.log(luma / np.median(luma, axis=0))
    expected = np.log(shade / np.median(shade, axis=0))
    slope = float((measured * expected).sum() / (expected**2).sum())
    assert 0.8 < slope < 1.15, slope
    assert np.corrcoef(measured.ravel(), expected.ravel())[0, 1] > 0.85


def test_alignment_leaves_a_still_video_still():
    colors, valid = cloth_video([np.zeros((R, R, 2), np.float32)] * FRAMES, shaded=True)
    observed = np.repeat(valid[None], FRAMES, 0)
    result = align_colors(colors, observed, valid, two_charts())
    size = np.linalg.norm(result.flows, axis=-1)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    # Fold shading (±15 % at 12 texels) pulls the flow by at most ~0.2 texel.
    assert np.median(size[:, valid]) < 0.05 and np.percentile(size[:, inner], 99) < 0.2


def test_alignment_keeps_charts_apart():
    """Opposite slides on the two charts: neither chart's correction leaks into the other."""
    fields = []
    for t in range(FRAMES):
        f = np.zeros((R, R, 2), np.float32)
        f[:, :48, 0] = 1.5 * np.sin(t)
        f[:, 48:, 0] = -1.5 * np.sin(t)
        fields.append(f)
    colors, valid = cloth_video(fields, shaded=False)
    charts = two_charts()
    result = align_colors(colors, np.repeat(valid[None], FRAMES, 0), valid, charts)
    truth = np.stack(fields) - np.mean(fields, axis=0)
    edge = np.zeros((R, R), bool)
    edge[10:86, 40:56] = True  # the texels beside the gap between the charts
    error = np.linalg.norm(result.flows - truth, axis=-1)[:, edge & valid]
    assert np.median(error) < 0.3, np.median(error)


def test_stability_metric_reads_the_known_motion():
    step = 1.0  # texels per frame, along x on both charts
    fields = [np.full((R, R, 2), (step * t, 0.0), np.float32) for t in range(FRAMES)]
    colors, valid = cloth_video(fields, shaded=False)
    observed = np.repeat(valid[None], FRAMES, 0)
    drift = texture_drift(colors, observed, valid, two_charts(), frames=list(range(10, 10 + FRAMES)))
    assert drift.pairs == FRAMES - 1
    assert abs(drift.median - step) < 0.1 * step, drift
    assert drift.worst_frame in range(11, 10 + FRAMES)
    assert drift.warning(aligned=False) is not None and "--align" in drift.warning(aligned=False)


def test_stability_metric_ignores_shading():
    colors, valid = cloth_video([np.zeros((R, R, 2), np.float32)] * FRAMES, shaded=True)
    drift = texture_drift(colors, np.repeat(valid[None], FRAMES, 0), valid, two_charts())
    assert drift.median < 0.08, drift  # 0.048 measured: fold shading read as a little motion
    assert drift.median < DRIFT_WARN_TEXELS and drift.warning(aligned=True) is None


def test_aligning_removes_the_measured_drift():
    slides = [slide(t) for t in range(FRAMES)]
    colors, valid = cloth_video(slides, shaded=True)
    observed = np.repeat(valid[None], FRAMES, 0)
    charts = two_charts()
    before = texture_drift(colors, observed, valid, charts)
    flows = align_colors(colors, observed, valid, charts).flows
    aligned = np.stack([apply_flow(colors[t], flows[t], valid) for t in range(FRAMES)])
    after = texture_drift(aligned, observed, valid, charts)
    assert before.median > 0.8 and after.median < 0.2, (before, after)


def test_nearest_fill_copies_a_nearest_known_texel():
    rng = np.random.default_rng(3)
    known = rng.random((40, 40)) < 0.05
    image = rng.random((40, 40, 2)).astype(np.float32)
    out = nearest_fill(image, known)
    np.testing.assert_array_equal(out[known], image[known])
    ky, kx = np.nonzero(known)
    for i, j in zip(*np.nonzero(~known)):
        dist = np.hypot(ky - i, kx - j)
        source = np.flatnonzero((image[ky, kx] == out[i, j]).all(-1))
        assert source.size and dist[source].min() <= dist.min() + 1.0  # OpenCV's 5×5 distance


def test_chart_labels_follow_shared_uv_corners():
    """Faces 0 and 1 share UV corners (one chart); face 2 has its own (a seam)."""
    face_uv = np.array([[0, 1, 2], [1, 3, 2], [4, 5, 6]])
    tri = np.array([[0, 1, -1], [2, 2, 1]])
    np.testing.assert_array_equal(chart_labels(face_uv, tri), [[1, 1, 0], [2, 2, 1]])


def test_cli_align_round_trip(synth_test_dataset, tmp_path):
    """`--align` writes raw/ and aligned frames with the drift in the summary and `dyna
    info`; `--no-align` embeds again, writes the frames directly and drops raw/."""
    from cli.main import app
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.texture.video import TextureVideo

    root = tmp_path / "ds"
    shutil.copytree(synth_test_dataset, root)
    args = ["embed-textures", str(root), "--resolution", "64", "--views", "4", "--body-source", "gt"]
    runner = CliRunner()
    result = runner.invoke(app, [*args, "--align"])
    assert result.exit_code == 0, result.output
    assert "texel drift" in result.output
    folder = root / "textures"
    frames = Dataset.open(root).frames
    assert sorted(p.name for p in (folder / "raw").glob("*.exr")) == [f"{f:06d}.exr" for f in frames]
    summary = Dataset.open(root).stage("textures")["summary"]
    assert summary["aligned"] is True
    assert summary["texture_drift"]["pairs"] == len(frames) - 1
    assert summary["texture_drift"]["median"] <= summary["texture_drift_raw"]["median"] + 0.02
    assert summary["alignment"]["correction_median_texels"] < 0.5  # the GT body hardly drifts
    assert len(TextureVideo(folder)) == len(frames)
    info = runner.invoke(app, ["info", str(root)], terminal_width=200)
    assert info.exit_code == 0 and "textures: texel drift" in info.output

    result = runner.invoke(app, [*args, "--no-align"])
    assert result.exit_code == 0, result.output
    assert not (folder / "raw").exists()
    summary = Dataset.open(root).stage("textures")["summary"]
    assert summary["aligned"] is False and "texture_drift_raw" not in summary
    assert all((folder / f"{f:06d}.exr").is_file() for f in frames)


@pytest.mark.parametrize("bad, message", [({"alignment": AlignConfig(iterations=0)}, "alignment settings"),
                                          ({"alignment": AlignConfig(smooth_sigma=0.0)}, "alignment settings"),
                                          ({"align": True, "resolution": 32}, "at least 64²")])
def test_bad_alignment_settings_are_a_stage_error(synth_test_dataset, bad, message):
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.errors import StageError
    from dynahuman_tools.texture.stage import EmbedConfig, run_embed_textures

    config = EmbedConfig(**{"resolution": 64, "body_source": "gt", **bad})
    with pytest.raises(StageError, match=message):
        run_embed_textures(Dataset.open(synth_test_dataset), config, progress=False)


def test_alignment_is_on_by_default_only_for_a_tracked_body_at_64_texels_or_more():
    from dynahuman_tools.texture.stage import EmbedConfig

    assert EmbedConfig().aligned("deform") and EmbedConfig().aligned("track")
    assert not EmbedConfig().aligned("gt") and not EmbedConfig(resolution=32).aligned("track")
    assert EmbedConfig(align=True).aligned("gt") and not EmbedConfig(align=False).aligned("deform")


def test_cli_align_sigma_default_is_the_library_default():
    import inspect

    from cli.embed_textures import embed_textures

    assert inspect.signature(embed_textures).parameters["align_sigma"].default == AlignConfig().smooth_sigma
