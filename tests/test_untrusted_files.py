"""Files of a capture or dataset are data: reading them never runs code, and what is wrong
with them is a one-line DynaError naming the file (exit code 2 from `dyna`).

Each attack file here carries a pickle whose `__reduce__` would create a marker file; the
tests assert the marker never appears.
"""

from __future__ import annotations

import http.client
import io
import os
import pickle
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import cli.view
from dynahuman_tools.errors import DynaError
from dynahuman_tools.safe_pickle import load_npy, restricted_load

sys.path.insert(0, str(Path(__file__).parent))
from capture_fixtures import make_cameras, write_capture

REPO = Path(__file__).resolve().parents[1]


class Payload:
    """Unpickled, it would call `function(*args)`: what an attacker's file asks for."""

    def __init__(self, function, *args):
        self.function, self.args = function, args

    def __reduce__(self):
        return self.function, self.args


def dyna(*args) -> subprocess.CompletedProcess:
    """`dyna ARGS` in a subprocess: the real entry point, with its exit codes."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "cli.main", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=REPO, timeout=120, check=False)


def dyna_in_process(monkeypatch, capsys, *args) -> tuple[int, str]:
    """(exit code, stderr) of `dyna ARGS` run by `cli.main.main` in this process (no second
    torch import): what the entry point prints and returns."""
    from cli.main import main

    monkeypatch.setattr(sys, "argv", ["dyna", *map(str, args)])
    capsys.readouterr()
    try:
        main()
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def save_object_npy(path: Path, obj, protocol: int = 4) -> None:
    """A `.npy` holding a 0-d object array of `obj`, pickled with `protocol`."""
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "|O", "fortran_order": False, "shape": ()})
        pickle.dump(np.array(obj, dtype=object), f, protocol=protocol)


# ---- ZJU-MoCap annots.npy (a pickle by design) -----------------------------------------------

def test_zju_annots_that_would_run_code_is_refused_by_dyna_ingest(tmp_path):
    write_capture(tmp_path / "src", "zju")
    marker = tmp_path / "ran"
    annots = tmp_path / "src" / "annots.npy"
    save_object_npy(annots, {"cams": Payload(Path.touch, marker), "ims": []})
    run = dyna("ingest", tmp_path / "src", tmp_path / "ds", "--format", "zju")
    assert not marker.exists()
    assert run.returncode == 2, run.stderr
    assert f"{annots}: refused to unpickle pathlib.Path.touch" in run.stderr
    assert "Traceback" not in run.stderr and not (tmp_path / "ds").exists()


def test_zju_annots_as_written_by_numpy_still_ingests(tmp_path):
    cap = write_capture(tmp_path / "src", "zju")
    run = dyna("ingest", tmp_path / "src", tmp_path / "ds", "--format", "zju")
    assert run.returncode == 0, run.stderr
    from dynahuman_tools.calib import read_cameras_json

    cams = read_cameras_json(tmp_path / "ds" / "cameras.json")
    assert all(cams[n].allclose(c, atol=1e-9) for n, c in cap.cameras.items())


def test_zju_annots_pickled_by_numpy_1_and_protocol_2_read_the_same(tmp_path):
    """Published annots.npy files predate numpy 2: `numpy.core.*` globals, and pickle protocol
    2 spells bytes as `_codecs.encode(text, "latin1")`."""
    from dynahuman_tools.calib import read_zju, write_zju

    cams = make_cameras(3)
    frames = [[f"{n}/{f:06d}.jpg" for n in cams] for f in range(2)]
    write_zju(cams, tmp_path / "annots.npy", frames)
    annots = np.load(tmp_path / "annots.npy", allow_pickle=True).item()
    sizes = {n: (c.width, c.height) for n, c in cams.items()}
    stream = pickle.dumps(np.array(annots, dtype=object), protocol=2)
    assert b"cnumpy._core.multiarray\n_reconstruct\n" in stream and b"c_codecs\nencode\n" in stream
    old = stream.replace(b"cnumpy._core.multiarray\n", b"cnumpy.core.multiarray\n")
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "|O", "fortran_order": False, "shape": ()})
    (tmp_path / "old.npy").write_bytes(header.getvalue() + old)
    back, back_frames = read_zju(tmp_path / "old.npy", image_sizes=sizes)
    assert back_frames == frames
    for name, cam in cams.items():
        assert back[name].allclose(cam, atol=1e-9)


@pytest.mark.parametrize("payload, refused", [
    (Payload(os.system, "true"), "posix.system"),
    (Payload(eval, "1"), "builtins.eval"),
    (Payload(np.load, "x.npy"), "numpy.load"),
    (Payload(getattr, "text", "upper"), "builtins.getattr"),
], ids=["os.system", "eval", "numpy.load", "getattr"])
def test_restricted_unpickler_refuses_every_other_global(tmp_path, payload, refused):
    path = tmp_path / "data.pkl"
    with pytest.raises(DynaError, match=rf"data\.pkl: refused to unpickle {refused}\b"):
        restricted_load(io.BytesIO(pickle.dumps({"cams": [payload]})), path=path)


def test_restricted_unpickler_rebuilds_data_and_allows_only_latin1_bytes(tmp_path):
    import _codecs

    good = pickle.dumps({"K": np.eye(3), "names": ["a", np.str_("b")], "n": np.float64(2)})
    data = restricted_load(io.BytesIO(good), path=tmp_path / "a.pkl")
    np.testing.assert_array_equal(data["K"], np.eye(3))
    assert data["names"] == ["a", "b"] and data["n"] == 2.0
    evil = pickle.dumps(Payload(_codecs.encode, "x", "rot13"), protocol=2)
    with pytest.raises(DynaError, match="a.pkl: not a readable pickle .*rot13"):
        restricted_load(io.BytesIO(evil), path=tmp_path / "a.pkl")


def test_unreadable_npy_files_are_named(tmp_path):
    save_object_npy(tmp_path / "cut.npy", {"K": np.eye(3)})
    (tmp_path / "cut.npy").write_bytes((tmp_path / "cut.npy").read_bytes()[:-20])
    (tmp_path / "text.npy").write_bytes(b"not numpy")
    with pytest.raises(DynaError, match=r"cut\.npy: not a readable pickle .*Fix: check the file"):
        load_npy(tmp_path / "cut.npy")
    with pytest.raises(DynaError, match=r"text\.npy: not a readable \.npy file"):
        load_npy(tmp_path / "text.npy")


# ---- SMPL-X model paths recorded in a dataset -------------------------------------------------

def _dataset_with_track(root: Path, model_path: str, topology_id: str = "smplx-200-x"):
    """A one-camera dataset whose `track/body.npz` records `model_path` as its SMPL-X file."""
    from dynahuman_tools.camera import look_at
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.track.io import BODY_FILE, TrackResult, write_track_result

    cam = look_at("cam0", np.array([0.0, -4.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]),
                  focal=300.0, width=64, height=64)
    ds = Dataset.create(root, subject="s", fps=30.0, frames=[0, 1], cameras={"cam0": cam},
                        source={"kind": "test"}, up_axis="+z")
    write_track_result(ds.root / BODY_FILE, TrackResult(
        body_model="smplx", body_config="smplx:test", topology_id=topology_id, layout="coco17_feet",
        shape=np.zeros(10), frames=np.array([0, 1]), pose=np.zeros((2, 55, 3)),
        transl=np.zeros((2, 3)), body_model_path=model_path))
    return ds


@pytest.fixture
def evil_model(tmp_path):
    """(folder holding an `SMPLX_NEUTRAL.pkl` that would create a marker file, the marker)."""
    folder, marker = tmp_path / "model", tmp_path / "ran"
    folder.mkdir()
    (folder / "SMPLX_NEUTRAL.pkl").write_bytes(pickle.dumps(Payload(Path.touch, marker)))
    return folder, marker


def test_export_mesh_refuses_a_pickle_model_recorded_in_the_dataset(
        tmp_path, evil_model, monkeypatch, capsys):
    folder, marker = evil_model
    ds = _dataset_with_track(tmp_path / "ds", str(folder / "SMPLX_NEUTRAL.pkl"))
    code, err = dyna_in_process(monkeypatch, capsys, "export-mesh", ds.root, "--out", tmp_path / "meshes")
    assert not marker.exists()
    assert code == 2, err
    assert " ".join(err.split()).startswith(
        f"error: {ds.root / 'track' / 'body.npz'}: the SMPL-X model recorded here")
    assert "may name only an .npz" in err and "--body-model-path" in err
    assert not (tmp_path / "meshes").exists()


@pytest.mark.parametrize("recorded", ["folder", "link"])
def test_a_recorded_pickle_is_refused_behind_a_folder_or_a_link(tmp_path, evil_model, recorded):
    from dynahuman_tools.track import export_meshes

    folder, marker = evil_model
    link = tmp_path / "SMPLX_NEUTRAL.npz"
    link.symlink_to(folder / "SMPLX_NEUTRAL.pkl")
    ds = _dataset_with_track(tmp_path / "ds", str(folder if recorded == "folder" else link))
    with pytest.raises(DynaError, match=r"body\.npz: the SMPL-X model recorded here, .*"
                                        r"SMPLX_NEUTRAL\.pkl, is a '\.pkl' file"):
        export_meshes(ds, tmp_path / "meshes")
    assert not marker.exists()


def _overlay(ds):
    from dynahuman_tools.track.overlay import write_track_overlays

    return write_track_overlays(ds)


def _deform_body(ds):
    from dynahuman_tools.deform.io import read_body_motion
    from dynahuman_tools.deform.stage import load_motion_body

    return load_motion_body(read_body_motion(ds, "track"))


def _texture_body(ds):
    from dynahuman_tools.texture.posed import load_body_sequence

    return load_body_sequence(ds, "track")


@pytest.mark.parametrize("read", [_overlay, _deform_body, _texture_body],
                         ids=["track-overlay", "deform", "texture"])
def test_every_reader_of_a_tracked_body_refuses_a_recorded_pickle(tmp_path, evil_model, read):
    folder, marker = evil_model
    ds = _dataset_with_track(tmp_path / "ds", str(folder / "SMPLX_NEUTRAL.pkl"))
    with pytest.raises(DynaError, match=r"body\.npz: the SMPL-X model recorded here"):
        read(ds)
    assert not marker.exists()


def test_a_recorded_npz_and_a_pickle_given_on_the_command_line_still_export(
        tmp_path, smplx_test_model_dir, monkeypatch, capsys):
    from dynahuman_tools.body import load_body_model

    topology = load_body_model("smplx", smplx_test_model_dir).topology_id
    npz = smplx_test_model_dir / "SMPLX_NEUTRAL.npz"
    ds = _dataset_with_track(tmp_path / "ds", str(npz), topology)
    code, err = dyna_in_process(monkeypatch, capsys, "export-mesh", ds.root, "--out",
                                tmp_path / "from_npz", "--frames", "1")
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "from_npz").iterdir()) == ["000001.ply"]
    with np.load(npz) as data:
        (tmp_path / "SMPLX_NEUTRAL.pkl").write_bytes(pickle.dumps({k: data[k] for k in data.files}))
    ds = _dataset_with_track(tmp_path / "ds_pkl", str(tmp_path / "SMPLX_NEUTRAL.pkl"), topology)
    code, err = dyna_in_process(monkeypatch, capsys, "export-mesh", ds.root, "--out",
                                tmp_path / "from_pkl", "--frames", "1",
                                "--body-model-path", tmp_path / "SMPLX_NEUTRAL.pkl")
    assert code == 0, err
    assert (tmp_path / "from_pkl" / "000001.ply").read_bytes() == \
        (tmp_path / "from_npz" / "000001.ply").read_bytes()


# ---- EasyMocap: R and T come from extri.yml --------------------------------------------------

def _edit_yml(path: Path, key: str, value: np.ndarray) -> None:
    """Rewrite the OpenCV YAML `path` with `key` set to `value` (everything else kept)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    root = fs.root()
    entries = {k: (root.getNode(k), root.getNode(k).isSeq()) for k in root.keys()}
    names = [entries["names"][0].at(i).string() for i in range(entries["names"][0].size())]
    values = {k: node.mat() if node.isMap() else node.real() for k, (node, seq) in entries.items()
              if not seq}
    fs.release()
    out = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    out.startWriteStruct("names", cv2.FileNode_SEQ)
    for n in names:
        out.write("", n)
    out.endWriteStruct()
    for k, v in {**values, key: value}.items():
        out.write(k, v)
    out.release()


