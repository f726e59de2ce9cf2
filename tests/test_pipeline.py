"""`dyna run`: the whole capture-processing chain on a synthetic capture, resumable."""

import json

from typer.testing import CliRunner

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.run.pipeline import PipelineOptions, run_pipeline
from dynahuman_tools.texture.video import TextureVideo


def test_run_produces_a_complete_texture_video_and_resumes(synth_test_capture, tmp_path):
    root = tmp_path / "ds"
    options = PipelineOptions(detector="gt", texture_resolution=64, views=4)
    report = run_pipeline(synth_test_capture, root, options)
    assert report.ok, report.failed
    assert list(report.seconds) == ["ingest", "reconstruct", "markers", "track", "deform", "embed-textures"]
    ds = Dataset.open(root)
    for stage in ("recon", "markers", "track", "deform", "textures"):
        assert ds.stage(stage)["status"] == "done", stage
    index = json.loads((root / "textures" / "index.json").read_text())
    assert index["resolution"] == 64 and index["frames"] == ds.frames
    video = TextureVideo(root / "textures")
    assert len(video) == len(ds.frames)
    window = video.window(0, len(ds.frames))
    assert tuple(window.shape) == (len(ds.frames), 6, 64, 64)
    assert (root / "textures" / "identity.exr").is_file()

    again = run_pipeline(root, None, options)
    assert again.ok and list(again.seconds)[0] == "reconstruct"
    for stage in ("recon", "textures"):
        assert Dataset.open(root).stage(stage)["status"] == "done"


def test_run_refuses_a_capture_without_a_dataset_folder(synth_test_capture):
    import typer

    from cli.run import register

    app = typer.Typer()
    register(app)
    app.command("noop")(lambda: None)
    result = CliRunner().invoke(app, ["run", str(synth_test_capture)])
    assert result.exit_code != 0
    assert "is a capture, not a dataset" in str(result.exception)
