"""`load_body_model`: one shared instance per (backend, model file, device) and process.

Building Anny takes ~1.5 s once its cache exists (minutes the first time), and every stage
asks for the body model, so instances are cached rather than rebuilt.
"""

from __future__ import annotations

import functools
from pathlib import Path

from ..errors import DynaError
from .model import BodyModel

BODY_MODELS = ("anny", "smplx")


def load_body_model(
    name: str = "anny", model_path: str | Path | None = None, device: str = "cpu"
) -> BodyModel:
    """The body model `name` ("anny" | "smplx"), float32, on `device`.

    `model_path` is required for "smplx" (the user's SMPL-X file or folder) and ignored by
    "anny". The same call returns the same instance; do not modify it in place.
    """
    if name not in BODY_MODELS:
        raise DynaError(f"unknown body model '{name}'", fix=f"use one of {', '.join(BODY_MODELS)}")
    path = None if name == "anny" or model_path is None else str(Path(model_path).resolve())
    return _cached_body_model(name, path, str(device))


@functools.cache
def _cached_body_model(name: str, model_path: str | None, device: str) -> BodyModel:
    if name == "anny":
        from .anny_backend import AnnyBodyModel

        model = AnnyBodyModel()
    else:
        from .smplx_backend import SmplxBodyModel

        model = SmplxBodyModel(model_path)
    return model.to(device).eval()
