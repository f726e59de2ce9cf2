"""Every reader of a dataset or capture file goes through `read_npz`: a damaged file is one
DynaError naming it and the command that rewrites it (a damaged cache is rebuilt); a
`.pkl` body model is taken only from the command line, of every command that reads a
tracked body; bad input leaves no output folder; ingest holds a stage lock."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import cli.main
from dynahuman_tools.camera import look_at
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import read_npz, write_npz
from dynahuman_tools.track.io import BODY_FILE, TrackResult, write_track_result

sys.path.insert(0, str(Path(__file__).parent))
from capture_fixtures import make_cameras, write_capture

REPO = Path(__file__).resolve().parents[1]
FRAMES = [0, 1]


def _dataset(root: Path, capture: Path | None = None) -> Dataset:
    """A one-camera, two-frame dataset whose ingest source is `capture`."""
    cam = look_at("cam0", [0, -3, 1], [0, 0, 1], [0, 0, 1], focal=40.0, width=16, height=12)
    return Dataset.create(root, subject="s", fps=25, frames=FRAMES, cameras={"cam0": cam},
                          source={} if capture is None else {"path": str(capture)}, up_axis="+z")


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _body_arrays(body) -> dict[str, np.ndarray]:
    n = len(FRAMES)
    return {"body_model": np.array(body.name), "topology_id": np.array(body.topology_id),
            "shape": np.zeros(body.shape_dim, np.float32),
            "frames": np.array(FRAMES), "pose": np.zeros((n, body.num_joints, 3), np.float32),
            "transl": np.zeros((n, 3), np.float32)}


def _cloth_arrays(body) -> dict[str, np.ndarray]:
    return {"frames": np.array(FRAMES), "cloth": np.zeros((len(FRAMES), body.num_vertices, 3), np.float32),
            "hair": np.zeros((body.num_vertices, 3), np.float32), "topology_id": np.array(body.topology_id)}


def _write_track(ds: Dataset, body) -> None:
    a = _body_arrays(body)
    write_track_result(ds.root / BODY_FILE, TrackResult(
        "anny", "anny", body.topology_id, "coco17_feet", a["shape"], a["frames"], a["pose"], a["transl"]))


# Each case writes a whole file, returns (the file, a call that reads it, words the fix says).
Case = Callable[[Path, object], tuple[Path, Callable[[], object], str]]


def _deform_gt_body(tmp: Path, body):
    from dynahuman_tools.deform.io import read_body_motion

    ds = _dataset(tmp / "ds", tmp / "capture")
    path = tmp / "capture" / "gt" / "body.npz"
    write_npz(path, **_body_arrays(body))
    return path, lambda: read_body_motion(ds, "gt"), "regenerate the capture with `dyna synth`"


def _deform_chunk(tmp: Path, body):
    from dynahuman_tools.deform.io import chunk_path, read_chunk, write_chunk

    ds = _dataset(tmp / "ds")
    path = chunk_path(ds, "000000-000001")
    zeros = np.zeros(len(FRAMES), np.float32)
    write_chunk(path, np.array(FRAMES), np.zeros((2, 4, 3)), zeros, zeros, zeros, zeros)
    return path, lambda: read_chunk(path), "delete this file and re-run `dyna deform DATASET`"


def _deform_cloth(tmp: Path, body):
    from dynahuman_tools.deform.io import CLOTH_FILE, read_cloth

    path = _dataset(tmp / "ds").root / CLOTH_FILE
    write_npz(path, **_cloth_arrays(body))
    return path, lambda: read_cloth(path), "re-run `dyna deform DATASET`"


def _markers_kp2d(tmp: Path, body):
    from dynahuman_tools.markers.stage import LAYOUT, _gather_keypoints, _kp2d_path

    ds = _dataset(tmp / "ds")
    path = _kp2d_path(ds, 0)
    write_npz(path, frame=np.int32(0), cams=np.array(ds.camera_names), layout=np.array(LAYOUT.name),
              kp=np.zeros((1, LAYOUT.size, 3), np.float32))
    return path, lambda: _gather_keypoints(ds, [0], {}), "delete this file and re-run `dyna markers DATASET`"


def _markers_gt(tmp: Path, body):
    from dynahuman_tools.markers.detect import read_gt_markers
    from dynahuman_tools.markers.layouts import COCO17_FEET

    path = tmp / "capture" / "gt" / "markers3d.npz"
    write_npz(path, frames=np.array(FRAMES), names=np.array(COCO17_FEET.names),
              markers=np.zeros((len(FRAMES), COCO17_FEET.size, 4), np.float32))
    return path, lambda: read_gt_markers(path), "regenerate the capture with `dyna synth`"


def _texture_cloth(tmp: Path, body):
    from dynahuman_tools.texture.posed import CLOTH_FILE, load_body_sequence

    ds = _dataset(tmp / "ds")
    _write_track(ds, body)
    path = ds.root / CLOTH_FILE
    write_npz(path, **_cloth_arrays(body))
    return path, lambda: load_body_sequence(ds, "deform"), "re-run `dyna deform DATASET`"


def _texture_gt(tmp: Path, body):
    from dynahuman_tools.texture.posed import load_body_sequence

    ds = _dataset(tmp / "ds", tmp / "capture")
    gt = tmp / "capture" / "gt"
    write_npz(gt / "body.npz", **_body_arrays(body))
    write_npz(gt / "cloth.npz", **_cloth_arrays(body))
    return gt / "cloth.npz", lambda: load_body_sequence(ds, "gt"), "regenerate the capture with `dyna synth`"


def _mvhumanpp_camera(tmp: Path, body):
    from dynahuman_tools.calib import read_mvhumanpp, write_mvhumanpp

    cams = make_cameras(2)
    write_mvhumanpp(cams, tmp / "capture")
    sizes = {name: (cam.width, cam.height) for name, cam in cams.items()}
    path = tmp / "capture" / "cameras" / "cam1" / "camera.npz"
    return path, lambda: read_mvhumanpp(tmp / "capture", sizes), "MVHumanNet++"


def _smplx_model(tmp: Path, body):
    from conftest import random_smplx_arrays

    from dynahuman_tools.body.smplx_backend import read_model_file

    path = tmp / "SMPLX_NEUTRAL.npz"
    np.savez(path, **random_smplx_arrays(num_vertices=20))
    return path, lambda: read_model_file(path), "https://smpl-x.is.tue.mpg.de"


DAMAGED: dict[str, Case] = {
    "deform-gt-body": _deform_gt_body, "deform-chunk": _deform_chunk, "deform-cloth": _deform_cloth,
    "markers-kp2d": _markers_kp2d, "markers-gt": _markers_gt, "texture-cloth": _texture_cloth,
    "texture-gt": _texture_gt, "mvhumanpp-camera": _mvhumanpp_camera, "smplx-model": _smplx_model,
}


@pytest.mark.parametrize("case", sorted(DAMAGED))
def test_a_truncated_file_is_named_with_the_command_that_rewrites_it(case, tmp_path, anny_body):
    path, read, fix = DAMAGED[case](tmp_path, anny_body)
    read()  # whole, the file reads
    _truncate(path)
    with pytest.raises(DynaError) as err:
        read()
    message = " ".join(str(err.value).split())
    assert message.startswith(f"{path}: damaged or truncated .npz archive"), message
    assert fix in message.split(" Fix: ", 1)[1], message


def test_a_truncated_texel_map_cache_is_rebuilt_and_rewritten(tmp_path, monkeypatch):
    from test_texel_map import square_mesh

    from dynahuman_tools.body.texel_map import TexelMap

    monkeypatch.setenv("AVATARDYN_CACHE", str(tmp_path))
    monkeypatch.setattr(TexelMap, "_memory", {})
    _, faces, uv, face_uv = square_mesh()
    body = type("Body", (), {"faces": faces, "uv": uv, "face_uv": face_uv, "topology_id": "sq"})
    first = TexelMap.for_body(body, 8)
    path = tmp_path / "texelmap" / "sq_8.npz"
    _truncate(path)
    monkeypatch.setattr(TexelMap, "_memory", {})
    rebuilt = TexelMap.for_body(body, 8)
    assert rebuilt is not first and rebuilt.inside.sum() == 64
    np.testing.assert_array_equal(TexelMap.load(path).tri_id, first.tri_id)  # whole again


def _flip_last_member_byte(path: Path) -> None:
    """Change one data byte of the last array: same size, readable zip directory, bad CRC."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        info = z.infolist()[-1]
    data = bytearray(path.read_bytes())
    name_and_extra = int.from_bytes(data[info.header_offset + 26: info.header_offset + 28], "little") \
        + int.from_bytes(data[info.header_offset + 28: info.header_offset + 30], "little")
    data[info.header_offset + 30 + name_and_extra + info.file_size - 1] ^= 0xFF
    path.write_bytes(bytes(data))