@pytest.mark.parametrize("file, key, value, message", [
    ("extri.yml", "Rot_cam1", "scaled", "R is not orthonormal"),
    ("extri.yml", "Rot_cam1", "reflected", "R has determinant -1"),
    ("extri.yml", "T_cam1", np.array([[np.nan], [0.0], [0.0]]), "t has non-finite values"),
    ("extri.yml", "T_cam1", "millimetres", "looks like millimetres"),
    ("intri.yml", "K_cam1", np.array([[-60.0, 0, 32], [0, 60, 24], [0, 0, 1]]), "focal length"),
], ids=["not-rotation", "reflection", "nan-t", "millimetres", "intrinsics"])
def test_easymocap_errors_name_the_file_holding_the_value(tmp_path, file, key, value, message):
    from dynahuman_tools.calib import read_easymocap, write_easymocap

    cams = make_cameras(2)
    write_easymocap(cams, tmp_path / "intri.yml", tmp_path / "extri.yml")
    edits = {"scaled": cams["cam1"].R * 1.1, "reflected": -cams["cam1"].R}
    if isinstance(value, str) and value == "millimetres":
        for name, cam in cams.items():
            _edit_yml(tmp_path / "extri.yml", f"T_{name}", cam.t[:, None] * 1000)
    else:
        _edit_yml(tmp_path / file, key, edits[value] if isinstance(value, str) else value)
    with pytest.raises(DynaError) as err:
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert str(err.value).startswith(f"{tmp_path / file}: camera '") and message in str(err.value)


