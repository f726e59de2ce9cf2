"""Shared fixtures: the process-wide Anny body model and a small random SMPL-X file."""

from __future__ import annotations

import numpy as np
import pytest

# The real SMPL-X kinematic tree (55 joints: body, jaw, eyes, two 15-joint hands).
SMPLX_PARENTS = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
]  # fmt: skip


@pytest.fixture(scope="session")
def anny_body():
    """The shared Anny `BodyModel` (built once per test session, ~1.5 s with its cache)."""
    from dynahuman_tools.body import load_body_model

    return load_body_model("anny")


def random_smplx_arrays(num_vertices: int = 200, seed: int = 0) -> dict[str, np.ndarray]:
    """A small random model in the official SMPL-X file layout (10 shape + 10 expression
    directions, real kinematic tree, UVs with seams)."""
    rng = np.random.default_rng(seed)
    num_joints = len(SMPLX_PARENTS)
    weights = rng.random((num_vertices, num_joints)) ** 4
    regressor = rng.random((num_joints, num_vertices)) ** 8
    faces = np.stack([rng.permutation(num_vertices)[:3] for _ in range(2 * num_vertices)])
    num_uv = num_vertices + 40
    kintree = np.stack([np.array(SMPLX_PARENTS), np.arange(num_joints)])
    kintree[0, 0] = 2**32 - 1
    return {
        "v_template": rng.normal(0.0, 0.3, (num_vertices, 3)),
        "shapedirs": rng.normal(0.0, 0.01, (num_vertices, 3, 20)),
        "posedirs": rng.normal(0.0, 0.01, (num_vertices, 3, (num_joints - 1) * 9)),
        "J_regressor": regressor / regressor.sum(1, keepdims=True),
        "weights": weights / weights.sum(1, keepdims=True),
        "kintree_table": kintree.astype(np.uint32),
        "f": faces.astype(np.uint32),
        "vt": rng.random((num_uv, 2)),
        "ft": rng.integers(0, num_uv, faces.shape).astype(np.uint32),
        # our extension for non-official topologies: ids of the 11 face/feet markers
        "marker_vertices": rng.choice(num_vertices, 11, replace=False).astype(np.int64),
    }


@pytest.fixture(scope="session")
def smplx_test_model_dir(tmp_path_factory):
    """A folder holding a random `SMPLX_NEUTRAL.npz` (200 vertices, official key layout)."""
    folder = tmp_path_factory.mktemp("smplx_model")
    np.savez(folder / "SMPLX_NEUTRAL.npz", **random_smplx_arrays())
    return folder


@pytest.fixture(scope="session")
def synth_test_capture(tmp_path_factory):
    """A `dyna synth --preset test` capture (EasyMocap layout + gt/), made once per session.

    Tests must not modify it: copy it first when a test needs to change files.
    """
    from dynahuman_tools.synth import preset, synthesize

    out = tmp_path_factory.mktemp("synth_test") / "capture"
    synthesize(out, preset("test"))
    return out


@pytest.fixture(scope="session")
def synth_test_dataset(synth_test_capture, tmp_path_factory):
    """`synth_test_capture` ingested into a dataset (read-only for tests, like the capture)."""
    from dynahuman_tools.ingest import ingest

    root = tmp_path_factory.mktemp("synth_test_ds") / "dataset"
    ingest(synth_test_capture, root, format="easymocap")
    return root


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """The whole demo at test sizes: two subjects, dyna run, three trainings, dynamize, eval,
    report — run once per session (test_dynamize, test_report); tests must not modify it."""
    import torch

    from avatardyn_models.demo import run_demo

    out = tmp_path_factory.mktemp("demo")
    torch.set_num_threads(2)
    report = run_demo(out, preset="test", detector="gt", workers=1)
    assert not report.failed, report.failed
    return report