def test_a_damaged_hair_cache_is_fitted_again_not_fatal(tmp_path):
    from dynahuman_tools.deform.stage import _cached_hair
    from dynahuman_tools.run.outputs import damage

    path = tmp_path / "deform" / "hair.npz"
    hair = np.arange(12, dtype=np.float32).reshape(4, 3)
    write_npz(path, hair=hair, frame=np.int64(0), key=np.array("k1"))
    np.testing.assert_array_equal(_cached_hair(path, "k1", 4), hair)
    assert _cached_hair(path, "k2", 4) is None and _cached_hair(path, "k1", 5) is None  # stale
    _flip_last_member_byte(path)
    assert damage([path], None, tmp_path) is None  # passes the cheap check of finished units
    with pytest.raises(DynaError, match="Bad CRC-32"):
        read_npz(path, fix="")
    assert _cached_hair(path, "k1", 4) is None
    _truncate(path)
    assert _cached_hair(path, "k1", 4) is None


# ---- a .pkl body model only from the command line, on every command that reads a body ------------

def _dyna(monkeypatch, capsys, *args) -> tuple[int, str]:
    """(exit code, stderr) of `dyna ARGS` run in this process by the real entry point."""
    monkeypatch.setattr(sys, "argv", ["dyna", *map(str, args)])
    capsys.readouterr()
    try:
        cli.main.main()
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


