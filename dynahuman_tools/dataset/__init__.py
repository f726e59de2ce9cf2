"""The on-disk dataset (DESIGN.md, "The dataset on disk"): manifest, cameras, images, masks,
stage records."""

from dynahuman_tools.dataset.dataset import Dataset
from dynahuman_tools.dataset.manifest import FORMAT, VERSION

__all__ = ["FORMAT", "VERSION", "Dataset"]
