"""Cloth deformation (`dyna deform`): per-frame canonical cloth displacements and static hair.

    from dynahuman_tools.deform import DeformConfig, run_deform, read_cloth
    result = run_deform(Dataset.open("data/subject01"), DeformConfig(), workers=2)
    cloth = read_cloth("data/subject01/deform/cloth.npz")   # cloth [F, V, 3], hair [V, 3]
"""

from dynahuman_tools.deform.config import DeformConfig
from dynahuman_tools.deform.export import deformed_vertices, export_deform_meshes
from dynahuman_tools.deform.io import ClothResult, read_body_motion, read_cloth
from dynahuman_tools.deform.stage import DeformResult, run_deform

__all__ = ["ClothResult", "DeformConfig", "DeformResult", "deformed_vertices", "export_deform_meshes",
           "read_body_motion", "read_cloth", "run_deform"]