@pytest.fixture
def pickle_tracked_dataset(tmp_path):
    """(a small ingested dataset whose track/body.npz records an SMPL-X `.pkl`, that file)."""
    from conftest import random_smplx_arrays

    from dynahuman_tools.body import load_body_model
    from dynahuman_tools.ingest import ingest

    write_capture(tmp_path / "capture", "easymocap")
    ds = ingest(tmp_path / "capture", tmp_path / "ds", format="easymocap", progress=False)
    model = tmp_path / "model" / "SMPLX_NEUTRAL.pkl"
    model.parent.mkdir()
    model.write_bytes(pickle.dumps(random_smplx_arrays()))
    topology = load_body_model("smplx", model).topology_id
    n = len(ds.frames)
    write_track_result(ds.root / BODY_FILE, TrackResult(
        body_model="smplx", body_config="smplx:test", topology_id=topology, layout="coco17_feet",
        shape=np.zeros(10), frames=np.array(ds.frames), pose=np.zeros((n, 55, 3)),
        transl=np.tile([0.0, 0.0, 1.0], (n, 1)), body_model_path=str(model)))
    return ds, model


def test_a_recorded_pickle_model_is_refused_and_the_same_file_from_the_flag_is_used(
        pickle_tracked_dataset, monkeypatch, capsys):
    from avatardyn_models.dynamize.identity import load_identity
    from avatardyn_models.ggd.data import GGDSource

    ds, model = pickle_tracked_dataset
    embed = ["embed-textures", ds.root, "--resolution", "16", "--views", "1"]
    code, err = _dyna(monkeypatch, capsys, *embed)
    assert code == 2, err
    message = " ".join(err.split())
    assert message.startswith(f"error: {ds.root / BODY_FILE}: the SMPL-X model recorded here, {model}")
    assert f"Fix: pass --body-model-path with the SMPL-X model the body was tracked with " \
           f"(--body-model-path {model})" in message
    assert not (ds.root / "textures").exists()
    code, err = _dyna(monkeypatch, capsys, *embed, "--body-model-path", model)
    assert code == 0, err
    assert sorted(p.name for p in (ds.root / "textures").glob("*.exr")) == \
        ["000000.exr", "000001.exr", "000002.exr", "identity.exr"]
    # train ggd and dynamize read the body through these two, with the flag's file
    with pytest.raises(DynaError, match="the SMPL-X model recorded here"):
        GGDSource.open(ds.root)
    assert GGDSource.open(ds.root, body_model_path=model).body.name == "smplx"
    with pytest.raises(DynaError, match="the SMPL-X model recorded here"):
        load_identity(ds.root)
    assert load_identity(ds.root, model).texture.shape == (6, 16, 16)


def _options(*path: str) -> set[str]:
    import typer

    command = typer.main.get_command(cli.main.app)
    for name in path:
        command = command.commands[name]
    return {opt for param in command.params for opt in getattr(param, "opts", [])}


@pytest.mark.parametrize("command", ["track", "deform", "export-mesh", "embed-textures", "run",
                                     "train ggd", "render-ggd", "dynamize"])
def test_every_command_that_reads_a_tracked_body_takes_the_flag_the_error_suggests(command):
    assert "--body-model-path" in _options(*command.split())


# ---- bad input leaves no output folder ----------------------------------------------------------

BAD_INPUT_COMMANDS = {
    "train dtg": ["train", "dtg", "--data", "{missing}", "--out", "{out}"],
    "train ggd": ["train", "ggd", "--data", "{missing}", "--runs-dir", "{out}"],
    "sample-dtg": ["sample-dtg", "{missing}", "--identity", "{missing}/identity.exr", "--motion", "walk",
                   "--out", "{out}"],
    "render-ggd": ["render-ggd", "{missing}", "{missing}", "--out", "{out}"],
    "dynamize": ["dynamize", "--avatar", "{missing}", "--motion", "walk", "--ggd", "{missing}",
                 "--dtg", "{missing}", "--out", "{out}"],
    "dynamize --reference": ["dynamize", "--avatar", "{missing}", "--motion", "walk", "--ggd", "{missing}",
                             "--dtg", "{missing}", "--reference", "{missing}/reference", "--out", "{out}"],
    "eval": ["eval", "--reference", "{missing}", "--method", "ours={missing}", "--out", "{out}"],
}


