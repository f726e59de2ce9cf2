"""Three-step body tracking (`dyna track`): markers → per-frame refinement → smoothed chunks.

    from dynahuman_tools.track import TrackConfig, track
    report = track(Dataset.open("data/subject01"), TrackConfig(), body="anny")
    result = read_track_result("data/subject01/track/body.npz")
"""

from dynahuman_tools.track.config import TrackConfig
from dynahuman_tools.track.export import export_meshes
from dynahuman_tools.track.io import TrackResult, read_track_result
from dynahuman_tools.track.stage import TrackReport, track

__all__ = ["TrackConfig", "TrackReport", "TrackResult", "export_meshes", "read_track_result", "track"]
