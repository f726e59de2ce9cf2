"""SMPL-X from the user's own model files behind `BodyModel`.

The SMPL-X model is licensed by the MPI (registration at https://smpl-x.is.tue.mpg.de);
nothing here downloads it. `model_path` is a file `SMPLX_<GENDER>.npz` (or the official
`.pkl`) or a folder holding one, directly or under `smplx/`.

Canonical frame: meters, Y up, the body faces +Z, its left side at +X (the official one).

- Model file keys (the official layout): v_template [V, 3], shapedirs [V, 3, 300+100] or
  [V, 3, 10+10] (shape then expression directions, split as the `smplx` package does),
  posedirs [V, 3, (J-1)·9], J_regressor [J, V] (dense, or scipy sparse in a `.pkl`),
  weights [V, J], kintree_table [2, J], f [F, 3], and optionally vt [T, 2], ft [F, 3].
- UVs: `vt`/`ft` in the model file if present, else `smplx_uv.obj` or `smplx_uv.npz`
  (keys vt, ft) beside it (the official "SMPL-X UV" download is `smplx_uv.obj`).
- shape: the first `num_betas` betas (default 10); expression via `forward(...,
  expression=)`, zero by default.
- pose: the raw full pose, 55 joints (flat hands at zero, as `flat_hand_mean=True`).
- transl: the official convention, added to every output point: the root joint lands at
  `rest_joints(shape)[:, 0] + transl`.
- LBS: shape blend → joint regression → pose blend (posedirs) → rigid transforms →
  skinning. Pose correctives act before skinning, so `skin_points(rest_vertices)` matches
  `vertices` only up to them; displacements are added after them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..errors import DynaError
from ..io import read_npz
from .lbs import (
    axis_angle_to_matrix,
    blend_shapes,
    kinematic_levels,
    pose_features,
    regress_joints,
    rigid_transforms,
    skin,
)
from .markers import COCO17_FEET, SMPLX_JOINT_MARKERS, SMPLX_VERTEX_MARKERS, joint_vertex_regressor
from .model import BodyModel, BodyOutput, topology_id

_HAND = [
    f"{finger}{i}" for finger in ("index", "middle", "pinky", "ring", "thumb") for i in (1, 2, 3)
]
SMPLX_JOINT_NAMES = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "jaw", "left_eye", "right_eye",
    *[f"left_{j}" for j in _HAND], *[f"right_{j}" for j in _HAND],
]  # fmt: skip
SMPLX_NUM_VERTICES = 10475
# Official files hold 300 shape + 100 expression directions; early ones 10 + 10.
_SHAPE_SPACE = {400: 300, 20: 10}
_REQUIRED_KEYS = (
    "v_template",
    "shapedirs",
    "posedirs",
    "J_regressor",
    "weights",
    "kintree_table",
    "f",
)
_GET_UV = "download the SMPL-X UV map (smplx_uv.obj) again from https://smpl-x.is.tue.mpg.de"
_GET_SMPLX = (
    "download SMPL-X (free registration) from https://smpl-x.is.tue.mpg.de and pass the "
    "folder holding SMPLX_NEUTRAL.npz with --body smplx --body-model-path, or use --body anny "
    "(no download needed)"
)


def find_model_file(model_path: str | Path | None, gender: str = "neutral") -> Path:
    """The SMPL-X file for `model_path` (a file, or a folder holding `SMPLX_<GENDER>.npz|pkl`
    directly or under `smplx/`)."""
    if model_path is None:
        raise DynaError("SMPL-X needs its model files, none were given", fix=_GET_SMPLX)
    path = Path(model_path)
    if path.is_file():
        return path
    stem = f"SMPLX_{gender.upper()}"
    for folder in (path, path / "smplx"):
        for suffix in (".npz", ".pkl"):
            if (folder / f"{stem}{suffix}").is_file():
                return folder / f"{stem}{suffix}"
    raise DynaError(f"no SMPL-X model file ({stem}.npz or .pkl) found", path=path, fix=_GET_SMPLX)


def read_model_file(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an SMPL-X model file (`.npz` without pickles, or the official `.pkl`)."""
    if path.suffix == ".npz":
        arrays = read_npz(path, fix=_GET_SMPLX)
    elif path.suffix == ".pkl":
        arrays = _read_official_pickle(path)
    else:
        raise DynaError(f"unsupported SMPL-X file type '{path.suffix}'", path=path, fix=_GET_SMPLX)
    missing = [key for key in _REQUIRED_KEYS if key not in arrays]
    if missing:
        raise DynaError(f"not an SMPL-X model file, missing {missing}", path=path, fix=_GET_SMPLX)
    return arrays