# ---- dyna view: local Host names only, nothing written into the folder shown ----------------

@pytest.fixture
def viewed_folder(tmp_path, monkeypatch):
    """A render-ggd-like `ply/` folder of 2 frames, a stub viewer bundle, and the viewer
    cache under tmp_path (`$AVATARDYN_CACHE`)."""
    from test_viewer import block_sequence

    from avatardyn_models.viewer import server as viewer_server

    bundle = tmp_path / "viewer.js"
    bundle.write_text("window.viewerReady = true;\n")
    monkeypatch.setattr(viewer_server, "BUNDLE", bundle)
    monkeypatch.setenv("AVATARDYN_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "shown"
    (root / "ply").mkdir(parents=True)
    block_sequence(root / "ply", n_frames=2)
    return root


def _get(port: int, host: str | None) -> int:
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        connection.putrequest("GET", "/data/decoder.dstream", skip_host=True)
        if host is not None:
            connection.putheader("Host", host)
        connection.endheaders()
        return connection.getresponse().status
    finally:
        connection.close()


def test_view_answers_only_local_host_names(viewed_folder):
    from avatardyn_models.viewer import server as viewer_server

    server = viewer_server.make_server(viewer_server.prepare_site(viewed_folder), port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    port = server.server_address[1]
    try:
        local = ["127.0.0.1", f"127.0.0.1:{port}", "localhost", f"LocalHost:{port}", "[::1]",
                 f"[::1]:{port}"]
        foreign = ["evil.example", f"evil.example:{port}", "127.0.0.1.evil.example",
                   "localhost.evil.example:80", f"localhost:{port}@evil.example", "", None]
        assert {h: _get(port, h) for h in local} == {h: 200 for h in local}
        assert {h: _get(port, h) for h in foreign} == {h: 403 for h in foreign}
    finally:
        server.shutdown()
        server.server_close()


def test_view_leaves_the_folder_it_shows_unchanged(viewed_folder, tmp_path):
    app = typer.Typer()
    cli.view.register(app)
    app.command("noop")(lambda: None)  # keep `view` a subcommand, as under `dyna`

    def snapshot() -> dict[str, tuple[bytes, int] | None]:
        """Every entry of the folder: files with their bytes and mtime, folders as None."""
        return {str(p.relative_to(viewed_folder)):
                (p.read_bytes(), p.stat().st_mtime_ns) if p.is_file() else None
                for p in sorted(viewed_folder.rglob("*"))}

    before = snapshot()
    html = tmp_path / "avatar.html"
    result = CliRunner().invoke(app, ["view", str(viewed_folder), "--static-html", str(html)])
    assert result.exit_code == 0, result.output
    assert snapshot() == before and html.stat().st_size > 0
    cached = list((tmp_path / "cache" / "viewer").glob("*/decoder-*.dstream"))
    assert len(cached) == 1
    mtime = cached[0].stat().st_mtime_ns

    from avatardyn_models.viewer import server as viewer_server
    from avatardyn_models.viewer.stream import read_stream

    assert viewer_server.prepare_site(viewed_folder).streams["decoder"] == cached[0]
    assert cached[0].stat().st_mtime_ns == mtime  # reused, not converted again
    (viewed_folder / "ply" / "000001.ply").unlink()  # a changed sequence gets a new stream
    fresh = viewer_server.prepare_site(viewed_folder).streams["decoder"]
    assert fresh != cached[0] and not cached[0].exists() and read_stream(fresh).frames == [0]
    help_text = CliRunner().invoke(app, ["view", "--help"], terminal_width=200).output
    assert "AVATARDYN_CACHE" in help_text and ".cache/avatardyn/viewer" in help_text
