"""`dyna ingest` on hostile or damaged captures: every failure exits non-zero, names the
file, and leaves what is on disk as it was (issue 16, items 6, 8, 9b, 9c, 9d)."""

from __future__ import annotations

import hashlib
import io
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from PIL import Image
from typer.testing import CliRunner

import cli.info
import cli.ingest
import cli.main
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.dataset.images import write_rgb
from dynahuman_tools.errors import DynaError, IngestError, UnitsFailedError
from dynahuman_tools.ingest import full_masks, ingest, read_image

sys.path.insert(0, str(Path(__file__).parent))
from capture_fixtures import render_capture, write_capture


def _dyna(command: str, register, args: list) -> object:
    app = typer.Typer()
    register(app)
    app.command("noop", hidden=True)(lambda: None)  # keep the command a named subcommand
    return CliRunner().invoke(app, [command, *map(str, args)])


def _main_exit_code(args: list) -> int:
    """The exit code of `dyna ARGS` through the console entry point."""
    saved, sys.argv = sys.argv, ["dyna", *map(str, args)]
    try:
        with pytest.raises(SystemExit) as exited:
            cli.main.main()
    finally:
        sys.argv = saved
    return exited.value.code


def _ingest_cli(*args):
    return _dyna("ingest", cli.ingest.register, list(args))


