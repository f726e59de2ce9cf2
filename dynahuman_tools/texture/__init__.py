"""Texture stage: dynamic textures in UV space and their EXR files."""

from dynahuman_tools.texture.exr import exr_layers, read_exr, read_exr_attributes, write_exr

__all__ = ["exr_layers", "read_exr", "read_exr_attributes", "write_exr"]
