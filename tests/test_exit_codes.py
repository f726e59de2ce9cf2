"""Exit codes of `dyna` (cli/main.py): 0 done, 1 units failed or internal error, 2 bad input,
130 interrupted; and one line instead of a traceback for every error.

Most tests call `cli.main.main()` in this process (what the `dyna` script runs); the Ctrl-C
test runs `python -m cli.main` in a subprocess, since a real SIGINT has to interrupt it.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import typer

import cli.main
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.run import StageReport

REPO = Path(__file__).resolve().parents[1]


def dyna(capsys, *args) -> tuple[int, str, str]:
    """Run `dyna ARGS` as the console script does → (exit code, stdout, stderr)."""
    capsys.readouterr()
    saved = sys.argv
    sys.argv = ["dyna", *map(str, args)]
    try:
        with pytest.raises(SystemExit) as exited:
            cli.main.main()
    finally:
        sys.argv = saved
    out, err = capsys.readouterr()
    code = exited.value.code
    return (0 if code is None else code), out, err


def command_paths() -> list[tuple[str, ...]]:
    """Every command `dyna` registers, sub-commands as (group, name)."""
    group = typer.main.get_command(cli.main.app)
    paths = []
    for name, command in group.commands.items():
        subcommands = getattr(command, "commands", None)
        paths += [(name, sub) for sub in subcommands] if subcommands else [(name,)]
    return paths


def test_help_exits_0_and_lists_the_exit_codes(capsys):
    code, out, _ = dyna(capsys, "--help")
    assert code == 0
    assert "Exit codes" in out and "130 interrupted" in out and "2 bad input" in out
    for path in command_paths():
        code, out, err = dyna(capsys, *path, "--help")
        assert code == 0 and "Usage" in out, (path, err)


MISSING = "missing"
# A bad input per command (every command of COMMAND_MODULES): a path that does not exist,
# or (synth, demo: whose paths are outputs) an unknown preset.
BAD_INPUTS = {
    ("synth",): ["synth", "{tmp}/out", "--preset", "nope"],
    ("ingest",): ["ingest", "{m}", "{tmp}/ds", "--format", "easymocap"],
    ("info",): ["info", "{m}"],
    ("reconstruct",): ["reconstruct", "{m}"],
    ("markers",): ["markers", "{m}"],
    ("track",): ["track", "{m}"],
    ("deform",): ["deform", "{m}"],
    ("export-mesh",): ["export-mesh", "{m}", "--out", "{tmp}/meshes"],
    ("embed-textures",): ["embed-textures", "{m}"],
    ("run",): ["run", "{m}"],
    ("train", "ggd"): ["train", "ggd", "--data", "{m}", "--runs-dir", "{tmp}/runs"],
    ("train", "dtg"): ["train", "dtg", "--data", "{m}", "--out", "{tmp}/dtg"],
    ("sample-dtg",): ["sample-dtg", "{m}", "--identity", "{m}.exr", "--motion", "{m}.npz",
                      "--out", "{tmp}/gen"],
    ("render-ggd",): ["render-ggd", "{m}", "{m}"],
    ("dynamize",): ["dynamize", "--avatar", "{m}", "--motion", "{m}.npz", "--ggd", "{m}",
                    "--dtg", "{m}", "--out", "{tmp}/out"],
    ("eval",): ["eval", "--reference", "{m}", "--method", "ours={m}", "--out", "{tmp}/eval"],
    ("view",): ["view", "{m}"],
    ("demo",): ["demo", "--out", "{tmp}/demo", "--preset", "nope"],
}


def test_every_command_has_a_bad_input_case():
    assert sorted(BAD_INPUTS) == sorted(command_paths())


@pytest.mark.parametrize("path", sorted(BAD_INPUTS), ids=" ".join)
def test_bad_input_exits_2_with_one_error_line(path, tmp_path, capsys):
    args = [a.format(m=tmp_path / MISSING, tmp=tmp_path) for a in BAD_INPUTS[path]]
    code, out, err = dyna(capsys, *args)
    assert code == 2, out + err
    assert "Traceback" not in out + err
    assert err.startswith(("error: ", "Usage: ")) and ("nope" in err or MISSING in err), err
    assert not (tmp_path / MISSING).exists()


def test_usage_errors_exit_2_without_a_traceback(capsys):
    code, _, err = dyna(capsys, "reconstruct")  # the dataset argument is missing
    assert code == 2 and "Missing argument" in err and "Traceback" not in err
    code, _, err = dyna(capsys, "no-such-command")
    assert code == 2 and "No such command" in err


def _failed(unit: str = "000002") -> StageReport:
    return StageReport(done=5, skipped=0, failed={unit: "only 0 view(s) see the person"}, seconds=1.0)


def _markers_result(*args, **kwargs):
    summary = {"markers_accepted": 0.5, "frames": 6, "cameras": {}, "warnings": [],
               "frames_without_markers": {}}
    return SimpleNamespace(report=_failed(), summary=summary, markers3d=Path("markers3d.npz"))


# Command → (the stage function it calls, a stand-in returning a report with one failed
# unit, that unit).
FAILING_STAGES = {
    "reconstruct": ("dynahuman_tools.recon.stage.reconstruct", lambda *a, **k: _failed(), "000002"),
    "markers": ("dynahuman_tools.markers.run_markers", _markers_result, "000002"),
    "track": ("dynahuman_tools.track.track",
              lambda *a, **k: SimpleNamespace(steps={"step1": _failed("step1")}, summary={}), "step1"),
    "deform": ("dynahuman_tools.deform.run_deform",
               lambda *a, **k: SimpleNamespace(report=_failed("000000-000005"), summary={}),
               "000000-000005"),
    "embed-textures": ("dynahuman_tools.texture.stage.run_embed_textures",
                       lambda *a, **k: SimpleNamespace(report=_failed(), frames=[], folder="textures",
                                                       identity=None, preview=[]), "000002"),
    # `dyna run DATASET` stops at its first stage with failed units: reconstruct here.
    "run": ("dynahuman_tools.recon.stage.reconstruct", lambda *a, **k: _failed(), "000002"),
}


@pytest.mark.parametrize("command", sorted(FAILING_STAGES))
def test_a_stage_with_failed_units_exits_1_and_lists_them(command, synth_test_dataset, capsys,
                                                          monkeypatch):
    target, stand_in, unit = FAILING_STAGES[command]
    monkeypatch.setattr(target, stand_in)
    code, out, err = dyna(capsys, command, synth_test_dataset)
    assert code == 1, out + err
    assert f"{unit}: only 0 view(s) see the person" in out


def test_reconstruct_with_a_frame_of_empty_masks_exits_1(synth_test_dataset, tmp_path, capsys):
    root = tmp_path / "ds"
    shutil.copytree(synth_test_dataset, root)
    for mask in root.glob("masks/*/000002.png"):
        cv2.imwrite(str(mask), np.zeros(cv2.imread(str(mask), cv2.IMREAD_UNCHANGED).shape, np.uint8))
    code, out, _ = dyna(capsys, "reconstruct", root, "--frames", "1,2", "--points", "2000")
    assert code == 1, out
    assert "1 failed" in out and "000002" in out and "empty mask" in out
    assert Dataset.open(root).units_done("recon") == {"000001"}


def test_ctrl_c_during_dyna_run_exits_130_with_the_interrupted_line(synth_test_capture, tmp_path):
    root = tmp_path / "ds"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "run", str(synth_test_capture), str(root), "--detector", "gt"],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 120
    while not list(root.glob("recon/*.ply")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "dyna run ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: to the whole process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted; finished units are kept, re-run to resume" in err
    assert "Traceback" not in err
    assert Dataset.open(root).stage("recon")["status"] == "interrupted"


def _raise_runtime_error(*args, **kwargs):
    raise RuntimeError("the voxel grid\nis upside down")


def test_an_internal_error_is_one_line_with_its_traceback_in_a_log(synth_test_dataset, tmp_path,
                                                                    capsys, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv(cli.main.TRACEBACK_ENV, raising=False)
    monkeypatch.setattr("dynahuman_tools.recon.stage.reconstruct", _raise_runtime_error)
    code, out, err = dyna(capsys, "reconstruct", synth_test_dataset)
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out + err
    logs = list((tmp_path / ".cache" / "avatardyn" / "logs").glob("dyna-*.log"))
    assert len(logs) == 1
    assert lines[0] == (f"internal error: RuntimeError: the voxel grid is upside down "
                        f"(details in {logs[0]})")
    text = logs[0].read_text()
    assert f"dyna reconstruct {synth_test_dataset}" in text
    assert "Traceback (most recent call last)" in text and "_raise_runtime_error" in text


def test_dyna_traceback_re_raises_internal_errors(synth_test_dataset, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv(cli.main.TRACEBACK_ENV, "1")
    monkeypatch.setattr("dynahuman_tools.recon.stage.reconstruct", _raise_runtime_error)
    monkeypatch.setattr(sys, "argv", ["dyna", "reconstruct", str(synth_test_dataset)])
    with pytest.raises(RuntimeError, match="upside down"):
        cli.main.main()
    assert not (tmp_path / ".cache").exists()
