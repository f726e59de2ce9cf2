"""`dyna ingest`: every layout to the same dataset, options, resumability, bad inputs."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import cli.ingest
from dynahuman_tools.calib import read_cameras_json
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError, IngestError
from dynahuman_tools.ingest import empty_masks, ingest
from dynahuman_tools.ingest.ingest import CameraJob, IngestWork, MaskSpec

sys.path.insert(0, str(Path(__file__).parent))
from capture_fixtures import LAYOUTS, ingest_format, render_capture, write_capture

REPO = Path(__file__).resolve().parents[1]


def _calib_arg(layout: str, root: Path) -> Path | None:
    return root / "cameras.json" if layout.startswith("folders") else None


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _snapshot(folder: Path) -> dict[str, tuple[str, int]]:
    """Relative path → (content hash, mtime): detects any change, even a rewrite with the same bytes."""
    return {
        str(p.relative_to(folder)): (hashlib.sha1(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The easymocap capture ingested to PNG: what every other layout must reproduce."""
    root = tmp_path_factory.mktemp("ref")
    cap = write_capture(root / "src", "easymocap")
    ds = ingest(root / "src", root / "ds", format="easymocap", image_format="png", progress=False)
    return cap, ds


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_layout_ingests_to_the_same_dataset(tmp_path, reference, layout):
    cap, ref = reference
    src = tmp_path / "src"
    write_capture(src, layout)
    ds = ingest(src, tmp_path / "ds", format=ingest_format(layout), calib=_calib_arg(layout, src),
                image_format="png", progress=False)
    assert ds.frames == ref.frames == [0, 1, 2]
    assert ds.camera_names == ref.camera_names and ds.up_axis == ref.up_axis == "+z"
    for name, cam in ref.cameras.items():
        assert ds.cameras[name].allclose(cam, atol=1e-9)
        assert cam.allclose(cap.cameras[name], atol=1e-9)
    mine = {k: v for k, v in _files(tmp_path / "ds").items() if k.startswith(("images", "masks"))}
    theirs = {k: v for k, v in _files(ref.root).items() if k.startswith(("images", "masks"))}
    assert len(mine) == 12 and mine == theirs  # byte-identical PNGs
    for cam in cap.cameras:
        for f in cap.frames:
            np.testing.assert_array_equal(ds.read_image(cam, f), cap.images[cam][f])
            np.testing.assert_array_equal(ds.read_mask(cam, f), cap.masks[cam][f])
    assert ds.source["format"] == ingest_format(layout) and ds.source["masks"] == {"method": "copy"}


def test_mp4_video_capture_is_close_and_chunked(tmp_path):
    cap = write_capture(tmp_path / "src", "folders-video", video_codec="libx264",
                        video_options={"crf": "12", "g": "2", "bf": "1"})
    ds = ingest(tmp_path / "src", tmp_path / "ds", format="folders", calib=tmp_path / "src" / "cameras.json",
                video_chunk=2, progress=False)
    assert sorted(ds.units_done("ingest")) == [
        "cam0/000000-000001", "cam0/000002-000002", "cam1/000000-000001", "cam1/000002-000002"]
    assert ds.fps == 30.0
    for cam in cap.cameras:
        for f in cap.frames:  # h264 4:2:0 + JPEG: close, not equal
            diff = ds.read_image(cam, f).astype(float) - cap.images[cam][f]
            assert np.sqrt(np.mean(diff**2)) < 12
            np.testing.assert_array_equal(ds.read_mask(cam, f), cap.masks[cam][f])


def test_rerun_is_idempotent_and_resumes(tmp_path):
    write_capture(tmp_path / "src", "easymocap")
    args = {"format": "easymocap", "progress": False}
    ingest(tmp_path / "src", tmp_path / "ds", **args)
    before = _snapshot(tmp_path / "ds")
    ingest(tmp_path / "src", tmp_path / "ds", **args)
    after = _snapshot(tmp_path / "ds")
    outputs = [k for k in before if k.startswith(("images", "masks"))]
    assert len(outputs) == 12 and all(before[k] == after[k] for k in outputs)  # nothing rewritten
    # A unit finished on disk but not recorded (a crash before the manifest flush) is
    # recomputed, to the same bytes.
    lost = tmp_path / "ds" / "images" / "cam1" / "000002.jpg"
    original = lost.read_bytes()
    lost.unlink()
    manifest = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    manifest["stages"]["ingest"]["units_done"].remove("cam1/000002")
    (tmp_path / "ds" / "dataset.json").write_text(json.dumps(manifest))
    ds = ingest(tmp_path / "src", tmp_path / "ds", **args)
    assert lost.read_bytes() == original
    assert len(ds.units_done("ingest")) == 6 and ds.stage("ingest")["status"] == "done"


