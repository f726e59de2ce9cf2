"""Global rotation and translation per frame from the torso markers, by weighted Kabsch.

The rest-pose body's shoulders and hips are rigidly aligned to the observed ones, so the
start of the fit makes no assumption about the world's up axis or where the person faces:
a body lying down or facing +x starts lying down or facing +x.
"""

from __future__ import annotations

import numpy as np

TORSO_MARKERS = ("left_shoulder", "right_shoulder", "left_hip", "right_hip", "nose")


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted rigid fit `target ≈ R @ source + t`: [N, 3], [N, 3], [N] → R [3, 3], t [3].

    The reflection case of the SVD is corrected, so R is a proper rotation (also for
    coplanar points such as the four torso corners).
    """
    w = weights / weights.sum()
    src_mean = w @ source
    tgt_mean = w @ target
    covariance = (target - tgt_mean).T @ ((source - src_mean) * w[:, None])
    u, _, vt = np.linalg.svd(covariance)
    d = np.sign(np.linalg.det(u @ vt))
    rotation = u @ np.diag([1.0, 1.0, d]) @ vt
    return rotation, tgt_mean - rotation @ src_mean


def initial_global(
    markers: np.ndarray,
    confidence: np.ndarray,
    rest_markers: np.ndarray,
    names: list[str],
    rest_root: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame global rotation and translation aligning the rest body to the markers.

    markers [F, K, 3], confidence [F, K], rest_markers [K, 3] of the zero pose with zero
    translation, rest_root [3] its root joint → rotations [F, 3, 3], transl [F, 3] such
    that `forward` with that root rotation and translation puts the rest torso onto the
    observed one. Frames whose torso markers are all missing use every marker they have.
    """
    torso = np.array([names.index(n) for n in TORSO_MARKERS if n in names])
    rotations = np.empty((len(markers), 3, 3))
    transl = np.empty((len(markers), 3))
    for f in range(len(markers)):
        ids = torso[confidence[f, torso] > 0]
        if len(ids) < 3:
            ids = np.flatnonzero(confidence[f] > 0)
        if len(ids) < 3:
            ids = np.arange(len(names))
        weights = np.maximum(confidence[f, ids], 1e-3)
        rotation, offset = kabsch(rest_markers[ids], markers[f, ids], weights)
        rotations[f] = rotation
        # forward rotates about the root joint: x = R (m − r0) + r0 + t, so t = offset + R r0 − r0.
        transl[f] = offset + rotation @ rest_root - rest_root
    return rotations, transl
