"""Capture processing for dynamic human avatars: cameras, datasets, stages. No learning code."""

__version__ = "0.1.0"