def test_frames_cameras_resize_and_subject(tmp_path):
    cap = write_capture(tmp_path / "src", "easymocap", render_capture(n_cameras=3, frames=range(6)))
    ds = ingest(tmp_path / "src", tmp_path / "ds", format="easymocap", frames="1:6:2",
                cameras=["cam2", "cam0"], resize=32, subject="s1", image_format="png", progress=False)
    assert ds.frames == [1, 3, 5] and ds.camera_names == ["cam0", "cam2"] and ds.subject == "s1"
    for name in ds.camera_names:
        want = cap.cameras[name].resized(32, 24)
        assert ds.cameras[name].allclose(want, atol=1e-12)
        assert ds.read_image(name, 3).shape == (24, 32, 3)
        small = cv2.resize(cap.images[name][3], (32, 24), interpolation=cv2.INTER_AREA)
        np.testing.assert_array_equal(ds.read_image(name, 3), small)
    assert ds.source["resize"] == 32 and ds.source["frames"] == "1:6:2"


def test_undistort_zeroes_distortion_and_remaps_masks(tmp_path):
    dist = np.array([-0.15, 0.03, 0.001, -0.002, 0.0])
    cap = write_capture(tmp_path / "src", "easymocap", render_capture(dist=dist))
    ds = ingest(tmp_path / "src", tmp_path / "ds", format="easymocap", undistort=True,
                image_format="png", progress=False)
    for name, cam in cap.cameras.items():
        assert not ds.cameras[name].has_distortion
        assert ds.cameras[name].allclose(cam.undistorted(), atol=1e-12)
        want = cam.undistort_image(cap.images[name][1])
        np.testing.assert_array_equal(ds.read_image(name, 1), want)
        want_mask = cam.undistort_image(cap.masks[name][1].astype(np.uint8), cv2.INTER_NEAREST) > 0
        np.testing.assert_array_equal(ds.read_mask(name, 1), want_mask)
        stored = cv2.imread(str(ds.mask_path(name, 1)), cv2.IMREAD_UNCHANGED)
        assert set(np.unique(stored)) <= {0, 255}


def test_background_and_chroma_masks(tmp_path):
    cap = render_capture()
    # The renderer's background is the frame without the person: it is the clean plate.
    plates = tmp_path / "plates"
    for cam in cap.cameras:
        plate = cap.images[cam][0].copy()
        plate[cap.masks[cam][0]] = cap.images[cam][2][cap.masks[cam][0]]
        cv2.imwrite(str(plates.mkdir(exist_ok=True) or plates / f"{cam}.png"), plate[:, :, ::-1])
    write_capture(tmp_path / "src", "easymocap", cap, masks=False)
    ds = ingest(tmp_path / "src", tmp_path / "bg", format="easymocap", masks="background",
                background_dir=plates, progress=False)
    for cam in cap.cameras:
        got, truth = ds.read_mask(cam, 1), cap.masks[cam][1]
        assert (got & truth).sum() / (got | truth).sum() > 0.9
    assert ds.source["masks"]["method"] == "background"

    green = render_capture()
    for cam in green.cameras:
        for f in green.frames:
            green.images[cam][f][~green.masks[cam][f]] = (20, 210, 30)
    write_capture(tmp_path / "green", "easymocap", green, masks=False)
    ds = ingest(tmp_path / "green", tmp_path / "chroma", format="easymocap", masks="chroma",
                chroma_key="0,255,0", progress=False)
    for cam in green.cameras:
        got, truth = ds.read_mask(cam, 2), green.masks[cam][2]
        assert (got & truth).sum() / (got | truth).sum() > 0.9
    assert ds.source["masks"] == {"method": "chroma", "key_rgb": [0, 255, 0]}


