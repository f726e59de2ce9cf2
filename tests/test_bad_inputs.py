"""Untrusted files give one clear DynaError, never a traceback, a huge allocation or NaN
outputs: motion .npz files (non-finite values, bad fps, shapes, pickles), damaged .npz
stage files, PLY headers promising more rows than the file holds, non-finite Gaussians."""

from __future__ import annotations

import io
import pickle
import sys
import zipfile
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import cli.main
from avatardyn_models.dtg.conditioning import load_motion
from avatardyn_models.dynamize.pipeline import DynamizeConfig, _render_methods
from avatardyn_models.gaussians import Gaussians, read_ply, write_ply
from dynahuman_tools.camera import look_at
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError, StageError
from dynahuman_tools.io import read_npz
from dynahuman_tools.recon.ply import read_point_cloud
from dynahuman_tools.track.io import TrackResult, read_track_result, write_track_result

FRAMES = 4


def _motion_arrays(joints: int, **changes) -> dict[str, np.ndarray]:
    arrays = {"pose": np.zeros((FRAMES, joints, 3), np.float32),
              "transl": np.zeros((FRAMES, 3), np.float32), "fps": np.array(30.0)}
    arrays.update(changes)
    return {k: v for k, v in arrays.items() if v is not None}


def _nan_pose(joints: int) -> np.ndarray:
    pose = np.zeros((FRAMES, joints, 3), np.float32)
    pose[2, 5, 1] = np.nan
    return pose


# name → (changes to a valid Anny motion, the words the error must contain).
BAD_MOTIONS = {
    "nan_pose": (lambda J: {"pose": _nan_pose(J)}, ["`pose`", "1 non-finite", "frame 2"]),
    "inf_transl": (lambda J: {"transl": np.full((FRAMES, 3), np.inf, np.float32)},
                   ["`transl`", "12 non-finite", "frame 0"]),
    "fps_zero": (lambda J: {"fps": np.array(0.0)}, ["fps is 0.0", "positive"]),
    "fps_nan": (lambda J: {"fps": np.array(np.nan)}, ["fps is nan"]),
    "shape_of_3": (lambda J: {"shape": np.zeros(3, np.float32)}, ["`shape` has 3 values", "takes 6"]),
    "short_transl": (lambda J: {"transl": np.zeros((FRAMES - 2, 3), np.float32)},
                     ["`transl` has shape (2, 3)", f"expected [{FRAMES}, 3]"]),
    "frames_length": (lambda J: {"frames": np.arange(FRAMES + 1)}, ["`frames` has shape (5,)"]),
    "object_pose": (lambda J: {"pose": np.array([{"x": 1}], dtype=object)},
                    ["array 'pose'", "Python objects"]),
    "text_fps": (lambda J: {"fps": np.array("thirty")}, ["`fps`", "expected numbers"]),
    "no_frames": (lambda J: {"pose": np.zeros((0, J, 3), np.float32),
                             "transl": np.zeros((0, 3), np.float32)}, ["F ≥ 1"]),
}


@pytest.mark.parametrize("case", sorted(BAD_MOTIONS))
def test_bad_motions_are_refused_naming_the_file_and_value(case, tmp_path, anny_body):
    changes, words = BAD_MOTIONS[case]
    path = tmp_path / f"{case}.npz"
    np.savez(path, **_motion_arrays(anny_body.num_joints, **changes(anny_body.num_joints)))
    with pytest.raises(DynaError) as err:
        load_motion(path, anny_body)
    message = str(err.value)
    assert str(path) in message and "Fix:" in message
    for word in words:
        assert word in message, message


def test_a_valid_motion_still_loads_and_unknown_object_arrays_are_never_read(tmp_path, anny_body):
    path = tmp_path / "motion.npz"
    extra = np.array([{"anything": 1}], dtype=object)  # not a motion array: never unpickled
    np.savez(path, **_motion_arrays(anny_body.num_joints, shape=np.full(6, 0.5, np.float32)),
             notes=extra)
    motion = load_motion(path, anny_body)
    assert motion.pose.shape == (FRAMES, anny_body.num_joints, 3) and motion.fps == 30.0
    np.testing.assert_array_equal(motion.shape, np.full(6, 0.5, np.float32))


def _zip_with_raw_pickle(path) -> None:
    """An .npz whose `pose` member is a bare pickle stream, not a .npy array."""
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("pose", pickle.dumps({"run": "code"}))
        buf = io.BytesIO()
        np.save(buf, np.zeros((FRAMES, 3), np.float32))
        z.writestr("transl.npy", buf.getvalue())


def test_a_raw_pickle_member_is_refused_without_unpickling(tmp_path, anny_body):
    path = tmp_path / "raw.npz"
    _zip_with_raw_pickle(path)
    with pytest.raises(DynaError, match=r"raw\.npz: member 'pose' is not a \.npy array"):
        load_motion(path, anny_body)


def test_read_npz_names_the_damage(tmp_path):
    np.savez(tmp_path / "ok.npz", a=np.arange(3))
    data = (tmp_path / "ok.npz").read_bytes()
    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "text.npz").write_bytes(b"not an archive at all")
    np.save(tmp_path / "single.npy", np.arange(3))
    np.testing.assert_array_equal(read_npz(tmp_path / "ok.npz", fix="x")["a"], np.arange(3))
    for name, words in [("truncated.npz", "truncated .npz archive: BadZipFile"),
                        ("text.npz", "not an .npz archive"), ("single.npy", "single array"),
                        ("absent.npz", "file not found")]:
        with pytest.raises(StageError, match="Fix: redo it") as err:
            read_npz(tmp_path / name, fix="redo it", error=StageError)
        assert str(tmp_path / name) in str(err.value) and words in str(err.value)


