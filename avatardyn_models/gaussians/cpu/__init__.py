"""CPU backend of the Gaussian renderer: numba kernels + `torch.autograd.Function`."""

from .function import render_cpu

__all__ = ["render_cpu"]