def _read_official_pickle(path: Path) -> dict[str, np.ndarray]:
    # The official SMPL-X download ships pickles. Unpickling runs code from the file, so it
    # is done only here, for a model path the user passed explicitly in this run (never for
    # a path found in a dataset or capture: `registry.recorded_model_file` refuses those),
    # the same trust as running the model's own loader.
    import pickle

    with open(path, "rb") as handle:
        data = pickle.load(handle, encoding="latin1")
    return {key: _to_array(value) for key, value in data.items()}


def _to_array(value) -> np.ndarray:
    if hasattr(value, "toarray"):
        return value.toarray()
    return np.asarray(value)


def read_uv(model_file: Path, arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """vt [T, 2], ft [F, 3] from the model file or a `smplx_uv.obj|npz` beside it."""
    if "vt" in arrays and "ft" in arrays:
        return arrays["vt"], arrays["ft"]
    for candidate in (
        model_file.parent / "smplx_uv.npz",
        model_file.parent.parent / "smplx_uv.npz",
    ):
        if candidate.is_file():
            uv = read_npz(candidate, fix=_GET_UV)
            if {"vt", "ft"} - set(uv):
                raise DynaError("a SMPL-X UV file needs arrays 'vt' and 'ft'", path=candidate, fix=_GET_UV)
            return uv["vt"], uv["ft"]
    for candidate in (
        model_file.parent / "smplx_uv.obj",
        model_file.parent.parent / "smplx_uv.obj",
    ):
        if candidate.is_file():
            return read_obj_uv(candidate)
    raise DynaError(
        "the SMPL-X model file has no UVs (vt, ft) and no smplx_uv.obj lies beside it",
        path=model_file,
        fix="download the SMPL-X UV map (smplx_uv.obj) from https://smpl-x.is.tue.mpg.de "
        "and put it next to the model file",
    )


def read_obj_uv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """vt [T, 2] and per-face texture indices [F, 3] (0-based) of a triangle `.obj`."""
    uv, face_uv = [], []
    for line in Path(path).read_text().splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "vt":
            uv.append([float(fields[1]), float(fields[2])])
        elif fields[0] == "f":
            corners = [corner.split("/") for corner in fields[1:]]
            if len(corners) != 3 or any(len(c) < 2 or not c[1] for c in corners):
                raise DynaError("expected triangles with texture indices (f v/vt ...)", path=path)
            face_uv.append([int(c[1]) - 1 for c in corners])
    return np.asarray(uv, np.float32), np.asarray(face_uv, np.int64)


class SmplxBodyModel(BodyModel):
    """`BodyModel` over an SMPL-X model file.

    marker_vertices: vertex ids of the face/feet markers (names as in
    `markers.SMPLX_VERTEX_MARKERS`). Default: the official ids for the official topology;
    for another topology (a custom or test model), the file's own `marker_vertices` array
    if it has one — ids in the order of `SMPLX_VERTEX_MARKERS`, a key of this toolkit's.
    """

    name = "smplx"
    up_axis = "y"
    facing = "+z"

    def __init__(
        self,
        model_path: str | Path | None,
        gender: str = "neutral",
        num_betas: int = 10,
        num_expression: int = 10,
        marker_vertices: dict[str, int] | None = None,
    ):
        super().__init__()
        model_file = find_model_file(model_path, gender)
        arrays = read_model_file(model_file)
        uv, face_uv = read_uv(model_file, arrays)
        shapedirs = np.asarray(arrays["shapedirs"], np.float32)
        expression_start = _SHAPE_SPACE.get(shapedirs.shape[-1], shapedirs.shape[-1])
        num_betas = min(num_betas, expression_start)
        num_expression = min(num_expression, shapedirs.shape[-1] - expression_start)

        def directions(array: np.ndarray) -> Tensor:  # [V, 3, K] → [K, V, 3]
            return torch.from_numpy(np.ascontiguousarray(np.moveaxis(array, -1, 0), np.float32))

        def buffer(name: str, value) -> None:
            self.register_buffer(name, torch.as_tensor(value), persistent=False)

        buffer("v_template", np.asarray(arrays["v_template"], np.float32))
        buffer("shapedirs", directions(shapedirs[..., :num_betas]))
        buffer(
            "expression_dirs",
            directions(shapedirs[..., expression_start : expression_start + num_expression]),
        )
        buffer("posedirs", directions(np.asarray(arrays["posedirs"], np.float32)))
        buffer("J_regressor", np.asarray(arrays["J_regressor"], np.float32))
        buffer("lbs_weights", np.asarray(arrays["weights"], np.float32))
        buffer("faces", np.asarray(arrays["f"], np.int64))
        buffer("uv", np.asarray(uv, np.float32))
        buffer("face_uv", np.asarray(face_uv, np.int64))
        parents = np.asarray(arrays["kintree_table"][0]).astype(np.int64)
        parents[0] = -1  # official files store the root's parent as 2**32 - 1
        buffer("parents", parents)

        num_joints = len(parents)
        self.joint_names = (
            list(SMPLX_JOINT_NAMES)
            if num_joints == len(SMPLX_JOINT_NAMES)
            else [f"joint{j}" for j in range(num_joints)]
        )
        self.shape_names = [f"beta{k}" for k in range(num_betas)]
        self.num_expression = num_expression
        self.model_file = model_file
        if marker_vertices is None and self.v_template.shape[0] == SMPLX_NUM_VERTICES:
            marker_vertices = SMPLX_VERTEX_MARKERS
        elif marker_vertices is None and "marker_vertices" in arrays:
            ids = np.asarray(arrays["marker_vertices"]).astype(int).tolist()
            marker_vertices = dict(zip(SMPLX_VERTEX_MARKERS, ids, strict=True))
        self.marker_vertices = None if marker_vertices is None else dict(marker_vertices)
        self.topology_id = topology_id(self.name, self.faces, self.uv, self.face_uv)
        self._levels = kinematic_levels(self.parents)

    def default_shape(self) -> Tensor:
        return torch.zeros(self.shape_dim, dtype=self.dtype, device=self.device)

    def rest_vertices(self, shape: Tensor, expression: Tensor | None = None) -> Tensor:
        shape = shape[None] if shape.dim() == 1 else shape
        vertices = blend_shapes(self.v_template, self.shapedirs, shape)
        if expression is not None:
            vertices = vertices + blend_shapes(
                torch.zeros_like(self.v_template), self.expression_dirs, expression
            )
        return vertices

    def rest_joints(self, shape: Tensor, expression: Tensor | None = None) -> Tensor:
        return regress_joints(self.J_regressor, self.rest_vertices(shape, expression))

    def pose_correctives(self, rotations: Tensor) -> Tensor:
        """[B, J, 3, 3] local rotations → [B, V, 3] pose-dependent rest offsets."""
        return blend_shapes(
            torch.zeros_like(self.v_template), self.posedirs, pose_features(rotations)
        )

    def a_pose(self) -> Tensor:
        pose = torch.zeros(self.num_joints, 3, dtype=self.dtype, device=self.device)
        if self.num_joints == len(SMPLX_JOINT_NAMES):
            # Arms along ±X in the T-pose; turning about +Z by ∓45° lowers both toward −Y.
            pose[self.joint_index("left_shoulder"), 2] = -math.pi / 4
            pose[self.joint_index("right_shoulder"), 2] = math.pi / 4
        return pose

    def forward(
        self,
        pose: Tensor,
        shape: Tensor,
        transl: Tensor,
        displacement: Tensor | None = None,
        expression: Tensor | None = None,
    ) -> BodyOutput:
        rest = self.rest_vertices(shape, expression)
        rest_joints = regress_joints(self.J_regressor, rest)
        rotations = axis_angle_to_matrix(pose)
        rest = rest + self.pose_correctives(rotations)
        if displacement is not None:
            rest = rest + displacement
        rest_joints = rest_joints.expand(pose.shape[0], -1, -1)
        joints, transforms = rigid_transforms(
            rotations, rest_joints, self.parents, rest_joints[:, 0] + transl, None, self._levels
        )
        vertices = skin(rest, self.lbs_weights, transforms)
        return BodyOutput(vertices=vertices, joints=joints, transforms=transforms)

    def marker_layouts(self) -> dict[str, list[str]]:
        return {"coco17_feet": list(COCO17_FEET)}

    def marker_regressor(self, layout: str) -> Tensor:
        if layout != "coco17_feet":
            raise KeyError(
                f"unknown marker layout '{layout}'; smplx has {list(self.marker_layouts())}"
            )
        if self.marker_vertices is None:
            raise DynaError(
                f"this SMPL-X model has {self.num_vertices} vertices, not the official "
                f"{SMPLX_NUM_VERTICES}, so the face/feet marker vertices are unknown",
                path=self.model_file,
                fix=f"pass marker_vertices={{name: vertex id}} for {sorted(SMPLX_VERTEX_MARKERS)}",
            )
        return joint_vertex_regressor(
            COCO17_FEET,
            SMPLX_JOINT_MARKERS,
            self.marker_vertices,
            self.joint_names,
            self.J_regressor,
        )
