"""INRIA 3DGS .ply I/O against files whose header and body are written by hand."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import torch

from avatardyn_models.gaussians import SH_C0, Gaussians, read_ply, write_ply
from dynahuman_tools.errors import DynaError


def inria_file(path, rows: np.ndarray, rest: int, normals: bool = True) -> list[str]:
    """Write rows [N, P] as a binary little-endian INRIA-layout .ply; returns the names."""
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals else [])
    names += [f"f_dc_{i}" for i in range(3)] + [f"f_rest_{i}" for i in range(rest)]
    names += ["opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    assert rows.shape[1] == len(names)
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(rows)}"]
    header += [f"property float {n}" for n in names] + ["end_header"]
    body = b"".join(struct.pack(f"<{len(names)}f", *row) for row in rows)
    path.write_bytes(("\n".join(header) + "\n").encode("ascii") + body)
    return names


def test_reads_hand_written_degree1_file(tmp_path):
    rng = np.random.default_rng(0)
    n, rest = 5, 9  # SH degree 1: 3 × 3 rest coefficients, channel-major
    rows = rng.normal(size=(n, 3 + 3 + 3 + rest + 1 + 3 + 4)).astype(np.float32)
    names = inria_file(tmp_path / "g.ply", rows, rest)
    col = {name: rows[:, i] for i, name in enumerate(names)}
    g = read_ply(tmp_path / "g.ply")
    assert len(g) == n and g.sh_degree == 1 and g.colors.shape == (n, 4, 3)
    np.testing.assert_array_equal(g.means.numpy(), rows[:, :3])
    np.testing.assert_allclose(g.scales.numpy()[:, 2], np.exp(col["scale_2"]), rtol=1e-6)
    np.testing.assert_allclose(g.opacities.numpy(), 1 / (1 + np.exp(-col["opacity"])), rtol=1e-6)
    np.testing.assert_array_equal(g.quats.numpy()[:, 0], col["rot_0"])  # w first, as stored
    np.testing.assert_array_equal(g.colors.numpy()[:, 0, 1], col["f_dc_1"])
    # f_rest_{c·3 + k−1} is coefficient k of channel c
    np.testing.assert_array_equal(g.colors.numpy()[:, 2, 0], col["f_rest_1"])
    np.testing.assert_array_equal(g.colors.numpy()[:, 1, 2], col["f_rest_6"])


def test_reads_lhm_style_file_with_only_f_dc(tmp_path):
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(4, 3 + 3 + 1 + 3 + 4)).astype(np.float32)
    inria_file(tmp_path / "lhm.ply", rows, rest=0, normals=False)
    g = read_ply(tmp_path / "lhm.ply")
    assert g.sh_degree is None
    np.testing.assert_allclose(g.colors.numpy(), 0.5 + 0.28209479 * rows[:, 3:6], rtol=1e-6)


@pytest.mark.parametrize("colors", ["rgb", "sh2"])
def test_write_read_identity_and_layout(tmp_path, colors):
    gen = torch.Generator().manual_seed(2)
    n = 7
    col = torch.rand(n, 3, generator=gen) if colors == "rgb" else torch.randn(n, 9, 3, generator=gen)
    g = Gaussians(torch.randn(n, 3, generator=gen), torch.randn(n, 4, generator=gen),
                  torch.rand(n, 3, generator=gen) + 0.01, torch.rand(n, generator=gen) * 0.98 + 0.01,
                  col)
    write_ply(g, tmp_path / "out.ply")
    assert not list(tmp_path.glob(".tmp-*"))
    back = read_ply(tmp_path / "out.ply")
    for name in ("means", "quats", "scales", "opacities", "colors"):
        torch.testing.assert_close(getattr(back, name), getattr(g, name), rtol=1e-5, atol=1e-6)
    header = (tmp_path / "out.ply").read_bytes().split(b"end_header")[0].decode()
    props = [line.split()[-1] for line in header.splitlines() if line.startswith("property")]
    rest = [f"f_rest_{i}" for i in range(0 if colors == "rgb" else 24)]
    assert props == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", *rest,
                     "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert "binary_little_endian" in header
    if colors == "rgb":
        body = np.frombuffer((tmp_path / "out.ply").read_bytes()[len(header) + 11:], "<f4")
        f_dc = body.reshape(n, -1)[:, 6:9]
        np.testing.assert_allclose(f_dc, (g.colors.numpy() - 0.5) / SH_C0, rtol=1e-5, atol=1e-6)


def test_missing_property_names_file_and_property(tmp_path):
    path = tmp_path / "points.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                     b"property float y\nproperty float z\nend_header\n0 0 0\n")
    with pytest.raises(DynaError, match=r"points\.ply.*f_dc_0.*rot_3.*Fix"):
        read_ply(path)
