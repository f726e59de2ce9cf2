"""Typed errors with messages a user can act on.

Every error names what was wrong (file, camera, value) and how to fix it, so the CLI
can print it as one clear line and exit non-zero without a traceback.
"""

from __future__ import annotations

from pathlib import Path


class DynaError(Exception):
    """Base of all user-facing errors of the toolkit; the CLI exits with `exit_code`."""

    exit_code = 2  # bad input

    def __init__(self, message: str, *, path: str | Path | None = None, fix: str | None = None):
        self.path = None if path is None else Path(path)
        self.fix = fix
        parts = [f"{self.path}: {message}" if self.path is not None else message]
        if fix:
            parts.append(f"Fix: {fix}")
        super().__init__(" ".join(parts))


class CalibrationError(DynaError):
    """A calibration file is unreadable or holds an implausible camera."""

    def __init__(self, message: str, *, path=None, camera: str | None = None, fix=None):
        self.camera = camera
        if camera is not None:
            message = f"camera '{camera}': {message}"
        super().__init__(message, path=path, fix=fix)


class DatasetError(DynaError):
    """The dataset on disk is missing, inconsistent or not ours."""


class IngestError(DynaError):
    """A capture cannot be imported as given."""


class StageError(DynaError):
    """A stage cannot run: its inputs are missing, or a unit failed."""


class UnitsFailedError(IngestError):
    """Some units of an ingest failed (named in the message); the others are kept."""

    exit_code = 1