def test_computed_masks_all_empty_fail_after_writing(tmp_path):
    cap = render_capture()
    for cam in cap.cameras:
        for f in cap.frames:
            cap.images[cam][f][~cap.masks[cam][f]] = (20, 210, 30)
    write_capture(tmp_path / "src", "easymocap", cap, masks=False)
    with pytest.raises(IngestError) as e:  # no colour is 3.0 away from the key: nothing is person
        ingest(tmp_path / "src", tmp_path / "ds", format="easymocap", masks="chroma",
               mask_threshold=3.0, progress=False)
    assert "every mask of camera(s) cam0, cam1 is empty" in str(e.value)
    assert "--mask-threshold" in str(e.value) and "--overwrite" in str(e.value)
    ds = Dataset.open(tmp_path / "ds")
    assert ds.source["masks"] == {"method": "chroma", "key_rgb": [0, 255, 0], "threshold": 3.0}
    assert empty_masks(ds) == {"cam0": [0, 1, 2], "cam1": [0, 1, 2]}


def test_single_empty_mask_is_recorded_not_fatal(tmp_path):
    cap = render_capture()
    cap.masks["cam1"][1][:] = False
    write_capture(tmp_path / "src", "easymocap", cap)
    ds = ingest(tmp_path / "src", tmp_path / "ds", format="easymocap", progress=False)
    assert empty_masks(ds) == {"cam1": [1]}
    assert not ds.read_mask("cam1", 1).any()


def test_worker_pool_gives_the_same_files(tmp_path):
    write_capture(tmp_path / "src", "folders-video")
    common = {"format": "folders", "calib": tmp_path / "src" / "cameras.json",
              "image_format": "png", "video_chunk": 2, "progress": False}
    ingest(tmp_path / "src", tmp_path / "one", **common)
    ingest(tmp_path / "src", tmp_path / "two", workers=2, **common)
    a, b = _files(tmp_path / "one"), _files(tmp_path / "two")
    assert {k: v for k, v in a.items() if k.startswith("images")} == \
        {k: v for k, v in b.items() if k.startswith("images")}


def test_unit_function_pickles_small(tmp_path):
    import pickle

    # The unit function travels with every unit sent to a worker: its size must not grow
    # with the number of frames (it must not carry the capture's file lists).
    cams = render_capture().cameras
    ds = Dataset.create(tmp_path / "ds", subject="s", fps=30, frames=list(range(20000)), cameras=cams,
                        source={}, up_axis="+z")
    jobs = {n: CameraJob(c, c, False, None) for n, c in cams.items()}
    work = IngestWork(ds, (str(tmp_path), "easymocap", None), jobs, MaskSpec("copy"), ".jpg", 95)
    assert len(pickle.dumps(work)) < 4000


# ---- bad inputs: exit code, message (file + fix), nothing written ------------------------


def _cli(args: list[str]):
    app = typer.Typer()
    cli.ingest.register(app)
    app.command("noop")(lambda: None)  # keep `ingest` a subcommand, as under `dyna`
    return CliRunner().invoke(app, ["ingest", *map(str, args)])


def _expect_failure(tmp_path, args, *patterns, out="ds"):
    src_before = _snapshot(tmp_path / "src")
    out_dir = tmp_path / out
    out_before = _snapshot(out_dir) if out_dir.exists() else None
    result = _cli(args)
    assert result.exit_code != 0
    error = result.exception
    assert isinstance(error, DynaError), result.output
    message = str(error)
    for p in patterns:
        assert p in message, f"{p!r} not in {message!r}"
    assert "Fix:" in message
    assert _snapshot(tmp_path / "src") == src_before
    if out_before is None:
        assert not out_dir.exists()
    else:
        assert _snapshot(out_dir) == out_before
    return message


def test_cli_ingests_and_help_has_an_example(tmp_path):
    write_capture(tmp_path / "src", "easymocap")
    result = _cli([tmp_path / "src", tmp_path / "ds", "--format", "easymocap", "--frames", "0:2",
                   "--resize", "32x24", "--image-format", "png"])
    assert result.exit_code == 0, result.output
    assert "2 cameras × 2 frames" in result.output
    ds = Dataset.open(tmp_path / "ds")
    assert ds.frames == [0, 1] and ds.cameras["cam0"].width == 32
    help_text = _cli(["--help"]).output
    assert "Example:" in help_text and "dyna ingest" in help_text


