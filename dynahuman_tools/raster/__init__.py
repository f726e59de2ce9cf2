"""CPU mesh rasterizer: per-pixel triangle id, perspective-correct barycentrics, depth.

Numba z-buffer kernels, parallel over views; `rasterize_reference` is the slow float64
ray-casting oracle the tests compare against.
"""

from dynahuman_tools.raster.rasterize import Fragments, interpolate, rasterize
from dynahuman_tools.raster.reference import rasterize_reference

__all__ = ["Fragments", "interpolate", "rasterize", "rasterize_reference"]