@pytest.mark.parametrize("command", sorted(BAD_INPUT_COMMANDS))
def test_bad_input_exits_2_before_the_output_folder_is_made(command, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out" / "run"
    args = [a.format(missing=tmp_path / "missing", out=out) for a in BAD_INPUT_COMMANDS[command]]
    code, err = _dyna(monkeypatch, capsys, *args)
    assert code == 2, err
    named = "missing/reference" if "--reference" in command else "missing"
    assert err.startswith(f"error: {tmp_path / named}"), err
    assert not (tmp_path / "out").exists()


# ---- one ingest per dataset folder --------------------------------------------------------------

HOLD_INGEST = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from dynahuman_tools.run import stage_lock

    with stage_lock(Path(sys.argv[1]), "ingest"):
        print("locked", flush=True)
        time.sleep(60)
""")


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
            and p.parent.name != ".locks"}


@pytest.mark.parametrize("existing", [True, False], ids=["over-a-dataset", "new-folder"])
def test_a_second_ingest_into_a_locked_dataset_is_refused_and_writes_nothing(
        existing, tmp_path, monkeypatch, capsys):
    from dynahuman_tools.ingest import ingest

    write_capture(tmp_path / "capture", "easymocap")
    root = tmp_path / "ds"
    if existing:
        ingest(tmp_path / "capture", root, format="easymocap", progress=False)
    before = _snapshot(root) if existing else {}
    entries = {p.name for p in root.iterdir()} if existing else set()
    holder = subprocess.Popen([sys.executable, "-c", HOLD_INGEST, str(root)], cwd=REPO, text=True,
                              env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == "locked", holder.stderr.read()
        # --overwrite with other frames: unlocked, it would clear the dataset and start again
        code, err = _dyna(monkeypatch, capsys, "ingest", tmp_path / "capture", root, "--format",
                          "easymocap", "--frames", "0:2", "--overwrite")
    finally:
        holder.kill()
        holder.wait()
    assert code == 2, err
    message = " ".join(err.split())
    assert message.startswith(f"error: {root / '.locks' / 'ingest.lock'}: stage 'ingest' is already "
                              f"running in another process (pid {holder.pid} on host"), message
    assert "pass --wait" in message
    assert _snapshot(root) == before
    assert {p.name for p in root.iterdir()} == entries | {".locks"}  # the holder's lock, no more


def test_ingest_checks_the_folder_before_its_lock_creates_it(tmp_path, monkeypatch, capsys):
    write_capture(tmp_path / "capture", "easymocap")
    code, err = _dyna(monkeypatch, capsys, "ingest", tmp_path / "capture", tmp_path / "ds", "--format",
                      "easymocap", "--fps", "-5")
    assert code == 2 and "fps = -5.0 must be > 0" in err, err
    assert not (tmp_path / "ds").exists()
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("mine")
    code, err = _dyna(monkeypatch, capsys, "ingest", tmp_path / "capture", tmp_path / "notes", "--format",
                      "easymocap")
    assert code == 2 and "the folder is not empty (todo.txt" in err, err
    assert sorted(p.name for p in (tmp_path / "notes").iterdir()) == ["todo.txt"]


# ---- dyna run passes --follow-symlinks to ingest ------------------------------------------------

def test_dyna_run_follows_symlinks_only_when_told(tmp_path, monkeypatch, capsys):
    import shutil

    import dynahuman_tools.run.pipeline as pipeline

    capture, root = tmp_path / "capture", tmp_path / "ds"
    write_capture(capture, "easymocap")
    link = capture / "images" / "cam1" / "000002.png"
    (tmp_path / "elsewhere").mkdir()
    shutil.move(link, tmp_path / "elsewhere" / "x.png")
    link.symlink_to(tmp_path / "elsewhere" / "x.png")
    monkeypatch.setattr(pipeline, "_stage_calls", lambda options, executor: {})  # ingest only
    code, err = _dyna(monkeypatch, capsys, "run", capture, root)
    assert code == 2 and "lie outside it" in err and "--follow-symlinks" in err, err
    assert not root.exists()
    code, err = _dyna(monkeypatch, capsys, "run", capture, root, "--follow-symlinks")
    assert code == 0, err
    assert Dataset.open(root).source["symlinks"] == {"files": 1, "outside": 1}
