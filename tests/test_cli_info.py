"""`dyna info`: JSON and table output of a small dataset, and the error for a non-dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import cli.info
from dynahuman_tools.camera import look_at
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DatasetError


def info_app() -> typer.Typer:
    app = typer.Typer()
    cli.info.register(app)
    app.command("noop", hidden=True)(lambda: None)  # keep `info` a named subcommand
    return app


@pytest.fixture
def dataset(tmp_path) -> Dataset:
    cams = {
        "left": look_at("left", [-2, -3, 1], [0, 0, 1], [0, 0, 1], focal=50.0, width=40, height=30),
        "right": look_at(
            "right",
            [2, -3, 1],
            [0, 0, 1],
            [0, 0, 1],
            focal=60.0,
            width=20,
            height=16,
            dist=np.array([0.01, 0, 0, 0]),
        ),
    }
    ds = Dataset.create(
        tmp_path / "ds",
        subject="alice",
        fps=25,
        frames=[10, 11, 12, 14],
        cameras=cams,
        source={"layout": "easymocap", "path": "/cap"},
        up_axis="-y",
    )
    ds.write_image("left", 10, np.zeros((30, 40, 3), np.uint8), ext=".png")
    ds.begin_stage("recon", {"voxel": 0.01}, units_total=4)
    ds.mark_units_done("recon", ["000010", "000011"])
    ds.fail_stage("recon", "1 failed", {"000012": "ValueError: x"})
    (ds.root / "markers").mkdir()
    (ds.root / "markers" / "keypoints2d.npz").write_bytes(b"z" * 100)
    return ds


def test_info_json(dataset):
    result = CliRunner().invoke(info_app(), ["info", str(dataset.root), "--json"])
    assert result.exit_code == 0, result.output
    s = json.loads(result.output)
    assert (s["subject"], s["fps"], s["up_axis"]) == ("alice", 25.0, "-y")
    assert s["frames"] == {"count": 4, "first": 10, "last": 14, "contiguous": False}
    assert s["source"] == {"layout": "easymocap", "path": "/cap"}
    cams = {c["name"]: c for c in s["cameras"]}
    assert (cams["left"]["width"], cams["left"]["height"], cams["left"]["fx"]) == (40, 30, 50.0)
    assert (cams["right"]["cx"], cams["right"]["cy"], cams["right"]["distortion"]) == (
        9.5,
        7.5,
        True,
    )
    stages = {st["name"]: st for st in s["stages"]}
    assert stages["recon"]["status"] == "failed"
    assert (
        stages["recon"]["units_done"],
        stages["recon"]["units_total"],
        stages["recon"]["failed"],
    ) == (2, 4, 1)
    assert stages["markers"]["status"] == "no record" and stages["markers"]["folder"] is True
    assert s["disk_usage"]["markers"] == 100
    assert s["disk_usage"]["images"] == dataset.image_path("left", 10).stat().st_size
    assert s["disk_total"] == sum(s["disk_usage"].values())


def test_info_tables(dataset):
    result = CliRunner().invoke(info_app(), ["info", str(dataset.root)], terminal_width=160)
    assert result.exit_code == 0, result.output
    for text in (
        "alice",
        "4  (10..14 (with gaps))",
        "left",
        "40x30",
        "60.0",
        "recon",
        "failed",
        "2/4",
        "markers",
        "no record",
        "disk usage",
        "layout=easymocap",
    ):
        assert text in result.output, text


def test_info_help_has_an_example():
    result = CliRunner().invoke(info_app(), ["info", "--help"])
    assert result.exit_code == 0 and "dyna info" in result.output


def test_info_on_a_plain_folder_suggests_ingest(tmp_path):
    result = CliRunner().invoke(info_app(), ["info", str(tmp_path)])
    assert isinstance(result.exception, DatasetError)
    assert "no dataset.json" in str(result.exception) and "dyna ingest" in str(result.exception)
