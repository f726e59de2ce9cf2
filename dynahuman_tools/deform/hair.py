"""The static hair displacement: fitted once on the first frame, then held fixed.

Hair moves little with the body, so (as in the paper, from the static start pose) it is a
single canonical displacement of the head region. The head region is chosen by skinning:
the vertices whose LBS weight on the head bone (`config.head_bone`, "head" in Anny and
SMPL-X) and its descendants (eyes, jaw) exceeds `config.head_weight`. Anny: 4,439 of its
13,718 vertices (the whole skull and face). A model without that bone has no hair region
(hair stays zero and the cloth may move everywhere).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

from dynahuman_tools.body import BodyModel
from dynahuman_tools.deform.config import DeformConfig
from dynahuman_tools.deform.fit import blend_rotations, fit_displacements
from dynahuman_tools.track.io import Scan


def head_mask(body: BodyModel, config: DeformConfig) -> np.ndarray:
    """[V] bool: the head region (module docstring); all False without a head bone."""
    if config.head_bone not in body.joint_names:
        return np.zeros(body.num_vertices, bool)
    parents = body.parents.tolist()
    head = {body.joint_index(config.head_bone)}
    for joint in range(len(parents)):
        chain = joint
        while chain != -1 and chain not in head:
            chain = parents[chain]
        if chain != -1:
            head.add(joint)
    weight = body.lbs_weights[:, sorted(head)].sum(1)
    return (weight > config.head_weight).cpu().numpy()


def fit_hair(body: BodyModel, shape: np.ndarray, pose: np.ndarray, transl: np.ndarray,
             scan: Scan | None, bilaplacian: sp.csr_matrix, config: DeformConfig) -> np.ndarray:
    """[V, 3] canonical hair displacement from one frame (pose [J, 3], transl [3]) and its
    cloud; zeros when the frame has no cloud or the body has no head region."""
    free = head_mask(body, config)
    if scan is None or not free.any():
        return np.zeros((body.num_vertices, 3), np.float32)
    with torch.no_grad():
        out = body(torch.as_tensor(pose, dtype=body.dtype)[None],
                   torch.as_tensor(shape, dtype=body.dtype)[None],
                   torch.as_tensor(transl, dtype=body.dtype)[None])
    rotations = blend_rotations(body.lbs_weights, out.transforms)
    fit = fit_displacements(out.vertices, rotations, body.faces, [scan], free, bilaplacian, config,
                            temporal=False)
    return fit.displacement[0]