def _snapshot(folder: Path) -> dict[str, tuple[str, int]]:
    """Relative path → (content hash, mtime) of every file, links followed."""
    return {
        str(p.relative_to(folder)): (hashlib.sha1(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*")) if p.is_file()
    }


def _refused(args: list, src: Path, out: Path, *patterns: str) -> str:
    """Run `dyna ingest args`: it must fail with a DynaError holding `patterns`, write no
    `out` and leave `src` untouched; return the message."""
    before = _snapshot(src)
    result = _ingest_cli(*args)
    assert result.exit_code != 0, result.output
    assert isinstance(result.exception, DynaError), result.output
    message = str(result.exception)
    for p in patterns:
        assert p in message, f"{p!r} not in {message!r}"
    assert "Fix:" in message
    assert not out.exists()
    assert _snapshot(src) == before
    return message


def _jpeg_capture(root: Path, cap=None):
    """An EasyMocap capture whose images are JPEGs (masks stay PNG)."""
    cap = write_capture(root, "easymocap", cap)
    for png in sorted((root / "images").rglob("*.png")):
        write_rgb(png.with_suffix(".jpg"), cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB))
        png.unlink()
    return cap


def _cut_and_end(path: Path) -> None:
    """Keep the first half of a JPEG and end it with an EOI marker: the end check passes,
    and libjpeg decodes the missing half as flat grey with only a warning."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] + b"\xff\xd9")


# ---- 6: damaged JPEG data is an error, not a grey band --------------------------------------


def test_cut_jpeg_ended_with_eoi_fails_its_unit_and_resumes_after_the_fix(tmp_path):
    src, out = tmp_path / "src", tmp_path / "ds"
    _jpeg_capture(src)
    bad = src / "images" / "cam0" / "000001.jpg"
    good = bad.read_bytes()
    _cut_and_end(bad)
    # OpenCV decodes it without a word: the lower half is flat grey.
    grey = cv2.imdecode(np.fromfile(bad, np.uint8), cv2.IMREAD_COLOR)
    assert (grey[-8:] == 128).all()
    result = _ingest_cli(src, out, "--format", "easymocap")
    message = str(result.exception)
    assert isinstance(result.exception, UnitsFailedError), result.output
    assert str(bad) in message and "premature end of data segment" in message
    assert "1 of 6 units failed" in message
    assert _main_exit_code(["ingest", src, tmp_path / "ds2", "--format", "easymocap"]) == 1  # units failed
    ds = Dataset.open(out)
    assert ds.stage("ingest")["status"] == "failed"
    assert not (out / "images" / "cam0" / "000001.jpg").exists()  # no grey image stored
    bad.write_bytes(good)
    assert _ingest_cli(src, out, "--format", "easymocap").exit_code == 0
    assert Dataset.open(out).image_path("cam0", 1).read_bytes() == good


def test_cut_jpeg_mask_is_refused_before_anything_is_written(tmp_path):
    src, out = tmp_path / "src", tmp_path / "ds"
    write_capture(src, "easymocap")
    png = src / "mask" / "cam1" / "000002.png"
    mask = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    png.unlink()
    jpg = png.with_suffix(".jpg")
    cv2.imwrite(str(jpg), mask)
    _cut_and_end(jpg)
    # The grey band would read as person pixels.
    assert (cv2.imdecode(np.fromfile(jpg, np.uint8), cv2.IMREAD_GRAYSCALE)[-4:] == 128).all()
    _refused([src, out, "--format", "easymocap"], src, out, str(jpg), "damaged JPEG data",
             "premature end of data segment")


@pytest.mark.parametrize("options", [{}, {"progressive": True}, {"subsampling": 0}, {"mode": "L"},
                                     {"mode": "CMYK"}, {"exif_orientation": 6}])
def test_strict_jpeg_decoding_gives_opencvs_pixels(tmp_path, options):
    rgb = np.random.default_rng(4).integers(0, 256, (24, 40, 3), dtype=np.uint8)
    options = dict(options)
    image = Image.fromarray(rgb).convert(options.pop("mode", "RGB"))
    if "exif_orientation" in options:
        exif = Image.Exif()
        exif[0x0112] = options.pop("exif_orientation")
        options["exif"] = exif.tobytes()
    path = tmp_path / "a.jpg"
    image.save(path, "JPEG", quality=90, **options)
    expected = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)[:, :, ::-1]
    got = read_image(path)
    assert got.shape == (24, 40, 3)  # the sensor grid: EXIF orientation is not applied
    np.testing.assert_array_equal(got, expected)


# ---- 8: the dataset may be neither inside its capture nor around it --------------------------


def test_dataset_inside_its_capture_is_refused(tmp_path):
    src = tmp_path / "c" / "x"
    write_capture(src, "easymocap")
    out = src / "images" / "ds"
    _refused([src, out, "--format", "easymocap"], src, out, f"the dataset folder {out.resolve()} "
             f"is inside the capture {src.resolve()}", "outside the capture")
    # Through another name for the same folder: paths are compared resolved.
    (tmp_path / "alias").symlink_to(src / "images", target_is_directory=True)
    _refused([src, tmp_path / "alias" / "ds2", "--format", "easymocap"], src, src / "images" / "ds2",
             str((src / "images" / "ds2").resolve()), str(src.resolve()))
    _refused([src, src, "--format", "easymocap"], src, src / "never", "is inside the capture")
    # The capture was left as it was: it still ingests.
    assert _ingest_cli(src, tmp_path / "ds", "--format", "easymocap").exit_code == 0


def test_capture_inside_the_dataset_folder_is_refused_and_kept(tmp_path):
    src, out = tmp_path / "src", tmp_path / "ds"
    write_capture(src, "easymocap")
    assert _ingest_cli(src, out, "--format", "easymocap").exit_code == 0
    inner = out / "raw"
    shutil.move(src, inner)
    before, out_before = _snapshot(inner), _snapshot(out)
    # --overwrite would clear the dataset folder, and the capture with it.
    result = _ingest_cli(inner, out, "--format", "easymocap", "--frames", "0:2", "--overwrite")
    assert result.exit_code != 0 and isinstance(result.exception, IngestError)
    message = str(result.exception)
    assert f"the capture {inner.resolve()} is inside the dataset folder {out.resolve()}" in message
    assert "Fix:" in message
    assert _snapshot(inner) == before and _snapshot(out) == out_before


# ---- 9b: a file is read as what it is, not as what its name says -------------------------------


def test_png_named_jpg_and_jpeg_named_png_are_decoded_by_their_content(tmp_path):
    src = tmp_path / "src"
    cap = write_capture(src, "easymocap")
    as_jpg = src / "images" / "cam0" / "000000.png"
    as_jpg = as_jpg.rename(as_jpg.with_suffix(".jpg"))  # a complete PNG
    as_png = src / "images" / "cam1" / "000001.png"
    jpeg = io.BytesIO()
    Image.fromarray(cap.images["cam1"][1]).save(jpeg, "JPEG", quality=95)
    as_png.write_bytes(jpeg.getvalue())
    ds = ingest(src, tmp_path / "png", format="easymocap", image_format="png", progress=False)
    np.testing.assert_array_equal(ds.read_image("cam0", 0), cap.images["cam0"][0])  # lossless
    assert np.abs(ds.read_image("cam1", 1).astype(int) - cap.images["cam1"][1]).mean() < 3
    # JPEG output: the PNG is re-encoded, not copied under a .jpg name.
    ds = ingest(src, tmp_path / "jpg", format="easymocap", progress=False)
    stored = ds.image_path("cam0", 0).read_bytes()
    assert stored[:3] == b"\xff\xd8\xff" and stored != as_jpg.read_bytes()
    assert ds.image_path("cam1", 1).read_bytes() == jpeg.getvalue()  # a real JPEG is copied
    assert np.abs(ds.read_image("cam0", 0).astype(int) - cap.images["cam0"][0]).mean() < 3


def test_cut_png_named_jpg_is_called_a_truncated_png(tmp_path):
    src, out = tmp_path / "src", tmp_path / "ds"
    write_capture(src, "easymocap")
    png = src / "images" / "cam1" / "000002.png"
    bad = png.with_suffix(".jpg")
    bad.write_bytes(png.read_bytes()[:-30])
    png.unlink()
    _refused([src, out, "--format", "easymocap"], src, out, str(bad), "truncated", "no PNG IEND chunk")


# ---- 9c: a mask that covers the whole image is warned about like an empty one ------------------


def test_full_mask_is_warned_like_an_empty_one(tmp_path):
    cap = render_capture()
    cap.masks["cam1"][1][:] = True
    cap.masks["cam0"][2][:] = False
    write_capture(tmp_path / "src", "easymocap", cap)
    result = _ingest_cli(tmp_path / "src", tmp_path / "ds", "--format", "easymocap")
    assert result.exit_code == 0, result.output
    assert "warning: camera 'cam0': empty mask in frames [2]" in result.output
    assert "warning: camera 'cam1': mask covers the whole image in frames [1]" in result.output
    ds = Dataset.open(tmp_path / "ds")
    assert full_masks(ds) == {"cam1": [1]}
    assert ds.read_mask("cam1", 1).all()


def test_full_computed_mask_is_recorded_too(tmp_path):
    write_capture(tmp_path / "src", "easymocap", masks=False)
    # Every colour is more than 0 away from the key: everything is the person.
    ds = ingest(tmp_path / "src", tmp_path / "ds", format="easymocap", masks="chroma",
                mask_threshold=0.0, chroma_key="255,0,255", progress=False)
    assert full_masks(ds) == {"cam0": [0, 1, 2], "cam1": [0, 1, 2]}


# ---- 9d: symlinks are counted, and those leading outside the capture need --follow-symlinks -----


def test_symlink_outside_the_capture_needs_follow_symlinks(tmp_path):
    src, out = tmp_path / "src", tmp_path / "ds"
    cap = write_capture(src, "easymocap")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    link = src / "images" / "cam1" / "000002.png"
    shutil.move(link, elsewhere / "x.png")
    link.symlink_to(elsewhere / "x.png")
    _refused([src, out, "--format", "easymocap"], src, out, "1 file(s) the capture uses lie outside it",
             f"{link} → {(elsewhere / 'x.png').resolve()}", "--follow-symlinks")
    result = _ingest_cli(src, out, "--format", "easymocap", "--follow-symlinks")
    assert result.exit_code == 0, result.output
    assert "1 file(s) read through symlinks, 1 of them outside" in result.output
    ds = Dataset.open(out)
    assert ds.source["symlinks"] == {"files": 1, "outside": 1}
    assert np.abs(ds.read_image("cam1", 2).astype(int) - cap.images["cam1"][2]).mean() < 3
    shown = _dyna("info", cli.info.register, [out])
    assert shown.exit_code == 0 and "symlinks={'files': 1, 'outside': 1}" in shown.output


def test_symlinked_camera_folder_outside_lists_every_file(tmp_path):
    src, out = tmp_path / "src", tmp_path / "ds"
    write_capture(src, "easymocap")
    moved = tmp_path / "disk2" / "cam0"
    shutil.move(src / "mask" / "cam0", moved)
    (src / "mask" / "cam0").symlink_to(moved, target_is_directory=True)
    msg = _refused([src, out, "--format", "easymocap"], src, out, "3 file(s) the capture uses lie outside it")
    assert all(f"{src / 'mask' / 'cam0' / f'{f:06d}.png'} → {moved.resolve() / f'{f:06d}.png'}" in msg
               for f in range(3))
    # Without masks the linked folder is not read: nothing to refuse, nothing recorded.
    ds = ingest(src, out, format="easymocap", masks="none", progress=False)
    assert "symlinks" not in ds.source


def test_symlink_inside_the_capture_is_counted_not_refused(tmp_path):
    src = tmp_path / "src"
    write_capture(src, "easymocap")
    image = src / "images" / "cam0" / "000001.png"
    (src / "spare").mkdir()
    shutil.move(image, src / "spare" / "a.png")
    image.symlink_to(Path("..") / ".." / "spare" / "a.png")  # relative, inside the capture
    ds = ingest(src, tmp_path / "ds", format="easymocap", progress=False)
    assert ds.source["symlinks"] == {"files": 1, "outside": 0}
    plain = ingest(src, tmp_path / "ds2", format="easymocap", cameras=["cam1"], progress=False)
    assert "symlinks" not in plain.source  # only the files read count
