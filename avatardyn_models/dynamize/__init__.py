"""Dynamize a static avatar (`dyna dynamize`): identity fitting → DTG → GGD → renders.

See `pipeline` for the steps and the output layout, `identity` for the identity fitting,
`animate` for the methods compared, `avatar` for the avatar file kinds.
"""

from .pipeline import DynamizeConfig, DynamizeResult, dynamize, read_manifest

__all__ = ["DynamizeConfig", "DynamizeResult", "dynamize", "read_manifest"]
