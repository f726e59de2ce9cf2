"""The uniform graph Laplacian of a body mesh, as torch sparse matrices cached per topology.

Uniform (not cotangent) weights: they depend on the triangles only, so one matrix serves
every shape of a body model, and they stay well conditioned on Anny's thin, uneven
triangles (its edges range from ~2 mm on the face to ~3 cm on the limbs).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
import torch
from torch import Tensor


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """[F, 3] triangles → [E, 2] unique undirected edges (i < j)."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.sort(edges, axis=1)
    return np.unique(edges, axis=0)


def uniform_laplacian_scipy(faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    """[V, V] L = I − D⁻¹ W (W the adjacency): (L x)_v = x_v − mean of its neighbours.
    A vertex without edges gets a zero row."""
    edges = mesh_edges(np.asarray(faces, dtype=np.int64))
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    adjacency = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(num_vertices, num_vertices))
    degree = np.asarray(adjacency.sum(1)).ravel()
    inv = np.where(degree > 0, 1.0 / np.maximum(degree, 1), 0.0)
    return (sp.diags((degree > 0).astype(float)) - sp.diags(inv) @ adjacency).tocsr()


_CACHE: dict[str, sp.csr_matrix] = {}


def bilaplacian(topology_id: str, faces: np.ndarray | Tensor, num_vertices: int) -> sp.csr_matrix:
    """[V, V] LᵀL of the uniform Laplacian (float64), built once per topology and process.

    `topology_id` keys the cache; `faces` [F, 3] builds the matrix on a miss.
    """
    if topology_id not in _CACHE:
        faces = np.asarray(torch.as_tensor(faces).cpu().numpy(), dtype=np.int64)
        lap = uniform_laplacian_scipy(faces, int(num_vertices))
        _CACHE[topology_id] = (lap.T @ lap).tocsr()
    return _CACHE[topology_id]


def restricted(matrix: sp.csr_matrix, keep: np.ndarray) -> tuple[Tensor, Tensor]:
    """The [N, N] block of `matrix` on the `keep` [V] bool rows and columns, as a float32
    torch sparse CSR matrix, and its diagonal [N]. With the other unknowns fixed at zero,
    xᵀ (LᵀL) x reduces exactly to this block."""
    rows = np.flatnonzero(keep)
    block = matrix[rows][:, rows].tocsr()
    block.sort_indices()
    with warnings.catch_warnings():  # "sparse CSR support is in beta": we use only CSR @ dense
        warnings.simplefilter("ignore", UserWarning)
        tensor = torch.sparse_csr_tensor(
            torch.from_numpy(block.indptr.astype(np.int64)),
            torch.from_numpy(block.indices.astype(np.int64)),
            torch.from_numpy(block.data.astype(np.float32)),
            size=block.shape, check_invariants=False,
        )
    return tensor, torch.from_numpy(block.diagonal().astype(np.float32))
