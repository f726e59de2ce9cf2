"""Importing captures: layouts (EasyMocap, ZJU-MoCap, COLMAP, ActorsHQ, MVHumanNet++, plain
folders), media (JPEG/PNG, EXR, RAW, video) and person masks, into a dataset folder."""

from dynahuman_tools.ingest.ingest import (
    empty_masks,
    full_masks,
    ingest,
    parse_frame_range,
    parse_resize,
)
from dynahuman_tools.ingest.layouts import LAYOUTS, Capture, Source, discover
from dynahuman_tools.ingest.masks import background_mask, chroma_mask, clean_mask, read_mask_file
from dynahuman_tools.ingest.media import image_size, linear_to_srgb, read_image
from dynahuman_tools.ingest.video import VideoFile, read_video_frame, write_video

__all__ = [
    "LAYOUTS",
    "Capture",
    "Source",
    "VideoFile",
    "background_mask",
    "chroma_mask",
    "clean_mask",
    "discover",
    "empty_masks",
    "full_masks",
    "image_size",
    "ingest",
    "linear_to_srgb",
    "parse_frame_range",
    "parse_resize",
    "read_image",
    "read_mask_file",
    "read_video_frame",
    "write_video",
]
