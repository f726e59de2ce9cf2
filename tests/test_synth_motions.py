"""The fast motions and frame-rate presets of `dyna synth` (issue 18), and the body part
groups that `bench/bench_track.py` reports the vertex error in."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from dynahuman_tools.synth import MOTIONS, PRESETS, preset
from dynahuman_tools.synth.motions import BODY_CHANNELS, FAST_MOTIONS, blend_sequence
from dynahuman_tools.synth.presets import FAST_FPS, FAST_SECONDS, at_fps
from dynahuman_tools.track.evaluate import ANNY_PART_BONES, body_part_vertices

DT = 1e-3  # s: channel rates by finite differences at 1 kHz
# Issue 18's capture: arms swinging ±35° at 2.5 Hz, i.e. a peak rate of 2π · 2.5 · 35°.
ISSUE_SWING_RATE = 2 * np.pi * 2.5 * np.radians(35.0)


def _rates(name: str, seconds: float = 2.4) -> dict[str, np.ndarray]:
    """Channel → |d/dt| [T-1] (rad/s) of motion `name` sampled at 1 kHz."""
    t = np.arange(0.0, seconds, DT)
    return {k: np.abs(np.diff(v)) / DT for k, v in MOTIONS[name](t).items()}


def test_arm_swing_is_at_least_as_fast_as_the_capture_that_broke_tracking():
    t = np.arange(0.0, 2.0, DT)
    ch = MOTIONS["arm_swing"](t)
    rates = _rates("arm_swing")
    for side in "lr":
        assert np.abs(ch[f"shoulder_flex_{side}"]).max() >= np.radians(35.0)
        assert rates[f"shoulder_flex_{side}"].max() >= ISSUE_SWING_RATE  # 9.6 rad/s
    # Antiphase: when the left arm is forward the right one is back.
    assert np.corrcoef(ch["shoulder_flex_l"], ch["shoulder_flex_r"])[0, 1] < -0.99
    elbow_bend = ch["elbow_l"].max() - ch["elbow_l"].min()
    assert elbow_bend == pytest.approx(np.radians(50.0), abs=0.01)


@pytest.mark.parametrize("name", FAST_MOTIONS)
def test_fast_motions_are_fast_and_smooth(name):
    rates = _rates(name)
    body_peak = max(rates[k].max() for k in BODY_CHANNELS)
    yaw_peak = np.abs(MOTIONS[name](np.arange(0.0, 2.4, DT))["yaw_rate"]).max()
    assert max(body_peak, yaw_peak) >= ISSUE_SWING_RATE, (name, body_peak, yaw_peak)
    # Smooth: no channel jumps between two samples 1 ms apart (the old `jump` switches its
    # in-air pose on in one step of 1.6 rad).
    assert max(rates[k].max() for k in BODY_CHANNELS) * DT < 0.03
    assert max(_rates("jump")[k].max() for k in BODY_CHANNELS) * DT > 1.0


def test_fast_turn_turns_half_a_turn_per_cycle():
    t = np.arange(0.0, 1.0, DT)
    yaw = np.sum(MOTIONS["fast_turn"](t)["yaw_rate"]) * DT
    assert yaw == pytest.approx(np.pi, rel=1e-3)


def test_fast_motions_are_deterministic():
    config = PRESETS["fast15"]
    a = blend_sequence(config.motions, config.frames, config.fps)
    b = blend_sequence(config.motions, config.frames, config.fps)
    for key in a.channels:
        np.testing.assert_array_equal(a.channels[key], b.channels[key])


def test_fps_presets_play_the_same_seconds_of_the_same_motion():
    fast = {fps: PRESETS[f"fast{fps}"] for fps in FAST_FPS}
    assert set(FAST_FPS) >= {10, 15, 25, 60}
    for fps, config in fast.items():
        assert config.fps == fps and config.frames == round(fps * FAST_SECONDS)
        assert config.motions == FAST_MOTIONS
        assert config.to_dict() == {**fast[30].to_dict(), "fps": fps, "frames": config.frames}
    # Frame k at 15 fps is frame 4k at 60 fps: the same pose at the same time.
    slow = blend_sequence(FAST_MOTIONS, fast[15].frames, 15.0)
    quick = blend_sequence(FAST_MOTIONS, fast[60].frames, 60.0)
    for key in slow.channels:
        np.testing.assert_allclose(slow.channels[key], quick.channels[key][::4], atol=1e-12)


def test_at_fps_keeps_the_duration_and_rejects_bad_rates():
    demo = PRESETS["demo"]
    assert (at_fps(demo, 15).frames, at_fps(demo, 15).fps) == (30, 15.0)
    assert at_fps(preset("test"), 1).frames == 1  # never zero frames
    for bad in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="fps"):
            at_fps(demo, bad)


def _synth_app() -> typer.Typer:
    import cli.synth

    app = typer.Typer()
    cli.synth.register(app)
    app.command("noop")(lambda: None)  # a second command keeps `synth` a subcommand
    return app


def test_cli_fps_keeps_the_preset_duration(tmp_path):
    app = _synth_app()
    help_text = CliRunner().invoke(app, ["synth", "--help"]).output
    assert "fast15" in help_text and "--fps" in help_text
    out = tmp_path / "cap"
    result = CliRunner().invoke(app, ["synth", str(out), "--preset", "test", "--fps", "10",
                                      "--cameras", "2", "--resolution", "64"])
    assert result.exit_code == 0, result.output
    gt = np.load(out / "gt" / "body.npz", allow_pickle=False)
    assert float(gt["fps"]) == 10.0 and len(gt["frames"]) == 2  # test preset: 6 frames at 30 fps
    bad = CliRunner().invoke(app, ["synth", str(tmp_path / "bad"), "--preset", "fast15", "--fps", "0"])
    assert bad.exit_code != 0 and "--fps" in str(bad.exception)


def test_body_parts_partition_the_anny_vertices(anny_body):
    groups = body_part_vertices(anny_body)
    assert set(groups) == set(ANNY_PART_BONES)
    assert all(len(idx) > 0 for idx in groups.values())
    every = np.concatenate(list(groups.values()))
    assert len(every) == anny_body.num_vertices
    np.testing.assert_array_equal(np.sort(every), np.arange(anny_body.num_vertices))
    with torch.no_grad():
        rest = anny_body.rest_vertices(anny_body.default_shape()[None])[0].numpy()
    height = {g: rest[idx, 2].mean() for g, idx in groups.items()}
    side = {g: np.abs(rest[idx, 0]).mean() for g, idx in groups.items()}
    # Anny's rest pose is Z up with the arms down and out: parts sit where they belong.
    assert height["head"] > height["torso"] > height["thighs"] > height["shins"] > height["feet"]
    assert side["hands"] > side["lower_arms"] > side["upper_arms"] > side["torso"]


def test_body_parts_name_a_bone_of_another_model():
    fake = SimpleNamespace(name="other", joint_names=["root", "left_hip"],
                           lbs_weights=torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="left_hip"):
        body_part_vertices(fake)