def _tiny_dataset(root) -> Dataset:
    cam = look_at("cam0", [0, -3, 1], [0, 0, 1], [0, 0, 1], focal=40.0, width=16, height=12)
    return Dataset.create(root, subject="s", fps=25, frames=[0, 1], cameras={"cam0": cam}, source={},
                          up_axis="+z")


def test_dyna_deform_on_a_truncated_track_result_says_to_re_run_track(tmp_path, capsys, monkeypatch):
    ds = _tiny_dataset(tmp_path / "ds")
    body = ds.root / "track" / "body.npz"
    write_track_result(body, TrackResult("anny", "anny", "t", "l", np.zeros(6, np.float32),
                                         np.arange(2), np.zeros((2, 104, 3), np.float32),
                                         np.zeros((2, 3), np.float32)))
    assert read_track_result(body).pose.shape == (2, 104, 3)
    body.write_bytes(body.read_bytes()[:-300])
    monkeypatch.setattr(sys, "argv", ["dyna", "deform", str(ds.root)])
    with pytest.raises(SystemExit) as exited:
        cli.main.main()
    err = capsys.readouterr().err
    assert exited.value.code == 2 and "Traceback" not in err
    assert str(body) in err and "BadZipFile" in err and "re-run `dyna track DATASET`" in err


GAUSSIAN_PROPERTIES = (["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
                       + ["opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])


def _ascii_ply(path, count: int, rows: list[str]) -> None:
    header = ("ply\nformat ascii 1.0\n" + f"element vertex {count}\n"
              + "".join(f"property float {p}\n" for p in GAUSSIAN_PROPERTIES) + "end_header\n")
    path.write_text(header + "".join(row + "\n" for row in rows))


def test_a_ply_header_promising_4e9_vertices_is_refused_before_allocating(tmp_path):
    row = " ".join(["0"] * 16 + ["1"])
    path = tmp_path / "huge.ply"
    _ascii_ply(path, 4_000_000_000, [row])
    for reader in (read_ply, read_point_cloud):
        with pytest.raises(DynaError, match="4000000000 'vertex' rows") as err:
            reader(path)
        assert str(path) in str(err.value) and f"{len(row) + 1} follow the header" in str(err.value)
    binary = tmp_path / "huge_binary.ply"
    binary.write_bytes(path.read_bytes().replace(b"format ascii", b"format binary_little_endian"))
    with pytest.raises(DynaError, match="need at least 272000000000 bytes"):
        read_ply(binary)


def test_honest_ascii_and_binary_plys_still_read(tmp_path):
    path = tmp_path / "two.ply"
    _ascii_ply(path, 2, [" ".join(["0"] * 16 + ["1"]), " ".join(["1"] * 17)])
    assert len(read_ply(path)) == 2
    gaussians = _gaussians(7)
    write_ply(gaussians, tmp_path / "seven.ply")
    torch.testing.assert_close(read_ply(tmp_path / "seven.ply").means, gaussians.means)


def _gaussians(n: int, value: float | None = None) -> Gaussians:
    g = torch.Generator().manual_seed(n)
    means = torch.randn(n, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 1.0])
    if value is not None:
        means[:] = value
    return Gaussians(means, torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1),
                     torch.rand(n, 3, generator=g) * 0.01 + 0.01, torch.rand(n, generator=g),
                     torch.rand(n, 3, generator=g))


def test_dynamize_refuses_to_write_non_finite_gaussians(tmp_path):
    cam = look_at("cam0", [0, -3, 1], [0, 0, 1], [0, 0, 1], focal=40.0, width=24, height=24)
    builders = {"static_lbs": lambda k: _gaussians(30), "ours": lambda k: _gaussians(30, float("nan"))}
    config = DynamizeConfig(avatar="", motion="", ggd="", dtg="", out=str(tmp_path), backend="cpu")
    with pytest.raises(DynaError) as err:
        _render_methods({"builders": builders}, SimpleNamespace(frames=[0, 1]), {"cam0": cam},
                        tmp_path, 30.0, config, progress=False)
    message = str(err.value)
    assert "method 'ours', frame 0: 30 of 30 Gaussians have non-finite means" in message
    assert str(tmp_path / "ply" / "ours" / "000000.ply") in message
    assert sorted(p.name for p in (tmp_path / "ply" / "static_lbs").iterdir()) == ["000000.ply", "000001.ply"]
    assert not (tmp_path / "ply" / "ours").exists() and not (tmp_path / "renders" / "ours").exists()


def test_write_ply_refuses_non_finite_gaussians_and_writes_nothing(tmp_path):
    """`render-ggd` and every other writer go through write_ply: NaN never reaches a file."""
    n = 5
    g = Gaussians(means=torch.zeros(n, 3), quats=torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
                  scales=torch.full((n, 3), 0.01), opacities=torch.full((n,), 0.5),
                  colors=torch.full((n, 3), 0.5))
    write_ply(g, tmp_path / "ok.ply")
    g.scales[2, 1] = float("inf")
    with pytest.raises(DynaError, match="1 of 5 Gaussians have non-finite scales"):
        write_ply(g, tmp_path / "bad.ply")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.ply"]
