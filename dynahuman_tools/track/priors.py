"""Which joints the tracker moves, and the priors that keep them plausible.

Markers pin down only the joints they are attached to through the skinning weights
(and those joints' ancestors); fingers, toes and face bones stay at the model's zero pose.
The pose prior is a weak pull towards zero (Anny's A-pose, SMPL-X's T-pose) that settles
the rotations markers cannot see (e.g. twist about a straight limb); the limit term stops
joints from wrapping around.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dynahuman_tools.body import BodyModel


def free_joints(body: BodyModel, layout: str, min_weight: float = 0.02) -> Tensor:
    """[Jf] sorted non-root joint ids that move a marker of `layout` by at least `min_weight`
    of its skinning, plus all their ancestors."""
    influence = body.marker_regressor(layout) @ body.lbs_weights  # [K, J]
    chosen = set(torch.nonzero((influence >= min_weight).any(0)).flatten().tolist())
    parents = body.parents.tolist()
    for joint in list(chosen):
        while joint >= 0:
            chosen.add(joint)
            joint = parents[joint]
    chosen.discard(0)
    return torch.tensor(sorted(chosen), dtype=torch.long)


def pose_prior(local: Tensor) -> Tensor:
    """[B, Jf, 3] local axis-angles → [B] Σ_j ‖θ_j‖²."""
    return (local * local).sum((1, 2))


def joint_limit(local: Tensor, limit: float) -> Tensor:
    """[B, Jf, 3] → [B] Σ_j max(‖θ_j‖ − limit, 0)²."""
    angle = local.norm(dim=-1)
    return torch.relu(angle - limit).square().sum(1)


def shape_prior(shape: Tensor, default: Tensor) -> Tensor:
    """[1, S], [S] → scalar ‖shape − default‖²."""
    return (shape - default).square().sum()


def shape_bounds(body: BodyModel) -> tuple[float, float] | None:
    """The valid range of every shape parameter, if bounded (Anny's phenotypes: [0, 1])."""
    return (0.0, 1.0) if body.name == "anny" else None