def test_camera_missing_from_images_or_calibration(tmp_path):
    write_capture(tmp_path / "src", "easymocap", render_capture(n_cameras=3))
    images = tmp_path / "src" / "images"
    (images / "cam2").rename(tmp_path / "away")
    msg = _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "easymocap"],
                          "intri.yml", "in the calibration but without images: cam2")
    assert "--cameras" in msg
    (tmp_path / "away").rename(images / "cam2")
    (images / "cam9").mkdir()
    cv2.imwrite(str(images / "cam9" / "000000.png"), np.zeros((48, 64, 3), np.uint8))
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "easymocap"],
                    "with images but not in the calibration: cam9")


def test_image_size_differs_from_calibration(tmp_path):
    write_capture(tmp_path / "src", "actorshq")
    bad = tmp_path / "src" / "rgbs" / "cam1" / "cam1_rgb000002.png"
    cv2.imwrite(str(bad), np.zeros((24, 32, 3), np.uint8))
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "actorshq"],
                    "calibration.csv", "camera 'cam1'", str(bad), "is 32x24", "calibration says 64x48",
                    "--resize")


def _write_bad_calibration(path: Path, edit) -> None:
    cams = render_capture().cameras
    data = {n: c.to_dict() for n, c in cams.items()}
    edit(data["cam1"])
    path.write_text(json.dumps(data).replace("NaN", "NaN"))


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda d: d["K"][0].__setitem__(0, float("nan")), "K has non-finite values"),
        (lambda d: d.__setitem__("R", (np.array(d["R"]) * 1.1).tolist()), "R is not orthonormal"),
    ],
)
def test_nan_or_non_rotation_in_calibration(tmp_path, edit, expected):
    write_capture(tmp_path / "src", "folders")
    _write_bad_calibration(tmp_path / "src" / "cameras.json", edit)
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "folders", "--calib",
                               tmp_path / "src" / "cameras.json"], "cameras.json", "cam1", expected)


def test_millimetre_translations_in_a_meters_format(tmp_path):
    write_capture(tmp_path / "src", "mvhumanpp")
    for npz in (tmp_path / "src" / "cameras").glob("*/camera.npz"):
        with np.load(npz) as d:
            arrays = dict(d)
        arrays["extrinsic"][:, 3] *= 1000
        np.savez(npz, **arrays)
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "mvhumanpp"],
                    "cameras", "millimetres", "divide the translations by 1000")


def test_missing_and_extra_frames_are_listed_per_camera(tmp_path):
    write_capture(tmp_path / "src", "easymocap", render_capture(n_cameras=3, frames=range(5)))
    images = tmp_path / "src" / "images"
    for f in (1, 2, 4):
        (images / "cam1" / f"{f:06d}.png").unlink()
    (images / "cam0" / "000003.png").rename(images / "cam0" / "000009.png")
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "easymocap"],
                    "camera 'cam1' is missing frames 1-2, 4", "camera 'cam0' is missing frames 3",
                    "camera 'cam0' has extra frames 9", "--allow-missing")
    ds = ingest(tmp_path / "src", tmp_path / "ok", format="easymocap", allow_missing=True, progress=False)
    assert ds.frames == [0]


def test_truncated_image(tmp_path):
    write_capture(tmp_path / "src", "zju")
    img = tmp_path / "src" / "cam0" / "000001.png"
    img.write_bytes(img.read_bytes()[:200])
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "zju"],
                    str(img), "truncated", "re-export or re-copy")


def test_corrupt_image(tmp_path):
    write_capture(tmp_path / "src", "colmap")
    img = tmp_path / "src" / "images" / "cam1" / "000000.png"
    img.write_bytes(b"\x00garbage" * 50)
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "colmap"],
                    str(img), "cannot read the image header")


