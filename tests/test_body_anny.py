"""Anny backend: our LBS against `anny.Anny`'s own forward, and the geometry conventions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from dynahuman_tools.body import COCO17_FEET, load_body_model
from dynahuman_tools.body.lbs import axis_angle_to_matrix


def _random_inputs(body, batch=3, seed=0, pose_scale=0.5):
    generator = torch.Generator().manual_seed(seed)
    pose = pose_scale * torch.randn(batch, body.num_joints, 3, generator=generator)
    shape = torch.rand(batch, body.shape_dim, generator=generator)
    transl = torch.randn(batch, 3, generator=generator)
    return pose, shape, transl


def _anny_forward(body, pose, shape, transl):
    with torch.no_grad():
        return body.anny(body.anny_pose_parameters(pose, transl), shape)


def test_forward_matches_anny(anny_body):
    pose, shape, transl = _random_inputs(anny_body)
    out = anny_body(pose, shape, transl)
    reference = _anny_forward(anny_body, pose, shape, transl)
    assert out.vertices.shape == (3, 13718, 3) and out.vertices.dtype == torch.float32
    torch.testing.assert_close(out.vertices, reference["vertices"], atol=1e-5, rtol=0)
    torch.testing.assert_close(out.joints, reference["bone_poses"][..., :3, 3], atol=1e-5, rtol=0)
    transforms = reference["bone_poses"] @ torch.linalg.inv(reference["rest_bone_poses"])
    torch.testing.assert_close(out.transforms, transforms, atol=1e-5, rtol=0)


def test_shared_shape_broadcasts_over_the_batch(anny_body):
    pose, shape, transl = _random_inputs(anny_body, seed=1)
    shared = anny_body(pose, shape[:1], transl)
    expanded = anny_body(pose, shape[:1].expand(3, -1), transl)
    torch.testing.assert_close(shared.vertices, expanded.vertices)


def test_transl_is_the_posed_root_whatever_the_shape(anny_body):
    pose, shape, transl = _random_inputs(anny_body, seed=2)
    for phenotypes in (shape, 1.0 - shape):
        out = anny_body(pose, phenotypes, transl)
        torch.testing.assert_close(out.joints[:, 0], transl)
        assert anny_body.joint_names[0] == "root"


def test_skin_points_reproduce_vertices(anny_body):
    pose, shape, transl = _random_inputs(anny_body, seed=3)
    out = anny_body(pose, shape, transl)
    skinned = anny_body.skin_points(
        anny_body.rest_vertices(shape), anny_body.lbs_weights, out.transforms
    )
    torch.testing.assert_close(skinned, out.vertices, atol=1e-5, rtol=0)
    torch.testing.assert_close(anny_body.lbs_weights.sum(1), torch.ones(anny_body.num_vertices))


def test_displacement_is_added_in_rest_space(anny_body):
    pose, shape, transl = _random_inputs(anny_body, seed=4, batch=2)
    displacement = 0.02 * torch.randn(2, anny_body.num_vertices, 3)
    plain = anny_body(pose, shape, transl)
    displaced = anny_body(pose, shape, transl, displacement)
    torch.testing.assert_close(displaced.transforms, plain.transforms)
    rest = anny_body.rest_vertices(shape) + displacement
    expected = anny_body.skin_points(rest, anny_body.lbs_weights, plain.transforms)
    torch.testing.assert_close(displaced.vertices, expected, atol=1e-5, rtol=0)
    # Identity transforms leave the displaced rest mesh in place: vertices + d.
    identity = torch.eye(4).expand(2, anny_body.num_joints, 4, 4)
    unposed = anny_body.skin_points(rest, anny_body.lbs_weights, identity)
    torch.testing.assert_close(unposed, anny_body.rest_vertices(shape) + displacement)
    # A vertex bound to one bone carries its offset rigidly.
    rigid = anny_body.lbs_weights.max(1).values > 1.0 - 1e-6
    assert rigid.sum() > 1000
    offsets = (displaced.vertices - plain.vertices)[:, rigid].norm(dim=-1)
    torch.testing.assert_close(offsets, displacement[:, rigid].norm(dim=-1), atol=1e-5, rtol=0)


def test_markers_match_anny_coco_regressor(anny_body):
    import anny

    pose, shape, transl = _random_inputs(anny_body, seed=5)
    out = anny_body(pose, shape, transl)
    regressor = anny.KeypointsRegressor.coco(anny_body.anny)
    expected = regressor({"vertices": out.vertices})
    assert anny_body.marker_layouts()["coco17_feet"] == COCO17_FEET == regressor.labels
    torch.testing.assert_close(anny_body.markers("coco17_feet", out), expected)
    weights = anny_body.marker_regressor("coco17_feet")
    assert weights.shape == (23, anny_body.num_vertices)
    torch.testing.assert_close(weights.sum(1), torch.ones(23), atol=1e-3, rtol=0)
    with pytest.raises(KeyError, match="coco17_feet"):
        anny_body.marker_regressor("h36m")


def _arm(body, out, side):
    shoulder = out.joints[0, body.joint_index(f"upperarm01.{side}")]
    wrist = out.joints[0, body.joint_index(f"wrist.{side}")]
    return shoulder, wrist


def test_a_pose_arms_are_lowered_and_rotations_act_in_world_axes(anny_body):
    shape = anny_body.default_shape()[None]
    pose = anny_body.a_pose()[None].clone()
    a_pose = anny_body(pose, shape, torch.zeros(1, 3))
    for side, outward in (("L", 1.0), ("R", -1.0)):
        shoulder, wrist = _arm(anny_body, a_pose, side)
        arm = wrist - shoulder
        below = math.degrees(math.atan2(-arm[2], math.hypot(arm[0], arm[1])))
        assert 30.0 < below < 60.0 and arm[0] * outward > 0.2
        # Local rotations turn the subtree about the bone head in world axes (local-ref):
        # the rotation taking the arm onto the horizontal outward axis gives a T-pose arm.
        target = torch.tensor([outward, 0.0, 0.0])
        direction = arm / arm.norm()
        axis = torch.linalg.cross(direction, target)
        angle = torch.atan2(axis.norm(), direction @ target)
        pose[0, anny_body.joint_index(f"upperarm01.{side}")] = axis / axis.norm() * angle
    t_pose = anny_body(pose, shape, torch.zeros(1, 3))
    for side, outward in (("L", 1.0), ("R", -1.0)):
        shoulder, wrist = _arm(anny_body, t_pose, side)
        torch.testing.assert_close(
            wrist - shoulder,
            torch.tensor([outward, 0.0, 0.0]) * (wrist - shoulder).norm(),
            atol=1e-5,
            rtol=0,
        )


def test_frame_up_z_facing_minus_y(anny_body):
    out = anny_body(anny_body.a_pose()[None], anny_body.default_shape()[None], torch.zeros(1, 3))
    markers = anny_body.markers("coco17_feet", out)[0]
    nose, hips = markers[COCO17_FEET.index("nose")], markers[COCO17_FEET.index("left_hip")]
    toe, heel = markers[COCO17_FEET.index("left_big_toe")], markers[COCO17_FEET.index("left_heel")]
    assert nose[2] - hips[2] > 0.5  # up is +Z
    assert toe[1] - heel[1] < -0.1  # the feet point toward -Y
    assert markers[COCO17_FEET.index("left_shoulder")][0] > 0.1  # left is +X
    assert (anny_body.up_axis, anny_body.facing) == ("z", "-y")


def test_topology_is_closed_and_outward(anny_body):
    faces = anny_body.faces
    assert faces.shape == (27420, 3) and faces.dtype == torch.long
    assert anny_body.face_uv.shape == (27420, 3) and anny_body.uv.shape == (21334, 2)
    assert anny_body.topology_id.startswith("anny-13718-") and len(anny_body.topology_id) == 19
    directed = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    assert torch.unique(directed, dim=0).shape[0] == directed.shape[0]  # consistently oriented
    undirected = torch.unique(torch.sort(directed, 1).values, dim=0, return_counts=True)[1]
    assert torch.all(undirected == 2)  # closed
    v = anny_body.rest_vertices(anny_body.default_shape())[0].double()
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    volume = (a * torch.linalg.cross(b, c)).sum() / 6
    assert 0.03 < volume < 0.12  # positive: counter-clockwise seen from outside


def test_uv_origin_is_bottom_left(anny_body):
    """Anny's body-part image, read at row = (1 - v) * H, labels the hands and feet where
    they are; read at row = v * H it does not."""
    from anny.paths import get_anny_root_dir

    image = cv2.imread(str(get_anny_root_dir() / "data/segmentation/body_parts_segmentation.png"))
    image = image[..., ::-1]
    height, width = image.shape[:2]
    uv = anny_body.uv[anny_body.face_uv].mean(1).numpy()
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    cols = np.clip(np.round(uv[:, 0] * width).astype(int), 0, width - 1)
    v = anny_body.rest_vertices(anny_body.default_shape())[0]
    centre = v[anny_body.faces].mean(1).numpy()
    parts = {  # colour in the image → where the part's triangles must lie
        (7, 255, 0): centre[:, 0] > 0.3,  # hand.L
        (255, 29, 35): centre[:, 0] < -0.3,  # hand.R
        (254, 251, 251): (centre[:, 2] < -0.6) & (centre[:, 0] > 0),  # foot.L
    }
    for v_up, expected in ((1.0 - uv[:, 1], True), (uv[:, 1], False)):
        rows = np.clip(np.round(v_up * height).astype(int), 0, height - 1)
        for colour, where in parts.items():
            labelled = np.all(image[rows, cols] == colour, axis=-1)
            assert (labelled.sum() > 1000 and where[labelled].mean() > 0.95) == expected


def test_gradients_are_finite_at_the_zero_pose(anny_body):
    pose = torch.zeros(2, anny_body.num_joints, 3, requires_grad=True)
    shape = anny_body.default_shape()[None].clone().requires_grad_()
    out = anny_body(pose, shape, torch.zeros(2, 3))
    out.vertices.square().sum().backward()
    assert torch.isfinite(pose.grad).all() and pose.grad.abs().sum() > 0
    assert torch.isfinite(shape.grad).all() and shape.grad.abs().sum() > 0


def test_registry_shares_one_instance(anny_body):
    assert load_body_model("anny") is anny_body
    assert load_body_model("anny", model_path="ignored") is anny_body


def test_axis_angle_matches_roma():
    import roma

    rotvec = torch.randn(50, 3) * 2.0
    rotvec[0] = 0.0
    rotvec[1] = 1e-5
    torch.testing.assert_close(
        axis_angle_to_matrix(rotvec), roma.rotvec_to_rotmat(rotvec), atol=1e-6, rtol=0
    )
