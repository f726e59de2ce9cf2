"""The `markers` stage: 2D keypoints (detected or imported) → robust multi-view 3D markers.

    from dynahuman_tools.markers import MarkersConfig, run_markers
    result = run_markers(Dataset.open("data/s01"), MarkersConfig(detector="mediapipe"))

Markers use the `coco17_feet` layout (COCO-17 + big toe, small toe, heel per foot, in the
order of Anny's keypoint regressor).
"""

from dynahuman_tools.markers.detect import DETECTORS, Detector, detect_keypoints, make_detector
from dynahuman_tools.markers.layouts import COCO17_FEET, LAYOUTS, Layout
from dynahuman_tools.markers.stage import MarkersConfig, MarkersResult, run_markers
from dynahuman_tools.markers.triangulate import Triangulation, triangulate, triangulate_cameras

__all__ = [
    "COCO17_FEET", "DETECTORS", "LAYOUTS", "Detector", "Layout", "MarkersConfig", "MarkersResult",
    "Triangulation", "detect_keypoints", "make_detector", "run_markers", "triangulate",
    "triangulate_cameras",
]