def test_damage_inside_a_file_fails_its_unit_and_resumes_after_the_fix(tmp_path):
    write_capture(tmp_path / "src", "folders")
    img = tmp_path / "src" / "cam1" / "000001.png"
    good = img.read_bytes()
    # Header and end marker intact (the checks before writing pass), pixel data destroyed:
    # only decoding finds it, so the unit fails and the others are kept.
    start = good.index(b"IDAT") + 8
    img.write_bytes(good[:start] + b"\x55" * (len(good) - start - 16) + good[-16:])
    args = {"format": "folders", "calib": tmp_path / "src" / "cameras.json", "progress": False}
    with pytest.raises(IngestError) as e:
        ingest(tmp_path / "src", tmp_path / "ds", **args)
    assert str(img) in str(e.value) and "run the same command again" in str(e.value)
    ds = Dataset.open(tmp_path / "ds")
    assert len(ds.units_done("ingest")) == 5 and ds.stage("ingest")["status"] == "failed"
    img.write_bytes(good)
    ds = ingest(tmp_path / "src", tmp_path / "ds", **args)
    assert ds.stage("ingest")["status"] == "done" and len(ds.units_done("ingest")) == 6


def test_every_mask_of_a_camera_empty(tmp_path):
    cap = render_capture()
    for f in cap.frames:
        cap.masks["cam0"][f][:] = False
    write_capture(tmp_path / "src", "easymocap", cap)
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "easymocap"],
                    "every mask of camera(s) cam0 is empty", str(tmp_path / "src"))


def test_missing_masks_for_copy(tmp_path):
    write_capture(tmp_path / "src", "easymocap")
    (tmp_path / "src" / "mask" / "cam1" / "000002.png").unlink()
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "easymocap",
                               "--masks", "copy"], "masks are missing", "camera 'cam1' frames 2",
                    "--masks none")


def test_unknown_format(tmp_path):
    write_capture(tmp_path / "src", "easymocap")
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "blender"],
                    "unknown capture format 'blender'", "easymocap, zju, colmap, actorshq, mvhumanpp, folders")


def test_output_folder_holding_a_different_dataset(tmp_path):
    write_capture(tmp_path / "src", "easymocap")
    ingest(tmp_path / "src", tmp_path / "ds", format="easymocap", frames="0:2", progress=False)
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "easymocap"],
                    str(tmp_path / "ds"), "different dataset", "--overwrite")
    result = _cli([tmp_path / "src", tmp_path / "ds", "--format", "easymocap", "--overwrite"])
    assert result.exit_code == 0 and Dataset.open(tmp_path / "ds").frames == [0, 1, 2]


def test_folders_layout_with_a_colmap_model_inside_src(tmp_path):
    from dynahuman_tools.calib import write_colmap

    cap = write_capture(tmp_path / "src", "folders")
    write_colmap(cap.cameras, tmp_path / "src" / "sparse" / "0", image_name="{camera}/000000.png")
    ds = ingest(tmp_path / "src", tmp_path / "ds", format="folders", calib=tmp_path / "src" / "sparse" / "0",
                progress=False)
    assert ds.camera_names == ["cam0", "cam1"]
    assert all(ds.cameras[n].allclose(c, atol=1e-9) for n, c in cap.cameras.items())


def test_folders_layout_needs_a_calibration(tmp_path):
    write_capture(tmp_path / "src", "folders")
    _expect_failure(tmp_path, [tmp_path / "src", tmp_path / "ds", "--format", "folders"],
                    "needs a calibration file", "--calib")


def test_dyna_ingest_subprocess_reports_errors_in_one_line(tmp_path):
    write_capture(tmp_path / "src", "easymocap")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    run = lambda *a: subprocess.run([sys.executable, "-m", "cli.main", "ingest", *map(str, a)],
                                    capture_output=True, text=True, env=env, cwd=REPO, timeout=120, check=False)
    bad = run(tmp_path / "src", tmp_path / "ds", "--format", "nope")
    assert bad.returncode == 2 and "unknown capture format 'nope'" in bad.stderr and "Fix:" in bad.stderr
    assert not (tmp_path / "ds").exists()
    ok = run(tmp_path / "src", tmp_path / "ds", "--format", "easymocap")
    assert ok.returncode == 0, ok.stderr
    assert read_cameras_json(tmp_path / "ds" / "cameras.json")["cam0"].width == 64


def test_jpeg_sources_are_copied_not_reencoded(synth_test_capture, synth_test_dataset):
    from dynahuman_tools.dataset import Dataset

    ds = Dataset.open(synth_test_dataset)
    cam, frame = ds.camera_names[0], ds.frames[0]
    source = synth_test_capture / "images" / cam / f"{frame:06d}.jpg"
    assert ds.image_path(cam, frame).read_bytes() == source.read_bytes()
