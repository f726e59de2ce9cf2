"""SMPL-X backend on a small random model file in the official layout."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from conftest import random_smplx_arrays

from dynahuman_tools.body.lbs import axis_angle_to_matrix
from dynahuman_tools.body.markers import COCO17_FEET, SMPLX_VERTEX_MARKERS
from dynahuman_tools.body.registry import load_body_model
from dynahuman_tools.body.smplx_backend import SmplxBodyModel, read_obj_uv
from dynahuman_tools.errors import DynaError

smplx_lbs = pytest.importorskip("smplx.lbs")

MARKER_VERTICES = {name: 7 * i for i, name in enumerate(SMPLX_VERTEX_MARKERS)}


@pytest.fixture(scope="module")
def body(smplx_test_model_dir):
    return SmplxBodyModel(smplx_test_model_dir, marker_vertices=MARKER_VERTICES)


def _random_inputs(body, batch=3, seed=1):
    generator = torch.Generator().manual_seed(seed)
    pose = 0.4 * torch.randn(batch, body.num_joints, 3, generator=generator)
    shape = torch.randn(batch, body.shape_dim, generator=generator)
    expression = torch.randn(batch, body.num_expression, generator=generator)
    transl = torch.randn(batch, 3, generator=generator)
    return pose, shape, expression, transl


def _reference(smplx_test_model_dir, pose, shape, expression, transl):
    with np.load(smplx_test_model_dir / "SMPLX_NEUTRAL.npz") as data:
        model = {k: torch.as_tensor(data[k].astype(np.float32)) for k in data.files}
    parents = model["kintree_table"][0].long()
    parents[0] = -1
    posedirs = model["posedirs"].reshape(-1, model["posedirs"].shape[-1]).T
    vertices, joints = smplx_lbs.lbs(
        torch.cat([shape, expression], 1),
        pose.reshape(pose.shape[0], -1),
        model["v_template"],
        model["shapedirs"],
        posedirs,
        model["J_regressor"],
        parents,
        model["weights"],
    )
    return vertices + transl[:, None], joints + transl[:, None]


def test_forward_matches_smplx_lbs(body, smplx_test_model_dir):
    pose, shape, expression, transl = _random_inputs(body)
    out = body(pose, shape, transl, expression=expression)
    vertices, joints = _reference(smplx_test_model_dir, pose, shape, expression, transl)
    assert out.vertices.shape == (3, 200, 3) and out.transforms.shape == (3, 55, 4, 4)
    torch.testing.assert_close(out.vertices, vertices, atol=1e-5, rtol=0)
    torch.testing.assert_close(out.joints, joints, atol=1e-5, rtol=0)


def test_transforms_map_rest_joints_and_root_follows_transl(body):
    pose, shape, _, transl = _random_inputs(body, seed=2)
    out = body(pose, shape, transl)
    rest_joints = body.rest_joints(shape)
    homogeneous = torch.cat([rest_joints, torch.ones_like(rest_joints[..., :1])], -1)
    mapped = (out.transforms @ homogeneous[..., None])[..., :3, 0]
    torch.testing.assert_close(mapped, out.joints, atol=1e-5, rtol=0)
    torch.testing.assert_close(out.joints[:, 0], rest_joints[:, 0] + transl)


def test_displacement_adds_in_rest_pose(body):
    shape = torch.randn(1, body.shape_dim)
    displacement = 0.01 * torch.randn(1, body.num_vertices, 3)
    zero_pose = torch.zeros(1, body.num_joints, 3)
    out = body(zero_pose, shape, torch.zeros(1, 3), displacement)
    torch.testing.assert_close(out.vertices, body.rest_vertices(shape) + displacement)


def test_skin_points_poses_corrected_rest_vertices(body):
    pose, shape, _, transl = _random_inputs(body, seed=3)
    out = body(pose, shape, transl)
    rest = body.rest_vertices(shape) + body.pose_correctives(axis_angle_to_matrix(pose))
    skinned = body.skin_points(rest, body.lbs_weights, out.transforms)
    torch.testing.assert_close(skinned, out.vertices, atol=1e-5, rtol=0)


def test_markers_mix_joint_rows_and_vertices(body):
    pose, shape, _, transl = _random_inputs(body, seed=4)
    out = body(pose, shape, transl)
    regressor = body.marker_regressor("coco17_feet")
    assert regressor.shape == (23, 200)
    torch.testing.assert_close(regressor.sum(1), torch.ones(23))
    markers = body.markers("coco17_feet", out)
    heel = COCO17_FEET.index("left_heel")
    torch.testing.assert_close(markers[:, heel], out.vertices[:, MARKER_VERTICES["left_heel"]])
    # At rest a joint marker is exactly its joint.
    rest = body(torch.zeros(1, 55, 3), shape[:1], torch.zeros(1, 3))
    knee = COCO17_FEET.index("left_knee")
    rest_markers = body.markers("coco17_feet", rest)
    torch.testing.assert_close(rest_markers[0, knee], rest.joints[0, body.joint_index("left_knee")])


def test_unofficial_topology_without_marker_ids_says_so(tmp_path):
    arrays = random_smplx_arrays()
    del arrays["marker_vertices"]
    np.savez(tmp_path / "SMPLX_NEUTRAL.npz", **arrays)
    body = load_body_model("smplx", tmp_path)
    assert body is load_body_model("smplx", str(tmp_path))
    with pytest.raises(DynaError, match="SMPLX_NEUTRAL.npz.*200 vertices.*marker_vertices"):
        body.marker_regressor("coco17_feet")


def test_marker_vertex_ids_come_from_the_model_file(smplx_test_model_dir):
    body = load_body_model("smplx", smplx_test_model_dir)
    ids = random_smplx_arrays()["marker_vertices"]
    regressor = body.marker_regressor("coco17_feet")
    names = body.marker_layouts()["coco17_feet"]
    for name, vid in zip(SMPLX_VERTEX_MARKERS, ids):
        row = regressor[names.index(name)]
        assert int(row.argmax()) == int(vid) and float(row.sum()) == pytest.approx(1.0)


def test_a_pose_lowers_arms(body):
    # T-pose arms point along +X (left) and -X (right); the A-pose turns them 45° down (-Y).
    pose = body.a_pose()
    rotations = axis_angle_to_matrix(pose)
    left = rotations[body.joint_index("left_shoulder")] @ torch.tensor([1.0, 0.0, 0.0])
    right = rotations[body.joint_index("right_shoulder")] @ torch.tensor([-1.0, 0.0, 0.0])
    half = float(np.sqrt(0.5))
    torch.testing.assert_close(left, torch.tensor([half, -half, 0.0]))
    torch.testing.assert_close(right, torch.tensor([-half, -half, 0.0]))
    assert torch.count_nonzero(pose) == 2


def test_topology_and_uv(body):
    assert body.faces.shape == (400, 3) and body.face_uv.shape == (400, 3)
    assert body.uv.shape == (240, 2) and body.faces.dtype == torch.long
    assert body.topology_id.startswith("smplx-200-") and len(body.topology_id) == 18
    assert body.up_axis == "y" and body.parents[0] == -1 and body.parents[16] == 13


def test_pickle_from_user_path_loads_same_model(smplx_test_model_dir, tmp_path, body):
    from scipy import sparse

    with np.load(smplx_test_model_dir / "SMPLX_NEUTRAL.npz") as data:
        arrays = {k: data[k] for k in data.files}
    arrays["J_regressor"] = sparse.csc_matrix(arrays["J_regressor"])
    (tmp_path / "SMPLX_NEUTRAL.pkl").write_bytes(pickle.dumps(arrays))
    from_pickle = SmplxBodyModel(tmp_path, marker_vertices=MARKER_VERTICES)
    pose, shape, _, transl = _random_inputs(body, seed=5)
    torch.testing.assert_close(
        from_pickle(pose, shape, transl).vertices, body(pose, shape, transl).vertices
    )


def test_uv_from_obj_beside_model(smplx_test_model_dir, tmp_path):
    with np.load(smplx_test_model_dir / "SMPLX_NEUTRAL.npz") as data:
        arrays = {k: data[k] for k in data.files if k not in ("vt", "ft")}
        vt, ft, f = data["vt"], data["ft"], data["f"]
    np.savez(tmp_path / "SMPLX_NEUTRAL.npz", **arrays)
    with pytest.raises(DynaError, match="smplx_uv.obj"):
        SmplxBodyModel(tmp_path)
    lines = [f"vt {u:.6f} {v:.6f}" for u, v in vt]
    lines += [
        f"f {a + 1}/{ta + 1} {b + 1}/{tb + 1} {c + 1}/{tc + 1}"
        for (a, b, c), (ta, tb, tc) in zip(f, ft)
    ]
    (tmp_path / "smplx_uv.obj").write_text("\n".join(lines) + "\n")
    uv, face_uv = read_obj_uv(tmp_path / "smplx_uv.obj")
    np.testing.assert_array_equal(face_uv, ft)
    np.testing.assert_allclose(uv, vt, atol=1e-6)
    body = SmplxBodyModel(tmp_path)
    np.testing.assert_allclose(body.uv.numpy(), vt, atol=1e-6)


def test_missing_model_names_where_to_get_it(tmp_path):
    with pytest.raises(DynaError, match="smpl-x.is.tue.mpg.de.*--body anny"):
        load_body_model("smplx", tmp_path / "nowhere")
    with pytest.raises(DynaError, match="smpl-x.is.tue.mpg.de"):
        load_body_model("smplx", None)


def test_lbs_gradients_match_finite_differences():
    from dynahuman_tools.body.lbs import rigid_transforms, skin

    generator = torch.Generator().manual_seed(6)
    parents = torch.tensor([-1, 0, 1, 1, 3])
    rest_joints = torch.randn(1, 5, 3, generator=generator, dtype=torch.float64)
    points = torch.randn(1, 7, 3, generator=generator, dtype=torch.float64)
    weights = torch.rand(7, 5, generator=generator, dtype=torch.float64)
    weights = weights / weights.sum(1, keepdim=True)
    reference = axis_angle_to_matrix(torch.randn(1, 5, 3, generator=generator, dtype=torch.float64))

    def posed(pose, root):
        joints, transforms = rigid_transforms(
            axis_angle_to_matrix(pose), rest_joints, parents, root, reference
        )
        return joints, skin(points, weights, transforms)

    pose = torch.randn(2, 5, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    root = torch.randn(2, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(posed, (pose, root), fast_mode=True)
    assert torch.autograd.gradcheck(
        posed, (torch.zeros_like(pose).requires_grad_(), root), fast_mode=True
    )
