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
    name: str = "anny",
    model_path: str | Path | None = None,
    device: str = "cpu",
    *,
    recorded_path: str | Path | None = None,
    recorded_in: str | Path | None = None,
) -> BodyModel:
    """The body model `name` ("anny" | "smplx"), float32, on `device`.

    "smplx" needs its model file, ignored by "anny". `model_path` is one the user gave in
    this run (command line, config file): trusted, it may be the official `.pkl`. Without
    it, `recorded_path` is used, a path read from the dataset file `recorded_in`; a
    dataset is data, so that path may name only an `.npz` model (`recorded_model_file`).
    The same call returns the same instance; do not modify it in place.
    """
    if name not in BODY_MODELS:
        raise DynaError(f"unknown body model '{name}'", fix=f"use one of {', '.join(BODY_MODELS)}")
    if name == "anny":
        path = None
    elif model_path is not None:
        path = str(Path(model_path).resolve())
    elif recorded_path:
        path = str(recorded_model_file(recorded_path, recorded_in))
    else:
        path = None
    return _cached_body_model(name, path, str(device))


def recorded_model_file(recorded_path: str | Path, recorded_in: str | Path | None) -> Path:
    """The resolved SMPL-X `.npz` file at `recorded_path`, a path read from `recorded_in`.

    Unpickling runs code named by the file, so a `.pkl` (also behind a link or in a
    folder) is loaded only from a path given in the same run, never from one a dataset
    names: that is a DynaError saying to pass the model on the command line.
    """
    from .smplx_backend import find_model_file

    given = "pass --body-model-path with the SMPL-X model the body was tracked with"
    if not Path(recorded_path).exists():
        raise DynaError(f"the SMPL-X model recorded here, {recorded_path}, does not exist",
                        path=recorded_in, fix=given)
    model_file = find_model_file(recorded_path).resolve()
    if model_file.suffix != ".npz":
        raise DynaError(
            f"the SMPL-X model recorded here, {model_file}, is a '{model_file.suffix}' file, "
            "and a model path read from a dataset may name only an .npz (a pickle can run code)",
            path=recorded_in, fix=f"{given} (--body-model-path {model_file}), or track with the "
            "model saved as .npz")
    return model_file


@functools.cache
def _cached_body_model(name: str, model_path: str | None, device: str) -> BodyModel:
    if name == "anny":
        from .anny_backend import AnnyBodyModel

        model = AnnyBodyModel()
    else:
        from .smplx_backend import SmplxBodyModel

        model = SmplxBodyModel(model_path)
    return model.to(device).eval()
